"""Controllers by name: one registry for the CLI, the harness and the RL code.

A spec is ``NAME`` or ``NAME:ARGUMENT`` (e.g. ``residual:runs/x/best_model.safetensors``), or a
user's controller by import path, ``MODULE:FACTORY`` (``my_ctrl:PD``,
:mod:`dzarm.controllers.import_path`), when ``MODULE`` is no registered name.
The analytic laws are registered here. Higher layers add their own controllers with
:func:`register_controller` when they are imported; installed packages do the same through
the ``dzarm.controllers`` entry-point group, which is loaded the first time a name is missing
(this project's ``dzarm.train`` registers ``residual`` that way, so the paper's laws never
import torch).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points

from dzarm.controllers import import_path
from dzarm.controllers.adaptive_inverse import AdaptiveInverse
from dzarm.controllers.base import Controller, control_period_argument
from dzarm.controllers.deadzone_inverse import DeadZoneInverse
from dzarm.controllers.hinf import DEFAULT_BOUNDS, FAST_MODE_LIMIT, AdaptiveLaw
from dzarm.controllers.oracle import make_oracle
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD

PLUGIN_GROUP = "dzarm.controllers"
"""Entry-point group of packages that register controllers when imported."""

Factory = Callable[[float, str | None], Controller]
"""Builds a controller from the control period [s] and the spec's argument (or None)."""


@dataclass(frozen=True)
class ControllerEntry:
    """A registered controller: how to build it and one line saying what it is.

    Attributes:
        factory: ``factory(control_period, argument)`` builds the controller.
        description: One line for ``--help`` and the README.
        learned: Whether it is a trained policy (the benchmarks time only the analytic ones).
        argument: What ``NAME:ARGUMENT`` means (e.g. ``"PATH.safetensors"``), or None.
        check: Raises ``ValueError`` for a bad argument before anything is built or run.
        privileged: Whether it reads the episode's true plant (``oracle``): an upper anchor,
            never a baseline. Must agree with the built controller's ``privileged``.
    """

    factory: Factory
    description: str
    learned: bool = False
    argument: str | None = None
    check: Callable[[str], None] | None = None
    privileged: bool = False


def _law(**switches: object) -> Factory:
    return lambda period, _: AdaptiveLaw(control_period=period, **switches)  # type: ignore[arg-type]


CONTROLLERS: dict[str, ControllerEntry] = {
    "hinf": ControllerEntry(
        _law(name="hinf"),
        "Proposed adaptive H-inf law, case 2 (eqs. 26-31, v of eq. 39), paper-exact",
    ),
    "hinf-proj": ControllerEntry(
        _law(bounds=DEFAULT_BOUNDS, fast_mode=FAST_MODE_LIMIT, name="hinf-proj"),
        "Case 2 with beta_a projected onto the A4 interval [kbar/mu_max-1, kbar/mu_min-1], "
        "beta_a2 also below the ceiling that keeps the sampled fast mode stable",
    ),
    "case1": ControllerEntry(
        _law(use_v=False, adapt_input_gain=False, name="case1"),
        "Uncompensated law, case 1 (eq. 50): dead-zone treated as a disturbance",
    ),
    "case1+v": ControllerEntry(
        _law(use_v=True, adapt_input_gain=False, name="case1+v"),
        "Ablation: case 1 plus v = -1/2 R^-1 s, without input-gain adaptation",
    ),
    "hinf+dzi": ControllerEntry(
        lambda period, _: DeadZoneInverse(
            AdaptiveLaw(
                bounds=DEFAULT_BOUNDS,
                fast_mode=FAST_MODE_LIMIT,
                control_period=period,
                name="hinf-proj",
            )
        ),
        "hinf-proj plus a fixed dead-zone inverse at the midpoints of the A4 break-point bounds",
    ),
    "hinf+adzi": ControllerEntry(
        lambda period, _: AdaptiveInverse(control_period=period),
        "hinf-proj (beta_a pinned behind the inverse) plus an adaptive dead-zone inverse: slope "
        "and break points estimated online, projected onto the A4 bounds",
    ),
    "oracle": ControllerEntry(
        lambda period, _: make_oracle(period),
        "PRIVILEGED (reads the true dead-zone): hinf-proj plus the exact inverse of the "
        "episode's true dead-zone (beta_a pinned at its ideal value behind it); the score's "
        "upper anchor, never a baseline to beat",
        privileged=True,
    ),
}
"""The registry. Entries of plugins appear once they are loaded (:func:`controller_names`)."""

_plugins_loaded = False


def register_controller(name: str, entry: ControllerEntry, *, replace: bool = False) -> None:
    """Add ``entry`` to the registry under ``name``.

    Raises:
        ValueError: If ``name`` is malformed, or taken and ``replace`` is False.
    """
    if not name or ":" in name or "," in name or name != name.strip():
        raise ValueError(f"a controller name must be non-empty, without ':' or ',', got {name!r}")
    if name in CONTROLLERS and not replace:
        raise ValueError(f"controller {name!r} is already registered")
    CONTROLLERS[name] = entry


def load_plugins() -> None:
    """Import every package of the ``dzarm.controllers`` entry-point group, once."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for plugin in entry_points(group=PLUGIN_GROUP):
        plugin.load()


def controller_names() -> list[str]:
    """Every registered name, plugins included."""
    load_plugins()
    return list(CONTROLLERS)


def is_import_path(spec: str) -> bool:
    """Whether ``spec`` is ``MODULE:FACTORY``: it has a ``:`` and names no registered controller."""
    name, sep, _ = spec.partition(":")
    if not sep:
        return False
    if name not in CONTROLLERS:
        load_plugins()
    return name not in CONTROLLERS


def check_spec(spec: str) -> None:
    """Check a spec as the CLI reads it: a registered ``NAME[:ARGUMENT]`` or ``MODULE:FACTORY``.

    A ``MODULE:FACTORY`` is imported and its factory looked up, not called.

    Raises:
        ValueError: One line saying what is wrong.
    """
    if is_import_path(spec):
        import_path.load_factory(spec)
    else:
        parse_spec(spec)


def parse_spec(spec: str) -> tuple[str, str | None]:
    """Split ``NAME[:ARGUMENT]`` and check it against the registry (plugins included).

    Raises:
        ValueError: For an unknown name, or an argument the controller does not take.
    """
    name, sep, argument = spec.partition(":")
    if name not in CONTROLLERS:
        load_plugins()
    entry = CONTROLLERS.get(name)
    if entry is None:
        raise ValueError(
            f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}, or a controller of "
            "your own as MODULE:FACTORY (e.g. my_ctrl:PD)"
        )
    if sep and entry.argument is None:
        raise ValueError(f"controller {name!r} takes no argument, got {spec!r}")
    if sep and not argument:
        raise ValueError(f"empty argument in {spec!r}; use {name}:{entry.argument}")
    if sep and entry.check is not None:
        entry.check(argument)
    return name, (argument if sep else None)


def make_controller(
    name: str, control_period: float = DEFAULT_CONTROL_PERIOD, *, dt: float | None = None
) -> Controller:
    """Build the controller of spec ``name`` at a control period [s].

    ``name`` is ``NAME``, ``NAME:ARGUMENT`` or ``MODULE:FACTORY`` (called as
    ``FACTORY(control_period=control_period)``, :mod:`dzarm.controllers.import_path`). ``dt`` is
    the deprecated name of ``control_period`` [s].
    """
    period = control_period_argument(control_period, dt, "make_controller")
    if is_import_path(name):
        return import_path.build(name, period)
    key, argument = parse_spec(name)
    return CONTROLLERS[key].factory(period, argument)
