"""The evaluation harness: run controllers on scenarios x seeds and return plain arrays.

Every controller goes through the same path: an object with an SB3-style
``predict(obs, state, episode_start, deterministic)``. Registered names are built with
:func:`dzarm.controllers.make_controller` at the env's control period. The harness is the one place
where the env's truth and the controller meet, and only here, for the metrics (true errors).
Sinks (tables, JSON, figures, recordings) consume :class:`EpisodeResult`; they never re-run
the simulation.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from dzarm.controllers import Controller, make_controller
from dzarm.envs import Scenario, Truth, get_scenario, validation
from dzarm.envs.arm_env import resolve_scenario
from dzarm.envs.batch import ArmBatch
from dzarm.envs.dynamics import tip_position
from dzarm.envs.episodes import EpisodeBook
from dzarm.envs.observation import split
from dzarm.eval.metrics import EpisodeMetrics, episode_metrics, summarize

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
    held over [t_k, t_k + dt].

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


@dataclass
class _Group:
    """One controller of a batch: its policy and the arms (one per seed) it drives."""

    name: str
    policy: Policy
    arms: slice
    starts: NDArray[np.bool_]
    """``episode_start`` for SB3-style policies: True until their first step."""

    def estimates(self) -> dict[str, FloatArray]:
        getter = getattr(self.policy, "estimates", None)
        return getter() if callable(getter) else {}

    def describe(self) -> dict[str, Any]:
        describe = getattr(self.policy, "describe", None)
        return describe() if callable(describe) else {}


def _groups(controllers: Sequence[ControllerSpec], sim: ArmBatch, n_seeds: int) -> list[_Group]:
    """Build and reset every controller for its slice of ``n_seeds`` arms of ``sim``."""
    groups = []
    for j, spec in enumerate(controllers):
        policy = _build(spec, sim.dt)
        arms = slice(j * n_seeds, (j + 1) * n_seeds)
        # A Controller is reset before the loop so that estimates[k] is what computes torque[k];
        # other policies learn of the new episode through episode_start, as in SB3.
        if isinstance(policy, Controller):
            policy.reset(n_seeds)
            policy.set_references(sim.plant.reference[arms])
        starts = np.full(n_seeds, not isinstance(policy, Controller))
        groups.append(_Group(controller_name(spec), policy, arms, starts))
    return groups


@dataclass
class _Trace:
    """Per-step arrays of a batch run, (steps, N, ...); sample k is before control step k."""

    t: FloatArray
    state: FloatArray
    theta_d: FloatArray
    torque: FloatArray
    applied: FloatArray
    reward: FloatArray
    estimates: list[dict[str, list[FloatArray]]]

    @classmethod
    def empty(cls, steps: int, n: int, groups: int) -> _Trace:
        return cls(t=np.zeros((steps, n)), state=np.zeros((steps, n, 4)),
                   theta_d=np.zeros((steps, n, 2)), torque=np.zeros((steps, n, 2)),
                   applied=np.zeros((steps, n, 2)), reward=np.zeros((steps, n)),
                   estimates=[{} for _ in range(groups)])  # fmt: skip

    def before(self, k: int, sim: ArmBatch, groups: Sequence[_Group]) -> None:
        """Record the state that control step k starts from, and the estimates it uses."""
        self.t[k], self.state[k] = sim.t, sim.state
        self.theta_d[k] = split(sim.obs).theta_d
        for j, group in enumerate(groups):
            for name, value in group.estimates().items():
                self.estimates[j].setdefault(name, []).append(np.array(value, dtype=np.float64))

    def after(self, k: int, sim: ArmBatch) -> None:
        """Record what control step k commanded, applied and earned."""
        self.torque[k], self.applied[k], self.reward[k] = sim.commanded, sim.applied, sim.reward


def _act(groups: Sequence[_Group], obs: FloatArray, action: FloatArray) -> None:
    """Fill ``action`` (N, 2) with every controller's torques for its arms' observations."""
    for group in groups:
        out, _ = group.policy.predict(obs[group.arms], None, group.starts, True)
        action[group.arms] = np.asarray(out, dtype=np.float64).reshape(-1, 2)
        group.starts[:] = False


def _simulate(
    sim: ArmBatch,
    groups: Sequence[_Group],
    steps: int,
    progress: Callable[[int], object] | None,
) -> tuple[_Trace, EpisodeBook, FloatArray]:
    """Step every arm until its episode ends; returns the trace, the book and divergence times.

    An arm whose episode ended is frozen (its arrays stop at its last step).
    """
    n = sim.num_arms
    trace = _Trace.empty(steps, n, len(groups))
    book = EpisodeBook(n, steps)
    book.start(np.arange(n))
    diverged_at = np.full(n, np.nan)
    action = np.zeros((n, 2))
    reported = 0
    for k in range(steps):
        trace.before(k, sim, groups)
        # An arm that ended is frozen and its last state may be non-finite, which the
        # controllers refuse: they get zeros for it (its torque is not applied).
        active = book.active
        _act(groups, sim.obs if active.all() else np.where(active[:, None], sim.obs, 0.0), action)
        sim.step(action, book.active.copy())
        trace.after(k, sim)
        terminated, _ = book.advance(sim.diverged)
        diverged_at[terminated] = sim.t[terminated]
        done = k + 1 if book.active.any() else steps
        if progress is not None and (done - reported >= PROGRESS_EVERY or done == steps):
            progress(done - reported)
            reported = done
        if not book.active.any():
            break
    return trace, book, diverged_at


def _results(
    trace: _Trace, groups: Sequence[_Group], seeds: Sequence[int], sim: ArmBatch,
    book: EpisodeBook, diverged_at: FloatArray,
) -> list[EpisodeResult]:  # fmt: skip
    """One result per (controller, seed) from the trace, in controller-major order."""
    results = []
    for j, group in enumerate(groups):
        for k, seed in enumerate(seeds):
            i = j * len(seeds) + k
            episode = sim.episodes[i]
            assert episode is not None
            T, truth = int(book.steps[i]), episode.truth
            t, theta, theta_d = trace.t[:T, i], trace.state[:T, i, :2], trace.theta_d[:T, i]
            tip = tip_position(theta, truth.arm.lengths)
            reference_tip = tip_position(theta_d, truth.arm.lengths)
            hit = bool(np.isfinite(diverged_at[i]))
            metrics = episode_metrics(
                t, theta - theta_d, tip - reference_tip, trace.torque[:T, i],
                diverged=hit, diverged_at=float(diverged_at[i]) if hit else None,
            )  # fmt: skip
            estimates = {name: np.array([v[k] for v in values[:T]])
                         for name, values in trace.estimates[j].items()}  # fmt: skip
            results.append(EpisodeResult(
                controller=group.name, scenario=sim.scenario, seed=int(seed), dt=sim.dt,
                t=t.copy(), theta=theta.copy(), dtheta=trace.state[:T, i, 2:].copy(),
                theta_d=theta_d.copy(), torque=trace.torque[:T, i].copy(),
                applied_torque=trace.applied[:T, i].copy(), tip=tip,
                reference_tip=reference_tip, reward=trace.reward[:T, i].copy(),
                estimates=estimates, truth=truth, metrics=metrics,
                controller_info=group.describe(),
            ))  # fmt: skip
    return results


def run_batch(
    controllers: Sequence[ControllerSpec],
    scenario: str | Scenario,
    seeds: Sequence[int],
    *,
    control_period: float | None = None,
    seconds: float | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[EpisodeResult]:
    """Run every controller on every seed of one scenario as one batch of arms.

    All ``len(controllers) * len(seeds)`` episodes step together through
    :class:`dzarm.envs.batch.ArmBatch` (the simulator of the env); each controller acts on its
    slice of seeds in one batched call per step. Results come in controller-major order.

    Args:
        controllers: Registered names, controller objects or SB3-style policies.
        scenario: Scenario name or object.
        seeds: Reset seeds, the same for every controller.
        control_period: Overrides the scenario's control period [s].
        seconds: Overrides the episode length [s].
        progress: Called with the number of control steps done since its last call.
    """
    sc = resolve_scenario(scenario, control_period)
    if seconds is None:
        steps = sc.max_episode_steps
    else:
        steps = round(
            validation.real_number("seconds", seconds, positive=True) / sc.time.control_period
        )
        if steps < 1:
            raise ValueError(f"seconds={seconds!r} is less than one control period")
    n_seeds = len(seeds)
    sim = ArmBatch(len(controllers) * n_seeds, sc)
    for i in range(sim.num_arms):
        sim.reset_arm(i, ArmBatch.seeded_rng(sc, seeds[i % n_seeds]))
    groups = _groups(controllers, sim, n_seeds)
    trace, book, diverged_at = _simulate(sim, groups, steps, progress)
    return _results(trace, groups, seeds, sim, book, diverged_at)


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


def evaluate(
    controllers: Sequence[ControllerSpec],
    scenarios: Sequence[str | Scenario],
    seeds: Iterable[int],
    *,
    control_period: float | None = None,
    progress: Callable[[int], object] | None = None,
) -> Evaluation:
    """Run every controller on every scenario and seed, one batch per scenario.

    Args:
        controllers: Registered names, controller objects or SB3-style policies.
        scenarios: Scenario names or objects.
        seeds: Reset seeds.
        control_period: Overrides every scenario's control period [s].
        progress: Called with the number of control steps just simulated (e.g.
            ``tqdm(total=total_steps(scenarios)).update``); all seeds and controllers of a
            scenario advance together.
    """
    seeds = list(seeds)
    episodes: list[EpisodeResult] = []
    for scenario in scenarios:
        episodes += run_batch(
            controllers, scenario, seeds, control_period=control_period, progress=progress
        )
    periods = {sc.name: sc.time.control_period
               for sc in (resolve_scenario(s, control_period) for s in scenarios)}  # fmt: skip
    used = set(periods.values())
    config = {
        "controllers": [controller_name(c) for c in controllers],
        "scenarios": [get_scenario(s).name for s in scenarios],
        "seeds": seeds,
        # The period actually used [s]: one number, or one per scenario where they differ.
        "control_period": used.pop() if len(used) == 1 else periods,
    }
    return Evaluation(episodes=episodes, config=config)
