"""Physical parameters of the two-link arm and its actuators, as validated frozen dataclasses.

Every dataclass checks itself in ``__post_init__`` and raises ``ValueError`` naming the field
and the constraint it broke. Vectors are per joint and stored as tuples so the dataclasses are
hashable; ``.array`` style properties give float64 numpy views for computation.

References: docs/model.md §1 (plant, payload rule, dead-zone eq. 10, assumption A3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.dynamics import disturbance_terms, reference_terms
from dzarm.envs.validation import integer, real_number

FloatArray = NDArray[np.float64]
Pair = tuple[float, float]

DEFAULT_CONTROL_PERIOD = 5e-4
"""The control period of every scenario and controller unless overridden [s] (docs/model.md §4:
the paper's laws diverge at 1 ms under zero-order hold and run at 0.5 ms)."""
MAX_SUBSTEPS = 10_000
"""Most RK4 substeps per control period: beyond, one step costs over a millisecond per arm, and
RK4 at the default period has long converged."""
DEFAULT_TORQUE_LIMIT: Pair = (1000.0, 1000.0)
"""Actuator saturation of most scenarios [N m]: it only bounds the action space (the paper's
controllers command about 5 N m on ``paper``)."""


def _check_finite(owner: object, name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{type(owner).__name__}.{name} must be finite, got {value!r}")


def _check_positive(owner: object, name: str, value: float) -> None:
    _check_finite(owner, name, value)
    if value <= 0.0:
        raise ValueError(f"{type(owner).__name__}.{name} must be > 0, got {value!r}")


def _as_pair(owner: object, name: str, value: Any) -> Pair:
    try:
        pair = tuple(float(v) for v in value)
    except TypeError as exc:
        raise ValueError(
            f"{type(owner).__name__}.{name} must be a pair of floats, got {value!r}"
        ) from exc
    if len(pair) != 2:
        raise ValueError(
            f"{type(owner).__name__}.{name} must have one value per joint (2), got {value!r}"
        )
    return (pair[0], pair[1])


def _set_pairs(obj: object, *names: str) -> None:
    for name in names:
        object.__setattr__(obj, name, _as_pair(obj, name, getattr(obj, name)))


@dataclass(frozen=True)
class ArmParams:
    """Rigid-body parameters of the planar two-link arm (no gravity: horizontal plane).

    Attributes:
        m1: Mass of link 1 [kg].
        m2: Mass of link 2 [kg].
        l1: Length of link 1 [m].
        l2: Length of link 2 [m].
        r1: Distance from joint 1 to the centre of mass of link 1 [m].
        r2: Distance from joint 2 to the centre of mass of link 2 [m].
        I1: Inertia of link 1 about its centre of mass [kg m^2].
        I2: Inertia of link 2 about its centre of mass [kg m^2].
    """

    m1: float = 12.27
    m2: float = 2.083
    l1: float = 0.2
    l2: float = 0.2
    r1: float = 0.063
    r2: float = 0.080
    I1: float = 0.1149
    I2: float = 0.0144

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, float(getattr(self, f.name)))
            _check_positive(self, f.name, getattr(self, f.name))

    @property
    def beta(self) -> FloatArray:
        """Base parameters beta = (a1, a2, a3) of docs/model.md §1 [kg m^2]."""
        a1 = self.I1 + self.m1 * self.r1**2 + self.I2 + self.m2 * (self.l1**2 + self.r2**2)
        a2 = self.I2 + self.m2 * self.r2**2
        a3 = self.m2 * self.l1 * self.r2
        return np.array([a1, a2, a3])

    @property
    def lengths(self) -> FloatArray:
        """Link lengths (l1, l2) [m]."""
        return np.array([self.l1, self.l2])

    def with_payload(self, mass: float) -> ArmParams:
        """Return the arm carrying a point mass at the tip of link 2 (parallel-axis rule).

        Args:
            mass: Payload mass [kg], >= 0.

        Returns:
            New parameters with link 2's mass, centre of mass and inertia updated.
        """
        mass = float(mass)
        _check_finite(self, "payload mass", mass)
        if mass < 0.0:
            raise ValueError(f"payload mass must be >= 0, got {mass!r}")
        if mass == 0.0:
            return self
        m2 = self.m2 + mass
        r2 = (self.m2 * self.r2 + mass * self.l2) / m2
        inertia2 = self.I2 + self.m2 * (self.r2 - r2) ** 2 + mass * (self.l2 - r2) ** 2
        return replace(self, m2=m2, r2=r2, I2=inertia2)

    def scaled(self, mass_scale: float) -> ArmParams:
        """Return the arm with both links' masses and inertias multiplied by ``mass_scale``."""
        _check_positive(self, "mass_scale", float(mass_scale))
        return replace(
            self,
            m1=self.m1 * mass_scale,
            m2=self.m2 * mass_scale,
            I1=self.I1 * mass_scale,
            I2=self.I2 * mass_scale,
        )


NOMINAL_ARM = ArmParams()
"""The unloaded manipulator of the paper's section 5, known to the controllers."""


@dataclass(frozen=True)
class DeadZoneParams:
    """Per-joint actuator dead-zone of eq. 10, with separate right and left slopes.

    ``D_i(tau) = mu_r (tau - b_r)`` for ``tau >= b_r``, ``0`` inside, ``mu_l (tau - b_l)`` for
    ``tau <= b_l``. Assumption A3 (b_r > 0 > b_l, mu > 0) is enforced. By default the left
    slope equals the right one, the paper's assumption A2.

    Attributes:
        b_r: Right break points [N m], > 0.
        b_l: Left break points [N m], < 0.
        mu_r: Right slopes [-], > 0.
        mu_l: Left slopes [-], > 0; ``None`` means equal to ``mu_r`` (A2).
    """

    b_r: Pair = (2.0, 0.5)
    b_l: Pair = (-2.0, -0.5)
    mu_r: Pair = (1.0, 1.0)
    mu_l: Pair | None = None

    def __post_init__(self) -> None:
        if self.mu_l is None:
            object.__setattr__(self, "mu_l", self.mu_r)
        _set_pairs(self, "b_r", "b_l", "mu_r", "mu_l")
        for i in range(2):
            _check_positive(self, f"b_r[{i}]", self.b_r[i])
            _check_finite(self, f"b_l[{i}]", self.b_l[i])
            if self.b_l[i] >= 0.0:
                raise ValueError(f"DeadZoneParams.b_l[{i}] must be < 0 (A3), got {self.b_l[i]!r}")
            _check_positive(self, f"mu_r[{i}]", self.mu_r[i])
            _check_positive(self, f"mu_l[{i}]", self.left_slopes[i])

    @property
    def left_slopes(self) -> Pair:
        """The left slopes mu_l (equal to mu_r under A2)."""
        return self.mu_r if self.mu_l is None else self.mu_l

    def as_array(self) -> FloatArray:
        """Pack as a (4, 2) array: rows b_r, b_l, mu_r, mu_l; the layout the kernels use."""
        return np.array([self.b_r, self.b_l, self.mu_r, self.left_slopes], dtype=np.float64)


PAPER_DEADZONE = DeadZoneParams()
"""mu = (1, 1), b_l = (-2.0, -0.5), b_r = (2.0, 0.5) N m: the paper's section 5 values."""


@dataclass(frozen=True)
class Disturbance:
    """External joint torque disturbance d(t) added to the dead-zone output.

    ``d(t) = a_l2 * exp(-t / decay) * sin(w_l2 t + phase_l2) + a_p * sin(w_p t + phase_p)``.
    The first term is square-integrable (the paper's d in L2); the second is persistent.
    It is sampled at the start of each control period and held (zero-order hold).

    Attributes:
        l2_amplitude: Amplitude of the decaying term per joint [N m].
        l2_decay: Time constant of the decaying term [s], > 0.
        l2_frequency: Angular frequency of the decaying term [rad/s].
        persistent_amplitude: Amplitude of the persistent term per joint [N m].
        persistent_frequency: Angular frequency of the persistent term [rad/s].
        l2_phase: Phase of the decaying term per joint [rad].
        persistent_phase: Phase of the persistent term per joint [rad].
    """

    l2_amplitude: Pair = (0.0, 0.0)
    l2_decay: float = 1.0
    l2_frequency: float = 0.0
    persistent_amplitude: Pair = (0.0, 0.0)
    persistent_frequency: float = 0.0
    l2_phase: Pair = (0.0, 0.0)
    persistent_phase: Pair = (0.0, 0.0)

    def __post_init__(self) -> None:
        _set_pairs(self, "l2_amplitude", "persistent_amplitude", "l2_phase", "persistent_phase")
        _check_positive(self, "l2_decay", self.l2_decay)
        for name in ("l2_frequency", "persistent_frequency"):
            _check_finite(self, name, getattr(self, name))
        for name in ("l2_amplitude", "persistent_amplitude", "l2_phase", "persistent_phase"):
            for i, v in enumerate(getattr(self, name)):
                _check_finite(self, f"{name}[{i}]", v)

    @property
    def active(self) -> bool:
        """Whether any amplitude is nonzero."""
        return any(self.l2_amplitude) or any(self.persistent_amplitude)

    def as_array(self) -> FloatArray:
        """Pack as a (4, 3) array for the kernels, one row per term-and-joint block.

        Rows: (a_l2, phase_l2, [w_l2, decay]) and (a_p, phase_p, [w_p, 0]) laid out as
        ``[[a1, a2, w_l2], [phi1, phi2, decay], [ap1, ap2, w_p], [phip1, phip2, 0]]``.
        """
        return np.array(
            [
                [*self.l2_amplitude, self.l2_frequency],
                [*self.l2_phase, self.l2_decay],
                [*self.persistent_amplitude, self.persistent_frequency],
                [*self.persistent_phase, 0.0],
            ],
            dtype=np.float64,
        )

    def __call__(self, t: float | FloatArray) -> FloatArray:
        """Evaluate d(t) [N m]; broadcasts over ``t`` (returns shape ``t.shape + (2,)``)."""
        t = np.asarray(t, dtype=np.float64)[..., None]
        return np.asarray(
            disturbance_terms(
                t, np.asarray(self.l2_amplitude), np.asarray(self.l2_phase), self.l2_frequency,
                self.l2_decay, np.asarray(self.persistent_amplitude),
                np.asarray(self.persistent_phase), self.persistent_frequency,
            )
        )  # fmt: skip


@dataclass(frozen=True)
class SensorNoise:
    """Zero-mean Gaussian noise on the measured joint angles and rates.

    Attributes:
        theta_std: Standard deviation on theta [rad], >= 0.
        dtheta_std: Standard deviation on theta-dot [rad/s], >= 0.
    """

    theta_std: float = 0.0
    dtheta_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("theta_std", "dtheta_std"):
            value = float(getattr(self, name))
            object.__setattr__(self, name, value)
            _check_finite(self, name, value)
            if value < 0.0:
                raise ValueError(f"SensorNoise.{name} must be >= 0, got {value!r}")

    @property
    def active(self) -> bool:
        """Whether any standard deviation is nonzero."""
        return self.theta_std > 0.0 or self.dtheta_std > 0.0


@dataclass(frozen=True)
class Reference:
    """Desired joint trajectory theta_d(t) = amplitude * sin(frequency t) (eq. 49).

    Attributes:
        amplitude: Per-joint amplitude [rad].
        frequency: Angular frequency [rad/s], > 0.
    """

    amplitude: Pair = (0.9, -1.8)
    frequency: float = 4.0

    def __post_init__(self) -> None:
        _set_pairs(self, "amplitude")
        for i, v in enumerate(self.amplitude):
            _check_finite(self, f"amplitude[{i}]", v)
        _check_positive(self, "frequency", self.frequency)

    def __call__(self, t: float | FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (theta_d, dtheta_d, ddtheta_d) at time(s) ``t``, each ``t.shape + (2,)``."""
        t = np.asarray(t, dtype=np.float64)[..., None]
        qd, dqd, ddqd = reference_terms(t, np.asarray(self.amplitude), self.frequency)
        return np.asarray(qd), np.asarray(dqd), np.asarray(ddqd)


@dataclass(frozen=True)
class TimeParams:
    """Sampling of the digital controller and the plant integrator.

    Attributes:
        control_period: Control period, torque held in between (ZOH) [s], a number > 0 (not a
            string); stored as a float.
        substeps: RK4 steps per control period, an integer in [1, MAX_SUBSTEPS].
    """

    control_period: float = DEFAULT_CONTROL_PERIOD
    substeps: int = 1

    def __post_init__(self) -> None:
        period = real_number("TimeParams.control_period", self.control_period, positive=True)
        object.__setattr__(self, "control_period", period)
        steps = integer("TimeParams.substeps", self.substeps, 1, MAX_SUBSTEPS)
        object.__setattr__(self, "substeps", steps)


@dataclass(frozen=True)
class Truth:
    """The true plant of one episode. A diagnostic for analysis; never give it to a controller.

    Attributes:
        arm: True rigid-body parameters (payload and mass mismatch applied).
        deadzone: True dead-zone.
        disturbance: True disturbance model.
        payload: Payload mass at the tip [kg].
    """

    arm: ArmParams = field(default_factory=ArmParams)
    deadzone: DeadZoneParams = field(default_factory=DeadZoneParams)
    disturbance: Disturbance = field(default_factory=Disturbance)
    payload: float = 0.0

    @property
    def beta(self) -> FloatArray:
        """True base parameters (a1, a2, a3) [kg m^2]."""
        return self.arm.beta
