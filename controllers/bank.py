"""One compiled call per control step for the arms of several configurations of the paper's law.

An evaluation runs every controller on its own arms of one batch. Each controller call costs
a few microseconds of Python whatever its number of arms, so five laws of 30 arms each spend
more time being called than computing. :func:`fuse` stacks the packed per-arm parameters of
:class:`~dzarm.controllers.AdaptiveLaw` configurations (``hinf``, ``hinf-proj``, ``case1``,
``case1+v``) and of fixed dead-zone inverses over them (``hinf+dzi``) into one
:class:`LawBank`, which steps them all with one :func:`~dzarm.controllers.hinf.law_kernel` call
and applies the fixed inverses in the same compiled call (:func:`bank_kernel`). Every arm
runs the same floating-point operations as under its own controller, so the torques and
estimates are the same bit for bit (``tests/test_bank.py``).

The members keep their state in the bank: after :func:`fuse`, each member's ``e_beta`` and
``beta_a`` are views of the bank's arrays, so a member read after the run shows its arms'
final estimates, as if it had run alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dzarm.controllers.base import Controller
from dzarm.controllers.deadzone_inverse import DeadZoneInverse, pre_compensate_kernel
from dzarm.controllers.hinf import AdaptiveLaw, law_kernel
from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import copy_rows, kernel
from dzarm.envs.dynamics import NO_TRIG


@kernel()
def bank_kernel(
    obs, trig, p, e_beta, beta_a, dt, tau, out, inverse_rows, inverse_b, smoothing
):  # pragma: no cover
    """One control step of a :class:`LawBank` for every arm.

    :func:`law_kernel` into ``tau``, then ``out`` = ``tau`` with the fixed inverses applied.

    Inverse k covers the arms ``inverse_rows[k, 0] <= i < inverse_rows[k, 1]`` with break
    points ``inverse_b[k]`` (rows b_r, b_l; (K, 2, 2)) and ``smoothing[k]``
    (:func:`~dzarm.controllers.deadzone_inverse.pre_compensate_kernel`).
    """
    law_kernel(obs, trig, p, e_beta, beta_a, dt, tau)
    copy_rows(tau, out, 0)
    for k in range(inverse_rows.shape[0]):
        s, e = inverse_rows[k, 0], inverse_rows[k, 1]
        pre_compensate_kernel(tau[s:e], inverse_b[k, 0], inverse_b[k, 1], smoothing[k], out[s:e])


def _law(controller: Controller) -> AdaptiveLaw | None:
    """The law a fusable controller runs, or None.

    An exact AdaptiveLaw, alone or behind a fixed DeadZoneInverse; subclasses may change
    ``compute_torque``, so they are not fused.
    """
    if type(controller) is AdaptiveLaw:
        return controller
    if type(controller) is DeadZoneInverse and type(controller.base) is AdaptiveLaw:
        return controller.base
    return None


def fusable(controller: object) -> bool:
    """Whether :func:`fuse` can take ``controller``."""
    return isinstance(controller, Controller) and _law(controller) is not None


class LawBank(Controller):
    """The arms of several fusable controllers, stepped together (build it with :func:`fuse`).

    Arm order is the members' order, each member's arms contiguous. ``act`` takes all of them.

    Args:
        members: Reset controllers that :func:`fusable` accepts, of one control period.

    Raises:
        ValueError: For a member that is not fusable or not reset, or differing periods.
    """

    name = "bank"

    def __init__(self, members: Sequence[Controller]) -> None:
        members = list(members)
        if not members:
            raise ValueError("LawBank needs at least one member")
        laws = []
        for m in members:
            law = _law(m)
            if law is None:
                raise ValueError(f"{m.name!r} ({type(m).__name__}) cannot be fused into a LawBank")
            if m.num_arms < 1 or law.num_arms != m.num_arms:
                raise ValueError(f"{m.name!r} must be reset before it is fused")
            if m.control_period != members[0].control_period:
                raise ValueError(
                    f"members have different control periods: {m.control_period} "
                    f"and {members[0].control_period}"
                )
            laws.append(law)
        super().__init__(members[0].control_period)
        self.members = members
        self.sizes = [m.num_arms for m in members]
        self.num_arms = sum(self.sizes)
        self._p = np.concatenate([law._p for law in laws])
        self.e_beta = np.concatenate([law.e_beta for law in laws])
        self.beta_a = np.concatenate([law.beta_a for law in laws])
        self._tau = np.zeros((self.num_arms, 2))
        inverses: list[tuple[int, int, DeadZoneInverse]] = []
        start = 0
        for m, law, n in zip(members, laws, self.sizes, strict=True):
            rows = slice(start, start + n)
            law.e_beta, law.beta_a = self.e_beta[rows], self.beta_a[rows]  # their state lives here
            if isinstance(m, DeadZoneInverse):
                inverses.append((start, start + n, m))
            start += n
        rows_of = [[a, b] for a, b, _ in inverses]
        self.inverse_rows = np.array(rows_of, dtype=np.int64).reshape(-1, 2)
        """Per fixed inverse, its arms [start, stop) (K, 2)."""
        self.inverse_b = np.array(
            [[m.b_r, m.b_l] for _, _, m in inverses], dtype=np.float64
        ).reshape(-1, 2, 2)
        self.smoothing = np.array([m.smoothing for _, _, m in inverses], dtype=np.float64)

    def reset(self, num_arms: int = 1) -> None:
        """Zero every arm's estimates (``num_arms`` must be the bank's size)."""
        if num_arms != self.num_arms:
            raise ValueError(
                f"a LawBank has {self.num_arms} arms; it cannot be reset for "
                f"{num_arms} (fuse the members again)"
            )
        self.e_beta[:] = 0.0
        self.beta_a[:] = 0.0

    def reset_arms(self, mask: Any) -> None:
        """Zero the estimates of the arms where ``mask`` is True."""
        self.e_beta[mask] = 0.0
        self.beta_a[mask] = 0.0

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """Every member's torques in one fused call (:func:`bank_kernel`)."""
        out = np.empty((self.num_arms, 2))
        bank_kernel(
            obs,
            NO_TRIG,
            self._p,
            self.e_beta,
            self.beta_a,
            self.control_period,
            self._tau,
            out,
            self.inverse_rows,
            self.inverse_b,
            self.smoothing,
        )
        return out

    def kernel_arguments(self) -> tuple[Any, ...]:
        """What :func:`bank_kernel` takes after ``obs, trig`` (``out`` a buffer of the bank's size).

        For a caller that steps the bank from compiled code (the harness's closed loop); the
        arrays are the bank's own, so its estimates advance as under :meth:`act`.
        """
        return (
            self._p,
            self.e_beta,
            self.beta_a,
            float(self.control_period),
            self._tau,
            np.empty((self.num_arms, 2)),
            self.inverse_rows,
            self.inverse_b,
            self.smoothing,
        )

    def estimates(self) -> dict[str, FloatArray]:
        """``e_beta`` (N, 3) and ``beta_a`` (N, 2) of every arm.

        The live arrays, not copies: read them before the next ``act``. Arms of a law
        without beta_a keep it at 0.
        """
        return {"e_beta": self.e_beta, "beta_a": self.beta_a}

    def describe(self) -> dict[str, Any]:
        """The members' descriptions and arm counts."""
        return {
            **super().describe(),
            "members": [m.describe() for m in self.members],
            "sizes": list(self.sizes),
        }


def fuse(controllers: Sequence[Controller]) -> LawBank | None:
    """A :class:`LawBank` of ``controllers`` (reset, in arm order), or None.

    None if one of them is not :func:`fusable` or their control periods differ.
    """
    if not controllers or not all(fusable(c) for c in controllers):
        return None
    if len({c.control_period for c in controllers}) != 1:
        return None
    return LawBank(controllers)
