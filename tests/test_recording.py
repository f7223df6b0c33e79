"""The Rerun sink: read the .rrd back and compare it with the harness arrays."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from dzarm.eval.harness import Evaluation, run_episode
from dzarm.eval.recording import CHUNK_ROWS, recording_id, write_recording
from dzarm.train.cli import main

SECONDS = 0.6  # 1200 steps: more than two CHUNK_ROWS chunks


@pytest.fixture(scope="module")
def evaluation() -> Evaluation:
    episodes = [run_episode(c, "paper", 0, seconds=SECONDS) for c in ("hinf", "case1")]
    return Evaluation(episodes, {"controllers": ["hinf", "case1"], "seconds": SECONDS})


@pytest.fixture(scope="module")
def rrd(evaluation: Evaluation, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_recording(evaluation, tmp_path_factory.mktemp("rec") / "run.rrd", full_rate=True)


DT_NS = 500_000  # the 0.5 ms control period [ns]


def read_columns(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per entity: each data column and 'step' (sim_time / dt), in time order over chunks."""
    out: dict[str, dict[str, list]] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream().to_chunks():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name.startswith("rerun.controls"):
                continue
            column = batch.column(name)
            if name == "sim_time":
                column = column.cast("int64")  # nanoseconds
            cols.setdefault(name, []).append(column.to_pylist())
    result: dict[str, dict[str, np.ndarray]] = {}
    for entity, cols in out.items():
        cols["step"] = [[t // DT_NS for t in part] for part in cols["sim_time"]]
        order = np.argsort(np.concatenate(cols["step"]), kind="stable")
        result[entity] = {}
        for name, parts in cols.items():
            flat = [v for part in parts for v in part]
            result[entity][name] = np.asarray(flat, dtype=object)[order]
    return result


def static_entities(path: Path) -> set[str]:
    return {
        c.entity_path for c in rr.chunk.RrdReader(str(path)).stream().to_chunks() if c.is_static
    }


def as_float(values: np.ndarray) -> np.ndarray:
    return np.array([np.asarray(v, dtype=np.float64) for v in values])


def test_entities_exist(rrd: Path) -> None:
    cols = read_columns(rrd)
    for c in ("hinf", "case1"):
        base = f"/paper/{c}"
        for leaf in ("arm", "trail", "theta", "reward", "estimates/e_beta"):
            assert f"{base}/{leaf}" in cols
        for j in (1, 2):
            for q in ("error", "torque"):
                assert f"{base}/{q}/joint{j}" in cols
    assert "/paper/hinf/estimates/beta_a" in cols
    assert "/paper/case1/estimates/beta_a" not in cols  # case 1 has no input-gain estimate
    assert {"/paper/reference/tip", "/paper/reference/theta_d"} <= set(cols)
    assert {"/paper/hinf/info", "/paper/case1/info"} <= static_entities(rrd)


def test_row_counts_and_timelines(rrd: Path, evaluation: Evaluation) -> None:
    cols = read_columns(rrd)
    n = len(evaluation.episodes[0].t)
    assert n == round(SECONDS / 5e-4) > 2 * CHUNK_ROWS
    for entity, data in cols.items():
        if entity.endswith("/trail"):
            continue
        assert len(data["step"]) == n, entity
        assert np.array_equal(data["step"].astype(int), np.arange(n))
        assert np.array_equal(data["sim_time"].astype(np.int64), np.arange(n) * 500_000)  # ns
    trail = cols["/paper/hinf/trail"]["step"].astype(int)
    assert np.array_equal(trail, np.arange(0, n, 40))  # re-logged every 20 ms


def test_one_timeline_and_no_wall_clock(rrd: Path) -> None:
    for chunk in rr.chunk.RrdReader(str(rrd)).stream().to_chunks():
        assert chunk.is_static or list(chunk.timeline_names) == ["sim_time"]
        assert not chunk.entity_path.startswith("/__properties")


def test_values_equal_harness_arrays(rrd: Path, evaluation: Evaluation) -> None:
    cols = read_columns(rrd)
    for ep in evaluation.episodes:
        base = f"/paper/{ep.controller}"

        def scalars(path: str) -> np.ndarray:
            return as_float(cols[path]["Scalars:scalars"])

        for j in range(2):
            joint = f"joint{j + 1}"
            assert np.array_equal(scalars(f"{base}/error/{joint}")[:, 0], ep.error[:, j])
            torque = scalars(f"{base}/torque/{joint}")
            assert np.array_equal(torque[:, 0], ep.torque[:, j])  # commanded
            assert np.array_equal(torque[:, 1], ep.applied_torque[:, j])  # after the dead-zone
        assert np.array_equal(scalars(f"{base}/theta"), ep.theta)  # joints 1 and 2
        assert np.array_equal(scalars(f"{base}/reward")[:, 0], ep.reward)
        for key, values in ep.estimates.items():
            assert np.array_equal(scalars(f"{base}/estimates/{key}"), values)
        arm = as_float(cols[f"{base}/arm"]["LineStrips2D:strips"])[:, 0]
        assert arm.shape == (len(ep.t), 3, 2)
        assert np.array_equal(arm[:, 2], ep.tip.astype(np.float32).astype(np.float64))
        assert np.all(arm[:, 0] == 0.0)
        assert np.allclose(np.hypot(*arm[:, 1].T), ep.truth.arm.l1, atol=1e-6)
    ref = evaluation.episodes[0]
    theta_d = as_float(cols["/paper/reference/theta_d"]["Scalars:scalars"])
    assert np.array_equal(theta_d, ref.theta_d)


def test_the_dead_zone_is_visible(rrd: Path) -> None:
    """Applied torque is zero exactly where |commanded| sits inside the dead band."""
    cols = read_columns(rrd)
    torque = as_float(cols["/paper/hinf/torque/joint2"]["Scalars:scalars"])
    cmd, applied = torque[:, 0], torque[:, 1]
    inside = (cmd > -0.5) & (cmd < 0.5)
    assert inside.any() and (~inside).any()
    assert np.all(applied[inside] == 0.0)
    assert np.all(applied[~inside] != 0.0)


def test_rerun_verify_passes(rrd: Path) -> None:
    rerun = Path(sys.executable).parent / "rerun"
    cmd = [str(rerun)] if rerun.exists() else [sys.executable, "-m", "rerun"]
    proc = subprocess.run(
        [*cmd, "rrd", "verify", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
        env=os.environ.copy(),
    )
    assert proc.returncode == 0, proc.stderr
    assert "verified without error" in proc.stdout + proc.stderr


def test_deterministic_content(evaluation: Evaluation, tmp_path: Path) -> None:
    a = write_recording(evaluation, tmp_path / "a.rrd")
    b = write_recording(evaluation, tmp_path / "b.rrd")
    ca, cb = read_columns(a), read_columns(b)
    assert ca.keys() == cb.keys()
    for entity in ca:
        for name in ca[entity]:
            assert ca[entity][name].tolist() == cb[entity][name].tolist(), (entity, name)
    ids = {s.recording_id for s in rr.chunk.RrdReader(str(a)).recordings()}
    assert ids == {recording_id(evaluation)}


def test_decimation(evaluation: Evaluation, tmp_path: Path) -> None:
    path = write_recording(evaluation, tmp_path / "dec.rrd", decimate=7)
    cols = read_columns(path)
    n = len(evaluation.episodes[0].t)
    steps = cols["/paper/hinf/error/joint1"]["step"].astype(int)
    assert np.array_equal(steps, np.arange(0, n, 7))
    values = as_float(cols["/paper/hinf/error/joint1"]["Scalars:scalars"])[:, 0]
    assert np.array_equal(values, evaluation.episodes[0].error[::7, 0])
    with pytest.raises(ValueError, match="decimate"):
        write_recording(evaluation, tmp_path / "bad.rrd", decimate=0)


def test_several_seeds_get_seed_paths(tmp_path: Path) -> None:
    episodes = [run_episode("case1", "sensor-noise", s, seconds=0.05) for s in (0, 1)]
    path = write_recording(Evaluation(episodes, {"seeds": [0, 1]}), tmp_path / "s.rrd")
    cols = read_columns(path)
    assert "/sensor-noise/case1/seed0/error/joint1" in cols
    assert "/sensor-noise/case1/seed1/error/joint1" in cols


def test_blueprint_is_in_the_file(rrd: Path) -> None:
    assert rr.chunk.RrdReader(str(rrd)).blueprints()


def test_cli_writes_recording_by_default(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["eval", "--controllers", "case1", "--no-plots", "--out", str(out)]) == 0
    assert (out / "episodes.rrd").stat().st_size > 0
    custom = tmp_path / "custom.rrd"
    args = ["eval", "--controllers", "case1", "--no-plots", "--out", str(tmp_path / "o2")]
    assert main([*args, "--rerun", str(custom)]) == 0
    assert custom.exists() and not (tmp_path / "o2" / "episodes.rrd").exists()
    assert (
        main(
            [
                "eval",
                "--controllers",
                "case1",
                "--no-plots",
                "--no-rerun",
                "--out",
                str(tmp_path / "o3"),
            ]
        )
        == 0
    )
    assert not (tmp_path / "o3" / "episodes.rrd").exists()


def test_view_without_display_explains(
    rrd: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(rrd)]) == 1
    err = capsys.readouterr().err
    assert "no display" in err and f"rerun {rrd}" in err and "--web" in err
    assert main(["view", str(rrd.parent / "missing.rrd")]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_custom_scenario_goes_through_evaluate_report_and_recording(tmp_path: Path) -> None:
    """A Scenario object that is in no registry: evaluated, tabulated, written and recorded."""
    from dataclasses import replace

    from dzarm.envs import SCENARIOS, get_scenario
    from dzarm.eval.harness import evaluate
    from dzarm.eval.report import format_table, to_json_dict

    custom = replace(
        SCENARIOS["payload"], name="my-payload", description="mine", episode_seconds=2.5
    )
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("my-payload")
    ev = evaluate(["hinf", "case1"], [custom], [0])
    assert ev.scenarios == ["my-payload"] and all(e.scenario is custom for e in ev.episodes)
    assert "my-payload" in format_table(ev)
    assert {row["scenario"] for row in to_json_dict(ev)["summary"]} == {"my-payload"}
    path = write_recording(ev, tmp_path / "custom.rrd")
    columns = read_columns(path)
    assert "/my-payload/hinf/error/joint1" in columns
    info = [
        c
        for c in rr.chunk.RrdReader(str(path)).stream().to_chunks()
        if c.entity_path == "/my-payload/case1/info"
    ]
    assert info, "the static info document of the custom scenario"
    text = str(info[0].to_record_batch().to_pylist())
    assert '"description": "mine"' in text and '"episode_seconds": 2.5' in text


def test_default_recording_is_at_display_rate_with_full_rate_edges(tmp_path: Path) -> None:
    """5 ms samples; errors and torques also at every 0.5 ms step in the first and last
    0.5 s; --rerun-full-rate: all."""
    from dzarm.eval.recording import logged_steps

    ep = run_episode("case1", "paper", 0, seconds=3.0)  # 6000 steps
    keep = logged_steps(len(ep.t), ep.control_period)
    assert np.array_equal(keep[:1000], np.arange(1000)) and np.array_equal(
        keep[-1000:], np.arange(5000, 6000)
    )
    middle = keep[(keep >= 1000) & (keep < 5000)]
    assert np.array_equal(middle, np.arange(1000, 5000, 10))
    display = logged_steps(len(ep.t), ep.control_period, edges=False)
    assert np.array_equal(display, np.arange(0, 6000, 10))
    ev = Evaluation([ep], {"test": "rate"})
    cols = read_columns(write_recording(ev, tmp_path / "display.rrd"))
    for entity in ("error/joint1", "torque/joint2"):
        steps = cols[f"/paper/case1/{entity}"]["step"].astype(int)
        assert np.array_equal(steps, keep), entity
    for entity in ("theta", "arm", "reward", "estimates/e_beta"):
        steps = cols[f"/paper/case1/{entity}"]["step"].astype(int)
        assert np.array_equal(steps, display), entity
    values = as_float(cols["/paper/case1/error/joint1"]["Scalars:scalars"])[:, 0]
    assert np.array_equal(values, ep.error[keep, 0])  # the logged samples are exact
    full = read_columns(write_recording(ev, tmp_path / "full.rrd", full_rate=True))
    assert len(full["/paper/case1/error/joint1"]["step"]) == 6000
    info = [
        c
        for c in rr.chunk.RrdReader(str(tmp_path / "display.rrd")).stream().to_chunks()
        if c.entity_path == "/paper/case1/info"
    ]
    assert "one sample per 0.005 s" in str(info[0].to_record_batch().to_pylist())


def test_display_rate_recording_is_a_fraction_of_full_rate(tmp_path: Path) -> None:
    """A 10 s episode: the display-rate file is under 1 MB, more than 5x smaller than full rate
    (measured: 0.98 MB against 6.6 MB)."""
    ev = Evaluation([run_episode("hinf-proj", "paper", 0)], {"test": "size"})
    display = write_recording(ev, tmp_path / "display.rrd").stat().st_size
    full = write_recording(ev, tmp_path / "full.rrd", full_rate=True).stat().st_size
    assert display < 1_000_000 and 5 * display < full, (display, full)


def test_reference_spans_the_longest_episode_of_its_scenario(tmp_path: Path) -> None:
    """The first controller's episode ends early (a shorter run stands in for a divergence):
    the scenario's reference still covers the longest episode."""
    short = run_episode("hinf", "paper", 0, seconds=0.3)
    long = run_episode("case1", "paper", 0, seconds=0.6)
    ev = Evaluation([short, long], {"test": "reference"})
    cols = read_columns(write_recording(ev, tmp_path / "ref.rrd", full_rate=True))
    steps = cols["/paper/reference/theta_d"]["step"].astype(int)
    assert np.array_equal(steps, np.arange(len(long.t)))
