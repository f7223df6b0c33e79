"""The dead-zone two-link arm: parameters, dynamics, scenarios and the Gymnasium env.

Importing this package registers ``DeadZoneArm-v0`` (scenario ``paper`` by default, 10 s) and
one ``DeadZoneArm-<scenario>-v0`` per scenario, each with its own ``TimeLimit``, and
``ResidualDeadZoneArm-v0`` (residual RL on top of an analytic controller, :mod:`train.residual`).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from envs.arm_env import DeadZoneArmEnv
from envs.batch import RewardParams
from envs.params import (
    NOMINAL_ARM,
    PAPER_DEADZONE,
    ArmParams,
    DeadZoneParams,
    Disturbance,
    Reference,
    SensorNoise,
    TimeParams,
    Truth,
)
from envs.scenarios import SCENARIOS, TEST_SET, Range, Scenario, get_scenario
from envs.vector_env import DeadZoneArmVectorEnv

__all__ = [
    "NOMINAL_ARM",
    "PAPER_DEADZONE",
    "SCENARIOS",
    "TEST_SET",
    "ArmParams",
    "DeadZoneArmEnv",
    "DeadZoneArmVectorEnv",
    "DeadZoneParams",
    "Disturbance",
    "Range",
    "Reference",
    "RewardParams",
    "Scenario",
    "SensorNoise",
    "TimeParams",
    "Truth",
    "get_scenario",
    "scenario_env_id",
]

ENV_ID = "DeadZoneArm-v0"
RESIDUAL_ENV_ID = "ResidualDeadZoneArm-v0"
"""Residual RL on top of a controller; episodes last the scenario's length (train.residual)."""


def scenario_env_id(name: str) -> str:
    """The registered id whose TimeLimit matches scenario ``name``: ``DeadZoneArm-<name>-v0``."""
    return f"DeadZoneArm-{name}-v0"


def _register() -> None:
    entry = "envs.arm_env:DeadZoneArmEnv"
    vector_entry = "envs.vector_env:DeadZoneArmVectorEnv"
    ids: dict[str, tuple[str, dict[str, str]]] = {ENV_ID: ("paper", {})} | {
        scenario_env_id(n): (n, {"scenario": n}) for n in SCENARIOS
    }
    for env_id, (name, kwargs) in ids.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=entry,
                vector_entry_point=vector_entry,
                max_episode_steps=SCENARIOS[name].max_episode_steps,
                kwargs=kwargs,
            )

    # The residual-RL env composes a controller, so it lives in train/; only its id is here
    # (a lazy string entry point: importing envs imports nothing from train). Its episodes end
    # at the scenario's own length, enforced inside (any hold), so no outer TimeLimit.
    if RESIDUAL_ENV_ID not in registry:
        register(id=RESIDUAL_ENV_ID, entry_point="train.residual:make_residual_env")


_register()
