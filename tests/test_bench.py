"""``dzarm bench``: a smoke run at tiny sizes, its markdown, and its one-line flag errors."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from dzarm.eval import bench
from dzarm.eval.cli import build_parser, main, parse_sizes


def _table(md: str, section: str) -> list[list[str]]:
    """The rows (cells, header and separator excluded) of the first table under ``section``."""
    body = md.split(f"\n## {section}", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("|")]
    assert len(rows) >= 3, body
    return [[cell.strip() for cell in row.strip("|").split("|")] for row in rows[2:]]


def test_defaults() -> None:
    args = build_parser().parse_args(["bench"])
    assert args.steps == 20_000 and args.sizes == [1, 16, 256, 4096]
    assert args.arm_steps == 4_000_000 and args.repeats == 3
    assert args.skip_suite is False and args.out == Path("BENCHMARKS.md")
    assert parse_sizes(" 4, 1,4") == [4, 1]
    assert [bench.vector_steps(n, 4_000_000) for n in (1, 16, 256, 4096)] == [
        20_000, 20_000, 15_625, 976
    ]  # fmt: skip
    assert bench.vector_steps(10**6, 1000) == bench.MIN_VECTOR_STEPS


def test_suite_config_is_the_whole_test_set() -> None:
    from dzarm.controllers import CONTROLLERS
    from dzarm.envs import TEST_SET

    analytic = [name for name, entry in CONTROLLERS.items() if not entry.learned]
    assert "hinf" in analytic and "residual" not in analytic
    assert bench.suite_config() == (list(TEST_SET), [0, 1, 2, 3, 4], analytic)


def test_bench_smoke_writes_every_section(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # the real suite takes ~20 s: time one short scenario, one seed, one controller instead
    from dzarm.envs import TEST_SET

    monkeypatch.setattr(bench, "suite_config", lambda: ([TEST_SET[0]], [0], ["hinf"]))
    out = tmp_path / "sub" / "B.md"
    argv = ["bench", "--steps", "300", "--sizes", "1,4096", "--arm-steps", "1000",
            "--repeats", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "dzarm/DeadZoneArm-v0" in printed and "Acrobot-v1" in printed and "ratio" in printed
    assert "test suite: 1 scenarios x 1 seeds x 1 controllers = 1 episodes" in printed
    assert f"wrote {out}" in printed

    md = out.read_text()
    assert md.startswith("# Benchmarks\n")
    assert f"- Command: `{shlex.join(['dzarm', *argv])}`\n" in md
    assert re.search(r"^- Date: \d{4}-\d\d-\d\d \d\d:\d\d UTC$", md, re.M)
    for word in ("Machine:", "cores", "Python", "numpy", "numba", "gymnasium", "[-1, 1] N m"):
        assert word in md, word

    single = _table(md, "Single env (gym.make, default wrappers)")
    assert [row[0] for row in single] == ["dzarm/DeadZoneArm-v0", "Acrobot-v1"]
    arm, acrobot = float(single[0][1]), float(single[1][1])
    assert arm > 0 and acrobot > 0 and float(single[0][2]) == pytest.approx(arm / acrobot, 0.01)
    assert single[0][3].startswith(">= 2x") and single[0][4] in ("yes", "no")
    assert (single[0][4] == "yes") == (arm / acrobot >= 2.0)

    vector = _table(md, "Vector env")
    assert [int(row[0]) for row in vector] == [1, 4096]
    assert [int(row[1]) for row in vector] == [1000, 200]  # 1000 / N, at least 200 steps
    for row in vector:
        assert float(row[2]) > 0 and float(row[3]) > 0
    assert vector[0][4:] == ["", ""]
    assert vector[1][4] == "closed loop >= 2000000" and vector[1][5] in ("yes", "no")
    assert (vector[1][5] == "yes") == (float(vector[1][3]) >= 2e6)

    suite = _table(md, "Test-suite evaluation")
    assert [int(cell) for cell in suite[0][:4]] == [1, 1, 1, 1]
    assert float(suite[0][4]) > 0 and suite[0][5] == "<= 30 s" and suite[0][6] == "yes"


def test_skip_suite_still_writes_the_section(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_suite() -> None:
        raise AssertionError("the suite ran despite --skip-suite")

    monkeypatch.setattr(bench, "time_test_suite", no_suite)
    out = tmp_path / "B.md"
    argv = ["bench", "--steps", "200", "--sizes", "2", "--arm-steps", "1",
            "--repeats", "1", "--skip-suite", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "test suite: skipped" in capsys.readouterr().out
    md = out.read_text()
    assert "## Test-suite evaluation\n\nSkipped (--skip-suite)." in md
    assert "not measured here" in md  # no N = 4096 row, so no closed-loop verdict


@pytest.mark.parametrize(
    ("flags", "expect"),
    [
        (["--sizes", "x"], "bad sizes 'x'"),
        (["--sizes", "1,0"], "bad sizes '1,0'"),
        (["--sizes", ""], "bad sizes ''"),
        (["--steps", "0"], "integer >= 1"),
        (["--arm-steps", "lots"], "integer >= 1"),
        (["--repeats", "-1"], "integer >= 1"),
        (["--out"], "expected one argument"),
        (["--bogus"], "unrecognized arguments"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    flags: list[str], expect: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", *flags])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1, captured.err
    assert captured.err.startswith("dzarm") and ": error: " in captured.err
    assert expect in captured.err


def test_out_must_not_be_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "is a folder" in err
