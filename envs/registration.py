"""Gymnasium ids of the arm, all in the ``dzarm/`` namespace.

- ``dzarm/DeadZoneArm-v0``: scenario ``paper`` (any other with ``scenario=``);
- ``dzarm/DeadZoneArm-<scenario>-v0``: one per scenario.

The ids register no ``max_episode_steps``: a step count would hold for one control period
only. The envs end each episode at its scenario's length in seconds themselves, whatever
``control_period`` or ``scenario`` ``gym.make`` passes, and report it as
``env.spec.max_episode_steps``; ``gym.make(..., max_episode_steps=N)`` still adds a
``TimeLimit`` of N steps, and ``gym.make_vec(..., max_episode_steps=N)`` sets the vector env's.

Both have a ``vector_entry_point``, so ``gym.make_vec(..., vectorization_mode=
"vector_entry_point")`` builds :class:`dzarm.envs.DeadZoneArmVectorEnv`. Importing
:mod:`dzarm.envs` registers them (Gymnasium 1.x loads no plugins by itself); from a fresh
interpreter, ``gym.make("dzarm.envs:dzarm/DeadZoneArm-v0")`` imports and makes in one call.
The un-namespaced ids of version 0.1 still work and warn (:func:`register_legacy`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable
from typing import Any

from gymnasium.envs.registration import load_env_creator, register, registry

NAMESPACE = "dzarm"
ENV_ID = f"{NAMESPACE}/DeadZoneArm-v0"
"""The default id: scenario ``paper``."""


def scenario_env_id(name: str, namespace: str | None = NAMESPACE) -> str:
    """The id of scenario ``name``: ``dzarm/DeadZoneArm-<name>-v0``."""
    return f"{namespace}/DeadZoneArm-{name}-v0" if namespace else f"DeadZoneArm-{name}-v0"


class DeprecatedId:
    """Entry point of an old id: warns once per make, then builds what the new id builds.

    Args:
        old: The deprecated id.
        new: The id to use instead.
        entry_point: ``module:attr`` of the creator, loaded on first use.
    """

    def __init__(self, old: str, new: str, entry_point: str) -> None:
        self.old, self.new, self.entry_point = old, new, entry_point

    def __call__(self, **kwargs: Any) -> Any:
        """Warn, then build the env (or vector env) with ``kwargs``."""
        warnings.warn(
            f"the env id {self.old!r} is deprecated and will be removed; use {self.new!r} "
            f"(after `import dzarm.envs`)",
            DeprecationWarning,
            stacklevel=3,  # the caller of gym.make / gym.make_vec
        )
        creator: Callable[..., Any] = load_env_creator(self.entry_point)
        return creator(**kwargs)


def register_once(env_id: str, **spec: Any) -> None:
    """``gymnasium.register`` unless ``env_id`` is already registered (re-imports are no-ops)."""
    if env_id not in registry:
        register(id=env_id, **spec)


def register_arm_envs(scenarios: Iterable[str]) -> None:
    """Register the namespaced ids (and the legacy aliases) of the named scenarios.

    No id carries ``max_episode_steps``: the envs end their episodes at the scenario's length
    in seconds (module docstring).
    """
    names = list(scenarios)
    entry = "dzarm.envs.arm_env:DeadZoneArmEnv"
    vector = "dzarm.envs.vector_env:DeadZoneArmVectorEnv"
    ids = {ENV_ID: "paper"} | {scenario_env_id(name): name for name in names}
    for env_id, name in ids.items():
        kwargs = {} if env_id == ENV_ID else {"scenario": name}
        register_once(env_id, entry_point=entry, vector_entry_point=vector, kwargs=kwargs)
    old_ids = {"DeadZoneArm-v0": ENV_ID} | {
        scenario_env_id(name, None): scenario_env_id(name) for name in names
    }
    for old, new in old_ids.items():
        spec = registry[new]
        register_legacy(old, new, entry, vector, max_episode_steps=spec.max_episode_steps,
                        kwargs=spec.kwargs)  # fmt: skip


def register_legacy(
    old: str, new: str, entry_point: str, vector_entry_point: str | None = None, **spec: Any
) -> None:
    """Register the deprecated id ``old`` as an alias of ``new`` that warns when made."""
    vector = None if vector_entry_point is None else DeprecatedId(old, new, vector_entry_point)
    register_once(old, entry_point=DeprecatedId(old, new, entry_point),
                  vector_entry_point=vector, **spec)  # fmt: skip
