"""The agent's side of residual RL: N residual episodes over one ``ArmBatch``, as Gymnasium envs.

:class:`ResidualBatch` steps the arms of an :class:`dzarm.envs.batch.ArmBatch` under a
:class:`dzarm.train.residual.ResidualComposer`: one agent step is one action held until the
composer says the next is due (``hold`` control steps). Episodes end in the
:class:`dzarm.envs.episodes.EpisodeBook` at the control step where the arm diverges
(terminated) or reaches the episode's length (truncated), so the last hold of an episode may
be short. An arm that ended within a hold is frozen until the hold ends.

- :class:`ResidualEnv` is its N = 1 case, a ``gymnasium.Env``
  (``gym.make("dzarm/ResidualDeadZoneArm-v1", base="hinf-proj", scenario="randomized")``);
- :class:`ResidualVectorEnv` is its N case with SAME_STEP autoreset, for fast training.

So sub-env i of the vector env seeded with s + i gives the single env's episode seeded s + i,
bit for bit. The agent's reward is the env reward summed over the hold, per second of a full
hold, floored at ``-REWARD_FLOOR``.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from dzarm.controllers.base import FloatArray
from dzarm.envs import Scenario, Truth, validation
from dzarm.envs.arm_env import initial_state_option, resolve_scenario
from dzarm.envs.batch import ArmBatch, expand_seeds
from dzarm.envs.episodes import EpisodeBook, record_final, reset_mask
from dzarm.envs.rendering import render_first_arm
from dzarm.train.residual import AGENT_OBS_DIM, OBS_CLIP, ResidualComposer, ResidualConfig

REWARD_FLOOR = 1e3
"""The agent's per-second reward is floored at -1e3 (reached only far off the reference)."""
INFO_KEYS = ("time", "commanded_torque", "applied_torque", "tip", "reference_tip", "diverged",
             "torque_rms")  # fmt: skip
"""Per-arm info of each agent step: the last control step's values, and the RMS over the hold
of the torque actually commanded [N m]."""


def agent_spaces() -> tuple[spaces.Box[np.float64], spaces.Box[np.float64]]:
    """The agent's (observation, action) spaces: 14 clipped features, a residual in [-1, 1]^2."""
    obs = spaces.Box(-OBS_CLIP, OBS_CLIP, (AGENT_OBS_DIM,), dtype=np.float64)
    return obs, spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)


class ResidualBatch:
    """N residual episodes of one scenario (see the module docstring).

    Args:
        num_arms: Batch size.
        scenario: Scenario (with any timing override already applied).
        config: Residual settings.
        max_episode_steps: Agent steps per episode; by default the scenario's length in
            control steps, divided by the hold and rounded up.
    """

    def __init__(self, num_arms: int, scenario: Scenario, config: ResidualConfig,
                 max_episode_steps: int | None = None) -> None:  # fmt: skip
        num_arms = validation.integer("num_envs", num_arms)
        self.config = config
        self.scenario = scenario
        self.sim = ArmBatch(num_arms, scenario)
        control_steps = scenario.max_episode_steps
        if max_episode_steps is not None:
            control_steps = validation.integer("max_episode_steps", max_episode_steps) * config.hold
        self.max_episode_steps = -(-control_steps // config.hold)
        self.book = EpisodeBook(num_arms, control_steps)
        self.composer = ResidualComposer(config, num_arms, self.sim.dt, scenario.torque_limit)
        self.hold_seconds = config.hold * self.sim.dt

    @property
    def num_arms(self) -> int:
        """Batch size."""
        return self.sim.num_arms

    def restart(
        self,
        arms: NDArray[np.int64],
        seeds: list[int | None],
        initial_state: tuple[float, float, float, float] | None = None,
    ) -> None:
        """Start new episodes for ``arms`` (seeding as :meth:`ArmBatch.restart`)."""
        self.sim.restart(arms, seeds, initial_state)
        mask = np.zeros(self.num_arms, dtype=bool)
        mask[arms] = True
        self.composer.reset(mask)
        self.composer.set_reference(self.sim.plant.reference, mask)
        self.book.start(mask)

    def observe(self) -> FloatArray:
        """The agent observations of every arm now, (N, 14)."""
        return self.composer.observe(self.sim.obs)

    def step(self, actions: Any) -> tuple[FloatArray, FloatArray, NDArray[np.bool_],
                                          NDArray[np.bool_], dict[str, Any]]:  # fmt: skip
        """Hold ``actions`` (N, 2) until the next ones are due; return the agent's step.

        Returns ``(obs, reward, terminated, truncated, info)`` as arrays over arms. ``obs`` of
        an arm that ended is its last agent observation; ``info`` holds :data:`INFO_KEYS`.
        """
        sim, book, composer, n = self.sim, self.book, self.composer, self.num_arms
        a = validation.float_array("residual actions", actions, (n, 2))
        assert composer.due.all(), "an agent step starts when every arm's action is due"
        composer.set_action(a)
        total, sq, count = np.zeros(n), np.zeros((n, 2)), np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        final = np.zeros((n, AGENT_OBS_DIM))
        while True:
            active = book.active.copy()
            # An arm that ended is frozen; its last state may be non-finite, so its (unused)
            # torque is computed from zeros instead.
            obs_now = sim.obs if active.all() else np.where(active[:, None], sim.obs, 0.0)
            tau = composer.torque(obs_now)
            sim.step(tau, active)
            total += np.where(active, sim.reward, 0.0)
            sq += np.where(active[:, None], sim.commanded**2, 0.0)
            count += active
            term, trunc = book.advance(sim.diverged)
            ended = term | trunc
            if ended.any():
                final[ended] = composer.observe(np.nan_to_num(sim.obs))[ended]
                terminated |= term
                truncated |= trunc
            if composer.due.all() or not book.active.any():
                break
        done = terminated | truncated
        obs = np.where(done[:, None], final, composer.observe(sim.obs))
        reward = np.maximum(total / self.hold_seconds, -REWARD_FLOOR)
        values = (sim.t, sim.commanded, sim.applied, sim.tip, sim.ref_tip, sim.diverged,
                  np.sqrt(sq / np.maximum(count, 1.0)[:, None]))  # fmt: skip
        info = {key: value.copy() for key, value in zip(INFO_KEYS, values, strict=True)}
        return obs, reward, terminated, truncated, info

    def truth(self, i: int) -> Truth:
        """The true plant of arm ``i``'s episode (diagnostic only)."""
        episode = self.sim.episodes[i]
        if episode is None:
            raise RuntimeError("call reset() first")
        return episode.truth


def _initial_state(options: dict[str, Any] | None) -> tuple[float, float, float, float] | None:
    x0 = validation.options(options, ("initial_state",)).get("initial_state")
    return None if x0 is None else initial_state_option(x0)


class ResidualEnv(gym.Env[FloatArray, FloatArray]):
    """The agent's env: one action is a residual held for ``hold`` control steps of the arm.

    Observation: the 14 normalised features of :mod:`dzarm.train.residual`. Action:
    ``Box(-1, 1, (2,))``, scaled by ``alpha`` [N m]. Reward: the arm's rewards summed over the
    hold, per second of hold. Terminated when the arm diverges; truncated at the scenario's
    length (the last hold may be short). ``info``: :data:`INFO_KEYS` and ``truth``.
    ``reset(options={"initial_state": x0})`` starts from ``x0``.

    Args:
        scenario: Scenario name or object.
        config: Residual settings (base controller, hold, alpha).
        control_period: Overrides the scenario's control period [s].
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012

    def __init__(self, scenario: str | Scenario = "randomized",
                 config: ResidualConfig | None = None, control_period: float | None = None,
                 render_mode: str | None = None) -> None:  # fmt: skip
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config or ResidualConfig()
        self.batch = ResidualBatch(1, resolve_scenario(scenario, control_period), self.config)
        self.scenario = self.batch.scenario
        self.observation_space, self.action_space = agent_spaces()
        self.render_mode = render_mode
        self._trail: deque[tuple[float, float]] = deque(maxlen=200)
        self._started = False

    @property
    def composer(self) -> ResidualComposer:
        """The composition of the base controller and the held residual."""
        return self.batch.composer

    @property
    def state(self) -> FloatArray:
        """The arm's true (noise-free) state (diagnostic only)."""
        return self.batch.sim.state[0].copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Draw a new episode and reset the base controller.

        Raises:
            ValueError: For a seed that is not None or an integer >= 0, or a bad option;
                checked before anything changes.
        """
        seed = validation.seed("reset(seed=...)", seed)
        x0 = _initial_state(options)
        super().reset(seed=seed)
        if seed is not None:
            self._np_random = ArmBatch.seeded_rng(self.scenario, seed)
        self.batch.sim.rngs[0] = self.np_random
        self.batch.restart(np.array([0]), [None], x0)
        self._started = True
        self._trail.clear()
        return self.batch.observe()[0], {"truth": self.batch.truth(0)}

    def step(self, action: Any) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        """Hold residual ``action`` until the next one is due."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.batch.book.active[0]:
            raise RuntimeError("the episode has ended; call reset()")
        a = validation.float_array("residual action", action, (2,))
        obs, reward, terminated, truncated, info = self.batch.step(a.reshape(1, 2))
        if self.render_mode is not None:
            self._trail.append((float(info["tip"][0, 0]), float(info["tip"][0, 1])))
        one = {key: value[0] for key, value in info.items()}
        one["diverged"], one["time"] = bool(one["diverged"]), float(one["time"])
        one["truth"] = self.batch.truth(0)
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), one

    def render(self) -> np.ndarray | None:
        """The arm, its tip at the last agent steps and the reference tip (RGB image)."""
        return render_first_arm(self.render_mode, self._started, self.batch.sim, list(self._trail))


class ResidualVectorEnv(VectorEnv[FloatArray, FloatArray, FloatArray]):
    """:class:`ResidualEnv` for N arms at once (SAME_STEP autoreset), for fast training.

    Finished arms restart at the end of the agent step; their last observation and info are in
    ``info["final_obs"]`` and ``info["final_info"]`` (masks ``_final_obs``, ``_final_info``).
    ``info`` holds :data:`INFO_KEYS` with their ``_<key>`` masks.

    Args:
        num_envs: Number of arms.
        scenario: Scenario name or object.
        config: Residual settings.
        max_episode_steps: Agent steps per episode; the scenario's length / hold by default.
        control_period: Overrides the scenario's control period [s].
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012
    per_env_attributes = ("truths",)
    """Attributes with one entry per sub-env (for ``SB3VecEnv.get_attr``)."""

    def __init__(self, num_envs: int = 8, scenario: str | Scenario = "randomized",
                 config: ResidualConfig | None = None, max_episode_steps: int | None = None,
                 control_period: float | None = None) -> None:  # fmt: skip
        self.config = config or ResidualConfig()
        self.batch = ResidualBatch(num_envs, resolve_scenario(scenario, control_period),
                                   self.config, max_episode_steps)  # fmt: skip
        self.scenario = self.batch.scenario
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = agent_spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._started = False

    @property
    def composer(self) -> ResidualComposer:
        """The composition of the base controller and the held residual."""
        return self.batch.composer

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode (the last hold may be short)."""
        return self.batch.max_episode_steps

    @property
    def truths(self) -> list[Truth]:
        """The true plant of each sub-env's current episode (diagnostic only)."""
        return [self.batch.truth(i) for i in range(self.num_envs)]

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Reset every arm (or ``options["reset_mask"]``'s); seed s gives arm i the seed s + i.

        Raises:
            ValueError: For a bad seed or ``reset_mask``, before any arm restarts.
        """
        mask = reset_mask(options, self.num_envs, self._started)
        seeds = expand_seeds(seed, self.num_envs)  # both checked before any arm restarts
        self.batch.restart(np.flatnonzero(mask), seeds)
        self._started = True
        return self.batch.observe(), {}

    def step(
        self, actions: Any
    ) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold the residuals for one agent step; finished arms restart (SAME_STEP)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, values = self.batch.step(actions)
        mask = np.ones(self.num_envs, dtype=bool)
        info: dict[str, Any] = {}
        for key, value in values.items():
            info[key], info[f"_{key}"] = value, mask.copy()
        done = terminated | truncated
        if done.any():
            record_final(info, done, obs)
            self.batch.restart(np.flatnonzero(done), [None] * self.num_envs)
            obs[done] = self.batch.observe()[done]
        return obs, reward, terminated, truncated, info


def make_residual_env(
    base: str = "hinf-proj",
    scenario: str | Scenario = "randomized",
    hold: int = ResidualConfig.hold,
    alpha: tuple[float, float] = ResidualConfig.alpha,
    control_period: float | None = None,
    render_mode: str | None = None,
) -> ResidualEnv:
    """Entry point of ``dzarm/ResidualDeadZoneArm-v1``: a :class:`ResidualEnv`."""
    config = ResidualConfig(base=base, hold=hold, alpha=alpha)
    return ResidualEnv(scenario, config, control_period=control_period, render_mode=render_mode)
