"""The paper's controllers behind one batched interface, and their registry."""

from controllers.base import Controller
from controllers.hinf import (
    BETA0,
    DEFAULT_BOUNDS,
    PAPER_GAINS,
    AdaptiveLaw,
    DeadZoneBounds,
    HInfGains,
)
from controllers.registry import CONTROLLERS, make_controller

__all__ = [
    "BETA0",
    "CONTROLLERS",
    "DEFAULT_BOUNDS",
    "PAPER_GAINS",
    "AdaptiveLaw",
    "Controller",
    "DeadZoneBounds",
    "HInfGains",
    "make_controller",
]
