"""The evaluation harness (eval.harness), the docs/model.md §6 metrics and the JSON sink."""

from __future__ import annotations

import dataclasses
import json
import math
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from dzarm.controllers import make_controller
from dzarm.envs import SCENARIOS, Reference
from dzarm.envs.dynamics import dead_zone, tip_position
from dzarm.eval.harness import (
    EpisodeResult,
    Evaluation,
    evaluate,
    run_batch,
    run_episode,
    total_steps,
)
from dzarm.eval.metrics import STEADY_STATE_START, summarize
from dzarm.eval.report import EPISODE_KEYS, SCHEMA_VERSION, format_table, to_json_dict, write_json

SHORT_RANDOMIZED = dataclasses.replace(
    SCENARIOS["randomized"], name="randomized-3s", episode_seconds=3.0
)
"""The training distribution cut to 3 s, so that seeds differ and summaries stay cheap."""

METRICS = ("rms_error", "max_error", "rms_tip_error", "rms_torque", "max_torque")


@pytest.fixture(scope="module")
def paper_hinf() -> EpisodeResult:
    return run_episode("hinf", "paper", 0)


@pytest.fixture(scope="module")
def diverging() -> EpisodeResult:
    return run_episode("hinf", "paper", 0, control_period=1e-3)


@pytest.fixture(scope="module")
def short_eval() -> Evaluation:
    return evaluate(["hinf", "case1"], [SHORT_RANDOMIZED], [0, 1, 2])


# --- one episode -------------------------------------------------------------------------


def test_episode_arrays_have_consistent_length_and_time(paper_hinf: EpisodeResult) -> None:
    r = paper_hinf
    n = 20_000
    assert r.controller == "hinf" and r.scenario.name == "paper" and r.seed == 0
    assert r.control_period == 5e-4
    assert r.t.shape == (n,)
    for name in ("theta", "dtheta", "theta_d", "torque", "applied_torque", "tip", "reference_tip"):
        assert getattr(r, name).shape == (n, 2), name
    assert r.reward.shape == (n,)
    assert set(r.estimates) == {"e_beta", "beta_a"}
    assert r.estimates["e_beta"].shape == (n, 3) and r.estimates["beta_a"].shape == (n, 2)
    np.testing.assert_allclose(r.t, np.arange(n) * r.control_period, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.theta_d, Reference()(r.t)[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r.error, r.theta - r.theta_d)
    # the stored tips and applied torques follow from the stored state and commands
    np.testing.assert_allclose(r.tip, tip_position(r.theta, r.truth.arm.lengths), atol=1e-14)
    np.testing.assert_allclose(r.reference_tip, tip_position(r.theta_d, (0.2, 0.2)), atol=1e-14)
    np.testing.assert_allclose(r.applied_torque, dead_zone(r.torque, r.truth.deadzone), atol=1e-12)
    assert r.controller_info["name"] == "hinf" and r.controller_info["control_period"] == 5e-4
    # the episode starts on the reference (docs/model.md §4, scenario 'paper')
    np.testing.assert_array_equal(r.theta[0], r.theta_d[0])


def test_metrics_match_a_recomputation_from_the_arrays(paper_hinf: EpisodeResult) -> None:
    r, m = paper_hinf, paper_hinf.metrics
    steady = np.arange(len(r.t)) * r.control_period >= STEADY_STATE_START  # t_k = k dt, exactly
    assert steady.sum() == 16_000  # samples 4000 ... 19999, including t = 2 s
    e = r.error[steady]
    np.testing.assert_allclose(m.rms_error, np.sqrt(np.mean(e**2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(m.max_error, np.abs(e).max(axis=0), rtol=1e-12)
    tip_err = (r.tip - r.reference_tip)[steady]
    assert m.rms_tip_error == pytest.approx(np.sqrt(np.mean(np.sum(tip_err**2, axis=1))), rel=1e-12)
    np.testing.assert_allclose(m.rms_torque, np.sqrt(np.mean(r.torque**2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(m.max_torque, np.abs(r.torque).max(axis=0), rtol=1e-12)
    assert m.diverged is False and m.diverged_at is None
    d = m.to_dict()
    assert set(d) == {*METRICS, "diverged", "diverged_at", "lost_tracking"}
    assert d["lost_tracking"] is False  # 0.48 mrad is far inside LOST_TRACKING_RMS
    assert d["rms_error"] == list(m.rms_error)


def test_diverging_run_is_flagged_and_truncated_without_raising(diverging: EpisodeResult) -> None:
    r = diverging
    m = r.metrics
    assert r.control_period == 1e-3
    assert m.diverged is True and m.diverged_at is not None
    n = len(r.t)
    assert 0 < n < 10_000
    # the step that left the bounds
    assert m.diverged_at == pytest.approx(r.t[-1] + r.control_period)
    for name in ("theta", "dtheta", "theta_d", "torque", "applied_torque", "tip", "reward"):
        assert len(getattr(r, name)) == n, name
    for value in r.estimates.values():
        assert len(value) == n
    # diverged before the steady-state window: the errors are undefined (NaN, null in JSON)
    assert m.diverged_at < STEADY_STATE_START
    assert all(math.isnan(v) for v in (*m.rms_error, *m.max_error, m.rms_tip_error))
    assert all(math.isfinite(v) for v in m.rms_torque)
    assert m.to_dict()["rms_error"] == [None, None]


def test_controller_object_with_mismatched_control_period_raises() -> None:
    with pytest.raises(ValueError, match="control_period"):
        run_episode(make_controller("hinf", control_period=1e-3), "paper", 0)
    with pytest.raises(ValueError, match="control_period"):
        run_episode(make_controller("hinf"), "paper", 0, control_period=2.5e-4)


def test_object_without_predict_raises_type_error() -> None:
    class NoPredict:
        pass

    with pytest.raises(TypeError, match="predict"):
        run_episode(NoPredict(), "paper", 0, seconds=0.01)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="valid:"):
        run_episode("nope", "paper", 0, seconds=0.01)


def test_any_sb3_style_policy_runs() -> None:
    class ZeroPolicy:
        def __init__(self) -> None:
            self.starts: list[bool] = []

        def predict(self, observation, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
            self.starts.append(bool(episode_start[0]))
            return np.zeros(2, dtype=np.float32), state

    policy = ZeroPolicy()
    r = run_episode(policy, "paper", 0, seconds=0.5)  # type: ignore[arg-type]
    assert r.controller == "ZeroPolicy"
    assert len(r.t) == 1000 and not r.metrics.diverged
    assert policy.starts == [True] + [False] * 999
    np.testing.assert_array_equal(r.torque, 0.0)
    assert r.estimates == {} and r.controller_info == {}
    assert r.metrics.max_torque == (0.0, 0.0)


def test_controller_object_runs_like_its_registered_name() -> None:
    by_name = run_episode("case1", "paper", 0, seconds=0.5)
    by_object = run_episode(make_controller("case1"), "paper", 0, seconds=0.5)
    assert by_object.controller == "case1"
    np.testing.assert_array_equal(by_name.theta, by_object.theta)
    np.testing.assert_array_equal(by_name.torque, by_object.torque)


def test_evaluation_is_deterministic() -> None:
    a = run_episode("hinf", "sensor-noise", 3, seconds=2.5)
    b = run_episode("hinf", "sensor-noise", 3, seconds=2.5)
    for name in ("t", "theta", "dtheta", "theta_d", "torque", "applied_torque", "reward"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for key in a.estimates:
        assert np.array_equal(a.estimates[key], b.estimates[key])
    assert a.metrics == b.metrics
    assert np.isfinite(a.metrics.rms_error).all()
    other = run_episode("hinf", "sensor-noise", 4, seconds=0.1)
    assert not np.array_equal(a.torque[:200], other.torque)  # a different noise draw


# --- evaluate() and summaries ------------------------------------------------------------


def test_evaluate_runs_every_job_and_records_its_config(short_eval: Evaluation) -> None:
    ev = short_eval
    assert ev.config == {
        "controllers": ["hinf", "case1"],
        "scenarios": ["randomized-3s"],
        "seeds": [0, 1, 2],
        "control_period": 5e-4,  # the period actually used, not None for "the default"
    }
    assert [(e.controller, e.seed) for e in ev.episodes] == [
        ("hinf", 0),
        ("hinf", 1),
        ("hinf", 2),
        ("case1", 0),
        ("case1", 1),
        ("case1", 2),
    ]
    assert ev.controllers == ["hinf", "case1"] and ev.scenarios == ["randomized-3s"]
    assert all(len(e.t) == 6000 and not e.metrics.diverged for e in ev.episodes)
    assert len(ev.select("hinf")) == 3 and ev.select(scenario="paper") == []
    # seeds draw different plants on the randomized scenario
    assert len({e.truth for e in ev.select("hinf")}) == 3


def test_evaluate_progress_counts_every_simulated_step() -> None:
    seen: list[int] = []
    short = dataclasses.replace(SCENARIOS["paper"], name="paper-short", episode_seconds=0.6)
    rest = dataclasses.replace(SCENARIOS["paper"], name="paper-short2", episode_seconds=0.3)
    ev = evaluate(["hinf", "case1"], [short, rest], [0, 1], progress=seen.append)
    assert len(ev.episodes) == 8
    assert sum(seen) == total_steps([short, rest]) == 1200 + 600
    assert len(seen) > 2  # updated during a batch, not once per scenario


def test_summary_is_mean_and_std_over_seeds(short_eval: Evaluation) -> None:
    rows = short_eval.summary()
    assert [(r["controller"], r["scenario"]) for r in rows] == [
        ("hinf", "randomized-3s"),
        ("case1", "randomized-3s"),
    ]
    for row in rows:
        eps = short_eval.select(row["controller"], row["scenario"])
        assert row["seeds"] == [0, 1, 2] and row["n"] == 3 and row["n_diverged"] == 0
        for name in METRICS:
            values = np.array([getattr(e.metrics, name) for e in eps])
            np.testing.assert_allclose(row[f"{name}_mean"], values.mean(axis=0), rtol=1e-12)
            np.testing.assert_allclose(row[f"{name}_std"], values.std(axis=0), rtol=1e-9)
        assert np.all(np.array(row["rms_error_std"]) > 0.0)  # seeds really differ


def test_summary_excludes_diverged_episodes_and_counts_them(short_eval: Evaluation) -> None:
    bad = run_episode("hinf", SHORT_RANDOMIZED, 5, control_period=1e-3)
    assert bad.metrics.diverged and bad.scenario.name == "randomized-3s"
    ok = short_eval.select("hinf")
    (row,) = Evaluation(episodes=[*ok, bad], config={}).summary()
    assert row["n"] == 4 and row["n_diverged"] == 1 and row["seeds"] == [0, 1, 2, 5]
    for name in METRICS:
        values = np.array([getattr(e.metrics, name) for e in ok])
        np.testing.assert_allclose(row[f"{name}_mean"], values.mean(axis=0), rtol=1e-12)
    # the diverged episode's (finite, huge) torques would have changed the mean
    with_bad = np.array([e.metrics.rms_torque for e in [*ok, bad]]).mean(axis=0)
    assert not np.allclose(row["rms_torque_mean"], with_bad)
    # a group where every episode diverged has undefined means
    only_bad = summarize([bad.metrics])
    assert only_bad["n"] == 1 and only_bad["n_diverged"] == 1
    assert all(math.isnan(v) for v in only_bad["rms_torque_mean"])
    assert math.isnan(only_bad["rms_tip_error_mean"])


# --- results.json ------------------------------------------------------------------------


def _check_no_nan(value: object) -> None:
    if isinstance(value, dict):
        for v in value.values():
            _check_no_nan(v)
    elif isinstance(value, list):
        for v in value:
            _check_no_nan(v)
    elif isinstance(value, float):
        assert math.isfinite(value)


def test_json_schema_and_round_trip(
    short_eval: Evaluation, diverging: EpisodeResult, tmp_path
) -> None:
    ev = Evaluation(episodes=[*short_eval.episodes, diverging], config=short_eval.config)
    doc = to_json_dict(ev)
    assert set(doc) == {"version", "created", "config", "software", "episodes", "summary", "score"}
    assert doc["score"] is None  # tests/test_score.py: the score's document
    assert doc["software"]["deadzone-arm"] and doc["software"]["numpy"] == np.__version__
    assert doc["version"] == SCHEMA_VERSION == 3
    assert datetime.fromisoformat(doc["created"]).tzinfo is not None
    assert doc["config"] == short_eval.config

    assert len(doc["episodes"]) == 7
    for ep, result in zip(doc["episodes"], ev.episodes, strict=True):
        assert tuple(ep) == EPISODE_KEYS
        assert set(ep) == {
            "controller",
            "scenario",
            "seed",
            "diverged",
            "diverged_at",
            "lost_tracking",
            "rms_error",
            "max_error",
            "rms_tip_error",
            "rms_torque",
            "max_torque",
        }
        assert (ep["controller"], ep["scenario"], ep["seed"]) == (
            result.controller,
            result.scenario.name,
            result.seed,
        )
        for name in ("rms_error", "max_error", "rms_torque", "max_torque"):
            assert isinstance(ep[name], list) and len(ep[name]) == 2
    ok, bad = doc["episodes"][0], doc["episodes"][-1]
    assert ok["diverged"] is False and ok["diverged_at"] is None
    assert ok["rms_error"] == list(short_eval.episodes[0].metrics.rms_error)
    assert bad["diverged"] is True and bad["diverged_at"] == pytest.approx(
        diverging.metrics.diverged_at
    )
    assert bad["rms_error"] == [None, None] and bad["rms_tip_error"] is None

    summary_keys = {
        "controller",
        "scenario",
        "n",
        "n_averaged",
        "n_diverged",
        "n_lost_tracking",
        "seeds",
    }
    summary_keys |= {f"{m}_{stat}" for m in METRICS for stat in ("mean", "std")}
    assert [(r["controller"], r["scenario"]) for r in doc["summary"]] == [
        ("hinf", "randomized-3s"),
        ("case1", "randomized-3s"),
        ("hinf", "paper"),
    ]
    for row in doc["summary"]:
        assert set(row) == summary_keys
    paper_row = doc["summary"][-1]
    assert paper_row["n"] == 1 and paper_row["n_diverged"] == 1 and paper_row["seeds"] == [0]
    assert paper_row["rms_error_mean"] == [None, None] and paper_row["rms_tip_error_mean"] is None

    _check_no_nan(doc)
    text = json.dumps(doc, allow_nan=False)
    assert "NaN" not in text and "Infinity" not in text
    path = write_json(ev, tmp_path / "sub" / "results.json")
    assert path == tmp_path / "sub" / "results.json"
    loaded = json.loads(path.read_text())
    loaded.pop("created")
    doc.pop("created")
    assert loaded == json.loads(json.dumps(doc))


def test_table_lists_every_row_and_marks_undefined(short_eval: Evaluation, diverging) -> None:
    ev = Evaluation(episodes=[*short_eval.episodes, diverging], config={})
    text = format_table(ev)
    lines = text.splitlines()
    assert "RMS e1 [mrad]" in lines[0] and len(lines) == 2 + 3
    # averaged 0/1, diverged 1, lost tracking 0
    assert lines[-1].split()[-3:] == ["0/1", "1", "0"] and "—" in lines[-1]
    md = format_table(ev, markdown=True).splitlines()
    assert md[0].startswith("| scenario | controller |") and len(md) == 2 + 3
    hinf = short_eval.summary()[0]
    assert f"{hinf['rms_error_mean'][0] * 1e3:.3f} ± {hinf['rms_error_std'][0] * 1e3:.3f}" in md[2]


def test_steady_state_window_includes_t_equal_2s_despite_accumulated_time() -> None:
    from dzarm.eval.metrics import episode_metrics

    dt, n = 5e-4, 5000
    t = np.zeros(n)
    for k in range(1, n):
        t[k] = t[k - 1] + dt  # how the env accumulates time: t[4000] reads 1.9999999999998
    assert t[4000] < 2.0
    error = np.zeros((n, 2))
    error[4000] = 1.0  # only the sample at t = 2 s is nonzero
    m = episode_metrics(t, error, np.zeros((n, 2)), np.zeros((n, 2)))
    assert m.max_error == (1.0, 1.0)
    assert m.rms_error[0] == pytest.approx(np.sqrt(1.0 / 1000))


ARRAYS = ("t", "theta", "dtheta", "theta_d", "torque", "applied_torque", "tip", "reward")


@pytest.mark.parametrize("scenario", ["paper", "randomized"])
def test_a_seed_gives_the_same_result_whatever_shares_its_batch(scenario: str) -> None:
    """Seed 1 alone, among seeds 0-4, and beside other controllers: bit for bit the same,
    for every analytic controller and the shipped learned policy (a float32 network)."""
    names = ["hinf", "hinf-proj", "case1", "case1+v", "hinf+dzi", "residual"]
    alone = {name: run_batch([name], scenario, [1], seconds=2.2)[0] for name in names}
    crowded = run_batch(names, scenario, [0, 1, 2, 3, 4], seconds=2.2)
    for name in names:
        (among,) = [r for r in crowded if r.controller == name and r.seed == 1]
        for key in ARRAYS:
            np.testing.assert_array_equal(
                getattr(alone[name], key), getattr(among, key), err_msg=f"{name} {key}"
            )
        for key, values in alone[name].estimates.items():
            np.testing.assert_array_equal(values, among.estimates[key], err_msg=f"{name} {key}")
        assert alone[name].metrics == among.metrics


def test_lost_tracking_is_flagged_counted_and_still_averaged() -> None:
    """An episode far off the reference that never diverges: flagged, in the means, counted."""
    from dzarm.eval.metrics import LOST_TRACKING_RMS, episode_metrics

    t = np.arange(6000) * 5e-4
    small, large = np.full((6000, 2), 1e-3), np.full((6000, 2), 0.2)  # 1 and 200 mrad
    torque, tip = np.ones((6000, 2)), np.zeros((6000, 2))
    ok, lost = (episode_metrics(t, e, tip, torque) for e in (small, large))
    assert not ok.lost_tracking and lost.lost_tracking and not lost.diverged
    nan_window = episode_metrics(t[:100], small[:100], tip[:100], torque[:100])  # no t >= 2 s
    assert nan_window.lost_tracking  # nothing shows it tracked: not counted as fine
    gone = episode_metrics(t, large, tip, torque, diverged=True, diverged_at=1.0)
    assert gone.diverged and not gone.lost_tracking  # one flag per episode
    row = summarize([ok, lost, gone])
    assert (row["n"], row["n_averaged"], row["n_diverged"], row["n_lost_tracking"]) == (3, 2, 1, 1)
    assert row["rms_error_mean"] == pytest.approx([(1e-3 + 0.2) / 2] * 2)  # lost is averaged in
    assert 1e-3 < LOST_TRACKING_RMS < 0.2


def test_an_arm_that_blows_up_to_nan_is_flagged_while_the_others_run_on() -> None:
    """Its frozen non-finite state must not reach the controllers (they refuse NaN)."""
    from dataclasses import replace

    from dzarm.envs import SCENARIOS

    wild = replace(
        SCENARIOS["paper"], name="no-limit", torque_limit=(1e300, 1e300), episode_seconds=0.05
    )

    class Wild:
        def __init__(self) -> None:
            self.inner = make_controller("case1")

        def predict(self, obs, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
            tau, _ = self.inner.predict(obs, state, episode_start, deterministic)
            tau[0] = 1e300  # the first arm only
            return tau, state

    first, second = run_batch([Wild()], wild, [0, 1])
    assert first.metrics.diverged and first.metrics.diverged_at == pytest.approx(5e-4)
    assert not second.metrics.diverged and len(second.t) == 100


def test_config_records_the_period_used_per_scenario_where_they_differ() -> None:
    fast = dataclasses.replace(SCENARIOS["paper"], name="fast", episode_seconds=0.01)
    slow = dataclasses.replace(
        fast, name="slow", time=dataclasses.replace(fast.time, control_period=1e-3)
    )
    assert evaluate(["case1"], [fast, slow], [0]).config["control_period"] == {
        "fast": 5e-4,
        "slow": 1e-3,
    }
    assert (
        evaluate(["case1"], [fast, slow], [0], control_period=2e-4).config["control_period"] == 2e-4
    )


def test_ratio_wording_reads_right_both_ways() -> None:
    from dzarm.eval.report import _times

    assert _times(3.1) == "3.10x lower" and _times(1.0) == "1.00x lower"
    assert _times(0.51) == "1.96x higher"


# --- one batch per evaluation ------------------------------------------------------------


def _short(name: str, seconds: float, period: float | None = None) -> object:
    scenario = dataclasses.replace(
        SCENARIOS[name], name=f"{name}-{seconds:g}s", episode_seconds=seconds
    )
    if period is not None:
        scenario = dataclasses.replace(
            scenario,
            name=f"{scenario.name}-{period:g}",
            time=dataclasses.replace(scenario.time, control_period=period),
        )
    return scenario


EVERY_ARRAY = (
    "t",
    "theta",
    "dtheta",
    "theta_d",
    "torque",
    "applied_torque",
    "tip",
    "reference_tip",
    "reward",
)


def _assert_same_episodes(together: Evaluation, alone: list[EpisodeResult]) -> tuple[int, int]:
    """Every episode of ``together`` equals its ``alone`` twin in every array, bit for bit."""
    from dzarm.envs.batch import NOISE_BLOCK

    by_key = {(e.scenario.name, e.controller, e.seed): e for e in alone}
    assert len(by_key) == len(alone) == len(together.episodes)
    diverged = noisy = 0
    for new in together.episodes:
        old = by_key[(new.scenario.name, new.controller, new.seed)]
        for name in EVERY_ARRAY:
            assert np.array_equal(getattr(new, name), getattr(old, name)), (name, new.controller)
        assert new.estimates.keys() == old.estimates.keys()
        for name, values in new.estimates.items():
            assert np.array_equal(values, old.estimates[name]), (name, new.controller)
        assert repr(new.metrics) == repr(old.metrics)  # NaN-safe: errors of early divergences
        assert new.truth == old.truth and new.scenario == old.scenario
        assert new.control_period == old.control_period
        assert new.controller_info == old.controller_info
        diverged += new.metrics.diverged
        noisy += new.scenario.noise.active and len(new.t) > 2 * NOISE_BLOCK
    return diverged, noisy


def test_one_batch_evaluate_is_bit_identical_to_one_batch_per_scenario() -> None:
    """evaluate() steps every scenario's arms in one ArmBatch (one per control period): each
    episode is bit for bit what run_batch gives for its scenario alone, diverging episodes and
    sensor noise (per-arm draws, several noise blocks) included, for every analytic controller
    and the shipped residual policy; episodes keep their order and progress its total."""
    scenarios = [
        _short("paper", 0.3),
        _short("sensor-noise", 0.45),  # 900 steps: noise blocks of 256 refilled mid-episode
        _short("paper", 0.9, period=1e-3),  # hinf diverges at 1 ms (t = 0.71 s)
        _short("test-sensor-noise", 0.2),
        _short("test-mixed", 0.8, period=1e-3),
        _short("randomized", 0.35),
    ]
    controllers = ["hinf", "hinf-proj", "case1", "case1+v", "hinf+dzi", "residual"]
    seeds = [0, 3, 4]
    seen: list[int] = []
    together = evaluate(controllers, scenarios, seeds, progress=seen.append)
    assert sum(seen) == total_steps(scenarios) and len(seen) > len(scenarios)
    keys = [(e.scenario.name, e.controller, e.seed) for e in together.episodes]
    assert keys == [(s.name, c, seed) for s in scenarios for c in controllers for seed in seeds]
    alone = [r for s in scenarios for r in run_batch(controllers, s, seeds)]
    diverged, noisy = _assert_same_episodes(together, alone)
    assert diverged >= 3 and noisy >= 6  # the cases this test is about really happen


def test_a_controller_object_drives_every_scenario_of_its_batch() -> None:
    """One object, reset once for the arms of all scenarios (and their references), gives the
    numbers it gives scenario by scenario; the same object twice is refused."""
    scenarios = [_short("paper", 0.2), _short("test-disturbance", 0.25), _short("payload", 0.15)]
    ctrl, other = make_controller("hinf-proj"), make_controller("hinf+dzi")
    together = evaluate([ctrl, "case1", other], scenarios, [1, 2])
    assert ctrl.num_arms == len(scenarios) * 2  # reset once, for all its arms
    alone = [r for s in scenarios for r in run_batch([ctrl, "case1", other], s, [1, 2])]
    _assert_same_episodes(together, alone)
    with pytest.raises(ValueError, match="twice"):
        evaluate([ctrl, ctrl], scenarios, [0])


def test_an_untraced_evaluation_has_the_same_metrics_bit_for_bit(tmp_path: Path) -> None:
    """evaluate(traces=False) keeps no per-step arrays, and its metrics are those computed from
    the arrays (the same sums, in the same order): every field, NaN of an early divergence,
    divergence times and sensor noise included. The sinks that need arrays refuse it."""
    scenarios = [
        _short("paper", 2.4),  # past the 2 s steady-state start
        _short("paper", 0.9, period=1e-3),  # hinf diverges at 1 ms
        _short("test-sensor-noise", 2.2),
        _short("test-point-to-point", 2.1),
    ]
    controllers = ["hinf", "hinf-proj", "case1", "hinf+dzi", "hinf+adzi", "residual"]
    traced = evaluate(controllers, scenarios, [0, 2])
    untraced = evaluate(controllers, scenarios, [0, 2], traces=False)
    diverged = 0
    for old, new in zip(traced.episodes, untraced.episodes, strict=True):
        assert (new.controller, new.scenario, new.seed) == (old.controller, old.scenario, old.seed)
        assert repr(new.metrics) == repr(old.metrics), (new.controller, new.scenario.name)
        assert old.traced and not new.traced
        assert new.t.shape == (0,) and new.theta.shape == (0, 2) and len(old.t) > 0
        assert new.estimates == {} and new.truth == old.truth
        diverged += new.metrics.diverged
    assert diverged >= 1 and repr(traced.summary()) == repr(untraced.summary())
    from dzarm.eval.recording import write_recording

    with pytest.raises(ValueError, match="traces=True"):
        write_recording(untraced, tmp_path / "x.rrd")
    from dzarm.eval.figures import paper_figures

    with pytest.raises(ValueError, match="per-step arrays"):
        paper_figures(untraced, "paper", tmp_path)


def test_the_compiled_loop_gives_the_python_loops_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Untraced runs of the analytic laws and inverses go through one compiled loop per chunk
    of steps (eval.compiled_loop._closed_loop, on the loop body of envs/loop.py); their metrics
    equal the traced Python loop's, bit for bit, across divergences (arms ending mid-run),
    sensor-noise refills and mixed lengths."""
    import dzarm.eval.harness as harness

    scenarios = [
        _short("paper", 2.4),
        _short("paper", 0.9, period=1e-3),  # hinf diverges at 1 ms
        _short("test-sensor-noise", 2.2),  # 4,400 steps: noise blocks of 256 refill
        _short("test-disturbance", 2.1),
    ]
    controllers = ["hinf", "hinf-proj", "case1", "case1+v", "hinf+dzi", "hinf+adzi"]
    reasons: list[int] = []
    real_run = harness._CompiledLoop.run

    def counting(self: object, *args: object) -> tuple[int, int]:
        k, why = real_run(self, *args)  # type: ignore[arg-type]
        reasons.append(why)
        return k, why

    monkeypatch.setattr(harness._CompiledLoop, "run", counting)
    traced = evaluate(controllers, scenarios, [0, 2])
    assert reasons == []  # a traced run keeps the Python loop
    untraced = evaluate(controllers, scenarios, [0, 2], traces=False)
    assert {harness.LOOP_CHUNK, harness.LOOP_REFILL, harness.LOOP_ENDED} <= set(reasons)
    diverged = 0
    for old, new in zip(traced.episodes, untraced.episodes, strict=True):
        assert (new.controller, new.scenario, new.seed) == (old.controller, old.scenario, old.seed)
        assert repr(new.metrics) == repr(old.metrics), (new.controller, new.scenario.name)
        diverged += new.metrics.diverged
    assert diverged >= 1
    reasons.clear()  # with a learned policy among them, the Python loop again
    evaluate(["hinf-proj", "residual"], scenarios[:1], [0], traces=False)
    assert reasons == []


def test_each_episode_gets_its_own_copy_of_the_controller_description() -> None:
    """describe() runs once per controller; its episodes' copies share no container."""
    from dzarm.eval.harness import run_batch

    for traces in (True, False):
        a, b = run_batch(["hinf-proj"], "paper", [0, 1], seconds=0.01, traces=traces)
        assert a.controller_info == b.controller_info == make_controller("hinf-proj").describe()
        a.controller_info["gains"]["lam"] = -1.0
        a.controller_info["beta0"].append(0.0)
        assert b.controller_info == make_controller("hinf-proj").describe()
