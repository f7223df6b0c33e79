"""The closed loop: N arms stepped at the control period under one actor, each torque held.

Every front end steps its arms here: the evaluation harness (whole episodes under analytic or
learned controllers), the episode batch behind the Gymnasium envs (one held action per agent
step), the residual env (a base controller plus a held residual) and the Track task. A control
step is: the actor's torque from the arms' observations, held over [t_k, t_k + dt] (the
zero-order hold of docs/model.md §4); the plant's step; the step's sums; the episode's end.

:func:`loop_body` is that step after the torque, compiled: the plant's step kernel, the sums
of the hold, lost tracking and the episode book's rule, in one call. :func:`closed_loop` drives
it from Python under any :class:`Actor`; a caller with a compiled controller (the harness,
for the paper's laws) runs the same body from its own compiled chunks (``chunk``), so both
paths compute the same numbers in the same order.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from dzarm.envs import batch
from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import ArmBatch, noise_block_spent
from dzarm.envs.compiled import kernel
from dzarm.envs.episodes import EpisodeBook, _advance_kernel
from dzarm.envs.kernels import LazyChainKernel, step_kernels
from dzarm.envs.observation import THETA_D

LOOP_CHUNK, LOOP_REFILL, LOOP_ENDED = 0, 1, 2
"""Why a stretch of the loop returned: its steps are done, a noisy arm needs its next noise
block (before the step it returns at, not taken), or arms ended on the last step."""
NO_LOST_TRACKING = 0.0
"""``lost_tracking`` value that never ends an episode on the error (the harness's rule)."""


class Actor(Protocol):
    """What the loop asks for a torque: ``act(obs) -> torque``, rows of every arm.

    ``obs`` is (N, 10) with the rows of ended arms zeroed (their last state may be non-finite,
    which controllers refuse; the torques computed from them are not applied). Returns the
    commanded torques (N, 2) [N m]. A :class:`dzarm.controllers.Controller` is one.
    """

    def act(self, obs: FloatArray) -> FloatArray:
        """Commanded torques (N, 2) [N m] for observations (N, 10)."""
        ...


@register_jitable
def settle(
    arms, state, obs, reward, commanded, diverged, lost_limit, lost, ended, sums, book_args
):  # pragma: no cover
    """The end of a control step of ``arms``, after the plant's step: returns how many ended.

    The hold's sums ``sums = (total, squares, count)`` (reward (N,), commanded torque squared
    per joint (N, 2), steps (N,); an empty ``total``, or empty ``squares`` and ``count``, for
    none); lost tracking (a true joint error above ``lost_limit`` [rad]; never when it is 0,
    nor on a NaN error, which the divergence test catches), flagged in ``lost``; the book's rule
    (:meth:`dzarm.envs.episodes.EpisodeBook.advance_arms`) on divergence or lost tracking,
    which leaves ``ended`` (N,) set for the arms that ended.
    """
    total, squares, count = sums
    for m in range(arms.shape[0]):
        i = arms[m]
        if total.shape[0]:
            total[i] += reward[i]
        if squares.shape[0]:
            count[i] += 1.0
            for j in range(2):
                squares[i, j] += commanded[i, j] * commanded[i, j]
        off = False
        if lost_limit > 0.0:
            for j in range(2):
                if abs(state[i, j] - obs[i, THETA_D + j]) > lost_limit:
                    off = True
            if off:
                lost[i] = True
        ended[i] = diverged[i] or off
    steps, limit, active, terminated, truncated = book_args
    return _advance_kernel(arms, ended, steps, limit, active, terminated, truncated)


@register_jitable
def loop_body(arms, action, sim_args, cursor, plant, settle_args):  # pragma: no cover
    """One control step of the active arms ``arms`` (int64) holding torques ``action`` (N, 2).

    Returns how many arms ended (:func:`settle`), or -1, nothing stepped,
    when an arm's noise block is spent (:func:`dzarm.envs.batch.noise_block_spent`: the caller
    refills it and calls again).
    """
    for m in range(arms.shape[0]):
        if noise_block_spent(arms[m], cursor, plant):
            return -1
    step_kernel(arms, action, *sim_args)
    return settle(arms, *settle_args)


step_kernel: Any = None
"""The chain's serial step, which :func:`loop_body` calls: bound by :func:`bind_step` before
a kernel that inlines the body is built (so importing this module leaves the chain open)."""


def bind_step() -> None:
    """Bind :data:`step_kernel` to the chain's step (freezes the chain)."""
    global step_kernel
    step_kernel = step_kernels()[0]


def _loop_step(arms, action, sim_args, cursor, plant, settle_args):  # pragma: no cover
    """:func:`loop_body` called from Python (the loop's Python path, one step per call)."""
    return loop_body(arms, action, sim_args, cursor, plant, settle_args)


loop_step = LazyChainKernel(_loop_step, before=bind_step)


@kernel()
def settle_step(arms, settle_args):  # pragma: no cover
    """:func:`settle` called from Python, after the batch's parallel step kernel."""
    return settle(arms, *settle_args)


NO_SUMS = (np.zeros(0), np.zeros((0, 2)), np.zeros(0))
"""The ``sums`` of a loop that keeps none."""


class LoopArrays:
    """What :func:`loop_body` reads and writes of a batch and its book, fetched by name.

    Valid until the batch's arrays change (a reset, :meth:`ArmBatch.detach_outputs`): the loop
    fetches them anew for every stretch.
    """

    def __init__(
        self,
        sim: ArmBatch,
        book: EpisodeBook,
        lost_limit: float,
        lost: NDArray[np.bool_],
        sums: tuple[FloatArray, ...],
    ) -> None:
        self.sim = sim
        self.blocks = sim._blocks
        """The batch's noise blocks these arrays hold (a reset may allocate them)."""
        self.parallel_from = batch.PARALLEL_FROM
        self.ended = np.zeros(sim.num_arms, dtype=np.bool_)
        self.book = (book.steps, book.limit, book.active, book.terminated, book.truncated)
        self.settle = (
            sim.state,
            sim.obs,
            sim.reward,
            sim.commanded,
            sim.diverged,
            float(lost_limit),
            lost,
            self.ended,
            sums,
            self.book,
        )
        """:func:`settle`'s arguments after ``arms``."""
        self.body = (sim.kernel_arguments(), sim._cursor, sim.plant.packed, self.settle)
        """:func:`loop_body`'s arguments after ``arms`` and ``action``."""

    def step(self, arms: NDArray[np.int64], action: FloatArray) -> int:
        """One control step (refilling spent noise blocks first); how many arms ended."""
        sim = self.sim
        if self.parallel_from is not None and len(arms) >= self.parallel_from:
            sim.step(action, arms=arms)  # the same step on the batch's parallel kernel
            return int(settle_step(arms, self.settle))
        ended = loop_step(arms, action, *self.body)
        while ended < 0:
            sim.refill_noise(arms)
            ended = loop_step(arms, action, *self.body)
        return ended


def zeroed_rows(obs: FloatArray, active: NDArray[np.bool_], everyone: bool) -> FloatArray:
    """``obs`` with the rows of inactive arms zeroed (``obs`` itself when ``everyone``)."""
    return obs if everyone else np.where(active[:, None], obs, 0.0)


Chunk = Callable[[int, int, NDArray[np.int64], LoopArrays], tuple[int, int]]
"""A compiled stretch of the loop: ``chunk(k, k_stop, arms, arrays) -> (k, why)``, why one of
``LOOP_*``; it steps with :func:`loop_body` on ``arrays.body``."""


def closed_loop(
    sim: ArmBatch,
    book: EpisodeBook,
    actor: Actor,
    steps: int,
    *,
    lost_tracking: float = NO_LOST_TRACKING,
    lost: NDArray[np.bool_] | None = None,
    sums: tuple[FloatArray, ...] = NO_SUMS,
    record: Callable[[int, NDArray[np.int64]], Any] | None = None,
    on_end: Callable[[int, NDArray[np.int64]], Any] | None = None,
    progress: Callable[[int], Any] | None = None,
    chunk: Chunk | None = None,
    arms: NDArray[np.int64] | None = None,
) -> int:
    """Step the book's active arms under ``actor`` for ``steps`` control steps, or until all end.

    An arm whose episode ends is frozen: it is no longer stepped, and the actor sees zeros for
    it. Returns the steps taken.

    Args:
        sim: The arms.
        book: Their episodes; the active ones step.
        actor: The torque of each step (:class:`Actor`).
        steps: Control steps at most.
        lost_tracking: End an episode when a true joint error exceeds it [rad]; 0: never.
        lost: Where lost tracking is flagged, (N,) bool (a scratch array if None).
        sums: The hold's sums that :func:`settle` adds to (none by default).
        record: Called with ``(k, arms)`` after step k of the arms that took it (Python path).
        on_end: Called with ``(k, ended)`` after the step k - 1 on which the arms ``ended``
            ended.
        progress: Called with the steps taken so far, after each step or chunk.
        chunk: A compiled stretch of the same loop, used instead of the Python path.
        arms: The book's active arms (int64), if the caller knows them.
    """
    if lost is None:
        lost = np.zeros(sim.num_arms, dtype=np.bool_)
    arrays = LoopArrays(sim, book, lost_tracking, lost, sums)
    if arms is None:
        arms = np.flatnonzero(book.active)
    everyone = len(arms) == sim.num_arms
    k = 0
    while k < steps and len(arms):
        if chunk is None:
            torque = actor.act(zeroed_rows(sim.obs, book.active, everyone))
            ended = arrays.step(arms, torque)
            if record is not None:
                record(k, arms)
            k += 1
        else:
            k, why = chunk(k, steps, arms, arrays)
            if why == LOOP_REFILL:
                sim.refill_noise(arms)
                continue
            ended = int(why == LOOP_ENDED)
        if ended:
            gone = arms[~book.active[arms]]
            arms = np.flatnonzero(book.active)
            everyone = False
            if on_end is not None:
                on_end(k, gone)
        if progress is not None:
            progress(k)
    return k
