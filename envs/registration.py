"""Gymnasium ids of the arm, all in the ``dzarm/`` namespace.

- ``dzarm/DeadZoneArm-v1``: scenario ``paper`` (any other with ``scenario=``);
- ``dzarm/DeadZoneArm-<scenario>-v1``: one per scenario.

Version 1 changed the reward: the v0 reward was negative, so a 2-step crash
out-scored 10 s of tracking; the v1 reward is in [0, 1] per control step
(:class:`dzarm.envs.batch.RewardParams`, docs/model.md §7). No v0 id is registered: no id
keeps the old reward, and ``gym.make("dzarm/DeadZoneArm-v0")`` raises Gymnasium's
``DeprecatedEnv`` ("Environment version v0 for `dzarm/DeadZoneArm` is deprecated. Please use
`dzarm/DeadZoneArm-v1` instead.").

The ids register no ``max_episode_steps``: a step count would hold for one control period
only. The envs end each episode at its scenario's length in seconds themselves, whatever
``control_period`` or ``scenario`` ``gym.make`` passes, and report it as
``env.spec.max_episode_steps``; ``gym.make(..., max_episode_steps=N)`` still adds a
``TimeLimit`` of N steps, and ``gym.make_vec(..., max_episode_steps=N)`` sets the vector env's.

Both have a ``vector_entry_point``, so ``gym.make_vec(..., vectorization_mode=
"vector_entry_point")`` builds :class:`dzarm.envs.DeadZoneArmVectorEnv`. Importing
:mod:`dzarm.envs` registers them (Gymnasium 1.x loads no plugins by itself); from a fresh
interpreter, ``gym.make("dzarm.envs:dzarm/DeadZoneArm-v1")`` imports and makes in one call.
The un-namespaced ids of version 0.1 are removed: making one raises a ``DeprecatedEnv`` that
names the id to use (:func:`register_removed`).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from typing import Any, NoReturn

import gymnasium as gym
from gymnasium.envs.registration import register, registry
from gymnasium.error import DeprecatedEnv

NAMESPACE = "dzarm"
VERSION = 1
"""The version of every ``dzarm/`` id (v1: the reward in [0, 1] per control step)."""
ENV_ID = f"{NAMESPACE}/DeadZoneArm-v{VERSION}"
"""The default id: scenario ``paper``."""


def scenario_env_id(name: str) -> str:
    """The id of scenario ``name``: ``dzarm/DeadZoneArm-<name>-v1``."""
    return f"{NAMESPACE}/DeadZoneArm-{name}-v{VERSION}"


class RemovedId:
    """Entry point of a removed id: making it raises ``DeprecatedEnv`` naming the new id.

    Args:
        old: The removed id.
        new: The id to use instead.
        why: What changed, for the message.
    """

    def __init__(self, old: str, new: str, why: str) -> None:
        self.old, self.new, self.why = old, new, why

    @property
    def message(self) -> str:
        """The one-line error of :meth:`__call__`."""
        return (
            f"the env id {self.old!r} was removed: {self.why}; use {self.new!r} "
            f"(after `import {self.new_package}`)"
        )

    @property
    def new_package(self) -> str:
        """The package whose import registers the new id."""
        return "dzarm.train" if "Residual" in self.new else "dzarm.envs"

    def __call__(self, **kwargs: Any) -> NoReturn:
        """Raise ``DeprecatedEnv`` (``gym.make`` and ``gym.make_vec`` call this)."""
        raise DeprecatedEnv(self.message)


class EnvEntry:
    """Entry point of an id: builds the env class ``target`` (``"module:Class"``).

    Gymnasium's ``make()`` reads a class entry point's ``metadata`` and, for a ``render_mode``
    outside its ``render_modes``, calls ``str`` methods on it before the env is built
    (``AttributeError`` for ``render_mode=3``). An ``EnvEntry`` has no ``metadata``, so
    ``make()`` passes every ``render_mode`` through and the env's own check refuses a bad one
    in one line; ``"human"`` and ``"rgb_array_list"`` get the wrappers ``make()`` would add.

    Args:
        target: ``"module:Class"`` of the env.
    """

    def __init__(self, target: str) -> None:
        self.target = target

    def __repr__(self) -> str:
        return f"EnvEntry({self.target!r})"

    def __call__(self, **kwargs: Any) -> Any:
        """Build the env (``gym.make`` calls this with the id's and the caller's kwargs)."""
        from gymnasium.wrappers import HumanRendering, RenderCollection

        module, _, name = self.target.partition(":")
        env_class: type[gym.Env[Any, Any]] = getattr(importlib.import_module(module), name)
        mode = kwargs.get("render_mode")
        modes = env_class.metadata.get("render_modes", [])
        if isinstance(mode, str) and mode not in modes:
            if mode == "human" and "rgb_array" in modes:
                return HumanRendering(env_class(**{**kwargs, "render_mode": "rgb_array"}))
            if mode.endswith("_list") and mode.removesuffix("_list") in modes:
                return RenderCollection(
                    env_class(**{**kwargs, "render_mode": mode.removesuffix("_list")})
                )
        return env_class(**kwargs)


REWARD_CHANGE = "v1 has a new reward, in [0, 1] per step, under which crashing never pays"
"""Why the v0 ids are gone, for the messages of the removed ids."""


def register_once(env_id: str, **spec: Any) -> None:
    """``gymnasium.register`` unless ``env_id`` is already registered (re-imports are no-ops)."""
    if env_id not in registry:
        register(id=env_id, **spec)


def register_arm_envs(scenarios: Iterable[str]) -> None:
    """Register the namespaced ids of the named scenarios (and the removed ids of 0.1).

    No id carries ``max_episode_steps``: the envs end their episodes at the scenario's length
    in seconds (module docstring).
    """
    names = list(scenarios)
    entry = EnvEntry("dzarm.envs.arm_env:DeadZoneArmEnv")
    vector = "dzarm.envs.vector_env:DeadZoneArmVectorEnv"
    ids = {ENV_ID: "paper"} | {scenario_env_id(name): name for name in names}
    for env_id, name in ids.items():
        kwargs = {} if env_id == ENV_ID else {"scenario": name}
        register_once(env_id, entry_point=entry, vector_entry_point=vector, kwargs=kwargs)
    old_ids = {"DeadZoneArm-v0": ENV_ID} | {
        f"DeadZoneArm-{name}-v0": scenario_env_id(name) for name in names
    }
    for old, new in old_ids.items():
        register_removed(old, new)


def register_removed(old: str, new: str, why: str = REWARD_CHANGE) -> None:
    """Register the un-namespaced id ``old`` of version 0.1 as removed in favour of ``new``.

    ``gym.make(old)`` and ``gym.make_vec(old, ...)`` raise ``DeprecatedEnv`` with a message
    that names ``new``. (Unregistered, ``old`` would only get Gymnasium's "Environment
    `DeadZoneArm` doesn't exist."; pointing it at ``new`` would give a v0 id the v1 reward.)
    """
    removed = RemovedId(old, new, why)
    register_once(old, entry_point=removed, vector_entry_point=removed)
