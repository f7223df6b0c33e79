"""Checks of what crosses the package boundary: constructor kwargs, seeds, reset options, arrays.

Each check returns the value in its canonical type (``float``, ``int``, a float64 array) or
raises a one-line ``ValueError`` that names the argument and says what it accepts. Numbers
must be real numbers (``int``, ``float`` or a numpy number); ``bool`` and numeric strings such
as ``"0.001"`` are refused rather than guessed at.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.compiled import kernel

MAX_INT64 = 2**63 - 1
"""Largest step count or seed-derived integer the compiled kernels and counters hold."""
EXPONENT_BITS = np.uint64(0x7FF0_0000_0000_0000)
"""The exponent field of an IEEE 754 double: all ones for inf and NaN, and only for them."""


@kernel()
def _finite_bits(x: NDArray[np.float64]) -> bool:
    bad = False
    for bits in x.view(np.uint64).flat:  # no early exit: the loop vectorises
        bad |= (bits & EXPONENT_BITS) == EXPONENT_BITS
    return not bad


def all_finite(x: NDArray[np.float64]) -> bool:
    """``np.isfinite(x).all()`` for a C-contiguous float64 ``x``, in one compiled pass.

    It reads the exponent bits and allocates nothing: measured 0.5 us against 4.0 us for one
    observation and 8.7 us against 22.6 us for 4096 (the check of every act and step call).
    """
    return bool(_finite_bits(x))


def brief(value: Any, limit: int = 80) -> str:
    """``repr(value)`` on one line, cut to about ``limit`` characters, for error messages."""
    try:
        text = " ".join(repr(value).split())
    except Exception:  # a hostile __repr__ must not hide the real error
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_bool(value: Any) -> bool:
    return isinstance(value, bool | np.bool_)


def is_integer(value: Any) -> bool:
    """Whether ``value`` is an ``int`` or a numpy integer (``bool`` is not)."""
    return isinstance(value, int | np.integer) and not _is_bool(value)


def _real_range(positive: bool, high: float, unit: str) -> str:
    """What :func:`real_number` accepts, in words: ``finite``, ``> 0 and finite``, ``in (0, 5]``."""
    suffix = f" [{unit}]" if unit else ""
    if math.isfinite(high):
        return (f"in (0, {high:g}]" if positive else f"finite and <= {high:g}") + suffix
    return ("> 0 and finite" if positive else "finite") + suffix


def real_number(
    name: str, value: Any, *, positive: bool = False, high: float = math.inf, unit: str = ""
) -> float:
    """``value`` as a finite float; ``positive`` also requires ``> 0``, ``high`` ``<= high``.

    Raises:
        ValueError: For a non-number (``str``, ``bool``, ``None``, arrays), NaN, inf or a value
            outside the range.
    """
    want = _real_range(positive, high, unit)
    if _is_bool(value) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be {want} (an int or float), got {brief(value)}")
    number = float(value)
    if not math.isfinite(number) or (positive and number <= 0.0) or number > high:
        raise ValueError(f"{name} must be {want}, got {brief(value)}")
    return number


def real_tuple(
    name: str,
    value: Any,
    length: int,
    *,
    positive: bool = False,
    high: float = math.inf,
    unit: str = "",
) -> tuple[float, ...]:
    """``value`` as a tuple of ``length`` floats, each checked as :func:`real_number`.

    A tuple, a list or a 1-D numeric array; a string (``"12"``), a mapping or a set is refused
    rather than iterated.

    Raises:
        ValueError: For another container, another length, or an entry out of range.
    """
    want = f"{length} numbers {_real_range(positive, high, unit)} (a tuple or list)"
    if isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype.kind in "iuf":
        entries: list[Any] = list(value)
    elif isinstance(value, list | tuple):
        entries = list(value)
    else:
        raise ValueError(f"{name} must be {want}, got {brief(value)}")
    if len(entries) != length:
        raise ValueError(f"{name} must be {want}, got {len(entries)} of them: {brief(value)}")
    return tuple(
        real_number(f"{name}[{i}]", v, positive=positive, high=high, unit=unit)
        for i, v in enumerate(entries)
    )


def text(name: str, value: Any, valid: Sequence[str] | None = None) -> str:
    """``value`` as a non-empty ``str``; with ``valid``, one of those.

    Raises:
        ValueError: For a non-string, an empty string or a string not in ``valid``.
    """
    choices = f"one of {', '.join(map(repr, valid))}" if valid is not None else "a non-empty str"
    if not isinstance(value, str) or not value or (valid is not None and value not in valid):
        raise ValueError(f"{name} must be {choices}, got {brief(value)}")
    return value


def boolean(name: str, value: Any) -> bool:
    """``value`` as a ``bool`` (numpy's too); ``0``, ``1`` and strings are refused.

    Raises:
        ValueError: For anything but True or False.
    """
    if not _is_bool(value):
        raise ValueError(f"{name} must be True or False, got {brief(value)}")
    return bool(value)


def integer(name: str, value: Any, low: int = 1, high: int = MAX_INT64) -> int:
    """``value`` as an ``int`` in ``[low, high]``; floats (even ``2.0``) and bools are refused.

    Raises:
        ValueError: For a non-integer or an integer outside ``[low, high]``.
    """
    want = f"an integer >= {low}" + (f" and <= {high}" if high < MAX_INT64 else "")
    if not is_integer(value):
        raise ValueError(f"{name} must be {want}, got {brief(value)}")
    number = int(value)
    if not low <= number <= high:
        raise ValueError(f"{name} must be {want}, got {number}")
    return number


def ascii_integer(text: str) -> int | None:
    """``text`` (spaces around allowed) as an ``int`` if it is ASCII digits only, else None.

    ``int()`` also takes ``+3``, ``1_0`` and other scripts' digits (``"٣"``); a flag does not.
    """
    text = text.strip()
    return int(text) if text.isascii() and text.isdigit() else None


def seed(name: str, value: Any) -> int | None:
    """A reset seed: ``None`` or an integer ``>= 0`` (numpy integers too; not floats or bools).

    Raises:
        ValueError: For anything else.
    """
    if value is None:
        return None
    if not is_integer(value) or int(value) < 0:
        raise ValueError(f"{name} must be None or an integer >= 0, got {brief(value)}")
    return int(value)


def seed_list(value: Any, n: int) -> list[int | None]:
    """Per-arm seeds from a vector env's ``reset(seed=...)``: s gives arm i the seed s + i.

    Every entry is checked before the caller restarts any arm, so a bad list changes nothing.

    Args:
        value: ``None``, one integer ``>= 0``, or a sequence (list, tuple, 1-D integer array)
            of ``n`` entries, each ``None`` or an integer ``>= 0``.
        n: Number of arms.

    Raises:
        ValueError: For a seed of another type, a negative seed or a list of another length.
    """
    if value is None:
        return [None] * n
    if is_integer(value):
        base = seed("reset(seed=...)", value)
        assert base is not None
        return [base + i for i in range(n)]
    if isinstance(value, np.ndarray):
        if value.ndim != 1 or value.dtype.kind not in "iuO":
            raise ValueError(
                f"reset(seed=...) must be an integer >= 0 or {n} of them (ints or None), "
                f"got an array of dtype {value.dtype} and shape {value.shape}"
            )
        entries: list[Any] = list(value)
    elif isinstance(value, list | tuple):
        entries = list(value)
    else:
        raise ValueError(
            f"reset(seed=...) must be None, an integer >= 0 or a list of {n} (ints or None), "
            f"got {brief(value)}"
        )
    if len(entries) != n:
        raise ValueError(f"reset(seed=...) needs {n} seeds, got {len(entries)}")
    return [seed(f"reset(seed=...)[{i}]", s) for i, s in enumerate(entries)]


def options(value: Any, valid: Sequence[str]) -> dict[str, Any]:
    """A copy of ``reset(options=...)``: ``None`` or a mapping with only the ``valid`` keys.

    Raises:
        ValueError: For a non-mapping or an unknown key.
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(f"reset(options=...) must be a dict or None, got {brief(value)}")
    out = dict(value)
    unknown = [key for key in out if key not in valid]
    if unknown:
        listed = ", ".join(repr(v) for v in valid)
        raise ValueError(f"unknown reset option(s) {sorted(map(str, unknown))}; valid: {listed}")
    return out


def float_array(name: str, value: Any, shape: tuple[int, ...], unit: str = "") -> NDArray[Any]:
    """``value`` as a finite float64 array of ``shape``: numbers only, no strings or bools.

    The conversion is the one of ``np.asarray(value, dtype=np.float64)`` for real inputs, so
    valid values are bit-identical.

    Raises:
        ValueError: For a non-numeric or complex dtype, another shape, NaN / inf entries, or a
            masked array with masked entries.
    """
    suffix = f" [{unit}]" if unit else ""
    if isinstance(value, np.ma.MaskedArray) and np.ma.is_masked(value):
        raise ValueError(
            f"{name} has masked entries (a numpy masked array), whose mask would be ignored; "
            "pass a plain array"
        )
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # e.g. ragged nested lists
        raise ValueError(
            f"{name} must be a numeric array of shape {shape}{suffix}: {exc}"
        ) from None
    if raw.dtype.kind not in "iuf":
        raise ValueError(
            f"{name} must be real numbers{suffix} (int or float), got dtype {raw.dtype}"
        )
    if raw.shape != shape:
        raise ValueError(f"{name} must have shape {shape}{suffix}, got shape {raw.shape}")
    x = np.ascontiguousarray(raw, dtype=np.float64)
    if not all_finite(x):
        raise ValueError(f"{name} must be finite{suffix}; {non_finite_entries(x, np.isfinite(x))}")
    return x


def non_finite_entries(x: NDArray[Any], finite: NDArray[np.bool_], limit: int = 5) -> str:
    """Describe the NaN / inf entries of ``x`` (``finite`` is ``np.isfinite(x)``) by index."""
    bad = np.argwhere(~finite)
    shown = ", ".join(
        f"{tuple(int(k) for k in index) if x.ndim != 1 else int(index[0])}={x[tuple(index)]}"
        for index in bad[:limit]
    )
    more = f" and {len(bad) - limit} more" if len(bad) > limit else ""
    return f"non-finite entries at {shown}{more}"
