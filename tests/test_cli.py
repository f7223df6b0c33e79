"""The ``dzarm`` command line: ``dzarm eval``, its parsers and its one-line errors."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from dzarm.controllers import CONTROLLERS
from dzarm.envs import SCENARIOS, TEST_SET
from dzarm.train.cli import (
    DEFAULT_CONTROLLERS,
    build_parser,
    controller_list,
    main,
    parse_seeds,
    scenario_list,
)

FIGURES = (
    "fig3_reference.png",
    "fig4_error_link1.png",
    "fig5_error_link2.png",
    "fig6_tip.png",
    "fig7_torque_link1.png",
    "fig8_torque_link2.png",
    "fig_period_link2.png",
    "overview.png",
    "rms_errors.png",
)


def _console_script() -> list[str]:
    script = Path(sys.executable).with_name("dzarm")
    return [str(script)] if script.exists() else [sys.executable, "-m", "dzarm.train.cli"]


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [*_console_script(), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


# --- parsers -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "seeds"),
    [("0", [0]), ("0,1,2", [0, 1, 2]), ("0-4", [0, 1, 2, 3, 4]), ("0-2,7", [0, 1, 2, 7]),
     (" 3 , 1 ", [3, 1]), ("1,1,0-1", [1, 0]), ("5-5", [5])],
)  # fmt: skip
def test_parse_seeds(text: str, seeds: list[int]) -> None:
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["a", "3-1", "", "-1", "1,", "0-x", "1.5", "-2-3"])
def test_parse_seeds_rejects_bad_input(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="seeds"):
        parse_seeds(text)


def test_scenario_sets_expand() -> None:
    assert scenario_list("test") == list(TEST_SET)
    assert len(TEST_SET) > 0 and all(name.startswith("test-") for name in TEST_SET)
    assert scenario_list("all") == list(SCENARIOS)
    assert scenario_list("paper,test") == ["paper", *TEST_SET]
    assert scenario_list("paper, long,paper") == ["paper", "long"]  # stripped, de-duplicated
    with pytest.raises(argparse.ArgumentTypeError, match="valid: paper"):
        scenario_list("paper,nope")
    with pytest.raises(argparse.ArgumentTypeError, match="empty"):
        scenario_list("paper,,long")


def test_controller_names() -> None:
    assert controller_list("hinf,case1+v") == ["hinf", "case1+v"]
    with pytest.raises(
        argparse.ArgumentTypeError, match=re.escape("valid: " + ", ".join(CONTROLLERS))
    ):
        controller_list("nope")


def test_defaults_are_the_paper_comparison() -> None:
    args = build_parser().parse_args(["eval"])
    assert args.scenarios == ["paper"] and args.seeds == [0]
    paper = ["hinf", "case1", "case1+v", "hinf-proj"]  # the paper's comparison and ablation
    assert args.controllers == list(DEFAULT_CONTROLLERS) == [*paper, "hinf+dzi", "residual"]
    assert set(DEFAULT_CONTROLLERS) <= set(CONTROLLERS)
    assert args.out == Path("results") and args.no_plots is False and args.control_period is None


# --- dzarm eval --------------------------------------------------------------------------


def test_eval_in_process_writes_json_and_markdown(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main(["eval", "--controllers", "hinf,case1", "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    assert "RMS e1 [mrad]" in lines[0] and "diverged" in lines[0]
    assert any(line.startswith("paper") and " hinf " in line for line in lines)
    assert any(line.startswith("paper") and " case1 " in line for line in lines)
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["controllers"] == ["hinf", "case1"]
    assert [(e["controller"], e["scenario"], e["diverged"]) for e in doc["episodes"]] == [
        ("hinf", "paper", False),
        ("case1", "paper", False),
    ]
    md = (out / "results.md").read_text().splitlines()
    assert md[0].startswith("| scenario | controller |") and "| score |" in md[0]
    rows = [line.split(" | ")[1] for line in md[2:] if line.startswith("| paper |")]
    assert rows == ["hinf", "case1", "oracle (privileged, anchor)"]  # the score's upper anchor
    assert "PRIVILEGED" in md[-1]
    assert not list(out.glob("*.png"))


def test_eval_in_process_writes_the_figures(tmp_path: Path, capsys) -> None:
    out = tmp_path / "figs"
    json_path = tmp_path / "elsewhere" / "r.json"
    assert (
        main(["eval", "--controllers", "case1", "--out", str(out), "--json", str(json_path)]) == 0
    )
    assert "wrote figures" in capsys.readouterr().out
    assert json.loads(json_path.read_text())["version"] == 3
    assert not (out / "results.json").exists() and (out / "results.md").exists()
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert len(data) > 1000 and data.startswith(b"\x89PNG"), name


def test_console_script_runs_in_a_subprocess(tmp_path: Path) -> None:
    proc = _run(["eval", "--controllers", "hinf", "--out", "res", "--no-plots"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "RMS e1 [mrad]" in proc.stdout and "hinf" in proc.stdout
    assert "Traceback" not in proc.stderr
    doc = json.loads((tmp_path / "res" / "results.json").read_text())
    assert doc["summary"][0]["controller"] == "hinf" and doc["summary"][0]["n_diverged"] == 0
    assert (tmp_path / "res" / "results.md").exists()


@pytest.mark.parametrize(
    ("flags", "expect"),
    [
        (["--scenarios", "nope"], ["'nope'", "valid:", *SCENARIOS, "test", "all"]),
        (["--controllers", "nope"], ["'nope'", "valid:", *CONTROLLERS]),
        (["--seeds", "x"], ["bad seeds 'x'"]),
        (["--seeds", "3-1"], ["bad seeds"]),
        (["--control-period", "-1"], ["positive"]),
        (["--bogus"], ["unrecognized arguments"]),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    tmp_path: Path, flags: list[str], expect: list[str]
) -> None:
    proc = _run(["eval", "--out", "res", "--no-plots", *flags], tmp_path)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("dzarm") and ": error: " in proc.stderr
    for text in expect:
        assert text in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not (tmp_path / "res").exists()


def test_flags_without_a_subcommand_exit_2() -> None:
    """``dzarm`` alone prints help (test_bare_dzarm_prints_help...); a flag alone is an error."""
    with pytest.raises(SystemExit) as exc:
        main(["--bogus"])
    assert exc.value.code == 2


def test_the_paper_table_is_what_the_documented_command_prints(tmp_path) -> None:
    """docs/paper/results.md (the table of docs/results.md and of the README's claims) is what
    a fresh `dzarm eval`, the documented command here without plots, prints: exactly.

    Exactly, at any thread count and on any x86-64 CPU with FMA and AVX2 (glibc then picks the
    same libm variants): the simulator and the laws are float64 numba kernels without
    fastmath, and the learned rows run the float64 policy kernel, not torch. On a CPU without
    FMA, hinf+dzi's row moves in its fourth digit (libm's tanh) while the others hold
    (docs/reproducibility.md; tests/test_reproducibility.py). A difference here means the code
    computes other numbers than when the table was made. That the pages show this file is
    tests/test_readme.py's check of the generated blocks.
    """
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    committed = (root / "docs/paper/results.md").read_text().strip()
    assert main(["eval", "--out", str(tmp_path), "--no-plots", "--no-rerun"]) == 0
    fresh = (tmp_path / "results.md").read_text().strip()
    changed = sorted(set(fresh.splitlines()) ^ set(committed.splitlines()))
    assert fresh == committed, (
        "this code prints other numbers than docs/paper/results.md, which holds on any CPU "
        "(docs/reproducibility.md): find which change moved them; only if it is meant to, "
        "regenerate with `python scripts/results.py` and `python scripts/update_docs.py`. "
        f"Rows that differ: {changed}"
    )


def test_ctrl_c_during_eval_is_one_line_and_keeps_old_results(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import dzarm.eval.harness as harness

    out = tmp_path / "res"
    out.mkdir()
    (out / "results.json").write_text('{"old": true}')

    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(harness, "evaluate", interrupted)
    assert main(["eval", "--controllers", "case1", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and "%|" not in line]
    assert lines == [
        f"dzarm eval: interrupted; it wrote nothing, and {out} holds what it held before"
    ]
    assert json.loads((out / "results.json").read_text()) == {"old": True}


def test_view_web_serves_on_localhost_unless_told(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dzarm.eval.viewer as viewer

    rrd = tmp_path / "x.rrd"
    rrd.write_bytes(b"")
    calls: list[list[str]] = []
    monkeypatch.setattr(viewer.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert main(["view", str(rrd), "--web"]) == 0
    assert main(["view", str(rrd), "--web", "--bind", "0.0.0.0"]) == 0
    assert [c[1:4] for c in calls] == [
        ["--serve-web", "--bind", "127.0.0.1"],
        ["--serve-web", "--bind", "0.0.0.0"],
    ]


def test_bare_dzarm_prints_help_and_version_is_the_package_version(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from importlib.metadata import version

    assert main([]) == 0
    out = capsys.readouterr().out
    assert "usage: dzarm" in out and "eval" in out and "train" in out
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"dzarm {version('deadzone-arm')}"


def test_progress_is_plain_lines_when_not_a_terminal() -> None:
    import io

    from dzarm.eval.progress import LineProgress, progress

    log = io.StringIO()
    bar = progress(20_000, "paper x 1", stream=log)
    assert isinstance(bar, LineProgress)
    with bar:
        for _ in range(40):
            bar.update(500)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 10
    assert lines[0] == "paper x 1:  10% (2.0k/20.0k step)"
    assert lines[-1] == "paper x 1: 100% (20.0k/20.0k step)"


def test_eval_in_a_log_prints_progress_lines_for_steps_figures_and_recording(
    tmp_path: Path,
) -> None:
    proc = _run(["eval", "--controllers", "case1", "--out", "res"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr
    steps = "1 scenario(s) x 1 (+1 anchors) x 1 seed(s): 100%"  # case1 asked, oracle added
    for what in (steps, "figures: 100%", "recording: 100%"):
        assert what in proc.stderr, proc.stderr


def test_a_second_run_leaves_no_stale_output_and_keeps_foreign_files(tmp_path: Path) -> None:
    """The run-folder rule: a run removes what the last run wrote and it did not; no more."""
    from dzarm.eval.files import MANIFEST

    out = tmp_path / "res"
    first = [
        "eval",
        "--controllers",
        "case1",
        "--scenarios",
        "paper,payload",
        "--out",
        str(out),
        "--no-rerun",
    ]
    assert main(first) == 0
    assert (out / "paper" / "overview.png").is_file() and (
        out / "payload" / "fig3_reference.png"
    ).is_file()
    (out / "notes.txt").write_text("mine")
    (out / "paper" / "my-plot.png").write_bytes(b"mine")
    assert main(["eval", "--controllers", "case1", "--out", str(out)]) == 0
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert not (out / "payload").exists()  # only its figures were there: folder removed too
    assert "paper/my-plot.png" in files and "notes.txt" in files  # never ours: kept
    assert not [f for f in files if f.startswith("paper/") and f != "paper/my-plot.png"]
    assert {"overview.png", "results.json", "results.md", "episodes.rrd", MANIFEST} <= set(files)
    listed = json.loads((out / MANIFEST).read_text())["files"]
    assert "notes.txt" not in listed and "episodes.rrd" in listed and "overview.png" in listed


# --- a run's outputs appear together or not at all -------------------------------------------

LATER = ["eval", "--controllers", "case1", "--no-score", "--seeds", "1"]
"""The interrupted run: seed 1 after the earlier run's seed 0, so a mix would show."""


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def earlier_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    """A complete earlier run (figures, recording, manifest) and the later run's evaluation."""
    from dzarm.eval.harness import evaluate

    out = tmp_path_factory.mktemp("earlier") / "res"
    assert main(["eval", "--controllers", "case1", "--no-score", "--out", str(out)]) == 0
    return out, evaluate(["case1"], ["paper"], [1])


def _interrupted(*args: Any, **kwargs: Any) -> None:
    raise KeyboardInterrupt


def _interrupt_after_writing(path_arg: int) -> Any:
    """A writer that writes half its file (argument ``path_arg``), then gets a Ctrl-C."""

    def writer(*args: Any, **kwargs: Any) -> None:
        path = Path(args[path_arg])
        target = path / "fig3_reference.png" if path.is_dir() else path
        target.write_bytes(b"half")
        raise KeyboardInterrupt

    return writer


@pytest.mark.parametrize(
    ("where", "flags"),
    [("simulation", []), ("json", []), ("figures", []), ("recording", ["--no-plots"])],
)
def test_ctrl_c_at_any_point_leaves_the_earlier_run_whole(
    earlier_run: tuple[Path, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    where: str,
    flags: list[str],
) -> None:
    import shutil

    import dzarm.eval.figures as figures
    import dzarm.eval.harness as harness
    import dzarm.eval.recording as recording
    import dzarm.eval.report as report

    out = tmp_path / "res"
    shutil.copytree(earlier_run[0], out)
    (out / "notes.txt").write_text("mine")
    before = _tree(out)
    assert {"results.json", "episodes.rrd", "overview.png", ".dzarm-outputs.json"} <= set(before)
    if where == "simulation":
        monkeypatch.setattr(harness, "evaluate", _interrupted)
    else:
        monkeypatch.setattr(harness, "evaluate", lambda *a, **k: earlier_run[1])
        module, name, arg = {
            "json": (report, "write_json", 1),
            "figures": (figures, "paper_figures", 2),
            "recording": (recording, "write_recording", 1),
        }[where]
        monkeypatch.setattr(module, name, _interrupt_after_writing(arg))
    capsys.readouterr()
    assert main([*LATER, "--out", str(out), *flags]) == 130
    lines = [
        line for line in capsys.readouterr().err.splitlines() if line.strip() and "%" not in line
    ]
    assert lines == [
        f"dzarm eval: interrupted; it wrote nothing, and {out} holds what it held before"
    ]
    assert _tree(out) == before  # byte for byte, and no staging folder left
    hidden = [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert hidden == [".dzarm-outputs.json"]


def test_a_killed_runs_staging_is_never_read_as_results(
    earlier_run: tuple[Path, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    import dzarm.eval.harness as harness
    from dzarm.eval.files import STAGING_PREFIX

    out = tmp_path / "res"
    shutil.copytree(earlier_run[0], out)
    left = out / (STAGING_PREFIX + "killed") / "files"
    left.mkdir(parents=True)
    (left / "results.json").write_text("half")  # a killed run, no commit journal
    monkeypatch.setattr(harness, "evaluate", lambda *a, **k: earlier_run[1])
    assert main([*LATER, "--out", str(out), "--no-plots", "--no-rerun"]) == 0
    assert not (out / (STAGING_PREFIX + "killed")).exists()
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["seeds"] == [1] and not (out / "episodes.rrd").exists()
    assert not (out / "overview.png").exists()  # the earlier run's; this one made none


# --- the preflight: each bad output path is one line, before any work ------------------------


def _no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every subcommand's work fail loudly: a preflight must stop before it."""
    import dzarm.eval.harness as harness
    import dzarm.eval.speed as speed
    import dzarm.train.benchmark as benchmark
    import dzarm.train.sweep as sweep
    import dzarm.train.train as train

    def ran(*args: object, **kwargs: object) -> None:
        raise AssertionError("the work ran before the preflight refused the path")

    for module, name in (
        (harness, "evaluate"),
        (speed, "measure"),
        (sweep, "run_sweep"),
        (benchmark, "run_benchmark"),
        (train, "train"),
    ):
        monkeypatch.setattr(module, name, ran)


def _one_error_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, (argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"dzarm {argv[0]}: error: "), lines[0]
    return lines[0]


UNWRITABLE = [
    (["eval", "--out", "/proc/no/such"], "cannot create '/proc/no'"),
    (["eval", "--out", "/sys/x"], "cannot create '/sys/x'"),
    (["eval", "--json", "/proc/r.json"], "cannot write in it"),
    (["eval", "--rerun", "/sys/x.rrd"], "cannot write in it"),
    (["speed", "--out", "/sys/x/B.md"], "cannot create '/sys/x'"),
    (["benchmark", "--out", "/proc/no/such"], "cannot create '/proc/no'"),
    (["sweep", "--grid", "seed=0", "--out", "/sys/x"], "cannot create '/sys/x'"),
    (["train", "--out", "/sys/x"], "cannot create '/sys/x'"),
]


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs Linux's /proc and /sys")
@pytest.mark.parametrize(("argv", "reason"), UNWRITABLE, ids=[" ".join(a) for a, _ in UNWRITABLE])
def test_an_unwritable_output_is_one_line_before_any_work(
    argv: list[str],
    reason: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """/proc and /sys refuse root too: a probe file, not os.access, tells."""
    import time

    _no_work(monkeypatch)
    monkeypatch.chdir(tmp_path)
    began = time.perf_counter()
    assert reason in _one_error_line(argv, capsys)
    assert time.perf_counter() - began < 1.0  # the modules are imported: the preflight alone
    assert not any(tmp_path.iterdir())  # the probes made nothing that stayed


COLLIDING = [
    (["--out", "D", "--json", "D/results.md"], "would overwrite results.md"),
    (["--out", "D", "--json", "D/.dzarm-outputs.json"], "dzarm's own .dzarm-outputs.json"),
    (["--out", "D", "--rerun", "D/.dzarm-outputs.json"], "dzarm's own .dzarm-outputs.json"),
    (["--out", "D", "--rerun", "D/results.json"], "--rerun 'D/results.json' would overwrite"),
    (["--out", "D", "--rerun", "D/results.md"], "would overwrite results.md"),
    (["--json", "x.json", "--rerun", "x.json"], "would overwrite --json"),
    (["--out", "D", "--json", "D"], "is the output folder"),
    (["--out", "D", "--json", "D/overview.png"], "overwritten by a figure"),
    (["--out", "D", "--scenarios", "paper,long", "--json", "D/long"], "scenario 'long'"),
]


@pytest.mark.parametrize(("flags", "reason"), COLLIDING, ids=[" ".join(f) for f, _ in COLLIDING])
def test_outputs_that_would_overwrite_each_other_are_refused(
    flags: list[str],
    reason: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _no_work(monkeypatch)
    monkeypatch.chdir(tmp_path)
    assert reason in _one_error_line(["eval", "--controllers", "case1", *flags], capsys)
    assert not any(tmp_path.iterdir())


def test_other_subcommands_refuse_colliding_outputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _no_work(monkeypatch)
    root = Path(__file__).resolve().parent.parent
    monkeypatch.chdir(root)  # the protocol names its manifests from the root
    png = str(tmp_path / "B.png")
    assert "would overwrite the plot" in _one_error_line(["speed", "--out", png], capsys)
    assert "sweep folder of learned row" in _one_error_line(
        ["benchmark", "--out", "runs/benchmark-ppo"], capsys
    )


EMPTY = [["eval", "--out", ""], ["eval", "--json", ""], ["eval", "--rerun", " "],
         ["speed", "--out", ""], ["benchmark", "--out", ""], ["sweep", "x.toml", "--out", ""],
         ["train", "--out", ""]]  # fmt: skip


@pytest.mark.parametrize("argv", EMPTY, ids=[" ".join(map(repr, a)) for a in EMPTY])
def test_an_empty_output_path_is_refused(
    argv: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--out ""`` meant the current folder; now it is an error."""
    _no_work(monkeypatch)
    monkeypatch.chdir(tmp_path)
    line = _one_error_line(argv, capsys)
    assert "empty" in line or "must be a folder path, got ''" in line
    assert not any(tmp_path.iterdir())
