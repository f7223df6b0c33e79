"""The normalised score (0 = case1, 100 = the privileged oracle) and the protocol aggregate."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dzarm.envs import SCENARIOS, TEST_SET
from dzarm.eval.harness import Evaluation, evaluate
from dzarm.eval.metrics import EpisodeMetrics
from dzarm.eval.report import format_table, to_json_dict
from dzarm.eval.score import (
    ANCHORS,
    DIVERGED_ERROR,
    HUNDRED,
    ZERO,
    episode_error,
    missing_anchors,
    normalised_score,
    scenario_error,
    score_rows,
)
from dzarm.eval.stats import aggregate_scores, iqm, mean_ci
from dzarm.train.cli import main

# Every scenario of the protocol, cut to 2.5 s (the steady state starts at 2 s): cheap anchors.
SHORT = [dataclasses.replace(SCENARIOS[n], episode_seconds=2.5) for n in ("paper", *TEST_SET)]


@pytest.fixture(scope="module")
def scored() -> Evaluation:
    return evaluate(["hinf-proj", "case1", "hinf+dzi", "oracle"], SHORT, [0, 1])


def _metrics(rms: tuple[float, float], diverged: bool = False) -> EpisodeMetrics:
    nan2 = (math.nan, math.nan)
    return EpisodeMetrics(rms, rms, 0.0, nan2, nan2, diverged, 1.0 if diverged else None)


# --- the definition ------------------------------------------------------------------------


def test_anchors_score_exactly_0_and_100_on_every_scenario(scored: Evaluation) -> None:
    rows = score_rows(scored)
    assert {r.scenario for r in rows} == {s.name for s in SHORT}
    for r in rows:
        if r.controller == ZERO:
            assert r.score == 0.0 and r.error == r.zero_error
        if r.controller == HUNDRED:
            assert r.score == 100.0 and r.error == r.hundred_error and r.privileged
        assert r.privileged == (r.controller == HUNDRED)
        assert r.seeds == (0, 1)


def test_the_score_is_the_log_error_ratio_of_the_anchors(scored: Evaluation) -> None:
    for r in score_rows(scored):
        if r.controller != "hinf-proj":
            continue
        eps = scored.select("hinf-proj", r.scenario)
        e = np.mean([np.mean(x.metrics.rms_error) for x in eps])  # none diverges
        assert r.error == pytest.approx(e, rel=1e-12) and r.n_capped == 0
        z, h = r.zero_error, r.hundred_error
        assert r.score == pytest.approx(100 * math.log(z / e) / math.log(z / h), rel=1e-12)
        if r.scenario == "test-healthy-noisy":  # no dead-zone to compensate: case1 is better
            assert r.score < 0.0  # (docs/robust-adaptation.md §6; measured -44 here)
        else:
            assert 0.0 < r.score < 100.0, r.scenario


@settings(max_examples=300, deadline=None)
@given(
    a=st.floats(1e-9, 1.0),
    b=st.floats(1e-9, 1.0),
    zero=st.floats(1e-6, 1.0),
    ratio=st.floats(1.01, 1e4),
)
def test_the_score_is_strictly_decreasing_in_the_error(
    a: float, b: float, zero: float, ratio: float
) -> None:
    hundred = zero / ratio
    sa, sb = normalised_score(a, zero, hundred), normalised_score(b, zero, hundred)
    if a < b:
        assert sa > sb
    elif a > b:
        assert sa < sb
    else:
        assert sa == sb
    assert normalised_score(zero, zero, hundred) == 0.0
    assert normalised_score(hundred, zero, hundred) == 100.0


def test_a_tenfold_error_is_a_fixed_step_and_anchors_out_of_order_give_nan() -> None:
    step = normalised_score(1e-4, 1e-3, 1e-6) - normalised_score(1e-3, 1e-3, 1e-6)
    assert step == pytest.approx(100 / 3)
    assert normalised_score(1e-2, 1e-3, 1e-6) == pytest.approx(-100 / 3)  # worse than case1
    assert normalised_score(1e-7, 1e-3, 1e-6) == pytest.approx(400 / 3)  # better than oracle
    assert math.isnan(normalised_score(1e-4, 1e-3, 1e-3))
    assert math.isnan(normalised_score(1e-4, 1e-3, 1e-2))
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="errors > 0"):
            normalised_score(bad, 1e-3, 1e-6)


def test_a_diverged_episode_counts_at_the_cap() -> None:
    assert episode_error(_metrics((1e-3, 3e-3))) == (2e-3, False)
    assert episode_error(_metrics((math.nan, math.nan), diverged=True)) == (DIVERGED_ERROR, True)
    assert episode_error(_metrics((1e-3, 1e-3), diverged=True)) == (DIVERGED_ERROR, True)
    assert episode_error(_metrics((math.nan, math.nan))) == (DIVERGED_ERROR, True)  # no steady
    assert episode_error(_metrics((2.0, 3.0))) == (DIVERGED_ERROR, True)  # never above the cap
    error, capped = scenario_error([_metrics((1e-3, 1e-3)), _metrics((0, 0), diverged=True)])
    assert error == pytest.approx((1e-3 + DIVERGED_ERROR) / 2) and capped == 1


def test_score_rows_need_both_anchors_on_the_same_seeds(scored: Evaluation) -> None:
    no_oracle = scored.only(["hinf-proj", "case1"])
    with pytest.raises(ValueError, match="'oracle' did not run"):
        score_rows(no_oracle)
    fewer = Evaluation([e for e in scored.episodes if not (e.controller == ZERO and e.seed)], {})
    with pytest.raises(ValueError, match="same episodes"):
        score_rows(fewer)
    assert missing_anchors(["hinf", "case1"]) == ["oracle"]
    assert missing_anchors(["oracle", "case1", "x"]) == [] and ANCHORS == ("case1", "oracle")


# --- the table and results.json ---------------------------------------------------------------


def test_the_table_has_the_score_next_to_the_raw_errors(scored: Evaluation) -> None:
    rows = score_rows(scored)
    text = format_table(scored, scores=rows, added=["oracle"])
    header = text.splitlines()[0].split("  ")
    header = [h.strip() for h in header if h.strip()]
    assert header[2:6] == ["RMS e1 [mrad]", "RMS e2 [mrad]", "score e [mrad]", "score"]
    assert "oracle (privileged, anchor)" in text and "PRIVILEGED" in text
    assert "0 = case1 (uncompensated), 100 = oracle" in " ".join(text.split())
    md = format_table(scored, markdown=True, scores=rows).splitlines()
    assert md[0].startswith("| scenario | controller | RMS e1 [mrad] | RMS e2 [mrad] | score e")
    assert any("| oracle (privileged) |" in line and "| 100.0 |" in line for line in md)
    assert any("| case1 |" in line and "| 0.0 |" in line for line in md)
    assert "score" not in format_table(scored, score=False)  # score=False: no score columns


def test_results_json_has_the_score_and_keeps_added_anchors_apart(scored: Evaluation) -> None:
    rows = score_rows(scored)
    doc = to_json_dict(scored, rows, added=["oracle"])
    assert doc["version"] == 3
    assert doc["config"]["controllers"] == ["hinf-proj", "case1", "hinf+dzi"]
    assert {e["controller"] for e in doc["episodes"]} == {"hinf-proj", "case1", "hinf+dzi"}
    by = {(r.controller, r.scenario): r for r in rows}
    for row in doc["summary"]:
        r = by[(row["controller"], row["scenario"])]
        assert row["score"] == r.score and row["score_error"] == r.error
        assert row["privileged"] is False
    score = doc["score"]
    assert score["zero"] == "case1" and score["hundred"] == "oracle"
    assert score["privileged"] == ["oracle"] and "PRIVILEGED" in score["note"]
    assert score["diverged_error"] == DIVERGED_ERROR and score["anchors_added"] == ["oracle"]
    assert [r["controller"] for r in score["anchor_summary"]] == ["oracle"] * len(SHORT)
    assert all(r["score"] == 100.0 and r["privileged"] for r in score["anchor_summary"])
    json.dumps(doc, allow_nan=False)
    assert to_json_dict(scored)["score"] is None


def test_dzarm_eval_prints_and_writes_the_score(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["eval", "--controllers", "hinf-proj", "--out", str(out), "--no-plots", "--no-rerun"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "score e [mrad]" in printed and "score" in printed.splitlines()[0]
    assert "case1 (anchor)" in printed and "oracle (privileged, anchor)" in printed
    assert "PRIVILEGED" in printed
    doc = json.loads((out / "results.json").read_text())
    assert [e["controller"] for e in doc["episodes"]] == ["hinf-proj"]
    (row,) = doc["summary"]
    assert 0.0 < row["score"] < 100.0
    assert doc["score"]["anchors_added"] == ["case1", "oracle"]
    md = (out / "results.md").read_text()
    assert "| score |" in md and "| oracle (privileged, anchor) |" in md
    assert main([*argv, "--no-score"]) == 0
    printed = capsys.readouterr().out
    assert "score" not in printed.split("wrote")[0] and "oracle" not in printed
    doc = json.loads((out / "results.json").read_text())
    assert doc["score"] is None and "score" not in doc["summary"][0]


# --- the protocol aggregate -------------------------------------------------------------------


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    assert float(iqm([1.0, 2.0, 3.0, 100.0])) == 2.5  # drops 1 and 100
    assert float(iqm([5.0, 1.0, 2.0, 3.0, 4.0, -50.0, 90.0, 6.0])) == 3.5  # middle 4 of 8
    assert float(iqm([1.0, 2.0, 30.0])) == 11.0  # fewer than 4: the mean
    assert float(iqm([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 1000.0])) == 3.0  # floor(7/4) = 1 each end
    np.testing.assert_array_equal(iqm([[1.0, 2.0, 3.0, 100.0], [4.0, 0.0, 0.0, 4.0]]), [2.5, 2.0])


def test_the_aggregate_on_known_numbers() -> None:
    scores = {
        "paper": [60.0, 70.0, 80.0],
        "test-a": [10.0, 20.0, 30.0],
        "test-b": [-100.0, -100.0, -100.0],
        "test-c": [90.0, 100.0, 110.0],
        "test-d": [40.0, 50.0, 60.0],
    }
    agg = aggregate_scores(scores)
    assert agg["n_seeds"] == 3 and agg["confidence"] == 0.95 and agg["n_resamples"] == 10_000
    means = {k: v["mean"] for k, v in agg["scenarios"].items()}
    assert means == pytest.approx(
        {"paper": 70, "test-a": 20, "test-b": -100, "test-c": 100, "test-d": 50}
    )
    # IQM over 5 scenarios drops one at each end (-100 and 100): mean of 20, 50, 70
    assert agg["iqm"]["value"] == pytest.approx(140 / 3)
    b = agg["scenarios"]["test-b"]
    assert b["low"] == b["high"] == -100.0  # no spread, no interval width
    for name, v in agg["scenarios"].items():
        if name != "test-b":  # seeds spread by +-10: the interval lies within it
            assert v["mean"] - 10 <= v["low"] < v["mean"] < v["high"] <= v["mean"] + 10
    lo, hi = agg["iqm"]["low"], agg["iqm"]["high"]
    assert 140 / 3 - 10 <= lo < 140 / 3 < hi <= 140 / 3 + 10
    assert aggregate_scores(scores) == agg  # a fixed resampling seed


def test_the_aggregate_resamples_whole_seeds() -> None:
    """Seed-level shifts common to every scenario move the IQM by as much (paired draws)."""
    shift = np.array([-30.0, 0.0, 30.0])
    scores = {f"s{i}": list(10.0 * i + shift) for i in range(6)}
    agg = aggregate_scores(scores, n_resamples=2000)
    means = np.array([10.0 * i for i in range(6)])
    # Each resample's IQM is iqm(means) + the mean of the drawn shifts: the same spread as a
    # bootstrap of the mean of the shifts alone.
    shifts = mean_ci(list(shift), n_resamples=2000)
    assert agg["iqm"]["low"] == pytest.approx(float(iqm(means)) + shifts["low"])
    assert agg["iqm"]["high"] == pytest.approx(float(iqm(means)) + shifts["high"])


def test_mean_ci_draws_as_scipy_bootstrap_does() -> None:
    scipy_stats = pytest.importorskip("scipy.stats")
    values = [1.0, 2.0, 4.0, 3.0, 2.5, 7.0]
    mine = mean_ci(values)
    theirs = scipy_stats.bootstrap(
        (np.array(values),),
        np.mean,
        confidence_level=0.95,
        n_resamples=10_000,
        method="percentile",
        rng=np.random.default_rng(0),
    ).confidence_interval
    assert mine["low"] == pytest.approx(theirs.low, abs=1e-12)
    assert mine["high"] == pytest.approx(theirs.high, abs=1e-12)
    assert mine["mean"] == pytest.approx(np.mean(values))
    assert mean_ci([3.0]) == {"n": 1, "mean": 3.0, "low": None, "high": None}


@pytest.mark.parametrize(
    ("scores", "match"),
    [({}, "at least one"), ({"a": [1.0, 2.0], "b": [1.0]}, "one score per training seed"),
     ({"a": [1.0, math.nan]}, "non-finite"), ({"a": []}, "empty")],
)  # fmt: skip
def test_the_aggregate_rejects_bad_input(scores: dict[str, list[float]], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        aggregate_scores(scores)
