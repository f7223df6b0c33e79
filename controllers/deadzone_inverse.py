"""``hinf+dzi``: case 2 plus a classical, fixed dead-zone inverse (the hand-made baseline).

The inverse adds the midpoint of the (A4) bounds on the break points to the commanded torque,
by its sign: ``tau + b_r_mid`` for ``tau > 0``, ``tau + b_l_mid`` for ``tau < 0``, smoothed as
``tau + b * tanh(tau / smoothing)`` (0.2 N m by default; 0 gives the hard inverse, which
chatters at tau = 0). It is the obvious model-based compensator, so a table shows whether
learning beats it.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from dzarm.controllers.base import Controller, FloatArray
from dzarm.controllers.hinf import DEFAULT_BOUNDS, DeadZoneBounds

Q_ON, Q_B_R, Q_B_L, Q_SMOOTHING = 0, 1, 3, 5
"""Columns of the inverse's packed per-arm parameters (N, INVERSE_WIDTH): whether the arm has
an inverse (0.0 / 1.0), its break points b_r (2) and b_l (2) [N m], its smoothing [N m]."""
INVERSE_WIDTH = 6


@numba.njit(cache=True)
def inverse_kernel(tau, q):  # pragma: no cover
    """Pre-compensate the torques ``tau`` (N, 2) in place, arm i by its parameters ``q[i]``.

    ``tau + b_r`` for ``tau > 0``, ``tau + b_l`` for ``tau < 0`` (smoothing 0), else
    ``tau + b tanh(tau / smoothing)`` with b = b_r or -b_l by the sign of the ramp. Arms with
    ``q[i, Q_ON] == 0`` are left as they are.
    """
    for i in range(tau.shape[0]):
        if q[i, Q_ON] == 0.0:
            continue
        w = q[i, Q_SMOOTHING]
        for j in range(2):
            x, b_r, b_l = tau[i, j], q[i, Q_B_R + j], q[i, Q_B_L + j]
            if w == 0.0:
                tau[i, j] = x + (b_r if x > 0.0 else (b_l if x < 0.0 else 0.0))
            else:
                ramp = np.tanh(x / w)
                tau[i, j] = x + (b_r if ramp > 0.0 else -b_l) * ramp


class DeadZoneInverse(Controller):
    """A controller followed by a fixed dead-zone inverse at the bounds' midpoints.

    Args:
        base: The controller whose torque is pre-compensated.
        bounds: A4 bounds; the inverse uses the midpoints of their break-point intervals.
        smoothing: Width of the tanh blend around tau = 0 [N m], >= 0 (0: hard inverse).
        name: Registry name.
    """

    def __init__(self, base: Controller, bounds: DeadZoneBounds = DEFAULT_BOUNDS,
                 smoothing: float = 0.2, name: str = "hinf+dzi") -> None:  # fmt: skip
        super().__init__(base.dt)
        if not smoothing >= 0.0:
            raise ValueError(f"DeadZoneInverse.smoothing must be >= 0 [N m], got {smoothing!r}")
        self.smoothing = float(smoothing)
        self.base = base
        self.bounds = bounds
        self.name = name
        self.b_r = 0.5 * (np.asarray(bounds.b_r_min) + np.asarray(bounds.b_r_max))
        self.b_l = 0.5 * (np.asarray(bounds.b_l_min) + np.asarray(bounds.b_l_max))
        self.parameters = np.concatenate([[1.0], self.b_r, self.b_l, [self.smoothing]])
        """One arm's packed parameters, (INVERSE_WIDTH,) (columns ``Q_*``)."""
        self._q = np.zeros((0, INVERSE_WIDTH))

    @property
    def beta0(self) -> FloatArray:
        """The nominal model of the base controller."""
        return np.asarray(getattr(self.base, "beta0"))  # noqa: B009

    def reset(self, num_arms: int = 1) -> None:
        """Reset the base controller."""
        self.base.reset(num_arms)
        self.num_arms = num_arms
        self._q = np.tile(self.parameters, (num_arms, 1))

    def reset_arms(self, mask: Any) -> None:
        """Reset the base controller's arms in ``mask``."""
        self.base.reset_arms(mask)

    def _act(self, obs: FloatArray) -> FloatArray:
        tau = np.array(self.base._act_checked(obs), dtype=np.float64)  # obs checked by act
        inverse_kernel(tau, self._q)
        return tau

    def estimates(self) -> dict[str, FloatArray]:
        """The base controller's estimates."""
        return self.base.estimates()

    def describe(self) -> dict[str, Any]:
        """The base controller and the inverse's break points."""
        return {**super().describe(), "base": self.base.describe(),
                "b_r": self.b_r.tolist(), "b_l": self.b_l.tolist()}  # fmt: skip
