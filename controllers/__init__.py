"""The paper's controllers behind one batched interface, and their registry.

This layer imports only :mod:`dzarm.envs` (the nominal model, the observation layout). Learned
controllers live in :mod:`dzarm.train` and add themselves through :func:`register_controller`.
"""

from dzarm.controllers.adaptive_inverse import AdaptiveInverse, InverseGains
from dzarm.controllers.base import Controller
from dzarm.controllers.hinf import (
    BETA0,
    DEFAULT_BOUNDS,
    FAST_MODE_LIMIT,
    PAPER_GAINS,
    AdaptiveLaw,
    DeadZoneBounds,
    FastModeLimit,
    HInfGains,
)
from dzarm.controllers.oracle import Oracle
from dzarm.controllers.registry import (
    CONTROLLERS,
    ControllerEntry,
    check_spec,
    controller_names,
    make_controller,
    parse_spec,
    register_controller,
)

__all__ = [
    "BETA0",
    "CONTROLLERS",
    "DEFAULT_BOUNDS",
    "FAST_MODE_LIMIT",
    "PAPER_GAINS",
    "AdaptiveInverse",
    "AdaptiveLaw",
    "Controller",
    "ControllerEntry",
    "DeadZoneBounds",
    "FastModeLimit",
    "HInfGains",
    "InverseGains",
    "Oracle",
    "check_spec",
    "controller_names",
    "make_controller",
    "parse_spec",
    "register_controller",
]
