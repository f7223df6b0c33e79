"""Uniform ranges of a scenario's draws, and the fast construction of drawn dataclasses."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np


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

PHASE = Range(0.0, 2.0 * math.pi)
"""A phase drawn uniformly over a turn [rad]."""


_T = TypeVar("_T")


def trusted(cls: type[_T], **values: Any) -> _T:
    """A frozen dataclass from values known valid, without its checks (fast, same object)."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj
