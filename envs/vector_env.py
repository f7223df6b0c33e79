"""``DeadZoneArmVectorEnv``: N arms in one native Gymnasium ``VectorEnv`` (no Python loop per arm).

Made by ``gym.make_vec("dzarm/DeadZoneArm-v1", num_envs=N,
vectorization_mode="vector_entry_point")``. It steps all arms with the same compiled kernel as
:class:`dzarm.envs.DeadZoneArmEnv` (:class:`dzarm.envs.batch.ArmBatch`), so sub-env i seeded
with s gives bit-for-bit the episode of the single env seeded with s.

- **Seeding**: ``reset(seed=s)`` seeds sub-env i with ``s + i`` (Gymnasium's convention);
  a list gives one seed per sub-env. Each sub-env draws its own scenario episode.
- **Autoreset**: ``AutoresetMode.SAME_STEP``. When sub-env i terminates (divergence) or is
  truncated (``max_episode_steps``, the scenario's length in seconds at the control period by
  default; on the last step ``truncated`` is True even if the arm also diverged, as under
  Gymnasium's ``TimeLimit``), the returned
  observation is already the first one of its next episode; the last observation and info of
  the finished episode are in ``info["final_obs"][i]`` and ``info["final_info"]``, with the
  masks ``info["_final_obs"]`` and ``info["final_info"]["_<key>"]``.
- **Info**: arrays with a leading ``num_envs`` axis plus a boolean mask ``_<key>``
  (Gymnasium's array-plus-mask convention): ``time``, ``commanded_torque``,
  ``applied_torque``, ``tip``, ``reference_tip``, ``diverged``. The true plants are in
  ``reset``'s ``info["truth"]`` (an object array) and in :attr:`truths`, as a diagnostic.
- **Checks**: every argument is checked with a one-line ``ValueError``; ``reset`` checks its
  seeds (integers >= 0 or None, no floats or bools) and ``options["reset_mask"]`` (a boolean
  array of shape ``(num_envs,)``) before it restarts any arm.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from dzarm.envs import validation
from dzarm.envs.arm_env import resolve_scenario, reward_option
from dzarm.envs.batch import MAX_ARMS, ArmBatch, RewardParams, expand_seeds
from dzarm.envs.episodes import EpisodeBook, record_final, reset_mask, spec_with_length
from dzarm.envs.observation import action_space, observation_space
from dzarm.envs.params import FloatArray, Truth
from dzarm.envs.scenarios import Scenario

INFO_KEYS = ("time", "commanded_torque", "applied_torque", "tip", "reference_tip", "diverged")
"""The per-sub-env info entries of every step (each with its ``_<key>`` mask)."""


class DeadZoneArmVectorEnv(VectorEnv[FloatArray, FloatArray, FloatArray]):
    """A batch of :class:`dzarm.envs.DeadZoneArmEnv` episodes stepped together (module docstring).

    Args:
        num_envs: Number of arms, an integer >= 1.
        scenario: Scenario name or object (default ``"paper"``).
        control_period: Overrides the scenario's control period [s], a finite number > 0.
        substeps: RK4 steps per control period, an integer in [1, 10000].
        reward: Reward weights (:class:`dzarm.envs.batch.RewardParams`) or None.
        max_episode_steps: Truncation length [control steps], an integer >= 1; the scenario's
            length in seconds at the control period when None.
        render_mode: Only ``None`` is supported.

    Raises:
        ValueError: For any invalid argument, naming it.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}  # noqa: RUF012
    per_env_attributes = ("truths",)
    """Attributes with one entry per sub-env (for ``SB3VecEnv.get_attr``)."""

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
        num_envs = validation.integer("num_envs", num_envs, 1, MAX_ARMS)
        if render_mode is not None:
            raise ValueError(
                f"the vector env does not render; got render_mode={validation.brief(render_mode)}"
            )
        self.scenario = resolve_scenario(scenario, control_period, substeps)
        reward = reward_option(reward)
        if max_episode_steps is not None:
            max_episode_steps = validation.integer("max_episode_steps", max_episode_steps, 1)
        self.num_envs = num_envs
        self.dt = self.scenario.time.control_period
        self.single_action_space = action_space(self.scenario.torque_limit)
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self._sim = ArmBatch(self.num_envs, self.scenario, reward)
        limit = self.scenario.max_episode_steps if max_episode_steps is None else max_episode_steps
        self._book = EpisodeBook(self.num_envs, limit)
        self._started = False
        self._mask = np.ones(self.num_envs, dtype=np.bool_)
        self._spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The ``EnvSpec`` set by ``gym.make_vec``, with ``max_episode_steps`` = the limit."""
        return spec_with_length(self._spec, self.max_episode_steps, vector=True)

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = value

    @property
    def max_episode_steps(self) -> int:
        """Truncation length of every sub-env [control steps]; settable."""
        return int(self._book.limit[0])

    @max_episode_steps.setter
    def max_episode_steps(self, steps: int) -> None:
        self._book.limit[:] = validation.integer("max_episode_steps", steps, 1)

    @property
    def truths(self) -> list[Truth]:
        """The true plant of each sub-env's current episode (diagnostic only)."""
        return [e.truth for e in self._sim.episodes if e is not None]

    def _reset_arms(self, arms: np.ndarray, seeds: list[int | None]) -> None:
        self._sim.restart(arms, seeds)
        self._book.start(arms)

    # Arrays returned by step and reset are the simulator's own outputs, not copies: before
    # writing, the simulator moves to new memory (ArmBatch.detach_outputs), so what a caller
    # holds is never rewritten. That saves a copy of every output on every step.

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Reset every sub-env (or those of ``options["reset_mask"]``) and return the batch.

        Raises:
            ValueError: For a bad seed or option, before any sub-env is restarted.
        """
        mask = reset_mask(options, self.num_envs, self._started)
        seeds = expand_seeds(seed, self.num_envs)  # both checked before any arm restarts
        self._sim.detach_outputs(every_row=False)
        self._reset_arms(np.flatnonzero(mask), seeds)
        self._started = True
        info = self._info()
        truths = np.empty(self.num_envs, dtype=object)
        truths[:] = self.truths
        info["truth"] = truths
        info["_truth"] = self._mask.copy()
        return self._sim.obs, info

    def step(
        self, actions: Any
    ) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with commanded torques ``actions`` (num_envs, 2) [N m]."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        tau = validation.float_array("actions", actions, (self.num_envs, 2), "N m")
        sim = self._sim
        sim.detach_outputs(every_row=True)
        sim.step(np.ascontiguousarray(tau))
        terminated, truncated = self._book.advance(sim.diverged)
        info, reward = self._info(), sim.reward
        done = terminated | truncated
        if done.any():
            record_final(info, done, sim.obs)
            reward = reward.copy()  # the restart zeroes the ended arms' rewards
            self._reset_arms(np.flatnonzero(done), [None] * self.num_envs)
            info["time"] = sim.t.copy()  # the other entries are sim's arrays: already updated
        return sim.obs, reward, terminated, truncated, info

    def _info(self) -> dict[str, Any]:
        sim = self._sim
        values = (sim.t.copy(), sim.commanded, sim.applied, sim.tip, sim.ref_tip, sim.diverged)
        info: dict[str, Any] = {}
        for key, value in zip(INFO_KEYS, values, strict=True):
            info[key], info[f"_{key}"] = value, self._mask.copy()
        return info
