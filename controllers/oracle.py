"""``oracle``: PRIVILEGED. ``hinf-proj`` followed by the exact inverse of the TRUE dead-zone.

It reads each episode's true dead-zone (:meth:`Oracle.set_truths`; the harness hands it only to
controllers whose :attr:`~dzarm.controllers.Controller.privileged` is True), so it is an upper
anchor, the 100 of the normalised score (:mod:`dzarm.eval.score`), and never a baseline to
beat: no controller that sees only the observation can know the break points and slopes.

The inverse (docs/model.md §3). Eq. 10 is ``D(v) = mu_r (v - b_r)`` for ``v > b_r``, 0 inside
``[b_l, b_r]``, ``mu_l (v - b_l)`` for ``v < b_l``. For a wanted applied torque ``u``, the
command ``v = u / mu_r + b_r`` (``u > 0``), ``u / mu_l + b_l`` (``u < 0``), 0 (``u = 0``)
gives ``D(v) = u`` exactly: it is the right inverse of D.

The wanted applied torque. The paper's law (eq. 26) commands ``tau = -(1 + beta_a) tau0 /
kbar`` for a plant whose input is ``K tau + w`` (eq. 24): with the ideal ``1 + beta_a =
kbar / mu`` the applied torque ``K tau`` is ``-tau0``, and ``beta_a`` adapts because mu is
unknown. Behind the exact inverse the plant's input is ``u`` itself (slope 1, no dead-zone
remainder w), so the wanted torque is ``u = -tau0`` and the ideal ``beta_a = kbar - 1`` is
known. The base is therefore ``hinf-proj`` with the A4 slope bounds of the inverted plant,
``mu in [1, 1]`` (:data:`INVERTED_BOUNDS`): its projection pins ``beta_a`` at that ideal
value, so its torque is ``-tau0`` for any kbar (with the paper's ``kbar = 1``, ``beta_a = 0``:
the law of ``case1+v``), and ``e_beta`` still adapts to the unknown arm.

Measured (``paper`` and the ``test`` scenarios, seeds 0-4, steady-state RMS error, mean over
joints and seeds): 0.0029 mrad on ``paper`` against 0.45 for ``hinf-proj``. The simpler
"hinf-proj's own torque as the wanted torque" (``beta_a`` still adapting in the default
interval [-0.167, 0.429]) reaches 0.0026 mrad on ``paper`` but diverges on 4 of 5
``test-sensor-noise`` seeds: the noise drives ``beta_a`` to its upper bound, and with no
dead band left to absorb it the loop gain 1.43 is past what the 2 kHz loop tolerates.
Narrowing that interval trades noise robustness for lower errors under a payload or a
disturbance (an adaptive gain, not an input-gain estimate); the pinned ``beta_a`` is the
value the truth implies.

Why the inverse is hard (no smoothing around ``u = 0``). The command jumps from ``b_l`` to
``b_r`` when u changes sign, but the applied torque ``D(v) = u`` does not jump: the dead-zone
removes exactly the jump the inverse adds, so the plant sees the base law's continuous torque.
A smoothing (``u / mu + b tanh(u / w)``, as ``hinf+dzi`` does for its guessed break points)
only creates a band ``|u| < w`` where ``D(v) != u``, a small dead-zone of its own. Measured:
the hard inverse has the lowest error or one within 1 % of it on every scenario above (on
``paper``: 0.0029 mrad hard, 0.0038 with w = 0.05 N m, 0.040 with w = 0.2 N m), and
smoothing does not change the noise behaviour. ``smoothing`` stays as an option for that
comparison.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from dzarm.controllers.base import Controller
from dzarm.controllers.hinf import AdaptiveLaw, DeadZoneBounds
from dzarm.envs.arrays import FloatArray
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD, DeadZoneParams, Truth

INVERTED_BOUNDS = DeadZoneBounds(mu_min=(1.0, 1.0), mu_max=(1.0, 1.0))
"""The A4 bounds of the plant behind the exact inverse: slope exactly 1 (the break points are
not used by the law). ``hinf-proj`` with them projects beta_a onto ``kbar - 1``."""


def exact_inverse(u: Any, deadzone: FloatArray) -> FloatArray:
    """The command ``v`` with ``D(v) = u`` for the dead-zones ``deadzone`` (the hard inverse).

    Args:
        u: Wanted applied torque [N m], (N, 2) (or anything that broadcasts to it).
        deadzone: Packed dead-zones (rows b_r, b_l, mu_r, mu_l, as
            :meth:`DeadZoneParams.as_array`), (N, 4, 2) or (4, 2).

    Returns:
        ``u / mu_r + b_r`` where ``u > 0``, ``u / mu_l + b_l`` where ``u < 0``, 0 where
        ``u == 0``.
    """
    u = np.asarray(u, dtype=np.float64)
    dz = np.asarray(deadzone, dtype=np.float64)
    b_r, b_l, mu_r, mu_l = dz[..., 0, :], dz[..., 1, :], dz[..., 2, :], dz[..., 3, :]
    return np.where(u > 0.0, u / mu_r + b_r, np.where(u < 0.0, u / mu_l + b_l, 0.0))


def smooth_inverse(u: Any, deadzone: FloatArray, smoothing: float) -> FloatArray:
    """``u / mu + b tanh(u / smoothing)`` by the sign of u: the exact inverse for |u| >> smoothing.

    ``smoothing`` [N m] > 0; :func:`exact_inverse` is its limit for ``smoothing -> 0``.
    """
    u = np.asarray(u, dtype=np.float64)
    dz = np.asarray(deadzone, dtype=np.float64)
    b_r, b_l, mu_r, mu_l = dz[..., 0, :], dz[..., 1, :], dz[..., 2, :], dz[..., 3, :]
    ramp = np.tanh(u / smoothing)
    positive = u > 0.0
    return np.where(positive, u / mu_r, u / mu_l) + np.where(positive, b_r, -b_l) * ramp


def make_oracle(control_period: float = DEFAULT_CONTROL_PERIOD, smoothing: float = 0.0) -> Oracle:
    """The registered ``oracle``: :data:`INVERTED_BOUNDS` ``hinf-proj`` + the exact inverse."""
    base = AdaptiveLaw(
        bounds=INVERTED_BOUNDS, control_period=control_period, name="hinf-proj[mu=1]"
    )
    return Oracle(base, smoothing=smoothing)


class Oracle(Controller):
    """PRIVILEGED: a base controller followed by the exact inverse of the true dead-zone.

    Call :meth:`set_truths` after every :meth:`reset` (the harness does); ``act`` before that
    raises a ``RuntimeError``.

    Args:
        base: The controller whose torque is the wanted applied torque (the registered
            ``oracle``: ``hinf-proj`` with :data:`INVERTED_BOUNDS`, :func:`make_oracle`).
        smoothing: 0 for the exact (hard) inverse, the default and the registered ``oracle``;
            > 0 [N m] blends it over ``|u| < smoothing`` (:func:`smooth_inverse`).
        name: Registry name.
    """

    privileged: ClassVar[bool] = True

    def __init__(self, base: Controller, smoothing: float = 0.0, name: str = "oracle") -> None:
        super().__init__(base.control_period)
        if not smoothing >= 0.0:
            raise ValueError(f"Oracle.smoothing must be >= 0 [N m], got {smoothing!r}")
        if base.privileged:
            raise ValueError("Oracle's base must not be privileged (it would not be told)")
        self.base = base
        self.smoothing = float(smoothing)
        self.name = name
        self.deadzone = np.zeros((0, 4, 2))
        """The true dead-zone of each arm, (N, 4, 2), rows b_r, b_l, mu_r, mu_l."""
        self._told = np.zeros(0, dtype=bool)

    @property
    def beta0(self) -> FloatArray:
        """The nominal model of the base controller."""
        return np.asarray(getattr(self.base, "beta0"))  # noqa: B009

    def reset(self, num_arms: int = 1) -> None:
        """Reset the base controller; the truths are forgotten (new episodes, new plants)."""
        self.base.reset(num_arms)
        self.num_arms = num_arms
        self.deadzone = np.zeros((num_arms, 4, 2))
        self._told = np.zeros(num_arms, dtype=bool)

    def reset_arms(self, mask: Any) -> None:
        """Reset the base controller's arms in ``mask`` and forget their truths."""
        self.base.reset_arms(mask)
        self._told[np.asarray(mask, dtype=bool)] = False

    def set_truths(self, truths: Sequence[Truth]) -> None:
        """Read each arm's true dead-zone, one :class:`Truth` per arm (after ``reset``).

        Raises:
            ValueError: For a number of truths other than the arms reset for, or an entry
                that is not a ``Truth``.
        """
        truths = list(truths)
        if len(truths) != self.num_arms:
            raise ValueError(
                f"{self.name} was reset for {self.num_arms} arm(s) but got {len(truths)} "
                "truth(s); call reset(n) then set_truths with one Truth per arm"
            )
        for i, truth in enumerate(truths):
            if not isinstance(truth, Truth) or not isinstance(truth.deadzone, DeadZoneParams):
                raise ValueError(f"truths[{i}] must be a dzarm.envs.Truth, got {type(truth)}")
        self.deadzone = np.array([t.deadzone.as_array() for t in truths], dtype=np.float64)
        self._told = np.ones(self.num_arms, dtype=bool)

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """The base law's torques through the exact inverse of each arm's true dead-zone."""
        if not self._told.all():
            missing = np.flatnonzero(~self._told)
            raise RuntimeError(
                f"{self.name} is PRIVILEGED and needs the true dead-zone of arm(s) "
                f"{missing[:5].tolist()}: call set_truths(truths) after reset() (the harness "
                "does this for controllers marked privileged)"
            )
        u = self.base._act_checked(obs)  # obs was checked by this controller's act
        if self.smoothing == 0.0:
            return exact_inverse(u, self.deadzone)
        return smooth_inverse(u, self.deadzone, self.smoothing)

    def estimates(self) -> dict[str, FloatArray]:
        """The base controller's estimates."""
        return self.base.estimates()

    def describe(self) -> dict[str, Any]:
        """The base controller, the smoothing, and the privileged flag."""
        return {**super().describe(), "base": self.base.describe(), "smoothing": self.smoothing}
