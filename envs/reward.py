"""The per-control-step tracking reward (docs/model.md §7) and the lost-tracking bound."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dzarm.envs.arrays import FloatArray
from dzarm.envs.validation import brief, real_number

LOST_TRACKING = 0.5
"""A true joint error |theta_j - theta_d_j| above this [rad], on either joint at a control
step, is lost tracking: the task envs (the residual env, the Track task) end the episode there
(terminated). Far below divergence (2 pi rad), far above any error a working controller
makes (about 1 mrad on ``paper``); the reward there is below 0.02 a step (docs/model.md §7)."""


@dataclass(frozen=True)
class RewardParams:
    """The per-control-step tracking reward, in [0, 1] (docs/model.md §7).

    ``r = mean_k 1 / (1 + e^2 / s_k^2) * (1 - torque_weight * min(1, u^2))`` with
    ``e^2 = (e1^2 + e2^2) / 2`` the mean squared true joint error, ``s_k`` the
    ``error_scales`` and ``u^2 = (tau1^2 + tau2^2) / (2 torque_scale^2)`` of the commanded
    torque. One Cauchy tolerance per decade of error, so the reward moves by about 1 /
    len(error_scales) per decade, from far off the reference (0.3 rad: 0.025) down to
    sub-milliradian errors (1 mrad: 0.63, 0.1 mrad: 0.87). It is never negative, so no
    episode scores more by ending early: a crash earns 0 for every step it skips.

    Attributes:
        error_scales: Joint errors at which each tolerance halves [rad], each > 0.
        torque_scale: Torque normaliser [N m], > 0 (the Track task's actuator limit).
        torque_weight: Weight of the torque factor, in [0, 1].
    """

    error_scales: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1)
    torque_scale: float = 20.0
    torque_weight: float = 0.1

    def __post_init__(self) -> None:
        scales = self.error_scales
        if not isinstance(scales, (tuple, list)) or not 1 <= len(scales) <= 8:
            raise ValueError(
                f"RewardParams.error_scales must be 1 to 8 errors [rad], got {brief(scales)}"
            )
        value = tuple(real_number("RewardParams.error_scales", s, positive=True) for s in scales)
        object.__setattr__(self, "error_scales", value)
        torque = real_number("RewardParams.torque_scale", self.torque_scale, positive=True)
        object.__setattr__(self, "torque_scale", torque)
        weight = real_number("RewardParams.torque_weight", self.torque_weight)
        if not 0.0 <= weight <= 1.0:
            raise ValueError(
                f"RewardParams.torque_weight must be in [0, 1], got {brief(self.torque_weight)}"
            )
        object.__setattr__(self, "torque_weight", weight)

    @property
    def inverse_squares(self) -> FloatArray:
        """``1 / s_k^2`` for the kernel."""
        return np.array([1.0 / s**2 for s in self.error_scales])


def lost_tracking_reward(params: RewardParams, limit: float = LOST_TRACKING) -> float:
    """A reward above which no step has lost tracking (an error above ``limit`` [rad]).

    Lost tracking, |e_j| > ``limit`` on a joint, means a mean squared error
    ``e^2 = (e1^2 + e2^2) / 2`` above ``limit^2 / 2``, so (the reward falls with the error and
    the torque factor is at most 1) a reward below the error tolerance there; with a margin
    for the kernel's rounding.
    """
    e_sq = limit**2 / 2.0
    tolerance = np.mean([1.0 / (1.0 + e_sq / s**2) for s in params.error_scales])
    return float(tolerance) * (1.0 + 1e-9)
