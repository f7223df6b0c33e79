"""``DeadZoneArmVectorEnv``: N arms in one native Gymnasium ``VectorEnv`` (no Python loop per arm).

Made by ``gym.make_vec("DeadZoneArm-v0", num_envs=N, vectorization_mode="vector_entry_point")``.
It steps all arms with the same compiled kernel as :class:`envs.DeadZoneArmEnv`
(:class:`envs.batch.ArmBatch`), so sub-env i seeded with s gives bit-for-bit the episode of the
single env seeded with s.

- **Seeding**: ``reset(seed=s)`` seeds sub-env i with ``s + i`` (Gymnasium's convention);
  a list gives one seed per sub-env. Each sub-env draws its own scenario episode.
- **Autoreset**: ``AutoresetMode.SAME_STEP``. When sub-env i terminates (divergence) or is
  truncated (``max_episode_steps``, the scenario's length by default), the returned
  observation is already the first one of its next episode; the last observation and info of
  the finished episode are in ``info["final_obs"][i]`` and ``info["final_info"]``, with the
  masks ``info["_final_obs"]`` and ``info["final_info"]["_<key>"]``.
- **Info**: arrays with a leading ``num_envs`` axis plus a boolean mask ``_<key>``
  (Gymnasium's array-plus-mask convention): ``time``, ``commanded_torque``,
  ``applied_torque``, ``tip``, ``reference_tip``, ``diverged``. The true plants are in
  ``reset``'s ``info["truth"]`` (an object array) and in :attr:`truths`, as a diagnostic.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from envs.arm_env import resolve_scenario
from envs.batch import OBS_DIM, ArmBatch, RewardParams, expand_seeds
from envs.params import FloatArray, Truth
from envs.scenarios import Scenario

INFO_KEYS = ("time", "commanded_torque", "applied_torque", "tip", "reference_tip", "diverged")


class DeadZoneArmVectorEnv(VectorEnv[FloatArray, FloatArray, FloatArray]):
    """A batch of :class:`envs.DeadZoneArmEnv` episodes stepped together (see module docstring).

    Args:
        num_envs: Number of arms, >= 1.
        scenario: Scenario name or object (default ``"paper"``).
        control_period: Overrides the scenario's control period [s].
        substeps: RK4 steps per control period.
        reward: Reward weights.
        max_episode_steps: Truncation length; the scenario's length when None.
        render_mode: Only ``None`` is supported.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario = "paper",
        control_period: float | None = None,
        substeps: int | None = None,
        reward: RewardParams | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError(f"the vector env does not render; got render_mode={render_mode!r}")
        self.scenario = resolve_scenario(scenario, control_period, substeps)
        self.num_envs = int(num_envs)
        self.max_episode_steps = (
            self.scenario.max_episode_steps if max_episode_steps is None else max_episode_steps
        )
        if self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        self.dt = self.scenario.time.control_period
        limit = np.asarray(self.scenario.torque_limit, dtype=np.float64)
        self.single_action_space = spaces.Box(-limit, limit, dtype=np.float64)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), dtype=np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self._sim = ArmBatch(self.num_envs, self.scenario, reward)
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._started = False
        self._mask = np.ones(self.num_envs, dtype=np.bool_)

    @property
    def truths(self) -> list[Truth]:
        """The true plant of each sub-env's current episode (diagnostic only)."""
        return [e.truth for e in self._sim.episodes if e is not None]

    def _reset_arms(self, arms: np.ndarray, seeds: list[int | None]) -> None:
        self._sim.restart(arms, seeds)
        self._steps[arms] = 0

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Reset every sub-env (or those of ``options["reset_mask"]``) and return the batch."""
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(self.num_envs, bool)), dtype=bool)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: 'reset_mask'")
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        if not self._started and not mask.all():
            raise ValueError("the first reset() must reset every sub-env")
        self._reset_arms(np.flatnonzero(mask), expand_seeds(seed, self.num_envs))
        self._started = True
        info = self._info()
        truths = np.empty(self.num_envs, dtype=object)
        truths[:] = self.truths
        info["truth"] = truths
        info["_truth"] = self._mask.copy()
        return self._sim.obs.copy(), info

    def step(
        self, actions: Any
    ) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with commanded torques ``actions`` (num_envs, 2) [N m]."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        tau = np.asarray(actions, dtype=np.float64)
        if tau.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2) [N m], got shape {tau.shape}"
            )
        if not np.isfinite(tau).all():
            raise ValueError("actions must be finite [N m]; got NaN or inf")
        sim = self._sim
        sim.step(np.ascontiguousarray(tau))
        self._steps += 1
        terminated = sim.diverged.copy()
        truncated = (self._steps >= self.max_episode_steps) & ~terminated
        reward = sim.reward.copy()
        info = self._info()
        done = terminated | truncated
        if done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = sim.obs[i].copy()
            final_info = {k: v for k, v in info.items()}
            for key in INFO_KEYS:
                final_info[f"_{key}"] = done.copy()
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
            self._reset_arms(np.flatnonzero(done), [None] * self.num_envs)
            fresh = self._info()
            for key in INFO_KEYS:
                info[key] = fresh[key]
        return sim.obs.copy(), reward, terminated, truncated, info

    def _info(self) -> dict[str, Any]:
        sim = self._sim
        values = {
            "time": sim.t.copy(),
            "commanded_torque": sim.commanded.copy(),
            "applied_torque": sim.applied.copy(),
            "tip": sim.tip.copy(),
            "reference_tip": sim.ref_tip.copy(),
            "diverged": sim.diverged.copy(),
        }
        info: dict[str, Any] = {}
        for key, value in values.items():
            info[key], info[f"_{key}"] = value, self._mask.copy()
        return info
