"""The RL task ``dzarm/DeadZoneArmTrack-v0``: the arm as a learnable tracking problem.

The physics and the analytic controllers' view of it (:class:`dzarm.envs.DeadZoneArmEnv`)
are unchanged; this module puts an agent-facing task on top. Every choice below was made by
measurement (README, "The RL task"):

- **Actions** in ``[-1, 1]^2`` (float32), times :data:`TASK_TORQUE_LIMIT` = (20, 10) N m.
  Over every ``paper``, ``randomized`` and ``test`` episode with seeds 0-4 that tracks,
  ``hinf-proj``, ``case1`` and the shipped residual command median peaks of 6.1 / 1.5 N m
  (link 1 / link 2) and at most 12.1 / 5.1 N m after the first 0.1 s (13.5 / 13.1 N m in the
  initial transients of ``randomized``). The limits leave about twice that room while a
  uniformly random action is no longer a 1000 N m kick, and link 2, which needs a quarter
  of link 1's torque, gets a finer scale. Actions outside ``[-1, 1]`` are clipped.
- **Agent period**: an action is held (zero-order hold) for ``hold`` control steps of 0.5 ms,
  20 by default (10 ms, 100 Hz): at 0.5 ms with gamma = 0.99 the horizon would be 50 ms
  against a 1.57 s reference period.
- **Reward**: the env's per-control-step tracking reward (:class:`dzarm.envs.RewardParams`,
  in [0, 1]) averaged over the hold's control steps, so it is integrated at 0.5 ms, not
  sampled at the end of the hold (an agent could otherwise track only at the samples).
- **Episode end**: terminated when the arm diverges or loses tracking (either true joint
  error above :data:`LOST_TRACKING` = 0.5 rad, 30x the worst error of a tracking controller);
  truncated at the scenario's length (1000 agent steps for 10 s). As the reward is never
  negative, ending early never beats tracking.
- **Observation** (float32, :data:`TASK_OBS_DIM` = 16, clipped to +-10): see
  :func:`task_observation`.

:class:`TaskBatch` runs N such episodes over one :class:`dzarm.envs.batch.ArmBatch`;
:class:`DeadZoneArmTrackEnv` is its N = 1 case and :class:`DeadZoneArmTrackVectorEnv` its N
case (``gym.make_vec(..., vectorization_mode="vector_entry_point")``), sub-env i seeded with
s + i giving the single env's episode seeded s + i.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from dzarm.envs import validation
from dzarm.envs.arm_env import initial_state_option, resolve_scenario, reward_option
from dzarm.envs.batch import LOST_TRACKING, MAX_ARMS, ArmBatch, RewardParams, expand_seeds
from dzarm.envs.compiled import kernel
from dzarm.envs.episodes import (
    EpisodeBook,
    check_hold,
    record_final,
    reset_mask,
    spec_with_length,
)
from dzarm.envs.observation import DDTHETA_D, DTHETA, DTHETA_D, THETA, THETA_D
from dzarm.envs.params import FloatArray, Truth
from dzarm.envs.rendering import render_first_arm
from dzarm.envs.scenarios import Scenario

TRACK_ID = "dzarm/DeadZoneArmTrack-v0"
TASK_TORQUE_LIMIT = (20.0, 10.0)
"""Torque of a full action, per joint [N m] (module docstring)."""
DEFAULT_HOLD = 20
"""Control steps an action is held: 10 ms at the 0.5 ms control period."""
TASK_OBS_DIM = 16
OBS_BOUND = 10.0
"""Observations are clipped to [-OBS_BOUND, OBS_BOUND]."""
ERROR_UNIT, RATE_ERROR_UNIT = 1e-3, 1e-2
"""The symlog units of the error features [rad], [rad/s]."""
_SYMLOG_NORM = math.log1p(1e3)  # symlog(1 rad / 1 mrad): 1 rad maps to 1
INFO_KEYS = ("time", "tracking_error", "commanded_torque", "applied_torque", "torque_rms",
             "diverged", "lost_tracking")  # fmt: skip
"""Per-arm info of each agent step (the last control step's values; ``torque_rms`` over the
hold)."""


@kernel()
def _symlog(x, unit, out):  # pragma: no cover  (compiled)
    """``out = sign(x) ln(1 + |x| / unit) / ln(1 + 1000)``, NaN kept, (N, 2).

    Compiled, so ``log1p`` is libm's like the simulator's functions: numpy's own ``log1p``
    dispatches SIMD variants by CPU (AVX-512), which would make the features CPU-dependent.
    """
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            v = x[i, j]
            magnitude = math.log1p(abs(v) / unit) / _SYMLOG_NORM
            out[i, j] = magnitude if v > 0.0 else (-magnitude if v < 0.0 else v)


def task_observation(obs: FloatArray, last_action: FloatArray) -> NDArray[np.float32]:
    """The agent's 16 features from the arm's observations (N, 10) and held actions (N, 2).

    ====  =====================================================  ==========================
    0-1   measured error e = theta - theta_d, symlog            sign(e) ln(1 + |e| / 1 mrad)
                                                                 / ln(1001): 1 rad -> 1
    2-3   rate error de, symlog                                  unit 10 mrad/s
    4-5   theta / pi                                             measured
    6-7   dtheta / 10 rad/s                                      measured
    8-9   theta_d / 2 rad
    10-11 dtheta_d / 10 rad/s
    12-13 ddtheta_d / 40 rad/s^2
    14-15 the action held over the last agent step               in [-1, 1]
    ====  =====================================================  ==========================

    The log scale keeps the features informative from 1 rad down to micro-radians. Non-finite
    values (a diverged arm) become 0; all are clipped to +-:data:`OBS_BOUND`.
    """
    e = obs[:, THETA : THETA + 2] - obs[:, THETA_D : THETA_D + 2]
    de = obs[:, DTHETA : DTHETA + 2] - obs[:, DTHETA_D : DTHETA_D + 2]
    out = np.empty((obs.shape[0], TASK_OBS_DIM))
    _symlog(np.ascontiguousarray(e), ERROR_UNIT, out[:, 0:2])
    _symlog(np.ascontiguousarray(de), RATE_ERROR_UNIT, out[:, 2:4])
    out[:, 4:6] = obs[:, THETA : THETA + 2] / np.pi
    out[:, 6:8] = obs[:, DTHETA : DTHETA + 2] / 10.0
    out[:, 8:10] = obs[:, THETA_D : THETA_D + 2] / 2.0
    out[:, 10:12] = obs[:, DTHETA_D : DTHETA_D + 2] / 10.0
    out[:, 12:14] = obs[:, DDTHETA_D : DDTHETA_D + 2] / 40.0
    out[:, 14:16] = last_action
    np.nan_to_num(out, copy=False, nan=0.0, posinf=OBS_BOUND, neginf=-OBS_BOUND)
    return np.clip(out, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def task_spaces() -> tuple[spaces.Box[np.float32], spaces.Box[np.float32]]:
    """The agent's (observation, action) spaces, float32."""
    obs = spaces.Box(-OBS_BOUND, OBS_BOUND, (TASK_OBS_DIM,), dtype=np.float32)
    return obs, spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


HoldResult = tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]
"""``(reward, terminated, truncated, info)`` of one agent step, arrays over arms."""
TorqueSource = Callable[[FloatArray, NDArray[np.bool_]], FloatArray]
"""``torque(obs, active)``: commanded torques (N, 2) [N m] for the arms' observations (N, 10)
at one control step; ``active`` says which arms step."""


class TaskBatch:
    """N task episodes of one scenario over one :class:`ArmBatch` (module docstring).

    An agent step holds a torque source for ``hold`` control steps. An arm that ends within
    the hold is frozen for the rest of it; the reward of a hold is the sum of its control steps'
    rewards over ``hold``, so a short last hold earns less.

    Args:
        num_arms: Batch size, >= 1.
        scenario: Scenario (timing overrides applied).
        hold: Control steps per agent step, >= 1.
        reward: Per-control-step reward parameters.
        max_episode_steps: Agent steps per episode; the scenario's length by default.
        lost_tracking: The joint error that ends an episode [rad], > 0.
    """

    def __init__(
        self,
        num_arms: int,
        scenario: Scenario,
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
        lost_tracking: float = LOST_TRACKING,
    ) -> None:
        self.hold = check_hold(validation.integer("hold", hold), scenario)
        self.lost_tracking = validation.real_number("lost_tracking", lost_tracking, positive=True)
        self.scenario = scenario
        self.sim = ArmBatch(validation.integer("num_envs", num_arms, 1, MAX_ARMS), scenario, reward)
        self.sim.tips = False  # the task needs no tips; rendering turns them on
        control_steps = scenario.max_episode_steps
        if max_episode_steps is not None:
            control_steps = validation.integer("max_episode_steps", max_episode_steps) * self.hold
        self.max_episode_steps = -(-control_steps // self.hold)
        self.book = EpisodeBook(self.num_arms, control_steps)
        self.last_action = np.zeros((self.num_arms, 2))
        self.lost = np.zeros(self.num_arms, dtype=bool)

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
        self.book.start(arms)
        self.last_action[arms] = 0.0
        self.lost[arms] = False

    def observe(self) -> NDArray[np.float32]:
        """The agent observations of every arm now, (N, 16)."""
        return task_observation(self.sim.obs, self.last_action)

    def run(self, torque: TorqueSource) -> HoldResult:
        """Step the active arms for one hold; returns ``(reward, terminated, truncated, info)``.

        ``info`` holds :data:`INFO_KEYS` (arrays over arms).
        """
        sim, book, n = self.sim, self.book, self.num_arms
        total, sq, count = np.zeros(n), np.zeros(n), np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        for _ in range(self.hold):
            active = book.active.copy()
            everyone = active.all()
            tau = torque(sim.obs, active)
            sim.step(tau, None if everyone else active)
            total += sim.reward if everyone else np.where(active, sim.reward, 0.0)
            usq = (sim.commanded**2).sum(axis=1)
            sq += usq if everyone else np.where(active, usq, 0.0)
            count += active
            lost = sim.lost_tracking(active, self.lost_tracking)
            self.lost |= lost
            term, trunc = book.advance(sim.diverged | lost)
            terminated |= term
            truncated |= trunc
            if not book.active.any():
                break
        info = self.info(np.sqrt(sq / (2.0 * np.maximum(count, 1.0))))
        return total / self.hold, terminated, truncated, info

    def info(self, torque_rms: FloatArray | None = None) -> dict[str, Any]:
        """:data:`INFO_KEYS` of every arm now (``torque_rms`` 0 unless given), arrays over arms."""
        sim = self.sim
        return {
            "time": sim.t.copy(),
            "tracking_error": sim.tracking_error(),
            "commanded_torque": sim.commanded.copy(),
            "applied_torque": sim.applied.copy(),
            "torque_rms": np.zeros(self.num_arms) if torque_rms is None else torque_rms,
            "diverged": sim.diverged.copy(),
            "lost_tracking": self.lost.copy(),
        }

    def run_actions(self, actions: FloatArray) -> HoldResult:
        """:meth:`run` holding normalised actions (N, 2), clipped to [-1, 1]."""
        a = np.clip(actions, -1.0, 1.0)
        self.last_action[:] = a
        tau = a * np.asarray(TASK_TORQUE_LIMIT)
        return self.run(lambda obs, active: tau)


def _actions(name: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    return validation.float_array(name, value, shape)


class DeadZoneArmTrackEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """The arm as an RL tracking task, one episode at a time (``dzarm/DeadZoneArmTrack-v0``).

    ## Description

    The two-link arm with unknown actuator dead-zones of :class:`dzarm.envs.DeadZoneArmEnv`
    (same physics, scenarios and seeds), driven by a normalised torque held for 10 ms, to
    track the scenario's reference (eq. 49, or the episode's drawn one). Training
    distribution: ``randomized`` (the default); evaluation: ``paper`` and the held-out
    ``test`` scenarios.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the torque of each joint over :data:`TASK_TORQUE_LIMIT`
    ((20, 10) N m), held for ``hold`` control steps (20 x 0.5 ms by default). Clipped to [-1, 1].

    ## Observation Space

    ``Box(-10, 10, (16,), float32)``, :func:`task_observation`: log-scaled measured errors and
    rate errors, the measured state, the reference and its derivatives, the held action.
    Sensor noise, when the scenario has it, enters the measured entries.

    ## Rewards

    The per-control-step tracking reward of :class:`dzarm.envs.RewardParams` (in [0, 1]; 1 mrad
    RMS earns 0.63, 0.1 mrad 0.87) averaged over the hold, so each agent step earns in [0, 1]
    and a 10 s episode at most 1000.

    ## Episode End

    Terminated when the arm diverges (|theta| > 2 pi or |dtheta| > 50 rad/s) or loses
    tracking (a true joint error above 0.5 rad, ``info["lost_tracking"]``); truncated at the
    scenario's length (``spec.max_episode_steps``: 1000 agent steps for 10 s).

    ## Info

    ``time`` [s], ``tracking_error`` (2,) true theta - theta_d [rad], ``commanded_torque`` and
    ``applied_torque`` (2,) [N m] of the last control step, ``torque_rms`` over the hold [N m],
    ``diverged``, ``lost_tracking``, and ``truth`` (the true plant; diagnostic only).

    ## Arguments

    ``scenario`` (default ``"randomized"``), ``hold`` (control steps per action, default 20),
    ``reward`` (:class:`dzarm.envs.RewardParams`), ``render_mode`` (``None`` or
    ``"rgb_array"``). ``reset(options={"initial_state": x0})`` starts from ``x0``.

    ## Version History

    - v0: initial release (issue 14).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 100}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | Scenario = "randomized",
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or 'rgb_array', got {validation.brief(render_mode)}"
            )
        self.batch = TaskBatch(1, resolve_scenario(scenario), hold, reward_option(reward))
        self.batch.sim.tips = render_mode is not None
        self.scenario = self.batch.scenario
        self.observation_space, self.action_space = task_spaces()
        self.render_mode = render_mode
        self._trail: deque[tuple[float, float]] = deque(maxlen=200)
        self._started = False
        self._spec: EnvSpec | None = None

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode (the scenario's length over the hold)."""
        return self.batch.max_episode_steps

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` set by ``gym.make``, with ``max_episode_steps`` = the episode length."""
        return spec_with_length(self._spec, self.max_episode_steps, vector=False)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Draw a new episode (``options``: ``initial_state``).

        Raises:
            ValueError: For a bad seed or option, before anything changes.
        """
        seed = validation.seed("reset(seed=...)", seed)
        x0 = validation.options(options, ("initial_state",)).get("initial_state")
        initial = None if x0 is None else initial_state_option(x0)
        if seed is not None:
            self._np_random = ArmBatch.seeded_rng(self.scenario, seed)
            self._np_random_seed = seed
        batch = self.batch
        batch.sim.rngs[0] = self.np_random
        batch.restart(np.array([0]), [None], initial)
        self._started = True
        if self.render_mode is not None:
            self._trail.clear()
            self._trail.append((float(batch.sim.tip[0, 0]), float(batch.sim.tip[0, 1])))
        return batch.observe()[0], self._info(batch.info())

    def step(self, action: Any) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for one agent period (class docstring)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        batch = self.batch
        if not batch.book.active[0]:
            raise RuntimeError("the episode has ended; call reset()")
        a = _actions("action", action, (2,))
        reward, terminated, truncated, values = batch.run_actions(a.reshape(1, 2))
        if self.render_mode is not None:
            self._trail.append((float(batch.sim.tip[0, 0]), float(batch.sim.tip[0, 1])))
        info = self._info(values)
        return batch.observe()[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def _info(self, values: dict[str, Any]) -> dict[str, Any]:
        info: dict[str, Any] = {key: value[0] for key, value in values.items()}
        info["time"], info["torque_rms"] = float(info["time"]), float(info["torque_rms"])
        for flag in ("diverged", "lost_tracking"):
            info[flag] = bool(info[flag])
        info["truth"] = self.truth
        return info

    def render(self) -> np.ndarray | None:
        """The arm, its recent tip positions and the reference tip (RGB image)."""
        return render_first_arm(self.render_mode, self._started, self.batch.sim, list(self._trail))

    @property
    def truth(self) -> Truth:
        """The current episode's true plant (diagnostic only)."""
        episode = self.batch.sim.episode(0)
        if episode is None:
            raise RuntimeError("call reset() first")
        return episode.truth

    @property
    def state(self) -> FloatArray:
        """The true (noise-free) state (diagnostic only)."""
        return self.batch.sim.state[0].copy()


class DeadZoneArmTrackVectorEnv(VectorEnv[NDArray[np.float32], NDArray[np.float32], FloatArray]):
    """:class:`DeadZoneArmTrackEnv` for N arms at once, SAME_STEP autoreset.

    ``reset(seed=s)`` seeds sub-env i with s + i; a finished sub-env restarts within the same
    step, its last observation and info in ``info["final_obs"]`` and ``info["final_info"]``.
    ``info`` holds :data:`INFO_KEYS` with their ``_<key>`` masks.

    Args:
        num_envs: Number of arms.
        scenario: Scenario name or object (default ``"randomized"``).
        hold: Control steps per action.
        reward: Per-control-step reward parameters.
        max_episode_steps: Agent steps per episode; the scenario's length by default.
        render_mode: Only ``None``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012
    per_env_attributes = ("truths",)
    """Attributes with one entry per sub-env (for ``SB3VecEnv.get_attr``)."""

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario = "randomized",
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(
                f"the vector env does not render; got render_mode={validation.brief(render_mode)}"
            )
        self.batch = TaskBatch(num_envs, resolve_scenario(scenario), hold, reward_option(reward),
                               max_episode_steps)  # fmt: skip
        self.scenario = self.batch.scenario
        self.num_envs = self.batch.num_arms
        self.single_observation_space, self.single_action_space = task_spaces()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._started = False
        self._mask = np.ones(self.num_envs, dtype=bool)
        self._spec: EnvSpec | None = None

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode."""
        return self.batch.max_episode_steps

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` set by ``gym.make_vec``, with ``max_episode_steps`` = the length."""
        return spec_with_length(self._spec, self.max_episode_steps, vector=True)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value

    @property
    def truths(self) -> list[Truth]:
        """The true plant of each sub-env's current episode (diagnostic only)."""
        return [e.truth for e in self.batch.sim.episodes if e is not None]

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every sub-env (or those of ``options["reset_mask"]``).

        Raises:
            ValueError: For a bad seed or option, before any sub-env restarts.
        """
        mask = reset_mask(options, self.num_envs, self._started)
        seeds = expand_seeds(seed, self.num_envs)
        self.batch.restart(np.flatnonzero(mask), seeds)
        self._started = True
        info = self._with_masks(self.batch.info())
        truths = np.empty(self.num_envs, dtype=object)
        truths[:] = self.truths
        info["truth"], info["_truth"] = truths, self._mask.copy()
        return self.batch.observe(), info

    def _with_masks(self, values: dict[str, Any]) -> dict[str, Any]:
        info: dict[str, Any] = {}
        for key, value in values.items():
            info[key], info[f"_{key}"] = value, self._mask.copy()
        return info

    def step(
        self, actions: Any
    ) -> tuple[NDArray[np.float32], FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold ``actions`` (num_envs, 2) for one agent period; ended sub-envs restart."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = _actions("actions", actions, (self.num_envs, 2))
        reward, terminated, truncated, values = self.batch.run_actions(a)
        info = self._with_masks(values)
        obs = self.batch.observe()
        done = terminated | truncated
        if done.any():
            record_final(info, done, obs)
            self.batch.restart(np.flatnonzero(done), [None] * self.num_envs)
            obs[done] = self.batch.observe()[done]
            fresh = self.batch.info()  # what a restarted sub-env's reset() would say
            for key in INFO_KEYS:
                info[key][done] = fresh[key][done]
        return obs, reward, terminated, truncated, info


def register_track_envs() -> None:
    """Register :data:`TRACK_ID` (scenario ``randomized``; any other with ``scenario=``)."""
    from dzarm.envs.registration import EnvEntry, register_once

    register_once(TRACK_ID, entry_point=EnvEntry("dzarm.envs.task:DeadZoneArmTrackEnv"),
                  vector_entry_point="dzarm.envs.task:DeadZoneArmTrackVectorEnv")  # fmt: skip
