"""Adapter from a native Gymnasium ``VectorEnv`` to Stable-Baselines3's ``VecEnv``.

SB3 does not accept a Gymnasium ``VectorEnv``. :class:`SB3VecEnv` wraps one whose autoreset
mode is ``SAME_STEP`` (like :class:`dzarm.envs.DeadZoneArmVectorEnv`) and translates its API:
``dones = terminated | truncated``, per-env info dicts with ``terminal_observation`` and
``TimeLimit.truncated`` as SB3 expects, and ``seed()`` / ``set_options()`` applied on the next
``reset()``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)


class SB3VecEnv(VecEnv):
    """Stable-Baselines3 view of a Gymnasium ``VectorEnv`` with same-step autoreset.

    Args:
        env: The vector env; its ``metadata["autoreset_mode"]`` must be ``SAME_STEP``.
    """

    def __init__(self, env: VectorEnv) -> None:
        mode = env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a SAME_STEP autoreset vector env, got {mode!r}")
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> VecEnvObs:
        """Reset every sub-env, using seeds given to ``seed()`` once."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = next((o for o in self._options if o), None)
        obs, info = self.env.reset(seed=seeds, options=options)  # type: ignore[arg-type]
        self.reset_infos = self._split(info)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Step the vector env; finished sub-envs are already reset (SAME_STEP)."""
        assert self._actions is not None, "step_async() must come first"
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        dones = terminated | truncated
        infos = self._split(info)
        final = info.get("final_obs")
        final_info = self._split(info.get("final_info", {}))
        for k in np.flatnonzero(dones):
            infos[k] = {**final_info[k], "terminal_observation": final[k]}  # type: ignore[index]
        for i, item in enumerate(infos):
            item["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), dones, infos

    def _split(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        """Gymnasium's dict of masked arrays -> SB3's list of per-env dicts."""
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key, value in info.items():
            if key.startswith("_") or key in ("final_obs", "final_info"):
                continue
            mask = info.get(f"_{key}", np.ones(self.num_envs, bool))
            for i in np.flatnonzero(mask):
                out[i][key] = value[i]
        return out

    def close(self) -> None:
        """Close the vector env."""
        self.env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each requested sub-env.

        A native vector env has no sub-env objects: an attribute it lists in
        ``per_env_attributes`` holds one entry per sub-env and is indexed; any other attribute
        is shared by every sub-env, so each index gets the same value.
        """
        value = getattr(self.env, attr_name)
        if attr_name in getattr(self.env, "per_env_attributes", ()):
            return [value[i] for i in self._indices(indices)]
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute shared by every sub-env; it cannot be set for some of them only.

        Raises:
            ValueError: If ``indices`` names only some of the sub-envs.
        """
        if sorted(set(self._indices(indices))) != list(range(self.num_envs)):
            raise ValueError(
                f"{attr_name!r} is shared by all {self.num_envs} sub-envs of the native vector "
                f"env; set it with indices=None, not for {list(self._indices(indices))} alone"
            )
        setattr(self.env, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method per sub-env. Only ``reset`` exists per sub-env here.

        ``env_method("reset", seed=s, options=..., indices=idx)`` resets just those sub-envs
        (``options["reset_mask"]`` of the vector env) and returns ``(obs, info)`` of each.

        Raises:
            NotImplementedError: For any other method: a native vector env has no sub-env
                objects to call it on.
        """
        if method_name != "reset" or method_args:
            raise NotImplementedError(
                f"SB3VecEnv.env_method supports only 'reset' (with seed= and options=); a native "
                f"vector env has no sub-env objects to call {method_name!r} on"
            )
        return self._reset_sub_envs(self._indices(indices), **method_kwargs)

    def _reset_sub_envs(
        self, indices: Sequence[int], seed: int | None = None, options: dict[str, Any] | None = None
    ) -> list[tuple[Any, dict[str, Any]]]:
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[list(indices)] = True
        seeds: list[int | None] = [None] * self.num_envs
        if seed is not None:
            for i in indices:
                seeds[i] = seed
        options = {**(options or {}), "reset_mask": mask}
        obs, info = self.env.reset(seed=seeds, options=options)  # type: ignore[arg-type]
        infos = self._split(info)
        return [(obs[i], infos[i]) for i in indices]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Sub-envs of a native vector env carry no Gymnasium wrappers."""
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices) if isinstance(indices, Iterable) else [int(indices)]
