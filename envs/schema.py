"""The declared parameters of the plant and of an episode's draws, and what derives from them.

Each part of the plant (the arm, the disturbance, the sensor noise, the reference, each
actuator element of :mod:`dzarm.envs.elements`) declares its parameters once, as
:class:`Param` entries of a :class:`Part`, with the :class:`Draw` entries that say how a
scenario draws them. From those declarations come:

- the per-arm plant row (:class:`Layout`): each parameter's columns, the fields of
  :class:`dzarm.envs.batch.PlantBatch`, in the order of :func:`plant_parts`;
- the draw vector of an episode: one slot per uniform, in the order of :func:`draw_parts`,
  which is the order the draws have always been made in (payload, mass scale, the
  actuator elements' scales, disturbance scale and phases, noise scale, initial offsets; the
  reference block follows, :mod:`dzarm.envs.sampling`);
- the map from a draw vector to a plant row (:class:`EpisodeMap`): each column is fixed, a
  nominal value times a drawn scale, or a drawn value;
- the validation of a scenario's settings, and the markdown table of docs/model.md
  (:func:`parameter_table`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from dzarm.envs.arrays import FloatArray

Per = Literal["entry", "joint", "all"]
How = Literal["scale", "value"]


@dataclass(frozen=True)
class Param:
    """One parameter of a part: a block of ``size`` consecutive plant-row columns.

    Attributes:
        name: The parameter's name within its part.
        unit: Its unit, for tables ("-" for none).
        doc: What it is, in a few words (cite docs/model.md).
        size: Columns per arm (2 for a per-joint parameter).
        low: Lower bound of a scenario's value, or -inf.
        high: Upper bound, or inf.
        strict: The bounds are exclusive (``low < x < high``).
        default: A scenario's value when it sets none (one per column), or None if required.
    """

    name: str
    unit: str
    doc: str
    size: int = 2
    low: float = -math.inf
    high: float = math.inf
    strict: bool = False
    default: tuple[float, ...] | None = None

    def bounds(self) -> str:
        """The bounds as text for tables and messages (``> 0``, ``in [0, 1]``, ``any``)."""
        lo, hi = ("(", ")") if self.strict else ("[", "]")
        if math.isinf(self.low) and math.isinf(self.high):
            return "any"
        if math.isinf(self.high):
            return f"{'>' if self.strict else '>='} {self.low:g}"
        if math.isinf(self.low):
            return f"{'<' if self.strict else '<='} {self.high:g}"
        return f"in {lo}{self.low:g}, {self.high:g}{hi}"

    def within(self, x: float) -> bool:
        """Whether ``x`` is finite and within the bounds."""
        if not math.isfinite(x):
            return False
        if self.strict:
            return self.low < x < self.high
        return self.low <= x <= self.high


@dataclass(frozen=True)
class Draw:
    """How a scenario draws some of a part's parameters: one uniform per slot.

    ``how="scale"``: the column is its nominal value times the slot's draw (a factor);
    ``how="value"``: the column is the slot's draw. ``per`` says how many slots: one per
    column of each parameter (``entry``), one per joint shared by the parameters (``joint``:
    e.g. one slope scale per joint for mu_r and mu_l), or one for all (``all``: one
    disturbance scale for every amplitude). A draw of no parameters (the payload, the initial
    offsets) has ``size`` slots that other code reads by name.

    Attributes:
        setting: The scenario setting that holds its :class:`~dzarm.envs.scenarios.Range`.
        params: The parameters it draws.
        how: ``"scale"`` or ``"value"``.
        per: ``"entry"``, ``"joint"`` or ``"all"``.
        size: Slots of a draw of no parameters.
        low: The setting's lower bound (a scale's is 0, exclusive by ``strict``).
        strict: The lower bound is exclusive.
        doc: What it draws, for tables.
    """

    setting: str
    params: tuple[str, ...] = ()
    how: How = "scale"
    per: Per = "joint"
    size: int = 1
    low: float = -math.inf
    strict: bool = False
    doc: str = ""


@dataclass(frozen=True)
class Part:
    """A part of the plant: its parameters, its draws, and how it reads a scenario.

    Attributes:
        name: The part's name (an actuator element's registry name).
        params: Its parameters, in plant-row order.
        draws: Its draws, in draw-vector order.
        field: The :class:`~dzarm.envs.batch.PlantBatch` field of all its columns (with
            ``shape``), or None: each parameter is a field of its own name.
        shape: The field's per-arm shape (its size is the parameters' total).
        settings: The scenario's values of this part, by parameter and draw setting name
            (a parameter's value is a tuple of ``size`` floats; a draw's is a Range, or None
            for a value draw that keeps the nominal value).
    """

    name: str
    params: tuple[Param, ...]
    draws: tuple[Draw, ...] = ()
    field: str | None = None
    shape: tuple[int, ...] = ()
    settings: Callable[[Any], dict[str, Any]] | None = None

    @property
    def size(self) -> int:
        """Columns of the part in a plant row."""
        return sum(p.size for p in self.params)

    def param(self, name: str) -> Param:
        """The parameter called ``name`` (a KeyError if none)."""
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(f"part {self.name!r} has no parameter {name!r}")

    def fields(self) -> list[tuple[str, tuple[int, ...], str]]:
        """The part's plant fields: (name, per-arm shape, first parameter's key)."""
        if self.field is not None:
            return [(self.field, self.shape or (self.size,), self.params[0].name)]
        return [
            (p.name, () if p.size == 1 and p.name.endswith("kind") else (p.size,), p.name)
            for p in self.params
        ]


class Layout:
    """Where each parameter of ``parts`` sits in the plant row: contiguous, in their order.

    Attributes:
        parts: The parts, in row order.
        width: Columns of a row.
        offsets: ``"part.param"`` -> first column.
        fields: Field name -> (first column, per-arm shape), for
            :class:`~dzarm.envs.batch.PlantBatch`.
    """

    def __init__(self, parts: Sequence[Part]) -> None:
        self.parts = tuple(parts)
        self.offsets: dict[str, int] = {}
        self.sizes: dict[str, int] = {}
        column = 0
        for part in self.parts:
            for p in part.params:
                key = f"{part.name}.{p.name}"
                if key in self.offsets:
                    raise ValueError(f"parameter {key} is declared twice")
                self.offsets[key], self.sizes[key] = column, p.size
                column += p.size
        self.width = column
        self.fields: dict[str, tuple[int, tuple[int, ...]]] = {}
        for part in self.parts:
            for name, shape, first in part.fields():
                if name in self.fields:
                    raise ValueError(f"plant field {name!r} is declared twice")
                self.fields[name] = (self.offsets[f"{part.name}.{first}"], shape)

    def columns(self, key: str) -> slice:
        """The columns of parameter ``"part.param"``."""
        start = self.offsets[key]
        return slice(start, start + self.sizes[key])

    def field_columns(self, name: str) -> slice:
        """The columns of plant field ``name`` (a ValueError if none)."""
        if name not in self.fields:
            raise ValueError(f"no plant field {name!r}; the fields are {', '.join(self.fields)}")
        start, shape = self.fields[name]
        return slice(start, start + int(np.prod(shape)))


@dataclass
class Slot:
    """One uniform of the draw vector: which draw, and the plant columns it feeds."""

    draw: Draw
    part: str
    columns: list[int] = field(default_factory=list)


def draw_slots(parts: Sequence[Part], layout: Layout) -> list[Slot]:
    """The slots of the draw vector declared by ``parts``, in order (see :class:`Draw`)."""
    slots: list[Slot] = []
    for part in parts:
        for d in part.draws:
            cols = [
                list(
                    range(
                        layout.columns(f"{part.name}.{p}").start,
                        layout.columns(f"{part.name}.{p}").stop,
                    )
                )
                for p in d.params
            ]
            if not d.params:
                slots += [Slot(d, part.name) for _ in range(d.size)]
            elif d.per == "entry":
                slots += [Slot(d, part.name, [c]) for block in cols for c in block]
            elif d.per == "joint":
                slots += [Slot(d, part.name, [block[j] for block in cols]) for j in range(2)]
            else:
                slots.append(Slot(d, part.name, [c for block in cols for c in block]))
    return slots


def slot_index(slots: Sequence[Slot], part: str, setting: str) -> int:
    """The first slot of draw ``setting`` of ``part`` (a KeyError if none)."""
    for k, s in enumerate(slots):
        if s.part == part and s.draw.setting == setting:
            return k
    raise KeyError(f"no draw {part}.{setting}")


class EpisodeMap:
    """How a draw vector becomes a plant row: per column, fixed, scaled or drawn.

    Built from a scenario's settings of each part. ``nominal`` is the row of nominal values;
    column c is ``nominal[c]`` where ``slot[c] < 0``, ``nominal[c] * v[slot[c]]`` where
    ``scaled[c]``, else ``v[slot[c]]``. ``base`` and ``ranges`` give each slot's fixed value
    or its Range (None where the slot keeps the nominal value).
    """

    def __init__(self, layout: Layout, slots: Sequence[Slot], values: dict[str, Any]) -> None:
        n = layout.width
        self.nominal = np.zeros(n)
        for key, start in layout.offsets.items():
            value = values[key]
            self.nominal[start : start + layout.sizes[key]] = value
        self.slot = np.full(n, -1, dtype=np.int64)
        self.scaled = np.zeros(n, dtype=np.int64)
        self.ranges: list[Any] = []
        for k, s in enumerate(slots):
            self.ranges.append(values[f"{s.part}:{s.draw.setting}"])
            for c in s.columns:
                self.slot[c] = k
                self.scaled[c] = s.draw.how == "scale"

    def row(self, v: FloatArray) -> FloatArray:
        """The plant row of draw vector ``v`` (numpy; the arithmetic of the start kernel)."""
        row = self.nominal.copy()
        drawn = self.slot >= 0
        scaled = drawn & (self.scaled != 0)
        row[scaled] = self.nominal[scaled] * v[self.slot[scaled]]
        value = drawn & (self.scaled == 0)
        row[value] = v[self.slot[value]]
        return row


def check_values(owner: str, part: Part, values: dict[str, Any]) -> dict[str, tuple[float, ...]]:
    """``values`` of ``part``'s parameters as tuples within their bounds, or a ValueError.

    A parameter missing from ``values`` takes its default (an error if it has none); a name
    that is neither a parameter nor a draw setting is an error.
    """
    known = {p.name for p in part.params} | {d.setting for d in part.draws}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(
            f"{owner} has no setting {unknown[0]!r}; its settings are {', '.join(sorted(known))}"
        )
    out: dict[str, tuple[float, ...]] = {}
    for p in part.params:
        raw = values.get(p.name, p.default)
        if raw is None:
            raise ValueError(f"{owner}.{p.name} must be set ({p.size} values)")
        items = tuple(np.ravel(np.asarray(raw, dtype=np.float64)).tolist())
        if len(items) != p.size:
            raise ValueError(f"{owner}.{p.name} must be {p.size} values, got {raw!r}")
        for j, x in enumerate(items):
            if not p.within(x):
                raise ValueError(f"{owner}.{p.name}[{j}] must be {p.bounds()}, got {x!r}")
        out[p.name] = items
    return out


def check_draw(owner: str, draw: Draw, value: Any) -> None:
    """A draw setting: a Range whose lower end is within the draw's bound, or a ValueError."""
    from dzarm.envs.ranges import Range

    if value is None and draw.how == "value":
        return
    if not isinstance(value, Range):
        raise ValueError(f"{owner}.{draw.setting} must be a Range, got {value!r}")
    if value.low < draw.low or (draw.strict and value.low == draw.low):
        sign = ">" if draw.strict else ">="
        raise ValueError(f"{owner}.{draw.setting} must be {sign} {draw.low:g}, got {value}")


def parameter_table(parts: Sequence[Part]) -> str:
    """The declared parameters as a markdown table (docs/model.md embeds this output)."""
    lines = [
        "| part | parameter | columns | unit | bounds | drawn by | what it is |",
        "|---|---|---|---|---|---|---|",
    ]
    per = {"entry": "one draw per entry", "joint": "one draw per joint", "all": "one draw"}
    for part in parts:
        for p in part.params:
            draws = [
                f"`{d.setting}` ({'factor' if d.how == 'scale' else 'value'}, {per[d.per]})"
                for d in part.draws
                if p.name in d.params
            ]
            lines.append(
                f"| {part.name} | `{p.name}` | {p.size} | {p.unit} | {p.bounds()} | "
                f"{', '.join(draws) or '—'} | {p.doc} |"
            )
        for d in part.draws:
            if not d.params:
                bound = Param(d.setting, "", "", low=d.low, strict=d.strict).bounds()
                lines.append(
                    f"| {part.name} | `{d.setting}` | — | — | {bound} | "
                    f"`{d.setting}` ({d.size} {'draw' if d.size == 1 else 'draws'}) "
                    f"| {d.doc} |"
                )
    return "\n".join(lines)
