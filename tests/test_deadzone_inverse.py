"""``hinf+dzi``: hinf-proj followed by a fixed dead-zone inverse at the A4 bounds' midpoints."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from dzarm.controllers import (
    DEFAULT_BOUNDS,
    AdaptiveLaw,
    Controller,
    DeadZoneBounds,
    make_controller,
)
from dzarm.controllers.deadzone_inverse import DeadZoneInverse
from dzarm.eval.harness import run_batch

B_R = np.array([2.5, 0.625])
B_L = np.array([-2.5, -0.625])
"""Midpoints of the DEFAULT_BOUNDS break-point intervals [1, 4] x [0.25, 1] (and negatives)."""


class FixedTorque(Controller):
    """A stand-in base controller whose next torques are set by the test."""

    name = "fixed"

    def __init__(self) -> None:
        super().__init__(5e-4)
        self.tau = np.zeros((1, 2))
        self.resets: list[Any] = []

    def reset(self, num_arms: int = 1) -> None:
        self.num_arms = num_arms
        self.resets.append(num_arms)

    def reset_arms(self, mask: Any) -> None:
        self.resets.append(np.asarray(mask).tolist())

    def compute_torque(self, obs: np.ndarray) -> np.ndarray:
        return self.tau.copy()

    def estimates(self) -> dict[str, np.ndarray]:
        return {"marker": np.full((self.num_arms, 1), 7.0)}


def _inverse(tau: np.ndarray, smoothing: float, bounds: DeadZoneBounds = DEFAULT_BOUNDS):
    base = FixedTorque()
    dzi = DeadZoneInverse(base, bounds, smoothing=smoothing)
    tau = np.asarray(tau, dtype=np.float64).reshape(-1, 2)
    dzi.reset(tau.shape[0])
    base.tau = tau
    return dzi.act(np.zeros((tau.shape[0], 10))), dzi


def test_registered_hinf_dzi_uses_midpoints_of_default_bounds() -> None:
    dzi = make_controller("hinf+dzi")
    assert isinstance(dzi, DeadZoneInverse)
    assert dzi.name == "hinf+dzi"
    np.testing.assert_array_equal(dzi.b_r, B_R)
    np.testing.assert_array_equal(dzi.b_l, B_L)
    assert isinstance(dzi.base, AdaptiveLaw) and dzi.base.name == "hinf-proj"
    assert dzi.base.bounds == DEFAULT_BOUNDS
    assert dzi.control_period == dzi.base.control_period == 5e-4
    info = dzi.describe()
    assert info["b_r"] == B_R.tolist() and info["b_l"] == B_L.tolist()
    assert info["base"]["name"] == "hinf-proj"


def test_hard_inverse_adds_break_point_by_sign() -> None:
    tau = np.array([[1.0, -0.3], [-2.0, 0.0], [0.0, 5.0], [1e-9, -1e-9]])
    out, _ = _inverse(tau, smoothing=0.0)
    expected = np.where(tau > 0, tau + B_R, np.where(tau < 0, tau + B_L, tau))
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(out[1, 1], 0.0)
    np.testing.assert_array_equal(out[2, 0], 0.0)


def test_smoothed_inverse_is_tanh_ramp_on_each_side() -> None:
    d = 0.2
    half = np.linspace(0.0, 6.0, 1201)[1:]
    grid = np.concatenate([-half[::-1], [0.0], half])  # exactly symmetric about 0
    tau = np.stack([grid, grid / 4], axis=1)
    out, _ = _inverse(tau, smoothing=d)
    magnitude = np.where(tau > 0, B_R, -B_L)
    np.testing.assert_allclose(out, tau + magnitude * np.tanh(tau / d), rtol=1e-14, atol=1e-15)
    assert np.all(np.diff(out, axis=0) > 0)  # strictly increasing: an invertible pre-map
    # Continuous at 0 (where the hard inverse jumps by b_r - b_l) ...
    small, _ = _inverse(np.array([[1e-6, -1e-6], [0.0, 0.0]]), smoothing=d)
    np.testing.assert_array_equal(small[1], 0.0)
    assert np.abs(small[0]).max() < 1e-4
    # ... odd for the symmetric default bounds ...
    np.testing.assert_allclose(out[::-1], -out, rtol=0, atol=1e-14)
    # ... and the hard inverse once |tau| >> d.
    far = np.abs(tau[:, 0]) > 20 * d
    hard = np.where(tau > 0, tau + B_R, tau + B_L)
    np.testing.assert_allclose(out[far, 0], hard[far, 0], rtol=0, atol=1e-12)


def test_smoothed_inverse_uses_each_sides_own_break_point() -> None:
    bounds = DeadZoneBounds(
        b_r_min=(2.0, 0.2), b_r_max=(4.0, 0.4), b_l_min=(-1.0, -3.0), b_l_max=(-0.5, -1.0)
    )
    b_r, b_l = np.array([3.0, 0.3]), np.array([-0.75, -2.0])
    tau = np.array([[1.5, 1.5], [-1.5, -1.5], [0.1, -0.1]])
    out, dzi = _inverse(tau, smoothing=0.5, bounds=bounds)
    np.testing.assert_allclose(dzi.b_r, b_r, rtol=1e-15)
    np.testing.assert_allclose(dzi.b_l, b_l, rtol=1e-15)
    expected = tau + np.where(tau > 0, b_r, -b_l) * np.tanh(tau / 0.5)
    np.testing.assert_allclose(out, expected, rtol=1e-14)
    assert out[0, 0] != -out[1, 0]  # asymmetric bounds: not odd
    hard, _ = _inverse(tau, smoothing=0.0, bounds=bounds)
    np.testing.assert_array_equal(hard[:2], tau[:2] + np.array([dzi.b_r, dzi.b_l]))


@pytest.mark.parametrize("smoothing", [-0.1, -1e-12, float("nan")])
def test_invalid_smoothing_raises(smoothing: float) -> None:
    with pytest.raises(ValueError, match="smoothing"):
        DeadZoneInverse(FixedTorque(), smoothing=smoothing)


def test_reset_and_estimates_delegate_to_base() -> None:
    base = FixedTorque()
    dzi = DeadZoneInverse(base)
    dzi.reset(3)
    assert base.resets == [3] and dzi.num_arms == 3
    dzi.reset_arms(np.array([True, False, True]))
    assert base.resets[-1] == [True, False, True]
    np.testing.assert_array_equal(dzi.estimates()["marker"], np.full((3, 1), 7.0))


def test_estimates_are_the_adaptive_laws() -> None:
    law = AdaptiveLaw(bounds=DEFAULT_BOUNDS, name="hinf-proj")
    dzi = DeadZoneInverse(law)
    reference = AdaptiveLaw(bounds=DEFAULT_BOUNDS, name="hinf-proj")
    dzi.reset(2)
    reference.reset(2)
    rng = np.random.default_rng(0)
    for _ in range(50):
        t = rng.uniform(0, 2, (2, 1))
        qd = np.array([0.9, -1.8]) * np.sin(4 * t)
        dqd = np.array([3.6, -7.2]) * np.cos(4 * t)
        obs = np.concatenate([qd + 1e-2, dqd - 0.1, qd, dqd, -16 * qd], axis=1)
        tau_dzi, tau_ref = dzi.act(obs), reference.act(obs)
        assert not np.array_equal(tau_dzi, tau_ref)  # the inverse changes the torque ...
    for name, value in reference.estimates().items():  # ... not the adaptation
        np.testing.assert_array_equal(dzi.estimates()[name], value, err_msg=name)
    assert set(dzi.estimates()) == {"e_beta", "beta_a"}
    dzi.reset_arms(np.array([True, False]))
    fresh = AdaptiveLaw(bounds=DEFAULT_BOUNDS)
    fresh.reset(1)
    np.testing.assert_array_equal(dzi.estimates()["beta_a"][0], fresh.estimates()["beta_a"][0])
    np.testing.assert_array_equal(dzi.estimates()["beta_a"][1], reference.estimates()["beta_a"][1])


def test_dead_zone_inverse_beats_hinf_proj_on_wide_deadzone() -> None:
    """On 'test-wide-deadzone' (break points wider than the midpoints the inverse assumes),
    pre-compensating most of the dead-zone cuts the link-1 error several-fold (measured ~10x)."""
    dzi, proj = run_batch(["hinf+dzi", "hinf-proj"], "test-wide-deadzone", [0])
    deadzone = dzi.truth.deadzone
    assert np.all(np.asarray(deadzone.b_r) >= B_R) and np.all(np.asarray(deadzone.b_l) <= B_L)
    assert deadzone == proj.truth.deadzone
    assert not dzi.metrics.diverged and not proj.metrics.diverged
    assert dzi.t[-1] == pytest.approx(10.0 - 5e-4)
    assert dzi.metrics.rms_error[0] < 0.3 * proj.metrics.rms_error[0]
    assert dzi.metrics.rms_error[1] < 0.6 * proj.metrics.rms_error[1]
