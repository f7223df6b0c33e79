"""``hinf+adzi``: hinf-proj behind an adaptive dead-zone inverse (docs/adaptive-inverse.md).

The law against a numpy transcription of the derivation, what an exact estimate does to the
applied torque, the Lyapunov function it extends (eq. 41), the convergence of its estimates on
the persistently exciting eq. 49 reference, the projection onto the A4 bounds, that it never
reads the truth, its argument checks, and that it survives ``paper`` and the ``test`` set.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from dzarm.controllers import (
    CONTROLLERS,
    DEFAULT_BOUNDS,
    PAPER_GAINS,
    AdaptiveInverse,
    AdaptiveLaw,
    Controller,
    DeadZoneBounds,
    HInfGains,
    InverseGains,
    make_controller,
    parse_spec,
)
from dzarm.controllers.adaptive_inverse import A_GAMMA_BREAK
from dzarm.controllers.oracle import INVERTED_BOUNDS
from dzarm.envs import SCENARIOS, TEST_SET, DeadZoneArmEnv, DeadZoneParams, Range, Truth
from dzarm.envs.dynamics import dead_zone_terms, inertia
from dzarm.envs.scenarios import InitialState
from dzarm.eval.harness import EpisodeResult, evaluate, run_batch, run_episode

CUSTOM_GAINS = HInfGains(
    kbar=(0.8, 1.3),
    lam=5.0,
    B=(12.0, 25.0),
    gamma_beta=(1.0, 2.0, 0.7),
    gamma_a=(50.0, 90.0),
    R=(0.1, 0.03),
)
"""Non-default base gains, so that lambda, B and R enter the inverse distinguishably."""
CUSTOM_INVERSE_GAINS = InverseGains(gamma_slope=(300.0, 7000.0), gamma_break=(900.0, 5000.0))
CUSTOM_BOUNDS = DeadZoneBounds(
    mu_min=(0.8, 0.6),
    mu_max=(1.1, 1.3),
    b_r_min=(0.5, 0.1),
    b_r_max=(2.5, 0.9),
    b_l_min=(-3.0, -0.7),
    b_l_max=(-1.0, -0.2),
)


def _box(bounds: DeadZoneBounds) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper edges (3, 2) of the boxes of 1/mu_hat, b_r_hat, b_l_hat."""
    lo = np.array([1.0 / np.asarray(bounds.mu_max), bounds.b_r_min, bounds.b_l_min])
    hi = np.array([1.0 / np.asarray(bounds.mu_min), bounds.b_r_max, bounds.b_l_max])
    return lo, hi


def spec_inverse(obs_seq, gains, inverse_gains, bounds, dt):
    """docs/adaptive-inverse.md §3-§6 in numpy: the commands and estimates of every step.

    The base is hinf-proj with beta_a pinned (its torque is u = -tau0); the inverse is updated
    with the last command's regressor (side, u_ff) and projected on the A4 box, then inverts.
    """
    base = AdaptiveLaw(gains, bounds=INVERTED_BOUNDS, control_period=dt)
    n = obs_seq.shape[1]
    base.reset(n)
    lo, hi = _box(bounds)
    est = np.tile(0.5 * (lo + hi), (n, 1, 1))  # (N, 3, 2): 1/mu_hat, b_r_hat, b_l_hat
    side, model = np.zeros((n, 2)), np.zeros((n, 2))
    feedback = np.array(gains.B) + 0.5 / np.array(gains.R)
    g_mu, g_b = np.array(inverse_gains.gamma_slope), np.array(inverse_gains.gamma_break)
    commands, history = [], []
    for obs in obs_seq:
        u = base.act(obs)
        e, de = obs[:, 0:2] - obs[:, 4:6], obs[:, 2:4] - obs[:, 6:8]
        s = de + gains.lam * e
        active = side != 0.0
        est[:, 0] -= np.where(active, dt * g_mu * model * s, 0.0)
        est[:, 1] -= np.where(side > 0.0, dt * g_b * s, 0.0)
        est[:, 2] -= np.where(side < 0.0, dt * g_b * s, 0.0)
        est = np.clip(est, lo, hi)
        u_fb = -feedback * s
        u_ff = u - u_fb
        w = u_ff * est[:, 0] + u_fb
        commands.append(np.where(w > 0, w + est[:, 1], np.where(w < 0, w + est[:, 2], 0.0)))
        side, model = np.sign(w), u_ff
        history.append(est.copy())
    return np.array(commands), np.array(history)


def _near_reference_obs(rng: np.random.Generator, n: int, t: float, spread: float) -> np.ndarray:
    qd, dqd, ddqd = SCENARIOS["paper"].reference(t)
    theta = qd + rng.normal(0.0, spread, (n, 2))
    dtheta = dqd + rng.normal(0.0, 10 * spread, (n, 2))
    return np.concatenate(
        [theta, dtheta, np.broadcast_to(np.concatenate([qd, dqd, ddqd]), (n, 6))], axis=1
    )


def _relative_error(ep: EpisodeResult, k: int) -> np.ndarray:
    """|estimate - truth| / |truth| at sample k: mu, b_r, b_l per joint, (6,)."""
    dz = ep.truth.deadzone
    truth = np.concatenate([dz.mu_r, dz.b_r, dz.b_l])
    est = np.concatenate([ep.estimates["mu"][k], ep.estimates["b_r"][k], ep.estimates["b_l"][k]])
    return np.abs(est - truth) / np.abs(truth)


# --- the configuration ------------------------------------------------------------------------


def test_registered_hinf_adzi_is_the_documented_configuration() -> None:
    entry = CONTROLLERS["hinf+adzi"]
    assert not entry.privileged and not entry.learned and entry.description
    c = make_controller("hinf+adzi", control_period=2.5e-4)
    assert isinstance(c, AdaptiveInverse) and c.name == "hinf+adzi" and not c.privileged
    assert c.control_period == c.base.control_period == 2.5e-4
    assert c.bounds == DEFAULT_BOUNDS and c.inverse_gains == InverseGains()
    assert isinstance(c.base, AdaptiveLaw) and c.base.bounds == INVERTED_BOUNDS
    assert c.base.gains == PAPER_GAINS and c.base.use_v
    # the estimates start at the centres of the A4 boxes (b as hinf+dzi's midpoints)
    np.testing.assert_allclose(
        c.initial, [[0.5 * (1 / 1.2 + 1 / 0.7)] * 2, [2.5, 0.625], [-2.5, -0.625]], rtol=1e-15
    )
    info = c.describe()
    assert info["name"] == "hinf+adzi" and "privileged" not in info
    assert info["base"]["name"] == "hinf-proj[mu=1]"
    assert info["inverse_gains"] == {
        "gamma_slope": (1000.0, 1000.0),
        "gamma_break": (3200.0, 800.0),
    }
    assert info["bounds"]["b_r_max"] == (4.0, 1.0)


def test_estimates_name_the_inverse_and_base_per_arm() -> None:
    c = AdaptiveInverse()
    c.reset(3)
    est = c.estimates()
    assert {k: v.shape for k, v in est.items()} == {
        "e_beta": (3, 3),
        "beta_a": (3, 2),
        "mu": (3, 2),
        "b_r": (3, 2),
        "b_l": (3, 2),
    }
    np.testing.assert_allclose(est["mu"], 1.0 / c.initial[0] * np.ones((3, 2)), rtol=1e-15)
    est["b_r"][:] = 99.0  # copies: the controller's state is not exposed for writing
    assert np.all(c.b_r < 99.0)


# --- the law ----------------------------------------------------------------------------------


@pytest.mark.parametrize("custom", [False, True], ids=["default", "custom"])
def test_law_matches_the_derivation_step_by_step(custom: bool) -> None:
    gains = CUSTOM_GAINS if custom else PAPER_GAINS
    inverse_gains = CUSTOM_INVERSE_GAINS if custom else InverseGains()
    bounds = CUSTOM_BOUNDS if custom else DEFAULT_BOUNDS
    rng = np.random.default_rng(3)
    obs_seq = np.array([_near_reference_obs(rng, 4, 0.01 * k, 3e-3) for k in range(200)])
    expected_v, expected_est = spec_inverse(obs_seq, gains, inverse_gains, bounds, 5e-4)
    c = AdaptiveInverse(gains, inverse_gains, bounds)
    c.reset(4)
    for k, obs in enumerate(obs_seq):
        np.testing.assert_allclose(c.act(obs), expected_v[k], rtol=1e-12, atol=1e-12)
        est = np.stack([c.inv_mu, c.b_r, c.b_l], axis=1)
        np.testing.assert_allclose(est, expected_est[k], rtol=1e-12, atol=1e-12)
    lo, hi = _box(bounds)
    at_bound = np.isclose(expected_est, lo) | np.isclose(expected_est, hi)
    assert at_bound.any() and not at_bound.all()  # the projection was exercised, not everywhere


def test_with_exact_estimates_the_plant_gets_the_model_torque_plus_mu_times_feedback() -> None:
    """§4: outside the estimated band, D(v) = u_ff + mu u_fb + mu phi~^T xi, so with the true
    slope and break points the applied torque is u_ff + mu u_fb, and D(v) - u = (mu - 1) u_fb."""
    dz = DeadZoneParams(b_r=(1.7, 0.3), b_l=(-2.2, -0.8), mu_r=(0.8, 1.15))
    rng = np.random.default_rng(0)
    for k in range(5):
        c, base = AdaptiveInverse(), AdaptiveLaw(bounds=INVERTED_BOUNDS)
        c.reset(50)  # fresh: the first step after a reset does not adapt, so the estimates ...
        base.reset(50)
        c.inv_mu[:] = 1.0 / np.array(dz.mu_r)  # ... that invert are these, the truth
        c.b_r[:], c.b_l[:] = dz.b_r, dz.b_l
        obs = _near_reference_obs(rng, 50, 0.3 * k, 2e-2)
        u, v = base.act(obs), c.act(obs)
        s = obs[:, 2:4] - obs[:, 6:8] + PAPER_GAINS.lam * (obs[:, 0:2] - obs[:, 4:6])
        u_fb = -(np.array(PAPER_GAINS.B) + 0.5 / np.array(PAPER_GAINS.R)) * s
        p = dz.as_array()
        applied = np.asarray(dead_zone_terms(v, p[0], p[1], p[2], p[3]))
        mu = np.array(dz.mu_r)
        np.testing.assert_allclose(applied, u - u_fb + mu * u_fb, rtol=1e-12, atol=1e-12)
        assert np.abs((mu - 1.0) * u_fb).max() > 0.1  # the feedback really is not inverted


def test_the_first_step_after_a_reset_does_not_adapt() -> None:
    """The update pairs s(t_k) with the command of step k - 1; a fresh arm has none."""
    c = AdaptiveInverse()
    c.reset(2)
    obs = _near_reference_obs(np.random.default_rng(1), 2, 0.2, 1e-2)
    c.act(obs)
    initial = np.tile(c.initial, (2, 1, 1))
    np.testing.assert_array_equal(np.stack([c.inv_mu, c.b_r, c.b_l], 1), initial)
    c.act(obs)
    assert not np.array_equal(c.b_r, np.tile(c.initial[1], (2, 1))) or not np.array_equal(
        c.b_l, np.tile(c.initial[2], (2, 1))
    )


def test_reset_arms_resets_only_the_masked_arms() -> None:
    c = AdaptiveInverse()
    c.reset(3)
    rng = np.random.default_rng(2)
    for k in range(20):
        c.act(_near_reference_obs(rng, 3, 0.05 * k, 1e-2))
    before = {k: v.copy() for k, v in c.estimates().items()}
    c.reset_arms(np.array([True, False, True]))
    after = c.estimates()
    fresh = AdaptiveInverse()
    fresh.reset(1)
    for name, value in after.items():
        np.testing.assert_array_equal(value[[0, 2]], np.repeat(fresh.estimates()[name], 2, 0))
        np.testing.assert_array_equal(value[1], before[name][1], err_msg=name)
    assert not np.array_equal(before["b_r"][1], fresh.b_r[0])  # arm 1 had adapted
    # the reset arm does not adapt on its next step (no last command)
    c.act(_near_reference_obs(rng, 3, 1.0, 1e-2))
    np.testing.assert_array_equal(c.b_r[0], fresh.b_r[0])


# --- the Lyapunov function (docs/adaptive-inverse.md §5) --------------------------------------

LYAPUNOV_SCENARIO = dataclasses.replace(
    SCENARIOS["paper"],
    name="lyapunov-adzi",
    deadzone=DeadZoneParams(b_r=(1.0, 0.25), b_l=(-1.0, -0.25), mu_r=(0.9, 1.1)),
    payload=Range.fixed(0.5),
    initial=InitialState(theta_offset=Range(-0.01, 0.01), dtheta_offset=Range(-0.05, 0.05)),
)
"""No disturbance or noise, beta != beta0, A2 slopes mu != 1, and break points on the inner
edges of the default A4 box, so that b_r_hat >= b_r and b_l_hat <= b_l at every step: the
inverse leaves no dead-band remainder d_s and V-dot <= 0 holds (§5)."""


def _lyapunov_windows(break_sign: float = 1.0, window: float = 0.005) -> np.ndarray:
    """V of §5 (eq. 41 extended by the inverse's term) averaged over windows, at 2 kHz."""
    env = DeadZoneArmEnv(LYAPUNOV_SCENARIO)
    obs, _ = env.reset(seed=0)
    c = AdaptiveInverse()
    c.reset(1)
    c._a[:, A_GAMMA_BREAK : A_GAMMA_BREAK + 2] *= break_sign  # -1: the negative control
    truth = env.truth
    rows = []
    for _ in range(4000):
        rows.append(np.concatenate([env.state, c.base.e_beta[0], c.inv_mu[0], c.b_r[0], c.b_l[0]]))
        obs, _, terminated, _, _ = env.step(c.act(obs))
        if terminated:
            break
    x = np.array(rows)
    t = np.arange(len(x)) * env.dt
    qd, dqd, _ = LYAPUNOV_SCENARIO.reference(t)
    e = x[:, :2] - qd
    s = x[:, 2:4] - dqd + PAPER_GAINS.lam * e
    e_beta, inv_mu, b_r, b_l = x[:, 4:7], x[:, 7:9], x[:, 9:11], x[:, 11:13]
    dz, mu = truth.deadzone, np.array(truth.deadzone.mu_r)
    g_mu, g_b = np.array(c.inverse_gains.gamma_slope), np.array(c.inverse_gains.gamma_break)
    e_tilde = (truth.beta - c.beta0) - e_beta
    m = inertia(x[:, :2], truth.beta)
    v = (
        0.5 * np.sum(e**2, 1)
        + 0.5 * np.einsum("ki,kij,kj->k", s, m, s)
        + 0.5 * np.sum(e_tilde**2 / np.array(PAPER_GAINS.gamma_beta), 1)
        + 0.5 * np.sum(mu * (inv_mu - 1.0 / mu) ** 2 / g_mu, 1)
        + 0.5 * np.sum(mu * ((b_r - dz.b_r) ** 2 + (b_l - dz.b_l) ** 2) / g_b, 1)
    )
    k = round(window / env.dt)
    return v[: len(v) // k * k].reshape(-1, k).mean(axis=1)


def test_lyapunov_function_drops_from_every_5ms_window_to_the_next() -> None:
    """Measured at 2 kHz: V averaged over 5 ms drops at all 399 window steps (largest change
    -1.1e-7 relative) and ends at 0.37 V(0). Step to step it rises at 139 of 4000 steps (by up
    to 0.66 %), where w chatters about 0 and the hard inverse's torque jumps by mu (b~_r - b~_l)
    each step; the rise halves with the control period (0.17 % at 10 kHz)."""
    v = _lyapunov_windows()
    assert len(v) == 400
    assert np.max(np.diff(v) / v[:-1]) < 0.0
    assert v[-1] < 0.5 * v[0]


def test_lyapunov_check_fails_for_a_wrong_break_point_sign() -> None:
    """The check has teeth: with the break-point update's sign flipped V rises in 245 of 400
    windows (measured) and ends at 4.8 V(0)."""
    v = _lyapunov_windows(break_sign=-1.0)
    assert np.sum(np.diff(v) > 0.0) > 100
    assert v[-1] > 2.0 * v[0]


# --- convergence on the persistently exciting eq. 49 reference ----------------------------------


def test_estimates_converge_to_the_true_dead_zone_on_paper() -> None:
    """On ``paper`` (no noise, no disturbance, beta = beta0; eq. 49 sweeps u through both signs
    and a range of magnitudes on each joint, so (u_ff, [w > 0], [w < 0]) is persistently
    exciting), from the box centres 25 % (b) and 12 % (mu) off. Measured relative errors
    (mu1, mu2, b_r1, b_r2, b_l1, b_l2) at 10 s: 0.008, 0.051, 0.001, 0.007, 0.008, 0.004; at
    1 s already 0.021, 0.091, 0.007, 0.002, 0.031, 0.031. mu2 converges least: the motion
    shows only the ratio of beta0 + e_beta to mu_hat (§8); e_beta ends 3.6 % and 3.9 % below
    a2 and a3, so that ratio is within 1.6 % on joint 2. Steady-state error 0.0013 / 0.0046
    mrad, the oracle's 0.0042 / 0.0015."""
    ep = run_episode("hinf+adzi", "paper", 0)
    assert not ep.metrics.diverged
    start, end = _relative_error(ep, 0), _relative_error(ep, -1)
    np.testing.assert_allclose(start, [0.116, 0.116, 0.25, 0.25, 0.25, 0.25], atol=1e-3)
    assert np.all(end[2:] < 0.02)  # the break points within 2 %
    assert np.all(end[:2] < 0.08)  # the slopes within 8 %
    assert np.all(end[2:] < 0.1 * start[2:]) and np.all(end[:2] < 0.5 * start[:2])
    last_second = np.array([_relative_error(ep, k) for k in range(len(ep.t) - 2000, len(ep.t))])
    assert np.all(last_second[:, 2:] < 0.03)  # and stays there
    assert np.mean(ep.metrics.rms_error) == pytest.approx(2.97e-6, rel=0.05)


def test_estimates_track_each_seeds_own_break_points_on_test_wide_deadzone() -> None:
    """Each seed draws its own break points (1.2x-1.7x the paper's, per joint and side) with no
    noise or disturbance. Measured at 10 s over seeds 0-4: break points within 2.6 % (mean
    1.1 %) of the truth, from up to 24 % off; slopes within 6.4 % (truth 1, start 0.884)."""
    episodes = run_batch(["hinf+adzi"], "test-wide-deadzone", range(5))
    assert len({ep.truth.deadzone for ep in episodes}) == 5
    start = np.array([_relative_error(ep, 0) for ep in episodes])
    end = np.array([_relative_error(ep, -1) for ep in episodes])
    assert start[:, 2:].max() > 0.15
    assert end[:, 2:].max() < 0.04 and end[:, 2:].mean() < 0.02
    assert end[:, :2].max() < 0.08
    assert end.mean() < 0.25 * start.mean()


# --- the projection holds the A4 bounds ----------------------------------------------------------


def _assert_inside(ep: EpisodeResult, bounds: DeadZoneBounds) -> None:
    mu, b_r, b_l = ep.estimates["mu"], ep.estimates["b_r"], ep.estimates["b_l"]
    tol = 1e-12
    assert np.all(mu >= np.array(bounds.mu_min) * (1 - tol)), ep.seed
    assert np.all(mu <= np.array(bounds.mu_max) * (1 + tol)), ep.seed
    assert np.all((b_r >= bounds.b_r_min) & (b_r <= bounds.b_r_max)), ep.seed
    assert np.all((b_l >= bounds.b_l_min) & (b_l <= bounds.b_l_max)), ep.seed


def test_projection_holds_the_default_bounds_at_every_step_under_noise() -> None:
    episodes = run_batch(["hinf+adzi"], "test-sensor-noise", range(3))
    for ep in episodes:
        assert not ep.metrics.diverged
        _assert_inside(ep, DEFAULT_BOUNDS)


def test_projection_holds_bounds_the_truth_sits_on_or_outside() -> None:
    """On ``paper`` (mu = 1, b = +-(2, 0.5)) with boxes that break A4: the slope box [0.7, 0.95]
    lies below the truth, joint 1's right box [1.0, 1.5] below and joint 2's [0.6, 0.9] above
    it, joint 2's left box ends on it (b_l_max = -0.5). Every step stays inside. Measured: b_r
    ends on the edges nearest the truth (held there for 52 % and 83 % of the steps), mu_hat
    touches 0.95 on both joints, b_l_hat of joint 2 sits on -0.5 for 18 % of the steps."""
    bounds = DeadZoneBounds(
        mu_min=(0.7, 0.7),
        mu_max=(0.95, 0.95),
        b_r_min=(1.0, 0.6),
        b_r_max=(1.5, 0.9),
        b_l_min=(-4.0, -1.0),
        b_l_max=(-1.0, -0.5),
    )
    ep = run_episode(AdaptiveInverse(bounds=bounds), "paper", 0)
    assert not ep.metrics.diverged
    _assert_inside(ep, bounds)
    mu, b_r, b_l = ep.estimates["mu"], ep.estimates["b_r"], ep.estimates["b_l"]
    np.testing.assert_array_equal(b_r[-1], [1.5, 0.6])
    assert np.mean(b_r[:, 0] == 1.5) > 0.3 and np.mean(b_r[:, 1] == 0.6) > 0.5
    np.testing.assert_allclose(mu.max(axis=0), [0.95, 0.95], rtol=1e-12)
    assert np.mean(b_l[:, 1] == -0.5) > 0.1 and b_l[-1, 1] == pytest.approx(-0.5, abs=0.05)


def test_projection_holds_when_the_error_is_huge() -> None:
    """One step with |s| of order 10^3 rad/s would move every estimate far past its box."""
    c = AdaptiveInverse(bounds=CUSTOM_BOUNDS)
    c.reset(4)
    obs = np.zeros((4, 10))
    obs[:, 2:4] = np.array([[1, 1], [-1, -1], [1, -1], [-1, 1]]) * 1e3  # dtheta: s = +-1000
    for _ in range(3):
        c.act(obs)
        c.act(-obs)
    lo, hi = _box(CUSTOM_BOUNDS)
    est = np.stack([c.inv_mu, c.b_r, c.b_l], axis=1)
    assert np.all((est >= lo) & (est <= hi))
    assert np.isin(est, np.stack([lo, hi])).any()


# --- it never reads the truth ------------------------------------------------------------------


def test_it_is_not_privileged_and_the_harness_never_tells_it_the_truth(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    c = make_controller("hinf+adzi")
    assert not c.privileged and not CONTROLLERS["hinf+adzi"].privileged
    assert type(c).set_truths is Controller.set_truths  # the no-op: nothing to read one with

    def told(self: Controller, truths: Sequence[Truth]) -> None:
        raise AssertionError(f"{self.name} was told the truth")

    monkeypatch.setattr(Controller, "set_truths", told)
    results = run_batch(["hinf+adzi"], "test-wide-deadzone", [0, 1], seconds=0.05)
    assert len(results) == 2 and not any(r.metrics.diverged for r in results)


# --- bad arguments ------------------------------------------------------------------------------


@pytest.mark.parametrize("field", ["gamma_slope", "gamma_break"])
@pytest.mark.parametrize(
    "bad",
    [
        (0.0, 1.0),
        (1.0, -2.0),
        (math.nan, 1.0),
        (1.0, math.inf),
        (1.0,),
        (1.0, 2.0, 3.0),
        5.0,
        ("a", "b"),
    ],
)
def test_inverse_gains_reject_bad_values_naming_the_field(field: str, bad: Any) -> None:
    with pytest.raises(ValueError, match=f"InverseGains.{field}"):
        InverseGains(**{field: bad})


def test_inverse_gains_normalise_to_float_tuples() -> None:
    g = InverseGains(gamma_slope=[1, 2], gamma_break=np.array([3.0, 4.0]))  # type: ignore[arg-type]
    assert g.gamma_slope == (1.0, 2.0) and g.gamma_break == (3.0, 4.0)
    assert all(type(v) is float for v in (*g.gamma_slope, *g.gamma_break))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"gains": InverseGains()}, "gains must be of type HInfGains"),
     ({"inverse_gains": PAPER_GAINS}, "inverse_gains must be of type InverseGains"),
     ({"bounds": (0.7, 1.2)}, "bounds must be of type DeadZoneBounds"),
     ({"control_period": 0.0}, "control_period"), ({"control_period": -1e-3}, "control_period"),
     ({"control_period": math.nan}, "control_period"),
     ({"beta0": np.zeros(2)}, "beta0 must have 3 entries")],
)  # fmt: skip
def test_adaptive_inverse_rejects_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        AdaptiveInverse(**kwargs)


def test_bad_use_raises_clear_errors() -> None:
    c = AdaptiveInverse()
    with pytest.raises(ValueError, match="num_arms must be >= 1"):
        c.reset(0)
    with pytest.raises(ValueError, match="takes no argument"):
        parse_spec("hinf+adzi:3")
    c.reset(2)
    with pytest.raises(ValueError, match="shape"):
        c.act(np.zeros((2, 9)))
    with pytest.raises(ValueError, match="reset for 2 arm"):
        c.act(np.zeros((3, 10)))
    bad = np.zeros((2, 10))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="arm 1 dtheta2=nan"):
        c.act(bad)
    np.testing.assert_array_equal(c.b_r, np.tile(c.initial[1], (2, 1)))  # nothing moved


# --- it survives paper and the test set -----------------------------------------------------------


@pytest.mark.slow
def test_survives_paper_and_the_test_set_and_beats_hinf_proj_on_seeds_0_to_4() -> None:
    """Full 10 s episodes. Measured, steady-state RMS error [mrad] link 1 / link 2, hinf+adzi
    vs hinf-proj: paper 0.001/0.005 vs 0.732/0.159; test-payload 0.006/0.039 vs 0.769/0.184;
    test-weak-actuator 0.024/0.008 vs 0.695/0.184; test-wide-deadzone 0.015/0.008 vs
    1.056/0.256; test-disturbance 0.088/0.081 vs 1.023/0.354; test-sensor-noise 0.032/0.039 vs
    0.646/0.120; test-mixed 0.087/0.070 vs 1.088/0.285 (8x to 150x lower, mean over joints);
    on the held-out references 315x to 554x lower. RMS commanded torque within 3.4 % of
    hinf-proj's, 6.3 % on test-slow (small torques). On test-healthy-noisy, whose break points
    lie far below the A4 bounds, it over-compensates: 0.090/0.108 vs 0.070/0.097 mrad (0.8x)
    and +15 % RMS torque on link 2, without diverging (docs/adaptive-inverse.md)."""
    scenarios = ["paper", *TEST_SET]
    outside_a4 = {"test-healthy-noisy"}
    ev = evaluate(["hinf+adzi", "hinf-proj"], scenarios, range(5))
    for scenario in scenarios:
        adzi, proj = ev.select("hinf+adzi", scenario), ev.select("hinf-proj", scenario)
        assert len(adzi) == 5 and all(ep.t[-1] == pytest.approx(10.0 - 5e-4) for ep in adzi)
        assert not any(ep.metrics.diverged or ep.metrics.lost_tracking for ep in adzi), scenario
        error = {
            name: np.mean([ep.metrics.rms_error for ep in eps])
            for name, eps in (("adzi", adzi), ("proj", proj))
        }
        torque = np.mean([ep.metrics.rms_torque for ep in adzi], axis=0)
        base_torque = np.mean([ep.metrics.rms_torque for ep in proj], axis=0)
        if scenario in outside_a4:
            assert error["adzi"] < 1.5 * error["proj"], scenario
            assert np.all(torque < 1.25 * base_torque), scenario
        else:
            assert error["adzi"] < error["proj"] / 5, scenario
            assert np.all(torque < 1.10 * base_torque), scenario
        for ep in adzi:
            _assert_inside(ep, DEFAULT_BOUNDS)
