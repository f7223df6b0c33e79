"""Physics invariants of envs.dynamics (docs/model.md §1), with hypothesis for random inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dzarm.envs import NOMINAL_ARM, PAPER_DEADZONE, ArmParams, DeadZoneParams, Reference
from dzarm.envs.dynamics import (
    coriolis,
    dead_zone,
    forward_dynamics,
    inertia,
    kinetic_energy,
    regressor,
    rk4_step,
    tip_position,
)

SETTINGS = settings(max_examples=200, deadline=None)
BETA0 = NOMINAL_ARM.beta


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=False)


def _vec(n: int, bound: float) -> st.SearchStrategy[np.ndarray]:
    return arrays(np.float64, (n,), elements=_floats(-bound, bound))


angles = _vec(2, 10.0)
rates = _vec(2, 50.0)
accels = _vec(2, 500.0)
torques = _vec(2, 100.0)


@st.composite
def loaded_arms(draw: st.DrawFn) -> ArmParams:
    """The nominal arm with a tip payload in [0, 3] kg and a mass scale in [0.5, 2]."""
    return NOMINAL_ARM.scaled(draw(_floats(0.5, 2.0))).with_payload(draw(_floats(0.0, 3.0)))


@st.composite
def random_arms(draw: st.DrawFn) -> ArmParams:
    """Any physically valid arm: every field positive, within a few orders of magnitude."""
    return ArmParams(
        m1=draw(_floats(0.1, 50.0)),
        m2=draw(_floats(0.1, 50.0)),
        l1=draw(_floats(0.05, 2.0)),
        l2=draw(_floats(0.05, 2.0)),
        r1=draw(_floats(0.01, 1.0)),
        r2=draw(_floats(0.01, 1.0)),
        I1=draw(_floats(1e-3, 5.0)),
        I2=draw(_floats(1e-3, 5.0)),
    )


arms = st.one_of(loaded_arms(), random_arms())


# --- inertia, Coriolis, regressor ------------------------------------------------------------


@SETTINGS
@given(theta=angles, arm=arms)
def test_inertia_symmetric_positive_definite(theta: np.ndarray, arm: ArmParams) -> None:
    m = inertia(theta, arm.beta)
    assert m.shape == (2, 2)
    assert m[0, 1] == m[1, 0]
    eig = np.linalg.eigvalsh(m)
    assert eig.min() > 0.0, (eig, arm)
    # det M = a1 a2 - a3^2 cos^2 - ... is bounded below by the physical (I1 + m1 r1^2) I2 term.
    assert np.linalg.det(m) > 0.0


def test_inertia_formula_nominal() -> None:
    a1, a2, a3 = BETA0
    c = np.cos(0.7)
    expected = [[a1 + 2 * a3 * c, a2 + a3 * c], [a2 + a3 * c, a2]]
    np.testing.assert_allclose(inertia([1.3, 0.7], BETA0), expected, rtol=1e-15)


def test_coriolis_formula_nominal() -> None:
    a3 = BETA0[2]
    h = a3 * np.sin(0.7)
    dq = np.array([1.5, -2.5])
    expected = h * np.array([[-dq[1], -(dq[0] + dq[1])], [dq[0], 0.0]])
    np.testing.assert_allclose(coriolis([1.3, 0.7], dq, BETA0), expected, rtol=1e-15)


@SETTINGS
@given(theta=angles, dtheta=rates, xi=rates, dxi=accels, arm=arms)
def test_regressor_identity(
    theta: np.ndarray, dtheta: np.ndarray, xi: np.ndarray, dxi: np.ndarray, arm: ArmParams
) -> None:
    """Property C-3: M dxi + C xi = Y(theta, dtheta, xi, dxi) beta."""
    beta = arm.beta
    m, c, y = inertia(theta, beta), coriolis(theta, dtheta, beta), regressor(theta, dtheta, xi, dxi)
    assert y.shape == (2, 3)
    assert y[1, 0] == 0.0
    lhs = m @ dxi + c @ xi
    rhs = y @ beta
    scale = np.abs(m) @ np.abs(dxi) + np.abs(c) @ np.abs(xi) + np.abs(y) @ np.abs(beta)
    assert np.all(np.abs(lhs - rhs) <= 1e-12 * scale.max() + 1e-300), (lhs, rhs)


def _mdot_minus_2c(theta: np.ndarray, dtheta: np.ndarray, beta: np.ndarray) -> np.ndarray:
    h = 1e-6
    mdot = (inertia(theta + h * dtheta, beta) - inertia(theta - h * dtheta, beta)) / (2 * h)
    return mdot - 2.0 * coriolis(theta, dtheta, beta)


@SETTINGS
@given(theta=angles, dtheta=rates, arm=loaded_arms())
def test_mdot_minus_2c_is_skew_symmetric(
    theta: np.ndarray, dtheta: np.ndarray, arm: ArmParams
) -> None:
    """Property C-2, with Mdot by central differences along theta + t dtheta."""
    beta = arm.beta
    n = _mdot_minus_2c(theta, dtheta, beta)
    c = coriolis(theta, dtheta, beta)
    scale = beta[2] * (np.abs(dtheta).sum() + 1.0) + np.abs(c).max()
    assert np.abs(n + n.T).max() <= 1e-6 * scale


def test_skew_symmetry_is_not_trivial() -> None:
    """C is nonzero off the stretched pose, so Mdot - 2C is a nonzero skew matrix."""
    theta, dtheta = np.array([0.3, 0.7]), np.array([1.5, -2.5])
    c = coriolis(theta, dtheta, BETA0)
    assert np.abs(c).max() > 1e-2
    n = _mdot_minus_2c(theta, dtheta, BETA0)
    assert abs(n[0, 1]) > 1e-2
    assert np.abs(n + n.T).max() < 1e-9
    # The check has teeth: Mdot - C (a wrong factor) is not skew-symmetric.
    wrong = n + c
    assert np.abs(wrong + wrong.T).max() > 1e-2


def test_coriolis_vanishes_when_stretched_or_at_rest() -> None:
    np.testing.assert_array_equal(coriolis([0.4, 0.0], [3.0, -2.0], BETA0), np.zeros((2, 2)))
    np.testing.assert_array_equal(coriolis([0.4, 1.0], [0.0, 0.0], BETA0), np.zeros((2, 2)))


# --- forward dynamics and RK4 ----------------------------------------------------------------


@SETTINGS
@given(theta=angles, dtheta=rates, tau=torques, arm=arms)
def test_forward_dynamics_solves_the_equation_of_motion(
    theta: np.ndarray, dtheta: np.ndarray, tau: np.ndarray, arm: ArmParams
) -> None:
    beta = arm.beta
    dx = forward_dynamics(np.concatenate([theta, dtheta]), tau, beta)
    m = inertia(theta, beta)
    rhs = tau - coriolis(theta, dtheta, beta) @ dtheta
    expected = np.linalg.solve(m, rhs)
    np.testing.assert_array_equal(dx[:2], dtheta)
    scale = np.abs(np.linalg.inv(m)) @ (
        np.abs(tau) + np.abs(coriolis(theta, dtheta, beta)) @ np.abs(dtheta)
    )
    assert np.all(np.abs(dx[2:] - expected) <= 1e-11 * scale.max() + 1e-300)
    # And the residual of the equation itself is at rounding level.
    resid = m @ dx[2:] - rhs
    assert (
        np.abs(resid).max()
        <= 1e-11 * (np.abs(tau).max() + np.abs(m).max() * np.abs(dx).max()) + 1e-300
    )


def _batch_inputs(rng: np.random.Generator, shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    return {
        "theta": rng.uniform(-3, 3, (*shape, 2)),
        "dtheta": rng.uniform(-8, 8, (*shape, 2)),
        "xi": rng.uniform(-8, 8, (*shape, 2)),
        "dxi": rng.uniform(-30, 30, (*shape, 2)),
        "tau": rng.uniform(-5, 5, (*shape, 2)),
        "beta": BETA0 * rng.uniform(0.5, 2.0, (*shape, 3)),
        "dz": np.broadcast_to(PAPER_DEADZONE.as_array(), (*shape, 4, 2))
        * rng.uniform(0.5, 2.0, (*shape, 4, 2)),
        "lengths": rng.uniform(0.1, 0.5, (*shape, 2)),
    }


@pytest.mark.parametrize("shared_beta", [False, True])
def test_functions_broadcast_over_batch_axes(shared_beta: bool) -> None:
    shape = (5, 7)
    a = _batch_inputs(np.random.default_rng(1), shape)
    beta = BETA0 if shared_beta else a["beta"]
    state = np.concatenate([a["theta"], a["dtheta"]], -1)
    batched = {
        "inertia": inertia(a["theta"], beta),
        "coriolis": coriolis(a["theta"], a["dtheta"], beta),
        "regressor": regressor(a["theta"], a["dtheta"], a["xi"], a["dxi"]),
        "dead_zone": dead_zone(a["tau"], a["dz"]),
        "forward": forward_dynamics(state, a["tau"], beta),
        "tip": tip_position(a["theta"], a["lengths"]),
        "energy": kinetic_energy(state, beta),
        "rk4": rk4_step(state, a["tau"], beta, 1e-3, substeps=2),
    }
    expected_shapes = {
        "inertia": (2, 2), "coriolis": (2, 2), "regressor": (2, 3), "dead_zone": (2,),
        "forward": (4,), "tip": (2,), "energy": (), "rk4": (4,),
    }  # fmt: skip
    for name, value in batched.items():
        assert value.shape == shape + expected_shapes[name], name
    for idx in np.ndindex(*shape):
        b = BETA0 if shared_beta else beta[idx]
        single = {
            "inertia": inertia(a["theta"][idx], b),
            "coriolis": coriolis(a["theta"][idx], a["dtheta"][idx], b),
            "regressor": regressor(a["theta"][idx], a["dtheta"][idx], a["xi"][idx], a["dxi"][idx]),
            "dead_zone": dead_zone(a["tau"][idx], a["dz"][idx]),
            "forward": forward_dynamics(state[idx], a["tau"][idx], b),
            "tip": tip_position(a["theta"][idx], a["lengths"][idx]),
            "energy": kinetic_energy(state[idx], b),
            "rk4": rk4_step(state[idx], a["tau"][idx], b, 1e-3, substeps=2),
        }
        for name, value in single.items():
            np.testing.assert_allclose(batched[name][idx], value, rtol=1e-15, atol=0, err_msg=name)


def test_rk4_batch_is_bit_identical_to_single_calls() -> None:
    rng = np.random.default_rng(2)
    n = 64
    state = np.concatenate([rng.uniform(-3, 3, (n, 2)), rng.uniform(-8, 8, (n, 2))], -1)
    tau = rng.uniform(-5, 5, (n, 2))
    beta = BETA0 * rng.uniform(0.5, 2.0, (n, 3))
    batch = rk4_step(state, tau, beta, 5e-4, substeps=3)
    singles = np.stack([rk4_step(state[i], tau[i], beta[i], 5e-4, substeps=3) for i in range(n)])
    assert np.array_equal(batch, singles)
    assert rk4_step(state[0], tau[0], beta[0], 5e-4).shape == (4,)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, "dt must be > 0"),
        ({"dt": float("nan")}, "dt must be > 0"),
        ({"substeps": 0}, "substeps must be an integer >= 1"),
        ({"substeps": 1.5}, "substeps must be an integer >= 1"),
        ({"state": np.zeros(3)}, "state must have a last axis of 4"),
        ({"torque": np.zeros(3)}, "torque must have a last axis of 2"),
        ({"beta": np.ones(2)}, "beta must have a last axis of 3"),
    ],
)
def test_rk4_rejects_bad_arguments(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {
        "state": np.zeros(4),
        "torque": np.zeros(2),
        "beta": BETA0,
        "dt": 1e-3,
        "substeps": 1,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        rk4_step(**args)  # type: ignore[arg-type]


def _max_energy_drift(dt: float, seconds: float = 10.0) -> float:
    """Max relative kinetic-energy drift with zero torque, stepping rk4_step repeatedly."""
    x = np.array([[0.0, 0.0, 3.6, -7.2], [0.3, 1.0, -2.0, 5.0], [-1.0, 2.0, 1.0, 1.0]])
    beta = NOMINAL_ARM.with_payload(0.5).beta
    zero = np.zeros(2)
    e0 = kinetic_energy(x, beta)
    drift = 0.0
    for k in range(round(seconds / dt)):
        x = rk4_step(x, zero, beta, dt)
        if k % 20 == 0:
            drift = max(drift, float(np.max(np.abs(kinetic_energy(x, beta) / e0 - 1.0))))
    return max(drift, float(np.max(np.abs(kinetic_energy(x, beta) / e0 - 1.0))))


def test_energy_conserved_with_zero_torque() -> None:
    """No gravity, no torque: kinetic energy is constant; RK4 at 0.5 ms keeps it to < 1e-6."""
    assert _max_energy_drift(5e-4) < 1e-6


def test_energy_drift_detectable_with_large_step() -> None:
    """The same check fails at dt = 20 ms, so it does measure integration error."""
    assert _max_energy_drift(2e-2) > 1e-6


def test_rk4_is_fourth_order() -> None:
    """Halving dt divides the error after one reference period (pi/2 s) by about 16."""
    x0 = np.array([0.0, 0.0, 3.6, -7.2])
    period = 2 * np.pi / 4.0
    zero = np.zeros(2)
    reference = rk4_step(x0, zero, BETA0, period, substeps=50_000)
    e1 = np.abs(rk4_step(x0, zero, BETA0, period, substeps=100) - reference).max()
    e2 = np.abs(rk4_step(x0, zero, BETA0, period, substeps=200) - reference).max()
    assert 10.0 < e1 / e2 < 22.0, (e1, e2)


def test_rk4_constant_torque_from_rest_matches_taylor() -> None:
    """From rest at theta2 = 0 with constant torque: theta ~ 0.5 M^-1 u t^2 for small t."""
    u = np.array([1.0, -0.5])
    dt = 1e-4
    x = rk4_step([0.0, 0.0, 0.0, 0.0], u, BETA0, dt)
    acc = np.linalg.solve(inertia([0.0, 0.0], BETA0), u)
    np.testing.assert_allclose(x[:2], 0.5 * acc * dt**2, rtol=1e-6)
    np.testing.assert_allclose(x[2:], acc * dt, rtol=1e-6)


# --- dead-zone (eq. 10) ----------------------------------------------------------------------

ASYM = DeadZoneParams(b_r=(2.0, 0.5), b_l=(-1.0, -0.8), mu_r=(1.5, 0.7), mu_l=(0.6, 1.2))


@pytest.mark.parametrize("dz", [PAPER_DEADZONE, ASYM])
def test_dead_zone_at_and_inside_break_points_is_zero(dz: DeadZoneParams) -> None:
    np.testing.assert_array_equal(dead_zone(np.array(dz.b_r), dz), [0.0, 0.0])
    np.testing.assert_array_equal(dead_zone(np.array(dz.b_l), dz), [0.0, 0.0])
    inside = np.linspace(np.array(dz.b_l), np.array(dz.b_r), 101)
    np.testing.assert_array_equal(dead_zone(inside, dz), np.zeros_like(inside))


def test_dead_zone_branches_and_separate_slopes() -> None:
    dz = ASYM
    above = np.array([3.0, 4.0])
    below = np.array([-3.0, -4.0])
    np.testing.assert_allclose(dead_zone(above, dz), [1.5 * (3.0 - 2.0), 0.7 * (4.0 - 0.5)])
    np.testing.assert_allclose(dead_zone(below, dz), [0.6 * (-3.0 + 1.0), 1.2 * (-4.0 + 0.8)])
    # Paper values (A2): unit slopes, symmetric.
    np.testing.assert_allclose(dead_zone([5.0, -5.0], PAPER_DEADZONE), [3.0, -4.5])


@SETTINGS
@given(tau=_vec(2, 20.0))
def test_dead_zone_matches_eq_10(tau: np.ndarray) -> None:
    dz = ASYM
    out = dead_zone(tau, dz)
    for i in range(2):
        if tau[i] >= dz.b_r[i]:
            expected = dz.mu_r[i] * (tau[i] - dz.b_r[i])
        elif tau[i] <= dz.b_l[i]:
            expected = dz.mu_l[i] * (tau[i] - dz.b_l[i])
        else:
            expected = 0.0
        assert out[i] == pytest.approx(expected, rel=1e-15, abs=1e-15)


def test_dead_zone_continuous_and_monotone() -> None:
    dz = ASYM
    tau = np.linspace(-10, 10, 200_001)
    out = dead_zone(np.stack([tau, tau], -1), dz)
    assert np.all(np.diff(out, axis=0) >= 0.0)
    # Continuity: the largest jump is bounded by the steepest slope times the grid step.
    step = tau[1] - tau[0]
    assert np.abs(np.diff(out, axis=0)).max() <= max(*dz.mu_r, *dz.mu_l) * step * (1 + 1e-9)
    for i in range(2):
        for b in (dz.b_r[i], dz.b_l[i]):
            eps = 1e-9
            lo, hi = dead_zone(np.full(2, b - eps), dz)[i], dead_zone(np.full(2, b + eps), dz)[i]
            assert abs(hi - lo) < 1e-8


def test_dead_zone_accepts_params_or_packed_array() -> None:
    rng = np.random.default_rng(3)
    tau = rng.uniform(-6, 6, (50, 2))
    np.testing.assert_array_equal(dead_zone(tau, ASYM), dead_zone(tau, ASYM.as_array()))
    packed = np.broadcast_to(ASYM.as_array(), (50, 4, 2))
    np.testing.assert_array_equal(dead_zone(tau, ASYM), dead_zone(tau, packed))


@pytest.mark.parametrize(
    ("tau", "packed", "match"),
    [
        (np.zeros(2), np.zeros((3, 2)), r"packed dead-zone must have shape \(\.\.\., 4, 2\)"),
        (np.zeros(2), np.zeros((4, 3)), r"packed dead-zone must have shape"),
        (np.zeros(2), np.zeros(8), r"packed dead-zone must have shape"),
        (np.zeros(3), PAPER_DEADZONE.as_array(), r"tau must have a last axis of 2"),
    ],
)
def test_dead_zone_rejects_bad_shapes(tau: np.ndarray, packed: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        dead_zone(tau, packed)


# --- payload rule ----------------------------------------------------------------------------


@SETTINGS
@given(mass=_floats(1e-6, 5.0), arm=st.one_of(st.just(NOMINAL_ARM), random_arms()))
def test_payload_parallel_axis_rule(mass: float, arm: ArmParams) -> None:
    new = arm.with_payload(mass)
    m2 = arm.m2 + mass
    r2 = (arm.m2 * arm.r2 + mass * arm.l2) / m2
    inertia2 = arm.I2 + arm.m2 * (arm.r2 - r2) ** 2 + mass * (arm.l2 - r2) ** 2
    assert new.m2 == pytest.approx(m2, rel=1e-15)
    assert new.r2 == pytest.approx(r2, rel=1e-15)
    assert new.I2 == pytest.approx(inertia2, rel=1e-14)
    # Link 1 and the geometry are untouched.
    assert (new.m1, new.l1, new.l2, new.r1, new.I1) == (arm.m1, arm.l1, arm.l2, arm.r1, arm.I1)
    # Physical check: link 2's total inertia about joint 2 is I2 + m2 r2^2 + mp l2^2 = a2',
    # and its first moment about joint 2 is m2 r2 + mp l2, so a3' = l1 (m2 r2 + mp l2).
    a1, a2, a3 = new.beta
    assert a2 == pytest.approx(arm.I2 + arm.m2 * arm.r2**2 + mass * arm.l2**2, rel=1e-12)
    assert a3 == pytest.approx(arm.l1 * (arm.m2 * arm.r2 + mass * arm.l2), rel=1e-12)
    a1_expected = arm.beta[0] + mass * (arm.l1**2 + arm.l2**2)
    assert a1 == pytest.approx(a1_expected, rel=1e-12)
    # A payload adds inertia: every base parameter grows.
    assert np.all(new.beta > arm.beta)


def test_payload_zero_returns_same_arm_and_negative_raises() -> None:
    assert NOMINAL_ARM.with_payload(0.0) is NOMINAL_ARM
    with pytest.raises(ValueError, match="payload mass must be >= 0"):
        NOMINAL_ARM.with_payload(-1.0)


def test_payload_one_kg_nominal_values() -> None:
    new = NOMINAL_ARM.with_payload(1.0)
    assert new.m2 == pytest.approx(3.083)
    assert new.r2 == pytest.approx((2.083 * 0.08 + 0.2) / 3.083)
    np.testing.assert_array_less(NOMINAL_ARM.beta, new.beta)


def test_mass_scale_scales_beta() -> None:
    np.testing.assert_allclose(NOMINAL_ARM.scaled(1.7).beta, 1.7 * NOMINAL_ARM.beta, rtol=1e-14)


# --- kinematics and the reference ------------------------------------------------------------


@pytest.mark.parametrize(
    ("theta", "tip"),
    [
        ((0.0, 0.0), (0.4, 0.0)),
        ((np.pi / 2, 0.0), (0.0, 0.4)),
        ((0.0, np.pi / 2), (0.2, 0.2)),
        ((np.pi, 0.0), (-0.4, 0.0)),
        ((0.0, np.pi), (0.0, 0.0)),
    ],
)
def test_tip_position_known_angles(theta: tuple[float, float], tip: tuple[float, float]) -> None:
    np.testing.assert_allclose(tip_position(theta), tip, atol=1e-15)
    np.testing.assert_allclose(tip_position(theta, NOMINAL_ARM.lengths), tip, atol=1e-15)


def test_tip_position_other_lengths() -> None:
    np.testing.assert_allclose(tip_position([0.0, np.pi / 2], [0.5, 0.3]), [0.5, 0.3], atol=1e-15)


def test_reference_tip_stays_on_the_x_axis() -> None:
    """docs/model.md §2: along eq. 49 the tip moves on y = 0 with x in [0.249, 0.400] m."""
    t = np.linspace(0.0, 10.0, 20_001)
    qd, _, _ = Reference()(t)
    tip = tip_position(qd, NOMINAL_ARM.lengths)
    assert np.abs(tip[:, 1]).max() < 1e-12
    # The SPEC's 0.249 is rounded: with theta2 = -2 theta1 the tip is at x = 0.4 cos(theta1),
    # so the exact range is [0.4 cos 0.9, 0.4] = [0.24864, 0.4] m (0.249 to 3 decimals).
    x_min, x_max = tip[:, 0].min(), tip[:, 0].max()
    assert round(x_min, 3) == 0.249 and round(x_max, 3) == 0.400
    assert x_min >= 0.4 * np.cos(0.9) - 1e-15 and x_max <= 0.4 + 1e-15
    np.testing.assert_allclose(tip[:, 0], 0.4 * np.cos(qd[:, 0]), rtol=1e-14)


def test_kinetic_energy_formula() -> None:
    x = np.array([0.2, 0.9, 1.5, -2.0])
    m = inertia(x[:2], BETA0)
    assert kinetic_energy(x, BETA0) == pytest.approx(0.5 * x[2:] @ m @ x[2:], rel=1e-15)
    assert kinetic_energy(x, BETA0) > 0.0
