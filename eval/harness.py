"""The evaluation harness: run controllers on scenarios x seeds and return plain arrays.

Every controller goes through the same path: an object with an SB3-style
``predict(obs, state, episode_start, deterministic)``. Registered names are built with
:func:`controllers.make_controller` at the env's control period. The harness is the one place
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

from controllers import Controller, make_controller
from envs import Scenario, Truth, get_scenario
from envs.arm_env import resolve_scenario
from envs.batch import ArmBatch
from envs.dynamics import tip_position
from eval.metrics import EpisodeMetrics, episode_metrics, summarize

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
        scenario: Scenario name.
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
        metrics: SPEC section 6 metrics.
        controller_info: The controller's ``describe()`` output, if it has one.
    """

    controller: str
    scenario: str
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
        controller: A registered name, a :class:`controllers.Controller` or any SB3-style policy.
        scenario: Scenario name or object.
        seed: Reset seed (the same episode as ``DeadZoneArmEnv.reset(seed=seed)``).
        control_period: Overrides the scenario's control period [s].
        seconds: Overrides the episode length [s].
    """
    return run_batch([controller], scenario, [seed], control_period=control_period,
                     seconds=seconds)[0]  # fmt: skip


def _make_policy(spec: ControllerSpec, dt: float, num_arms: int) -> Policy:
    policy = _build(spec, dt)
    if isinstance(policy, Controller):
        policy.reset(num_arms)
    return policy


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
    :class:`envs.batch.ArmBatch` (the simulator of the env); each controller acts on its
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
    dt = sc.time.control_period
    steps = sc.max_episode_steps if seconds is None else round(seconds / dt)
    n_seeds = len(seeds)
    n = len(controllers) * n_seeds
    sim = ArmBatch(n, sc)
    for i in range(n):
        sim.reset_arm(i, ArmBatch.seeded_rng(sc, seeds[i % n_seeds]))
    # A Controller is reset before the loop so that estimates[k] is what computes torque[k];
    # other policies learn of the new episode through episode_start, as in SB3.
    policies = [_make_policy(c, dt, n_seeds) for c in controllers]
    slices = [slice(j * n_seeds, (j + 1) * n_seeds) for j in range(len(controllers))]
    starts = [np.full(n_seeds, not isinstance(p, Controller)) for p in policies]
    getters: list[Callable[[], dict[str, FloatArray]] | None] = [
        getattr(p, "estimates", None) for p in policies
    ]

    t = np.zeros(steps)
    state = np.zeros((steps, n, 4))
    theta_d = np.zeros((steps, n, 2))
    torque = np.zeros((steps, n, 2))
    applied = np.zeros((steps, n, 2))
    reward = np.zeros((steps, n))
    estimates: list[dict[str, list[FloatArray]]] = [{} for _ in policies]
    action = np.zeros((n, 2))
    alive = np.ones(n, dtype=bool)
    length = np.full(n, steps)
    diverged_at = np.full(n, np.nan)
    for k in range(steps):
        t[k] = sim.t[0]
        state[k] = sim.state
        theta_d[k] = sim.obs[:, 4:6]
        for j, (policy, sl) in enumerate(zip(policies, slices, strict=True)):
            getter = getters[j]
            if getter is not None:
                for name, value in getter().items():
                    estimates[j].setdefault(name, []).append(np.array(value, dtype=np.float64))
            out, _ = policy.predict(sim.obs[sl], None, starts[j], True)
            action[sl] = np.asarray(out, dtype=np.float64).reshape(n_seeds, 2)
            starts[j][:] = False
        action[~alive] = 0.0  # a diverged arm is left alone (its arrays stop at divergence)
        sim.step(action)
        torque[k], applied[k], reward[k] = sim.commanded, sim.applied, sim.reward
        newly = sim.diverged & alive
        if newly.any():
            diverged_at[newly] = sim.t[newly]
            length[newly] = k + 1
            alive &= ~newly
        if progress is not None and ((k + 1) % PROGRESS_EVERY == 0 or k + 1 == steps):
            progress((k + 1) - (k // PROGRESS_EVERY) * PROGRESS_EVERY)
        if not alive.any():
            if progress is not None and k + 1 < steps:
                progress(steps - ((k + 1) // PROGRESS_EVERY) * PROGRESS_EVERY)
            break

    results = []
    for i in range(n):
        j, m = divmod(i, n_seeds)
        episode = sim.episodes[i]
        assert episode is not None
        truth, T = episode.truth, int(length[i])
        theta = state[:T, i, :2]
        tip = tip_position(theta, truth.arm.lengths)
        reference_tip = tip_position(theta_d[:T, i], truth.arm.lengths)
        hit = bool(np.isfinite(diverged_at[i]))
        metrics = episode_metrics(
            t[:T], theta - theta_d[:T, i], tip - reference_tip, torque[:T, i],
            diverged=hit, diverged_at=float(diverged_at[i]) if hit else None,
        )  # fmt: skip
        describe = getattr(policies[j], "describe", None)
        results.append(
            EpisodeResult(
                controller=controller_name(controllers[j]),
                scenario=sc.name,
                seed=int(seeds[m]),
                dt=dt,
                t=t[:T].copy(),
                theta=theta.copy(),
                dtheta=state[:T, i, 2:].copy(),
                theta_d=theta_d[:T, i].copy(),
                torque=torque[:T, i].copy(),
                applied_torque=applied[:T, i].copy(),
                tip=tip,
                reference_tip=reference_tip,
                reward=reward[:T, i].copy(),
                estimates={
                    name: np.array([v[m] for v in values[:T]])
                    for name, values in estimates[j].items()
                },
                truth=truth,
                metrics=metrics,
                controller_info=describe() if callable(describe) else {},
            )
        )
    return results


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
            and (scenario is None or e.scenario == scenario)
        ]  # fmt: skip

    @property
    def controllers(self) -> list[str]:
        """Controller names in run order."""
        return list(dict.fromkeys(e.controller for e in self.episodes))

    @property
    def scenarios(self) -> list[str]:
        """Scenario names in run order."""
        return list(dict.fromkeys(e.scenario for e in self.episodes))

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
    config = {
        "controllers": [controller_name(c) for c in controllers],
        "scenarios": [get_scenario(s).name for s in scenarios],
        "seeds": seeds,
        "control_period": control_period,
    }
    return Evaluation(episodes=episodes, config=config)
