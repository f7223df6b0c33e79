"""``hinf+adzi``: ``hinf-proj`` behind an ADAPTIVE dead-zone inverse (Tao & Kokotovic, 1994 style).

The derivation is docs/adaptive-inverse.md; in short, per joint (A2: one slope per joint):

```
u    = -tau0                                   # wanted applied torque, beta_a pinned (oracle)
u_fb = -(B + 1/2 R^-1) s,   u_ff = u - u_fb    # feedback and model-based parts of u (eq. 29)
w    = u_ff / mu_hat + u_fb                    # the slope estimate scales the model part only
v    = w + b_r_hat (w > 0),  w + b_l_hat (w < 0),  0 (w = 0)          # the command
d/dt (1/mu_hat) = -g_mu u_ff s,   d/dt b_r_hat = -g_b s (w > 0),   d/dt b_l_hat = -g_b s (w < 0)
```

each estimate projected after its update onto the box the A4 bounds give it
(:class:`~dzarm.controllers.hinf.DeadZoneBounds`): 1/mu_hat in [1/mu_max, 1/mu_min], b_r_hat in
[b_r_min, b_r_max], b_l_hat in [b_l_min, b_l_max]. It knows only those bounds, never the truth:
it is not privileged, and the harness never calls its ``set_truths``.

The base is the oracle's (:func:`~dzarm.controllers.oracle.make_oracle`): ``hinf-proj`` with the
slope bounds of the inverted plant, which pins beta_a at kbar - 1 so that its torque is -tau0
(eq. 29); e_beta adapts (eq. 30). Here the inverse estimates the slope, so an adapting beta_a
would estimate it a second time, and would drift under sensor noise as the oracle's docstring
records.

The updates are integrated by forward Euler, and the regressor is that of the command held over
the last control period: s(t_k) is paired with the side and u_ff of step k - 1, the command whose
effect s(t_k) measures (docs/adaptive-inverse.md §6). Measured on ``paper``: paired with the
command of step k instead, the break points ran away from the truth (+-2, +-0.5 N m) to their
bounds (b_r1 = 4, b_l2 = -1), because where w chatters about 0 each step's s answers the other
side's break point.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from dzarm.controllers.base import Controller, control_period_argument
from dzarm.controllers.hinf import (
    DEFAULT_BOUNDS,
    PAPER_GAINS,
    AdaptiveLaw,
    DeadZoneBounds,
    HInfGains,
    law_kernel,
)
from dzarm.controllers.oracle import INVERTED_BOUNDS
from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel
from dzarm.envs.dynamics import NO_TRIG
from dzarm.envs.observation import DTHETA, DTHETA_D, THETA, THETA_D
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD, Pair

# Columns of the inverse's packed per-arm parameters (N, ADZI_WIDTH), two per joint each after
# lambda: B + 1/2 R^-1, the gains g_mu and g_b, and the projection boxes of 1/mu_hat, b_r_hat
# and b_l_hat (lower, upper).
A_LAM, A_FEEDBACK, A_GAMMA_SLOPE, A_GAMMA_BREAK = 0, 1, 3, 5
A_INV_MU_LO, A_INV_MU_HI, A_B_R_LO, A_B_R_HI, A_B_L_LO, A_B_L_HI = 7, 9, 11, 13, 15, 17
ADZI_WIDTH = 19


def _gain_pair(owner: object, name: str) -> None:
    value = getattr(owner, name)
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"InverseGains.{name} must be two numbers, got {value!r}") from None
    if len(values) != 2 or not all(np.isfinite(v) and v > 0.0 for v in values):
        raise ValueError(f"InverseGains.{name} must be two finite values > 0, got {value!r}")
    object.__setattr__(owner, name, values)


@dataclass(frozen=True)
class InverseGains:
    """Adaptation gains of the adaptive inverse, per joint (docs/adaptive-inverse.md §5).

    Attributes:
        gamma_slope: g_mu of d/dt (1/mu_hat) = -g_mu u_ff s [1/(N m rad)], > 0.
        gamma_break: g_b of d/dt b_hat = -g_b s on the active side [N m/rad], > 0.
    """

    gamma_slope: Pair = (1000.0, 1000.0)
    gamma_break: Pair = (3200.0, 800.0)

    def __post_init__(self) -> None:
        _gain_pair(self, "gamma_slope")
        _gain_pair(self, "gamma_break")


DEFAULT_INVERSE_GAINS = InverseGains()
"""Measured on ``paper`` and the ``test`` set, seeds 0-4 (docs/adaptive-inverse.md §5): higher
g_b cut the error under a disturbance further but let the break points absorb it (on ``paper``
b_l_hat of link 1 ended at -1.81 N m with 4x g_b, truth -2); lower ones leave the estimates
short of the truth after 10 s."""


@kernel()
def adaptive_inverse_kernel(obs, u, a, inv_mu, b_r, b_l, side, model, dt, v):  # pragma: no cover
    """One control step of the adaptive inverse for every arm (see the module docstring).

    ``u`` (N, 2) is the wanted applied torque of the base law; ``a`` (N, ADZI_WIDTH) the packed
    parameters (columns ``A_*``). The estimates ``inv_mu`` (1/mu_hat), ``b_r`` and ``b_l``, each
    (N, 2), are updated in place with the last command's regressor, ``side`` (+1, -1 or 0) and
    ``model`` (its u_ff), which are then set to this command's. Writes the command ``v`` (N, 2).
    """
    for i in range(obs.shape[0]):
        lam = a[i, A_LAM]
        for j in range(2):
            e = obs[i, THETA + j] - obs[i, THETA_D + j]
            s = obs[i, DTHETA + j] - obs[i, DTHETA_D + j] + lam * e
            if side[i, j] != 0.0:  # the last command was outside the estimated dead band
                x = inv_mu[i, j] - dt * a[i, A_GAMMA_SLOPE + j] * model[i, j] * s
                inv_mu[i, j] = min(max(x, a[i, A_INV_MU_LO + j]), a[i, A_INV_MU_HI + j])
                step = dt * a[i, A_GAMMA_BREAK + j] * s
                if side[i, j] > 0.0:
                    b_r[i, j] = min(max(b_r[i, j] - step, a[i, A_B_R_LO + j]), a[i, A_B_R_HI + j])
                else:
                    b_l[i, j] = min(max(b_l[i, j] - step, a[i, A_B_L_LO + j]), a[i, A_B_L_HI + j])
            u_feedback = -a[i, A_FEEDBACK + j] * s  # -(B + 1/2 R^-1) s, eqs. 29, 39
            u_model = u[i, j] - u_feedback
            w = u_model * inv_mu[i, j] + u_feedback
            if w > 0.0:
                v[i, j] = w + b_r[i, j]
                side[i, j] = 1.0
            elif w < 0.0:
                v[i, j] = w + b_l[i, j]
                side[i, j] = -1.0
            else:
                v[i, j] = 0.0
                side[i, j] = 0.0
            model[i, j] = u_model


@kernel()
def inverse_law_kernel(
    obs, trig, p, e_beta, beta_a, dt, tau, a, inv_mu, b_r, b_l, side, model, v
):  # pragma: no cover
    """One control step of ``hinf+adzi`` for every arm.

    The base law (:func:`law_kernel`, into ``tau``), then the inverse
    (:func:`adaptive_inverse_kernel`, into ``v``) on its torque.
    """
    law_kernel(obs, trig, p, e_beta, beta_a, dt, tau)
    adaptive_inverse_kernel(obs, tau, a, inv_mu, b_r, b_l, side, model, dt, v)


class AdaptiveInverse(Controller):
    """``hinf-proj`` (beta_a pinned at kbar - 1) behind an adaptive dead-zone inverse.

    Its estimates start at the centres of their A4 boxes: 1/mu_hat halfway between 1/mu_max and
    1/mu_min, b_hat at the midpoints of the break-point bounds (where ``hinf+dzi`` stays).

    Args:
        gains: Design parameters of the base law (the paper's by default).
        inverse_gains: Adaptation gains of the inverse.
        bounds: The A4 bounds: the projection boxes of the inverse's estimates.
        control_period: Control period [s] (``dt``: its deprecated name).
        beta0: Nominal base parameters of the base law (the unloaded arm by default).
        name: Registry name.

    Raises:
        ValueError: For gains or bounds of the wrong type, or a bad dt or beta0.
    """

    def __init__(
        self,
        gains: HInfGains = PAPER_GAINS,
        inverse_gains: InverseGains = DEFAULT_INVERSE_GAINS,
        bounds: DeadZoneBounds = DEFAULT_BOUNDS,
        *,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        beta0: FloatArray | None = None,
        name: str = "hinf+adzi",
        dt: float | None = None,
    ) -> None:
        super().__init__(control_period_argument(control_period, dt, "AdaptiveInverse"))
        for label, value, kind in (
            ("gains", gains, HInfGains),
            ("bounds", bounds, DeadZoneBounds),
            ("inverse_gains", inverse_gains, InverseGains),
        ):
            if not isinstance(value, kind):
                raise ValueError(
                    f"AdaptiveInverse.{label} must be of type {kind.__name__}, "
                    f"got {type(value).__name__}"
                )
        self.base = AdaptiveLaw(
            gains,
            bounds=INVERTED_BOUNDS,
            control_period=self.control_period,
            beta0=beta0,
            name="hinf-proj[mu=1]",
        )
        self.inverse_gains = inverse_gains
        self.bounds = bounds
        self.name = name
        inv_mu_box = (1.0 / np.asarray(bounds.mu_max), 1.0 / np.asarray(bounds.mu_min))
        boxes = [inv_mu_box, (bounds.b_r_min, bounds.b_r_max), (bounds.b_l_min, bounds.b_l_max)]
        self.initial = np.array([0.5 * (np.asarray(lo) + np.asarray(hi)) for lo, hi in boxes])
        """Initial estimates (3, 2): rows 1/mu_hat, b_r_hat, b_l_hat, the centres of the boxes."""
        g = gains.arrays()
        self.parameters = np.concatenate(
            [
                g["lam"],
                g["B"] + 0.5 / g["R"],
                inverse_gains.gamma_slope,
                inverse_gains.gamma_break,
                *(np.asarray(edge, dtype=np.float64) for box in boxes for edge in box),
            ]
        )
        """One arm's packed parameters, (ADZI_WIDTH,) (columns ``A_*``)."""
        assert self.parameters.shape == (ADZI_WIDTH,)
        self.inv_mu, self.b_r, self.b_l = np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
        self._side, self._model = np.zeros((0, 2)), np.zeros((0, 2))
        self._a = np.zeros((0, ADZI_WIDTH))
        self._v = np.zeros((0, 2))

    @property
    def beta0(self) -> FloatArray:
        """The nominal model of the base law."""
        return self.base.beta0

    def reset(self, num_arms: int = 1) -> None:
        """Reset the base law and put the inverse's estimates at the centres of their boxes."""
        self.base.reset(num_arms)
        self.num_arms = num_arms
        self.inv_mu = np.tile(self.initial[0], (num_arms, 1))
        self.b_r = np.tile(self.initial[1], (num_arms, 1))
        self.b_l = np.tile(self.initial[2], (num_arms, 1))
        self._side, self._model = np.zeros((num_arms, 2)), np.zeros((num_arms, 2))
        self._a = np.tile(self.parameters, (num_arms, 1))
        self._v = np.zeros((num_arms, 2))

    def reset_arms(self, mask: Any) -> None:
        """Reset the arms where ``mask`` is True: the base law's and the inverse's estimates."""
        mask = np.asarray(mask, dtype=bool)
        self.base.reset_arms(mask)
        self.inv_mu[mask], self.b_r[mask], self.b_l[mask] = self.initial
        self._side[mask] = 0.0
        self._model[mask] = 0.0

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """The base law's torques (eqs. 26-31), pre-compensated by the adapted inverse."""
        if self.base.num_arms != self.num_arms:
            raise ValueError(
                f"{self.name}: its base law was reset for {self.base.num_arms} "
                f"arm(s), the inverse for {self.num_arms}"
            )
        inverse_law_kernel(obs, NO_TRIG, *self.kernel_arguments())
        return self._v.copy()

    def kernel_arguments(self) -> tuple[Any, ...]:
        """What :func:`inverse_law_kernel` takes after ``obs, trig``.

        The base law's and the inverse's own arrays: a compiled caller advances this
        controller's state as :meth:`act` does.
        """
        b = self.base
        return (
            b._p,
            b.e_beta,
            b.beta_a,
            float(self.control_period),
            b._tau,
            self._a,
            self.inv_mu,
            self.b_r,
            self.b_l,
            self._side,
            self._model,
            self._v,
        )

    def estimates(self) -> dict[str, FloatArray]:
        """The base law's and the inverse's estimates, each with a leading arm axis.

        ``e_beta`` (N, 3) and ``beta_a`` (N, 2, pinned) of the base law; the inverse's ``mu``
        (mu_hat), ``b_r`` and ``b_l`` (b_r_hat, b_l_hat [N m]), each (N, 2).
        """
        inverse = {"mu": 1.0 / self.inv_mu, "b_r": self.b_r.copy(), "b_l": self.b_l.copy()}
        return {**self.base.estimates(), **inverse}

    def describe(self) -> dict[str, Any]:
        """The base law, the inverse's gains and its A4 bounds."""
        return {
            **super().describe(),
            "base": self.base.describe(),
            "inverse_gains": asdict(self.inverse_gains),
            "bounds": asdict(self.bounds),
        }
