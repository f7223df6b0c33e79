"""Residual RL on top of an analytic controller (SPEC.md section 5).

The torque is ``tau = clip(tau_base + alpha * a, -tau_max, tau_max)`` with ``a`` in [-1, 1]^2:
the base controller runs at every control step, the agent's residual ``a`` is held for
``hold`` control steps (10 ms by default). A zero residual is exactly the base controller.

:class:`ResidualComposer` holds that logic once, batched over arms. Three views use it:

- :class:`ResidualEnv`, a ``gymnasium.Wrapper`` of :class:`envs.DeadZoneArmEnv` (the agent's
  env; ``gym.make("ResidualDeadZoneArm-v0", base="hinf-proj", scenario="randomized")``);
- :class:`ResidualVectorEnv`, the same over the native vector env, for fast training;
- :class:`ResidualController`, a trained policy plus its base as a
  :class:`controllers.Controller`, for the evaluation harness.

Agent observation (14, float64, fixed scales, clipped to [-10, 10]): ``e / 1 mrad``,
``de / 10 mrad/s``, ``theta_d / A``, ``dtheta_d / (A w)``, ``ddtheta_d / (A w^2)``, the nominal
feed-forward torque ``M0 ddtheta_d + C0 dtheta_d`` divided by (5, 1) N m (its sign says which
side of the dead-zone the arm needs), and the base controller's ``beta_a`` (zeros if it has
none). The agent's reward is the env reward summed over the hold, per second of control.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from controllers import BETA0, DEFAULT_BOUNDS, Controller, make_controller
from controllers.base import FloatArray
from envs import DeadZoneArmEnv, Scenario, get_scenario
from envs.batch import ArmBatch, expand_seeds
from envs.dynamics import regressor

AGENT_OBS_DIM = 14
OBS_CLIP = 10.0
ERROR_SCALE = 1e-3  # rad
RATE_ERROR_SCALE = 1e-2  # rad/s
FEEDFORWARD_SCALE = (5.0, 1.0)  # N m
REWARD_FLOOR = 1e3
"""The agent's per-second reward is floored at -1e3 (reached only far off the reference)."""


@dataclass(frozen=True)
class ResidualConfig:
    """How the residual is composed with the base controller.

    Attributes:
        base: Registered name of the base controller.
        hold: Control steps the agent's action is held (20 = 10 ms at 0.5 ms).
        alpha: Residual scale per joint [N m]; default the A4 upper break points (4, 1).
    """

    base: str = "hinf-proj"
    hold: int = 20
    alpha: tuple[float, float] = field(default=DEFAULT_BOUNDS.b_r_max)

    def __post_init__(self) -> None:
        if int(self.hold) != self.hold or self.hold < 1:
            raise ValueError(f"ResidualConfig.hold must be an integer >= 1, got {self.hold!r}")
        alpha = tuple(float(a) for a in self.alpha)
        if len(alpha) != 2 or not all(np.isfinite(a) and a > 0 for a in alpha):
            raise ValueError(f"ResidualConfig.alpha must be two values > 0 [N m], got {alpha!r}")
        object.__setattr__(self, "alpha", alpha)


def agent_observation(obs: FloatArray, beta_a: FloatArray) -> FloatArray:
    """The agent's normalised observation (N, 14) from env observations (N, 10)."""
    e = obs[:, 0:2] - obs[:, 4:6]
    de = obs[:, 2:4] - obs[:, 6:8]
    amp, w = np.array([0.9, 1.8]), 4.0  # eq. 49 amplitude and frequency: fixed scales
    qd, dqd, ddqd = obs[:, 4:6], obs[:, 6:8], obs[:, 8:10]
    feedforward = regressor(qd, dqd, dqd, ddqd) @ BETA0  # M0 ddtheta_d + C0 dtheta_d
    out = np.concatenate(
        [
            e / ERROR_SCALE,
            de / RATE_ERROR_SCALE,
            obs[:, 4:6] / amp,
            obs[:, 6:8] / (amp * w),
            obs[:, 8:10] / (amp * w * w),
            feedforward / np.asarray(FEEDFORWARD_SCALE),
            beta_a,
        ],
        axis=1,
    )
    return np.clip(out, -OBS_CLIP, OBS_CLIP)


class ResidualComposer:
    """Base controller plus a held residual, for N arms (the one implementation of SPEC 5).

    Args:
        config: Residual settings.
        num_arms: Batch size.
        dt: Control period [s].
        torque_limit: Saturation per joint [N m].
    """

    def __init__(self, config: ResidualConfig, num_arms: int, dt: float,
                 torque_limit: tuple[float, float]) -> None:  # fmt: skip
        self.config = config
        self.base: Controller = make_controller(config.base, dt)
        self.base.reset(num_arms)
        self.alpha = np.asarray(config.alpha)
        self.limit = np.asarray(torque_limit)
        self.residual = np.zeros((num_arms, 2))

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Reset the base controller (all arms, or those in ``mask``) and zero their residual."""
        if mask is None:
            self.base.reset(self.base.num_arms)
            self.residual[:] = 0.0
        else:
            self.base.reset_arms(mask)
            self.residual[mask] = 0.0

    def set_action(self, action: Any) -> None:
        """Hold the agent's action ``a`` (N, 2), clipped to [-1, 1]."""
        a = np.asarray(action, dtype=np.float64).reshape(self.residual.shape)
        if not np.isfinite(a).all():
            raise ValueError("residual action must be finite")
        self.residual[:] = np.clip(a, -1.0, 1.0)

    def torque(self, obs: FloatArray) -> FloatArray:
        """One control step: base torque plus the held residual, saturated (N, 2) [N m]."""
        base = self.base.act(obs)
        return np.clip(base + self.alpha * self.residual, -self.limit, self.limit)

    def observe(self, obs: FloatArray) -> FloatArray:
        """The agent's observation (N, 14) of env observations (N, 10)."""
        beta_a = self.base.estimates().get("beta_a", np.zeros((obs.shape[0], 2)))
        return agent_observation(obs, beta_a)


def _agent_spaces() -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-OBS_CLIP, OBS_CLIP, (AGENT_OBS_DIM,), dtype=np.float64)
    return obs, spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)


class ResidualEnv(gym.Wrapper[FloatArray, FloatArray, FloatArray, FloatArray]):
    """The agent's env: one action = a residual held for ``hold`` control steps of the arm.

    Observation: the 14 normalised features of the module docstring. Action: ``Box(-1, 1, (2,))``,
    scaled by ``alpha`` [N m]. Reward: the wrapped env's rewards summed over the hold, divided by
    the hold's duration (per second). Terminated when the arm diverges; truncated when the
    wrapped env's time limit ends within the hold. ``info`` is the last inner step's info plus
    ``torque_rms``: the RMS over the hold of the torque actually commanded [N m].

    Args:
        env: A :class:`envs.DeadZoneArmEnv` (possibly wrapped, e.g. by ``TimeLimit``).
        config: Residual settings (base controller, hold, alpha).
    """

    def __init__(self, env: gym.Env[FloatArray, FloatArray], config: ResidualConfig | None = None):
        super().__init__(env)
        inner = env.unwrapped
        if not isinstance(inner, DeadZoneArmEnv):
            raise TypeError(f"ResidualEnv wraps a DeadZoneArmEnv, got {type(inner).__name__}")
        self.config = config or ResidualConfig()
        self.composer = ResidualComposer(self.config, 1, inner.dt, inner.scenario.torque_limit)
        self.observation_space, self.action_space = _agent_spaces()  # type: ignore[assignment]
        self._obs: FloatArray | None = None
        self._hold_seconds = self.config.hold * inner.dt

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Reset the arm and the base controller."""
        obs, info = self.env.reset(seed=seed, options=options)
        self.composer.reset()
        self._obs = obs
        return self.composer.observe(obs.reshape(1, -1))[0], info

    def step(self, action: Any) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Hold residual ``action`` for ``hold`` control steps."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"residual action must have shape (2,), got {a.shape}")
        self.composer.set_action(a.reshape(1, 2))
        total, terminated, truncated = 0.0, False, False
        info: dict[str, Any] = {}
        obs = self._obs
        sq = np.zeros(2)
        k = 0
        for k in range(self.config.hold):  # noqa: B007  (k counts the steps taken)
            tau = self.composer.torque(obs.reshape(1, -1))[0]
            obs, reward, terminated, truncated, info = self.env.step(tau)
            total += float(reward)
            sq += np.asarray(info["commanded_torque"]) ** 2
            if terminated or truncated:
                break
        self._obs = obs
        info = {**info, "torque_rms": np.sqrt(sq / (k + 1))}
        agent_obs = self.composer.observe(np.nan_to_num(obs).reshape(1, -1))[0]
        reward = max(total / self._hold_seconds, -REWARD_FLOOR)
        return agent_obs, reward, terminated, truncated, info


class ResidualVectorEnv(VectorEnv[FloatArray, FloatArray, FloatArray]):
    """:class:`ResidualEnv` for N arms at once (SAME_STEP autoreset), for fast training.

    It steps an :class:`envs.batch.ArmBatch` (the simulator of the env), so arm i seeded with
    ``s + i`` is the episode of ``ResidualEnv`` seeded with ``s + i``. An arm that diverges
    within a hold is left alone (zero torque) until the hold ends; then every finished arm
    restarts, its last agent observation in ``info["final_obs"]`` (mask ``_final_obs``).

    Args:
        num_envs: Number of arms.
        scenario: Scenario name or object.
        config: Residual settings.
        max_episode_steps: Agent steps per episode; the scenario's length / hold by default.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(self, num_envs: int = 8, scenario: str | Scenario = "randomized",
                 config: ResidualConfig | None = None,
                 max_episode_steps: int | None = None) -> None:  # fmt: skip
        self.config = config or ResidualConfig()
        self.scenario = get_scenario(scenario)
        self.num_envs = num_envs
        self.sim = ArmBatch(num_envs, self.scenario)
        self.max_episode_steps = (
            self.scenario.max_episode_steps // self.config.hold
            if max_episode_steps is None else max_episode_steps
        )  # fmt: skip
        self.composer = ResidualComposer(self.config, num_envs, self.sim.dt,
                                         self.scenario.torque_limit)  # fmt: skip
        self.single_observation_space, self.single_action_space = _agent_spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._steps = np.zeros(num_envs, dtype=np.int64)
        self._started = False
        self._hold_seconds = self.config.hold * self.sim.dt

    def _restart(self, arms: np.ndarray, seeds: list[int | None]) -> None:
        self.sim.restart(arms, seeds)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[arms] = True
        self.composer.reset(mask)
        self._steps[mask] = 0

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Reset every arm (seed s gives arm i the seed s + i) and the base controllers."""
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}")
        self._restart(np.arange(self.num_envs), expand_seeds(seed, self.num_envs))
        self._started = True
        return self.composer.observe(self.sim.obs), {}

    def step(
        self, actions: Any
    ) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold the residuals for ``hold`` control steps; finished arms restart (SAME_STEP)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        self.composer.set_action(actions)
        sim, n = self.sim, self.num_envs
        total = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        final_obs = np.full(n, None, dtype=object)
        for _ in range(self.config.hold):
            tau = self.composer.torque(sim.obs)
            tau[terminated] = 0.0
            sim.step(tau)
            total += np.where(terminated, 0.0, sim.reward)
            newly = sim.diverged & ~terminated
            if newly.any():
                last = self.composer.observe(np.nan_to_num(sim.obs))
                for i in np.flatnonzero(newly):
                    final_obs[i] = last[i]
                terminated |= newly
        self._steps += 1
        truncated = (self._steps >= self.max_episode_steps) & ~terminated
        agent_obs = self.composer.observe(sim.obs)
        reward = np.maximum(total / self._hold_seconds, -REWARD_FLOOR)
        info: dict[str, Any] = {}
        done = terminated | truncated
        if done.any():
            for i in np.flatnonzero(truncated):
                final_obs[i] = agent_obs[i].copy()
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            self._restart(np.flatnonzero(done), [None] * n)
            agent_obs[done] = self.composer.observe(sim.obs)[done]
        return agent_obs, reward, terminated, truncated, info


class ResidualController(Controller):
    """A trained residual policy and its base controller, as one batched controller.

    At every ``hold``-th control step it asks the policy (anything with SB3's ``predict``)
    for a new residual from :func:`agent_observation`; in between it holds it. This is the
    same composition as :class:`ResidualEnv`, so the harness evaluates the policy exactly as
    it was trained.

    Args:
        policy: An SB3 model (or any object with ``predict``) trained on :class:`ResidualEnv`.
        config: The residual settings it was trained with.
        dt: Control period [s].
        torque_limit: Saturation per joint [N m].
        name: Registry name.
    """

    def __init__(self, policy: Any, config: ResidualConfig | None = None, dt: float = 5e-4,
                 torque_limit: tuple[float, float] = (1000.0, 1000.0),
                 name: str = "residual") -> None:  # fmt: skip
        super().__init__(dt)
        self.policy = policy
        self.config = config or ResidualConfig()
        self.torque_limit = torque_limit
        self.name = name
        self.composer: ResidualComposer | None = None
        self._k = np.zeros(0, dtype=np.int64)

    @property
    def beta0(self) -> FloatArray:
        """The nominal model of the base controller."""
        return np.asarray(getattr(make_controller(self.config.base, self.dt), "beta0"))  # noqa: B009

    def reset(self, num_arms: int = 1) -> None:
        """Reset the base controller and the hold counters of ``num_arms`` arms."""
        self.num_arms = num_arms
        self.composer = ResidualComposer(self.config, num_arms, self.dt, self.torque_limit)
        self._k = np.zeros(num_arms, dtype=np.int64)

    def reset_arms(self, mask: Any) -> None:
        """Reset the arms in ``mask``."""
        assert self.composer is not None
        self.composer.reset(np.asarray(mask, dtype=bool))
        self._k[np.asarray(mask, dtype=bool)] = 0

    def _act(self, obs: FloatArray) -> FloatArray:
        assert self.composer is not None
        due = self._k % self.config.hold == 0
        if due.any():
            action, _ = self.policy.predict(self.composer.observe(obs), deterministic=True)
            held = self.composer.residual.copy()
            held[due] = np.clip(np.asarray(action, dtype=np.float64).reshape(-1, 2)[due], -1, 1)
            self.composer.set_action(held)
        self._k += 1
        return self.composer.torque(obs)

    def estimates(self) -> dict[str, FloatArray]:
        """The base controller's estimates.

        The held residual is not among them: it changes inside ``act``, so it is not what
        computed this step's torque when the harness reads it.
        """
        if self.composer is None:
            return {}
        return self.composer.base.estimates()

    def describe(self) -> dict[str, Any]:
        """Base controller, hold and alpha."""
        return {**super().describe(), "residual": asdict(self.config)}


def make_residual_env(
    base: str = "hinf-proj",
    scenario: str | Scenario = "randomized",
    hold: int = 20,
    alpha: tuple[float, float] = DEFAULT_BOUNDS.b_r_max,
    control_period: float | None = None,
    render_mode: str | None = None,
) -> ResidualEnv:
    """Entry point of ``ResidualDeadZoneArm-v0``: a :class:`ResidualEnv` around the arm env."""
    arm = DeadZoneArmEnv(scenario, control_period=control_period, render_mode=render_mode)
    # The scenario's own time limit ends the agent's episode, whatever the hold.
    limited = gym.wrappers.TimeLimit(arm, arm.scenario.max_episode_steps)
    return ResidualEnv(limited, ResidualConfig(base=base, hold=hold, alpha=alpha))
