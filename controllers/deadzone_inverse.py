"""``hinf+dzi``: case 2 plus a classical, fixed dead-zone inverse (the hand-made baseline).

The inverse adds the midpoint of the (A4) bounds on the break points to the commanded torque,
by its sign: ``tau + b_r_mid`` for ``tau > 0``, ``tau + b_l_mid`` for ``tau < 0``, smoothed as
``tau + b * tanh(tau / smoothing)`` (0.2 N m by default; 0 gives the hard inverse, which
chatters at tau = 0). It is the obvious model-based compensator, so a table shows whether
learning beats it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba.extending import register_jitable

from dzarm.controllers.base import Controller
from dzarm.controllers.hinf import DEFAULT_BOUNDS, DeadZoneBounds
from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel


@register_jitable
def inverse_terms(tau, b_r, b_l, smoothing):
    """One joint's command of the inverse (:func:`pre_compensate`).

    ``tau + b_r`` (tau > 0), ``tau + b_l`` (tau < 0), ``tau`` at 0 for ``smoothing == 0``;
    else ``tau + b tanh(tau / smoothing)`` with b = b_r or -b_l.
    """
    if smoothing == 0.0:
        if tau > 0.0:
            return tau + b_r
        if tau < 0.0:
            return tau + b_l
        return tau + 0.0
    ramp = np.tanh(tau / smoothing)
    return tau + (b_r if ramp > 0.0 else -b_l) * ramp


@kernel()
def pre_compensate_kernel(tau, b_r, b_l, smoothing, out):  # pragma: no cover
    """:func:`inverse_terms` of every entry of ``tau`` (N, 2) into ``out``."""
    for i in range(tau.shape[0]):
        for j in range(2):
            out[i, j] = inverse_terms(tau[i, j], b_r[j], b_l[j], smoothing)


def pre_compensate(
    tau: FloatArray, b_r: FloatArray, b_l: FloatArray, smoothing: float
) -> FloatArray:
    """The inverse's command for torques ``tau`` (N, 2).

    ``tau + b_r`` (tau > 0), ``tau + b_l`` (tau < 0) for ``smoothing == 0``, else
    ``tau + b tanh(tau / smoothing)`` with b = b_r or -b_l, entry by entry
    (:func:`inverse_terms`, compiled: the C library's tanh, the same on every CPU, where numpy's
    tanh takes a SIMD path that rounds differently on CPUs with AVX-512). An arm's command does
    not depend on the arms beside it.
    """
    x = np.ascontiguousarray(tau, dtype=np.float64)
    out = np.empty_like(x)
    pre_compensate_kernel(
        x,
        np.asarray(b_r, dtype=np.float64),
        np.asarray(b_l, dtype=np.float64),
        float(smoothing),
        out,
    )
    return out


class DeadZoneInverse(Controller):
    """A controller followed by a fixed dead-zone inverse at the bounds' midpoints.

    Args:
        base: The controller whose torque is pre-compensated.
        bounds: A4 bounds; the inverse uses the midpoints of their break-point intervals.
        smoothing: Width of the tanh blend around tau = 0 [N m], >= 0 (0: hard inverse).
        name: Registry name.
    """

    def __init__(
        self,
        base: Controller,
        bounds: DeadZoneBounds = DEFAULT_BOUNDS,
        smoothing: float = 0.2,
        name: str = "hinf+dzi",
    ) -> None:
        super().__init__(base.control_period)
        if not smoothing >= 0.0:
            raise ValueError(f"DeadZoneInverse.smoothing must be >= 0 [N m], got {smoothing!r}")
        self.smoothing = float(smoothing)
        self.base = base
        self.bounds = bounds
        self.name = name
        self.b_r = 0.5 * (np.asarray(bounds.b_r_min) + np.asarray(bounds.b_r_max))
        self.b_l = 0.5 * (np.asarray(bounds.b_l_min) + np.asarray(bounds.b_l_max))

    @property
    def beta0(self) -> FloatArray:
        """The nominal model of the base controller."""
        return np.asarray(getattr(self.base, "beta0"))  # noqa: B009

    def reset(self, num_arms: int = 1) -> None:
        """Reset the base controller."""
        self.base.reset(num_arms)
        self.num_arms = num_arms

    def reset_arms(self, mask: Any) -> None:
        """Reset the base controller's arms in ``mask``."""
        self.base.reset_arms(mask)

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """The base controller's torques, pre-compensated by the fixed inverse."""
        tau = self.base._act_checked(obs)  # obs was checked by this controller's act
        return pre_compensate(tau, self.b_r, self.b_l, self.smoothing)

    def estimates(self) -> dict[str, FloatArray]:
        """The base controller's estimates."""
        return self.base.estimates()

    def describe(self) -> dict[str, Any]:
        """The base controller and the inverse's break points."""
        return {
            **super().describe(),
            "base": self.base.describe(),
            "b_r": self.b_r.tolist(),
            "b_l": self.b_l.tolist(),
        }
