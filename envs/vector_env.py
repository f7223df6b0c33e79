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

from dzarm.envs import validation
from dzarm.envs.arm_env import resolve_scenario, reward_option
from dzarm.envs.batch import RewardParams
from dzarm.envs.episode_batch import ArmEpisodes, BatchVectorEnv, HeldTorque
from dzarm.envs.observation import action_space, observation_space
from dzarm.envs.scenarios import Scenario

INFO_KEYS = ArmEpisodes.info_keys
"""The per-sub-env info entries of every step (each with its ``_<key>`` mask)."""


class DeadZoneArmVectorEnv(BatchVectorEnv):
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
        sc = resolve_scenario(scenario, control_period, substeps)
        batch = ArmEpisodes(num_envs, sc, reward_option(reward), max_episode_steps)
        self._adopt(batch, observation_space(), action_space(sc.torque_limit), render_mode)
        self.control_period = sc.time.control_period
        """The control period [s]; ``dt`` is its Gymnasium name."""
        self.dt = self.control_period

    @property
    def max_episode_steps(self) -> int:
        """Truncation length of every sub-env [control steps]; settable."""
        return int(self.batch.book.limit[0])

    @max_episode_steps.setter
    def max_episode_steps(self, steps: int) -> None:
        self.batch.book.limit[:] = validation.integer("max_episode_steps", steps, 1)

    def actor(self, actions: Any) -> HeldTorque:
        """Commanded torques ``actions`` (num_envs, 2) [N m], checked."""
        tau = validation.float_array("actions", actions, (self.num_envs, 2), "N m")
        return HeldTorque(np.ascontiguousarray(tau))
