"""The per-arm episode constants of a batch: one row per arm, laid out by the declared schema."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dzarm.envs.arrays import FloatArray
from dzarm.envs.params import TrackedReference, Truth
from dzarm.envs.parts import plant_layout


class PlantBatch:
    """Per-arm constants of N episodes: one contiguous (N, W) float64 array, :attr:`packed`.

    Arm i's constants are its row i, laid out by :func:`dzarm.envs.parts.plant_layout` (the
    parts' declared parameters, in order); each field is a view of its columns with a
    leading N axis: ``beta`` (N, 3) [kg m^2], ``lengths`` (N, 2) [m], ``disturbance`` (N, 4, 3)
    (``Disturbance.as_array``), ``noise_std`` (N, 4), ``reference`` (N, 3) the reference's
    scale row [A1, A2, w] (what controllers are given), ``reference_kind`` (N,),
    ``trajectory`` (N, TRAJECTORY_WIDTH), then one field per actuator element:
    ``torque_limit`` (N, 2) [N m], ``deadzone`` (N, 4, 2) (rows b_r, b_l, mu_r, mu_l), ...
    docs/model.md lists them (:func:`dzarm.envs.parts.model_table`).

    Args:
        num_arms: N.
        fields: Initial values by field name (copied in); the others are zeros.
    """

    beta: FloatArray
    lengths: FloatArray
    disturbance: FloatArray
    noise_std: FloatArray
    reference: FloatArray
    reference_kind: FloatArray
    trajectory: FloatArray
    torque_limit: FloatArray
    deadzone: FloatArray
    """The fields of the built-in parts; a registered element adds its own."""

    def __init__(self, num_arms: int, **fields: Any) -> None:
        self.layout = plant_layout()
        self._bind(np.zeros((num_arms, self.layout.width)))
        for name, value in fields.items():
            getattr(self, name)[...] = value

    @property
    def fields(self) -> tuple[str, ...]:
        """The field names, in row order."""
        return tuple(self.layout.fields)

    @staticmethod
    def columns(name: str) -> slice:
        """The columns of :attr:`packed` that hold field ``name`` (a ValueError if none)."""
        return plant_layout().field_columns(name)

    def _bind(self, packed: FloatArray, locked: bool = False) -> None:
        """Make every field a view of ``packed``, and :attr:`bits` its int64 view."""
        self.packed = packed
        self.locked = locked
        n = len(packed)
        for name, (_, shape) in self.layout.fields.items():
            view = packed[:, self.layout.field_columns(name)].reshape(n, *shape)
            assert np.shares_memory(view, packed)
            view.flags.writeable = not locked
            setattr(self, name, view)
        self.bits = packed.view(np.int64)
        """The same memory as int64: bit-for-bit comparisons of rows (the step's twins)."""

    def lock(self) -> None:
        """Make the fields read-only: the rows are then written by the owner's kernels only.

        :class:`ArmBatch` locks its plant: a reset writes a row (:func:`start_kernel`), and the
        step relies on rows changing only then. Writing a field raises numpy's
        ``ValueError: assignment destination is read-only``.
        """
        self._bind(self.packed, locked=True)

    # A copy (copy.deepcopy, pickle) would copy each view on its own: keep the one array.
    def __getstate__(self) -> dict[str, Any]:
        return {"packed": self.packed, "locked": self.locked}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.layout = plant_layout()
        self._bind(state["packed"], state.get("locked", False))

    @classmethod
    def empty(cls, n: int) -> PlantBatch:
        """Allocate a batch of ``n`` arms (values to be set with :meth:`set`)."""
        return cls(n)

    def set(
        self,
        i: int,
        truth: Truth,
        reference: TrackedReference,
        torque_limit: Sequence[float],
        noise_std: Sequence[float],
    ) -> None:
        """Write arm ``i``'s episode constants in place, from the episode's dataclasses."""
        self.beta[i] = truth.beta
        self.lengths[i] = truth.arm.lengths
        self.deadzone[i] = truth.deadzone.as_array()
        self.disturbance[i] = truth.disturbance.as_array()
        self.reference_kind[i] = reference.kind
        self.trajectory[i] = reference.as_row()
        self.reference[i] = reference.scale
        self.torque_limit[i] = torque_limit
        self.noise_std[i] = noise_std
        for name, values in truth.elements:
            for param, value in values:
                self.packed[i, self.layout.columns(f"{name}.{param}")] = value
