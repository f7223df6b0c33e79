"""Pure RL on ``dzarm/DeadZoneArmTrack-v0``: a trained policy as a controller for the harness.

:class:`TrackController` replays the task's agent loop (:class:`dzarm.envs.task.TaskBatch`)
inside the harness: every ``hold`` control steps it computes the task's 16 features
(:func:`dzarm.envs.task.task_observation`) from the raw observations and the action it held,
asks the policy for a new action, clips it to [-1, 1] and holds the torque
``a * TASK_TORQUE_LIMIT``. So the harness evaluates a policy exactly as it was trained (a test
checks the harness episode against the env's, bit for bit). The one difference is the end of an
episode: the task ends one that loses tracking (a true joint error above 0.5 rad), the harness
runs it to its length and counts it in its ``lost tracking`` column.

The controller ``track`` (``track:PATH.safetensors``, a policy saved by ``dzarm train --task
track``, its recipe ``PATH.json`` beside it) is registered by :mod:`dzarm.train`, which
importing this module imports first; the ``dzarm.controllers`` entry point ``track`` names this
module, so ``make_controller`` imports it when the name is missing. Neither imports torch or
SB3.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dzarm.controllers import Controller
from dzarm.controllers.base import control_period_argument
from dzarm.controllers.mlp import MlpActor
from dzarm.envs import validation
from dzarm.envs.arrays import FloatArray
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD
from dzarm.envs.task import DEFAULT_HOLD, TASK_TORQUE_LIMIT, TRACK_ID, task_observation
from dzarm.train.actor import deterministic_actor, policy_actions

TRACK_CONTROLLER = "track"
"""The registered name: ``track:PATH.safetensors``."""


class TrackController(Controller):
    """A policy trained on the Track task, as one batched controller (module docstring).

    Args:
        policy: An SB3 model or policy (anything with ``predict``) trained on the Track task;
            an SB3 ``MlpPolicy`` is evaluated by the float64 kernel, all due arms in one call,
            from a copy of its weights taken at ``reset``
            (:func:`dzarm.train.actor.deterministic_actor`).
        hold: Control steps an action is held (the task's ``hold`` it was trained with).
        control_period: Control period [s] (``dt``: its deprecated name).
        name: Registry name.
    """

    def __init__(
        self,
        policy: Any,
        hold: int = DEFAULT_HOLD,
        control_period: float = DEFAULT_CONTROL_PERIOD,
        name: str = TRACK_CONTROLLER,
        *,
        dt: float | None = None,
    ) -> None:
        super().__init__(control_period_argument(control_period, dt, "TrackController"))
        self.policy = policy
        self.hold = validation.integer("hold", hold, 1, 100_000)
        self.name = name
        self.limit = np.asarray(TASK_TORQUE_LIMIT, dtype=np.float64)
        self.last_action = np.zeros((0, 2))
        self._since_action = np.zeros(0, dtype=np.int64)
        self._active = np.ones(0, dtype=bool)
        self._actor: MlpActor | None = None

    def reset(self, num_arms: int = 1) -> None:
        """Start ``num_arms`` arms afresh (the task's zero last action); copy the weights."""
        self.num_arms = num_arms
        self._actor = deterministic_actor(self.policy)
        self.last_action = np.zeros((num_arms, 2))
        self._since_action = np.zeros(num_arms, dtype=np.int64)
        self._active = np.ones(num_arms, dtype=bool)

    def set_active(self, active: Any) -> None:
        """Ask the policy only for the arms in ``active``, (N,) bool (the others finished)."""
        self._active = np.array(active, dtype=bool).reshape(self.num_arms)

    def reset_arms(self, mask: Any) -> None:
        """Start the arms in ``mask`` afresh (they are active again)."""
        mask = np.asarray(mask, dtype=bool).reshape(self.num_arms)
        self.last_action[mask] = 0.0
        self._since_action[mask] = 0
        self._active[mask] = True

    def compute_torque(self, obs: FloatArray) -> FloatArray:
        """The policy's held torque (asks the policy every ``hold`` steps)."""
        due = self._since_action % self.hold == 0
        ask = np.flatnonzero(due & self._active)
        if len(ask):
            features = task_observation(obs[ask], self.last_action[ask])
            rows = np.arange(len(ask), dtype=np.int64)
            a = policy_actions(self.policy, self._actor, features, rows)
            if not np.isfinite(a).all():
                bad = a[~np.isfinite(a).all(axis=1)][0]
                raise ValueError(f"{self.name}: the policy returned a non-finite action {bad}")
            self.last_action[ask] = np.clip(a, -1.0, 1.0)
        self._since_action += 1
        return self.last_action * self.limit

    def describe(self) -> dict[str, Any]:
        """The task, its hold and torque scale."""
        return {
            **super().describe(),
            "task": TRACK_ID,
            "hold": self.hold,
            "torque_limit": list(TASK_TORQUE_LIMIT),
        }
