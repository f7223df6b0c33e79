"""SHA-256 digests that let saved tensors prove themselves: checkpoints and policy files.

:func:`tensors_sha256` hashes a tensor table in a fixed order: for each tensor, by sorted name,
its header ``["name","dtype",[shape]]`` as compact JSON, then its bytes as stored (row-major,
little-endian on every platform the project runs on). A header's length is fixed by its JSON
and a tensor's byte count by its dtype and shape, so no two tables hash the same stream.
:func:`bound_sha256` then binds JSON (a recipe's sections, a checkpoint's state) to that digest:
the sha256 of the tensor digest's hex followed by the JSON in canonical form (sorted keys,
no spaces), so that an edit to either changes it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

ALGORITHM = "sha256"


def canonical_json(value: Any) -> bytes:
    """``value`` as JSON with sorted keys and no spaces: equal values give equal bytes."""
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def as_array(tensor: Any) -> np.ndarray:
    """A torch tensor (on any device) or an array-like as a C-contiguous numpy array."""
    if hasattr(tensor, "detach"):
        tensor = tensor.detach().cpu().contiguous().numpy()
    return np.ascontiguousarray(tensor)


def tensors_sha256(tensors: Mapping[str, Any]) -> str:
    """The sha256 (hex) of a table of tensors (torch or numpy): names, dtypes, shapes, bytes.

    A torch tensor and the numpy array of the same values hash the same: dtype names agree
    (``float32``, ``int64``, ...) and both are hashed as their row-major bytes.
    """
    digest = hashlib.sha256()
    for name in sorted(tensors):
        values = as_array(tensors[name])
        digest.update(canonical_json([name, values.dtype.name, list(values.shape)]))
        digest.update(values.reshape(-1).view(np.uint8).data)  # in place: checkpoints are large
    return digest.hexdigest()


def bound_sha256(tensors_digest: str, value: Any) -> str:
    """The sha256 (hex) of ``tensors_digest`` followed by ``value`` as canonical JSON."""
    return hashlib.sha256(tensors_digest.encode() + canonical_json(value)).hexdigest()
