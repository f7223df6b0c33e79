"""Validation of the parameter dataclasses: every invalid value is a ValueError naming it."""

from __future__ import annotations

import math
from dataclasses import fields, replace

import numpy as np
import pytest

from dzarm.envs import (
    NOMINAL_ARM,
    PAPER_DEADZONE,
    SCENARIOS,
    ArmParams,
    DeadZoneParams,
    Disturbance,
    Range,
    Reference,
    Scenario,
    SensorNoise,
    TimeParams,
)
from dzarm.envs.scenarios import InitialState

ARM_FIELDS = [f.name for f in fields(ArmParams)]
NON_FINITE = [math.nan, math.inf, -math.inf]


# --- ArmParams -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ARM_FIELDS)
@pytest.mark.parametrize("value", [0.0, -1.0, -1e-12])
def test_arm_rejects_non_positive(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=rf"ArmParams\.{name} must be > 0"):
        ArmParams(**{name: value})


@pytest.mark.parametrize("name", ARM_FIELDS)
@pytest.mark.parametrize("value", NON_FINITE)
def test_arm_rejects_non_finite(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=rf"ArmParams\.{name} must be finite"):
        ArmParams(**{name: value})


def test_nominal_arm_is_the_paper_table() -> None:
    assert NOMINAL_ARM == ArmParams(
        m1=12.27, m2=2.083, l1=0.2, l2=0.2, r1=0.063, r2=0.080, I1=0.1149, I2=0.0144
    )


def test_nominal_beta_matches_spec() -> None:
    np.testing.assert_allclose(NOMINAL_ARM.beta, [0.274651, 0.027731, 0.033328], rtol=0, atol=1e-6)


def test_beta_formula() -> None:
    p = ArmParams(m1=3.0, m2=2.0, l1=0.5, l2=0.4, r1=0.2, r2=0.1, I1=0.05, I2=0.02)
    a1 = 0.05 + 3.0 * 0.2**2 + 0.02 + 2.0 * (0.5**2 + 0.1**2)
    a2 = 0.02 + 2.0 * 0.1**2
    a3 = 2.0 * 0.5 * 0.1
    np.testing.assert_allclose(p.beta, [a1, a2, a3], rtol=1e-15)


def test_arm_params_are_frozen_floats() -> None:
    p = ArmParams(m1=12)
    assert isinstance(p.m1, float)
    with pytest.raises(AttributeError):
        p.m1 = 1.0  # type: ignore[misc]


def test_payload_rejects_negative_and_non_finite() -> None:
    with pytest.raises(ValueError, match=r"payload mass must be >= 0"):
        NOMINAL_ARM.with_payload(-0.1)
    with pytest.raises(ValueError, match=r"payload mass must be finite"):
        NOMINAL_ARM.with_payload(math.nan)


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_mass_scale_rejects_invalid(value: float) -> None:
    with pytest.raises(ValueError, match=r"mass_scale must be"):
        NOMINAL_ARM.scaled(value)


# --- DeadZoneParams --------------------------------------------------------------------------


def test_paper_deadzone_values() -> None:
    assert PAPER_DEADZONE.b_r == (2.0, 0.5)
    assert PAPER_DEADZONE.b_l == (-2.0, -0.5)
    assert PAPER_DEADZONE.mu_r == (1.0, 1.0)
    assert PAPER_DEADZONE.mu_l == (1.0, 1.0)


def test_deadzone_mu_l_defaults_to_mu_r() -> None:
    """Assumption A2: equal slopes on both sides unless told otherwise."""
    dz = DeadZoneParams(mu_r=(0.7, 1.3))
    assert dz.mu_l == (0.7, 1.3)
    dz2 = DeadZoneParams(mu_r=(0.7, 1.3), mu_l=(0.9, 1.1))
    assert dz2.mu_l == (0.9, 1.1)
    np.testing.assert_array_equal(dz.as_array(), [[2.0, 0.5], [-2.0, -0.5], [0.7, 1.3], [0.7, 1.3]])


@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("value", [0.0, -0.5])
def test_deadzone_rejects_non_positive_b_r(joint: int, value: float) -> None:
    b_r = [2.0, 0.5]
    b_r[joint] = value
    with pytest.raises(ValueError, match=rf"DeadZoneParams\.b_r\[{joint}\] must be > 0"):
        DeadZoneParams(b_r=tuple(b_r))  # type: ignore[arg-type]


@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("value", [0.0, 0.5])
def test_deadzone_rejects_non_negative_b_l(joint: int, value: float) -> None:
    b_l = [-2.0, -0.5]
    b_l[joint] = value
    with pytest.raises(ValueError, match=rf"DeadZoneParams\.b_l\[{joint}\] must be < 0"):
        DeadZoneParams(b_l=tuple(b_l))  # type: ignore[arg-type]


@pytest.mark.parametrize("side", ["mu_r", "mu_l"])
@pytest.mark.parametrize("joint", [0, 1])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_deadzone_rejects_non_positive_slopes(side: str, joint: int, value: float) -> None:
    mu = [1.0, 1.0]
    mu[joint] = value
    with pytest.raises(ValueError, match=rf"DeadZoneParams\.{side}\[{joint}\] must be > 0"):
        DeadZoneParams(**{side: tuple(mu)})


@pytest.mark.parametrize("name", ["b_r", "b_l", "mu_r", "mu_l"])
@pytest.mark.parametrize("value", NON_FINITE)
def test_deadzone_rejects_non_finite(name: str, value: float) -> None:
    good = {"b_r": 2.0, "b_l": -2.0, "mu_r": 1.0, "mu_l": 1.0}[name]
    with pytest.raises(ValueError, match=rf"DeadZoneParams\.{name}\[1\] must be finite"):
        DeadZoneParams(**{name: (good, value)})


@pytest.mark.parametrize("name", ["b_r", "b_l", "mu_r", "mu_l"])
@pytest.mark.parametrize("value", [(1.0,), (1.0, 1.0, 1.0), ()])
def test_deadzone_rejects_wrong_length(name: str, value: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match=rf"DeadZoneParams\.{name} must have one value per joint"):
        DeadZoneParams(**{name: value})


def test_deadzone_rejects_scalar() -> None:
    with pytest.raises(ValueError, match=r"DeadZoneParams\.b_r must be a pair"):
        DeadZoneParams(b_r=2.0)  # type: ignore[arg-type]


# --- Disturbance -----------------------------------------------------------------------------


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_disturbance_rejects_non_positive_decay(value: float) -> None:
    with pytest.raises(ValueError, match=r"Disturbance\.l2_decay must be > 0"):
        Disturbance(l2_decay=value)


@pytest.mark.parametrize("value", NON_FINITE)
@pytest.mark.parametrize("name", ["l2_decay", "l2_frequency", "persistent_frequency"])
def test_disturbance_rejects_non_finite_scalars(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=rf"Disturbance\.{name} must be finite"):
        Disturbance(**{name: value})


@pytest.mark.parametrize("value", NON_FINITE)
@pytest.mark.parametrize(
    "name", ["l2_amplitude", "persistent_amplitude", "l2_phase", "persistent_phase"]
)
def test_disturbance_rejects_non_finite_pairs(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=rf"Disturbance\.{name}\[0\] must be finite"):
        Disturbance(**{name: (value, 0.0)})


def test_disturbance_evaluates_its_formula() -> None:
    d = Disturbance(
        l2_amplitude=(2.0, 0.5),
        l2_decay=2.0,
        l2_frequency=3.0,
        persistent_amplitude=(0.5, 0.15),
        persistent_frequency=1.5,
        l2_phase=(0.1, 0.2),
        persistent_phase=(0.3, 0.4),
    )
    t = np.array([0.0, 0.7, 3.0])
    expected = np.stack(
        [
            a * np.exp(-t / 2.0) * np.sin(3.0 * t + ph) + ap * np.sin(1.5 * t + pp)
            for a, ph, ap, pp in [(2.0, 0.1, 0.5, 0.3), (0.5, 0.2, 0.15, 0.4)]
        ],
        -1,
    )
    np.testing.assert_allclose(d(t), expected, rtol=1e-14, atol=1e-15)
    assert d.active
    assert not Disturbance().active


# --- SensorNoise, Reference, TimeParams ------------------------------------------------------


@pytest.mark.parametrize("name", ["theta_std", "dtheta_std"])
def test_sensor_noise_rejects_negative(name: str) -> None:
    with pytest.raises(ValueError, match=rf"SensorNoise\.{name} must be >= 0"):
        SensorNoise(**{name: -1e-6})


@pytest.mark.parametrize("name", ["theta_std", "dtheta_std"])
@pytest.mark.parametrize("value", NON_FINITE)
def test_sensor_noise_rejects_non_finite(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=rf"SensorNoise\.{name} must be finite"):
        SensorNoise(**{name: value})


def test_sensor_noise_zero_is_valid_and_inactive() -> None:
    assert not SensorNoise().active
    assert SensorNoise(theta_std=1e-4).active


@pytest.mark.parametrize("value", [0.0, -4.0])
def test_reference_rejects_non_positive_frequency(value: float) -> None:
    with pytest.raises(ValueError, match=r"Reference\.frequency must be > 0"):
        Reference(frequency=value)


@pytest.mark.parametrize("value", NON_FINITE)
def test_reference_rejects_non_finite(value: float) -> None:
    with pytest.raises(ValueError, match=r"Reference\.frequency must be finite"):
        Reference(frequency=value)
    with pytest.raises(ValueError, match=r"Reference\.amplitude\[1\] must be finite"):
        Reference(amplitude=(0.9, value))


def test_reference_is_eq_49() -> None:
    t = np.array([0.0, 0.3, 1.7])
    qd, dqd, ddqd = Reference()(t)
    s, c = np.sin(4 * t), np.cos(4 * t)
    np.testing.assert_allclose(qd, np.stack([0.9 * s, -1.8 * s], -1), rtol=1e-15)
    np.testing.assert_allclose(dqd, np.stack([3.6 * c, -7.2 * c], -1), rtol=1e-15)
    np.testing.assert_allclose(ddqd, np.stack([-14.4 * s, 28.8 * s], -1), rtol=1e-14)


@pytest.mark.parametrize("value", [0.0, -5e-4, math.nan, math.inf])
def test_time_rejects_bad_control_period(value: float) -> None:
    with pytest.raises(ValueError, match=r"TimeParams\.control_period must be"):
        TimeParams(control_period=value)


@pytest.mark.parametrize("value", [0, -1, 1.5, 0.5])
def test_time_rejects_bad_substeps(value: float) -> None:
    with pytest.raises(ValueError, match=r"TimeParams\.substeps must be an integer >= 1"):
        TimeParams(substeps=value)  # type: ignore[arg-type]


def test_time_defaults() -> None:
    assert TimeParams() == TimeParams(control_period=5e-4, substeps=1)


# --- Scenario, Range, InitialState -----------------------------------------------------------

PAPER = SCENARIOS["paper"]


@pytest.mark.parametrize("limit", [(0.0, 10.0), (10.0, -1.0), (math.nan, 1.0)])
def test_scenario_rejects_bad_torque_limit(limit: tuple[float, float]) -> None:
    with pytest.raises(ValueError, match=r"Scenario\.torque_limit must be two values > 0"):
        replace(PAPER, torque_limit=limit)


def test_scenario_rejects_wrong_length_torque_limit() -> None:
    with pytest.raises(ValueError, match=r"Scenario\.torque_limit"):
        replace(PAPER, torque_limit=(10.0,))  # type: ignore[arg-type]


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, math.inf])
def test_scenario_rejects_bad_episode_seconds(value: float) -> None:
    with pytest.raises(ValueError, match=r"Scenario\.episode_seconds must be > 0"):
        replace(PAPER, episode_seconds=value)


def test_scenario_rejects_negative_payload_range() -> None:
    with pytest.raises(ValueError, match=r"Scenario\.payload must be >= 0"):
        replace(PAPER, payload=Range(-0.1, 1.0))


@pytest.mark.parametrize("name", ["mass_scale", "deadzone_scale", "slope_scale"])
@pytest.mark.parametrize("low", [0.0, -0.5])
def test_scenario_rejects_non_positive_scale(name: str, low: float) -> None:
    with pytest.raises(ValueError, match=rf"Scenario\.{name} must be > 0"):
        replace(PAPER, **{name: Range(low, 1.0)})


@pytest.mark.parametrize("name", ["disturbance_scale", "noise_scale"])
def test_scenario_rejects_negative_amplitude_scale(name: str) -> None:
    with pytest.raises(ValueError, match=rf"Scenario\.{name} must be >= 0"):
        replace(PAPER, **{name: Range(-0.1, 1.0)})
    replace(PAPER, **{name: Range(0.0, 1.0)})  # zero is a valid amplitude scale


def test_scenario_direct_construction_validates() -> None:
    with pytest.raises(ValueError, match=r"Scenario\.episode_seconds"):
        Scenario(name="x", description="x", episode_seconds=0.0)


def test_range_rejects_high_below_low() -> None:
    with pytest.raises(ValueError, match=r"Range\.high must be >= low"):
        Range(1.0, 0.5)


@pytest.mark.parametrize("bounds", [(math.nan, 1.0), (0.0, math.inf), (-math.inf, 0.0)])
def test_range_rejects_non_finite(bounds: tuple[float, float]) -> None:
    with pytest.raises(ValueError, match=r"Range bounds must be finite"):
        Range(*bounds)


def test_range_sampling() -> None:
    rng = np.random.default_rng(0)
    fixed = Range.fixed(1.5)
    state = rng.bit_generator.state
    assert float(fixed.sample(rng)) == 1.5
    np.testing.assert_array_equal(fixed.sample(rng, 3), [1.5, 1.5, 1.5])
    assert rng.bit_generator.state == state  # a fixed range draws nothing
    draws = Range(-1.0, 2.0).sample(rng, 1000)
    assert draws.min() >= -1.0 and draws.max() <= 2.0
    assert str(fixed) == "1.5" and str(Range(0, 1)) == "U(0, 1)"


@pytest.mark.parametrize("rule", ["zero", "", "Reference", None])
def test_initial_state_rejects_bad_rule(rule: object) -> None:
    with pytest.raises(ValueError, match=r"InitialState\.rule must be 'reference' or 'rest'"):
        InitialState(rule=rule)  # type: ignore[arg-type]


# --- issue "Nothing lost, nothing run blindly": numbers are numbers ------------------------


@pytest.mark.parametrize("value", ["0.001", b"1", None, True, np.array([5e-4]), [5e-4]])
def test_time_refuses_non_numbers_for_control_period(value: object) -> None:
    with pytest.raises(ValueError, match=r"TimeParams\.control_period must be > 0 and finite"):
        TimeParams(control_period=value)  # type: ignore[arg-type]


@pytest.mark.parametrize("value", [2.0, "2", True, None, 10_001])
def test_time_refuses_non_integers_for_substeps(value: object) -> None:
    with pytest.raises(ValueError, match=r"TimeParams\.substeps must be an integer >= 1"):
        TimeParams(substeps=value)  # type: ignore[arg-type]


def test_time_stores_a_float_period_and_an_int_substep_count() -> None:
    t = TimeParams(control_period=np.float32(0.25), substeps=np.int64(3))
    assert type(t.control_period) is float and t.control_period == 0.25
    assert type(t.substeps) is int and t.substeps == 3
    assert TimeParams(control_period=1).control_period == 1.0


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("error_scales", "1e-3"),
        ("error_scales", 1e-3),
        ("error_scales", ()),
        ("error_scales", (1e-3,) * 9),
        ("error_scales", (1e-3, math.inf)),
        ("error_scales", (1e-3, 0.0)),
        ("error_scales", (1e-3, -1e-2)),
        ("error_scales", (1e-3, "1e-2")),
        ("error_scales", (1e-3, True)),
        ("torque_scale", 0.0),
        ("torque_scale", None),
        ("torque_weight", "0"),
        ("torque_weight", -0.1),
        ("torque_weight", math.nan),
        ("torque_weight", 1.5),
    ],
)
def test_reward_params_refuse_bad_values(name: str, value: object) -> None:
    from dzarm.envs import RewardParams

    with pytest.raises(ValueError, match=rf"RewardParams\.{name} must be"):
        RewardParams(**{name: value})  # type: ignore[arg-type]


def test_reward_params_store_floats() -> None:
    from dzarm.envs import RewardParams

    params = RewardParams(
        error_scales=[np.float32(0.5), 2], torque_scale=np.int64(10), torque_weight=1
    )
    assert params.error_scales == (0.5, 2.0) and type(params.error_scales[1]) is float
    assert (params.torque_scale, params.torque_weight) == (10.0, 1.0)
    assert type(params.torque_scale) is float and type(params.torque_weight) is float
    np.testing.assert_array_equal(params.inverse_squares, [4.0, 0.25])
    assert RewardParams(torque_weight=0).torque_weight == 0.0


@pytest.mark.parametrize("seconds", [1e-5, 2e-4])
def test_scenario_needs_at_least_one_control_step(seconds: float) -> None:
    with pytest.raises(ValueError, match=r"gives .* control steps; needs 1"):
        replace(SCENARIOS["paper"], episode_seconds=seconds)
    with pytest.raises(ValueError, match=r"control steps; needs 1"):
        replace(SCENARIOS["paper"], time=TimeParams(control_period=1e-300))  # > 2**63 steps


@pytest.mark.parametrize("seconds", ["10", None, math.nan, 0.0])
def test_scenario_episode_seconds_must_be_a_positive_number(seconds: object) -> None:
    with pytest.raises(ValueError, match=r"Scenario\.episode_seconds must be > 0"):
        replace(SCENARIOS["paper"], episode_seconds=seconds)
