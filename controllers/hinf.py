"""The paper's controllers: adaptive H-infinity "case 2" (eqs. 26-31, 39) and "case 1" (eq. 50).

All variants share one compiled law (:func:`law_kernel`), batched over arms:

```
e = theta - theta_d,  s = de + lam e,  qr' = dtheta_d - lam e,  qr'' = ddtheta_d - lam de
Ye = Y(theta, dtheta, qr', qr'')                          # eq. 25 (docs/model.md §2)
v   = -1/2 R^-1 s                                        # eq. 39
tau0 = e + B s - Ye (beta0 + e_beta) - v                 # eq. 29
tau  = -Kbar^-1 (1 + beta_a) * tau0                      # eq. 26, Ya(tau0) = diag(-tau0)
d/dt e_beta = -Gamma_beta Ye^T s                         # eq. 30
d/dt beta_a =  Gamma_a (tau0 * s)                        # eq. 31
```

Case 1 (eq. 50) is ``tau = -Kbar^-1 tau0`` with ``v = 0`` and no ``beta_a``; ``case1+v`` keeps v.
The adaptation is integrated by forward Euler over the control period. ``hinf-proj`` clips
``beta_a`` to ``[kbar / mu_max - 1, kbar / mu_min - 1]`` after each update (docs/model.md §4),
then clips ``beta_a2`` to the ceiling at which the sampled fast mode of the velocity loop stays
inside the unit circle at the current theta2 (:class:`FastModeLimit`, docs/robust-adaptation.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numba.extending import register_jitable

from dzarm.controllers.base import Controller, control_period_argument
from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel
from dzarm.envs.dynamics import NO_TRIG, cached_trig_terms, inertia_terms, regressor_terms
from dzarm.envs.observation import DDTHETA_D, DTHETA, DTHETA_D, THETA, THETA_D
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD, NOMINAL_ARM, Pair

BETA0 = NOMINAL_ARM.beta
"""Nominal base parameters beta0 of the unloaded arm, the only model a controller knows."""


def _positive_tuple(owner: object, name: str, n: int) -> None:
    value = getattr(owner, name)
    try:
        values = tuple(float(v) for v in (value if np.ndim(value) else [value] * n))
    except TypeError as exc:
        raise ValueError(f"{type(owner).__name__}.{name} must be numbers, got {value!r}") from exc
    if len(values) != n:
        raise ValueError(f"{type(owner).__name__}.{name} must have {n} values, got {value!r}")
    for i, v in enumerate(values):
        if not (np.isfinite(v) and v > 0.0):
            raise ValueError(f"{type(owner).__name__}.{name}[{i}] must be > 0, got {v!r}")
    object.__setattr__(owner, name, values)


@dataclass(frozen=True)
class HInfGains:
    """Design parameters of section 5 (the paper's values are the defaults).

    Attributes:
        kbar: Approximate transmission Kbar = diag(kbar) (eq. 27), > 0.
        lam: Error filter lambda in s = de + lambda e [1/s], > 0.
        B: Feedback gain B = diag(B), > 0.
        gamma_beta: Adaptation gain Gamma_beta = diag(...) of eq. 30, > 0.
        gamma_a: Adaptation gain Gamma_a = diag(...) of eq. 31, > 0.
        R: H-infinity weight R = diag(R) of eq. 39 (v = -1/2 R^-1 s), > 0.
    """

    kbar: Pair = (1.0, 1.0)
    lam: float = 8.0
    B: Pair = (30.0, 40.0)
    gamma_beta: tuple[float, float, float] = (3.0, 2.5, 1.5)
    gamma_a: Pair = (100.0, 180.0)
    R: Pair = (0.05, 0.08)

    def __post_init__(self) -> None:
        for name, n in (("kbar", 2), ("B", 2), ("gamma_beta", 3), ("gamma_a", 2), ("R", 2)):
            _positive_tuple(self, name, n)
        lam = float(self.lam)
        if not (np.isfinite(lam) and lam > 0.0):
            raise ValueError(f"HInfGains.lam must be > 0, got {self.lam!r}")
        object.__setattr__(self, "lam", lam)

    def arrays(self) -> dict[str, FloatArray]:
        """The gains as float64 arrays, keyed by field name."""
        return {
            f.name: np.atleast_1d(np.asarray(getattr(self, f.name), dtype=np.float64))
            for f in fields(self)
        }


PAPER_GAINS = HInfGains()


@dataclass(frozen=True)
class DeadZoneBounds:
    """Known bounds of assumption A4 on the dead-zone (what a controller may know).

    Attributes:
        mu_min: Lower bound on each slope mu_i, > 0.
        mu_max: Upper bound on each slope mu_i, >= mu_min.
        b_r_min: Lower bound on each right break point [N m], > 0.
        b_r_max: Upper bound on each right break point [N m].
        b_l_min: Lower (most negative) bound on each left break point [N m].
        b_l_max: Upper bound on each left break point [N m], < 0.
    """

    mu_min: Pair = (0.7, 0.7)
    mu_max: Pair = (1.2, 1.2)
    b_r_min: Pair = (1.0, 0.25)
    b_r_max: Pair = (4.0, 1.0)
    b_l_min: Pair = (-4.0, -1.0)
    b_l_max: Pair = (-1.0, -0.25)

    def __post_init__(self) -> None:
        for name in ("mu_min", "mu_max", "b_r_min", "b_r_max"):
            _positive_tuple(self, name, 2)
        for name in ("b_l_min", "b_l_max"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 2 or not all(np.isfinite(v) and v < 0.0 for v in values):
                raise ValueError(f"DeadZoneBounds.{name} must be two values < 0, got {values!r}")
            object.__setattr__(self, name, values)
        for lo, hi in (("mu_min", "mu_max"), ("b_r_min", "b_r_max"), ("b_l_min", "b_l_max")):
            for i in range(2):
                if getattr(self, lo)[i] > getattr(self, hi)[i]:
                    raise ValueError(f"DeadZoneBounds.{lo}[{i}] must be <= {hi}[{i}]")

    def beta_a_interval(self, kbar: Pair) -> tuple[FloatArray, FloatArray]:
        """Interval of the ideal beta_a,i = kbar_i / mu_i - 1 over mu_i in [mu_min, mu_max]."""
        k = np.asarray(kbar)
        return k / np.asarray(self.mu_max) - 1.0, k / np.asarray(self.mu_min) - 1.0


DEFAULT_BOUNDS = DeadZoneBounds()
"""Default A4 bounds: mu in [0.7, 1.2] (every scenario's slopes lie inside), break points
within 0.5x-2x the paper's values. They give beta_a in [-0.167, 0.429]. Measured: with
mu_min = 0.6 (beta_a up to 0.667) the projected law diverges under the sensor-noise scenarios
at 2 kHz, because beta_a sits at its upper bound and the loop gain nears the sampling limit."""


@dataclass(frozen=True)
class FastModeLimit:
    """A ceiling on beta_a2 that keeps the sampled fast mode of the velocity loop stable.

    Under a zero-order hold the velocity error obeys de_{k+1} ~ (I - dt M^-1 G Kd) de_k, with
    G = diag(mu (1 + beta_a) / kbar) the loop gain and Kd = diag(B + R^-1 / 2) + lam M the
    derivative gain of tau0 (docs/robust-adaptation.md, eqs. R2-R5). After each update,
    ``beta_a2`` is clipped to the largest value at which every eigenvalue of dt M0^-1 G Kd is
    at most ``1 + pole_radius`` at the measured theta2, for the nominal arm M0, ``beta_a1`` at
    its projection's upper bound and the true slope at ``slope_max``. Near theta2 = 0 (where
    M^-1 peaks) that is below the A4 interval's top; elsewhere the A4 bound binds.

    Attributes:
        pole_radius: Largest |z| of the fast discrete pole, in (0, 1).
        slope_max: Largest true slope mu per joint the ceiling must hold for, > 0; None: the
            A4 bound ``mu_max`` of the law's projection.
    """

    pole_radius: float = 0.95
    slope_max: Pair | None = None

    def __post_init__(self) -> None:
        radius = float(self.pole_radius)
        if not (0.0 < radius < 1.0):
            raise ValueError(
                f"FastModeLimit.pole_radius must be in (0, 1), got {self.pole_radius!r}"
            )
        object.__setattr__(self, "pole_radius", radius)
        if self.slope_max is not None:
            _positive_tuple(self, "slope_max", 2)


FAST_MODE_LIMIT = FastModeLimit()
"""The limit of ``hinf-proj``: |z| <= 0.95 for every slope up to the A4 bound mu_max."""


@register_jitable
def fast_mode_ceiling_terms(a1, a2, a3, cos2, kd1, kd2, lam, dt, g1, rho):  # pragma: no cover
    """Largest loop gain g2 of joint 2 with every eigenvalue of dt M^-1 diag(g1, g2) Kd <= rho.

    ``M = M(a, theta2)``, ``Kd = diag(kd) + lam M``. The eigenvalues are those of G N with
    N = dt Kd M^-1, whose off-diagonal entries share a sign, so G N is similar to a
    non-negative matrix and lambda_max <= rho iff rho I - G N is an M-matrix: both diagonal
    entries and the determinant >= 0 (docs/robust-adaptation.md, eqs. R3-R4). Returns 0 where even
    g2 = 0 fails (g1 n11 > rho).
    """
    m11, m12, m22 = inertia_terms(a1, a2, a3, cos2)
    det = m11 * m22 - m12 * m12
    n11 = dt * (kd1 * m22 / det + lam)
    n12 = -dt * kd1 * m12 / det
    n21 = -dt * kd2 * m12 / det
    n22 = dt * (kd2 * m11 / det + lam)
    if g1 * n11 > rho:
        return 0.0
    ceiling = rho / n22
    # det(rho I - G N) = rho (rho - g1 n11) - g2 (rho n22 - g1 det N), linear in g2
    det_slope = rho * n22 - g1 * (n11 * n22 - n12 * n21)
    if det_slope > 0.0:
        ceiling = min(ceiling, rho * (rho - g1 * n11) / det_slope)
    return ceiling


# Columns of a law's packed per-arm parameters (N, LAW_WIDTH): one row per arm, so that arms of
# differently configured laws step in one call (:class:`dzarm.controllers.bank.LawBank`).
P_BETA0, P_KBAR, P_LAM, P_B, P_GAMMA_BETA, P_GAMMA_A = 0, 3, 5, 6, 8, 11
P_R, P_LO, P_HI, P_USE_V, P_ADAPT_A, P_PROJECT = 13, 15, 17, 19, 20, 21
"""Switches, stored as 0.0 / 1.0: v of eq. 39; beta_a of eqs. 26, 31; beta_a's projection."""
P_FAST_RHO, P_FAST_G1, P_FAST_SCALE, P_FAST_MODE = 22, 23, 24, 25
"""FastModeLimit: the eigenvalue bound 1 + pole_radius, joint 1's worst loop gain
slope_max1 (1 + hi1) / kbar1, kbar2 / slope_max2 (g2 -> 1 + beta_a2), and its switch."""
LAW_WIDTH = 26


@register_jitable
def fast_mode_beta_a2(p, i, cos2, use_v, dt):  # pragma: no cover
    """Arm i's :class:`FastModeLimit` ceiling on beta_a2 at cos(theta2) = ``cos2``.

    From its packed parameters ``p[i]`` (columns ``P_*``); never below the A4 interval's bottom.
    The kernel and :meth:`AdaptiveLaw.beta_a_ceiling` both call it.
    """
    kd1 = p[i, P_B] + (0.5 / p[i, P_R] if use_v else 0.0)
    kd2 = p[i, P_B + 1] + (0.5 / p[i, P_R + 1] if use_v else 0.0)
    g2 = fast_mode_ceiling_terms(
        p[i, P_BETA0],
        p[i, P_BETA0 + 1],
        p[i, P_BETA0 + 2],
        cos2,
        kd1,
        kd2,
        p[i, P_LAM],
        dt,
        p[i, P_FAST_G1],
        p[i, P_FAST_RHO],
    )
    return max(g2 * p[i, P_FAST_SCALE] - 1.0, p[i, P_LO + 1])


@kernel()
def law_kernel(obs, trig, p, e_beta, beta_a, dt, tau):  # pragma: no cover
    """One control step of the shared law for every arm (see the module docstring).

    ``p`` (N, LAW_WIDTH) holds each arm's parameters (columns ``P_*``): nominal beta0, kbar,
    lambda, B, Gamma_beta, Gamma_a, R, beta_a's projection interval [lo, hi] and the switches.
    Writes ``tau`` (N, 2) and advances ``e_beta`` (N, 3) and ``beta_a`` (N, 2) in place.
    ``trig`` is the arms' rows of the batch's trig cache (:func:`cached_trig_terms`), or
    :data:`NO_TRIG`: a noise-free arm measures the theta2 whose cos and sin the step computed.
    """
    for i in range(obs.shape[0]):
        lam = p[i, P_LAM]
        q2, dq1, dq2 = obs[i, THETA + 1], obs[i, DTHETA], obs[i, DTHETA + 1]
        e1, e2 = obs[i, THETA] - obs[i, THETA_D], q2 - obs[i, THETA_D + 1]
        de1, de2 = dq1 - obs[i, DTHETA_D], dq2 - obs[i, DTHETA_D + 1]
        s1, s2 = de1 + lam * e1, de2 + lam * e2
        cos2, sin2 = cached_trig_terms(trig, i, q2)
        y11, y12, y13, y22, y23 = regressor_terms(
            cos2,
            sin2,
            dq1,
            dq2,
            obs[i, DTHETA_D] - lam * e1,
            obs[i, DTHETA_D + 1] - lam * e2,  # qr'
            obs[i, DDTHETA_D] - lam * de1,
            obs[i, DDTHETA_D + 1] - lam * de2,  # qr''
        )
        b1 = p[i, P_BETA0] + e_beta[i, 0]
        b2 = p[i, P_BETA0 + 1] + e_beta[i, 1]
        b3 = p[i, P_BETA0 + 2] + e_beta[i, 2]
        yb1 = y11 * b1 + y12 * b2 + y13 * b3
        yb2 = y22 * b2 + y23 * b3
        use_v = p[i, P_USE_V] != 0.0
        v1 = -0.5 * s1 / p[i, P_R] if use_v else 0.0  # eq. 39
        v2 = -0.5 * s2 / p[i, P_R + 1] if use_v else 0.0
        t01 = e1 + p[i, P_B] * s1 - yb1 - v1  # eq. 29
        t02 = e2 + p[i, P_B + 1] * s2 - yb2 - v2
        if p[i, P_ADAPT_A] != 0.0:
            tau[i, 0] = -(1.0 + beta_a[i, 0]) * t01 / p[i, P_KBAR]  # eq. 26
            tau[i, 1] = -(1.0 + beta_a[i, 1]) * t02 / p[i, P_KBAR + 1]
            beta_a[i, 0] += dt * p[i, P_GAMMA_A] * t01 * s1  # eq. 31
            beta_a[i, 1] += dt * p[i, P_GAMMA_A + 1] * t02 * s2
            if p[i, P_PROJECT] != 0.0:
                beta_a[i, 0] = min(max(beta_a[i, 0], p[i, P_LO]), p[i, P_HI])
                beta_a[i, 1] = min(max(beta_a[i, 1], p[i, P_LO + 1]), p[i, P_HI + 1])
            if p[i, P_FAST_MODE] != 0.0:  # docs/robust-adaptation.md, eq. R5
                beta_a[i, 1] = min(beta_a[i, 1], fast_mode_beta_a2(p, i, cos2, use_v, dt))
        else:
            tau[i, 0] = -t01 / p[i, P_KBAR]  # eq. 50
            tau[i, 1] = -t02 / p[i, P_KBAR + 1]
        e_beta[i, 0] -= dt * p[i, P_GAMMA_BETA] * (y11 * s1)  # eq. 30
        e_beta[i, 1] -= dt * p[i, P_GAMMA_BETA + 1] * (y12 * s1 + y22 * s2)
        e_beta[i, 2] -= dt * p[i, P_GAMMA_BETA + 2] * (y13 * s1 + y23 * s2)


class AdaptiveLaw(Controller):
    """The shared adaptive law; the registered controllers are its configurations.

    Args:
        gains: Design parameters (the paper's by default).
        use_v: Include the H-infinity term v = -1/2 R^-1 s (eq. 39).
        adapt_input_gain: Adapt beta_a and scale tau0 by (1 + beta_a) (eqs. 26, 31).
        bounds: If given, project beta_a onto the interval these A4 bounds imply.
        fast_mode: If given (with ``bounds``), also clip beta_a2 to the ceiling that keeps the
            sampled fast mode stable at the current theta2 (docs/robust-adaptation.md).
        control_period: Control period [s] (``dt``: its deprecated name).
        beta0: Nominal base parameters (the unloaded arm by default).
    """

    def __init__(
        self,
        gains: HInfGains = PAPER_GAINS,
        *,
        use_v: bool = True,
        adapt_input_gain: bool = True,
        bounds: DeadZoneBounds | None = None,
        fast_mode: FastModeLimit | None = None,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        beta0: FloatArray | None = None,
        name: str | None = None,
        dt: float | None = None,
    ) -> None:
        super().__init__(control_period_argument(control_period, dt, "AdaptiveLaw"))
        if bounds is not None and not adapt_input_gain:
            raise ValueError("bounds project beta_a, which needs adapt_input_gain=True")
        if fast_mode is not None and bounds is None:
            raise ValueError("fast_mode refines the projection of beta_a, which needs bounds")
        self.gains = gains
        self.use_v = use_v
        self.adapt_input_gain = adapt_input_gain
        self.bounds = bounds
        self.fast_mode = fast_mode
        self.beta0 = np.array(BETA0 if beta0 is None else beta0, dtype=np.float64)
        if self.beta0.shape != (3,):
            raise ValueError(f"beta0 must have 3 entries (a1, a2, a3), got {self.beta0.shape}")
        self.name = name or type(self).__name__
        g = gains.arrays()
        if bounds is not None:
            lo, hi = bounds.beta_a_interval(gains.kbar)
        else:
            lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
        fast = np.zeros(4)  # columns P_FAST_*
        if fast_mode is not None and bounds is not None:
            slope = np.asarray(fast_mode.slope_max or bounds.mu_max)
            g1 = slope[0] * (1.0 + hi[0]) / g["kbar"][0]
            fast = np.array([1.0 + fast_mode.pole_radius, g1, g["kbar"][1] / slope[1], 1.0])
        self.parameters = np.concatenate(
            [
                self.beta0,
                g["kbar"],
                g["lam"],
                g["B"],
                g["gamma_beta"],
                g["gamma_a"],
                g["R"],
                lo,
                hi,
                [float(use_v), float(adapt_input_gain), float(bounds is not None)],
                fast,
            ]
        )
        """One arm's packed parameters, (LAW_WIDTH,) (columns ``P_*`` of :func:`law_kernel`)."""
        assert self.parameters.shape == (LAW_WIDTH,)
        self.e_beta = np.zeros((0, 3))
        self.beta_a = np.zeros((0, 2))
        self._p = np.zeros((0, LAW_WIDTH))
        self._tau = np.zeros((0, 2))

    def reset(self, num_arms: int = 1) -> None:
        """Zero the estimates e_beta(0) = 0 and beta_a(0) = 0 (section 5) for ``num_arms``."""
        if num_arms < 1:
            raise ValueError(f"num_arms must be >= 1, got {num_arms}")
        self.num_arms = num_arms
        self.e_beta = np.zeros((num_arms, 3))
        self.beta_a = np.zeros((num_arms, 2))
        self._p = np.tile(self.parameters, (num_arms, 1))
        self._tau = np.zeros((num_arms, 2))

    def reset_arms(self, mask: Any) -> None:
        """Zero the estimates of the arms where ``mask`` is True."""
        self.e_beta[mask] = 0.0
        self.beta_a[mask] = 0.0

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """The law's torques (eqs. 26-31); integrates the estimates over one period."""
        law_kernel(obs, NO_TRIG, self._p, self.e_beta, self.beta_a, self.control_period, self._tau)
        return self._tau.copy()

    def beta_a_ceiling(self, theta2: Any) -> FloatArray:
        """The upper bound the projection holds beta_a2 to at joint angle ``theta2`` [rad].

        The A4 interval's top, lowered by the :class:`FastModeLimit` if the law has one (what
        the kernel applies after each update, at the measured theta2); +inf without bounds.
        """
        theta2 = np.asarray(theta2, dtype=np.float64)
        p = self.parameters[None, :]
        if p[0, P_FAST_MODE] == 0.0:
            return np.full(theta2.shape, p[0, P_HI + 1])
        ceiling = np.array(
            [
                fast_mode_beta_a2(p, 0, np.cos(q), self.use_v, self.control_period)
                for q in theta2.reshape(-1)
            ]
        ).reshape(theta2.shape)
        return np.minimum(ceiling, p[0, P_HI + 1])

    def estimates(self) -> dict[str, FloatArray]:
        """``e_beta`` (N, 3) and, when adapted, ``beta_a`` (N, 2)."""
        out = {"e_beta": self.e_beta.copy()}
        if self.adapt_input_gain:
            out["beta_a"] = self.beta_a.copy()
        return out

    def describe(self) -> dict[str, Any]:
        """Gains, switches and bounds as plain data."""
        return {
            **super().describe(),
            "gains": asdict(self.gains),
            "use_v": self.use_v,
            "adapt_input_gain": self.adapt_input_gain,
            "bounds": None if self.bounds is None else asdict(self.bounds),
            "fast_mode": None if self.fast_mode is None else asdict(self.fast_mode),
            "beta0": self.beta0.tolist(),
        }
