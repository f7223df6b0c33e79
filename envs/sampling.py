"""A scenario's episode draws: one vector of uniforms per episode, mapped by the schema.

An episode is a vector: one slot per uniform that the parts declare (:mod:`dzarm.envs.parts`:
payload, mass scale, the actuator elements' scales, disturbance scale and phases, noise scale,
initial offsets), then the reference's: the option choice and each option's parameter row.
The random ones come from a single ``rng.random(count)`` call mapped as ``low + (high - low)
* u``, which is how ``Generator.uniform`` draws, in that order; fixed ranges draw nothing.
The :class:`~dzarm.envs.schema.EpisodeMap` turns a vector into the plant row (in numpy here,
compiled in :func:`dzarm.envs.batch.start_kernel`), and :meth:`EpisodeSampler.episode` into
the :class:`EpisodeSpec` dataclasses, on demand.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.arrays import FloatArray
from dzarm.envs.dynamics import TRAJECTORY_WIDTH, trajectory_scale_terms, trajectory_start
from dzarm.envs.elements import chain
from dzarm.envs.params import (
    ArmParams,
    Disturbance,
    Reference,
    SensorNoise,
    TrackedReference,
    Truth,
)
from dzarm.envs.parts import draw_parts, element_settings, layouts
from dzarm.envs.ranges import ZERO, Range, trusted
from dzarm.envs.references import (
    PointToPointDraw,
    SineSumDraw,
    reference_block,
    reference_options,
)
from dzarm.envs.schema import EpisodeMap, slot_index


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


class StartPlan(NamedTuple):
    """What :func:`dzarm.envs.batch.start_kernel` needs of a scenario to write an episode.

    ``nominal``, ``slot`` and ``scaled`` are the :class:`~dzarm.envs.schema.EpisodeMap`'s
    (W,) rows; ``options`` (K, 2) each reference option's [threshold, kind]; ``x0`` a fixed
    reference's start before offsets; the rest are slots of the draw vector and flags.
    """

    nominal: FloatArray
    slot: NDArray[np.int64]
    scaled: NDArray[np.int64]
    options: FloatArray
    x0: FloatArray
    choice: int
    blocks: int
    offsets: int
    reference_drawn: bool
    rest_start: bool


def part_values(sc: Any) -> dict[str, Any]:
    """Scenario ``sc``'s value of every parameter and draw.

    Keys ``"part.param"`` (a nominal value) and ``"part:setting"`` (a draw's Range).
    """
    from dzarm.envs.parts import REFERENCE

    values: dict[str, Any] = {}
    for part in (*draw_parts(), REFERENCE):
        element = next((e for e in chain() if e.part is part), None)
        if element is not None:
            settings = element_settings(element, sc)
        else:
            settings = {} if part.settings is None else part.settings(sc)
        for p in part.params:
            values[f"{part.name}.{p.name}"] = settings.get(p.name, 0.0)
        for d in part.draws:
            values[f"{part.name}:{d.setting}"] = settings[d.setting]
    return values


class EpisodeSampler:
    """A scenario's episode draws, as one vector per episode (built by :attr:`Scenario.sampler`).

    Attributes:
        count: Uniform draws per episode.
        base: The vector with every fixed value (and the phases when they are not drawn).
        slots: Where the drawn values go in the vector, (count,).
        mass_varies: Whether the payload or the mass scale is drawn (then beta is computed
            per episode; otherwise it is :attr:`beta`).
        options: The reference's ``(weight, reference)`` options.
        thresholds: Option o is chosen when the choice uniform is below ``thresholds[o]`` and
            not below the ones before (cumulative weights, the last exactly 1).
        map: The draw vector -> plant row map (:class:`~dzarm.envs.schema.EpisodeMap`).
        plan: What the compiled start needs (:class:`StartPlan`).
    """

    def __init__(self, scenario: Any) -> None:
        sc = scenario
        self.scenario = sc
        self.layout, schema_slots = layouts()
        self._columns: dict[str, list[tuple[str, slice]]] = {}
        for key in self.layout.offsets:
            part, _, param = key.partition(".")
            self._columns.setdefault(part, []).append((param, self.layout.columns(key)))
        values = part_values(sc)
        self.options = reference_options(sc.reference)
        weights = np.array([w for w, _ in self.options])
        self.thresholds = np.cumsum(weights) / weights.sum()
        self.thresholds[-1] = 1.0
        self._choice = len(schema_slots)
        self._blocks = self._choice + 1
        self.map = EpisodeMap(self.layout, schema_slots, values)
        ranges: list[Range] = []
        for k, slot in enumerate(schema_slots):
            r = self.map.ranges[k]
            ranges.append(Range.fixed(self.map.nominal[slot.columns[0]]) if r is None else r)
        ranges.append(Range(0.0, 1.0) if len(self.options) > 1 else ZERO)
        for _, source in self.options:
            ranges += reference_block(source)
        self._slot = {
            (s.part, s.draw.setting): slot_index(schema_slots, s.part, s.draw.setting)
            for s in schema_slots
        }
        base = np.array([r.low for r in ranges])
        drawn = [k for k, r in enumerate(ranges) if r.low != r.high]
        self.base = base
        self.count = len(drawn)
        self.slots = np.array(drawn, dtype=np.int64)
        self._low = np.array([ranges[k].low for k in drawn])
        self._span = np.array([ranges[k].high - ranges[k].low for k in drawn])
        self.mass_varies = (
            sc.payload.low != sc.payload.high or sc.mass_scale.low != sc.mass_scale.high
        )
        self.reference_drawn = any(k >= self._choice for k in drawn)
        """Whether the reference differs between episodes (else it is ``options[0]``'s)."""
        self._rest_start = sc.initial.rule != "reference"
        self._x0 = None if self.reference_drawn else self._reference_start(base)
        # the arm of a scenario whose mass is fixed (else the lower ends, a placeholder)
        self._arm0 = sc.arm.scaled(sc.mass_scale.low).with_payload(sc.payload.low)
        self.beta = self._arm0.beta
        self.noisy = sc.noise.active
        """Whether an episode can have sensor noise (then only if its noise scale is > 0)."""
        self.noise_slot = self._slot["noise", "noise_scale"]
        self._fixed: EpisodeSpec | None = None
        self._set_reference_row()
        self.plan = StartPlan(
            self.map.nominal,
            self.map.slot,
            self.map.scaled,
            self._option_table(),
            np.zeros(4) if self._x0 is None else self._x0,
            self._choice,
            self._blocks,
            self._slot["initial", "theta_offset"],
            self.reference_drawn,
            self._rest_start,
        )
        self.start_plan = tuple(self.plan)
        """:attr:`plan` as a plain tuple, what the start kernel takes (typed faster)."""

    def _set_reference_row(self) -> None:
        """A fixed reference's kind, parameter and scale rows go into the nominal row once."""
        if self.reference_drawn:  # the start kernel writes them per episode
            return
        from dzarm.envs.parts import REFERENCE_KIND, REFERENCE_SCALE, TRAJECTORY

        kind, row = self.reference_row(self.base)
        nominal = self.map.nominal
        nominal[REFERENCE_KIND] = kind
        nominal[TRAJECTORY : TRAJECTORY + TRAJECTORY_WIDTH] = row
        nominal[REFERENCE_SCALE : REFERENCE_SCALE + 3] = trajectory_scale_terms(kind, row)

    def _option_table(self) -> FloatArray:
        table = np.zeros((len(self.options), 2))
        for o, (_, source) in enumerate(self.options):
            table[o] = (self.thresholds[o], source.kind)
        return table

    def draw(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """One episode's vector, from ``count`` uniform draws of ``rng`` (none if fixed)."""
        if self.count == 0:
            return self.base
        v = self.base.copy()
        v[self.slots] = self._low + self._span * rng.random(self.count)
        return v

    def option(self, v: NDArray[np.float64]) -> int:
        """The reference option of episode ``v``: the first whose threshold exceeds the choice."""
        choice, o = v[self._choice], 0
        while o < len(self.options) - 1 and not choice < self.thresholds[o]:
            o += 1
        return o

    def reference_row(self, v: NDArray[np.float64]) -> tuple[int, NDArray[np.float64]]:
        """Episode ``v``'s reference as (kind, parameter row), what the kernels read."""
        o = self.option(v)
        start = self._blocks + o * TRAJECTORY_WIDTH
        return self.options[o][1].kind, v[start : start + TRAJECTORY_WIDTH]

    def reference(self, v: NDArray[np.float64]) -> TrackedReference:
        """Episode ``v``'s reference as a dataclass."""
        o = self.option(v)
        source = self.options[o][1]
        if not isinstance(source, SineSumDraw | PointToPointDraw):
            return source
        start = self._blocks + o * TRAJECTORY_WIDTH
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
        a = self.scenario.arm
        scale = float(v[self._slot["arm", "mass_scale"]])
        mass = float(v[self._slot["arm", "payload"]])
        m1, m2, inertia1, inertia2 = a.m1 * scale, a.m2 * scale, a.I1 * scale, a.I2 * scale
        r2 = a.r2
        if mass != 0.0:  # ArmParams.with_payload (docs/model.md §1, parallel-axis rule)
            m2_new = m2 + mass
            r2_new = (m2 * r2 + mass * a.l2) / m2_new
            inertia2 = inertia2 + m2 * (r2 - r2_new) ** 2 + mass * (a.l2 - r2_new) ** 2
            m2, r2 = m2_new, r2_new
        return trusted(
            ArmParams, m1=m1, m2=m2, l1=a.l1, l2=a.l2, r1=a.r1, r2=r2, I1=inertia1, I2=inertia2
        )

    def initial_state(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """``[theta1, theta2, dtheta1, dtheta2]`` at t = 0 of episode ``v``.

        On its reference (or at rest on it), plus the drawn offsets.
        """
        x0 = self._reference_start(v) if self._x0 is None else self._x0
        offsets = self.plan.offsets
        return x0 + v[offsets : offsets + 4]

    def values(self, row: FloatArray, part: str) -> dict[str, tuple[float, ...]]:
        """The parameters of ``part`` in plant row ``row``, as tuples of Python floats."""
        return {param: tuple(row[columns].tolist()) for param, columns in self._columns[part]}

    def truth(
        self, v: NDArray[np.float64], arm: ArmParams | None = None, row: FloatArray | None = None
    ) -> Truth:
        """The :class:`~dzarm.envs.params.Truth` of episode ``v`` (from its plant ``row``)."""
        row = self.map.row(v) if row is None else row
        d = self.values(row, "disturbance")
        disturbance = trusted(
            Disturbance,
            l2_amplitude=d["l2_amplitude"],
            l2_decay=d["l2_decay"][0],
            l2_frequency=d["l2_frequency"][0],
            persistent_amplitude=d["persistent_amplitude"],
            persistent_frequency=d["persistent_frequency"][0],
            l2_phase=d["l2_phase"],
            persistent_phase=d["persistent_phase"],
        )
        fields: dict[str, Any] = {
            "arm": self.arm(v) if arm is None else arm,
            "disturbance": disturbance,
            "payload": float(v[self._slot["arm", "payload"]]),
        }
        extra = []
        for e in chain():
            values = self.values(row, e.name)
            if e.truth_field is not None and e.truth is not None:
                fields[e.truth_field] = e.truth(values)
            elif e.in_truth:
                extra.append((e.name, tuple(values.items())))
        return trusted(Truth, **fields, elements=tuple(extra))

    def episode(
        self,
        v: NDArray[np.float64],
        initial_state: tuple[float, float, float, float] | None = None,
        arm: ArmParams | None = None,
    ) -> EpisodeSpec:
        """The :class:`EpisodeSpec` of vector ``v`` (what :meth:`Scenario.sample` returns).

        The dataclasses are built without re-running their checks: every value comes from
        this validated scenario, with the arithmetic of the compiled start (the same
        products). A scenario that draws nothing gives one shared object. ``arm`` is
        ``self.arm(v)`` if the caller has it already.
        """
        fixed = self.count == 0 and initial_state is None
        if fixed and self._fixed is not None:
            return self._fixed
        row = self.map.row(v)
        std = self.values(row, "noise")["noise_std"]
        noise = trusted(SensorNoise, theta_std=std[0], dtheta_std=std[2])
        if initial_state is None:
            x0 = self.initial_state(v).tolist()
            initial_state = (x0[0], x0[1], x0[2], x0[3])
        episode = trusted(
            EpisodeSpec,
            truth=self.truth(v, arm, row),
            noise=noise,
            initial_state=initial_state,
            reference=self.reference(v),
        )
        if fixed:
            self._fixed = episode
        return episode
