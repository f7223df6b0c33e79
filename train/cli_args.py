"""The argument types of the ``dzarm`` command line: each parses one flag or refuses it in one line.

Each raises :class:`argparse.ArgumentTypeError` with the valid choices or range, which
:class:`Parser` prints as one line (no usage dump) with exit code 2. The heavy modules (numba,
matplotlib) are imported on first use, so that ``dzarm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import functools
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, with no usage dump or traceback."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE`` and exit with code 2."""
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_names(
    text: str, valid: Sequence[str], kind: str, sets: dict[str, Sequence[str]]
) -> list[str]:
    """Split a comma list, expand set names, and reject unknown names with the valid choices."""
    names: list[str] = []
    for raw in text.split(","):
        name = raw.strip()
        if not name:
            raise argparse.ArgumentTypeError(f"empty {kind} name in {text!r}")
        if name in sets:
            names.extend(sets[name])
        elif name in valid:
            names.append(name)
        else:
            choices = ", ".join([*valid, *sets])
            raise argparse.ArgumentTypeError(f"unknown {kind} {name!r}; valid: {choices}")
    return list(dict.fromkeys(names))


MAX_SEEDS = 10_000
"""Most seeds of one ``--seeds`` (episodes per scenario and controller): checked on the text,
before the list is built."""
MAX_SEED = 2**63 - 1
"""Largest seed: an int64, what numpy's seeding and the kernels' counters hold."""
_SEED_PART = re.compile(r"([0-9]{1,19})(?:-([0-9]{1,19}))?")
"""One entry of ``--seeds``: ``N`` or ``LO-HI``, ASCII digits only (no sign, ``_`` or other
scripts' digits, which ``int()`` would take), at most 19 of them (MAX_SEED has 19)."""


def ascii_int(text: str) -> int | None:
    """:func:`dzarm.envs.validation.ascii_integer`: ASCII digits only, else None.

    Imported on first use: that module loads numba, which ``dzarm --help`` does not need.
    """
    from dzarm.envs.validation import ascii_integer

    return ascii_integer(text)


def parse_seeds(text: str) -> list[int]:
    """Parse ``0,1,2``, ``0-4`` or a mix like ``0-2,7`` into a list of at most MAX_SEEDS seeds."""
    ranges: list[tuple[int, int]] = []
    for part in text.split(","):
        match = _SEED_PART.fullmatch(part.strip())
        if match is None:
            if part.strip().startswith("-") and ascii_int(part.strip()[1:]) is not None:
                raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {text!r}")
            raise argparse.ArgumentTypeError(
                f"bad seeds {text!r}; use a comma list and/or ranges of ASCII digits, "
                "e.g. 0,1,2 or 0-4"
            )
        lo = int(match.group(1))
        hi = lo if match.group(2) is None else int(match.group(2))
        if hi < lo:
            raise argparse.ArgumentTypeError(
                f"bad seeds {text!r}: the range {part.strip()} runs backwards; write LO-HI "
                "with LO <= HI"
            )
        if hi > MAX_SEED:
            raise argparse.ArgumentTypeError(f"seeds must be in [0, {MAX_SEED}], got {text!r}")
        ranges.append((lo, hi))
    count = sum(hi - lo + 1 for lo, hi in ranges)
    if count > MAX_SEEDS:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_SEEDS} seeds per run, got {count} in {text!r}"
        )
    return list(dict.fromkeys(s for lo, hi in ranges for s in range(lo, hi + 1)))


def scenario_list(text: str) -> list[str]:
    """Scenario names and the sets ``test`` and ``all``, checked and de-duplicated."""
    from dzarm.envs import SCENARIOS, TEST_SET

    return parse_names(
        text, list(SCENARIOS), "scenario", {"test": TEST_SET, "all": list(SCENARIOS)}
    )


def controller_list(text: str) -> list[str]:
    """Controller specs: registered names, ``NAME:ARGUMENT`` or a user's ``MODULE:FACTORY``.

    ``NAME:ARGUMENT`` as ``residual:PATH.safetensors``; ``MODULE:FACTORY`` is imported (the
    current folder first) and its factory looked up, not called.
    """
    from dzarm.controllers import check_spec

    specs: list[str] = []
    for raw in text.split(","):
        spec = raw.strip()
        if not spec:
            raise argparse.ArgumentTypeError(f"empty controller name in {text!r}")
        try:
            check_spec(spec)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        specs.append(spec)
    return list(dict.fromkeys(specs))


def controller_name(text: str) -> str:
    """One controller spec (``--baseline``)."""
    return controller_list(text)[0] if "," not in text else _bad_baseline(text)


def _bad_baseline(text: str) -> str:
    raise argparse.ArgumentTypeError(f"--baseline takes one controller name, got {text!r}")


MIN_PERIOD, MAX_PERIOD = 1e-6, 0.1
"""The range of --control-period [s]: 1 MHz (a 10 s episode is 1e7 steps) to 10 Hz."""


def control_period(text: str) -> float:
    """``--control-period`` [s], in [MIN_PERIOD, MAX_PERIOD]."""
    value = positive_seconds(text)
    if not MIN_PERIOD <= value <= MAX_PERIOD:
        raise argparse.ArgumentTypeError(
            f"control period must be in [{MIN_PERIOD:g}, {MAX_PERIOD:g}] s, got {text!r}"
        )
    return value


MAX_DECIMATE = round(10.0 / MIN_PERIOD)
"""Largest --rerun-decimate: the control steps of a 10 s episode at the shortest period."""


def decimation(text: str) -> int:
    """``--rerun-decimate``: control steps between logged samples."""
    return int_in(1, MAX_DECIMATE, "control steps")(text)


def positive_seconds(text: str) -> float:
    """A finite positive number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(
            f"expected a finite positive number of seconds, got {text!r}"
        )
    return value


def figure_formats(text: str) -> list[str]:
    """A comma list of figure formats (:func:`dzarm.eval.figures.check_formats`)."""
    from dzarm.eval.figures import check_formats

    try:
        return list(check_formats([part.strip() for part in text.split(",")]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def dpi(text: str) -> int:
    """``--dpi``, in the range :mod:`dzarm.eval.figures` draws."""
    from dzarm.eval.figures import MAX_DPI, MIN_DPI

    return int_in(MIN_DPI, MAX_DPI, "dots per inch")(text)


def parse_sizes(text: str) -> list[int]:
    """Parse a comma list of batch sizes like ``1,16,256`` (in [1, MAX_SIZE], de-duplicated)."""
    from dzarm.eval.speed import MAX_SIZE, MAX_SIZES

    sizes = [ascii_int(part) for part in text.split(",")]
    bad = any(n is None or not 1 <= n <= MAX_SIZE for n in sizes)
    if not sizes or len(sizes) > MAX_SIZES or bad:
        raise argparse.ArgumentTypeError(
            f"bad sizes {text!r}; use a comma list of at most {MAX_SIZES} integers in "
            f"[1, {MAX_SIZE}] (the arms that fit in 2 GiB), e.g. 1,16,256,4096"
        )
    return list(dict.fromkeys(n for n in sizes if n is not None))


def output_path_arg(text: str) -> Path:
    """An output path flag's value; the empty one is refused (it would mean this folder)."""
    from dzarm.eval.files import output_path

    try:
        return output_path(text, "the path")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


@functools.cache  # importlib.metadata reads the installed files: 20 ms a call
def package_version() -> str:
    """The installed version of deadzone-arm (``dzarm --version``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("deadzone-arm")
    except PackageNotFoundError:  # pragma: no cover  (a source tree that is not installed)
        return "unknown (not installed)"


def int_in(low: int, high: int, what: str = "") -> Callable[[str], int]:
    """An argparse ``type`` for integers in ``[low, high]`` (ASCII digits), named in its errors."""

    def parse(text: str) -> int:
        value = ascii_int(text)
        if value is None or not low <= value <= high:
            unit = f" {what}" if what else ""
            raise argparse.ArgumentTypeError(
                f"expected an integer in [{low}, {high}]{unit}, got {text!r}"
            )
        return value

    return parse
