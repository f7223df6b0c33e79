"""The controller interface shared by the harness, the residual-RL wrapper and SB3-style code.

A controller maps observations of :class:`dzarm.envs.DeadZoneArmEnv` to commanded torques. It is
batched: it holds the adaptive state of N arms, and ``act`` takes ``(N, 10)`` observations
(or one ``(10,)`` observation) and returns ``(N, 2)`` (or ``(2,)``) torques [N m], integrating
its adaptation over one control period per call. It sees only the observation, the nominal
model and its own gains, never the env's true parameters.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.observation import OBS_DIM
from dzarm.envs.params import DEFAULT_CONTROL_PERIOD

FloatArray = NDArray[np.float64]


class Controller(ABC):
    """Base class: batched, stateful, with an SB3-style ``predict`` adapter.

    Attributes:
        name: Registry name.
        dt: Control period over which ``act`` integrates the adaptation [s].
    """

    name: str = "controller"

    def __init__(self, dt: float = DEFAULT_CONTROL_PERIOD) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"{type(self).__name__}.dt must be > 0 [s], got {dt!r}")
        self.dt = float(dt)
        self.num_arms = 0

    @abstractmethod
    def reset(self, num_arms: int = 1) -> None:
        """Reset the adaptive state of ``num_arms`` arms to its initial value."""

    @abstractmethod
    def _act(self, obs: FloatArray) -> FloatArray:
        """Torques (N, 2) for observations (N, 10); advances the adaptation by ``dt``."""

    def act(self, obs: Any) -> FloatArray:
        """Commanded torque [N m] for one ``(10,)`` or a batch ``(N, 10)`` of observations."""
        x = np.asarray(obs, dtype=np.float64)
        single = x.ndim == 1
        batch = x.reshape(1, -1) if single else x
        if batch.ndim != 2 or batch.shape[1] != OBS_DIM:
            raise ValueError(
                f"observation must have shape ({OBS_DIM},) or (N, {OBS_DIM}), got {x.shape}"
            )
        if self.num_arms != batch.shape[0]:
            if self.num_arms == 0:
                self.reset(batch.shape[0])
            else:
                raise ValueError(
                    f"{self.name} was reset for {self.num_arms} arm(s) but got a batch of "
                    f"{batch.shape[0]}; call reset({batch.shape[0]}) first"
                )
        tau = self._act(np.ascontiguousarray(batch))
        return tau[0] if single else tau

    def set_references(self, rows: FloatArray) -> None:  # noqa: B027  (optional hook)
        """Tell the controller each arm's reference ``[A1, A2, w]`` (eq. 49), (N, 3).

        The task, not the plant: the harness calls it after ``reset``. The paper's laws read
        theta_d from the observation and ignore it; a learned controller may scale by it.
        """

    def estimates(self) -> dict[str, FloatArray]:
        """The adaptive estimates by name, each with a leading arm axis (empty if none)."""
        return {}

    def predict(
        self,
        observation: Any,
        state: tuple[FloatArray, ...] | None = None,
        episode_start: FloatArray | None = None,
        deterministic: bool = True,
    ) -> tuple[FloatArray, tuple[FloatArray, ...] | None]:
        """SB3-style policy adapter: ``(action, state)``; ``episode_start`` resets those arms.

        The controller's adaptive state lives in the object, so ``state`` is passed through.
        """
        obs = np.asarray(observation, dtype=np.float64)
        n = 1 if obs.ndim == 1 else obs.shape[0]
        if episode_start is not None and np.any(episode_start):
            if self.num_arms != n or np.all(episode_start):
                self.reset(n)
            else:
                self.reset_arms(np.asarray(episode_start, dtype=bool))
        return self.act(obs), state

    def reset_arms(self, mask: NDArray[np.bool_]) -> None:
        """Reset only the arms where ``mask`` is True (default: the whole batch)."""
        self.reset(self.num_arms)

    def describe(self) -> dict[str, Any]:
        """Gains and settings as plain data, for logs and metadata."""
        return {"name": self.name, "dt": self.dt}
