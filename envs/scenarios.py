"""Named, typed scenarios: what the true plant is and how an episode of it is drawn.

A :class:`Scenario` fixes the true arm, the dead-zone, the disturbance, the sensor noise, the
initial-state rule, the reference, the torque limits, the episode length and the control
period, each with its randomisation range. The reference is eq. 49 unless the scenario draws
one per episode (:class:`SineSumDraw`, :class:`PointToPointDraw`, or a :class:`ReferenceMix`
of them; docs/model.md §2). :meth:`Scenario.sample` draws one episode's :class:`EpisodeSpec` from
a numpy ``Generator`` (the env's ``np_random``). ``SCENARIOS`` is the registry; ``TEST_SET``
names the held-out scenarios used for comparisons, whose ranges differ from ``randomized``.

The table in README.md ("Scenarios") is checked against this registry by the tests.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, ClassVar, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.dynamics import (
    MAX_SINES,
    MAX_WAYPOINTS,
    MINIMUM_JERK_REFERENCE,
    SINE_SUM_REFERENCE,
    TRAJECTORY_WIDTH,
    trajectory_scale_terms,
    trajectory_start,
)
from dzarm.envs.params import (
    DEFAULT_TORQUE_LIMIT,
    NOMINAL_ARM,
    PAPER_DEADZONE,
    ArmParams,
    DeadZoneParams,
    Disturbance,
    Pair,
    PointToPoint,
    Reference,
    SensorNoise,
    SineSum,
    TimeParams,
    TrackedReference,
    Truth,
)
from dzarm.envs.validation import MAX_INT64, brief, integer, real_number

FloatArray = NDArray[np.float64]

InitialRule = Literal["reference", "rest"]


@dataclass(frozen=True)
class Range:
    """A closed interval sampled uniformly; ``low == high`` is a fixed value.

    Attributes:
        low: Lower end.
        high: Upper end, >= low.
    """

    low: float
    high: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "low", float(self.low))
        object.__setattr__(self, "high", float(self.high))
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ValueError(f"Range bounds must be finite, got [{self.low}, {self.high}]")
        if self.high < self.low:
            raise ValueError(f"Range.high must be >= low, got [{self.low}, {self.high}]")

    @classmethod
    def fixed(cls, value: float) -> Range:
        """A degenerate range that always gives ``value``."""
        return cls(value, value)

    def sample(self, rng: np.random.Generator, size: int | None = None) -> np.ndarray:
        """Draw uniformly; a fixed range draws nothing from ``rng``."""
        if self.low == self.high:
            return np.full(() if size is None else size, self.low)
        return rng.uniform(self.low, self.high, size)

    def __str__(self) -> str:
        return f"{self.low:g}" if self.low == self.high else f"U({self.low:g}, {self.high:g})"


ONE = Range.fixed(1.0)
ZERO = Range.fixed(0.0)


@dataclass(frozen=True)
class InitialState:
    """Rule for the initial state.

    ``"reference"`` starts on the reference (theta = theta_d(0), dtheta = dtheta_d(0));
    ``"rest"`` starts at theta = theta_d(0) with zero velocity (the paper's literal start).
    Uniform offsets are then added per joint.

    Attributes:
        rule: ``"reference"`` or ``"rest"``.
        theta_offset: Offset range added to each joint angle [rad].
        dtheta_offset: Offset range added to each joint rate [rad/s].
    """

    rule: InitialRule = "reference"
    theta_offset: Range = ZERO
    dtheta_offset: Range = ZERO

    def __post_init__(self) -> None:
        if self.rule not in ("reference", "rest"):
            raise ValueError(f"InitialState.rule must be 'reference' or 'rest', got {self.rule!r}")


PHASE = Range(0.0, 2.0 * math.pi)
"""A phase drawn uniformly over a turn [rad]."""


def _range_pair(owner: str, name: str, value: Any) -> tuple[Range, Range]:
    """``value`` as one :class:`Range` per joint, or a clear error."""
    if not (isinstance(value, tuple) and len(value) == 2 and
            all(isinstance(r, Range) for r in value)):  # fmt: skip
        raise ValueError(f"{owner}.{name} must be a pair of Ranges (one per joint), "
                         f"got {brief(value)}")  # fmt: skip
    return value


def _check_range(owner: str, name: str, value: Any, *, low: float, strict: bool) -> None:
    """A :class:`Range` whose lower end is > ``low`` (``strict``) or >= ``low``."""
    if not isinstance(value, Range):
        raise ValueError(f"{owner}.{name} must be a Range, got {brief(value)}")
    if value.low < low or (strict and value.low == low):
        raise ValueError(f"{owner}.{name} must be {'>' if strict else '>='} {low:g}, got {value}")


@dataclass(frozen=True)
class SineSumDraw:
    """Sums of sinusoids (:class:`~dzarm.envs.params.SineSum`) drawn per episode.

    Each joint j draws its offset from ``offset[j]`` and, for each of its ``components``
    sinusoids, an amplitude from ``amplitude[j]``, an angular frequency from ``frequency`` and a
    phase from ``phase``, all independent and uniform. So |theta_d_j| <= max|offset_j| +
    K max amplitude_j, |dtheta_d_j| <= K max amplitude_j max w and |ddtheta_d_j| <= K max
    amplitude_j (max w)^2.

    Attributes:
        components: K sinusoids per joint, 1 to MAX_SINES (3).
        offset: Range of the offset c_j, one per joint [rad].
        amplitude: Range of each amplitude A_jk, one per joint [rad], >= 0.
        frequency: Range of each angular frequency w_jk [rad/s], > 0.
        phase: Range of each phase phi_jk [rad].
    """

    components: int = 2
    offset: tuple[Range, Range] = (ZERO, ZERO)
    amplitude: tuple[Range, Range] = (Range(0.3, 0.45), Range(0.5, 0.75))
    frequency: Range = Range(0.9, 2.3)
    phase: Range = PHASE
    kind: ClassVar[int] = SINE_SUM_REFERENCE

    def __post_init__(self) -> None:
        owner = type(self).__name__
        integer(f"{owner}.components", self.components, 1, MAX_SINES)
        _range_pair(owner, "offset", self.offset)
        for j, r in enumerate(_range_pair(owner, "amplitude", self.amplitude)):
            _check_range(owner, f"amplitude[{j}]", r, low=0.0, strict=False)
        _check_range(owner, "frequency", self.frequency, low=0.0, strict=True)
        _check_range(owner, "phase", self.phase, low=-math.inf, strict=False)

    def block(self) -> list[Range]:
        """One range per entry of the :meth:`SineSum.as_row` parameter row (fixed where unused)."""
        block = [self.offset[0], self.offset[1]]
        for k in range(MAX_SINES):
            if k < self.components:
                block += [*self.amplitude, self.frequency, self.frequency, self.phase, self.phase]
            else:
                block += [ZERO, ZERO, ONE, ONE, ZERO, ZERO]
        return block

    def peak_bounds(self) -> FloatArray:
        """Bounds on |theta_d_j|, |dtheta_d_j|, |ddtheta_d_j| over every draw and t, (3, 2).

        In rad, rad/s, rad/s^2; attained when the phases line up.
        """
        w = self.frequency.high
        out = np.zeros((3, 2))
        for j in range(2):
            offset, total = self.offset[j], self.components * self.amplitude[j].high
            out[:, j] = (max(abs(offset.low), abs(offset.high)) + total, total * w, total * w * w)
        return out

    def reference(self, row: list[float]) -> SineSum:
        """The drawn reference of a parameter row (values from this validated draw)."""
        parts = [row[2 + 6 * k : 8 + 6 * k] for k in range(self.components)]
        return _trusted(SineSum, offset=(row[0], row[1]),
                        amplitude=tuple((p[0], p[1]) for p in parts),
                        frequency=tuple((p[2], p[3]) for p in parts),
                        phase=tuple((p[4], p[5]) for p in parts))  # fmt: skip

    def __str__(self) -> str:
        a1, a2 = self.amplitude
        c1, c2 = self.offset
        offset = "" if self.offset == (ZERO, ZERO) else f", offset {c1}/{c2} rad"
        return (f"{self.components} sines/joint, A {a1}/{a2} rad, w {self.frequency} rad/s"
                f"{offset}")  # fmt: skip


@dataclass(frozen=True)
class PointToPointDraw:
    """Point-to-point minimum-jerk moves (:class:`~dzarm.envs.params.PointToPoint`), drawn.

    Each of the ``waypoints`` waypoints draws joint j's angle from ``position[j]``; the move
    and rest durations are drawn once per episode. A move of distance D in T has peak rate
    1.875 D / T and peak acceleration 5.774 D / T^2 (10 / sqrt 3).

    Attributes:
        waypoints: W, 2 to MAX_WAYPOINTS (6).
        position: Range of the waypoints' angles, one per joint [rad].
        move_seconds: Range of the move duration [s], > 0.
        rest_seconds: Range of the rest duration [s], >= 0.
    """

    waypoints: int = 4
    position: tuple[Range, Range] = (Range(-0.5, 0.5), Range(-1.0, 1.0))
    move_seconds: Range = Range(1.1, 1.8)
    rest_seconds: Range = Range(0.6, 1.2)
    kind: ClassVar[int] = MINIMUM_JERK_REFERENCE

    def __post_init__(self) -> None:
        owner = type(self).__name__
        integer(f"{owner}.waypoints", self.waypoints, 2, MAX_WAYPOINTS)
        _range_pair(owner, "position", self.position)
        _check_range(owner, "move_seconds", self.move_seconds, low=0.0, strict=True)
        _check_range(owner, "rest_seconds", self.rest_seconds, low=0.0, strict=False)

    def block(self) -> list[Range]:
        """One range per entry of the :meth:`PointToPoint.as_row` parameter row."""
        block = [Range.fixed(self.waypoints), self.move_seconds, self.rest_seconds]
        block += [*self.position] * self.waypoints
        return block + [ZERO] * (TRAJECTORY_WIDTH - len(block))

    def peak_bounds(self) -> FloatArray:
        """Bounds on |theta_d_j|, |dtheta_d_j|, |ddtheta_d_j| over every draw and t, (3, 2).

        In rad, rad/s, rad/s^2: a move of distance D in T peaks at 1.875 D / T and 10 D /
        (sqrt(3) T^2), with D at most the width of the waypoint box.
        """
        t = self.move_seconds.low
        out = np.zeros((3, 2))
        for j, box in enumerate(self.position):
            distance = box.high - box.low
            out[:, j] = (max(abs(box.low), abs(box.high)), 1.875 * distance / t,
                         10.0 / math.sqrt(3.0) * distance / t**2)  # fmt: skip
        return out

    def reference(self, row: list[float]) -> PointToPoint:
        """The drawn reference of a parameter row (values from this validated draw)."""
        waypoints = tuple((row[3 + 2 * k], row[4 + 2 * k]) for k in range(self.waypoints))
        return _trusted(PointToPoint, waypoints=waypoints, move_seconds=row[1],
                        rest_seconds=row[2])  # fmt: skip

    def __str__(self) -> str:
        q1, q2 = self.position
        return (f"{self.waypoints} min-jerk moves, q {q1}/{q2} rad, move {self.move_seconds} s, "
                f"rest {self.rest_seconds} s")  # fmt: skip


SingleReference = TrackedReference | SineSumDraw | PointToPointDraw
"""A reference fixed for every episode, or one family drawn per episode."""
MAX_REFERENCE_OPTIONS = 4
"""Most options of a :class:`ReferenceMix`."""


@dataclass(frozen=True)
class ReferenceMix:
    """Each episode picks one option, with probability proportional to its weight.

    Attributes:
        options: ``(weight, reference)`` pairs, 1 to MAX_REFERENCE_OPTIONS (4); a weight is
            > 0 and a reference is fixed or a draw (not another mix).
        label: A short name for tables.
    """

    options: tuple[tuple[float, SingleReference], ...]
    label: str = "mix"

    def __post_init__(self) -> None:
        options = self.options
        if not (isinstance(options, tuple) and 1 <= len(options) <= MAX_REFERENCE_OPTIONS):
            raise ValueError(f"ReferenceMix.options must be a tuple of 1 to "
                             f"{MAX_REFERENCE_OPTIONS} (weight, reference) pairs, "
                             f"got {brief(options)}")  # fmt: skip
        checked = []
        for k, option in enumerate(options):
            if not (isinstance(option, tuple) and len(option) == 2):
                raise ValueError(f"ReferenceMix.options[{k}] must be a (weight, reference) pair, "
                                 f"got {brief(option)}")  # fmt: skip
            weight = real_number(f"ReferenceMix.options[{k}] weight", option[0], positive=True)
            if not isinstance(option[1], SINGLE_REFERENCE_TYPES):
                raise ValueError(f"ReferenceMix.options[{k}] must hold a fixed reference or a "
                                 f"draw, got {brief(option[1])}")  # fmt: skip
            checked.append((weight, option[1]))
        object.__setattr__(self, "options", tuple(checked))

    def __str__(self) -> str:
        return describe_reference(self)


SINGLE_REFERENCE_TYPES = (Reference, SineSum, PointToPoint, SineSumDraw, PointToPointDraw)
ReferenceSource = SingleReference | ReferenceMix
"""What a scenario's ``reference`` may be."""


def reference_options(source: ReferenceSource) -> tuple[tuple[float, SingleReference], ...]:
    """The ``(weight, reference)`` options of a scenario's reference (one unless a mix)."""
    return source.options if isinstance(source, ReferenceMix) else ((1.0, source),)


def _reference_block(source: SingleReference) -> list[Range]:
    """The ranges of a reference's parameter row: fixed values for a fixed reference."""
    if isinstance(source, SineSumDraw | PointToPointDraw):
        return source.block()
    return [Range.fixed(float(x)) for x in source.as_row()]


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything drawn for one episode.

    Attributes:
        truth: The true plant (arm, dead-zone, disturbance, payload).
        noise: Sensor noise of this episode.
        initial_state: ``[theta1, theta2, dtheta1, dtheta2]`` at t = 0.
        reference: The reference the episode tracks (eq. 49 unless the scenario draws one).
    """

    truth: Truth
    noise: SensorNoise
    initial_state: tuple[float, float, float, float]
    reference: TrackedReference = field(default_factory=Reference)


@dataclass(frozen=True)
class Scenario:
    """A named family of episodes.

    Scale ranges multiply the nominal value; each joint and each side draws its own scale.

    Attributes:
        name: Registry key.
        description: One line for tables and ``--help``.
        arm: True arm before payload and mass scaling.
        payload: Tip payload mass range [kg].
        mass_scale: Range of the factor on both links' masses and inertias (model mismatch).
        deadzone: Nominal true dead-zone.
        deadzone_scale: Range of the factor on each break point b_r, b_l.
        slope_scale: Range of the factor on each joint's slope mu (both sides, per A2).
        disturbance: Disturbance model at unit amplitude scale.
        disturbance_scale: Range of the factor on both disturbance amplitudes.
        random_phase: Draw the disturbance phases uniformly in [0, 2 pi).
        noise: Sensor noise at unit scale.
        noise_scale: Range of the factor on the noise standard deviations.
        initial: Initial-state rule (on the reference: on the episode's drawn reference).
        reference: Desired trajectory: eq. 49 (the default), another fixed reference, or a
            draw per episode (docs/model.md §2).
        torque_limit: Actuator saturation per joint [N m].
        episode_seconds: Episode length [s].
        time: Control period and integrator substeps.
    """

    name: str
    description: str
    arm: ArmParams = NOMINAL_ARM
    payload: Range = ZERO
    mass_scale: Range = ONE
    deadzone: DeadZoneParams = PAPER_DEADZONE
    deadzone_scale: Range = ONE
    slope_scale: Range = ONE
    disturbance: Disturbance = field(default_factory=Disturbance)
    disturbance_scale: Range = ONE
    random_phase: bool = False
    noise: SensorNoise = field(default_factory=SensorNoise)
    noise_scale: Range = ONE
    initial: InitialState = field(default_factory=InitialState)
    reference: ReferenceSource = field(default_factory=Reference)
    torque_limit: Pair = DEFAULT_TORQUE_LIMIT
    episode_seconds: float = 10.0
    time: TimeParams = field(default_factory=TimeParams)

    def __post_init__(self) -> None:
        limit = tuple(float(v) for v in self.torque_limit)
        object.__setattr__(self, "torque_limit", limit)
        if len(limit) != 2 or not all(v > 0.0 for v in limit):
            raise ValueError(f"Scenario.torque_limit must be two values > 0, got {limit!r}")
        seconds = real_number("Scenario.episode_seconds", self.episode_seconds, positive=True)
        object.__setattr__(self, "episode_seconds", seconds)
        if not isinstance(self.time, TimeParams):
            raise ValueError(f"Scenario.time must be a TimeParams, got {brief(self.time)}")
        ratio = seconds / self.time.control_period
        if not (math.isfinite(ratio) and 1 <= round(ratio) <= MAX_INT64):
            raise ValueError(
                f"Scenario {self.name!r}: episode_seconds={seconds:g} s at control_period="
                f"{self.time.control_period:g} s gives {ratio:g} control steps; needs 1 to 2**63-1"
            )
        if self.payload.low < 0.0:
            raise ValueError(f"Scenario.payload must be >= 0 kg, got {self.payload}")
        for name in ("mass_scale", "deadzone_scale", "slope_scale"):
            if getattr(self, name).low <= 0.0:
                raise ValueError(f"Scenario.{name} must be > 0, got {getattr(self, name)}")
        for name in ("disturbance_scale", "noise_scale"):
            if getattr(self, name).low < 0.0:
                raise ValueError(f"Scenario.{name} must be >= 0, got {getattr(self, name)}")
        if not isinstance(self.reference, (*SINGLE_REFERENCE_TYPES, ReferenceMix)):
            raise ValueError(
                f"Scenario.reference must be a Reference, SineSum, PointToPoint, SineSumDraw, "
                f"PointToPointDraw or ReferenceMix, got {brief(self.reference)}"
            )

    @property
    def max_episode_steps(self) -> int:
        """Control steps in one episode: ``episode_seconds / control_period``, rounded.

        Every env of this package ends its episodes there (truncated), whatever the period.
        """
        return round(self.episode_seconds / self.time.control_period)

    @property
    def seed_salt(self) -> int:
        """A stable per-scenario number mixed into seeds, so seed s differs across scenarios."""
        return zlib.crc32(self.name.encode())

    def sample(self, rng: np.random.Generator) -> EpisodeSpec:
        """Draw one episode's true plant, noise and initial state from ``rng``."""
        return self.sampler.episode(self.sampler.draw(rng))

    @cached_property
    def sampler(self) -> EpisodeSampler:
        """This scenario's :class:`EpisodeSampler` (built once per scenario object)."""
        return EpisodeSampler(self)


# --- fast episode draws --------------------------------------------------------------------

# The entries of an episode's draw vector (EpisodeSampler): every factor and offset of one
# episode, drawn or fixed, in the order Scenario.sample has always drawn them.
PAYLOAD, MASS, B_SCALE, MU_SCALE, DIST_SCALE, PHASES, NOISE_SCALE, THETA_OFF, DTHETA_OFF = (
    0,
    1,
    2,
    6,
    8,
    9,
    13,
    14,
    16,
)
DRAW_WIDTH = 18
"""Width of the plant part of the draw vector; the reference part follows."""
REFERENCE_CHOICE = 18
"""The uniform in [0, 1) that picks a :class:`ReferenceMix` option (0 with one option)."""
REFERENCE_BLOCKS = 19
"""Where the reference options' parameter rows start: option o at ``REFERENCE_BLOCKS + o *
TRAJECTORY_WIDTH``, laid out as its ``as_row`` (fixed entries from the base vector)."""

_T = TypeVar("_T")


def _trusted(cls: type[_T], **values: Any) -> _T:
    """A frozen dataclass from values known valid, without its checks (fast, same object)."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


class EpisodeSampler:
    """A scenario's episode draws, as one vector per episode (built by :attr:`Scenario.sampler`).

    An episode is a vector of ``DRAW_WIDTH`` plant numbers (payload, mass scale, four
    break-point scales, two slope scales, disturbance scale, four phases, noise scale, four
    initial offsets), then the reference's: the option choice and each option's parameter row
    (:data:`REFERENCE_CHOICE`, :data:`REFERENCE_BLOCKS`). The random ones come from a single
    ``rng.random(count)`` call mapped as ``low + (high - low) * u``, which is how
    ``Generator.uniform`` draws, plant values first in the order ``Scenario.sample`` has
    always drawn them, so an episode of a scenario with a fixed reference is bit for bit what
    the per-field draws gave; fixed ranges draw nothing. :meth:`episode` turns a vector into
    the :class:`EpisodeSpec` dataclasses (on demand), :attr:`consts` is what
    :mod:`dzarm.envs.batch` needs to write it into a batch.

    Attributes:
        count: Uniform draws per episode.
        base: The vector with every fixed value (and the phases when they are not drawn).
        slots: Where the drawn values go in the vector, (count,).
        mass_varies: Whether the payload or the mass scale is drawn (then beta is computed
            per episode; otherwise it is :attr:`beta`).
        options: The reference's ``(weight, reference)`` options.
        thresholds: Option o is chosen when the choice uniform is below ``thresholds[o]`` and
            not below the ones before (cumulative weights, the last exactly 1).
    """

    def __init__(self, scenario: Scenario) -> None:
        sc = scenario
        self.scenario = sc
        d = sc.disturbance
        ranges: list[tuple[int, Range]] = [(PAYLOAD, sc.payload), (MASS, sc.mass_scale)]
        ranges += [(B_SCALE + j, sc.deadzone_scale) for j in range(4)]
        ranges += [(MU_SCALE + j, sc.slope_scale) for j in range(2)]
        ranges += [(DIST_SCALE, sc.disturbance_scale)]
        if sc.random_phase and d.active:
            ranges += [(PHASES + j, Range(0.0, 2.0 * np.pi)) for j in range(4)]
        ranges += [(NOISE_SCALE, sc.noise_scale)]
        ranges += [(THETA_OFF + j, sc.initial.theta_offset) for j in range(2)]
        ranges += [(DTHETA_OFF + j, sc.initial.dtheta_offset) for j in range(2)]
        self.options = reference_options(sc.reference)
        weights = np.array([w for w, _ in self.options])
        self.thresholds = np.cumsum(weights) / weights.sum()
        self.thresholds[-1] = 1.0
        ranges += [(REFERENCE_CHOICE, Range(0.0, 1.0) if len(self.options) > 1 else ZERO)]
        for o, (_, source) in enumerate(self.options):
            start = REFERENCE_BLOCKS + o * TRAJECTORY_WIDTH
            ranges += [(start + c, r) for c, r in enumerate(_reference_block(source))]
        base = np.zeros(REFERENCE_BLOCKS + len(self.options) * TRAJECTORY_WIDTH)
        base[PHASES : PHASES + 4] = (*d.l2_phase, *d.persistent_phase)
        drawn = []
        for slot, r in ranges:
            if r.low == r.high:
                base[slot] = r.low
            else:
                drawn.append((slot, r))
        self.base = base
        self.count = len(drawn)
        self.slots = np.array([slot for slot, _ in drawn], dtype=np.int64)
        self._low = np.array([r.low for _, r in drawn])
        self._span = np.array([r.high - r.low for _, r in drawn])
        self.mass_varies = (
            sc.payload.low != sc.payload.high or sc.mass_scale.low != sc.mass_scale.high
        )
        self.reference_drawn = any(slot >= REFERENCE_CHOICE for slot, _ in drawn)
        """Whether the reference differs between episodes (else it is ``options[0]``'s)."""
        self._rest_start = sc.initial.rule != "reference"
        self._x0 = None if self.reference_drawn else self._reference_start(base)
        # the arm of a scenario whose mass is fixed (else the lower ends, a placeholder)
        self._arm0 = sc.arm.scaled(sc.mass_scale.low).with_payload(sc.payload.low)
        self.beta = self._arm0.beta
        self.noisy = sc.noise.active
        """Whether an episode can have sensor noise (then only if its noise scale is > 0)."""
        self._fixed: EpisodeSpec | None = None

    def draw(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """One episode's vector, from ``count`` uniform draws of ``rng`` (none if fixed)."""
        if self.count == 0:
            return self.base
        v = self.base.copy()
        v[self.slots] = self._low + self._span * rng.random(self.count)
        return v

    def option(self, v: NDArray[np.float64]) -> int:
        """The reference option of episode ``v``: the first whose threshold exceeds the choice."""
        choice, o = v[REFERENCE_CHOICE], 0
        while o < len(self.options) - 1 and not choice < self.thresholds[o]:
            o += 1
        return o

    def reference_row(self, v: NDArray[np.float64]) -> tuple[int, NDArray[np.float64]]:
        """Episode ``v``'s reference as (kind, parameter row), what the kernels read."""
        o = self.option(v)
        start = REFERENCE_BLOCKS + o * TRAJECTORY_WIDTH
        return self.options[o][1].kind, v[start : start + TRAJECTORY_WIDTH]

    def reference(self, v: NDArray[np.float64]) -> TrackedReference:
        """Episode ``v``'s reference as a dataclass."""
        o = self.option(v)
        source = self.options[o][1]
        if not isinstance(source, SineSumDraw | PointToPointDraw):
            return source
        start = REFERENCE_BLOCKS + o * TRAJECTORY_WIDTH
        return source.reference(v[start : start + TRAJECTORY_WIDTH].tolist())

    def _reference_start(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """``[theta_d(0), dtheta_d(0)]`` of episode ``v`` (zero rates for a rest start).

        The compiled formulas of the env's start: :func:`dzarm.envs.dynamics.trajectory_start`.
        """
        kind, row = self.reference_row(v)
        q1, q2, dq1, dq2 = trajectory_start(float(kind), row)
        return np.array([q1, q2, 0.0, 0.0] if self._rest_start else [q1, q2, dq1, dq2])

    def arm(self, v: NDArray[np.float64]) -> ArmParams:
        """``arm.scaled(mass_scale).with_payload(payload)`` of ``v``: the same arithmetic."""
        if not self.mass_varies:
            return self._arm0
        a, scale, mass = self.scenario.arm, float(v[MASS]), float(v[PAYLOAD])
        m1, m2, inertia1, inertia2 = a.m1 * scale, a.m2 * scale, a.I1 * scale, a.I2 * scale
        r2 = a.r2
        if mass != 0.0:  # ArmParams.with_payload (docs/model.md §1, parallel-axis rule)
            m2_new = m2 + mass
            r2_new = (m2 * r2 + mass * a.l2) / m2_new
            inertia2 = inertia2 + m2 * (r2 - r2_new) ** 2 + mass * (a.l2 - r2_new) ** 2
            m2, r2 = m2_new, r2_new
        return _trusted(ArmParams, m1=m1, m2=m2, l1=a.l1, l2=a.l2, r1=a.r1, r2=r2, I1=inertia1,
                        I2=inertia2)  # fmt: skip

    def initial_state(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """``[theta1, theta2, dtheta1, dtheta2]`` at t = 0 of episode ``v``.

        On its reference (or at rest on it), plus the drawn offsets.
        """
        x0 = self._reference_start(v) if self._x0 is None else self._x0
        return x0 + v[THETA_OFF : THETA_OFF + 4]

    def episode(
        self,
        v: NDArray[np.float64],
        initial_state: tuple[float, float, float, float] | None = None,
        arm: ArmParams | None = None,
    ) -> EpisodeSpec:
        """The :class:`EpisodeSpec` of vector ``v`` (what :meth:`Scenario.sample` returns).

        The dataclasses are built without re-running their checks: every value comes from
        this validated scenario, with the arithmetic of the checked path (Python floats, the
        same products). A scenario that draws nothing gives one shared object. ``arm`` is
        ``self.arm(v)`` if the caller has it already.
        """
        fixed = self.count == 0 and initial_state is None
        if fixed and self._fixed is not None:
            return self._fixed
        sc, dz, d = self.scenario, self.scenario.deadzone, self.scenario.disturbance
        x = v.tolist()
        b1, b2, b3, b4, m1, m2 = x[B_SCALE : B_SCALE + 6]
        mu_l = dz.left_slopes
        deadzone = _trusted(DeadZoneParams, b_r=(dz.b_r[0] * b1, dz.b_r[1] * b2),
                            b_l=(dz.b_l[0] * b3, dz.b_l[1] * b4),
                            mu_r=(dz.mu_r[0] * m1, dz.mu_r[1] * m2),
                            mu_l=(mu_l[0] * m1, mu_l[1] * m2))  # fmt: skip
        k = x[DIST_SCALE]
        a, ap = d.l2_amplitude, d.persistent_amplitude
        disturbance = _trusted(
            Disturbance, l2_amplitude=(k * a[0], k * a[1]), l2_decay=d.l2_decay,
            l2_frequency=d.l2_frequency, persistent_amplitude=(k * ap[0], k * ap[1]),
            persistent_frequency=d.persistent_frequency, l2_phase=(x[PHASES], x[PHASES + 1]),
            persistent_phase=(x[PHASES + 2], x[PHASES + 3]),
        )  # fmt: skip
        n = x[NOISE_SCALE]
        noise = _trusted(SensorNoise, theta_std=sc.noise.theta_std * n,
                         dtheta_std=sc.noise.dtheta_std * n)  # fmt: skip
        if initial_state is None:
            x0 = self.initial_state(v).tolist()
            initial_state = (x0[0], x0[1], x0[2], x0[3])
        truth = _trusted(Truth, arm=self.arm(v) if arm is None else arm, deadzone=deadzone,
                         disturbance=disturbance, payload=x[PAYLOAD])  # fmt: skip
        episode = _trusted(EpisodeSpec, truth=truth, noise=noise, initial_state=initial_state,
                           reference=self.reference(v))  # fmt: skip
        if fixed:
            self._fixed = episode
        return episode

    @cached_property
    def consts(self) -> NDArray[np.float64]:
        """The scenario's constants for :func:`dzarm.envs.batch.start_kernel`, (CONSTS_WIDTH,).

        Layout (:data:`CONSTS_WIDTH` = 89): the plant row of the base vector (55, the
        columns of ``PlantBatch.packed``; a fixed reference's kind, parameter row and scale row
        are in it), the nominal dead-zone rows b_r, b_l, mu_r, mu_l (8), the disturbance
        amplitudes (l2 then persistent, 4), the noise stds at scale 1 (4), [count,
        mass_varies, noisy, rest_start] (4), a fixed reference's initial state before offsets
        (4, zeros if drawn), [number of reference options, reference_drawn] (2) and, per
        option up to MAX_REFERENCE_OPTIONS, [threshold, kind] (8).
        """
        sc, dz, d = self.scenario, self.scenario.deadzone, self.scenario.disturbance
        std = (sc.noise.theta_std, sc.noise.theta_std, sc.noise.dtheta_std, sc.noise.dtheta_std)
        kind, trajectory = self.reference_row(self.base)
        if self.reference_drawn:  # start_kernel writes the rows per episode
            kind, trajectory, scale = 0, np.zeros(TRAJECTORY_WIDTH), (0.0, 0.0, 0.0)
        else:  # what start_kernel would compute, once
            scale = trajectory_scale_terms(kind, trajectory)
        row = np.concatenate([
            self.beta, self.scenario.arm.lengths, np.zeros(8), np.zeros(12),
            scale, sc.torque_limit, np.zeros(4), [kind], trajectory,
        ])  # fmt: skip
        row[13:25] = d.as_array().reshape(-1)  # amplitudes and phases are set per episode
        options = np.zeros(2 * MAX_REFERENCE_OPTIONS)
        for o, (_, source) in enumerate(self.options):
            options[2 * o : 2 * o + 2] = (self.thresholds[o], source.kind)
        x0 = np.zeros(4) if self._x0 is None else self._x0
        return np.concatenate([
            row, [*dz.b_r, *dz.b_l, *dz.mu_r, *dz.left_slopes],
            [*d.l2_amplitude, *d.persistent_amplitude], std,
            [self.count, float(self.mass_varies), float(sc.noise.active),
             float(self._rest_start)], x0, [len(self.options), float(self.reference_drawn)],
            options,
        ])  # fmt: skip


CONSTS_WIDTH = 89
"""Width of :attr:`EpisodeSampler.consts`."""


# --- the registry ------------------------------------------------------------------------

_PAPER = Scenario(
    name="paper",
    description="The paper's setting: nominal plant, paper dead-zone, starts on the reference",
)
_DISTURBANCE = Disturbance(
    l2_amplitude=(2.0, 0.5), l2_decay=2.0, l2_frequency=3.0,
    persistent_amplitude=(0.5, 0.15), persistent_frequency=1.5,
)  # fmt: skip
_NOISE = SensorNoise(theta_std=2e-4, dtheta_std=5e-3)


def _variant(name: str, description: str, **changes: Any) -> Scenario:
    return replace(_PAPER, name=name, description=description, **changes)


# Reference draws (docs/model.md §2). The held-out ranges are disjoint from the training ones
# in every amplitude and frequency of the sums of sines (eq. 49's 4 rad/s and 0.9 / 1.8 rad
# included) and in the number, duration and rest of the point-to-point moves; offsets and
# waypoint boxes are shared. Peak demands stay within eq. 49's (tests/test_references.py).
_OFFSET = (Range(-0.3, 0.3), Range(-0.3, 0.3))
_HELD_OUT_AMPLITUDE = (Range(0.1, 0.25), Range(0.2, 0.45))  # rad
_TRAINING_AMPLITUDE = (Range(0.3, 0.45), Range(0.5, 0.75))  # rad
_WAYPOINT_BOX = (Range(-0.5, 0.5), Range(-1.0, 1.0))  # rad
HELD_OUT_SINES = SineSumDraw(components=3, offset=_OFFSET, amplitude=_HELD_OUT_AMPLITUDE,
                             frequency=Range(2.5, 3.8))  # fmt: skip
"""``test-reference``: three sinusoids per joint at 2.5 to 3.8 rad/s."""
HELD_OUT_MOVES = PointToPointDraw(
    waypoints=5, position=_WAYPOINT_BOX, move_seconds=Range(0.7, 1.0), rest_seconds=Range(0.2, 0.5)
)
"""``test-point-to-point``: five waypoints, moves of 0.7 to 1 s, rests of 0.2 to 0.5 s."""
HELD_OUT_SLOW = SineSumDraw(components=2, offset=_OFFSET, amplitude=_HELD_OUT_AMPLITUDE,
                            frequency=Range(0.25, 0.5))  # fmt: skip
"""``test-slow``: two sinusoids per joint at 0.25 to 0.5 rad/s, whose torque stays inside the
dead band (tests/test_references.py measures how much)."""
TRAINING_REFERENCES = ReferenceMix(
    options=(
        (1.0, Reference()),
        (1.0, SineSumDraw(components=2, offset=_OFFSET, amplitude=_TRAINING_AMPLITUDE,
                          frequency=Range(0.9, 2.3))),
        (1.0, PointToPointDraw(waypoints=4, position=_WAYPOINT_BOX,
                               move_seconds=Range(1.1, 1.8), rest_seconds=Range(0.6, 1.2))),
        (1.0, SineSumDraw(components=2, offset=_OFFSET, amplitude=_TRAINING_AMPLITUDE,
                          frequency=Range(0.55, 0.8))),
    ),
    label="training mix",
)  # fmt: skip
"""The training-range references: eq. 49, sums of sines, point-to-point moves and slow sines,
each with probability 1/4, at ranges disjoint from the held-out ones (``reference=`` of a
scenario; ``randomized-references`` is ``randomized`` with them)."""


_ALL = [
    _PAPER,
    _variant(
        "paper-rest",
        "The paper's literal start: theta_dot(0) = 0, torque limit 50 N m",
        initial=InitialState(rule="rest"),
        torque_limit=(50.0, 50.0),
    ),
    _variant(
        "payload",
        "A 1 kg point payload at the tip (true beta != nominal)",
        payload=Range.fixed(1.0),
    ),
    _variant(
        "weak-actuator", "Actuator slopes mu = 0.7 on both joints", slope_scale=Range.fixed(0.7)
    ),
    _variant(
        "wide-deadzone", "Dead-zone break points 1.5x the paper's", deadzone_scale=Range.fixed(1.5)
    ),
    _variant(
        "disturbance",
        "Decaying (L2) torque disturbance plus a persistent sinusoid",
        disturbance=_DISTURBANCE,
    ),
    _variant("sensor-noise", "Gaussian noise on measured theta and theta_dot", noise=_NOISE),
    _variant("long", "The paper scenario for 60 s (adaptation drift)", episode_seconds=60.0),
    _variant(
        "randomized",
        "Training distribution spanning payload, mismatch, slopes, dead-zone, disturbance, noise",
        payload=Range(0.0, 1.0),
        mass_scale=Range(0.9, 1.1),
        slope_scale=Range(0.7, 1.0),
        deadzone_scale=Range(0.8, 1.5),
        disturbance=_DISTURBANCE,
        disturbance_scale=Range(0.0, 1.0),
        random_phase=True,
        noise=_NOISE,
        noise_scale=Range(0.0, 1.0),
        initial=InitialState(theta_offset=Range(-0.02, 0.02), dtheta_offset=Range(-0.1, 0.1)),
    ),
    # Held-out set: ranges distinct from `randomized`, seeds salted by name (Scenario.seed_salt).
    _variant("test-payload", "Held-out: payload U(0.8, 1.3) kg", payload=Range(0.8, 1.3)),
    _variant("test-weak-actuator", "Held-out: slopes U(0.7, 0.85)", slope_scale=Range(0.7, 0.85)),
    _variant(
        "test-wide-deadzone", "Held-out: break points U(1.2, 1.7)x", deadzone_scale=Range(1.2, 1.7)
    ),
    _variant(
        "test-disturbance",
        "Held-out: disturbance amplitude U(0.6, 1.2)x, random phases",
        disturbance=_DISTURBANCE,
        disturbance_scale=Range(0.6, 1.2),
        random_phase=True,
    ),
    _variant(
        "test-sensor-noise",
        "Held-out: noise std U(0.8, 1.5)x",
        noise=_NOISE,
        noise_scale=Range(0.8, 1.5),
    ),
    # A healthy actuator: no dead band left to absorb the noise (docs/robust-adaptation.md).
    _variant(
        "test-healthy-noisy",
        "Held-out: a healthy actuator, break points U(0.001, 0.1)x, noise std U(0.8, 1.5)x",
        deadzone_scale=Range(0.001, 0.1),
        noise=_NOISE,
        noise_scale=Range(0.8, 1.5),
    ),
    _variant(
        "test-mixed",
        "Held-out: everything at once, at ranges distinct from randomized",
        payload=Range(0.2, 0.9),
        mass_scale=Range(0.92, 1.08),
        slope_scale=Range(0.75, 0.95),
        deadzone_scale=Range(0.9, 1.4),
        disturbance=_DISTURBANCE,
        disturbance_scale=Range(0.2, 0.8),
        random_phase=True,
        noise=_NOISE,
        noise_scale=Range(0.2, 0.8),
        initial=InitialState(theta_offset=Range(-0.01, 0.01), dtheta_offset=Range(-0.05, 0.05)),
    ),
]

# Held-out references on the paper's plant (the reference is the only factor that changes, as
# each test-* scenario changes one, test-mixed aside), and the training-range references.
_ALL += [
    _variant(
        "test-reference",
        "Held-out: sums of 3 sinusoids per joint, 2.5-3.8 rad/s, drawn per episode",
        reference=HELD_OUT_SINES,
    ),
    _variant(
        "test-point-to-point",
        "Held-out: minimum-jerk moves through 5 waypoints with rests, drawn per episode",
        reference=HELD_OUT_MOVES,
    ),
    _variant(
        "test-slow",
        "Held-out: slow sines (0.25-0.5 rad/s) whose torque dwells inside the dead band",
        reference=HELD_OUT_SLOW,
    ),
    replace(
        next(s for s in _ALL if s.name == "randomized"),
        name="randomized-references",
        description="randomized, tracking the training-range references (eq. 49 in a quarter)",
        reference=TRAINING_REFERENCES,
    ),
]

SCENARIOS: dict[str, Scenario] = {s.name: s for s in _ALL}
"""All registered scenarios by name."""

TEST_SET: tuple[str, ...] = tuple(name for name in SCENARIOS if name.startswith("test-"))
"""The held-out comparison set (``--scenarios test``)."""


def describe_reference(source: ReferenceSource) -> str:
    """A scenario's reference in a few words, for tables (eq. 49 is ``eq. 49``)."""
    if isinstance(source, ReferenceMix):
        weights = [w for w, _ in source.options]
        shares = "/".join(f"{w / sum(weights):.2g}" for w in weights)
        return f"{source.label} ({shares}): " + "; ".join(
            describe_reference(option) for _, option in source.options
        )
    return "eq. 49" if source == Reference() else str(source)


def scenario_table() -> str:
    """The scenario registry as a markdown table (README.md embeds this output)."""
    lines = [
        "| name | what it is | payload [kg] | mass scale | slope scale | dead-zone scale "
        "| disturbance | noise | reference | start | torque limit [N m] | length [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in SCENARIOS.values():
        dist = f"{s.disturbance_scale}x" if s.disturbance.active else "—"
        if s.disturbance.active and s.random_phase:
            dist += ", random phase"
        noise = f"{s.noise_scale}x" if s.noise.active else "—"
        limit = "/".join(f"{v:g}" for v in s.torque_limit)
        start: str = s.initial.rule
        if s.initial.theta_offset != ZERO or s.initial.dtheta_offset != ZERO:
            start += f" + {s.initial.theta_offset} rad, {s.initial.dtheta_offset} rad/s"
        lines.append(
            f"| `{s.name}` | {s.description} | {s.payload} | {s.mass_scale} | {s.slope_scale} | "
            f"{s.deadzone_scale} | {dist} | {noise} | {describe_reference(s.reference)} | "
            f"{start} | {limit} | {s.episode_seconds:g} |"
        )
    lines.append(
        f"| `test` | The held-out set: {', '.join(f'`{n}`' for n in TEST_SET)} "
        "| | | | | | | | | | |"
    )
    return "\n".join(lines)


def get_scenario(scenario: str | Scenario) -> Scenario:
    """Look a scenario up by name (or pass one through), with a clear error for a bad name.

    Raises:
        ValueError: For an unknown name or a value that is neither a name nor a ``Scenario``.
    """
    if isinstance(scenario, Scenario):
        return scenario
    if not isinstance(scenario, str):
        raise ValueError(
            f"unknown scenario {brief(scenario)}: a scenario is a name (str) or a Scenario; "
            f"valid names: {', '.join(SCENARIOS)}"
        )
    try:
        return SCENARIOS[scenario]
    except KeyError:
        raise ValueError(
            f"unknown scenario {brief(scenario)}; valid: {', '.join(SCENARIOS)}"
        ) from None
