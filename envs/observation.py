"""The env's observation layout, in one place.

``obs = [theta (2), dtheta (2), theta_d (2), dtheta_d (2), ddtheta_d (2)]``: the measured
state [rad, rad/s], then the reference (eq. 49, or the episode's own: docs/model.md §2) and
its two time derivatives [rad, rad/s, rad/s^2]. Joint j of block B is entry ``B + j``. The
integer offsets are plain module constants, so numba kernels compile them in; numpy code uses
:func:`split`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

THETA = 0
"""Offset of the measured joint angles [rad]."""
DTHETA = 2
"""Offset of the measured joint rates [rad/s]."""
THETA_D = 4
"""Offset of the reference angles theta_d [rad]."""
DTHETA_D = 6
"""Offset of the reference rates [rad/s]."""
DDTHETA_D = 8
"""Offset of the reference accelerations [rad/s^2]."""
OBS_DIM = 10
"""Length of one observation."""
MEASURED = slice(THETA, DTHETA + 2)
"""The entries that sensor noise touches (theta and dtheta)."""
NAMES = tuple(
    f"{block}{j}"
    for block in ("theta", "dtheta", "theta_d", "dtheta_d", "ddtheta_d")
    for j in (1, 2)
)
"""The name of each entry, in order (``theta1``, ``theta2``, ``dtheta1``, ...), for messages."""


class Observation(NamedTuple):
    """Views of the five per-joint blocks of observations with any leading batch shape."""

    theta: NDArray[np.float64]
    dtheta: NDArray[np.float64]
    theta_d: NDArray[np.float64]
    dtheta_d: NDArray[np.float64]
    ddtheta_d: NDArray[np.float64]

    @property
    def error(self) -> NDArray[np.float64]:
        """Measured tracking error e = theta - theta_d [rad]."""
        return self.theta - self.theta_d

    @property
    def rate_error(self) -> NDArray[np.float64]:
        """Measured rate error de = dtheta - dtheta_d [rad/s]."""
        return self.dtheta - self.dtheta_d


def split(obs: NDArray[np.float64]) -> Observation:
    """Name the blocks of ``obs`` (shape ``(..., OBS_DIM)``); the parts are views, not copies."""
    if obs.shape[-1:] != (OBS_DIM,):
        raise ValueError(f"observation must have a last axis of {OBS_DIM}, got shape {obs.shape}")
    return Observation(
        *(obs[..., k : k + 2] for k in (THETA, DTHETA, THETA_D, DTHETA_D, DDTHETA_D))
    )


def observation_space() -> spaces.Box[np.float64]:
    """The env's observation space: ``Box(-inf, inf, (OBS_DIM,), float64)``."""
    return spaces.Box(-np.inf, np.inf, (OBS_DIM,), dtype=np.float64)


def action_space(torque_limit: tuple[float, float]) -> spaces.Box[np.float64]:
    """The env's action space: commanded torques in ``[-limit, limit]`` per joint [N m]."""
    limit = np.asarray(torque_limit, dtype=np.float64)
    return spaces.Box(-limit, limit, dtype=np.float64)
