"""The paper's controllers: gains, the law of docs/model.md §3, batching, what a controller may
see, the Lyapunov decrease (docs/model.md §3) and the digital-implementation facts of docs/model.md
section 4, measured with this code.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import subprocess
import sys

import numpy as np
import pytest

from dzarm.controllers import (
    BETA0,
    CONTROLLERS,
    DEFAULT_BOUNDS,
    FAST_MODE_LIMIT,
    PAPER_GAINS,
    AdaptiveLaw,
    Controller,
    ControllerEntry,
    DeadZoneBounds,
    HInfGains,
    make_controller,
    parse_spec,
    register_controller,
)
from dzarm.envs import NOMINAL_ARM, SCENARIOS, DeadZoneArmEnv, DeadZoneParams, Range
from dzarm.envs.dynamics import inertia, regressor
from dzarm.envs.scenarios import InitialState
from dzarm.eval.harness import run_batch, run_episode

CUSTOM_GAINS = HInfGains(
    kbar=(0.8, 1.3),
    lam=5.0,
    B=(12.0, 25.0),
    gamma_beta=(1.0, 2.0, 0.7),
    gamma_a=(50.0, 90.0),
    R=(0.1, 0.03),
)
"""Non-default gains, so that Kbar is not the identity and every gain enters distinguishably."""

VARIANTS: dict[str, dict[str, object]] = {
    "hinf": {},
    "hinf-proj": {"bounds": DEFAULT_BOUNDS, "fast_mode": FAST_MODE_LIMIT},
    "case1": {"use_v": False, "adapt_input_gain": False},
    "case1+v": {"use_v": True, "adapt_input_gain": False},
}
"""The registered configurations of AdaptiveLaw, rebuilt here with arbitrary gains."""

NO_DEADZONE = DeadZoneParams(b_r=(1e-12, 1e-12), b_l=(-1e-12, -1e-12))
"""The dead-zone removed: mu = 1 = kbar and break points at rounding level."""


def _variant(name: str, gains: HInfGains = PAPER_GAINS, dt: float = 5e-4) -> AdaptiveLaw:
    return AdaptiveLaw(gains, control_period=dt, name=name, **VARIANTS[name])  # type: ignore[arg-type]


def _random_obs(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """Observations [theta, dtheta, theta_d, dtheta_d, ddtheta_d] of realistic magnitude."""
    scale = np.array([1.5, 1.5, 5.0, 5.0, 0.9, 1.8, 3.6, 7.2, 14.4, 28.8])
    shape = (10,) if n is None else (n, 10)
    return rng.uniform(-1.0, 1.0, shape) * scale


def _near_reference_obs(rng: np.random.Generator, n: int, t: float) -> np.ndarray:
    """Observations of n arms close to the eq. 49 reference at time t (closed-loop-like)."""
    qd, dqd, ddqd = SCENARIOS["paper"].reference(t)
    theta = qd + rng.normal(0.0, 2e-3, (n, 2))
    dtheta = dqd + rng.normal(0.0, 2e-2, (n, 2))
    ref = np.broadcast_to(np.concatenate([qd, dqd, ddqd]), (n, 6))
    return np.concatenate([theta, dtheta, ref], axis=1)


def spec_fast_mode_ceiling(theta2, gains, dt, bounds, fast_mode, *, use_v=True):
    """docs/robust-adaptation.md eq. R4 by bisection on numpy eigenvalues (not the closed form):
    the largest beta_a2 in the A4 interval at which dt M0^-1 G Kd has no eigenvalue above
    1 + pole_radius, with beta_a1 at its upper bound; the interval's bottom if none is."""
    lo, hi = bounds.beta_a_interval(gains.kbar)
    slope = np.array(fast_mode.slope_max or bounds.mu_max)
    m = inertia(np.array([0.0, theta2]), NOMINAL_ARM.beta)
    kd = np.diag(np.array(gains.B) + (0.5 / np.array(gains.R) if use_v else 0.0)) + gains.lam * m

    def admissible(beta_a2: float) -> bool:
        g = np.diag(slope * (1.0 + np.array([hi[0], beta_a2])) / np.array(gains.kbar))
        return np.linalg.eigvals(dt * np.linalg.solve(m, g @ kd)).real.max() <= (
            1.0 + fast_mode.pole_radius
        )

    if admissible(hi[1]) or not admissible(lo[1]):
        return hi[1] if admissible(hi[1]) else lo[1]
    a, b = lo[1], hi[1]
    for _ in range(80):
        a, b = ((a + b) / 2, b) if admissible((a + b) / 2) else (a, (a + b) / 2)
    return a


def spec_law(obs, e_beta, beta_a, gains, dt, *, use_v, adapt, bounds=None, fast_mode=None):
    """docs/model.md §3, written out with numpy matrices: returns (tau, e_beta', beta_a')."""
    theta, dtheta = obs[0:2], obs[2:4]
    qd, dqd, ddqd = obs[4:6], obs[6:8], obs[8:10]
    lam = gains.lam
    e = theta - qd
    de = dtheta - dqd
    s = de + lam * e
    qr_dot = dqd - lam * e
    qr_ddot = ddqd - lam * de
    ye = regressor(theta, dtheta, qr_dot, qr_ddot)
    kbar_inv = np.linalg.inv(np.diag(gains.kbar))
    b = np.diag(gains.B)
    r_inv = np.linalg.inv(np.diag(gains.R))
    gamma_beta = np.diag(gains.gamma_beta)
    gamma_a = np.diag(gains.gamma_a)
    beta0 = NOMINAL_ARM.beta

    v = -0.5 * r_inv @ s if use_v else np.zeros(2)
    tau0 = e + b @ s - ye @ (beta0 + e_beta) - v
    if adapt:
        tau = -kbar_inv @ ((1.0 + beta_a) * tau0)  # eq. 26
        beta_a_next = beta_a + dt * gamma_a @ (tau0 * s)  # eq. 31, forward Euler
        if bounds is not None:
            lo, hi = bounds.beta_a_interval(gains.kbar)
            beta_a_next = np.clip(beta_a_next, lo, hi)
        if fast_mode is not None:  # docs/robust-adaptation.md eq. R4, at the measured theta2
            ceiling = spec_fast_mode_ceiling(theta[1], gains, dt, bounds, fast_mode, use_v=use_v)
            beta_a_next[1] = min(beta_a_next[1], ceiling)
    elif use_v:
        tau = -kbar_inv @ tau0  # case 1 + v
        beta_a_next = beta_a
    else:
        tau = kbar_inv @ (-e - b @ s + ye @ (beta0 + e_beta))  # eq. 50, as the paper writes it
        beta_a_next = beta_a
    e_beta_next = e_beta + dt * (-gamma_beta @ ye.T @ s)  # eq. 30, forward Euler
    return tau, e_beta_next, beta_a_next


# --- gains and bounds --------------------------------------------------------------------


@pytest.mark.parametrize("field", ["kbar", "lam", "B", "gamma_beta", "gamma_a", "R"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_hinf_gains_reject_non_positive_or_non_finite(field: str, bad: float) -> None:
    n = {"kbar": 2, "lam": 0, "B": 2, "gamma_beta": 3, "gamma_a": 2, "R": 2}[field]
    if n == 0:
        value: object = bad
    else:
        good = list(getattr(PAPER_GAINS, field))
        good[-1] = bad
        value = tuple(good)
    with pytest.raises(ValueError, match=field):
        HInfGains(**{field: value})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("field", "value"),
    [("kbar", (1.0, 1.0, 1.0)), ("B", (30.0,)), ("gamma_beta", (3.0, 2.5)),
     ("gamma_a", (1.0, 2.0, 3.0)), ("R", ())],
)  # fmt: skip
def test_hinf_gains_reject_wrong_lengths(field: str, value: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match=field):
        HInfGains(**{field: value})  # type: ignore[arg-type]


def test_hinf_gains_defaults_are_the_papers_and_normalise() -> None:
    g = HInfGains()
    assert g == PAPER_GAINS
    assert g.kbar == (1.0, 1.0) and g.lam == 8.0 and g.B == (30.0, 40.0)
    assert g.gamma_beta == (3.0, 2.5, 1.5) and g.gamma_a == (100.0, 180.0)
    assert g.R == (0.05, 0.08)
    # a scalar is broadcast and values become float tuples
    h = HInfGains(kbar=2, B=np.array([1, 2]), lam=3)  # type: ignore[arg-type]
    assert h.kbar == (2.0, 2.0) and h.B == (1.0, 2.0) and isinstance(h.lam, float)
    arrays = CUSTOM_GAINS.arrays()
    assert set(arrays) == {"kbar", "lam", "B", "gamma_beta", "gamma_a", "R"}
    np.testing.assert_array_equal(arrays["kbar"], [0.8, 1.3])
    assert arrays["lam"].shape == (1,)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"mu_min": (1.3, 0.6)}, "mu_min"),  # mu_min > mu_max
        ({"mu_min": (0.0, 0.6)}, "mu_min"),
        ({"mu_max": (1.2, math.nan)}, "mu_max"),
        ({"b_r_min": (0.0, 0.25)}, "b_r_min"),
        ({"b_r_min": (5.0, 0.25)}, "b_r_min"),  # b_r_min > b_r_max
        ({"b_l_max": (-1.0, 0.0)}, "b_l_max"),  # b_l must be < 0
        ({"b_l_min": (0.5, -1.0)}, "b_l_min"),
        ({"b_l_min": (-0.5, -1.0)}, "b_l_min"),  # b_l_min > b_l_max
        ({"mu_max": (1.2, 1.2, 1.2)}, "mu_max"),
        ({"b_l_max": (-1.0,)}, "b_l_max"),
    ],
)
def test_deadzone_bounds_validate(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DeadZoneBounds(**changes)  # type: ignore[arg-type]


def test_beta_a_interval_is_kbar_over_mu_bounds_minus_one() -> None:
    lo, hi = DEFAULT_BOUNDS.beta_a_interval((0.8, 1.3))
    np.testing.assert_allclose(lo, [0.8 / 1.2 - 1.0, 1.3 / 1.2 - 1.0])
    np.testing.assert_allclose(hi, [0.8 / 0.7 - 1.0, 1.3 / 0.7 - 1.0])
    # the ideal beta_a = kbar / mu - 1 of any mu within the bounds lies inside
    for mu in (0.7, 0.9, 1.2):
        ideal = np.array([0.8, 1.3]) / mu - 1.0
        assert np.all(lo <= ideal + 1e-15) and np.all(ideal <= hi + 1e-15)


def test_adaptive_law_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="adapt_input_gain"):
        AdaptiveLaw(bounds=DEFAULT_BOUNDS, adapt_input_gain=False)
    with pytest.raises(ValueError, match="beta0"):
        AdaptiveLaw(beta0=np.ones(2))
    for dt in (0.0, -1e-3, math.nan):
        with pytest.raises(ValueError, match="control_period"):
            AdaptiveLaw(control_period=dt)
    with pytest.raises(ValueError, match="num_arms"):
        AdaptiveLaw().reset(0)


# --- the registry ------------------------------------------------------------------------


ANALYTIC = {*VARIANTS, "hinf+dzi", "hinf+adzi"}


def test_registry_builds_the_documented_configurations() -> None:
    assert {n for n, e in CONTROLLERS.items() if not (e.learned or e.privileged)} == ANALYTIC
    assert {n for n, e in CONTROLLERS.items() if e.privileged} == {"oracle"}  # tests/test_oracle
    dzi = make_controller("hinf+dzi", control_period=2.5e-4)
    assert isinstance(dzi.base, AdaptiveLaw) and dzi.base.bounds == DEFAULT_BOUNDS  # type: ignore[attr-defined]
    assert dzi.control_period == 2.5e-4 and dzi.name == "hinf+dzi"
    for name, config in VARIANTS.items():
        c = make_controller(name, control_period=2.5e-4)
        assert isinstance(c, AdaptiveLaw) and isinstance(c, Controller)
        assert c.name == name and c.control_period == 2.5e-4 and c.gains == PAPER_GAINS
        assert c.use_v == config.get("use_v", True)
        assert c.adapt_input_gain == config.get("adapt_input_gain", True)
        assert c.bounds == config.get("bounds")
        assert c.fast_mode == config.get("fast_mode")
        assert CONTROLLERS[name].description
        info = c.describe()
        assert (
            info["name"] == name
            and info["control_period"] == 2.5e-4
            and info["beta0"] == list(BETA0)
        )


def test_make_controller_unknown_name_lists_valid_names() -> None:
    with pytest.raises(ValueError, match=r"valid: hinf, hinf-proj, case1, case1\+v"):
        make_controller("nope")


@pytest.mark.parametrize(
    ("spec", "match"),
    [("hinf:3", "takes no argument"), ("nope:x", "unknown controller"), ("hinf:", "no argument")],
)
def test_bad_specs_name_the_problem(spec: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_spec(spec)


def test_register_controller_adds_a_spec_with_an_argument() -> None:
    seen: list[tuple[float, str | None]] = []

    def factory(dt: float, argument: str | None) -> Controller:
        seen.append((dt, argument))
        return AdaptiveLaw(control_period=dt, name=f"scaled:{argument}")

    def check(argument: str) -> None:
        if not argument.isdigit():
            raise ValueError(f"not a number: {argument!r}")

    entry = ControllerEntry(factory, "test only", argument="N", check=check)
    register_controller("scaled-test", entry)
    try:
        assert make_controller("scaled-test:7", 1e-3).name == "scaled:7"
        assert seen == [(1e-3, "7")]
        with pytest.raises(ValueError, match="not a number"):
            make_controller("scaled-test:x")
        with pytest.raises(ValueError, match="already registered"):
            register_controller("scaled-test", entry)
        for bad in ("", "a:b", "a,b", " a"):
            with pytest.raises(ValueError, match="controller name"):
                register_controller(bad, entry)
    finally:
        del CONTROLLERS["scaled-test"]


def _python(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_analytic_controllers_need_no_torch_and_no_train_layer() -> None:
    """The paper's laws, built from the registry and run, import neither torch nor dzarm.train."""
    code = (
        "import sys\n"
        "from dzarm.controllers import CONTROLLERS, make_controller\n"
        "from dzarm.eval.harness import run_episode\n"
        "for name in [n for n, e in CONTROLLERS.items() if not e.learned]:\n"
        "    run_episode(name, 'paper', 0, seconds=0.01)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'stable_baselines3')\n"
        "       or m.startswith('dzarm.train')]\n"
        "assert not bad, bad\n"
        "print(sorted(CONTROLLERS))\n"
    )
    assert "residual" not in _python(code)


def test_a_missing_name_loads_the_plugin_that_registers_it() -> None:
    """``residual`` comes from dzarm.train through the dzarm.controllers entry point."""
    code = (
        "import sys\n"
        "from dzarm.controllers import CONTROLLERS, controller_names\n"
        "assert 'residual' not in CONTROLLERS and 'dzarm.train' not in sys.modules\n"
        "assert 'residual' in controller_names() and 'dzarm.train' in sys.modules\n"
        "assert CONTROLLERS['residual'].learned\n"
    )
    _python(code)


# --- the law of docs/model.md §3 -----------------------------------------------------------


@pytest.mark.parametrize("gains", [PAPER_GAINS, CUSTOM_GAINS], ids=["paper-gains", "custom-gains"])
@pytest.mark.parametrize("name", list(VARIANTS))
def test_law_matches_spec_equations(name: str, gains: HInfGains) -> None:
    rng = np.random.default_rng(11)
    dt = 7e-4
    config = VARIANTS[name]
    use_v = bool(config.get("use_v", True))
    adapt = bool(config.get("adapt_input_gain", True))
    for _ in range(20):
        ctrl = _variant(name, gains, dt)
        ctrl.reset(1)
        obs = _random_obs(rng)
        e_beta = rng.normal(0.0, 0.02, 3)
        beta_a = rng.uniform(-0.3, 0.3, 2)
        ctrl.e_beta[0] = e_beta
        ctrl.beta_a[0] = beta_a
        tau = ctrl.act(obs)
        want_tau, want_e_beta, want_beta_a = spec_law(
            obs,
            e_beta,
            beta_a,
            gains,
            dt,
            use_v=use_v,
            adapt=adapt,
            bounds=ctrl.bounds,
            fast_mode=ctrl.fast_mode,
        )
        assert tau.shape == (2,)
        np.testing.assert_allclose(tau, want_tau, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(ctrl.e_beta[0], want_e_beta, rtol=1e-11, atol=1e-15)
        np.testing.assert_allclose(ctrl.beta_a[0], want_beta_a, rtol=1e-11, atol=1e-15)
        if not adapt:
            np.testing.assert_array_equal(ctrl.beta_a[0], beta_a)  # case 1 never touches it
            assert set(ctrl.estimates()) == {"e_beta"}
        else:
            assert set(ctrl.estimates()) == {"e_beta", "beta_a"}


def test_case1_plus_v_is_minus_kbar_inverse_tau0_with_v() -> None:
    """case1+v equals hinf with beta_a = 0 in its torque; case1 differs from it by v."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        obs = _random_obs(rng)
        hinf, cv, c1 = (_variant(n, CUSTOM_GAINS) for n in ("hinf", "case1+v", "case1"))
        t_h, t_cv, t_c1 = hinf.act(obs), cv.act(obs), c1.act(obs)
        np.testing.assert_allclose(t_cv, t_h, rtol=1e-13, atol=1e-12)
        s = obs[2:4] - obs[6:8] + CUSTOM_GAINS.lam * (obs[0:2] - obs[4:6])
        v = -0.5 * s / np.array(CUSTOM_GAINS.R)
        np.testing.assert_allclose(
            t_cv - t_c1, v / np.array(CUSTOM_GAINS.kbar), rtol=1e-9, atol=1e-9
        )


def test_hinf_proj_clips_beta_a_to_the_a4_interval() -> None:
    """The A4 interval, and below it the fast-mode ceiling of beta_a2 at the measured theta2
    (docs/robust-adaptation.md; tests/test_robust_adaptation.py tests the ceiling itself)."""
    rng = np.random.default_rng(5)
    lo, hi = DEFAULT_BOUNDS.beta_a_interval(CUSTOM_GAINS.kbar)
    dt = 5e-4
    clipped_low = clipped_high = 0
    for _ in range(40):
        proj, exact = _variant("hinf-proj", CUSTOM_GAINS, dt), _variant("hinf", CUSTOM_GAINS, dt)
        proj.reset(1)
        exact.reset(1)
        obs = _near_reference_obs(rng, 1, rng.uniform(0.0, 10.0))[0]
        # start at the interval's ends so that one Euler step leaves it about half of the time
        beta_a = np.where(rng.random(2) < 0.5, lo, hi)
        for c in (proj, exact):
            c.beta_a[0] = beta_a
        t_proj, t_exact = proj.act(obs), exact.act(obs)
        np.testing.assert_array_equal(t_proj, t_exact)  # the torque uses the current estimate
        want = np.clip(exact.beta_a[0], lo, hi)
        want[1] = min(want[1], proj.beta_a_ceiling(obs[1]))
        np.testing.assert_array_equal(proj.beta_a[0], want)
        assert np.all(proj.beta_a[0] >= lo) and np.all(proj.beta_a[0] <= hi)
        clipped_low += int(np.sum(exact.beta_a[0] < lo))
        clipped_high += int(np.sum(exact.beta_a[0] > hi))
    assert clipped_low > 0 and clipped_high > 0  # both ends were exercised


# --- batching and the SB3 adapter --------------------------------------------------------


@pytest.mark.parametrize("name", list(VARIANTS))
def test_batch_equals_separate_single_arm_controllers(name: str) -> None:
    rng = np.random.default_rng(7)
    n, steps, dt = 5, 300, 5e-4
    batch = _variant(name, CUSTOM_GAINS, dt)
    batch.reset(n)
    singles = [_variant(name, CUSTOM_GAINS, dt) for _ in range(n)]
    for c in singles:
        c.reset(1)
    for k in range(steps):
        obs = _near_reference_obs(rng, n, k * dt)
        tau = batch.act(obs)
        assert tau.shape == (n, 2)
        for i, c in enumerate(singles):
            single_tau = c.act(obs[i])
            assert single_tau.shape == (2,)
            assert np.array_equal(tau[i], single_tau)
    for i, c in enumerate(singles):
        for key, value in batch.estimates().items():
            assert np.array_equal(value[i], c.estimates()[key][0])
    assert np.any(batch.e_beta != 0.0)  # the adaptation did move


@pytest.mark.parametrize("shape", [(9,), (3, 9), (2, 10, 1), (11,), ()])
def test_wrong_observation_shape_raises(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="shape"):
        make_controller("hinf").act(np.zeros(shape))


def test_batch_size_change_without_reset_raises() -> None:
    c = make_controller("hinf")
    c.act(np.zeros((3, 10)))
    assert c.num_arms == 3
    with pytest.raises(ValueError, match="reset"):
        c.act(np.zeros((2, 10)))


def test_reset_arms_and_episode_start_reset_only_the_masked_arms() -> None:
    rng = np.random.default_rng(9)
    n, dt = 4, 5e-4
    mask = np.array([True, False, True, False])
    for use_predict in (False, True):
        batch = make_controller("hinf", dt)
        singles = [make_controller("hinf", dt) for _ in range(n)]
        for c in singles:
            c.reset(1)
        batch.reset(n)
        for k in range(50):
            obs = _near_reference_obs(rng, n, k * dt)
            batch.act(obs)
            for i, c in enumerate(singles):
                c.act(obs[i])
        before = batch.estimates()
        obs = _near_reference_obs(rng, n, 50 * dt)
        if use_predict:
            tau, _ = batch.predict(obs, None, episode_start=mask)
        else:
            batch.reset_arms(mask)
            np.testing.assert_array_equal(batch.e_beta[mask], 0.0)
            np.testing.assert_array_equal(batch.beta_a[mask], 0.0)
            np.testing.assert_array_equal(batch.e_beta[~mask], before["e_beta"][~mask])
            tau = batch.act(obs)
        for i, c in enumerate(singles):
            if mask[i]:
                c.reset(1)
            assert np.array_equal(tau[i], c.act(obs[i]))
            assert np.array_equal(batch.e_beta[i], c.e_beta[0])
            assert np.array_equal(batch.beta_a[i], c.beta_a[0])
        # all arms starting: a full reset
        batch.predict(obs, None, episode_start=np.ones(n, dtype=bool))
        fresh = make_controller("hinf", dt)
        fresh.reset(n)
        fresh.act(obs)
        np.testing.assert_array_equal(batch.e_beta, fresh.e_beta)


def test_predict_is_an_sb3_policy_adapter() -> None:
    rng = np.random.default_rng(2)
    obs = _random_obs(rng)
    c, ref = make_controller("hinf"), make_controller("hinf")
    state = (np.arange(3.0),)
    action, out_state = c.predict(obs, state, np.array([True]), deterministic=True)
    assert out_state is state  # the adaptive state lives in the object; SB3's is passed through
    assert isinstance(action, np.ndarray) and action.shape == (2,)
    np.testing.assert_array_equal(action, ref.act(obs))
    # the positional SB3 call with the defaults, and a batch
    action2, none_state = c.predict(obs)
    assert none_state is None
    np.testing.assert_array_equal(action2, ref.act(obs))
    batch = _random_obs(rng, 3)
    actions, _ = c.predict(batch, None, np.ones(3, dtype=bool))
    assert actions.shape == (3, 2)
    signature = inspect.signature(c.predict)
    assert list(signature.parameters) == ["observation", "state", "episode_start", "deterministic"]


# --- what a controller can see -----------------------------------------------------------

FORBIDDEN = {"env", "truth", "scenario", "info", "beta", "deadzone", "disturbance", "mu"}


def test_controller_api_takes_no_env_or_truth() -> None:
    for fn in (
        make_controller,
        AdaptiveLaw.__init__,
        Controller.act,
        Controller.predict,
        AdaptiveLaw.reset,
        AdaptiveLaw.reset_arms,
    ):
        params = set(inspect.signature(fn).parameters)
        assert not params & FORBIDDEN, (fn.__qualname__, params & FORBIDDEN)
    assert list(inspect.signature(make_controller).parameters) == ["name", "control_period", "dt"]
    assert list(inspect.signature(Controller.act).parameters) == ["self", "obs"]
    assert list(inspect.signature(Controller.set_references).parameters) == ["self", "rows"]
    for name in ANALYTIC:
        factory = CONTROLLERS[name].factory
        assert list(inspect.signature(factory).parameters) == [
            "period",
            "_",
        ]  # control period, argument


def test_observation_carries_nothing_about_the_truth() -> None:
    paper, payload = DeadZoneArmEnv("paper"), DeadZoneArmEnv("payload")
    obs_paper, _ = paper.reset(seed=0)
    obs_payload, _ = payload.reset(seed=0)
    assert not np.allclose(paper.truth.beta, payload.truth.beta)  # the plants differ ...
    np.testing.assert_array_equal(obs_paper, obs_payload)  # ... what a controller sees does not
    for name in sorted(ANALYTIC):
        np.testing.assert_array_equal(
            make_controller(name).act(obs_paper), make_controller(name).act(obs_payload)
        )


def test_harness_hands_the_policy_only_the_observation() -> None:
    calls: list[tuple[tuple[object, ...], dict[str, object]]] = []

    class Spy:
        def __init__(self) -> None:
            self.inner = make_controller("hinf")

        def predict(self, *args: object, **kwargs: object):  # type: ignore[no-untyped-def]
            obs, state, start, deterministic = args
            calls.append(((obs, state, np.array(start), deterministic), kwargs))  # copy the flag
            return self.inner.predict(*args, **kwargs)  # type: ignore[arg-type]

    run_episode(Spy(), "payload", 0, seconds=0.01)
    assert len(calls) == 20
    for k, (args, kwargs) in enumerate(calls):
        assert not kwargs
        obs, state, start, deterministic = args
        assert isinstance(obs, np.ndarray) and obs.shape == (1, 10)  # a batch of one arm
        assert state is None and deterministic is True
        assert isinstance(start, np.ndarray) and start.tolist() == [k == 0]


@pytest.mark.parametrize("name", sorted(ANALYTIC))
def test_every_controller_uses_the_nominal_beta0_not_the_truth(name: str) -> None:
    np.testing.assert_allclose(BETA0, [0.274651, 0.027731, 0.033328], atol=1e-6)
    c = make_controller(name)
    np.testing.assert_array_equal(c.beta0, NOMINAL_ARM.beta)
    result = run_episode(c, "payload", 0, seconds=0.25)
    assert not result.metrics.diverged
    np.testing.assert_array_equal(c.beta0, NOMINAL_ARM.beta)
    assert not np.allclose(c.beta0, result.truth.beta, rtol=0.05)


# --- Lyapunov (docs/model.md §3) -----------------------------------------------------------

LYAPUNOV_SCENARIO = dataclasses.replace(
    SCENARIOS["paper"],
    name="lyapunov",
    deadzone=NO_DEADZONE,
    payload=Range.fixed(0.5),
    initial=InitialState(theta_offset=Range(-0.01, 0.01), dtheta_offset=Range(-0.05, 0.05)),
)


def _lyapunov_run(dt: float, seconds: float = 2.0, controller: AdaptiveLaw | None = None):
    """Run hinf without dead-zone and disturbance, with beta != beta0; return (t, V, Vdot).

    V_k is eq. 41 at state k with the controller's estimates k (read before act k), using the
    TRUE beta; Vdot_k = -lam |e_k|^2 - s_k^T (B + R^-1 / 2) s_k is the continuous-time value.
    The run stops early if the env flags divergence (only for a deliberately broken law).
    """
    env = DeadZoneArmEnv(LYAPUNOV_SCENARIO, control_period=dt)
    obs, _ = env.reset(seed=0)
    ctrl = controller or make_controller("hinf", dt)
    assert isinstance(ctrl, AdaptiveLaw)
    ctrl.reset(1)
    truth = env.truth
    assert truth.deadzone == NO_DEADZONE and not truth.disturbance.active
    n = round(seconds / dt)
    t, x = np.zeros(n + 1), np.zeros((n + 1, 4))
    e_beta, beta_a = np.zeros((n + 1, 3)), np.zeros((n + 1, 2))
    last = n
    for k in range(n + 1):
        t[k], x[k] = env.time, env.state
        e_beta[k], beta_a[k] = ctrl.e_beta[0], ctrl.beta_a[0]
        if k == n:
            break
        obs, _, terminated, _, _ = env.step(ctrl.act(obs))
        if terminated:
            last = k
            break
    t, x, e_beta, beta_a = t[: last + 1], x[: last + 1], e_beta[: last + 1], beta_a[: last + 1]

    g = PAPER_GAINS
    qd, dqd, _ = LYAPUNOV_SCENARIO.reference(t)
    e = x[:, :2] - qd
    s = x[:, 2:] - dqd + g.lam * e
    m = inertia(x[:, :2], truth.beta)
    e_tilde = (truth.beta - ctrl.beta0) - e_beta
    v = (
        0.5 * np.sum(e**2, axis=1)
        + 0.5 * np.einsum("ki,kij,kj->k", s, m, s)
        + 0.5 * np.sum(e_tilde**2 / np.array(g.gamma_beta), axis=1)
        + 0.5 * np.sum(beta_a**2 / np.array(g.gamma_a), axis=1)
    )
    vdot = -g.lam * np.sum(e**2, axis=1) - np.sum(s * (np.array(g.B) + 0.5 / np.array(g.R)) * s, 1)
    return t, v, vdot


@pytest.fixture(scope="module")
def lyapunov_1e4():
    return _lyapunov_run(1e-4)


def test_lyapunov_setup_has_parameter_mismatch() -> None:
    env = DeadZoneArmEnv(LYAPUNOV_SCENARIO)
    env.reset(seed=0)
    assert np.abs(env.truth.beta - BETA0).max() > 0.01  # beta != beta0 (0.5 kg payload)
    assert env.truth.deadzone.mu_r == PAPER_GAINS.kbar  # K = Kbar


def test_lyapunov_decreases_at_every_step_at_10khz(lyapunov_1e4) -> None:
    """Measured: max relative step change -1.5e-9 (V drops at every one of 20000 steps)."""
    t, v, _ = lyapunov_1e4
    assert len(t) == 20001 and t[-1] == pytest.approx(2.0)
    rel = np.diff(v) / v[:-1]
    assert rel.max() <= 1e-9
    assert v[-1] < 0.5 * v[0]  # measured V(2 s) / V(0) = 0.30


def test_lyapunov_at_2khz_decreases_up_to_discretisation_error() -> None:
    """Measured at 2 kHz: 20 of 4000 steps rise, by at most 5.1e-8 relative; at 4 kHz the
    largest rise is 2.6e-9 (about 20x smaller): the ZOH / forward-Euler loop converges to the
    continuous-time decrease."""
    _, v, _ = _lyapunov_run(5e-4)
    rel = np.diff(v) / v[:-1]
    assert len(v) == 4001
    assert rel.max() <= 1e-7
    assert v[-1] < 0.5 * v[0]  # measured 0.31, i.e. a 69 % decrease over 2 s
    _, v_half, _ = _lyapunov_run(2.5e-4)
    rel_half = np.diff(v_half) / v_half[:-1]
    assert rel_half.max() < rel.max() / 5.0


def test_lyapunov_discrete_derivative_matches_analytic_vdot(lyapunov_1e4) -> None:
    """(V_{k+1} - V_k) / dt against the analytic Vdot at the step's midpoint, at 10 kHz.

    |Vdot| spans five decades over the run (0.25 at the start, ~1e-8 at the reversals), so
    the error of step k is scaled by |Vdot_k| + median |Vdot|. Measured: max 0.058 (at the
    first, fastest step), L2 relative error 0.029, relative error of V(2 s) - V(0) 0.008.
    """
    t, v, vdot = lyapunov_1e4
    dt = t[1] - t[0]
    numeric = np.diff(v) / dt
    midpoint = 0.5 * (vdot[1:] + vdot[:-1])
    assert np.all(vdot <= 0.0)
    err = np.abs(numeric - midpoint)
    scale = np.abs(midpoint) + np.median(np.abs(midpoint))
    assert np.max(err / scale) < 0.1
    assert np.linalg.norm(err) / np.linalg.norm(midpoint) < 0.05
    assert (v[-1] - v[0]) == pytest.approx(np.sum(midpoint) * dt, rel=0.02)


class _FlippedEq31(AdaptiveLaw):
    """A deliberately wrong law: the beta_a update of eq. 31 with its sign flipped."""

    def compute_torque(self, obs: np.ndarray) -> np.ndarray:
        old = self.beta_a.copy()
        tau = super().compute_torque(obs)
        self.beta_a[:] = 2.0 * old - self.beta_a
        return tau


def test_lyapunov_check_fails_for_a_wrong_adaptation_sign() -> None:
    """The check has teeth: with eq. 31's sign flipped V rises (measured: by up to 76x in
    one step, at 581 of 784 steps before the env flags divergence)."""
    _, v, _ = _lyapunov_run(5e-4, controller=_FlippedEq31(control_period=5e-4, name="flipped"))
    rel = np.diff(v) / v[:-1]
    assert rel.max() > 1e-3
    assert v[-1] > v[0]


# --- docs/model.md §4: facts of the digital implementation -----------------------------------


@pytest.fixture(scope="module")
def paper_2khz():
    return {name: run_episode(name, "paper", 0) for name in ("hinf", "case1")}


def test_hinf_diverges_at_1khz_on_paper_and_is_flagged() -> None:
    r = run_episode("hinf", "paper", 0, control_period=1e-3)
    assert r.metrics.diverged and r.metrics.diverged_at is not None
    assert 0.3 < r.metrics.diverged_at < 1.5  # measured 0.709 s
    assert len(r.t) < 10_000


def test_hinf_and_case1_run_the_whole_10s_at_2khz_on_paper(paper_2khz) -> None:
    for r in paper_2khz.values():
        assert r.control_period == 5e-4
        assert not r.metrics.diverged and r.metrics.diverged_at is None
        assert len(r.t) == 20_000


def test_case1_does_not_diverge_at_1khz_with_the_paper_deadzone(paper_2khz) -> None:
    """Measured discrepancy with docs/model.md §4, which says case 1 diverges at 1 kHz too.

    With the paper's dead-zone it does not, here: RMS e = (1.48, 0.26) mrad, as at 2 kHz.
    Link 2's torque is inside the dead band when theta2 ~ 0, where M^-1 is largest, which
    hides the unstable fast mode. Without the dead-zone it diverges (next test).
    """
    r = run_episode("case1", "paper", 0, control_period=1e-3)
    assert not r.metrics.diverged
    at_2khz = np.array(paper_2khz["case1"].metrics.rms_error)
    np.testing.assert_allclose(r.metrics.rms_error, at_2khz, rtol=0.05)


_NO_DZ_PAPER = dataclasses.replace(
    SCENARIOS["paper"], name="paper-no-deadzone", deadzone=NO_DEADZONE
)


@pytest.mark.parametrize("name", ["case1", "hinf", "case1+v"])
def test_without_deadzone_every_law_diverges_at_1khz_and_runs_at_2khz(name: str) -> None:
    """Measured divergence times at 1 kHz: hinf 0.020 s, case1+v 2.25 s, case1 3.33 s."""
    slow = run_episode(name, _NO_DZ_PAPER, 0, control_period=1e-3)
    assert slow.metrics.diverged and slow.metrics.diverged_at is not None
    assert slow.metrics.diverged_at < 10.0
    fast = run_episode(name, _NO_DZ_PAPER, 0)
    assert not fast.metrics.diverged and len(fast.t) == 20_000
    assert max(fast.metrics.rms_error) < 1e-4  # no dead-zone: micro-radian tracking


def test_hinf_beats_case1_on_paper_at_2khz(paper_2khz) -> None:
    """Measured: 0.483 vs 1.484 mrad on link 1 (3.07x), 0.146 vs 0.258 mrad on link 2 (1.78x)."""
    hinf = np.array(paper_2khz["hinf"].metrics.rms_error)
    case1 = np.array(paper_2khz["case1"].metrics.rms_error)
    assert case1[0] / hinf[0] > 2.5
    assert case1[1] / hinf[1] > 1.3
    # case 1's residual error is of the order of a milliradian, set by the dead-zone
    assert not paper_2khz["case1"].metrics.diverged
    assert 0.5e-3 < case1[0] < 5e-3


@pytest.mark.parametrize("limit", [1000.0, 1e6])
def test_paper_exact_hinf_diverges_on_paper_rest_without_a_torque_limit(limit: float) -> None:
    """Measured: diverges at t = 1.18 s with a 1000 N m limit and after 2 steps with 1e6."""
    scenario = dataclasses.replace(SCENARIOS["paper-rest"], torque_limit=(limit, limit))
    r = run_episode("hinf", scenario, 0)
    assert r.metrics.diverged and r.metrics.diverged_at is not None
    assert r.metrics.diverged_at < 5.0


def test_paper_exact_hinf_runs_on_paper_rest_with_its_50nm_limit() -> None:
    assert SCENARIOS["paper-rest"].torque_limit == (50.0, 50.0)
    r = run_episode("hinf", "paper-rest", 0)
    assert not r.metrics.diverged and len(r.t) == 20_000
    assert max(r.metrics.max_torque) <= 50.0
    assert np.all(np.isfinite(r.metrics.rms_error))


@pytest.mark.slow
def test_long_episode_hinf_drifts_and_diverges_while_hinf_proj_stays_stable() -> None:
    """Measured on 'long' (60 s): hinf diverges at t = 31.9 s; hinf-proj runs and beats case 1
    (0.749 vs 1.498 mrad on link 1, 0.135 vs 0.251 mrad on link 2). One batch of the three
    (the harness steps them together: 2.5x faster than three episodes)."""
    assert SCENARIOS["long"].episode_seconds == 60.0
    exact, proj, case1 = run_batch(["hinf", "hinf-proj", "case1"], "long", [0])
    assert exact.metrics.diverged and exact.metrics.diverged_at is not None
    assert 10.0 < exact.metrics.diverged_at < 60.0
    lo, hi = DEFAULT_BOUNDS.beta_a_interval(PAPER_GAINS.kbar)
    assert np.any(exact.estimates["beta_a"] > hi)  # the unprojected estimate drifts out

    assert not proj.metrics.diverged and len(proj.t) == 120_000
    beta_a = proj.estimates["beta_a"]
    assert np.all(beta_a >= lo) and np.all(beta_a <= hi)

    assert not case1.metrics.diverged
    assert all(p < c for p, c in zip(proj.metrics.rms_error, case1.metrics.rms_error, strict=True))


# --- issue "Nothing lost, nothing run blindly": non-finite and malformed inputs ------------


@pytest.mark.parametrize("name", sorted(ANALYTIC))
@pytest.mark.parametrize("method", ["act", "predict"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_observation_raises_naming_the_entries(
    name: str, method: str, bad: float
) -> None:
    rng = np.random.default_rng(3)
    c = make_controller(name)
    c.reset(3)
    c.act(_near_reference_obs(rng, 3, 0.0))
    before = c.estimates()
    obs = _near_reference_obs(rng, 3, 5e-4)
    obs[1, 3] = bad  # arm 1, dtheta2
    with pytest.raises(ValueError, match=r"observation must be finite.*arm 1 dtheta2") as excinfo:
        if method == "act":
            c.act(obs)
        else:
            c.predict(obs, None, np.zeros(3, bool))
    assert "\n" not in str(excinfo.value)
    after = c.estimates()  # no adaptive state moved, no NaN crept in
    for key, value in before.items():
        np.testing.assert_array_equal(after[key], value)
    single = make_controller(name)
    one = _near_reference_obs(rng, 1, 0.0)[0]
    one[8] = bad
    with pytest.raises(ValueError, match=r"non-finite ddtheta_d1"):
        single.act(one)
    one[8] = 0.0
    assert np.all(np.isfinite(single.act(one)))  # still usable


@pytest.mark.parametrize(
    "obs",
    [
        np.array(["0.0"] * 10),
        np.zeros(10, dtype=complex),
        np.zeros(10, dtype=bool),
        np.array([None] * 10),
        [[0.0] * 10, [0.0] * 9],
        np.zeros((0, 10)),
    ],
)
def test_malformed_observation_raises_value_error(obs: object) -> None:
    with pytest.raises(ValueError, match="observation"):
        make_controller("hinf").act(obs)
    with pytest.raises(ValueError, match="observation"):
        make_controller("hinf").predict(obs)


@pytest.mark.parametrize("obs", [np.float64(1.0), np.zeros((2, 3, 10))])
def test_predict_checks_the_observation_shape_first(obs: np.ndarray) -> None:
    with pytest.raises(ValueError, match="shape"):
        make_controller("hinf").predict(obs, None, np.ones(2, bool))


@pytest.mark.parametrize("start", [np.ones(2, bool), np.ones((3, 1), bool), [2, 0, 0], ["yes"] * 3])
def test_predict_checks_episode_start(start: object) -> None:
    c = make_controller("hinf")
    c.reset(3)
    obs = _near_reference_obs(np.random.default_rng(0), 3, 0.0)
    c.act(obs)
    before = c.estimates()
    with pytest.raises(ValueError, match="episode_start"):
        c.predict(obs, None, start)
    for key, value in c.estimates().items():
        np.testing.assert_array_equal(value, before[key])
    c.predict(obs, None, np.array([0.0, 1.0, 0.0]))  # SB3-style float flags are fine
    fresh = make_controller("hinf")
    fresh.act(obs[1])
    np.testing.assert_array_equal(c.e_beta[1], fresh.e_beta[0])  # arm 1 restarted


def test_integer_observations_are_accepted_as_floats() -> None:
    a, b = make_controller("hinf"), make_controller("hinf")
    np.testing.assert_array_equal(a.act(np.arange(10)), b.act(np.arange(10.0)))


def test_nan_check_is_one_pass_per_call(monkeypatch: pytest.MonkeyPatch) -> None:
    """The check is a single finiteness pass per batch call, before the law runs."""
    import dzarm.controllers.base as base
    from dzarm.envs.validation import all_finite

    calls: list[tuple[int, ...]] = []

    def counting(x: np.ndarray) -> bool:
        calls.append(x.shape)
        return all_finite(x)

    monkeypatch.setattr(base, "all_finite", counting)
    c = make_controller("hinf+dzi")
    obs = _near_reference_obs(np.random.default_rng(0), 16, 0.0)
    c.act(obs)
    c.predict(obs, None, np.zeros(16, bool))
    assert calls == [(16, 10), (16, 10)]  # one per call, even through hinf+dzi's base
    for bad in (np.nan, np.inf, -np.inf):
        x = obs.copy()
        x[7, 3] = bad
        assert not all_finite(x) and all_finite(obs)


def test_the_law_reads_the_steps_trig_only_for_the_theta2_it_was_computed_for() -> None:
    """law_kernel takes cos/sin(theta2) from a trig cache row keyed by that theta2, else computes.

    The cache is the batch's (the step's theta2 after it); a noise-free arm measures that theta2.
    """
    from dzarm.controllers.hinf import AdaptiveLaw, law_kernel
    from dzarm.envs.dynamics import NO_TRIG

    obs = np.random.default_rng(3).uniform(-1.0, 1.0, (4, 10))
    obs[3, 1] = 0.0  # theta2 = 0 is never looked up (+0 and -0 compare equal)

    def torques(trig: np.ndarray) -> np.ndarray:
        law = AdaptiveLaw(control_period=5e-4)
        law.reset(4)
        law_kernel(obs, trig, law._p, law.e_beta, law.beta_a, law.control_period, law._tau)
        return np.concatenate([law._tau, law.e_beta, law.beta_a], axis=1)

    computed = torques(NO_TRIG)
    exact = np.stack([obs[:, 1], np.cos(obs[:, 1]), np.sin(obs[:, 1])], axis=1)
    assert np.array_equal(torques(exact), computed)
    wrong = exact.copy()
    wrong[:, 1:] += 0.1  # a hit uses the cached values: wrong ones show it
    moved = torques(wrong)
    assert not np.array_equal(moved[:3], computed[:3])
    assert np.array_equal(moved[3], computed[3])  # theta2 = 0 missed
    wrong[:, 0] += 1e-12  # another theta2's entry: every arm misses
    assert np.array_equal(torques(wrong), computed)


def test_dt_is_a_deprecated_name_of_control_period() -> None:
    with pytest.warns(DeprecationWarning, match="control_period"):
        law = AdaptiveLaw(dt=1e-3)
    assert law.control_period == 1e-3
    with pytest.warns(DeprecationWarning, match="Controller.control_period"):
        assert law.dt == 1e-3
    with pytest.warns(DeprecationWarning, match="make_controller"):
        assert make_controller("hinf+adzi", dt=2e-3).control_period == 2e-3
