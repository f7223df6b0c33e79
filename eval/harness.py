"""The evaluation harness: run controllers on scenarios x seeds and return plain arrays.

Every controller goes through the same path: an object with an SB3-style
``predict(obs, state, episode_start, deterministic)``. Registered names are built with
:func:`dzarm.controllers.make_controller` at the env's control period. The harness is the one place
where the env's truth and the controller meet, and only here: for the metrics (true errors),
and for the controllers that declare themselves ``privileged`` (the ``oracle`` anchor), which
are told their arms' true plants after reset (``Controller.set_truths``).
Sinks (tables, JSON, figures, recordings) consume :class:`EpisodeResult`; they never re-run
the simulation.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from dzarm.controllers import Controller, make_controller
from dzarm.controllers.adaptive_inverse import ADZI_WIDTH, AdaptiveInverse, inverse_law_kernel
from dzarm.controllers.bank import LawBank, bank_kernel, fusable, fuse
from dzarm.controllers.hinf import LAW_WIDTH, AdaptiveLaw
from dzarm.envs import Scenario, Truth, batch, get_scenario, validation
from dzarm.envs.arm_env import resolve_scenario
from dzarm.envs.batch import ArmBatch, chain_kernel, noise_block_spent, step_kernel
from dzarm.envs.compiled import copy_rows, kernel
from dzarm.envs.dynamics import tip_position
from dzarm.envs.episodes import EpisodeBook, _advance_kernel
from dzarm.envs.observation import THETA_D
from dzarm.eval.metrics import (
    STEADY_STATE_START,
    TIME_TOLERANCE,
    EpisodeMetrics,
    add_sample,
    empty_moments,
    episode_metrics,
    metrics_from_moments,
    summarize,
)

FloatArray = NDArray[np.float64]
PROGRESS_EVERY = 500  # control steps between progress updates


class Policy(Protocol):
    """Anything with SB3's ``predict`` signature."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Any, Any]:
        """Return ``(action, state)`` for ``observation``."""
        ...


ControllerSpec = str | Controller | Policy


@dataclass
class EpisodeResult:
    """Per-step arrays and metrics of one episode.

    Sample k is the state at t_k = k dt, the estimates that computed torque k, and the torque
    held over [t_k, t_k + dt]. An untraced result (``traced`` False: ``evaluate(...,
    traces=False)``) has its metrics only: its per-step arrays have no rows and ``estimates``
    is empty.

    Attributes:
        controller: Controller name.
        scenario: The scenario (its ``name`` labels tables, figures and recordings).
        seed: Reset seed.
        dt: Control period [s].
        t: Sample times, (T,) [s].
        theta: True joint angles, (T, 2) [rad].
        dtheta: True joint rates, (T, 2) [rad/s].
        theta_d: Reference angles, (T, 2) [rad].
        torque: Commanded torque after saturation, (T, 2) [N m].
        applied_torque: Torque after the dead-zone, (T, 2) [N m].
        tip: Tip position, (T, 2) [m].
        reference_tip: Reference tip position, (T, 2) [m].
        reward: Env reward of each step, (T,).
        estimates: Controller estimates by name, each (T, k).
        truth: The episode's true plant.
        metrics: docs/model.md §6 metrics.
        controller_info: The controller's ``describe()`` output, if it has one.
        traced: Whether the per-step arrays were kept.
    """

    controller: str
    scenario: Scenario
    seed: int
    dt: float
    t: FloatArray
    theta: FloatArray
    dtheta: FloatArray
    theta_d: FloatArray
    torque: FloatArray
    applied_torque: FloatArray
    tip: FloatArray
    reference_tip: FloatArray
    reward: FloatArray
    estimates: dict[str, FloatArray]
    truth: Truth
    metrics: EpisodeMetrics
    controller_info: dict[str, Any] = field(default_factory=dict)
    traced: bool = True

    @property
    def error(self) -> FloatArray:
        """Joint tracking error e = theta - theta_d, (T, 2) [rad]."""
        return self.theta - self.theta_d


def controller_name(spec: ControllerSpec) -> str:
    """Display name of a controller spec."""
    if isinstance(spec, str):
        return spec
    return str(getattr(spec, "name", type(spec).__name__))


def _build(spec: ControllerSpec, dt: float) -> Policy:
    if isinstance(spec, str):
        return make_controller(spec, dt)
    if isinstance(spec, Controller) and abs(spec.dt - dt) > 1e-15:
        raise ValueError(
            f"controller {spec.name!r} integrates at dt={spec.dt} s but the env steps at {dt} s"
        )
    if not callable(getattr(spec, "predict", None)):
        raise TypeError(f"a controller needs a predict() method, got {type(spec).__name__}")
    return spec


def run_episode(
    controller: ControllerSpec,
    scenario: str | Scenario,
    seed: int,
    *,
    control_period: float | None = None,
    seconds: float | None = None,
) -> EpisodeResult:
    """Run one episode and return its arrays and metrics. Divergence is recorded, not raised.

    Args:
        controller: A controller spec (``make_controller``), a :class:`dzarm.controllers.Controller`
            or any SB3-style policy.
        scenario: Scenario name or object.
        seed: Reset seed (the same episode as ``DeadZoneArmEnv.reset(seed=seed)``).
        control_period: Overrides the scenario's control period [s].
        seconds: Overrides the episode length [s].
    """
    return run_batch([controller], scenario, [seed], control_period=control_period,
                     seconds=seconds)[0]  # fmt: skip


@dataclass(frozen=True)
class _Job:
    """One episode of a run: a scenario (timing overrides applied), a seed and its length."""

    scenario: Scenario
    seed: int
    steps: int
    part: int
    """Which of the run's scenario entries it belongs to (for the progress count)."""


@dataclass
class _Group:
    """One controller of a batch: its policy and the contiguous arms it drives."""

    name: str
    policy: Policy
    arms: slice
    starts: NDArray[np.bool_]
    """``episode_start`` for SB3-style policies: True until their first step."""
    direct: bool
    """A :class:`Controller` with the base ``predict``: called through ``act`` (the same
    numbers: its ``episode_start`` would be all False), which checks less per step."""
    estimates: dict[str, FloatArray] = field(default_factory=dict)
    """Per name, the estimates of every arm, rows laid out like the trace (arm a's sample k
    in row ``offset[a] + k``), (rows, k)."""
    shapes: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per name, the shape of one arm's estimate."""
    offset: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Where each of its arms' rows start in ``estimates``."""
    limit: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Each of its arms' episode length [control steps]."""
    names: tuple[str, ...] = ()
    outs: tuple[FloatArray, ...] = ()
    """The arrays of ``estimates``, in the order of ``names``."""
    plain: bool = False
    """Its estimates come as (arms, width) C-contiguous float64 arrays (recorded as they are)."""

    def read_estimates(self) -> dict[str, FloatArray]:
        getter = getattr(self.policy, "estimates", None)
        return getter() if callable(getter) else {}

    def describe(self) -> dict[str, Any]:
        describe = getattr(self.policy, "describe", None)
        return describe() if callable(describe) else {}

    def act(self, obs: FloatArray) -> FloatArray:
        if self.direct:  # the harness's observations are finite float64 rows
            return self.policy._act_checked(obs)  # type: ignore[attr-defined]
        out, _ = self.policy.predict(obs, None, self.starts, True)
        self.starts[:] = False
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)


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
    k, r0, arms, active, steps, offset, limit, t, state, obs, commanded, applied, reward,
    chunk, t_out, theta, dtheta, theta_d, torque, applied_out, reward_out,
):  # fmt: skip  # pragma: no cover
    """Record control step k of ``arms`` (the active arms) into the chunk of samples r0 ...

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
        _flush(r0, done, chunk, offset, limit, t_out, theta, dtheta, theta_d, torque,
               applied_out, reward_out)  # fmt: skip
        r0 += chunk.shape[0]
    for m in range(arms.shape[0]):
        i = arms[m]
        if k + 1 < limit[i]:
            _record_before(k + 1 - r0, i, t, state, obs, chunk)
    return r0


@kernel()
def _record_rows(k, offset, limit, values, outs):  # pragma: no cover
    """Write sample k of one controller's estimates, one (arms, width) array per name.

    Row k of arm a's block of ``outs[n]`` (its rows start at ``offset[a]``) is
    ``values[n][a]``. Returns False, writing nothing more, at a value whose shape does not fit
    its array.
    """
    for n in range(len(values)):
        value, out = values[n], outs[n]
        if value.shape[0] != offset.shape[0] or value.shape[1] != out.shape[1]:
            return False
        for a in range(offset.shape[0]):
            if k < limit[a]:
                r = offset[a] + k
                for j in range(value.shape[1]):
                    out[r, j] = value[a, j]
    return True


@dataclass
class _Trace:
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
    def empty(cls, limit: NDArray[np.int64]) -> _Trace:
        offset = np.concatenate([[0], np.cumsum(limit)[:-1]]).astype(np.int64)
        rows = int(limit.sum())
        return cls(offset=offset, limit=limit, t=np.zeros(rows), theta=np.zeros((rows, 2)),
                   dtheta=np.zeros((rows, 2)), theta_d=np.zeros((rows, 2)),
                   torque=np.zeros((rows, 2)), applied=np.zeros((rows, 2)),
                   reward=np.zeros(rows))  # fmt: skip

    @property
    def outputs(self) -> tuple[FloatArray, ...]:
        """The arrays in the order :func:`_flush` takes them."""
        return (self.t, self.theta, self.dtheta, self.theta_d, self.torque, self.applied,
                self.reward)  # fmt: skip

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
            k, self._r0, arms, book.active, book.steps, self.offset, self.limit, sim.t,
            sim.state, sim.obs, sim.commanded, sim.applied, sim.reward, self._chunk,
            *self.outputs,
        )  # fmt: skip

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
    ended in (:func:`_note_arm`). The arguments after ``ref_tip`` are :attr:`_Moments.arguments`.
    """
    for m in range(arms.shape[0]):
        i = arms[m]
        q1, q2, r1, r2 = before[i, 1], before[i, 2], before[i, 3], before[i, 4]
        x, y, xr, yr = before[i, 5], before[i, 6], before[i, 7], before[i, 8]
        add_sample(moments[i], before[i, 0] >= start, q1 - r1, q2 - r2, x - xr, y - yr,
                   commanded[i, 0], commanded[i, 1])  # fmt: skip
        _note_arm(i, t, state, obs, tip, ref_tip, before)


@dataclass
class _Moments:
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
        if not sim.tips:
            raise ValueError("the untraced recorder reads the batch's tips: set sim.tips")
        _note_before(np.arange(sim.num_arms, dtype=np.int64), sim.t, sim.state, sim.obs,
                     sim.tip, sim.ref_tip, self.before)  # fmt: skip

    def record(self, k: int, arms: NDArray[np.int64], book: EpisodeBook, sim: ArmBatch) -> None:
        _accumulate(arms, sim.commanded, sim.t, sim.state, sim.obs, sim.tip, sim.ref_tip,
                    *self.arguments)  # fmt: skip

    def finish(self, book: EpisodeBook) -> None:
        pass


def _build_groups(
    controllers: Sequence[ControllerSpec], sim: ArmBatch, per_controller: int
) -> list[_Group]:
    """Build (names) and reset every controller for its ``per_controller`` contiguous arms.

    A controller object is reset once for all its arms, whatever their scenarios, and told
    their references (``set_references``). A controller marked ``privileged`` (the ``oracle``
    anchor) is also told its arms' true plants (``set_truths``); no other controller is.
    """
    groups = []
    for j, spec in enumerate(controllers):
        policy = _build(spec, sim.dt)
        arms = slice(j * per_controller, (j + 1) * per_controller)
        # A Controller is reset before the loop so that estimates[k] is what computes torque[k];
        # other policies learn of the new episode through episode_start, as in SB3.
        is_controller = isinstance(policy, Controller)
        if isinstance(policy, Controller):
            policy.reset(per_controller)
            policy.set_references(sim.plant.reference[arms])
            if policy.privileged:  # the truth goes to the declared upper anchors only
                policy.set_truths([_truth(sim, i) for i in range(arms.start, arms.stop)])
        direct = is_controller and type(policy).predict is Controller.predict
        starts = np.full(per_controller, not is_controller)
        groups.append(_Group(controller_name(spec), policy, arms, starts, direct))
    return groups


def _runners(groups: Sequence[_Group], trace: _Trace | _Moments) -> list[_Group]:
    """The groups the loop calls, each with its estimate buffers (a trace's only).

    A run of adjacent groups whose controllers :func:`fusable` accepts becomes one group of a
    :class:`~dzarm.controllers.bank.LawBank`: one call per step instead of one per controller,
    with the same numbers. The others are called as they are.
    """
    runners: list[_Group] = []
    run: list[_Group] = []

    def close() -> None:
        bank = fuse([g.policy for g in run]) if len(run) >= 2 else None  # type: ignore[misc]
        if bank is None:
            runners.extend(run)
        else:
            arms = slice(run[0].arms.start, run[-1].arms.stop)
            runners.append(_Group("+".join(g.name for g in run), bank, arms,
                                  np.zeros(bank.num_arms, dtype=bool), direct=True))  # fmt: skip
        run.clear()

    for group in groups:
        if group.direct and fusable(group.policy):
            run.append(group)
        else:
            close()
            runners.append(group)
    close()
    if not isinstance(trace, _Trace):
        return runners
    for group in runners:
        limit = trace.limit[group.arms].copy()
        offset = trace.offset[group.arms] - trace.offset[group.arms.start]
        rows = int(limit.sum())
        first = group.read_estimates()
        for name, value in first.items():
            v = np.asarray(value, dtype=np.float64)
            group.shapes[name] = v.shape[1:]
            group.estimates[name] = np.zeros((rows, int(np.prod(v.shape[1:], dtype=np.int64))))
        group.plain = all(isinstance(v, np.ndarray) and v.dtype == np.float64 and v.ndim == 2
                          and v.flags.c_contiguous for v in first.values())  # fmt: skip
        group.offset, group.limit = offset, limit
        group.names, group.outs = tuple(group.estimates), tuple(group.estimates.values())
    return runners


def _share_estimates(groups: Sequence[_Group], runners: Sequence[_Group], trace: _Trace) -> None:
    """Give each fused group its rows of its runner's estimate buffers (views).

    Under the names its own controller reports: ``case1`` has no ``beta_a``.
    """
    for runner in runners:
        for group in groups:
            if group is runner or not (runner.arms.start <= group.arms.start < runner.arms.stop):
                continue
            first = int(trace.offset[group.arms.start] - trace.offset[runner.arms.start])
            rows = slice(first, first + int(trace.limit[group.arms].sum()))
            for name in group.read_estimates():
                group.estimates[name] = runner.estimates[name][rows]
                group.shapes[name] = runner.shapes[name]


def _truth(sim: ArmBatch, i: int) -> Truth:
    episode = sim.episode(i)
    assert episode is not None  # every arm was reset before the controllers are built
    return episode.truth


def _record_estimates(group: _Group, k: int) -> None:
    """Write the estimates that control step k of ``group`` uses (sample k)."""
    values = group.read_estimates()
    if group.plain and tuple(values) == group.names:  # (arms, width) float64, as at the start
        arrays = tuple(values.values())
    else:
        try:
            arrays = tuple(np.ascontiguousarray(values[name], dtype=np.float64)
                           .reshape(len(group.limit), -1) for name in group.names)  # fmt: skip
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{group.name}: estimates() changed names or shapes: {exc}") from None
    if not _record_rows(k, group.offset, group.limit, arrays, group.outs):
        raise ValueError(f"{group.name}: estimates() changed shape during the episode")


def _check_distinct(controllers: Sequence[ControllerSpec]) -> None:
    seen: set[int] = set()
    for spec in controllers:
        if isinstance(spec, Controller):
            if id(spec) in seen:
                raise ValueError(
                    f"controller object {controller_name(spec)!r} is given twice; a controller "
                    "holds the state of its own arms, so pass one object per entry"
                )
            seen.add(id(spec))


LOOP_CHUNK, LOOP_REFILL, LOOP_ENDED = 0, 1, 2
"""Why :func:`_closed_loop` returned: a progress chunk is done, a noisy arm needs its next noise
block (before the step it returns at), or arms ended on the last step."""


@chain_kernel  # it inlines the step: one cache entry per actuator chain
def _closed_loop(
    k,
    k_stop,
    every,
    arms,
    action,
    sim_args,
    sweep,
    bank,
    bank_rows,
    bank_live,
    inverse,
    inverse_rows,
    inverse_live,
    acc_args,
    book_args,
):  # pragma: no cover
    """Control steps ``k`` ... of :func:`_simulate`'s loop, in one compiled call.

    For a batch driven by a :class:`~dzarm.controllers.bank.LawBank` and an ``hinf+adzi``.

    The same calls in the same order as the Python loop (the bank's kernel, the inverse's, the
    step kernel, the recorder's, the book's), so the numbers are the same. Returns ``(k, sweep,
    why)`` at the first of: ``k_stop``, a multiple of ``every``, a step on which arms ended
    (:data:`LOOP_ENDED`), or a step a noisy arm cannot take without a new noise block
    (:data:`LOOP_REFILL`, not taken).
    """
    # what the loop reads of the step kernel's arguments (ArmBatch.kernel_arguments)
    arm, plant, _, out, _ = sim_args  # plain tuples, in the order of dzarm.envs.kernels' groups
    state, t, trig, _, cursor, _ = arm
    commanded, _, obs, tip, ref_tip, _, diverged = out
    p, e_beta, beta_a, law_dt, tau, out, inv_rows, inv_b, smoothing = bank
    ip, ie, ib, idt, itau, a, inv_mu, b_r, b_l, side, model, v = inverse
    steps, limit, active, terminated, truncated = book_args
    while k < k_stop:
        for m in range(arms.shape[0]):
            if noise_block_spent(arms[m], cursor, plant):
                return k, sweep, LOOP_REFILL
        if bank_live:
            s, e = bank_rows[0], bank_rows[1]
            bank_kernel(obs[s:e], trig[s:e], p, e_beta, beta_a, law_dt, tau, out, inv_rows, inv_b,
                        smoothing)  # fmt: skip
            copy_rows(out, action, s)
        if inverse_live:
            s, e = inverse_rows[0], inverse_rows[1]
            inverse_law_kernel(obs[s:e], trig[s:e], ip, ie, ib, idt, itau, a, inv_mu, b_r, b_l,
                               side, model, v)  # fmt: skip
            copy_rows(v, action, s)
        sweep += 1
        step_kernel(arms, action, *sim_args)
        _accumulate(arms, commanded, t, state, obs, tip, ref_tip, *acc_args)
        ended = _advance_kernel(arms, diverged, steps, limit, active, terminated, truncated)
        k += 1
        if ended:
            return k, sweep, LOOP_ENDED
        if k % every == 0:
            return k, sweep, LOOP_CHUNK
    return k, sweep, LOOP_CHUNK


def _no_bank() -> tuple[Any, ...]:
    return (np.zeros((0, LAW_WIDTH)), np.zeros((0, 3)), np.zeros((0, 2)), 0.0, np.zeros((0, 2)),
            np.zeros((0, 2)), np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2, 2)),
            np.zeros(0))  # fmt: skip


def _no_inverse() -> tuple[Any, ...]:
    return (np.zeros((0, LAW_WIDTH)), np.zeros((0, 3)), np.zeros((0, 2)), 0.0, np.zeros((0, 2)),
            np.zeros((0, ADZI_WIDTH)), *(np.zeros((0, 2)) for _ in range(6)))  # fmt: skip


class _CompiledLoop:
    """:func:`_simulate`'s loop as :func:`_closed_loop` chunks, for the runs it can take.

    Those without per-step rows (:class:`_Moments`), on the serial step kernel, whose
    controllers are at most one :class:`~dzarm.controllers.bank.LawBank` and one ``hinf+adzi``
    (:class:`~dzarm.controllers.AdaptiveInverse` on an exact ``AdaptiveLaw``): the analytic
    laws of the paper, the fixed and the adaptive inverse. :meth:`plan` says None otherwise.
    """

    def __init__(self, sim: ArmBatch, book: EpisodeBook, trace: _Moments, bank: _Group | None,
                 inverse: _Group | None) -> None:  # fmt: skip
        self.sim, self.bank, self.inverse = sim, bank, inverse
        self.sim_args = sim.kernel_arguments()
        bank_policy = None if bank is None else bank.policy
        inverse_policy = None if inverse is None else inverse.policy
        assert bank_policy is None or isinstance(bank_policy, LawBank)
        assert inverse_policy is None or isinstance(inverse_policy, AdaptiveInverse)
        self.bank_args = _no_bank() if bank_policy is None else bank_policy.kernel_arguments()
        self.inverse_args = (_no_inverse() if inverse_policy is None
                             else inverse_policy.kernel_arguments())  # fmt: skip
        self.bank_rows = _rows(bank)
        self.inverse_rows = _rows(inverse)
        self.live = np.array([bank is not None, inverse is not None])
        self.acc_args = trace.arguments
        self.book_args = (book.steps, book.limit, book.active, book.terminated, book.truncated)

    @classmethod
    def plan(cls, sim: ArmBatch, book: EpisodeBook, runners: Sequence[_Group],
             trace: _Trace | _Moments) -> _CompiledLoop | None:  # fmt: skip
        """The compiled loop for this run, or None if it cannot take it (see the class)."""
        if not isinstance(trace, _Moments) or batch.PARALLEL_FROM is not None:
            return None
        banks = [g for g in runners if g.direct and type(g.policy) is LawBank]
        inverses = [g for g in runners if g.direct and type(g.policy) is AdaptiveInverse
                    and type(g.policy.base) is AdaptiveLaw]  # fmt: skip
        if len(banks) > 1 or len(inverses) > 1 or len(banks) + len(inverses) != len(runners):
            return None
        return cls(sim, book, trace, banks[0] if banks else None,
                   inverses[0] if inverses else None)  # fmt: skip

    def set_live(self, active: NDArray[np.bool_]) -> None:
        """Stop calling a controller whose arms have all ended (as the Python loop does)."""
        for j, group in enumerate((self.bank, self.inverse)):
            if group is not None:
                self.live[j] = bool(active[group.arms].any())

    def run(
        self, k: int, k_stop: int, arms: NDArray[np.int64], action: FloatArray
    ) -> tuple[int, int]:
        """Steps from ``k`` on; returns the next ``k`` and why it stopped (``LOOP_*``)."""
        k, sweep, why = _closed_loop(
            k, k_stop, PROGRESS_EVERY, arms, action, self.sim_args, self.sim.sweep,
            self.bank_args, self.bank_rows, bool(self.live[0]), self.inverse_args,
            self.inverse_rows, bool(self.live[1]), self.acc_args, self.book_args,
        )  # fmt: skip
        self.sim.sweep = int(sweep)
        return int(k), int(why)


def _rows(group: _Group | None) -> NDArray[np.int64]:
    if group is None:
        return np.zeros(2, dtype=np.int64)
    return np.array([group.arms.start, group.arms.stop], dtype=np.int64)


def _simulate(
    sim: ArmBatch,
    groups: Sequence[_Group],
    trace: _Trace | _Moments,
    parts: NDArray[np.int64],
    part_steps: Sequence[int],
    progress: Callable[[int], object] | None,
) -> tuple[EpisodeBook, FloatArray]:
    """Step every arm until its episode ends; returns the book and the divergence times.

    An arm whose episode ended is frozen: it is no longer stepped nor recorded, its controller
    sees zeros for it (its last state may be non-finite, which controllers refuse; the torque
    computed from them is not applied), and a controller whose arms all ended is not called.
    ``parts[i]`` is arm i's scenario entry, of ``part_steps`` control steps (progress counts
    each entry's steps, as if entries ran one after another).
    """
    n = sim.num_arms
    limit = trace.limit
    book = EpisodeBook(n, limit)
    book.start(np.arange(n))
    diverged_at = np.full(n, np.nan)
    action = np.zeros((n, 2))
    arms = np.arange(n, dtype=np.int64)
    obs = sim.obs
    trace.begin(sim)
    running = np.bincount(parts, minlength=len(part_steps))  # arms still running, per entry
    finished_steps, live_parts = 0, int((running > 0).sum())
    total = sum(steps for steps, count in zip(part_steps, running, strict=True) if count)
    reported = 0
    live = list(groups)
    loop = _CompiledLoop.plan(sim, book, groups, trace)
    k, k_max = 0, int(limit.max())
    while k < k_max and len(arms):
        if loop is None:
            for group in live:
                if group.outs:
                    _record_estimates(group, k)
                action[group.arms] = group.act(obs[group.arms])
            sim.step(action, arms=arms)
            trace.record(k, arms, book, sim)
            ended_now = book.advance_arms(arms, sim.diverged) > 0
            k += 1
        else:
            k, why = loop.run(k, k_max, arms, action)
            if why == LOOP_REFILL:
                sim.refill_noise(arms)
                continue
            ended_now = why == LOOP_ENDED
        if ended_now:
            terminated = arms[book.terminated[arms]]
            ended = arms[book.terminated[arms] | book.truncated[arms]]
            diverged_at[terminated] = sim.t[terminated]
            obs[ended] = 0.0
            arms = np.flatnonzero(book.active)
            for p, count in zip(*np.unique(parts[ended], return_counts=True), strict=True):
                running[p] -= count
                if running[p] == 0:
                    finished_steps += part_steps[p]
                    live_parts -= 1
            live = [g for g in live if book.active[g.arms].any()]
            for group in live:  # finished arms of a running controller: skip their work
                if isinstance(group.policy, Controller):
                    group.policy.set_active(book.active[group.arms])
            if loop is not None:
                loop.set_live(book.active)
        done = finished_steps + live_parts * k
        if progress is not None and (done - reported >= PROGRESS_EVERY or done == total):
            progress(done - reported)
            reported = done
    trace.finish(book)
    return book, diverged_at


def _results(
    jobs: Sequence[_Job], groups: Sequence[_Group], sim: ArmBatch, recorder: _Trace | _Moments,
    book: EpisodeBook, diverged_at: FloatArray,
) -> list[list[EpisodeResult]]:  # fmt: skip
    """The results of each controller (outer) and job (inner), from the recorder."""
    out = []
    for j, group in enumerate(groups):
        results = []
        described = group.describe()  # asdict is slow: once per controller, copied per episode
        for k, job in enumerate(jobs):
            i = j * len(jobs) + k
            episode = sim.episode(i)
            assert episode is not None
            hit = bool(np.isfinite(diverged_at[i]))
            at = float(diverged_at[i]) if hit else None
            steps = int(book.steps[i])
            if isinstance(recorder, _Trace):
                result = _traced_result(group, job, sim.dt, episode.truth, recorder, i, steps,
                                        hit, at, _plain_copy(described))  # fmt: skip
            else:
                metrics = metrics_from_moments(recorder.moments[i], steps, hit, at)
                result = EpisodeResult(
                    controller=group.name, scenario=job.scenario, seed=job.seed, dt=sim.dt,
                    t=_NO_ROWS, theta=_NO_ROWS_2, dtheta=_NO_ROWS_2, theta_d=_NO_ROWS_2,
                    torque=_NO_ROWS_2, applied_torque=_NO_ROWS_2, tip=_NO_ROWS_2,
                    reference_tip=_NO_ROWS_2, reward=_NO_ROWS, estimates={},
                    truth=episode.truth, metrics=metrics, controller_info=_plain_copy(described),
                    traced=False,
                )  # fmt: skip
            results.append(result)
        out.append(results)
    return out


_NO_ROWS = np.zeros(0)
_NO_ROWS_2 = np.zeros((0, 2))


def _plain_copy(value: Any) -> Any:
    """A copy of plain data (dicts, lists, tuples of immutable leaves) sharing no container."""
    if isinstance(value, dict):
        return {k: _plain_copy(v) for k, v in value.items()}
    if type(value) is list:
        return [_plain_copy(v) for v in value]
    if type(value) is tuple:
        return tuple(_plain_copy(v) for v in value)
    return value


def _traced_result(
    group: _Group, job: _Job, dt: float, truth: Truth, trace: _Trace, i: int, T: int,
    hit: bool, diverged_at: float | None, described: dict[str, Any],
) -> EpisodeResult:  # fmt: skip
    """Arm i's episode, its arrays views of the trace, its metrics computed from them."""
    rows = trace.rows(i, T)
    t, theta, theta_d = trace.t[rows], trace.theta[rows], trace.theta_d[rows]
    tip = tip_position(theta, truth.arm.lengths)
    reference_tip = tip_position(theta_d, truth.arm.lengths)
    metrics = episode_metrics(t, theta - theta_d, tip - reference_tip, trace.torque[rows],
                              diverged=hit, diverged_at=diverged_at)  # fmt: skip
    base = int(trace.offset[i] - trace.offset[group.arms.start])
    estimates = {name: values[base : base + T].reshape(T, *group.shapes[name])
                 for name, values in group.estimates.items()}  # fmt: skip
    return EpisodeResult(
        controller=group.name, scenario=job.scenario, seed=job.seed, dt=dt, t=t, theta=theta,
        dtheta=trace.dtheta[rows], theta_d=theta_d, torque=trace.torque[rows],
        applied_torque=trace.applied[rows], tip=tip, reference_tip=reference_tip,
        reward=trace.reward[rows], estimates=estimates, truth=truth, metrics=metrics,
        controller_info=described,
    )  # fmt: skip


def _run_jobs(
    controllers: Sequence[ControllerSpec],
    jobs: Sequence[_Job],
    part_steps: Sequence[int],
    progress: Callable[[int], object] | None,
    traces: bool = True,
) -> list[list[EpisodeResult]]:
    """Run every controller on every job in one :class:`ArmBatch` (the jobs share a ``time``).

    Arms are laid out controller-major, so each controller drives one contiguous slice; each
    arm has its own scenario, seed and length. Returns results per controller, then per job;
    without ``traces``, metrics only (no per-step rows are kept).
    """
    arms = list(jobs) * len(controllers)
    scenarios = [job.scenario for job in arms]
    sim = ArmBatch(len(scenarios), scenarios)
    sim.tips = not traces  # a trace's tips come from its recorded angles (in _results)
    # One episode under the next controller reuses its time-only terms (d(t), the reference);
    # the first controller's arms try the previous job (a scenario that fixes its draws).
    twins = np.arange(len(arms), dtype=np.int64) - len(jobs)
    twins[: len(jobs)] = np.arange(-1, len(jobs) - 1)
    sim.twins = twins
    sim.share_noise = True  # the twins' generators are seeded alike, so draw alike
    for i, job in enumerate(arms):
        sim.reset_arm(i, ArmBatch.seeded_rng(job.scenario, job.seed))
    limit = np.array([job.steps for job in jobs] * len(controllers), dtype=np.int64)
    recorder = (_Trace.empty(limit) if traces
                else _Moments(limit))  # fmt: skip
    groups = _build_groups(controllers, sim, len(jobs))
    runners = _runners(groups, recorder)
    parts = np.array([job.part for job in jobs] * len(controllers), dtype=np.int64)
    book, diverged_at = _simulate(sim, runners, recorder, parts, part_steps, progress)
    if isinstance(recorder, _Trace):
        _share_estimates(groups, runners, recorder)
    return _results(jobs, groups, sim, recorder, book, diverged_at)


def _steps(scenario: Scenario, seconds: float | None) -> int:
    if seconds is None:
        return scenario.max_episode_steps
    steps = round(validation.real_number("seconds", seconds, positive=True)
                  / scenario.time.control_period)  # fmt: skip
    if steps < 1:
        raise ValueError(f"seconds={seconds!r} is less than one control period")
    return steps


def run_batch(
    controllers: Sequence[ControllerSpec],
    scenario: str | Scenario,
    seeds: Sequence[int],
    *,
    control_period: float | None = None,
    seconds: float | None = None,
    progress: Callable[[int], object] | None = None,
    traces: bool = True,
) -> list[EpisodeResult]:
    """Run every controller on every seed of one scenario as one batch of arms.

    All ``len(controllers) * len(seeds)`` episodes step together through
    :class:`dzarm.envs.batch.ArmBatch` (the simulator of the env); each controller acts on its
    arms in one batched call per step. Results come in controller-major order. This is the
    per-scenario path; :func:`evaluate` runs many scenarios in one batch, with the same numbers.

    Args:
        controllers: Registered names, controller objects or SB3-style policies.
        scenario: Scenario name or object.
        seeds: Reset seeds, the same for every controller.
        control_period: Overrides the scenario's control period [s].
        seconds: Overrides the episode length [s].
        progress: Called with the number of control steps done since its last call.
        traces: Keep the per-step arrays and estimates; False keeps the metrics only (the
            same numbers, without the memory: for tables, scores and sweeps).
    """
    _check_distinct(controllers)
    sc = resolve_scenario(scenario, control_period)
    steps = _steps(sc, seconds)
    jobs = [_Job(sc, _seed(seed), steps, 0) for seed in seeds]
    if not jobs:
        return []
    return [r for per in _run_jobs(controllers, jobs, [steps], progress, traces) for r in per]


def _seed(seed: Any) -> int:
    value = validation.seed("seed", seed)
    if value is None:
        raise ValueError("the harness needs integer seeds >= 0, got None")
    return value


@dataclass
class Evaluation:
    """All episodes of one harness run, with summaries over seeds.

    Attributes:
        episodes: One result per (controller, scenario, seed), in run order.
        config: The run's settings (controllers, scenarios, seeds, control period).
    """

    episodes: list[EpisodeResult]
    config: dict[str, Any]

    def select(
        self, controller: str | None = None, scenario: str | None = None
    ) -> list[EpisodeResult]:
        """Episodes filtered by controller and/or scenario name."""
        return [
            e for e in self.episodes
            if (controller is None or e.controller == controller)
            and (scenario is None or e.scenario.name == scenario)
        ]  # fmt: skip

    def require_traces(self, what: str) -> None:
        """Raise a clear error if an episode kept no per-step arrays (``traces=False``)."""
        if any(not e.traced for e in self.episodes):
            raise ValueError(
                f"{what} needs the per-step arrays, but this evaluation kept the metrics only "
                "(evaluate(..., traces=False)); evaluate again with traces=True"
            )

    def only(self, controllers: Iterable[str]) -> Evaluation:
        """The episodes of ``controllers`` (names), with ``config["controllers"]`` to match."""
        keep = set(controllers)
        config = {**self.config}
        if "controllers" in config:
            config["controllers"] = [c for c in config["controllers"] if c in keep]
        return Evaluation([e for e in self.episodes if e.controller in keep], config)

    @property
    def controllers(self) -> list[str]:
        """Controller names in run order."""
        return list(dict.fromkeys(e.controller for e in self.episodes))

    @property
    def scenarios(self) -> list[str]:
        """Scenario names in run order."""
        return list(dict.fromkeys(e.scenario.name for e in self.episodes))

    def summary(self) -> list[dict[str, Any]]:
        """Mean and std over seeds per (controller, scenario), with the seeds listed."""
        rows = []
        for scenario in self.scenarios:
            for controller in self.controllers:
                eps = self.select(controller, scenario)
                if eps:
                    rows.append({
                        "controller": controller,
                        "scenario": scenario,
                        "seeds": [e.seed for e in eps],
                        **summarize([e.metrics for e in eps]),
                    })  # fmt: skip
        return rows


def total_steps(scenarios: Sequence[str | Scenario], control_period: float | None = None) -> int:
    """Control steps that :func:`evaluate` simulates for ``scenarios`` (for progress bars)."""
    return sum(resolve_scenario(s, control_period).max_episode_steps for s in scenarios)


MEMORY_BUDGET = 8 * 2**30  # bytes
"""Memory an evaluation may plan to hold: 8 GiB."""
ARM_BYTES = 16_000
"""Memory per arm of a batch: 13,086 B allocated per arm on randomized (BENCHMARKS.md), and
the controller's state."""
TRACE_BYTES = 170
"""Memory per traced arm-step: the per-step rows and estimates (``evaluate(traces=True)``)."""


def check_memory(
    num_controllers: int,
    scenarios: Sequence[str | Scenario],
    num_seeds: int,
    control_period: float | None = None,
    traces: bool = True,
) -> None:
    """Refuse an evaluation whose arms (and traces) would not fit in :data:`MEMORY_BUDGET`.

    Raises:
        ValueError: One line with the estimate, the budget and what to cut.
    """
    episodes = num_controllers * len(scenarios) * num_seeds
    arm_steps = num_controllers * num_seeds * total_steps(scenarios, control_period)
    need = episodes * ARM_BYTES + (arm_steps * TRACE_BYTES if traces else 0)
    if need > MEMORY_BUDGET:
        cut = "fewer seeds, or no traces (no figures, no recording)" if traces else "fewer seeds"
        raise ValueError(
            f"{episodes} episodes ({arm_steps:,} arm-steps{', traced' if traces else ''}) need "
            f"about {need / 2**30:.1f} GiB, above the {MEMORY_BUDGET // 2**30} GiB an "
            f"evaluation may take; run {cut}"
        )


def evaluate(
    controllers: Sequence[ControllerSpec],
    scenarios: Sequence[str | Scenario],
    seeds: Iterable[int],
    *,
    control_period: float | None = None,
    progress: Callable[[int], object] | None = None,
    traces: bool = True,
) -> Evaluation:
    """Run every controller on every scenario and seed, in as few batches as possible.

    Every (scenario, controller, seed) episode steps in one :class:`dzarm.envs.batch.ArmBatch`,
    arms of different scenarios and lengths side by side; scenarios whose control period or
    substeps differ (no ``control_period`` override) run in one batch per timing. Each
    controller is built (names) or used (objects) once per batch and reset for all its arms.
    The numbers are bit for bit those of :func:`run_batch` per scenario: every arm has its own
    generator and its own adaptive state. Episodes come scenario-major, then controller, then
    seed.

    Args:
        controllers: Registered names, controller objects or SB3-style policies.
        scenarios: Scenario names or objects.
        seeds: Reset seeds.
        control_period: Overrides every scenario's control period [s].
        progress: Called with the number of control steps just simulated (e.g.
            ``tqdm(total=total_steps(scenarios)).update``); the calls sum to that total.
        traces: Keep every episode's per-step arrays and estimates (figures and recordings
            need them). False keeps the metrics only: the same metrics, bit for bit, without
            writing the rows (about 170 bytes per arm-step, 1 GB for the test suite).
    """
    seeds = [_seed(s) for s in seeds]
    _check_distinct(controllers)
    resolved = [resolve_scenario(s, control_period) for s in scenarios]
    part_steps = [sc.max_episode_steps for sc in resolved]
    by_part: dict[int, list[list[EpisodeResult]]] = {}  # part -> per controller, per seed
    timings = list(dict.fromkeys(sc.time for sc in resolved))
    for time in timings:
        parts = [p for p, sc in enumerate(resolved) if sc.time == time]
        jobs = [_Job(resolved[p], seed, part_steps[p], p) for p in parts for seed in seeds]
        if not jobs or not controllers:
            continue
        steps = [part_steps[p] if p in parts else 0 for p in range(len(resolved))]
        per_controller = _run_jobs(controllers, jobs, steps, progress, traces)
        for n, p in enumerate(parts):
            chunk = slice(n * len(seeds), (n + 1) * len(seeds))
            by_part[p] = [results[chunk] for results in per_controller]
    episodes = [r for p in sorted(by_part) for per in by_part[p] for r in per]
    periods = {sc.name: sc.time.control_period for sc in resolved}
    used = set(periods.values())
    config = {
        "controllers": [controller_name(c) for c in controllers],
        "scenarios": [get_scenario(s).name for s in scenarios],
        "seeds": seeds,
        # The period actually used [s]: one number, or one per scenario where they differ.
        "control_period": used.pop() if len(used) == 1 else periods,
    }
    return Evaluation(episodes=episodes, config=config)
