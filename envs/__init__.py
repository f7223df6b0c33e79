"""The dead-zone two-link arm: parameters, dynamics, scenarios and the Gymnasium env.

Importing this package registers ``DeadZoneArm-v0`` (scenario ``paper`` by default, 10 s) and
one ``DeadZoneArm-<scenario>-v0`` per scenario, each with its own ``TimeLimit``.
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

__all__ = [
    "NOMINAL_ARM",
    "PAPER_DEADZONE",
    "SCENARIOS",
    "TEST_SET",
    "ArmParams",
    "DeadZoneArmEnv",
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


def scenario_env_id(name: str) -> str:
    """The registered id whose TimeLimit matches scenario ``name``: ``DeadZoneArm-<name>-v0``."""
    return f"DeadZoneArm-{name}-v0"


def _register() -> None:
    entry = "envs.arm_env:DeadZoneArmEnv"
    if ENV_ID not in registry:
        register(
            id=ENV_ID, entry_point=entry, max_episode_steps=SCENARIOS["paper"].max_episode_steps
        )
    for name, scenario in SCENARIOS.items():
        env_id = scenario_env_id(name)
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=entry,
                max_episode_steps=scenario.max_episode_steps,
                kwargs={"scenario": name},
            )


_register()
