"""The agent's side of residual RL: N residual episodes over one ``ArmBatch``, as Gymnasium envs.

:class:`ResidualBatch` steps the arms of an :class:`dzarm.envs.batch.ArmBatch` under a
:class:`dzarm.train.residual.ResidualComposer`: one agent step is one action held until the
composer says the next is due (``hold`` control steps). Episodes end in the
:class:`dzarm.envs.episodes.EpisodeBook` at the control step where the arm diverges or loses
tracking (a true joint error above :data:`dzarm.envs.batch.LOST_TRACKING`, 0.5 rad; both
terminated) or reaches the episode's length (truncated), so the last hold of an episode may
be short. An arm that ended within a hold is frozen until the hold ends.

- :class:`ResidualEnv` is its N = 1 case, a ``gymnasium.Env``
  (``gym.make("dzarm/ResidualDeadZoneArm-v1", base="hinf-proj", scenario="randomized")``);
- :class:`ResidualVectorEnv` is its N case with SAME_STEP autoreset, for fast training
  (``gym.make_vec("dzarm/ResidualDeadZoneArm-v1", num_envs=N,
  vectorization_mode="vector_entry_point")``, the same keyword arguments).

So sub-env i of the vector env seeded with s + i gives the single env's episode seeded s + i,
bit for bit, and the vector env is Gymnasium's ``SyncVectorEnv`` over the single env with
SAME_STEP autoreset. The agent's reward is the mean over the hold of the env's per-step
reward (docs/model.md §7), in [0, 1]; a short last hold is divided by the full hold, so it
earns less. The spaces are float32 (the features are computed in float64 and rounded once,
as SB3's policies round them anyway).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from dzarm.controllers.base import FloatArray
from dzarm.envs import Scenario, Truth, validation
from dzarm.envs.arm_env import initial_state_option, resolve_scenario
from dzarm.envs.batch import MAX_ARMS, ArmBatch, expand_seeds
from dzarm.envs.episodes import (
    EpisodeBook,
    check_hold,
    record_final,
    reset_mask,
    spec_with_length,
)
from dzarm.envs.rendering import render_first_arm
from dzarm.train.residual import (
    AGENT_OBS_DIM,
    OBS_CLIP,
    ResidualComposer,
    ResidualConfig,
)

Float32Array = NDArray[np.float32]
INFO_KEYS = ("time", "commanded_torque", "applied_torque", "tip", "reference_tip", "diverged",
             "torque_rms", "lost_tracking", "tracking_error")  # fmt: skip
"""Per-arm info of each agent step: the last control step's values; the RMS over the hold of
the torque actually commanded [N m]; whether the episode ended on lost tracking; and the true
joint error theta - theta_d at the last control step [rad]. After a reset: the initial values
(zero torques, False flags)."""


def agent_spaces() -> tuple[spaces.Box[np.float32], spaces.Box[np.float32]]:
    """The agent's (observation, action) spaces: 14 clipped features, a residual in [-1, 1]^2."""
    obs = spaces.Box(-OBS_CLIP, OBS_CLIP, (AGENT_OBS_DIM,), dtype=np.float32)
    return obs, spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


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
        num_arms = validation.integer("num_envs", num_arms, 1, MAX_ARMS)
        check_hold(config.hold, scenario)
        self.config = config
        self.scenario = scenario
        self.sim = ArmBatch(num_arms, scenario)
        control_steps = scenario.max_episode_steps
        if max_episode_steps is not None:
            control_steps = validation.integer("max_episode_steps", max_episode_steps) * config.hold
        self.max_episode_steps = -(-control_steps // config.hold)
        self.book = EpisodeBook(num_arms, control_steps)
        self.composer = ResidualComposer(config, num_arms, self.sim.dt, scenario.torque_limit)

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

    def observe(self) -> Float32Array:
        """The agent observations of every arm now, (N, 14) float32."""
        return self.composer.observe(self.sim.obs).astype(np.float32)

    def start_info(self) -> dict[str, Any]:
        """:data:`INFO_KEYS` of every arm as it stands after a restart (fresh arrays)."""
        sim, n = self.sim, self.num_arms
        values = (sim.t, sim.commanded, sim.applied, sim.tip, sim.ref_tip, sim.diverged,
                  np.zeros((n, 2)), np.zeros(n, dtype=bool), sim.tracking_error())  # fmt: skip
        return {key: np.array(value) for key, value in zip(INFO_KEYS, values, strict=True)}

    def step(self, actions: Any) -> tuple[Float32Array, FloatArray, NDArray[np.bool_],
                                          NDArray[np.bool_], dict[str, Any]]:  # fmt: skip
        """Hold ``actions`` (N, 2) until the next ones are due; return the agent's step.

        Returns ``(obs, reward, terminated, truncated, info)`` as arrays over arms. ``obs`` of
        an arm that ended is its last agent observation; ``reward`` is the mean of the env's
        rewards over the hold (a short last hold counts its missing steps as 0); ``info``
        holds :data:`INFO_KEYS`.
        """
        sim, book, composer, n = self.sim, self.book, self.composer, self.num_arms
        a = validation.float_array("residual actions", actions, (n, 2))
        assert composer.due.all(), "an agent step starts when every arm's action is due"
        composer.set_action(a)
        total, sq, count = np.zeros(n), np.zeros((n, 2)), np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        lost = np.zeros(n, dtype=bool)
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
            off = sim.lost_tracking(active)
            lost |= off
            term, trunc = book.advance(sim.diverged | off)
            ended = term | trunc
            if ended.any():
                final[ended] = composer.observe(np.nan_to_num(sim.obs))[ended]
                terminated |= term
                truncated |= trunc
            if composer.due.all() or not book.active.any():
                break
        done = terminated | truncated
        obs = np.where(done[:, None], final, composer.observe(sim.obs)).astype(np.float32)
        reward = total / self.config.hold
        values = (sim.t, sim.commanded, sim.applied, sim.tip, sim.ref_tip, sim.diverged,
                  np.sqrt(sq / np.maximum(count, 1.0)[:, None]), lost,
                  sim.tracking_error())  # fmt: skip
        info = {key: np.array(value) for key, value in zip(INFO_KEYS, values, strict=True)}
        return obs, reward, terminated, truncated, info

    def truth(self, i: int) -> Truth:
        """The true plant of arm ``i``'s episode (diagnostic only)."""
        episode = self.sim.episode(i)
        if episode is None:
            raise RuntimeError("call reset() first")
        return episode.truth

    def truths(self) -> NDArray[np.object_]:
        """The true plant of every arm's episode, an object array (N,)."""
        out = np.empty(self.num_arms, dtype=object)
        out[:] = [self.truth(i) for i in range(self.num_arms)]
        return out


def _initial_state(options: dict[str, Any] | None) -> tuple[float, float, float, float] | None:
    x0 = validation.options(options, ("initial_state",)).get("initial_state")
    return None if x0 is None else initial_state_option(x0)


class ResidualEnv(gym.Env[Float32Array, Float32Array]):
    """The agent's env: one action is a residual held for ``hold`` control steps of the arm.

    ## Observation and action

    Observation: the 14 normalised features of :mod:`dzarm.train.residual`,
    ``Box(-10, 10, (14,), float32)``. Action: ``Box(-1, 1, (2,), float32)``, clipped, then
    scaled by ``alpha`` [N m] and added to the base controller's torque.

    ## Reward

    The mean over the hold of the arm env's per-control-step reward (docs/model.md §7), so
    in [0, 1] per agent step; a short last hold is divided by the full hold, and earns less.

    ## Episode end

    Terminated when the arm diverges (``info["diverged"]``) or loses tracking: a true joint
    error above :data:`dzarm.envs.batch.LOST_TRACKING` (0.5 rad) on either joint at a control
    step (``info["lost_tracking"]``). Truncated at the scenario's length (the last hold may be
    short); ``spec.max_episode_steps`` is that length in agent steps (1000 for 10 s at hold 20).

    ## Info

    :data:`INFO_KEYS` and ``truth``, after ``reset`` as after ``step``.
    ``reset(options={"initial_state": x0})`` starts from ``x0``.

    ## Version History

    - v1: the reward is the mean of the env's v1 reward over the hold, in [0, 1]; the episode
      also ends on lost tracking; float32 spaces; a ``vector_entry_point``; ``spec`` reports
      the episode's agent steps; full ``info`` at reset. Under v0 the reward was the negative
      v0 env reward per second of hold, floored at -1000, so ending an episode early paid
      (issue 14).
    - v0: initial release.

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
        self._spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` set by ``gym.make``, with ``max_episode_steps`` in agent steps.

        The id registers no step count (the env ends its episodes itself), so the episode's
        length is filled in here; ``gym.make(..., max_episode_steps=N)`` keeps its N.
        """
        return spec_with_length(self._spec, self.max_episode_steps, vector=False)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode (the last hold may be short)."""
        return self.batch.max_episode_steps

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
    ) -> tuple[Float32Array, dict[str, Any]]:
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
        return self.batch.observe()[0], self._info(self.batch.start_info())

    def step(self, action: Any) -> tuple[Float32Array, float, bool, bool, dict[str, Any]]:
        """Hold residual ``action`` until the next one is due."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if not self.batch.book.active[0]:
            raise RuntimeError("the episode has ended; call reset()")
        a = validation.float_array("residual action", action, (2,))
        obs, reward, terminated, truncated, info = self.batch.step(a.reshape(1, 2))
        if self.render_mode is not None:
            self._trail.append((float(info["tip"][0, 0]), float(info["tip"][0, 1])))
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._info(info)

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        """Arm 0's entries of a batch info, as Python scalars where scalar, and ``truth``."""
        one = {key: value[0] for key, value in info.items()}
        for key in ("diverged", "lost_tracking"):
            one[key] = bool(one[key])
        one["time"] = float(one["time"])
        one["truth"] = self.batch.truth(0)
        return one

    def render(self) -> np.ndarray | None:
        """The arm, its tip at the last agent steps and the reference tip (RGB image)."""
        return render_first_arm(self.render_mode, self._started, self.batch.sim, list(self._trail))


class ResidualVectorEnv(VectorEnv[Float32Array, Float32Array, FloatArray]):
    """:class:`ResidualEnv` for N arms at once (SAME_STEP autoreset), for fast training.

    It is Gymnasium's ``SyncVectorEnv`` over N :class:`ResidualEnv` with SAME_STEP autoreset,
    faster: the same observations, rewards, flags and info. Finished arms restart at the end
    of the agent step; their last observation and info are in ``info["final_obs"]`` and
    ``info["final_info"]`` (masks ``_final_obs``, ``_final_info``), and ``info`` holds their
    new episode's start. ``info`` holds :data:`INFO_KEYS` and ``truth`` (an object array),
    each with its ``_<key>`` mask, after ``reset`` as after ``step``.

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
        self.num_envs = self.batch.num_arms
        self.single_observation_space, self.single_action_space = agent_spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._started = False
        self._spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` set by ``gym.make_vec``, with ``max_episode_steps`` in agent steps."""
        return spec_with_length(self._spec, self.max_episode_steps, vector=True)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value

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
        return list(self.batch.truths())

    def _masked(self, values: dict[str, Any]) -> dict[str, Any]:
        """``values`` and ``truth``, each with its all-True ``_<key>`` mask."""
        info: dict[str, Any] = {}
        for key, value in (*values.items(), ("truth", self.batch.truths())):
            info[key], info[f"_{key}"] = value, np.ones(self.num_envs, dtype=bool)
        return info

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Float32Array, dict[str, Any]]:
        """Reset every arm (or ``options["reset_mask"]``'s); seed s gives arm i the seed s + i.

        Raises:
            ValueError: For a bad seed or ``reset_mask``, before any arm restarts.
        """
        mask = reset_mask(options, self.num_envs, self._started)
        seeds = expand_seeds(seed, self.num_envs)  # both checked before any arm restarts
        self.batch.restart(np.flatnonzero(mask), seeds)
        self._started = True
        return self.batch.observe(), self._masked(self.batch.start_info())

    def step(
        self, actions: Any
    ) -> tuple[Float32Array, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold the residuals for one agent step; finished arms restart (SAME_STEP)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        obs, reward, terminated, truncated, values = self.batch.step(actions)
        info = self._masked(values)
        done = terminated | truncated
        if done.any():
            record_final(info, done, obs)
            self.batch.restart(np.flatnonzero(done), [None] * self.num_envs)
            obs[done] = self.batch.observe()[done]
            fresh = self._masked(self.batch.start_info())
            for key in (*INFO_KEYS, "truth"):
                info[key][done] = fresh[key][done]
        return obs, reward, terminated, truncated, info


def make_residual_env(
    base: str = "hinf-proj",
    scenario: str | Scenario = "randomized",
    hold: int = ResidualConfig.hold,
    alpha: tuple[float, float] = ResidualConfig.alpha,
    control_period: float | None = None,
    render_mode: str | None = None,
    error_scale: float = ResidualConfig.error_scale,
) -> ResidualEnv:
    """Entry point of ``dzarm/ResidualDeadZoneArm-v1``: a :class:`ResidualEnv`."""
    config = ResidualConfig(base=base, hold=hold, alpha=alpha, error_scale=error_scale)
    return ResidualEnv(scenario, config, control_period=control_period, render_mode=render_mode)


def make_residual_vector_env(
    num_envs: int = 1,
    base: str = "hinf-proj",
    scenario: str | Scenario = "randomized",
    hold: int = ResidualConfig.hold,
    alpha: tuple[float, float] = ResidualConfig.alpha,
    control_period: float | None = None,
    max_episode_steps: int | None = None,
    render_mode: str | None = None,
    error_scale: float = ResidualConfig.error_scale,
) -> ResidualVectorEnv:
    """Vector entry point of ``dzarm/ResidualDeadZoneArm-v1``: a :class:`ResidualVectorEnv`.

    The keyword arguments of :func:`make_residual_env`, plus ``num_envs`` and
    ``max_episode_steps`` (agent steps).

    Raises:
        ValueError: For a ``render_mode``: the vector env does not render.
    """
    if render_mode is not None:
        raise ValueError(f"the residual vector env does not render; got {render_mode=}")
    config = ResidualConfig(base=base, hold=hold, alpha=alpha, error_scale=error_scale)
    return ResidualVectorEnv(num_envs, scenario, config, max_episode_steps, control_period)
