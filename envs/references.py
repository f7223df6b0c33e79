"""The references a scenario tracks: fixed, drawn per episode, or a mix (docs/model.md §2).

:class:`SineSumDraw` and :class:`PointToPointDraw` draw a sum of sinusoids or a point-to-point
minimum-jerk move per episode; a :class:`ReferenceMix` picks one option per episode. Each
declares its parameter row's ranges (:meth:`block`), the reference block of an episode's
draw vector (:mod:`dzarm.envs.sampling`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from dzarm.envs.arrays import FloatArray
from dzarm.envs.dynamics import (
    MAX_SINES,
    MAX_WAYPOINTS,
    MINIMUM_JERK_REFERENCE,
    SINE_SUM_REFERENCE,
    TRAJECTORY_WIDTH,
)
from dzarm.envs.params import PointToPoint, Reference, SineSum, TrackedReference
from dzarm.envs.ranges import ONE, PHASE, ZERO, Range, trusted
from dzarm.envs.validation import brief, integer, real_number


def _range_pair(owner: str, name: str, value: Any) -> tuple[Range, Range]:
    """``value`` as one :class:`Range` per joint, or a clear error."""
    if not (
        isinstance(value, tuple) and len(value) == 2 and all(isinstance(r, Range) for r in value)
    ):
        raise ValueError(
            f"{owner}.{name} must be a pair of Ranges (one per joint), got {brief(value)}"
        )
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
        return trusted(
            SineSum,
            offset=(row[0], row[1]),
            amplitude=tuple((p[0], p[1]) for p in parts),
            frequency=tuple((p[2], p[3]) for p in parts),
            phase=tuple((p[4], p[5]) for p in parts),
        )

    def __str__(self) -> str:
        a1, a2 = self.amplitude
        c1, c2 = self.offset
        offset = "" if self.offset == (ZERO, ZERO) else f", offset {c1}/{c2} rad"
        return f"{self.components} sines/joint, A {a1}/{a2} rad, w {self.frequency} rad/s{offset}"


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
            out[:, j] = (
                max(abs(box.low), abs(box.high)),
                1.875 * distance / t,
                10.0 / math.sqrt(3.0) * distance / t**2,
            )
        return out

    def reference(self, row: list[float]) -> PointToPoint:
        """The drawn reference of a parameter row (values from this validated draw)."""
        waypoints = tuple((row[3 + 2 * k], row[4 + 2 * k]) for k in range(self.waypoints))
        return trusted(PointToPoint, waypoints=waypoints, move_seconds=row[1], rest_seconds=row[2])

    def __str__(self) -> str:
        q1, q2 = self.position
        return (
            f"{self.waypoints} min-jerk moves, q {q1}/{q2} rad, move {self.move_seconds} s, "
            f"rest {self.rest_seconds} s"
        )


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
            raise ValueError(
                f"ReferenceMix.options must be a tuple of 1 to "
                f"{MAX_REFERENCE_OPTIONS} (weight, reference) pairs, "
                f"got {brief(options)}"
            )
        checked = []
        for k, option in enumerate(options):
            if not (isinstance(option, tuple) and len(option) == 2):
                raise ValueError(
                    f"ReferenceMix.options[{k}] must be a (weight, reference) pair, "
                    f"got {brief(option)}"
                )
            weight = real_number(f"ReferenceMix.options[{k}] weight", option[0], positive=True)
            if not isinstance(option[1], SINGLE_REFERENCE_TYPES):
                raise ValueError(
                    f"ReferenceMix.options[{k}] must hold a fixed reference or a "
                    f"draw, got {brief(option[1])}"
                )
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


def reference_block(source: SingleReference) -> list[Range]:
    """The ranges of a reference's parameter row: fixed values for a fixed reference."""
    if isinstance(source, SineSumDraw | PointToPointDraw):
        return source.block()
    return [Range.fixed(float(x)) for x in source.as_row()]


def describe_reference(source: ReferenceSource) -> str:
    """A scenario's reference in a few words, for tables (eq. 49 is ``eq. 49``)."""
    if isinstance(source, ReferenceMix):
        weights = [w for w, _ in source.options]
        shares = "/".join(f"{w / sum(weights):.2g}" for w in weights)
        return f"{source.label} ({shares}): " + "; ".join(
            describe_reference(option) for _, option in source.options
        )
    return "eq. 49" if source == Reference() else str(source)
