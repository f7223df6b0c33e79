"""``oracle``: PRIVILEGED hinf-proj + the exact inverse of the true dead-zone (upper anchor)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dzarm.controllers import CONTROLLERS, AdaptiveLaw, Controller, Oracle, make_controller
from dzarm.controllers.oracle import INVERTED_BOUNDS, exact_inverse, make_oracle, smooth_inverse
from dzarm.envs import TEST_SET, DeadZoneParams, Truth
from dzarm.envs.dynamics import dead_zone_terms
from dzarm.eval.harness import evaluate, run_batch, run_episode

positive = st.floats(0.05, 5.0)
torque = st.floats(-50.0, 50.0).filter(lambda u: abs(u) > 1e-9)


def _error(episodes: Sequence[Any]) -> float:
    """Steady-state RMS error, mean over joints and episodes [rad] (none of them diverges)."""
    return float(np.mean([np.mean(e.metrics.rms_error) for e in episodes]))


def _dead_zone(v: np.ndarray, dz: DeadZoneParams) -> np.ndarray:
    p = dz.as_array()
    return np.asarray(dead_zone_terms(v, p[0], p[1], p[2], p[3]))


# --- the inverse ------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    u1=torque,
    u2=torque,
    br=st.tuples(positive, positive),
    bl=st.tuples(positive, positive),
    mr=st.tuples(st.floats(0.3, 2.0), st.floats(0.3, 2.0)),
    ml=st.tuples(st.floats(0.3, 2.0), st.floats(0.3, 2.0)),
)
def test_true_dead_zone_after_the_inverse_is_the_identity(
    u1: float,
    u2: float,
    br: tuple[float, float],
    bl: tuple[float, float],
    mr: tuple[float, float],
    ml: tuple[float, float],
) -> None:
    dz = DeadZoneParams(b_r=br, b_l=(-bl[0], -bl[1]), mu_r=mr, mu_l=ml)
    u = np.array([[u1, u2]])
    v = exact_inverse(u, dz.as_array()[None])
    np.testing.assert_allclose(_dead_zone(v, dz), u, rtol=1e-12, atol=1e-12)
    # the command sits outside the dead band, on the side of u
    assert np.all(np.where(u > 0, v > np.array(dz.b_r), v < np.array(dz.b_l)))


def test_the_inverse_at_zero_commands_zero_and_jumps_only_in_the_command() -> None:
    dz = DeadZoneParams(b_r=(2.0, 0.5), b_l=(-1.5, -0.4), mu_r=(0.8, 1.1), mu_l=(0.9, 0.7))
    u = np.array([[0.0, 0.0], [1e-12, -1e-12], [-1e-12, 1e-12]])
    v = exact_inverse(u, dz.as_array())
    np.testing.assert_array_equal(v[0], [0.0, 0.0])
    np.testing.assert_allclose(v[1], [2.0, -0.4], atol=1e-11)  # the command jumps by b_r - b_l
    np.testing.assert_allclose(v[2], [-1.5, 0.5], atol=1e-11)
    np.testing.assert_allclose(_dead_zone(v, dz), u, atol=1e-15)  # the applied torque does not


def test_smooth_inverse_is_exact_far_from_zero_and_tends_to_the_hard_one() -> None:
    dz = DeadZoneParams(b_r=(2.0, 0.5), b_l=(-1.5, -0.4), mu_r=(0.8, 1.1), mu_l=(0.9, 0.7))
    u = np.array([[3.0, -2.0], [-4.0, 1.5]])
    for w in (0.2, 0.01):
        v = smooth_inverse(u, dz.as_array(), w)
        np.testing.assert_allclose(_dead_zone(v, dz), u, rtol=1e-6)
    near = np.array([[0.01, -0.01]])
    assert np.all(np.abs(_dead_zone(smooth_inverse(near, dz.as_array(), 0.2), dz)) < 0.01)


# --- the controller -------------------------------------------------------------------------


def test_registered_oracle_is_marked_privileged_everywhere() -> None:
    entry = CONTROLLERS["oracle"]
    assert entry.privileged and not entry.learned
    assert entry.description.startswith("PRIVILEGED (reads the true dead-zone)")
    oracle = make_controller("oracle", control_period=2.5e-4)
    assert isinstance(oracle, Oracle) and oracle.privileged and oracle.name == "oracle"
    assert oracle.control_period == oracle.base.control_period == 2.5e-4 and oracle.smoothing == 0.0
    assert isinstance(oracle.base, AdaptiveLaw) and oracle.base.bounds == INVERTED_BOUNDS
    info = oracle.describe()
    assert info["privileged"] is True and info["base"]["name"] == "hinf-proj[mu=1]"
    assert "privileged" not in info["base"]
    for name, e in CONTROLLERS.items():  # the registry's flag agrees with the object's
        if not e.learned:
            assert make_controller(name).privileged == e.privileged, name
    assert [n for n, e in CONTROLLERS.items() if e.privileged] == ["oracle"]
    assert Controller.privileged is False


def test_the_pinned_beta_a_makes_the_base_torque_minus_tau0() -> None:
    """With mu in [1, 1] the projection pins beta_a at kbar - 1: the torque is -tau0 (eq. 29)."""
    oracle = make_oracle()
    plain = make_controller("case1+v")  # the same law with beta_a = 0 and kbar = 1
    oracle.base.reset(3)
    plain.reset(3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = rng.normal(size=(3, 10))
        np.testing.assert_array_equal(oracle.base.act(obs), plain.act(obs))
    np.testing.assert_array_equal(oracle.base.estimates()["beta_a"], np.zeros((3, 2)))


def test_an_oracle_without_truths_raises_a_clear_error() -> None:
    oracle = make_controller("oracle")
    with pytest.raises(RuntimeError, match=r"PRIVILEGED.*set_truths"):
        oracle.act(np.zeros(10))
    oracle.reset(2)
    oracle.set_truths([Truth(), Truth()])
    assert oracle.act(np.zeros((2, 10))).shape == (2, 2)
    oracle.reset(2)  # a reset forgets the truths: the next episodes have other plants
    with pytest.raises(RuntimeError, match="set_truths"):
        oracle.act(np.zeros((2, 10)))
    oracle.set_truths([Truth(), Truth()])
    oracle.reset_arms(np.array([False, True]))
    with pytest.raises(RuntimeError, match=r"arm\(s\) \[1\]"):
        oracle.act(np.zeros((2, 10)))
    with pytest.raises(ValueError, match="2 arm"):
        oracle.set_truths([Truth()])
    with pytest.raises(ValueError, match="Truth"):
        oracle.set_truths([Truth(), "paper"])  # type: ignore[list-item]


def test_the_oracle_through_predict_refuses_to_guess() -> None:
    """SB3-style use resets through episode_start, which forgets the truths: it says so."""
    oracle = make_controller("oracle")
    with pytest.raises(RuntimeError, match="set_truths"):
        oracle.predict(np.zeros((1, 10)), episode_start=np.array([True]))


# --- the harness tells the truth to privileged controllers only -------------------------------


class Spy(AdaptiveLaw):
    """hinf-proj that records set_truths calls; privileged or not per instance's class."""

    def __init__(self, name: str) -> None:
        super().__init__(name=name)
        self.truths: list[list[Truth]] = []

    def set_truths(self, truths: Sequence[Truth]) -> None:
        self.truths.append(list(truths))


class PrivilegedSpy(Spy):
    privileged = True


def test_harness_calls_set_truths_only_for_privileged_controllers() -> None:
    plain, privileged = Spy("plain"), PrivilegedSpy("privileged")
    results = run_batch([plain, privileged], "test-payload", [0, 1, 2], seconds=0.01)
    assert plain.truths == []
    assert len(privileged.truths) == 1 and len(privileged.truths[0]) == 3
    mine = [r for r in results if r.controller == "privileged"]
    assert [t.payload for t in privileged.truths[0]] == [r.truth.payload for r in mine]
    assert privileged.truths[0] == [r.truth for r in mine]
    assert len({t.payload for t in privileged.truths[0]}) == 3  # each arm its own plant


def test_no_registered_non_privileged_controller_is_told_the_truth(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    told: list[str] = []
    original = Oracle.set_truths

    def spy(self: Controller, truths: Sequence[Truth]) -> None:
        told.append(self.name)
        if isinstance(self, Oracle):
            original(self, truths)

    monkeypatch.setattr(Controller, "set_truths", spy)
    monkeypatch.setattr(Oracle, "set_truths", spy)
    names = [n for n, e in CONTROLLERS.items() if not e.learned]
    run_batch(names, "paper", [0], seconds=0.01)
    assert told == ["oracle"]


# --- it tracks ------------------------------------------------------------------------------


def test_oracle_beats_hinf_proj_on_paper_by_two_orders_of_magnitude() -> None:
    """Measured: 0.0029 mrad (mean over joints) against hinf-proj's 0.445 and case1's 0.871."""
    ora, proj = (run_episode(c, "paper", 0) for c in ("oracle", "hinf-proj"))
    e_ora, e_proj = _error([ora]), _error([proj])
    assert e_ora == pytest.approx(2.87e-6, rel=0.05)
    assert e_ora < e_proj / 100
    assert np.all(np.array(ora.metrics.rms_error) < np.array(proj.metrics.rms_error) / 50)
    assert not ora.metrics.diverged


@pytest.mark.slow
def test_oracle_never_diverges_and_beats_hinf_proj_on_paper_and_test_seeds_0_to_4() -> None:
    """Measured errors [mrad], oracle / hinf-proj: paper 0.0029 / 0.445, test-payload 0.041 /
    0.477, test-weak-actuator 0.0029 / 0.439, test-wide-deadzone 0.0029 / 0.656,
    test-disturbance 0.385 / 0.688, test-sensor-noise 0.033 / 0.383, test-mixed 0.261 / 0.687,
    test-reference 0.0007 / 1.146, test-point-to-point 0.0018 / 1.545, test-slow 2e-6 / 2.530."""
    scenarios = ["paper", *TEST_SET]
    ev = evaluate(["oracle", "hinf-proj"], scenarios, range(5))
    for scenario in scenarios:
        ora, proj = ev.select("oracle", scenario), ev.select("hinf-proj", scenario)
        assert not any(e.metrics.diverged or e.metrics.lost_tracking for e in ora), scenario
        assert _error(ora) < 0.7 * _error(proj), scenario


def test_a_privileged_controller_passed_as_an_object_is_told_too() -> None:
    oracle: Any = make_oracle()
    result = run_episode(oracle, "test-wide-deadzone", 3, seconds=0.5)
    np.testing.assert_array_equal(oracle.deadzone[0], result.truth.deadzone.as_array())
    applied, commanded = result.applied_torque, result.torque
    assert np.abs(commanded).max() > np.abs(applied).max()  # the inverse added break points
