"""Deprecated: the simulator's speed measurements moved to :mod:`dzarm.eval.speed`.

``dzarm bench`` became ``dzarm speed`` (so that nobody takes it for the RL benchmark,
``dzarm benchmark``); this module re-exports the new one and warns on import.
"""

from __future__ import annotations

import warnings

from dzarm.eval.speed import *  # noqa: F403  (the same names, under the old module)
from dzarm.eval.speed import __all__ as __all__

warnings.warn(
    "dzarm.eval.bench is deprecated: import dzarm.eval.speed", DeprecationWarning, stacklevel=2
)
