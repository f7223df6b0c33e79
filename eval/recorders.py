"""The harness's recorders: what each control step of a run keeps, per arm.

- :class:`Trace` keeps every per-step array (the episode's rows, for figures and recordings);
- :class:`Moments` keeps only the sums the metrics need (:func:`dzarm.eval.metrics.add_sample`,
  the arithmetic of ``episode_metrics`` in the same order), for tables, scores and sweeps.

Both take, after control step k of the active arms, sample k (the state that step started
from, its torques) and note sample k + 1 (the state it ended in).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import ArmBatch
from dzarm.envs.compiled import kernel
from dzarm.envs.episodes import EpisodeBook
from dzarm.envs.observation import THETA_D
from dzarm.eval.metrics import STEADY_STATE_START, TIME_TOLERANCE, add_sample, empty_moments

CHUNK = 128
"""Samples the trace buffers time-major (every arm's sample k side by side, so one step's
writes are contiguous) before they are copied into each arm's rows."""


@kernel()
def _flush(r0, done, chunk, offset, limit, t, theta, dtheta, theta_d, torque, applied, reward):
    """Copy samples r0 ... of the chunk into each arm's rows: those below ``done[i]``.

    Chunk columns: t, theta (2), dtheta (2), theta_d (2), torque (2), applied (2), reward.
    """  # pragma: no cover
    for i in range(offset.shape[0]):
        end = min(r0 + chunk.shape[0], done[i], limit[i])
        for r in range(r0, end):
            x, o = chunk[r - r0, i], offset[i] + r
            t[o], reward[o] = x[0], x[11]
            for j in range(2):
                theta[o, j], dtheta[o, j], theta_d[o, j] = x[1 + j], x[3 + j], x[5 + j]
                torque[o, j], applied[o, j] = x[7 + j], x[9 + j]


@kernel()
def _record_before(c, i, t, state, obs, chunk):  # pragma: no cover
    chunk[c, i, 0] = t[i]
    for j in range(2):
        chunk[c, i, 1 + j], chunk[c, i, 3 + j] = state[i, j], state[i, 2 + j]
        chunk[c, i, 5 + j] = obs[i, THETA_D + j]


@kernel()
def _record_start(t, state, obs, chunk):  # pragma: no cover
    """Write every arm's sample 0 (the state its first control step starts from)."""
    first = np.int64(0)  # typed as _record_step's sample index: one specialization, not two
    for i in range(t.shape[0]):
        _record_before(first, i, t, state, obs, chunk)


@kernel()
def _record_step(
    k,
    r0,
    arms,
    active,
    steps,
    offset,
    limit,
    t,
    state,
    obs,
    commanded,
    applied,
    reward,
    chunk,
    t_out,
    theta,
    dtheta,
    theta_d,
    torque,
    applied_out,
    reward_out,
):  # pragma: no cover
    """Record control step k of ``arms`` (the arms that took it) into the chunk of samples r0 ...

    Called after the book counted the step (an arm that ended on it is no longer ``active``,
    and its ``steps`` is k + 1).

    Sample k gets what step k commanded, applied and earned; sample k + 1 (if the episode
    has one) the state that step k + 1 starts from. A full chunk is first copied out (an
    active arm's samples up to k, an ended one's up to its ``steps``). Returns the new r0.
    """
    for m in range(arms.shape[0]):
        i = arms[m]
        c = k - r0
        chunk[c, i, 11] = reward[i]
        for j in range(2):
            chunk[c, i, 7 + j], chunk[c, i, 9 + j] = commanded[i, j], applied[i, j]
    if k + 1 == r0 + chunk.shape[0]:
        done = steps.copy()  # a loop: numba compiles np.where's broadcasting for 1 s here
        for a in range(done.shape[0]):
            if active[a]:
                done[a] = k + 1
        _flush(
            r0,
            done,
            chunk,
            offset,
            limit,
            t_out,
            theta,
            dtheta,
            theta_d,
            torque,
            applied_out,
            reward_out,
        )
        r0 += chunk.shape[0]
    for m in range(arms.shape[0]):
        i = arms[m]
        if k + 1 < limit[i]:
            _record_before(k + 1 - r0, i, t, state, obs, chunk)
    return r0


@dataclass
class Trace:
    """Per-step arrays of a batch run, arm by arm: arm i's sample k is row ``offset[i] + k``.

    Each arm owns ``limit[i]`` rows, so arms of different lengths share the arrays without
    padding, and an episode's arrays are contiguous views. Sample k is before control step k.
    """

    offset: NDArray[np.int64]
    limit: NDArray[np.int64]
    t: FloatArray
    theta: FloatArray
    dtheta: FloatArray
    theta_d: FloatArray
    torque: FloatArray
    applied: FloatArray
    reward: FloatArray
    _chunk: FloatArray = field(init=False, repr=False)
    _r0: int = field(default=0, init=False, repr=False)

    @classmethod
    def empty(cls, limit: NDArray[np.int64]) -> Trace:
        """Zeroed rows for arms of ``limit`` samples each."""
        offset = np.concatenate([[0], np.cumsum(limit)[:-1]]).astype(np.int64)
        rows = int(limit.sum())
        return cls(
            offset=offset,
            limit=limit,
            t=np.zeros(rows),
            theta=np.zeros((rows, 2)),
            dtheta=np.zeros((rows, 2)),
            theta_d=np.zeros((rows, 2)),
            torque=np.zeros((rows, 2)),
            applied=np.zeros((rows, 2)),
            reward=np.zeros(rows),
        )

    @property
    def outputs(self) -> tuple[FloatArray, ...]:
        """The arrays in the order :func:`_flush` takes them."""
        return (
            self.t,
            self.theta,
            self.dtheta,
            self.theta_d,
            self.torque,
            self.applied,
            self.reward,
        )

    def rows(self, i: int, steps: int) -> slice:
        """Arm i's first ``steps`` rows."""
        return slice(int(self.offset[i]), int(self.offset[i]) + steps)

    def begin(self, sim: ArmBatch) -> None:
        """Record every arm's sample 0."""
        self._chunk = np.zeros((min(CHUNK, int(self.limit.max())), sim.num_arms, 12))
        self._r0 = 0
        _record_start(sim.t, sim.state, sim.obs, self._chunk)

    def record(self, k: int, arms: NDArray[np.int64], book: EpisodeBook, sim: ArmBatch) -> None:
        """Record control step k of ``arms`` (sample k's torque, sample k + 1's state)."""
        self._r0 = _record_step(
            k,
            self._r0,
            arms,
            book.active,
            book.steps,
            self.offset,
            self.limit,
            sim.t,
            sim.state,
            sim.obs,
            sim.commanded,
            sim.applied,
            sim.reward,
            self._chunk,
            *self.outputs,
        )

    def finish(self, book: EpisodeBook) -> None:
        """Copy the last samples out of the chunk."""
        _flush(self._r0, book.steps, self._chunk, self.offset, self.limit, *self.outputs)


@register_jitable
def _note_arm(i, t, state, obs, tip, ref_tip, before):  # pragma: no cover
    """Keep what arm i's next sample needs from the state its next control step starts from.

    The tips are the batch's (its ``tips`` on): the step kernel computes them anyway, and keeps
    the trig of theta2 for the next step's first RK4 stage.
    """
    before[i, 0] = t[i]
    for j in range(2):
        before[i, 1 + j], before[i, 3 + j] = state[i, j], obs[i, THETA_D + j]
        before[i, 5 + j], before[i, 7 + j] = tip[i, j], ref_tip[i, j]


@kernel()
def _note_before(arms, t, state, obs, tip, ref_tip, before):  # pragma: no cover
    """:func:`_note_arm` for each arm of ``arms`` (the first samples)."""
    for m in range(arms.shape[0]):
        _note_arm(arms[m], t, state, obs, tip, ref_tip, before)


@kernel()
def _accumulate(
    arms, commanded, t, state, obs, tip, ref_tip, before, start, moments
):  # pragma: no cover
    """Add sample k to each arm's moments, then note sample k + 1, in one pass over the arms.

    Sample k is ``before`` with step k's commanded torque; sample k + 1 is the state step k
    ended in (:func:`_note_arm`). The arguments after ``ref_tip`` are :attr:`Moments.arguments`.
    """
    for m in range(arms.shape[0]):
        i = arms[m]
        q1, q2, r1, r2 = before[i, 1], before[i, 2], before[i, 3], before[i, 4]
        x, y, xr, yr = before[i, 5], before[i, 6], before[i, 7], before[i, 8]
        add_sample(
            moments[i],
            before[i, 0] >= start,
            q1 - r1,
            q2 - r2,
            x - xr,
            y - yr,
            commanded[i, 0],
            commanded[i, 1],
        )
        _note_arm(i, t, state, obs, tip, ref_tip, before)


@dataclass
class Moments:
    """The untraced recorder: each arm's metric sums, added step by step, no per-step rows.

    :func:`dzarm.eval.metrics.add_sample` does the arithmetic of ``episode_metrics`` on the
    trace, sample by sample in the same order, so the metrics are the same numbers.
    """

    limit: NDArray[np.int64]
    moments: FloatArray = field(init=False)
    before: FloatArray = field(init=False)
    """Per arm, from the start of its step: t, theta, theta_d, the tip, the reference tip."""

    def __post_init__(self) -> None:
        n = len(self.limit)
        self.moments = np.tile(empty_moments(), (n, 1))
        self.before = np.zeros((n, 9))
        self.arguments = (self.before, STEADY_STATE_START - TIME_TOLERANCE, self.moments)
        """What :func:`_accumulate` takes after the batch's arrays."""

    def begin(self, sim: ArmBatch) -> None:
        """Note every arm's sample 0 (the batch must compute its tips)."""
        if not sim.tips:
            raise ValueError("the untraced recorder reads the batch's tips: set sim.tips")
        _note_before(
            np.arange(sim.num_arms, dtype=np.int64),
            sim.t,
            sim.state,
            sim.obs,
            sim.tip,
            sim.ref_tip,
            self.before,
        )

    def record(self, k: int, arms: NDArray[np.int64], book: EpisodeBook, sim: ArmBatch) -> None:
        """Add sample k of ``arms`` to their sums; note sample k + 1."""
        _accumulate(
            arms, sim.commanded, sim.t, sim.state, sim.obs, sim.tip, sim.ref_tip, *self.arguments
        )

    def finish(self, book: EpisodeBook) -> None:
        """Nothing is left to copy: the sums are complete."""


Recorder = Trace | Moments
