"""What a training run's validation records: ``evaluations.json`` and a recipe's ``validation``.

Each validation holds the mean steady-state RMS joint error of the policy over the validation
scenarios and seeds [rad] under :data:`RMS_ERROR` (lower is better; not the 0-100 score of
:mod:`dzarm.eval.score`), the error per scenario and the number of diverged episodes.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

RMS_ERROR = "rms_error"
"""The key of the validation's mean RMS joint error [rad]."""
LEGACY_RMS_ERROR = "score"
"""Its key in files written before it was named for what it is (the shipped recipes)."""


def validation_error(entry: Mapping[str, Any]) -> float | None:
    """The mean RMS joint error [rad] of one validation, under either key; None if absent."""
    value = entry.get(RMS_ERROR, entry.get(LEGACY_RMS_ERROR))
    return None if value is None else float(value)
