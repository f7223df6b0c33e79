"""Controllers by name: one registry for the CLI, the harness and the RL code."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from controllers.base import Controller
from controllers.deadzone_inverse import DeadZoneInverse
from controllers.hinf import DEFAULT_BOUNDS, AdaptiveLaw


@dataclass(frozen=True)
class ControllerEntry:
    """A registered controller: how to build it and one line saying what it is."""

    factory: Callable[[float], Controller]
    description: str
    learned: bool = False
    """Whether it is a trained policy (the benchmarks time only the analytic ones)."""


CONTROLLERS: dict[str, ControllerEntry] = {
    "hinf": ControllerEntry(
        lambda dt: AdaptiveLaw(dt=dt, name="hinf"),
        "Proposed adaptive H-inf law, case 2 (eqs. 26-31, v of eq. 39), paper-exact",
    ),
    "hinf-proj": ControllerEntry(
        lambda dt: AdaptiveLaw(bounds=DEFAULT_BOUNDS, dt=dt, name="hinf-proj"),
        "Case 2 with beta_a projected onto the A4 interval [kbar/mu_max-1, kbar/mu_min-1]",
    ),
    "case1": ControllerEntry(
        lambda dt: AdaptiveLaw(use_v=False, adapt_input_gain=False, dt=dt, name="case1"),
        "Uncompensated law, case 1 (eq. 50): dead-zone treated as a disturbance",
    ),
    "case1+v": ControllerEntry(
        lambda dt: AdaptiveLaw(use_v=True, adapt_input_gain=False, dt=dt, name="case1+v"),
        "Ablation: case 1 plus v = -1/2 R^-1 s, without input-gain adaptation",
    ),
    "hinf+dzi": ControllerEntry(
        lambda dt: DeadZoneInverse(AdaptiveLaw(bounds=DEFAULT_BOUNDS, dt=dt, name="hinf-proj")),
        "hinf-proj plus a fixed dead-zone inverse at the midpoints of the A4 break-point bounds",
    ),
    "residual": ControllerEntry(
        lambda dt: _load_residual(dt),
        "The shipped residual PPO policy on top of hinf-proj (train/policies/residual.zip)",
        learned=True,
    ),
}

SHIPPED_POLICY = Path(__file__).resolve().parent.parent / "train" / "policies" / "residual.zip"
"""The pretrained residual policy that ``residual`` loads; its recipe is next to it."""


def _load_residual(dt: float) -> Controller:
    from train.policy import load_residual_controller

    return load_residual_controller(SHIPPED_POLICY, dt=dt)


def make_controller(name: str, dt: float = 5e-4) -> Controller:
    """Build the registered controller ``name`` for control period ``dt`` [s]."""
    try:
        entry = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}") from None
    return entry.factory(dt)
