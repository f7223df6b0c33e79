"""Physical parameters of the two-link arm and its actuators, as validated frozen dataclasses.

Every dataclass checks itself in ``__post_init__`` and raises ``ValueError`` naming the field
and the constraint it broke. Vectors are per joint and stored as tuples so the dataclasses are
hashable; ``.array`` style properties give float64 numpy views for computation.

References: docs/model.md §1 (plant, payload rule, dead-zone eq. 10, assumption A3) and §2
(the reference family: eq. 49, sums of sinusoids, point-to-point minimum-jerk moves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

import numpy as np

from dzarm.envs.arrays import FloatArray
from dzarm.envs.dynamics import (
    MAX_SINES,
    MAX_WAYPOINTS,
    MINIMUM_JERK_REFERENCE,
    SINE_REFERENCE,
    SINE_SUM_REFERENCE,
    TRAJECTORY_WIDTH,
    disturbance_terms,
    reference_terms,
    trajectory,
    trajectory_scale_terms,
)
from dzarm.envs.validation import integer, real_number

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
                t,
                np.asarray(self.l2_amplitude),
                np.asarray(self.l2_phase),
                self.l2_frequency,
                self.l2_decay,
                np.asarray(self.persistent_amplitude),
                np.asarray(self.persistent_phase),
                self.persistent_frequency,
            )
        )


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


def _as_pairs(owner: object, name: str, value: Any, low: int, high: int) -> tuple[Pair, ...]:
    """``value`` as ``low`` to ``high`` pairs of finite floats (one pair per item, per joint)."""
    where = f"{type(owner).__name__}.{name}"
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"{where} must be a tuple of pairs, got {value!r}") from None
    if not low <= len(items) <= high:
        raise ValueError(f"{where} must have {low} to {high} pairs, got {len(items)}: {value!r}")
    pairs = tuple(_as_pair(owner, f"{name}[{k}]", item) for k, item in enumerate(items))
    for k, pair in enumerate(pairs):
        for j, v in enumerate(pair):
            _check_finite(owner, f"{name}[{k}][{j}]", v)
    return pairs


@dataclass(frozen=True)
class Reference:
    """Desired joint trajectory theta_d(t) = amplitude * sin(frequency t) (eq. 49).

    Kind :data:`~dzarm.envs.dynamics.SINE_REFERENCE` of the reference family (docs/model.md
    §2); its scale row is exactly ``[A1, A2, w]``.

    Attributes:
        amplitude: Per-joint amplitude [rad].
        frequency: Angular frequency [rad/s], > 0.
    """

    amplitude: Pair = (0.9, -1.8)
    frequency: float = 4.0
    kind: ClassVar[int] = SINE_REFERENCE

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

    def as_row(self) -> FloatArray:
        """The parameter row the kernels read, ``[A1, A2, w, 0, ...]`` (TRAJECTORY_WIDTH,)."""
        row = np.zeros(TRAJECTORY_WIDTH)
        row[:3] = (*self.amplitude, self.frequency)
        return row

    @property
    def scale(self) -> FloatArray:
        """``[A1, A2, w]``, what controllers are given (``set_references``)."""
        return np.array([*self.amplitude, self.frequency])

    def __str__(self) -> str:
        a1, a2 = self.amplitude
        return f"eq. 49: ({a1:g}, {a2:g}) sin {self.frequency:g}t"


@dataclass(frozen=True)
class SineSum:
    """Per joint an offset plus K sinusoids: theta_d_j = c_j + sum_k A_jk sin(w_jk t + phi_jk).

    Kind :data:`~dzarm.envs.dynamics.SINE_SUM_REFERENCE` (docs/model.md §2). Component k of
    joint j has its own amplitude, angular frequency and phase.

    Attributes:
        offset: The offset c_j per joint [rad].
        amplitude: A_k per component, one value per joint [rad]: 1 to MAX_SINES (3) pairs.
        frequency: w_k per component and joint [rad/s], each > 0; as many pairs.
        phase: phi_k per component and joint [rad]; as many pairs.
    """

    offset: Pair = (0.0, 0.0)
    amplitude: tuple[Pair, ...] = ((0.3, 0.6),)
    frequency: tuple[Pair, ...] = ((2.0, 2.0),)
    phase: tuple[Pair, ...] = ((0.0, 0.0),)
    kind: ClassVar[int] = SINE_SUM_REFERENCE

    def __post_init__(self) -> None:
        _set_pairs(self, "offset")
        for j, v in enumerate(self.offset):
            _check_finite(self, f"offset[{j}]", v)
        for name in ("amplitude", "frequency", "phase"):
            object.__setattr__(self, name, _as_pairs(self, name, getattr(self, name), 1, MAX_SINES))
        counts = {len(self.amplitude), len(self.frequency), len(self.phase)}
        if len(counts) != 1:
            raise ValueError(
                "SineSum.amplitude, frequency and phase must have one pair per component each, "
                f"got {len(self.amplitude)}, {len(self.frequency)} and {len(self.phase)}"
            )
        for k, pair in enumerate(self.frequency):
            for j, w in enumerate(pair):
                _check_positive(self, f"frequency[{k}][{j}]", w)

    @property
    def components(self) -> int:
        """K, the number of sinusoids per joint."""
        return len(self.amplitude)

    def as_row(self) -> FloatArray:
        """The parameter row: ``[c1, c2]``, then per component ``[A1, A2, w1, w2, phi1, phi2]``.

        Components past K have A = 0 (and w = 1 rad/s, phi = 0): they add nothing.
        """
        row = np.zeros(TRAJECTORY_WIDTH)
        row[:2] = self.offset
        for k in range(MAX_SINES):
            if k < self.components:
                row[2 + 6 * k : 8 + 6 * k] = (
                    *self.amplitude[k],
                    *self.frequency[k],
                    *self.phase[k],
                )
            else:
                row[4 + 6 * k : 6 + 6 * k] = 1.0
        return row

    @classmethod
    def from_row(cls, row: FloatArray, components: int) -> SineSum:
        """The reference of a parameter row (the inverse of :meth:`as_row`), checked."""
        x = [float(v) for v in row]
        blocks = [x[2 + 6 * k : 8 + 6 * k] for k in range(components)]
        return cls(
            offset=(x[0], x[1]),
            amplitude=tuple((b[0], b[1]) for b in blocks),
            frequency=tuple((b[2], b[3]) for b in blocks),
            phase=tuple((b[4], b[5]) for b in blocks),
        )

    @property
    def scale(self) -> FloatArray:
        """The scale row ``[A1, A2, w]`` (docs/model.md §2).

        A_j = |c_j| + sum_k |A_jk| bounds |theta_d_j|; w is the largest amplitude-weighted
        mean frequency of a joint.
        """
        return np.array(trajectory_scale_terms(self.kind, self.as_row()), dtype=np.float64)

    def __call__(self, t: float | FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (theta_d, dtheta_d, ddtheta_d) at time(s) ``t``, each ``t.shape + (2,)``."""
        return trajectory(self.kind, self.as_row(), t)

    def __str__(self) -> str:
        return f"{self.components} sinusoids per joint"


@dataclass(frozen=True)
class PointToPoint:
    """Minimum-jerk moves between waypoints, with a rest at each (docs/model.md §2).

    Kind :data:`~dzarm.envs.dynamics.MINIMUM_JERK_REFERENCE`. From t = 0 the arm rests at
    waypoint 0 for ``rest_seconds``, then moves to waypoint 1 in ``move_seconds`` along the
    quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, rests there, and so on; after the last
    waypoint it moves back to the first, so the reference is defined for every t.

    Attributes:
        waypoints: Joint angles (q1, q2) of each waypoint [rad], 2 to MAX_WAYPOINTS (6) pairs.
        move_seconds: Duration of each move [s], > 0.
        rest_seconds: Duration of each rest [s], >= 0.
    """

    waypoints: tuple[Pair, ...] = ((0.0, 0.0), (0.5, -1.0))
    move_seconds: float = 1.0
    rest_seconds: float = 0.5
    kind: ClassVar[int] = MINIMUM_JERK_REFERENCE

    def __post_init__(self) -> None:
        pairs = _as_pairs(self, "waypoints", self.waypoints, 2, MAX_WAYPOINTS)
        object.__setattr__(self, "waypoints", pairs)
        for name in ("move_seconds", "rest_seconds"):
            object.__setattr__(self, name, float(getattr(self, name)))
        _check_positive(self, "move_seconds", self.move_seconds)
        _check_finite(self, "rest_seconds", self.rest_seconds)
        if self.rest_seconds < 0.0:
            raise ValueError(f"PointToPoint.rest_seconds must be >= 0, got {self.rest_seconds!r}")

    def as_row(self) -> FloatArray:
        """The parameter row ``[W, T_move, T_rest, q1_0, q2_0, q1_1, q2_1, ...]``."""
        row = np.zeros(TRAJECTORY_WIDTH)
        row[:3] = (len(self.waypoints), self.move_seconds, self.rest_seconds)
        row[3 : 3 + 2 * len(self.waypoints)] = np.ravel(self.waypoints)
        return row

    @classmethod
    def from_row(cls, row: FloatArray) -> PointToPoint:
        """The reference of a parameter row (the inverse of :meth:`as_row`), checked."""
        x = [float(v) for v in row]
        count = int(x[0])
        return cls(
            waypoints=tuple((x[3 + 2 * k], x[4 + 2 * k]) for k in range(count)),
            move_seconds=x[1],
            rest_seconds=x[2],
        )

    @property
    def scale(self) -> FloatArray:
        """``[A1, A2, w]``: A_j = max_k |q_jk| bounds |theta_d_j|; w = pi / T_move."""
        return np.array(trajectory_scale_terms(self.kind, self.as_row()), dtype=np.float64)

    @property
    def cycle_seconds(self) -> float:
        """The period of the reference: W (T_rest + T_move) [s]."""
        return len(self.waypoints) * (self.rest_seconds + self.move_seconds)

    def __call__(self, t: float | FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return (theta_d, dtheta_d, ddtheta_d) at time(s) ``t``, each ``t.shape + (2,)``."""
        return trajectory(self.kind, self.as_row(), t)

    def __str__(self) -> str:
        return f"{len(self.waypoints)} minimum-jerk moves"


TrackedReference = Reference | SineSum | PointToPoint
"""One episode's reference: eq. 49, a sum of sinusoids or point-to-point moves."""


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
        elements: The values of the actuator elements registered beyond the dead-zone and the
            saturation (:mod:`dzarm.envs.elements`): ``((name, ((param, per-joint values),
            ...)), ...)``; empty for the built-in chain.
    """

    arm: ArmParams = field(default_factory=ArmParams)
    deadzone: DeadZoneParams = field(default_factory=DeadZoneParams)
    disturbance: Disturbance = field(default_factory=Disturbance)
    payload: float = 0.0
    elements: tuple[tuple[str, tuple[tuple[str, tuple[float, ...]], ...]], ...] = ()

    @property
    def beta(self) -> FloatArray:
        """True base parameters (a1, a2, a3) [kg m^2]."""
        return self.arm.beta
