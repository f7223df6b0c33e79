"""Named, typed scenarios: what the true plant is and how an episode of it is drawn.

A :class:`Scenario` fixes the true arm, the actuator elements (the torque limit, the dead-zone
and any registered element: :mod:`dzarm.envs.elements`), the disturbance, the sensor noise,
the initial-state rule, the reference, the episode length and the control period, each with
its randomisation range. The reference is eq. 49 unless the scenario draws one per episode
(:class:`SineSumDraw`, :class:`PointToPointDraw`, or a :class:`ReferenceMix` of them;
docs/model.md §2). :meth:`Scenario.sample` draws one episode's :class:`EpisodeSpec` from a
numpy ``Generator`` (the env's ``np_random``). ``SCENARIOS`` is the registry
(:func:`register_scenario` adds one); ``TEST_SET`` names the held-out scenarios used for
comparisons, whose ranges differ from ``randomized``.

The table in README.md ("Scenarios") is checked against this registry by the tests.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from dzarm.envs.elements import chain, chain_key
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
)
from dzarm.envs.parts import element_settings
from dzarm.envs.ranges import ONE, PHASE, ZERO, Range
from dzarm.envs.references import (
    MAX_REFERENCE_OPTIONS,
    SINGLE_REFERENCE_TYPES,
    PointToPointDraw,
    ReferenceMix,
    ReferenceSource,
    SineSumDraw,
    SingleReference,
    describe_reference,
    reference_options,
)
from dzarm.envs.sampling import EpisodeSampler, EpisodeSpec
from dzarm.envs.schema import check_draw, check_values
from dzarm.envs.validation import MAX_INT64, brief, real_number

__all__ = [
    "MAX_REFERENCE_OPTIONS",
    "ONE",
    "PHASE",
    "SCENARIOS",
    "TEST_SET",
    "TRAINING_REFERENCES",
    "ZERO",
    "EpisodeSampler",
    "EpisodeSpec",
    "InitialState",
    "PointToPointDraw",
    "Range",
    "ReferenceMix",
    "ReferenceSource",
    "Scenario",
    "SineSumDraw",
    "SingleReference",
    "describe_reference",
    "get_scenario",
    "reference_options",
    "register_scenario",
    "scenario_table",
]

InitialRule = Literal["reference", "rest"]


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
        elements: Settings of registered actuator elements by name, each a mapping of its
            parameter values (one per joint) and draw ranges (:mod:`dzarm.envs.elements`):
            ``{"gain": {"gain": (2.0, 1.0), "gain_scale": Range(0.9, 1.1)}}``. Kept as a
            sorted tuple of (name, ((setting, value), ...)) so a scenario stays hashable.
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
    elements: Any = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "torque_limit", _torque_limit(self.torque_limit))
        seconds = real_number("Scenario.episode_seconds", self.episode_seconds, positive=True)
        object.__setattr__(self, "episode_seconds", seconds)
        _check_steps(self.name, seconds, self.time)
        if not isinstance(self.reference, (*SINGLE_REFERENCE_TYPES, ReferenceMix)):
            raise ValueError(
                f"Scenario.reference must be a Reference, SineSum, PointToPoint, SineSumDraw, "
                f"PointToPointDraw or ReferenceMix, got {brief(self.reference)}"
            )
        object.__setattr__(self, "elements", _element_table(self.elements))
        _check_parts(self)

    def element_settings(self, name: str) -> dict[str, Any]:
        """What :attr:`elements` sets for actuator element ``name`` (empty if nothing)."""
        for element, items in self.elements:
            if element == name:
                return dict(items)
        return {}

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

    @property
    def sampler(self) -> EpisodeSampler:
        """This scenario's :class:`EpisodeSampler` (built once per scenario and chain)."""
        key = chain_key()
        cached = self.__dict__.get("_sampler")
        if cached is None or cached[0] != key:
            cached = (key, EpisodeSampler(self))
            self.__dict__["_sampler"] = cached
        return cached[1]


def _torque_limit(value: Any) -> tuple[float, ...]:
    """The torque limit as floats: two values > 0 (the saturation element's bounds)."""
    try:
        limit = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        limit = ()
    if len(limit) != 2 or not all(v > 0.0 for v in limit):
        raise ValueError(f"Scenario.torque_limit must be two values > 0, got {brief(value)}")
    return limit


def _check_steps(name: str, seconds: float, time: Any) -> None:
    """An episode of 1 to 2**63 - 1 control steps at ``time``'s control period."""
    if not isinstance(time, TimeParams):
        raise ValueError(f"Scenario.time must be a TimeParams, got {brief(time)}")
    ratio = seconds / time.control_period
    if not (math.isfinite(ratio) and 1 <= round(ratio) <= MAX_INT64):
        raise ValueError(
            f"Scenario {name!r}: episode_seconds={seconds:g} s at control_period="
            f"{time.control_period:g} s gives {ratio:g} control steps; needs 1 to 2**63-1"
        )


def _element_table(value: Any) -> tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]:
    """``Scenario.elements`` as a sorted tuple, checked against the registered elements."""
    items = value.items() if isinstance(value, Mapping) else value
    names = [e.name for e in chain()]
    table = []
    for name, settings in items:
        if name not in names:
            raise ValueError(
                f"Scenario.elements: no actuator element {name!r}; the "
                f"registered ones are {', '.join(names)}"
            )
        pairs = settings.items() if isinstance(settings, Mapping) else settings
        table.append(
            (name, tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in pairs)))
        )
    return tuple(sorted(table))


def _check_parts(sc: Scenario) -> None:
    """Every draw setting and every element parameter of ``sc`` within its declared bounds."""
    from dzarm.envs.parts import ARM, DISTURBANCE, NOISE

    for part in (ARM, DISTURBANCE, NOISE):  # their draw settings are Scenario fields
        for d in part.draws:
            if hasattr(sc, d.setting):
                check_draw("Scenario", d, getattr(sc, d.setting))
    for element in chain():
        settings = element_settings(element, sc)
        owner = (
            "Scenario"
            if element.part.settings is not None
            else (f"Scenario.elements[{element.name!r}]")
        )
        check_values(owner, element.part, {p.name: settings[p.name] for p in element.part.params})
        for d in element.part.draws:
            check_draw(owner, d, settings[d.setting])
        known = {p.name for p in element.part.params} | {d.setting for d in element.part.draws}
        unknown = sorted(set(sc.element_settings(element.name)) - known)
        if unknown:
            raise ValueError(
                f"Scenario.elements[{element.name!r}] has no setting {unknown[0]!r}; its "
                f"settings are {', '.join(sorted(known))}"
            )


# --- the registry ------------------------------------------------------------------------

_PAPER = Scenario(
    name="paper",
    description="The paper's setting: nominal plant, paper dead-zone, starts on the reference",
)
_DISTURBANCE = Disturbance(
    l2_amplitude=(2.0, 0.5),
    l2_decay=2.0,
    l2_frequency=3.0,
    persistent_amplitude=(0.5, 0.15),
    persistent_frequency=1.5,
)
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
HELD_OUT_SINES = SineSumDraw(
    components=3, offset=_OFFSET, amplitude=_HELD_OUT_AMPLITUDE, frequency=Range(2.5, 3.8)
)
"""``test-reference``: three sinusoids per joint at 2.5 to 3.8 rad/s."""
HELD_OUT_MOVES = PointToPointDraw(
    waypoints=5, position=_WAYPOINT_BOX, move_seconds=Range(0.7, 1.0), rest_seconds=Range(0.2, 0.5)
)
"""``test-point-to-point``: five waypoints, moves of 0.7 to 1 s, rests of 0.2 to 0.5 s."""
HELD_OUT_SLOW = SineSumDraw(
    components=2, offset=_OFFSET, amplitude=_HELD_OUT_AMPLITUDE, frequency=Range(0.25, 0.5)
)
"""``test-slow``: two sinusoids per joint at 0.25 to 0.5 rad/s, whose torque stays inside the
dead band (tests/test_references.py measures how much)."""
TRAINING_REFERENCES = ReferenceMix(
    options=(
        (1.0, Reference()),
        (
            1.0,
            SineSumDraw(
                components=2,
                offset=_OFFSET,
                amplitude=_TRAINING_AMPLITUDE,
                frequency=Range(0.9, 2.3),
            ),
        ),
        (
            1.0,
            PointToPointDraw(
                waypoints=4,
                position=_WAYPOINT_BOX,
                move_seconds=Range(1.1, 1.8),
                rest_seconds=Range(0.6, 1.2),
            ),
        ),
        (
            1.0,
            SineSumDraw(
                components=2,
                offset=_OFFSET,
                amplitude=_TRAINING_AMPLITUDE,
                frequency=Range(0.55, 0.8),
            ),
        ),
    ),
    label="training mix",
)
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


def register_scenario(scenario: Scenario) -> Scenario:
    """Add ``scenario`` to :data:`SCENARIOS` under its name (``dzarm eval --scenarios NAME``).

    Raises:
        ValueError: Not a Scenario, or a name registered already (to another scenario).
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"register_scenario takes a Scenario, got {brief(scenario)}")
    known = SCENARIOS.get(scenario.name)
    if known is not None and known != scenario:
        raise ValueError(f"scenario {scenario.name!r} is registered already")
    SCENARIOS[scenario.name] = scenario
    return scenario
