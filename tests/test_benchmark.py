"""``dzarm benchmark``: the protocol file, manifest checks, the numbers of a row, the report."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dzarm.envs import TEST_SET
from dzarm.eval.score import normalised_score
from dzarm.train import benchmark as bm

V1_TEST_SET = (
    "test-payload",
    "test-weak-actuator",
    "test-wide-deadzone",
    "test-disturbance",
    "test-sensor-noise",
    "test-mixed",
)
"""The `test` set when protocol dzarm-track-v1 was fixed."""

PROTOCOL = Path(__file__).resolve().parents[1] / "benchmarks" / "track-v1.toml"


def write_protocol(tmp_path: Path, **changes: Any) -> Path:
    text = PROTOCOL.read_text()
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "protocol.toml"
    path.write_text(text)
    return path


def test_the_shipped_protocol_reads() -> None:
    protocol = bm.read_protocol(PROTOCOL)
    assert protocol.tag == "dzarm-track-v1" and protocol.env_id == "dzarm/DeadZoneArmTrack-v0"
    assert protocol.train_scenario == "randomized" and protocol.eval_seeds == (0, 1, 2, 3, 4)
    # v1 names its held-out scenarios: the test set of its day, whatever joins `test` later
    assert protocol.expanded_scenarios == ["paper", *V1_TEST_SET]
    assert set(V1_TEST_SET) < set(TEST_SET)
    assert protocol.min_training_seeds >= 5 and "oracle" in protocol.fixed
    assert [r.label for r in protocol.learned][:3] == [
        "PPO (pure RL)",
        "SAC (pure RL)",
        "TD3 (pure RL)",
    ]


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('train_scenario = "randomized"', 'train_scenario = "nope"', "unknown scenario"),
        ('"hinf+dzi", "oracle"', '"hinf+dzi", "bogus"', "unknown fixed controller"),
        ("min_training_seeds = 5", "min_training_seeds = 1", "min_training_seeds"),
        ("eval_seeds = [0, 1, 2, 3, 4]", "eval_seeds = [-1]", "eval_seeds"),
        ("version = 1", "version = 1\nextra = 2", "unknown keys"),
        ('label = "PPO (pure RL)"', 'label = "PPO (pure RL)"\nwhat = 1', r"\[\[learned\]\]"),
    ],
)
def test_a_bad_protocol_is_a_clear_error(tmp_path: Path, old: str, new: str, match: str) -> None:
    with pytest.raises(bm.ProtocolError, match=match):
        bm.read_protocol(write_protocol(tmp_path, **{old: new}))


def test_a_missing_or_broken_protocol_file(tmp_path: Path) -> None:
    with pytest.raises(bm.ProtocolError, match="no protocol file"):
        bm.read_protocol(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("[protocol\n")
    with pytest.raises(bm.ProtocolError, match="TOML"):
        bm.read_protocol(tmp_path / "bad.toml")


def _manifest(
    tmp_path: Path,
    scenario: str = "randomized",
    seeds: str = "[0, 1, 2, 3, 4]",
    evaluated: Sequence[str] = ("paper", *V1_TEST_SET),
) -> Path:
    path = tmp_path / "m.toml"
    path.write_text(
        f'[sweep]\nname = "m"\n[train]\nscenario = "{scenario}"\ntimesteps = 1000\n'
        f"[grid]\nseed = [0, 1]\n[evaluation]\nscenarios = {json.dumps(list(evaluated))}\n"
        f"seeds = {seeds}\n"
    )
    return path


def test_a_manifest_must_follow_the_protocol(tmp_path: Path) -> None:
    protocol = bm.read_protocol(PROTOCOL)
    ok = bm.LearnedRow("row", _manifest(tmp_path), tmp_path / "out")
    assert len(bm.row_manifest(protocol, ok).cells()) == 2
    wrong_train = bm.LearnedRow("row", _manifest(tmp_path, scenario="paper"), tmp_path / "o")
    with pytest.raises(bm.ProtocolError, match="trains on 'paper'"):
        bm.row_manifest(protocol, wrong_train)
    wrong_eval = bm.LearnedRow("row", _manifest(tmp_path, seeds="[0, 1]"), tmp_path / "o")
    with pytest.raises(bm.ProtocolError, match="evaluates on"):
        bm.row_manifest(protocol, wrong_eval)
    today = bm.LearnedRow("row", _manifest(tmp_path, evaluated=("paper", "test")), tmp_path / "o")
    with pytest.raises(bm.ProtocolError, match="evaluates on"):  # `test` has grown since v1
        bm.row_manifest(protocol, today)


def _episode(scenario: str, seed: int, error: float, diverged: bool = False) -> dict[str, Any]:
    return {
        "controller": "track",
        "scenario": scenario,
        "seed": seed,
        "diverged": diverged,
        "diverged_at": 1.0 if diverged else None,
        "lost_tracking": False,
        "rms_error": [error, error],
        "max_error": [error, error],
        "rms_tip_error": error,
        "rms_torque": [1.0, 1.0],
        "max_torque": [2.0, 2.0],
    }


def _cell(folder: Path, seed: int, errors: dict[str, list[float]], wall: float) -> None:
    episodes = [_episode(s, k, e) for s, row in errors.items() for k, e in enumerate(row)]
    episodes += [{**e, "controller": "hinf-proj"} for e in episodes]  # the reference
    result = {
        "id": f"seed={seed}",
        "status": "done",
        "timing": {"wall_time_s": wall},
        "config": {"seed": seed, "timesteps": 1000, "hold": 20},
        "evaluation": {
            "config": {"controllers": ["track", "hinf-proj"], "scenarios": list(errors)},
            "episodes": episodes,
        },
    }
    cell = folder / f"seed={seed}"
    cell.mkdir(parents=True)
    (cell / "result.json").write_text(json.dumps(result))
    late = 1e-3 * (1 + seed)
    curve = [{"timesteps": 500, "rms_error": 2e-3}, {"timesteps": 1000, "rms_error": late}]
    (cell / "evaluations.json").write_text(json.dumps(curve))


def test_cell_numbers_score_each_scenario_against_the_anchors(tmp_path: Path) -> None:
    _cell(tmp_path, 3, {"paper": [1e-3, 3e-3], "test-mixed": [1e-4, 1e-4]}, 60.0)
    anchors = {
        "paper": {"zero": 4e-3, "hundred": 1e-5},
        "test-mixed": {"zero": 1e-3, "hundred": 1e-4},
    }
    result = json.loads((tmp_path / "seed=3" / "result.json").read_text())
    numbers = bm.cell_numbers(result, tmp_path / "seed=3", anchors)
    assert numbers.errors["paper"] == pytest.approx(2e-3)  # mean over seeds of the joint mean
    assert numbers.scores["paper"] == pytest.approx(normalised_score(2e-3, 4e-3, 1e-5))
    assert numbers.scores["test-mixed"] == pytest.approx(100.0)
    assert numbers.control_steps == 20_000 and numbers.curve == [(500, 2e-3), (1000, 4e-3)]
    assert numbers.wall_time_s == 60.0  # the cell's timing, without a recipe
    # a resumed run: the recipe's training clock sums its parts, the cell saw only the last
    (tmp_path / "seed=3" / "final_model.json").write_text(json.dumps({"wall_time_s": 480.0}))
    assert bm.cell_numbers(result, tmp_path / "seed=3", anchors).wall_time_s == 480.0


def test_tracking_counts_episodes_and_averages_each_link_over_the_tracked_ones() -> None:
    def metrics(e1: float, e2: float, diverged: bool = False, lost: bool = False) -> Any:
        entry = {
            **_episode("paper", 0, 0.0, diverged),
            "lost_tracking": lost,
            "rms_error": [e1, e2],
        }
        return bm._metrics(entry)

    episodes = [metrics(1e-3, 3e-3), metrics(3e-3, 5e-3), metrics(float("nan"), 9.0, True),
                metrics(2.0, 2.0, lost=True)]  # fmt: skip
    out = bm.tracking(episodes)
    assert (out["episodes"], out["diverged"], out["lost_tracking"]) == (4, 1, 1)
    assert out["rms_link"] == pytest.approx([2e-3, 4e-3])  # the two tracked episodes only
    assert bm.tracking([metrics(1.0, 1.0, True)])["rms_link"] == [None, None]


class _FakeManifest:
    def __init__(self, ids: list[str]) -> None:
        self._ids = ids

    def cells(self) -> list[Any]:
        return [type("Cell", (), {"id": i})() for i in self._ids]


def test_a_learned_row_aggregates_over_training_seeds(tmp_path: Path) -> None:
    protocol = bm.Protocol("p", 1, "id", "randomized", ("paper",), (0, 1), 3, ("case1",))
    cells = tmp_path / "out" / "cells"
    for seed, error in ((0, 1e-3), (1, 2e-3), (2, 4e-3)):
        _cell(cells, seed, {"paper": [error, error]}, 100.0 + seed)
    row = bm.LearnedRow("PPO", tmp_path / "m.toml", tmp_path / "out")
    manifest = _FakeManifest(["seed=0", "seed=1", "seed=2", "seed=3"])  # seed=3 unfinished
    anchors = {"paper": {"zero": 1e-2, "hundred": 1e-4}}
    out = bm.learned_row(row, manifest, protocol, anchors)
    assert out["seeds"] == 3 and out["complete"] and out["unfinished"] == ["seed=3"]
    scores = [normalised_score(e, 1e-2, 1e-4) for e in (1e-3, 2e-3, 4e-3)]
    paper = out["scenarios"]["paper"]
    assert paper["score"]["mean"] == pytest.approx(np.mean(scores))
    assert paper["score"]["low"] <= paper["score"]["mean"] <= paper["score"]["high"]
    assert paper["error"]["mean"] == pytest.approx(7e-3 / 3)
    assert out["iqm"]["mean"] == pytest.approx(np.mean(scores))  # one scenario
    assert out["budget"]["control_steps"] == 20_000
    assert out["budget"]["wall_time_s_max"] == pytest.approx(102.0)
    track = out["tracking"]
    assert (track["episodes"], track["diverged"], track["lost_tracking"]) == (6, 0, 0)
    assert track["rms_link"][1]["mean"] == pytest.approx(7e-3 / 3)  # mean over the seeds
    assert track["rms_link"][1]["low"] <= 7e-3 / 3 <= track["rms_link"][1]["high"]
    # fewer seeds than the protocol asks: reported, flagged incomplete
    short = bm.learned_row(row, _FakeManifest(["seed=0"]), protocol, anchors)
    assert (
        short["seeds"] == 1
        and not short["complete"]
        and short["scenarios"]["paper"]["score"]["low"] is None
    )


def test_the_report_has_every_row_and_marks_the_oracle(tmp_path: Path) -> None:
    protocol = bm.Protocol(
        "p",
        1,
        "id",
        "randomized",
        ("paper",),
        (0,),
        5,
        ("case1", "hinf-proj", "oracle"),
        seconds=2.5,
    )
    rows, anchors = bm.fixed_rows(protocol)
    assert [r["label"] for r in rows] == ["case1", "hinf-proj", "oracle"]
    assert rows[0]["scenarios"]["paper"]["score"]["mean"] == 0.0
    assert rows[2]["scenarios"]["paper"]["score"]["mean"] == pytest.approx(100.0)
    assert rows[2]["kind"] == "privileged"
    assert 0.0 < rows[1]["scenarios"]["paper"]["score"]["mean"] < 100.0
    cells = tmp_path / "out" / "cells"
    for seed in (0, 1):
        _cell(cells, seed, {"paper": [2e-4]}, 30.0)
    learned = bm.learned_row(
        bm.LearnedRow("PPO (pure RL)", tmp_path, tmp_path / "out"),
        _FakeManifest(["seed=0", "seed=1"]),
        protocol,
        anchors,
    )
    report = {
        "protocol": protocol.to_json(),
        "anchors": anchors,
        "machine": "test",
        "rows": [learned, *rows],
        "score": {},
    }
    paths = bm.write_report(report, tmp_path / "report", "dzarm benchmark --smoke")
    text = (tmp_path / "report" / "benchmark.md").read_text()
    assert "oracle (privileged)" in text and "PPO (pure RL) (incomplete: 2 of 5 seeds)" in text
    assert "`dzarm benchmark --smoke`" in text and "## Budget" in text
    assert "| PPO (pure RL) (incomplete: 2 of 5 seeds) |" not in text.split("## Tracking")[1]
    # 2 seeds x 1 episode; both seeds' errors equal: a point interval
    assert "| PPO (pure RL) | 2 | 0 | 0 | 0.200 [0.200, 0.200] | 0.200 [0.200, 0.200] |" in text
    assert rows[0]["tracking"]["episodes"] == 1 and rows[0]["tracking"]["rms_link"][0] > 0
    assert (tmp_path / "report" / "learning_curves.png").stat().st_size > 10_000
    data = json.loads((tmp_path / "report" / "benchmark.json").read_text())
    assert len(data["rows"]) == 4 and len(paths) == 3
    assert not any(isinstance(v, float) and math.isnan(v) for v in _leaves(data))


def _leaves(value: Any) -> list[Any]:
    if isinstance(value, dict):
        return [x for v in value.values() for x in _leaves(v)]
    if isinstance(value, list):
        return [x for v in value for x in _leaves(v)]
    return [value]


@pytest.fixture
def one_ray_worker(monkeypatch: pytest.MonkeyPatch) -> Any:
    """A local Ray instance of 1 CPU, up for one test: every sweep in it reuses its worker."""
    import logging

    import ray

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    ray.init(
        num_cpus=1, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING
    )
    yield ray
    ray.shutdown()


def test_a_smoke_protocol_run_produces_the_full_table(
    tmp_path: Path, monkeypatch: Any, one_ray_worker: Any
) -> None:
    """Tiny budgets, 2 training seeds: every learned and fixed row of the protocol is filled.

    Smaller still than ``--smoke``'s budgets, and the four sweeps share one Ray instance: its
    worker imports torch and SB3 once, not once per sweep.
    """
    from dzarm.train.cli import main

    # one rollout of 4 arms x 64 steps, one final validation episode, episodes just past the 2 s
    # that the error skips
    tiny = ("timesteps=256", "eval_seeds=[100000]", 'eval_scenarios=["paper"]', "eval_seconds=2.1")
    keys = {t.split("=")[0] for t in tiny}
    settings = [s for s in bm.SMOKE_SETTINGS if s.split("=")[0] not in keys]
    monkeypatch.setattr(bm, "SMOKE_SETTINGS", (*tiny, *settings))
    monkeypatch.setattr(bm, "SMOKE_EVAL_SECONDS", 2.1)
    monkeypatch.chdir(PROTOCOL.parents[1])  # the protocol names its manifests from the root
    out = tmp_path / "bench"
    assert main(["benchmark", "--smoke", "--out", str(out), "--workers", "1"]) == 0
    data = json.loads((out / "benchmark.json").read_text())
    protocol = bm.read_protocol(PROTOCOL)
    labels = [r["label"] for r in data["rows"]]
    assert labels == [r.label for r in protocol.learned] + list(protocol.fixed)
    for row in data["rows"]:
        assert set(row["scenarios"]) == set(protocol.expanded_scenarios), row["label"]
        for entry in row["scenarios"].values():
            assert entry["score"]["mean"] is not None and entry["error"]["mean"] > 0
        if row["kind"] == "learned":
            assert row["seeds"] == 2 and not row["complete"] and row["budget"]["agent_steps"]
    text = (out / "benchmark.md").read_text()
    assert "(incomplete: 2 of 5 seeds)" in text and "oracle (privileged)" in text
    assert (out / "smoke-runs" / "benchmark-ppo" / "cells").is_dir()


def test_the_report_appears_whole_or_not_at_all(tmp_path: Path, monkeypatch: Any) -> None:
    """A Ctrl-C in the plot keeps the earlier report; a report without curves drops the old plot."""
    from dzarm.train import benchmark_report as bmr

    out = tmp_path / "report"
    out.mkdir()
    for name in bmr.REPORT_FILES:
        (out / name).write_text("old")
    (out / "notes.txt").write_text("mine")
    monkeypatch.setattr(bmr, "render_markdown", lambda report, command: "new\n")

    def interrupted(report: Any, path: Path) -> None:
        path.write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(bmr, "plot_curves", interrupted)
    with pytest.raises(KeyboardInterrupt):
        bm.write_report({"rows": []}, out, "dzarm benchmark")
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        **dict.fromkeys(bmr.REPORT_FILES, "old"),
        "notes.txt": "mine",
    }
    monkeypatch.setattr(bmr, "plot_curves", lambda report, path: None)
    assert bm.write_report({"rows": []}, out, "x") == [out / "benchmark.json", out / "benchmark.md"]
    assert sorted(p.name for p in out.iterdir()) == ["benchmark.json", "benchmark.md", "notes.txt"]
