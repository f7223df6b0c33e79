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


@numba.njit(cache=True)
def _add_break_points(tau, ramp, b_r, b_l, out):  # pragma: no cover
    """``out = tau + where(ramp > 0, b_r, -b_l) * ramp``, element by element (N, 2).

    The same two IEEE operations per entry as the numpy expression, without its temporaries.
    """
    for i in range(tau.shape[0]):
        for j in range(2):
            r = ramp[i, j]
            b = b_r[j] if r > 0.0 else -b_l[j]
            out[i, j] = tau[i, j] + b * r


def pre_compensate(
    tau: FloatArray, b_r: FloatArray, b_l: FloatArray, smoothing: float
) -> FloatArray:
    """The inverse's command for torques ``tau`` (N, 2).

    ``tau + b_r`` (tau > 0), ``tau + b_l`` (tau < 0) for ``smoothing == 0``, else
    ``tau + b tanh(tau / smoothing)`` with b = b_r or -b_l. numpy's tanh is element-wise: an
    arm's command does not depend on the arms beside it.
    """
    if smoothing == 0.0:
        return tau + np.where(tau > 0.0, b_r, np.where(tau < 0.0, b_l, 0.0))
    ramp = np.tanh(tau / smoothing)  # numpy's tanh (numba's libm tanh rounds differently)
    out = np.empty_like(ramp)
    _add_break_points(np.ascontiguousarray(tau), ramp, b_r, b_l, out)
    return out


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

    def _act(self, obs: FloatArray) -> FloatArray:
        tau = self.base._act_checked(obs)  # obs was checked by this controller's act
        return pre_compensate(tau, self.b_r, self.b_l, self.smoothing)

    def estimates(self) -> dict[str, FloatArray]:
        """The base controller's estimates."""
        return self.base.estimates()

    def describe(self) -> dict[str, Any]:
        """The base controller and the inverse's break points."""
        return {**super().describe(), "base": self.base.describe(),
                "b_r": self.b_r.tolist(), "b_l": self.b_l.tolist()}  # fmt: skip
