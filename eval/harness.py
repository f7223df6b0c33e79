"""The evaluation harness: run controllers on scenarios x seeds and return plain arrays.

Every controller goes through the same path: an object with an SB3-style
``predict(obs, state, episode_start, deterministic)``. Registered names, and a user's
``MODULE:FACTORY`` (:mod:`dzarm.controllers.import_path`), are built with
:func:`dzarm.controllers.make_controller` at the env's control period. The harness is the one place
where the env's truth and the controller meet, and only here: for the metrics (true errors),
and for the controllers that declare themselves ``privileged`` (the ``oracle`` anchor), which
are told their arms' true plants after reset (``Controller.set_truths``).
Sinks (tables, JSON, figures, recordings) consume :class:`EpisodeResult`; they never re-run
the simulation.

A run steps one :class:`~dzarm.envs.batch.ArmBatch` through the closed loop of every front end
(:func:`dzarm.envs.loop.closed_loop`): the controllers are its actor (:mod:`dzarm.eval.groups`),
a recorder keeps each step (:mod:`dzarm.eval.recorders`), and the paper's laws run it in
compiled stretches over the same loop body (:mod:`dzarm.eval.compiled_loop`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.envs import Scenario, Truth, get_scenario, validation
from dzarm.envs.arm_env import resolve_scenario
from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import ArmBatch
from dzarm.envs.dynamics import tip_position
from dzarm.envs.episodes import EpisodeBook
from dzarm.envs.loop import LOOP_CHUNK, LOOP_ENDED, LOOP_REFILL, closed_loop
from dzarm.eval.compiled_loop import PROGRESS_EVERY, _closed_loop, _CompiledLoop
from dzarm.eval.groups import (
    ControllerSpec,
    Group,
    Policy,
    Runners,
    _build_groups,
    _check_distinct,
    _runners,
    _share_estimates,
    controller_name,
)
from dzarm.eval.metrics import episode_metrics, metrics_from_moments
from dzarm.eval.recorders import Moments, Recorder, Trace
from dzarm.eval.results import EpisodeResult, Evaluation

__all__ = [
    "LOOP_CHUNK",
    "LOOP_ENDED",
    "LOOP_REFILL",
    "PROGRESS_EVERY",
    "ControllerSpec",
    "EpisodeResult",
    "Evaluation",
    "Policy",
    "_CompiledLoop",
    "_closed_loop",
    "check_memory",
    "controller_name",
    "evaluate",
    "run_batch",
    "run_episode",
    "total_steps",
]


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
    return run_batch(
        [controller], scenario, [seed], control_period=control_period, seconds=seconds
    )[0]


@dataclass(frozen=True)
class _Job:
    """One episode of a run: a scenario (timing overrides applied), a seed and its length."""

    scenario: Scenario
    seed: int
    steps: int
    part: int
    """Which of the run's scenario entries it belongs to (for the progress count)."""


def _simulate(
    sim: ArmBatch,
    groups: Sequence[Group],
    trace: Recorder,
    parts: NDArray[np.int64],
    part_steps: Sequence[int],
    progress: Callable[[int], object] | None,
) -> tuple[EpisodeBook, FloatArray]:
    """Step every arm until its episode ends; returns the book and the divergence times.

    The closed loop (:func:`dzarm.envs.loop.closed_loop`) under the groups' :class:`Runners`,
    or in compiled chunks (:class:`_CompiledLoop`) where it can. An arm whose episode ended is
    frozen: it is no longer stepped nor recorded, its controller sees zeros for it, and a
    controller whose arms all ended is not called. ``parts[i]`` is arm i's scenario entry, of
    ``part_steps`` control steps (progress counts each entry's steps, as if entries ran one
    after another).
    """
    n = sim.num_arms
    limit = trace.limit
    book = EpisodeBook(n, limit)
    book.start(np.arange(n))
    diverged_at = np.full(n, np.nan)
    trace.begin(sim)
    running = np.bincount(parts, minlength=len(part_steps))  # arms still running, per entry
    count = _Progress(part_steps, running, progress)
    actor = Runners(groups, n)
    loop = _CompiledLoop.plan(sim, groups, trace)

    def record(k: int, arms: NDArray[np.int64]) -> None:
        trace.record(k, arms, book, sim)

    def on_end(k: int, ended: NDArray[np.int64]) -> None:
        terminated = ended[book.terminated[ended]]
        diverged_at[terminated] = sim.t[terminated]
        sim.obs[ended] = 0.0  # what the compiled controllers read of ended arms
        count.ended(parts[ended])
        actor.finished(book.active)
        if loop is not None:
            loop.set_live(book.active)

    closed_loop(
        sim,
        book,
        actor,
        int(limit.max()),
        record=record,
        on_end=on_end,
        progress=count.update,
        chunk=None if loop is None else loop.run,
    )
    trace.finish(book)
    return book, diverged_at


class _Progress:
    """Reports the steps done, each scenario entry's as if the entries ran one after another."""

    def __init__(
        self,
        part_steps: Sequence[int],
        running: NDArray[np.int64],
        progress: Callable[[int], object] | None,
    ) -> None:
        self.part_steps, self.running, self.progress = part_steps, running, progress
        self.finished_steps, self.live_parts = 0, int((running > 0).sum())
        self.total = sum(s for s, c in zip(part_steps, running, strict=True) if c)
        self.reported = 0

    def ended(self, parts: NDArray[np.int64]) -> None:
        """Count the arms of entries ``parts`` as ended."""
        for p, count in zip(*np.unique(parts, return_counts=True), strict=True):
            self.running[p] -= count
            if self.running[p] == 0:
                self.finished_steps += self.part_steps[p]
                self.live_parts -= 1

    def update(self, k: int) -> None:
        """After step k - 1: report every :data:`PROGRESS_EVERY` steps, and at the end."""
        done = self.finished_steps + self.live_parts * k
        if self.progress is not None and (
            done - self.reported >= PROGRESS_EVERY or done == self.total
        ):
            self.progress(done - self.reported)
            self.reported = done


def _results(
    jobs: Sequence[_Job],
    groups: Sequence[Group],
    sim: ArmBatch,
    recorder: Recorder,
    book: EpisodeBook,
    diverged_at: FloatArray,
) -> list[list[EpisodeResult]]:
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
            if isinstance(recorder, Trace):
                result = _traced_result(
                    group,
                    job,
                    sim.control_period,
                    episode.truth,
                    recorder,
                    i,
                    steps,
                    hit,
                    at,
                    _plain_copy(described),
                )
            else:
                metrics = metrics_from_moments(recorder.moments[i], steps, hit, at)
                result = EpisodeResult(
                    controller=group.name,
                    scenario=job.scenario,
                    seed=job.seed,
                    control_period=sim.control_period,
                    t=_NO_ROWS,
                    theta=_NO_ROWS_2,
                    dtheta=_NO_ROWS_2,
                    theta_d=_NO_ROWS_2,
                    torque=_NO_ROWS_2,
                    applied_torque=_NO_ROWS_2,
                    tip=_NO_ROWS_2,
                    reference_tip=_NO_ROWS_2,
                    reward=_NO_ROWS,
                    estimates={},
                    truth=episode.truth,
                    metrics=metrics,
                    controller_info=_plain_copy(described),
                    traced=False,
                )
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
    group: Group,
    job: _Job,
    dt: float,
    truth: Truth,
    trace: Trace,
    i: int,
    T: int,
    hit: bool,
    diverged_at: float | None,
    described: dict[str, Any],
) -> EpisodeResult:
    """Arm i's episode, its arrays views of the trace, its metrics computed from them."""
    rows = trace.rows(i, T)
    t, theta, theta_d = trace.t[rows], trace.theta[rows], trace.theta_d[rows]
    tip = tip_position(theta, truth.arm.lengths)
    reference_tip = tip_position(theta_d, truth.arm.lengths)
    metrics = episode_metrics(
        t,
        theta - theta_d,
        tip - reference_tip,
        trace.torque[rows],
        diverged=hit,
        diverged_at=diverged_at,
    )
    base = int(trace.offset[i] - trace.offset[group.arms.start])
    estimates = {
        name: values[base : base + T].reshape(T, *group.shapes[name])
        for name, values in group.estimates.items()
    }
    return EpisodeResult(
        controller=group.name,
        scenario=job.scenario,
        seed=job.seed,
        control_period=dt,
        t=t,
        theta=theta,
        dtheta=trace.dtheta[rows],
        theta_d=theta_d,
        torque=trace.torque[rows],
        applied_torque=trace.applied[rows],
        tip=tip,
        reference_tip=reference_tip,
        reward=trace.reward[rows],
        estimates=estimates,
        truth=truth,
        metrics=metrics,
        controller_info=described,
    )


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
    recorder = Trace.empty(limit) if traces else Moments(limit)
    groups = _build_groups(controllers, sim, len(jobs))
    runners = _runners(groups, recorder)
    parts = np.array([job.part for job in jobs] * len(controllers), dtype=np.int64)
    book, diverged_at = _simulate(sim, runners, recorder, parts, part_steps, progress)
    if isinstance(recorder, Trace):
        _share_estimates(groups, runners, recorder)
    return _results(jobs, groups, sim, recorder, book, diverged_at)


def _steps(scenario: Scenario, seconds: float | None) -> int:
    if seconds is None:
        return scenario.max_episode_steps
    steps = round(
        validation.real_number("seconds", seconds, positive=True) / scenario.time.control_period
    )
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
        controllers: Registered names or ``MODULE:FACTORY`` specs, controller objects, or
            SB3-style policies.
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


def total_steps(scenarios: Sequence[str | Scenario], control_period: float | None = None) -> int:
    """Control steps that :func:`evaluate` simulates for ``scenarios`` (for progress bars)."""
    return sum(resolve_scenario(s, control_period).max_episode_steps for s in scenarios)


MEMORY_BUDGET = 8 * 2**30  # bytes
"""Memory an evaluation may plan to hold: 8 GiB."""
ARM_BYTES = 16_000
"""Memory per arm of a batch: 13,086 B allocated per arm on randomized (docs/speed.md), and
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
        controllers: Registered names or ``MODULE:FACTORY`` specs, controller objects, or
            SB3-style policies.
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
