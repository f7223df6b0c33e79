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
from typing import Any, Literal

import numpy as np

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
        payload = float(self.payload.sample(rng))
        arm = self.arm.scaled(float(self.mass_scale.sample(rng))).with_payload(payload)
        b_scale = self.deadzone_scale.sample(rng, 4)
        mu_scale = self.slope_scale.sample(rng, 2)
        dz = self.deadzone
        deadzone = DeadZoneParams(
            b_r=tuple(np.asarray(dz.b_r) * b_scale[:2]),
            b_l=tuple(np.asarray(dz.b_l) * b_scale[2:]),
            mu_r=tuple(np.asarray(dz.mu_r) * mu_scale),
            mu_l=tuple(np.asarray(dz.mu_l) * mu_scale),
        )
        d = self.disturbance
        k = float(self.disturbance_scale.sample(rng))
        disturbance = replace(
            d,
            l2_amplitude=tuple(k * np.asarray(d.l2_amplitude)),
            persistent_amplitude=tuple(k * np.asarray(d.persistent_amplitude)),
        )
        if self.random_phase and d.active:
            phases = rng.uniform(0.0, 2.0 * np.pi, 4)
            disturbance = replace(
                disturbance, l2_phase=tuple(phases[:2]), persistent_phase=tuple(phases[2:])
            )
        n = float(self.noise_scale.sample(rng))
        noise = SensorNoise(self.noise.theta_std * n, self.noise.dtheta_std * n)
        qd, dqd, _ = self.reference(0.0)
        dq0 = dqd if self.initial.rule == "reference" else np.zeros(2)
        x0 = np.concatenate(
            [
                qd + self.initial.theta_offset.sample(rng, 2),
                dq0 + self.initial.dtheta_offset.sample(rng, 2),
            ]
        )
        return EpisodeSpec(
            truth=Truth(arm=arm, deadzone=deadzone, disturbance=disturbance, payload=payload),
            noise=noise,
            initial_state=(float(x0[0]), float(x0[1]), float(x0[2]), float(x0[3])),
        )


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
