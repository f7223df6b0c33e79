"""Named, typed scenarios: what the true plant is and how an episode of it is drawn.

A :class:`Scenario` fixes the true arm, the dead-zone, the disturbance, the sensor noise, the
initial-state rule, the torque limits, the episode length and the control period, each with
its randomisation range. :meth:`Scenario.sample` draws one episode's :class:`EpisodeSpec` from
a numpy ``Generator`` (the env's ``np_random``). ``SCENARIOS`` is the registry; ``TEST_SET``
names the held-out scenarios used for comparisons, whose ranges differ from ``randomized``.

The table in README.md ("Scenarios") is checked against this registry by the tests.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.params import (
    DEFAULT_TORQUE_LIMIT,
    NOMINAL_ARM,
    PAPER_DEADZONE,
    ArmParams,
    DeadZoneParams,
    Disturbance,
    Pair,
    Reference,
    SensorNoise,
    TimeParams,
    Truth,
)
from dzarm.envs.validation import MAX_INT64, brief, real_number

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


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything drawn for one episode.

    Attributes:
        truth: The true plant (arm, dead-zone, disturbance, payload).
        noise: Sensor noise of this episode.
        initial_state: ``[theta1, theta2, dtheta1, dtheta2]`` at t = 0.
    """

    truth: Truth
    noise: SensorNoise
    initial_state: tuple[float, float, float, float]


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
        initial: Initial-state rule.
        reference: Desired trajectory (eq. 49).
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
    reference: Reference = field(default_factory=Reference)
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

_T = TypeVar("_T")


def _trusted(cls: type[_T], **values: Any) -> _T:
    """A frozen dataclass from values known valid, without its checks (fast, same object)."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


class EpisodeSampler:
    """A scenario's episode draws, as one vector per episode (built by :attr:`Scenario.sampler`).

    An episode is ``DRAW_WIDTH`` numbers (payload, mass scale, four break-point scales, two
    slope scales, disturbance scale, four phases, noise scale, four initial offsets). The
    random ones come from a single ``rng.random(count)`` call mapped as ``low + (high - low)
    * u``, which is how ``Generator.uniform`` draws, in the order ``Scenario.sample`` draws
    them, so an episode is bit for bit what the per-field draws gave; fixed ranges draw
    nothing. :meth:`episode` turns a vector into the :class:`EpisodeSpec` dataclasses (on
    demand), :attr:`consts` is what :mod:`dzarm.envs.batch` needs to write it into a batch.

    Attributes:
        count: Uniform draws per episode.
        base: The vector with every fixed value (and the phases when they are not drawn).
        slots: Where the drawn values go in the vector, (count,).
        mass_varies: Whether the payload or the mass scale is drawn (then beta is computed
            per episode; otherwise it is :attr:`beta`).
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
        base = np.zeros(DRAW_WIDTH)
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
        qd, dqd, _ = sc.reference(0.0)
        dq0 = dqd if sc.initial.rule == "reference" else np.zeros(2)
        self._x0 = np.concatenate([qd, dq0])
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
        """``[theta1, theta2, dtheta1, dtheta2]`` at t = 0 of episode ``v``."""
        return self._x0 + v[THETA_OFF : THETA_OFF + 4]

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
        episode = _trusted(EpisodeSpec, truth=truth, noise=noise, initial_state=initial_state)
        if fixed:
            self._fixed = episode
        return episode

    @cached_property
    def consts(self) -> NDArray[np.float64]:
        """The scenario's constants for :func:`dzarm.envs.batch.start_kernel`, (CONSTS_WIDTH,).

        Layout (:data:`CONSTS_WIDTH` = 58): the plant row of the base vector (34, the
        columns of ``PlantBatch.packed``), the nominal dead-zone rows b_r, b_l, mu_r, mu_l
        (8), the disturbance amplitudes (l2 then persistent, 4), the noise stds at scale 1
        (4), the initial state before offsets (4), and [count, mass_varies, noisy, 0].
        """
        sc, dz, d = self.scenario, self.scenario.deadzone, self.scenario.disturbance
        std = (sc.noise.theta_std, sc.noise.theta_std, sc.noise.dtheta_std, sc.noise.dtheta_std)
        row = np.concatenate([
            self.beta, self.scenario.arm.lengths, np.zeros(8), np.zeros(12),
            [*sc.reference.amplitude, sc.reference.frequency], sc.torque_limit, np.zeros(4),
        ])  # fmt: skip
        row[13:25] = d.as_array().reshape(-1)  # amplitudes and phases are set per episode
        return np.concatenate([
            row, [*dz.b_r, *dz.b_l, *dz.mu_r, *dz.left_slopes],
            [*d.l2_amplitude, *d.persistent_amplitude], std, self._x0,
            [self.count, float(self.mass_varies), float(sc.noise.active), 0.0],
        ])  # fmt: skip


CONSTS_WIDTH = 58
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

SCENARIOS: dict[str, Scenario] = {s.name: s for s in _ALL}
"""All registered scenarios by name."""

TEST_SET: tuple[str, ...] = tuple(name for name in SCENARIOS if name.startswith("test-"))
"""The held-out comparison set (``--scenarios test``)."""


def scenario_table() -> str:
    """The scenario registry as a markdown table (README.md embeds this output)."""
    lines = [
        "| name | what it is | payload [kg] | mass scale | slope scale | dead-zone scale "
        "| disturbance | noise | start | torque limit [N m] | length [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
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
            f"{s.deadzone_scale} | {dist} | {noise} | {start} | {limit} | "
            f"{s.episode_seconds:g} |"
        )
    lines.append(
        f"| `test` | The held-out set: {', '.join(f'`{n}`' for n in TEST_SET)} | | | | | | | | | |"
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
