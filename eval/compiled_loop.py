"""The closed loop's compiled stretch for the paper's laws: controller kernels, then the loop body.

A run whose controllers are at most one :class:`~dzarm.controllers.bank.LawBank` (the fused
paper laws) and one ``hinf+adzi`` (:class:`~dzarm.controllers.AdaptiveInverse` on an exact
``AdaptiveLaw``), with no per-step rows (:class:`dzarm.eval.recorders.Moments`), steps
through :func:`_closed_loop`: per control step the controllers' kernels, then
:func:`dzarm.envs.loop.loop_body` (the same body as the loop's Python path), then the
recorder's sums. It saves the Python path's calls per step: the analytic test-suite evaluation
runs in 1.38 s against 1.82 s without it (6 M arm-steps, 2-vCPU host).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.controllers.adaptive_inverse import ADZI_WIDTH, AdaptiveInverse, inverse_law_kernel
from dzarm.controllers.bank import LawBank, bank_kernel
from dzarm.controllers.hinf import LAW_WIDTH, AdaptiveLaw
from dzarm.envs import batch
from dzarm.envs.batch import ArmBatch, noise_block_spent
from dzarm.envs.compiled import copy_rows
from dzarm.envs.kernels import LazyChainKernel
from dzarm.envs.loop import (
    LOOP_CHUNK,
    LOOP_ENDED,
    LOOP_REFILL,
    LoopArrays,
    bind_step,
    loop_body,
)
from dzarm.eval.groups import Group
from dzarm.eval.recorders import Moments, Recorder, _accumulate

PROGRESS_EVERY = 500
"""Control steps between progress updates (a compiled stretch returns at each multiple)."""


def _closed_loop_source(
    k,
    k_stop,
    every,
    arms,
    action,
    bank,
    bank_rows,
    bank_live,
    inverse,
    inverse_rows,
    inverse_live,
    acc_args,
    body,
    state,
    t,
    obs,
    trig,
    commanded,
    tip,
    ref_tip,
    cursor,
    plant,
):  # pragma: no cover
    """Control steps ``k`` ... of the closed loop, in one compiled call.

    Per step: the bank's kernel and the inverse's on the observations, :func:`loop_body` with
    ``body`` (:attr:`dzarm.envs.loop.LoopArrays.body`), the recorder's sums. Returns ``(k,
    why)`` at the first of: ``k_stop``, a multiple of ``every``, a step on which arms
    ended (``LOOP_ENDED``), or a step a noisy arm cannot take without a new noise block
    (``LOOP_REFILL``, not taken: checked before the controllers run, so that they run once
    per step).
    """
    p, e_beta, beta_a, law_dt, tau, out, inv_rows, inv_b, smoothing = bank
    ip, ie, ib, idt, itau, a, inv_mu, b_r, b_l, side, model, v = inverse
    while k < k_stop:
        for m in range(arms.shape[0]):
            if noise_block_spent(arms[m], cursor, plant):
                return k, LOOP_REFILL
        if bank_live:
            s, e = bank_rows[0], bank_rows[1]
            bank_kernel(
                obs[s:e], trig[s:e], p, e_beta, beta_a, law_dt, tau, out, inv_rows, inv_b, smoothing
            )
            copy_rows(out, action, s)
        if inverse_live:
            s, e = inverse_rows[0], inverse_rows[1]
            inverse_law_kernel(
                obs[s:e], trig[s:e], ip, ie, ib, idt, itau, a, inv_mu, b_r, b_l, side, model, v
            )
            copy_rows(v, action, s)
        ended = loop_body(arms, action, *body)
        _accumulate(arms, commanded, t, state, obs, tip, ref_tip, *acc_args)
        k += 1
        if ended:
            return k, LOOP_ENDED
        if k % every == 0:
            return k, LOOP_CHUNK
    return k, LOOP_CHUNK


_closed_loop = LazyChainKernel(_closed_loop_source, before=bind_step)
"""The compiled stretch, built for the actuator chain at its first call."""


def _no_bank() -> tuple[Any, ...]:
    return (
        np.zeros((0, LAW_WIDTH)),
        np.zeros((0, 3)),
        np.zeros((0, 2)),
        0.0,
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        np.zeros((0, 2), dtype=np.int64),
        np.zeros((0, 2, 2)),
        np.zeros(0),
    )


def _no_inverse() -> tuple[Any, ...]:
    return (
        np.zeros((0, LAW_WIDTH)),
        np.zeros((0, 3)),
        np.zeros((0, 2)),
        0.0,
        np.zeros((0, 2)),
        np.zeros((0, ADZI_WIDTH)),
        *(np.zeros((0, 2)) for _ in range(6)),
    )


def _rows(group: Group | None) -> NDArray[np.int64]:
    if group is None:
        return np.zeros(2, dtype=np.int64)
    return np.array([group.arms.start, group.arms.stop], dtype=np.int64)


class _CompiledLoop:
    """The loop's chunks through :func:`_closed_loop`, for the runs it can take (module docstring).

    :meth:`plan` says None otherwise.
    """

    def __init__(
        self, sim: ArmBatch, trace: Moments, bank: Group | None, inverse: Group | None
    ) -> None:
        self.sim, self.bank, self.inverse = sim, bank, inverse
        bank_policy = None if bank is None else bank.policy
        inverse_policy = None if inverse is None else inverse.policy
        assert bank_policy is None or isinstance(bank_policy, LawBank)
        assert inverse_policy is None or isinstance(inverse_policy, AdaptiveInverse)
        self.bank_args = _no_bank() if bank_policy is None else bank_policy.kernel_arguments()
        self.inverse_args = (
            _no_inverse() if inverse_policy is None else inverse_policy.kernel_arguments()
        )
        self.bank_rows = _rows(bank)
        self.inverse_rows = _rows(inverse)
        self.live = np.array([bank is not None, inverse is not None])
        self.acc_args = trace.arguments
        self.action = np.zeros((sim.num_arms, 2))

    @classmethod
    def plan(cls, sim: ArmBatch, runners: Sequence[Group], trace: Recorder) -> _CompiledLoop | None:
        """The compiled loop for this run, or None if it cannot take it (module docstring)."""
        if not isinstance(trace, Moments) or batch.PARALLEL_FROM is not None:
            return None
        banks = [g for g in runners if g.direct and type(g.policy) is LawBank]
        inverses = [
            g
            for g in runners
            if g.direct and type(g.policy) is AdaptiveInverse and type(g.policy.base) is AdaptiveLaw
        ]
        if len(banks) > 1 or len(inverses) > 1 or len(banks) + len(inverses) != len(runners):
            return None
        return cls(sim, trace, banks[0] if banks else None, inverses[0] if inverses else None)

    def set_live(self, active: NDArray[np.bool_]) -> None:
        """Stop calling a controller whose arms have all ended (as the Python path does)."""
        for j, group in enumerate((self.bank, self.inverse)):
            if group is not None:
                self.live[j] = bool(active[group.arms].any())

    def run(
        self, k: int, k_stop: int, arms: NDArray[np.int64], arrays: LoopArrays
    ) -> tuple[int, int]:
        """Steps from ``k`` on; returns the next ``k`` and why it stopped (``LOOP_*``)."""
        sim = self.sim
        k, why = _closed_loop(
            k,
            k_stop,
            PROGRESS_EVERY,
            arms,
            self.action,
            self.bank_args,
            self.bank_rows,
            bool(self.live[0]),
            self.inverse_args,
            self.inverse_rows,
            bool(self.live[1]),
            self.acc_args,
            arrays.body,
            sim.state,
            sim.t,
            sim.obs,
            sim._trig,
            sim.commanded,
            sim.tip,
            sim.ref_tip,
            sim._cursor,
            sim.plant.packed,
        )
        return int(k), int(why)
