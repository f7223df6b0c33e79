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
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from dzarm.envs import validation
from dzarm.envs.arm_env import resolve_scenario, reward_option
from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import LOST_TRACKING, RewardParams
from dzarm.envs.compiled import kernel
from dzarm.envs.episode_batch import (
    DEFAULT_HOLD,
    BatchEnv,
    BatchVectorEnv,
    EpisodeBatch,
    HeldTorque,
    HoldResult,
)
from dzarm.envs.episodes import EpisodeBook
from dzarm.envs.observation import DDTHETA_D, DTHETA, DTHETA_D, THETA, THETA_D
from dzarm.envs.scenarios import Scenario

TRACK_ID = "dzarm/DeadZoneArmTrack-v0"
TASK_TORQUE_LIMIT = (20.0, 10.0)
"""Torque of a full action, per joint [N m] (module docstring)."""
TASK_OBS_DIM = 16
OBS_BOUND = 10.0
"""Observations are clipped to [-OBS_BOUND, OBS_BOUND]."""
ERROR_UNIT, RATE_ERROR_UNIT = 1e-3, 1e-2
"""The symlog units of the error features [rad], [rad/s]."""
_SYMLOG_NORM = math.log1p(1e3)  # symlog(1 rad / 1 mrad): 1 rad maps to 1
INFO_KEYS = (
    "time",
    "tracking_error",
    "commanded_torque",
    "applied_torque",
    "torque_rms",
    "diverged",
    "lost_tracking",
)
"""Per-arm info of each agent step (:data:`dzarm.envs.episode_batch.INFO`: the last control
step's values; ``torque_rms`` per joint over the hold)."""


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


TorqueSource = Callable[[FloatArray, NDArray[np.bool_]], FloatArray]
"""``torque(obs, active)``: commanded torques (N, 2) [N m] for the arms' observations (N, 10)
at one control step; ``active`` says which arms step."""


class _Source:
    """A :data:`TorqueSource` as the loop's actor."""

    def __init__(self, torque: TorqueSource, book: EpisodeBook) -> None:
        self.torque, self.book = torque, book

    def act(self, obs: FloatArray) -> FloatArray:
        return self.torque(obs, self.book.active.copy())


class TaskBatch(EpisodeBatch):
    """N task episodes of one scenario (module docstring): an :class:`EpisodeBatch`.

    An agent step holds normalised actions (or any torque source) for ``hold`` control steps.

    Args:
        num_arms: Batch size, >= 1.
        scenario: Scenario (timing overrides applied).
        hold: Control steps per agent step, >= 1.
        reward: Per-control-step reward parameters.
        max_episode_steps: Agent steps per episode; the scenario's length by default.
        lost_tracking: The joint error that ends an episode [rad], > 0.
    """

    info_keys = INFO_KEYS

    def __init__(
        self,
        num_arms: int,
        scenario: Scenario,
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
        lost_tracking: float = LOST_TRACKING,
    ) -> None:
        lost_tracking = validation.real_number("lost_tracking", lost_tracking, positive=True)
        # the task needs no tips; rendering turns them on
        super().__init__(
            num_arms, scenario, hold, reward, max_episode_steps, lost_tracking, tips=False
        )
        self.last_action = np.zeros((self.num_arms, 2))

    def on_restart(self, arms: int | NDArray[np.int64]) -> None:
        """A new episode starts from a zero last action."""
        self.last_action[arms] = 0.0

    def features(self, obs: FloatArray) -> NDArray[np.float32]:
        """The agent observations (N, 16) (:func:`task_observation`)."""
        return task_observation(obs, self.last_action)

    def run(self, torque: TorqueSource) -> HoldResult:
        """Step the active arms for one hold; returns ``(reward, terminated, truncated, info)``.

        ``info`` holds :data:`INFO_KEYS` (arrays over arms).
        """
        return self.hold_step(_Source(torque, self.book))

    def held(self, actions: FloatArray) -> HeldTorque:
        """The actor holding normalised actions (N, 2), clipped to [-1, 1] (the last action)."""
        a = np.clip(actions, -1.0, 1.0)
        self.last_action[:] = a
        return HeldTorque(a * np.asarray(TASK_TORQUE_LIMIT))

    def run_actions(self, actions: FloatArray) -> HoldResult:
        """:meth:`run` holding normalised actions (N, 2), clipped to [-1, 1]."""
        return self.hold_step(self.held(actions))


class DeadZoneArmTrackEnv(BatchEnv):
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
    ``applied_torque`` (2,) [N m] of the last control step, ``torque_rms`` (2,) per joint over
    the hold [N m],
    ``diverged``, ``lost_tracking``, and ``truth`` (the true plant; diagnostic only).

    ## Arguments

    ``scenario`` (default ``"randomized"``), ``hold`` (control steps per action, default 20),
    ``reward`` (:class:`dzarm.envs.RewardParams`), ``render_mode`` (``None`` or
    ``"rgb_array"``). ``reset(options={"initial_state": x0})`` starts from ``x0``.

    ## Version History

    - v0: initial release.
    """

    batch: TaskBatch

    def __init__(
        self,
        scenario: str | Scenario = "randomized",
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        render_mode: str | None = None,
    ) -> None:
        batch = TaskBatch(1, resolve_scenario(scenario), hold, reward_option(reward))
        self._adopt(batch, *task_spaces(), render_mode)

    def actor(self, action: Any) -> HeldTorque:
        """Hold ``action`` (2,), clipped to [-1, 1], times :data:`TASK_TORQUE_LIMIT`."""
        a = validation.float_array("action", action, (2,)).reshape(1, 2)
        return self.batch.held(a)


class DeadZoneArmTrackVectorEnv(BatchVectorEnv):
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

    batch: TaskBatch

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario = "randomized",
        hold: int = DEFAULT_HOLD,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        batch = TaskBatch(
            num_envs, resolve_scenario(scenario), hold, reward_option(reward), max_episode_steps
        )
        self._adopt(batch, *task_spaces(), render_mode)

    def actor(self, actions: Any) -> HeldTorque:
        """Hold ``actions`` (num_envs, 2), clipped to [-1, 1], times :data:`TASK_TORQUE_LIMIT`."""
        a = validation.float_array("actions", actions, (self.num_envs, 2))
        return self.batch.held(a)


def register_track_envs() -> None:
    """Register :data:`TRACK_ID` (scenario ``randomized``; any other with ``scenario=``)."""
    from dzarm.envs.registration import EnvEntry, register_once

    register_once(
        TRACK_ID,
        entry_point=EnvEntry("dzarm.envs.task:DeadZoneArmTrackEnv"),
        vector_entry_point="dzarm.envs.task:DeadZoneArmTrackVectorEnv",
    )
