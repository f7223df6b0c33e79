"""The fast-mode limit of hinf-proj (docs/robust-adaptation.md): its ceiling on beta_a2, the
healthy noisy actuator it exists for, the configurations it leaves alone, and the Lyapunov
decrease with the projection's extra term."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_controllers import (  # tests/ is on sys.path under pytest's default import mode
    CUSTOM_GAINS,
    _lyapunov_run,
    _near_reference_obs,
    _random_obs,
    spec_fast_mode_ceiling,
)

from dzarm.controllers import (
    DEFAULT_BOUNDS,
    FAST_MODE_LIMIT,
    PAPER_GAINS,
    AdaptiveLaw,
    DeadZoneBounds,
    FastModeLimit,
    make_controller,
)
from dzarm.controllers.bank import fuse
from dzarm.controllers.deadzone_inverse import DeadZoneInverse
from dzarm.envs import SCENARIOS, TEST_SET, Range
from dzarm.envs.dynamics import inertia
from dzarm.eval.harness import EpisodeResult, run_batch

LO, HI = DEFAULT_BOUNDS.beta_a_interval(PAPER_GAINS.kbar)
HEALTHY = dataclasses.replace(SCENARIOS["sensor-noise"], deadzone_scale=Range.fixed(1e-6))
"""The issue's case: sensor-noise with the dead-zone scaled to 1e-6 (its seed stream kept)."""


def _a4_only(name: str = "a4-only", **kwargs: object) -> AdaptiveLaw:
    """hinf-proj as it was before the fast-mode limit: the A4 interval alone."""
    return AdaptiveLaw(bounds=DEFAULT_BOUNDS, name=name, **kwargs)  # type: ignore[arg-type]


def _fast_pole_gain(result: EpisodeResult) -> np.ndarray:
    """dt lambda_max(M^-1 G Kd) per step with the episode's TRUE arm and slopes (eq. R2)."""
    g = PAPER_GAINS
    m = inertia(result.theta, result.truth.beta)
    kd = np.diag(np.array(g.B) + 0.5 / np.array(g.R))[None] + g.lam * m
    gain = np.array(result.truth.deadzone.mu_r) * (1.0 + result.estimates["beta_a"]) / g.kbar
    a = result.control_period * np.linalg.solve(m, gain[:, :, None] * kd)
    return np.linalg.eigvals(a).real.max(axis=1)


# --- the ceiling ---------------------------------------------------------------------------


def test_fast_mode_limit_validates() -> None:
    for radius in (0.0, 1.0, -0.5, float("nan")):
        with pytest.raises(ValueError, match="pole_radius"):
            FastModeLimit(pole_radius=radius)
    with pytest.raises(ValueError, match="slope_max"):
        FastModeLimit(slope_max=(1.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="needs bounds"):
        AdaptiveLaw(fast_mode=FAST_MODE_LIMIT)
    assert FAST_MODE_LIMIT == FastModeLimit(0.95, None)
    assert make_controller("hinf-proj").fast_mode == FAST_MODE_LIMIT  # type: ignore[attr-defined]
    dzi = make_controller("hinf+dzi")
    assert dzi.base.fast_mode == FAST_MODE_LIMIT  # type: ignore[attr-defined]


@pytest.mark.parametrize("gains", [PAPER_GAINS, CUSTOM_GAINS], ids=["paper-gains", "custom-gains"])
@pytest.mark.parametrize("dt", [5e-4, 7e-4])
def test_ceiling_is_where_the_fast_pole_reaches_the_bound(gains, dt: float) -> None:
    """The closed form (M-matrix test) equals a bisection on numpy eigenvalues; where it binds,
    the fast eigenvalue sits exactly on 1 + pole_radius; where the A4 top binds, below it."""
    law = AdaptiveLaw(gains, bounds=DEFAULT_BOUNDS, fast_mode=FAST_MODE_LIMIT, control_period=dt)
    lo, hi = DEFAULT_BOUNDS.beta_a_interval(gains.kbar)
    theta2 = np.linspace(-np.pi, np.pi, 73)
    ceiling = law.beta_a_ceiling(theta2)
    spec = [spec_fast_mode_ceiling(q, gains, dt, DEFAULT_BOUNDS, FAST_MODE_LIMIT) for q in theta2]
    np.testing.assert_allclose(ceiling, spec, rtol=1e-12, atol=1e-13)
    assert np.all(ceiling >= lo[1]) and np.all(ceiling <= hi[1])
    binding = (ceiling < hi[1]) & (ceiling > lo[1])
    assert binding.any()
    assert ceiling[np.argmin(np.abs(theta2))] == ceiling.min()
    slope = np.array(DEFAULT_BOUNDS.mu_max)
    for q, c in zip(theta2[binding], ceiling[binding], strict=True):
        m = inertia(np.array([0.0, q]), law.beta0)
        kd = np.diag(np.array(gains.B) + 0.5 / np.array(gains.R)) + gains.lam * m
        g = np.diag(slope * (1.0 + np.array([hi[0], c])) / np.array(gains.kbar))
        top = np.linalg.eigvals(dt * np.linalg.solve(m, g @ kd)).real.max()
        assert top == pytest.approx(1.0 + FAST_MODE_LIMIT.pole_radius, rel=1e-12)


def test_paper_ceiling_values() -> None:
    """Measured: at 2 kHz the ceiling is 0.136 at theta2 = 0 (0.372 for slopes up to 1 only),
    and the A4 top 0.429 from |theta2| = 1 rad; at 10 kHz it never binds."""
    law = make_controller("hinf-proj")
    assert isinstance(law, AdaptiveLaw)
    c = law.beta_a_ceiling([0.0, 0.5, 1.0, 1.8])
    np.testing.assert_allclose(c, [0.1361, 0.2219, HI[1], HI[1]], atol=1e-4)
    nominal = AdaptiveLaw(bounds=DEFAULT_BOUNDS, fast_mode=FastModeLimit(slope_max=(1.0, 1.0)))
    assert nominal.beta_a_ceiling(0.0) == pytest.approx(0.372, abs=1e-3)
    fast = make_controller("hinf-proj", control_period=1e-4)
    assert isinstance(fast, AdaptiveLaw)
    np.testing.assert_array_equal(fast.beta_a_ceiling(np.linspace(-3, 3, 61)), HI[1])


def test_the_projection_holds_beta_a_below_its_ceiling_at_every_step() -> None:
    """Noisy observations near the reference, estimates started at the A4 top: after each act
    beta_a1 is in the A4 interval and beta_a2 at most the ceiling of the theta2 just seen."""
    rng = np.random.default_rng(4)
    n, dt = 8, 5e-4
    law = make_controller("hinf-proj", dt)
    law.reset(n)
    law.beta_a[:] = HI
    pinned = 0
    for k in range(400):
        obs = _near_reference_obs(rng, n, k * dt)
        law.act(obs)
        ceiling = law.beta_a_ceiling(obs[:, 1])
        assert np.all(law.beta_a[:, 0] >= LO[0]) and np.all(law.beta_a[:, 0] <= HI[0])
        assert np.all(law.beta_a[:, 1] >= LO[1]) and np.all(law.beta_a[:, 1] <= ceiling)
        pinned += int(np.sum((law.beta_a[:, 1] == ceiling) & (ceiling < HI[1])))
    assert pinned > 100  # the ceiling did bind, not only the A4 top


# --- the healthy noisy actuator ------------------------------------------------------------


def test_test_healthy_noisy_is_a_held_out_healthy_noisy_scenario() -> None:
    sc = SCENARIOS["test-healthy-noisy"]
    assert "test-healthy-noisy" in TEST_SET
    noisy = SCENARIOS["test-sensor-noise"]
    assert sc.deadzone_scale == Range(0.001, 0.1)
    assert sc.noise == noisy.noise and sc.noise_scale == noisy.noise_scale
    assert (
        dataclasses.replace(
            sc, name=noisy.name, description=noisy.description, deadzone_scale=noisy.deadzone_scale
        )
        == noisy
    )


@pytest.fixture(scope="module")
def healthy_runs() -> dict[str, list[EpisodeResult]]:
    """hinf-proj, its A4-only predecessor and case1 on test-healthy-noisy and on the issue's
    sensor-noise with the dead-zone at 1e-6, seeds 0-4 (one batch each)."""
    out: dict[str, list[EpisodeResult]] = {}
    for sc in ("test-healthy-noisy", HEALTHY):
        for r in run_batch(["hinf-proj", _a4_only(), "case1"], sc, range(5)):
            out.setdefault(f"{r.scenario.name}/{r.controller}", []).append(r)
    return out


@pytest.mark.parametrize("scenario", ["test-healthy-noisy", "sensor-noise"])
def test_hinf_proj_survives_a_healthy_noisy_actuator_on_every_seed(healthy_runs, scenario) -> None:
    """Measured (seeds 0-4), test-healthy-noisy: RMS e (0.070, 0.097) mrad, RMS tau
    (2.38, 0.76) N m; the same seeds 0-19 in docs/robust-adaptation.md: 0 of 20 diverge."""
    runs = healthy_runs[f"{scenario}/hinf-proj"]
    case1 = healthy_runs[f"{scenario}/case1"]
    assert len(runs) == 5
    for r, c in zip(runs, case1, strict=True):
        assert not r.metrics.diverged and not r.metrics.lost_tracking, r.seed
        assert max(r.metrics.rms_error) < 0.2e-3, r.seed
        assert r.metrics.rms_torque[1] < 2.0 * c.metrics.rms_torque[1] + 0.5, r.seed  # no chatter
        assert _fast_pole_gain(r).max() < 1.0 + FAST_MODE_LIMIT.pole_radius  # |z| < 0.95


@pytest.mark.parametrize("scenario", ["test-healthy-noisy", "sensor-noise"])
def test_the_a4_interval_alone_diverges_there(healthy_runs, scenario) -> None:
    """The negative control: measured 5 of 5 diverged on each; beta_a2 sits at the A4 top
    and the fast pole leaves the unit circle (dt lambda_max 2.03) before the first one does."""
    runs = healthy_runs[f"{scenario}/a4-only"]
    assert sum(r.metrics.diverged for r in runs) >= 4
    for r in runs:
        assert np.isclose(r.estimates["beta_a"][:, 1], HI[1]).mean() > 0.3
        assert _fast_pole_gain(r)[: len(r.t) // 2].max() > 2.0
    assert not any(r.metrics.diverged for r in healthy_runs[f"{scenario}/case1"])


# --- what it leaves alone ------------------------------------------------------------------

BEFORE = {
    "hinf": ([4.0829666994676135, 0.8806403026983464],
             [0.02815130312088636, 0.02280688805938272, 0.030104098709647288]),
    "case1": ([3.649810747077459, 1.0326174395673484],
              [0.34568354529611706, 0.11427894012211595, 0.08829507839848574]),
    "case1+v": ([3.9440099691030177, 1.0769829714029056],
                [0.35227330943007057, 0.05891725075116416, 0.07412289898794104]),
    "a4-only": ([3.966806567190193, 1.039153533647562],
                [0.19336888472361116, 0.028360358874589944, 0.04554953503264132]),
    "a4-only+dzi": ([3.6959640575773713, 0.9734150388432683],
                    [-0.0012481664887878396, 0.040843357833234645, 0.01928329988999972]),
}  # fmt: skip
"""Last torque and e_beta of test-mixed seed 1 after 2.5 s, recorded with the code before the
fast-mode limit (commit e52d6a7); there and here they agree bit for bit."""


def test_configurations_without_the_limit_are_what_they_were() -> None:
    controllers = [make_controller("hinf"), make_controller("case1"), make_controller("case1+v"),
                   _a4_only(), DeadZoneInverse(_a4_only(), name="a4-only+dzi")]  # fmt: skip
    for r in run_batch(controllers, "test-mixed", [1], seconds=2.5):
        torque, e_beta = BEFORE[r.controller]
        np.testing.assert_allclose(r.torque[-1], torque, rtol=1e-9, err_msg=r.controller)
        np.testing.assert_allclose(r.estimates["e_beta"][-1], e_beta, rtol=1e-9)


def test_a_limit_that_never_binds_changes_nothing_bit_for_bit() -> None:
    """With slope_max tiny the ceiling is far above the A4 top: the branch then leaves every
    torque and estimate as the law without it computes them (the same kernel, other columns)."""
    loose = FastModeLimit(slope_max=(1e-3, 1e-3))
    rng = np.random.default_rng(8)
    with_limit = AdaptiveLaw(CUSTOM_GAINS, bounds=DEFAULT_BOUNDS, fast_mode=loose)
    without = AdaptiveLaw(CUSTOM_GAINS, bounds=DEFAULT_BOUNDS)
    for c in (with_limit, without):
        c.reset(6)
    for _ in range(300):
        obs = _random_obs(rng, 6)
        np.testing.assert_array_equal(with_limit.act(obs), without.act(obs))
    np.testing.assert_array_equal(with_limit.beta_a, without.beta_a)
    np.testing.assert_array_equal(with_limit.e_beta, without.e_beta)
    lo, hi = DEFAULT_BOUNDS.beta_a_interval(CUSTOM_GAINS.kbar)
    assert np.isin(with_limit.beta_a, [*lo, *hi]).any()  # the A4 clip was exercised


def test_a_bank_fuses_laws_with_and_without_the_limit_bit_for_bit() -> None:
    members = [
        make_controller("hinf-proj"),
        _a4_only(),
        make_controller("hinf+dzi"),
        AdaptiveLaw(bounds=DeadZoneBounds(mu_min=(0.8, 0.8)), fast_mode=FastModeLimit(0.8)),
    ]
    alone = [
        make_controller("hinf-proj"),
        _a4_only(),
        make_controller("hinf+dzi"),
        AdaptiveLaw(bounds=DeadZoneBounds(mu_min=(0.8, 0.8)), fast_mode=FastModeLimit(0.8)),
    ]
    for a, b in zip(members, alone, strict=True):
        a.reset(3)
        b.reset(3)
    bank = fuse(members)
    assert bank is not None
    rng = np.random.default_rng(2)
    for k in range(300):
        obs = _near_reference_obs(rng, 12, k * 5e-4)
        tau = bank.act(obs)
        for j, c in enumerate(alone):
            np.testing.assert_array_equal(tau[3 * j : 3 * j + 3], c.act(obs[3 * j : 3 * j + 3]))
    for m, c in zip(members, alone, strict=True):
        np.testing.assert_array_equal(m.estimates()["beta_a"], c.estimates()["beta_a"])


# --- Lyapunov with the projection (docs/robust-adaptation.md, eq. R6) -----------------------


class _Started(AdaptiveLaw):
    """A law whose estimates start at ``beta_a0`` instead of 0 (reset keeps that start)."""

    def __init__(self, beta_a0: tuple[float, float], **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.beta_a0 = np.array(beta_a0)

    def reset(self, num_arms: int = 1) -> None:
        super().reset(num_arms)
        self.beta_a[:] = self.beta_a0


def test_lyapunov_decreases_with_the_ceiling_binding_and_its_term_is_the_derived_one() -> None:
    """No dead-zone, mu = kbar, so the ideal beta_a is 0, inside the ceiling. From beta_a =
    (0.4, 0.4) at theta2 = 0 the first update is clipped to 0.136. V_1 - V_0 is the A4-only
    step plus the derived projection term 1/2 Gamma_a2^-1 (c^2 - b^2) <= 0 (b the clipped-off
    value); afterwards V keeps dropping up to the 2 kHz discretisation (measured: 66 of 4000
    steps rise, by at most 2.3e-8 relative, as without the limit)."""
    dt = 5e-4
    start = (0.4, 0.4)
    limited = _Started(start, bounds=DEFAULT_BOUNDS, fast_mode=FAST_MODE_LIMIT, control_period=dt)
    a4 = _Started(start, bounds=DEFAULT_BOUNDS, control_period=dt)
    _, v, _ = _lyapunov_run(dt, controller=limited)
    _, v_a4, _ = _lyapunov_run(dt, controller=a4)
    rel = np.diff(v) / v[:-1]
    assert len(v) == 4001 and rel.max() <= 1e-7
    assert v[-1] < 0.6 * v[0]  # measured 0.51 (0.67 without the limit)
    ceiling = _first_update(start, dt, FAST_MODE_LIMIT)  # clipped at theta2(0) ~ 0
    assert ceiling == pytest.approx(limited.beta_a_ceiling(0.0), abs=1e-3)
    assert ceiling == pytest.approx(0.136, abs=1e-3)
    b = _first_update(start, dt)
    assert b > ceiling + 0.2  # the projection removed most of the step's beta_a2
    term = 0.5 * (ceiling**2 - b**2) / PAPER_GAINS.gamma_a[1]
    assert term < 0.0
    assert v[1] - v[0] == pytest.approx(v_a4[1] - v_a4[0] + term, rel=1e-9)


def _first_update(
    beta_a0: tuple[float, float], dt: float, fast_mode: FastModeLimit | None = None
) -> float:
    """beta_a2 after the first step of the Lyapunov run (without a limit: what it clips)."""
    law = _Started(beta_a0, bounds=DEFAULT_BOUNDS, fast_mode=fast_mode, control_period=dt)
    _lyapunov_run(dt, seconds=dt, controller=law)
    return float(law.beta_a[0, 1])


def test_lyapunov_rises_when_the_projection_excludes_the_ideal_estimate() -> None:
    """The negative control of eq. R6: an interval [0.3, 0.43] that does not hold the ideal
    beta_a = 0 moves the estimate away from it; the same term, now positive, makes V rise."""
    dt = 5e-4
    off = DeadZoneBounds(mu_min=(0.7, 0.7), mu_max=(1 / 1.3, 1 / 1.3))  # beta_a in [0.3, 0.43]
    _, v, _ = _lyapunov_run(dt, controller=AdaptiveLaw(bounds=off, control_period=dt))
    exact = AdaptiveLaw(control_period=dt)  # the same first step, unprojected
    _, v_exact, _ = _lyapunov_run(dt, seconds=dt, controller=exact)
    lo = off.beta_a_interval(PAPER_GAINS.kbar)[0]
    b = exact.beta_a[0]
    term = 0.5 * np.sum((lo**2 - b**2) / np.array(PAPER_GAINS.gamma_a))
    assert v[1] - v[0] == pytest.approx(v_exact[1] - v_exact[0] + term, rel=1e-9)
    assert v[1] > v[0]
