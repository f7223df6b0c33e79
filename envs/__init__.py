"""The dead-zone two-link arm: parameters, dynamics, scenarios and the Gymnasium env.

Importing this package registers ``dzarm/DeadZoneArm-v1`` (scenario ``paper``), one
``dzarm/DeadZoneArm-<scenario>-v1`` per scenario, and the RL task ``dzarm/DeadZoneArmTrack-v0``
(:mod:`dzarm.envs.task`); every env ends its episodes at the scenario's length in seconds
(:mod:`dzarm.envs.registration`). :func:`register_element` adds an actuator element to the
chain (:mod:`dzarm.envs.elements`), :func:`register_scenario` a scenario to the registry.
This is the lowest layer: it imports no other ``dzarm`` package.
"""

from __future__ import annotations

from dzarm.envs.arm_env import DeadZoneArmEnv
from dzarm.envs.batch import RewardParams
from dzarm.envs.elements import Element, register_element
from dzarm.envs.params import (
    NOMINAL_ARM,
    PAPER_DEADZONE,
    ArmParams,
    DeadZoneParams,
    Disturbance,
    PointToPoint,
    Reference,
    SensorNoise,
    SineSum,
    TimeParams,
    Truth,
)
from dzarm.envs.registration import ENV_ID, register_arm_envs, scenario_env_id
from dzarm.envs.scenarios import (
    SCENARIOS,
    TEST_SET,
    TRAINING_REFERENCES,
    PointToPointDraw,
    Range,
    ReferenceMix,
    Scenario,
    SineSumDraw,
    get_scenario,
    register_scenario,
)
from dzarm.envs.task import (
    TRACK_ID,
    DeadZoneArmTrackEnv,
    DeadZoneArmTrackVectorEnv,
    register_track_envs,
)
from dzarm.envs.vector_env import DeadZoneArmVectorEnv

__all__ = [
    "ENV_ID",
    "NOMINAL_ARM",
    "PAPER_DEADZONE",
    "SCENARIOS",
    "TEST_SET",
    "TRACK_ID",
    "TRAINING_REFERENCES",
    "ArmParams",
    "DeadZoneArmEnv",
    "DeadZoneArmTrackEnv",
    "DeadZoneArmTrackVectorEnv",
    "DeadZoneArmVectorEnv",
    "DeadZoneParams",
    "Disturbance",
    "Element",
    "PointToPoint",
    "PointToPointDraw",
    "Range",
    "Reference",
    "ReferenceMix",
    "RewardParams",
    "Scenario",
    "SensorNoise",
    "SineSum",
    "SineSumDraw",
    "TimeParams",
    "Truth",
    "get_scenario",
    "register_element",
    "register_scenario",
    "scenario_env_id",
]

register_arm_envs(SCENARIOS)
register_track_envs()
