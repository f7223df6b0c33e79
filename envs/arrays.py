"""The array types shared by every layer: one home, imported wherever arrays are annotated."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""float64 arrays: states, torques, parameters, metrics."""
Float32Array = NDArray[np.float32]
"""float32 arrays: what agents observe and act with (Gymnasium spaces of the RL tasks)."""
BoolArray = NDArray[np.bool_]
"""Masks over arms."""
IntArray = NDArray[np.int64]
"""Indices of arms."""
