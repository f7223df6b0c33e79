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
from envs import DeadZoneArmEnv, Scenario, Truth, get_scenario
from envs.dynamics import tip_position
from eval.metrics import EpisodeMetrics, episode_metrics, summarize

FloatArray = NDArray[np.float64]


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
        seed: Reset seed.
        control_period: Overrides the scenario's control period [s].
        seconds: Overrides the episode length [s].
    """
    env = DeadZoneArmEnv(get_scenario(scenario), control_period=control_period)
    dt = env.dt
    policy = _build(controller, dt)
    steps = env.scenario.max_episode_steps if seconds is None else round(seconds / dt)

    obs, info = env.reset(seed=seed)
    t = np.zeros(steps)
    state = np.zeros((steps, 4))
    theta_d = np.zeros((steps, 2))
    torque = np.zeros((steps, 2))
    applied = np.zeros((steps, 2))
    reward = np.zeros(steps)
    estimates: dict[str, list[FloatArray]] = {}
    get_estimates: Callable[[], dict[str, FloatArray]] | None = getattr(policy, "estimates", None)
    # A Controller is reset here so that estimates[k] is what computes torque[k]; other
    # policies learn of the new episode through episode_start, as in SB3.
    episode_start = np.ones(1, dtype=bool)
    if isinstance(policy, Controller):
        policy.reset(1)
        episode_start[0] = False
    diverged_at: float | None = None
    n = steps
    for k in range(steps):
        t[k] = info["time"]
        state[k] = env.state
        theta_d[k] = obs[4:6]
        if get_estimates is not None:
            for name, value in get_estimates().items():
                estimates.setdefault(name, []).append(np.asarray(value).reshape(-1))
        action, _ = policy.predict(obs, None, episode_start, True)
        episode_start[0] = False
        obs, r, terminated, _, info = env.step(np.asarray(action, dtype=np.float64).reshape(2))
        torque[k] = info["commanded_torque"]
        applied[k] = info["applied_torque"]
        reward[k] = r
        if terminated:
            diverged_at = info["time"]
            n = k + 1
            break

    truth = env.truth
    theta, dtheta = state[:n, :2], state[:n, 2:]
    tip = tip_position(theta, truth.arm.lengths)
    reference_tip = tip_position(theta_d[:n], truth.arm.lengths)
    metrics = episode_metrics(
        t[:n], theta - theta_d[:n], tip - reference_tip, torque[:n],
        diverged=diverged_at is not None, diverged_at=diverged_at,
    )  # fmt: skip
    describe = getattr(policy, "describe", None)
    return EpisodeResult(
        controller=controller_name(controller),
        scenario=env.scenario.name,
        seed=seed,
        dt=dt,
        t=t[:n],
        theta=theta,
        dtheta=dtheta,
        theta_d=theta_d[:n],
        torque=torque[:n],
        applied_torque=applied[:n],
        tip=tip,
        reference_tip=reference_tip,
        reward=reward[:n],
        estimates={k: np.array(v) for k, v in estimates.items()},
        truth=truth,
        metrics=metrics,
        controller_info=describe() if callable(describe) else {},
    )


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


def evaluate(
    controllers: Sequence[ControllerSpec],
    scenarios: Sequence[str | Scenario],
    seeds: Iterable[int],
    *,
    control_period: float | None = None,
    progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
) -> Evaluation:
    """Run every controller on every scenario and seed.

    Args:
        controllers: Registered names, controller objects or SB3-style policies.
        scenarios: Scenario names or objects.
        seeds: Reset seeds.
        control_period: Overrides every scenario's control period [s].
        progress: Optional wrapper over the job list, e.g. ``tqdm``.
    """
    seeds = list(seeds)
    jobs = [(c, s, seed) for s in scenarios for c in controllers for seed in seeds]
    iterator: Iterable[Any] = progress(jobs) if progress is not None else jobs
    episodes = [run_episode(c, s, seed, control_period=control_period) for c, s, seed in iterator]
    config = {
        "controllers": [controller_name(c) for c in controllers],
        "scenarios": [get_scenario(s).name for s in scenarios],
        "seeds": seeds,
        "control_period": control_period,
    }
    return Evaluation(episodes=episodes, config=config)
