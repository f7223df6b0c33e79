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

from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from dzarm.envs import Scenario, validation
from dzarm.envs.arm_env import resolve_scenario
from dzarm.envs.arrays import Float32Array, FloatArray
from dzarm.envs.batch import MAX_ARMS
from dzarm.envs.episode_batch import BatchEnv, BatchVectorEnv, EpisodeBatch
from dzarm.train.residual import (
    AGENT_OBS_DIM,
    OBS_CLIP,
    ResidualComposer,
    ResidualConfig,
)

INFO_KEYS = (
    "time",
    "commanded_torque",
    "applied_torque",
    "tip",
    "reference_tip",
    "diverged",
    "torque_rms",
    "lost_tracking",
    "tracking_error",
)
"""Per-arm info of each agent step: the last control step's values; the RMS over the hold of
the torque actually commanded [N m]; whether the episode ended on lost tracking; and the true
joint error theta - theta_d at the last control step [rad]. After a reset: the initial values
(zero torques, False flags)."""


def agent_spaces() -> tuple[spaces.Box[np.float32], spaces.Box[np.float32]]:
    """The agent's (observation, action) spaces: 14 clipped features, a residual in [-1, 1]^2."""
    obs = spaces.Box(-OBS_CLIP, OBS_CLIP, (AGENT_OBS_DIM,), dtype=np.float32)
    return obs, spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


class _Residual:
    """The loop's actor: the composer's torque (base controller plus the held residual)."""

    def __init__(self, composer: ResidualComposer) -> None:
        self.composer = composer

    def act(self, obs: FloatArray) -> FloatArray:
        return self.composer.torque(obs)


class ResidualBatch(EpisodeBatch):
    """N residual episodes of one scenario (see the module docstring): an episode batch.

    Args:
        num_arms: Batch size.
        scenario: Scenario (with any timing override already applied).
        config: Residual settings.
        max_episode_steps: Agent steps per episode; by default the scenario's length in
            control steps, divided by the hold and rounded up.
    """

    info_keys = INFO_KEYS

    def __init__(
        self,
        num_arms: int,
        scenario: Scenario,
        config: ResidualConfig,
        max_episode_steps: int | None = None,
    ) -> None:
        num_arms = validation.integer("num_envs", num_arms, 1, MAX_ARMS)
        self.config = config
        super().__init__(num_arms, scenario, config.hold, max_episode_steps=max_episode_steps)
        self.composer = ResidualComposer(
            config, num_arms, self.sim.control_period, scenario.torque_limit
        )

    def on_restart(self, arms: int | NDArray[np.int64]) -> None:
        """Reset the base controller and the hold of ``arms``; their references."""
        mask = np.zeros(self.num_arms, dtype=bool)
        mask[arms] = True
        self.composer.reset(mask)
        self.composer.set_reference(self.sim.plant.reference, mask)

    def features(self, obs: FloatArray) -> Float32Array:
        """The agent observations (N, 14) float32 (a non-finite entry, of an ended arm, as 0)."""
        return self.composer.observe(np.nan_to_num(obs)).astype(np.float32)

    def start_info(self) -> dict[str, Any]:
        """:data:`INFO_KEYS` of every arm as it stands after a restart (fresh arrays)."""
        return self.info(start=True)

    def step(
        self, actions: Any
    ) -> tuple[Float32Array, FloatArray, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Hold ``actions`` (N, 2) until the next ones are due; return the agent's step.

        Returns ``(obs, reward, terminated, truncated, info)`` as arrays over arms. ``obs`` of
        an arm that ended is its last agent observation; ``reward`` is the mean of the env's
        rewards over the hold (a short last hold counts its missing steps as 0); ``info``
        holds :data:`INFO_KEYS`.
        """
        reward, terminated, truncated, info = self.hold_step(self.actor(actions))
        return self.observe(), reward, terminated, truncated, info

    def actor(self, actions: Any) -> _Residual:
        """Hold the residuals ``actions`` (N, 2), checked, until the next ones are due."""
        a = validation.float_array("residual actions", actions, (self.num_arms, 2))
        assert self.composer.due.all(), "an agent step starts when every arm's action is due"
        self.composer.set_action(a)
        return _Residual(self.composer)


class ResidualEnv(BatchEnv):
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
      v0 env reward per second of hold, floored at -1000, so ending an episode early paid.
    - v0: initial release.

    Args:
        scenario: Scenario name or object.
        config: Residual settings (base controller, hold, alpha).
        control_period: Overrides the scenario's control period [s].
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50}  # noqa: RUF012
    batch: ResidualBatch

    def __init__(
        self,
        scenario: str | Scenario = "randomized",
        config: ResidualConfig | None = None,
        control_period: float | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.config = config or ResidualConfig()
        batch = ResidualBatch(1, resolve_scenario(scenario, control_period), self.config)
        self._adopt(batch, *agent_spaces(), render_mode)

    @property
    def composer(self) -> ResidualComposer:
        """The composition of the base controller and the held residual."""
        return self.batch.composer

    def actor(self, action: Any) -> _Residual:
        """Hold residual ``action`` (2,) until the next one is due."""
        a = validation.float_array("residual action", action, (2,))
        return self.batch.actor(a.reshape(1, 2))


class ResidualVectorEnv(BatchVectorEnv):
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

    truth_in_step = True
    batch: ResidualBatch

    def __init__(
        self,
        num_envs: int = 8,
        scenario: str | Scenario = "randomized",
        config: ResidualConfig | None = None,
        max_episode_steps: int | None = None,
        control_period: float | None = None,
    ) -> None:
        self.config = config or ResidualConfig()
        batch = ResidualBatch(
            num_envs, resolve_scenario(scenario, control_period), self.config, max_episode_steps
        )
        self._adopt(batch, *agent_spaces(), None)

    @property
    def composer(self) -> ResidualComposer:
        """The composition of the base controller and the held residual."""
        return self.batch.composer

    def actor(self, actions: Any) -> _Residual:
        """Hold the residuals ``actions`` (num_envs, 2) for one agent step."""
        return self.batch.actor(actions)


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
