"""``dzarm speed``: the roofline kernel's physics, the targets, a tiny run, and flag errors."""

from __future__ import annotations

import hashlib
import re
import shlex
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dzarm.eval import speed, speed_envs, speed_report, speed_settings, speed_suite
from dzarm.eval.roofline import PlantArrays, torque_table
from dzarm.train.cli import build_parser, main, parse_sizes

TRACKED = Path(__file__).resolve().parent.parent / "docs" / "speed.md"
TINY = [
    "--steps",
    "200",
    "--resets",
    "20",
    "--sizes",
    "1,8",
    "--arm-steps",
    "1000",
    "--repeats",
    "1",
    "--skip-train",
]


def _table(md: str, section: str) -> list[list[str]]:
    """The rows (cells, header and separator excluded) of the first table under ``section``."""
    body = md.split(f"\n## {section}", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("|")]
    assert len(rows) >= 3, body
    return [[cell.strip() for cell in row.strip("|").split("|")] for row in rows[2:]]


def _number(cell: str) -> float:
    return float(cell.replace(",", "").rstrip("%x s/"))


def test_defaults() -> None:
    args = build_parser().parse_args(["speed"])
    assert args.out == Path("results/SPEED.md") == speed.DEFAULT_OUT
    assert args.sizes == [1, 4, 16, 64, 256, 1024, 4096, 16384]
    assert (args.steps, args.resets, args.arm_steps, args.repeats) == (10_000, 10_000, 10**6, 3)
    assert args.train_rollouts == 1 and not args.skip_suite and not args.skip_train
    assert parse_sizes(" 4, 1,4") == [4, 1]
    assert [speed.vector_steps(n, 10**6) for n in (1, 256, 16384)] == [2000, 2000, 61]
    assert speed.vector_steps(10**6, 1000) == speed.MIN_VECTOR_STEPS
    assert [speed.kernel_steps(n, 10**6) for n in (1, 16, 10**7)] == [200_000, 62_500, 10]
    assert speed.plot_path(Path("a/B.md")) == Path("a/B.png")


KERNEL_CASES = [("paper", 1), ("wide-deadzone", 1), ("weak-actuator", 3), ("payload", 2)]


@pytest.mark.parametrize(("scenario", "substeps"), KERNEL_CASES)
def test_roofline_kernel_matches_arm_batch(scenario: str, substeps: int) -> None:
    """Same torques, same arms: the plant kernel and ArmBatch give the same states."""
    from dzarm.envs.arm_env import resolve_scenario
    from dzarm.envs.batch import ArmBatch
    from dzarm.envs.observation import DTHETA, DTHETA_D, THETA, THETA_D

    n, steps = 6, 300
    sim = ArmBatch(n, resolve_scenario(scenario, None, substeps))
    sim.restart(range(n), [10 + i for i in range(n)])
    arrays = PlantArrays.from_batch(sim)
    assert arrays.substeps == substeps
    # +-3 N m: through and beyond the dead-zone, far inside the torque limit
    torque = np.random.default_rng(1).uniform(-3.0, 3.0, (n, steps, 2))
    expected = np.zeros(n)
    for k in range(steps):
        sim.step(np.ascontiguousarray(torque[:, k]))
        e = sim.obs[:, THETA : THETA + 2] - sim.obs[:, THETA_D : THETA_D + 2]
        de = sim.obs[:, DTHETA : DTHETA + 2] - sim.obs[:, DTHETA_D : DTHETA_D + 2]
        expected += (e**2).sum(1) + (de**2).sum(1)
    sq_error = arrays.run(torque, steps)
    assert np.abs(sim.state).max() > 0.1  # the arms moved
    np.testing.assert_allclose(arrays.state, sim.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(arrays.t, sim.t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sq_error, expected, rtol=1e-12)


def test_roofline_kernel_cycles_a_shared_torque_table() -> None:
    table = torque_table(2.0, period=7)
    a, b = PlantArrays.seeded(3), PlantArrays.seeded(3)
    a.run(table, 20)
    b.run(np.broadcast_to(np.tile(table, (1, 3, 1))[:, :20], (3, 20, 2)), 20)
    np.testing.assert_array_equal(a.state, b.state)
    with pytest.raises(ValueError, match=r"torque must have shape \(1 or 3, T, 2\)"):
        a.run(np.zeros((2, 5, 2)), 1)


def test_timed_kernel_restarts_its_arms_each_episode(monkeypatch: pytest.MonkeyPatch) -> None:
    from dzarm.eval import roofline

    calls: list[tuple[float, int]] = []
    run = roofline.PlantArrays.run

    def spy(self: roofline.PlantArrays, torque: Any, steps: int) -> Any:
        calls.append((float(self.t[0]), steps))
        return run(self, torque, steps)

    monkeypatch.setattr(roofline, "EPISODE_STEPS", 10)
    monkeypatch.setattr(roofline.PlantArrays, "run", spy)
    assert speed.interleaved_rates([(3.0 * 25, roofline.kernel_run(3, 25))], repeats=2)[0] > 0
    assert calls[1:] == [(0.0, 10), (0.0, 10), (0.0, 5)] * 2  # after the warm-up call


def test_per_arm_arrays_counts_shared_memory_once() -> None:
    from types import SimpleNamespace

    class Holder:  # stands for a project class: walked into
        __module__ = "dzarm.fake"

    packed = np.zeros((5, 6))
    inner = Holder()
    inner.__dict__.update(packed=packed, a=packed[:, :2], b=packed[:, 2:].reshape(5, 2, 2))
    outer = Holder()
    opaque = SimpleNamespace(x=np.zeros(5))  # not a project class: not walked into
    outer.__dict__.update(
        inner=inner,
        state=np.zeros((5, 4)),
        other=np.zeros((4, 5)),
        view_only=np.zeros((5, 3))[:, :1],
        opaque=opaque,
    )
    found = speed_envs.per_arm_arrays(outer, 5)
    assert found == {"inner.packed": 240, "state": 160, "view_only": 120}


def _sizes(kernel: float, closed: float) -> list[speed.SizeResult]:
    return [speed.SizeResult(speed_settings.TARGET_N, 10, kernel, 50, closed, closed)]


def _result(**fields: Any) -> speed.SpeedResult:
    return speed.SpeedResult("dzarm speed", "today", {}, 1000, 1, **fields)


def test_targets_pass_fail() -> None:
    passing = _result(
        sizes=_sizes(4e6, 2e6),  # exactly 50 %
        single=speed.SingleEnvResult(1, 1, arm_sample=30.0, arm_small=1.0, acrobot=10.0),
        resets=speed.ResetResult(1, arm=1e5, arm_seeded=1.0, acrobot=1.0, acrobot_seeded=1.0),
        suite=speed.SuiteResult(
            ["a"], [0], ["hinf"], 1, 10, seconds=2.0, per_scenario_seconds=10.0
        ),
        seconds=119.0,
        default_run=True,
    )
    assert [t.met for t in speed_report.targets(passing)] == [True] * 6
    failing = _result(
        sizes=_sizes(4e6, 1.99e6),
        single=speed.SingleEnvResult(1, 1, arm_sample=29.9, arm_small=1e9, acrobot=10.0),
        resets=speed.ResetResult(1, arm=99_999, arm_seeded=1e9, acrobot=1.0, acrobot_seeded=1.0),
        suite=speed.SuiteResult(
            ["a"],
            [0],
            ["hinf"],
            1,
            10,
            seconds=2.3,
            per_scenario_seconds=10.0,  # 4.9x
        ),
        seconds=120.0,
        default_run=True,
    )
    assert [t.met for t in speed_report.targets(failing)] == [False] * 6
    # the speed-up is over the quoted baseline, whatever the same-run per-scenario path took
    fast = speed.SuiteResult(["a"], [0], ["hinf"], 1, 10, seconds=1.0, per_scenario_seconds=1.1)
    assert [t.met for t in speed_report.targets(_result(suite=fast))[:2]] == [True, True]
    limit = speed_settings.SUITE_BASELINE_SECONDS / speed_settings.TARGET_SUITE_SPEEDUP
    edge = speed.SuiteResult(["a"], [0], ["hinf"], 1, 10, seconds=limit * 1.001)
    assert speed_report.targets(_result(suite=edge))[1].met is False
    # nothing measured, or not the default settings: no verdict, not a pass
    empty = speed_report.targets(_result(seconds=5.0))
    assert [t.met for t in empty] == [None] * 6
    assert all(t.measured == "—" for t in empty[:5]) and "not the defaults" in empty[5].measured
    no_target_size = _result(sizes=[speed.SizeResult(16, 10, 4e6, 50, 4e6, 4e6)])
    assert speed_report.targets(no_target_size)[4].met is None


class FakeClock:
    """The ``time`` of ``dzarm speed``'s timers in a test: it moves only when the fake work says
    it took time (``sleep``), so the timers' figures are exact and nothing sleeps."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeClock:
    fake = FakeClock()
    monkeypatch.setattr(speed_suite, "time", fake)
    monkeypatch.setattr(speed_envs, "time", fake)
    return fake


STEP, FORWARD, UPDATE = 2.0**-9, 2.0**-10, 2.0**-8
"""The fake model's parts [s]: powers of two, so that their sums are exact."""


class _FakeEnv:
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock

    def step(self, actions: Any) -> None:
        self.clock.sleep(STEP)


class _FakePolicy:
    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock

    def forward(self, obs: Any) -> None:
        self.clock.sleep(FORWARD)


class _FakeModel:
    """Just enough of an SB3 on-policy algorithm: learn() = rollouts of step + forward, train()."""

    n_envs, n_steps = 2, 3

    def __init__(self, clock: FakeClock) -> None:
        self.clock, self.num_timesteps = clock, 0
        self.env, self.policy = _FakeEnv(clock), _FakePolicy(clock)

    def train(self) -> None:
        self.clock.sleep(UPDATE)

    def learn(self, total: int, reset_num_timesteps: bool = True) -> None:
        for _ in range(total // (self.n_envs * self.n_steps)):
            for _ in range(self.n_steps):
                self.policy.forward(None)
                self.env.step(None)
                self.num_timesteps += self.n_envs
            self.train()


def test_training_split_times_each_part_and_unwraps(clock: FakeClock) -> None:
    model = _FakeModel(clock)
    result = speed.time_training(model, hold=20, rollouts=2)
    assert result.agent_steps == 12 and result.arm_steps == 240 and result.rollouts == 2
    assert result.simulation == 6 * STEP and result.inference == 6 * FORWARD  # the timed 2 only
    assert result.updates == 2 * UPDATE
    assert result.simulation + result.inference + result.updates == result.seconds
    made = speed.TrainingResult(2, 3, 20, 1, 6, 1.0, simulation=0.2, inference=0.5, updates=0.1)
    assert made.bottleneck.startswith("policy inference") and made.other == pytest.approx(0.2)
    assert sum(s for _, s in result.parts()) == pytest.approx(result.seconds)
    assert "train" not in vars(model) and "step" not in vars(model.env)  # wrappers removed
    with pytest.raises(ValueError, match="rollouts must be >= 1"):
        speed.time_training(model, hold=1, rollouts=0)


def test_training_split_on_a_real_ppo_run() -> None:
    from dzarm.train.config import TrainConfig
    from dzarm.train.train import residual_training

    config = TrainConfig(n_envs=2, n_steps=16, batch_size=16, n_epochs=1, eval_every=0)
    model, hold = residual_training(config)
    result = speed.time_training(model, hold, rollouts=1)
    assert result.agent_steps == 32 and hold == config.hold
    assert min(result.simulation, result.inference, result.updates) > 0


def test_tiny_run_writes_markdown_and_plot_and_spares_the_tracked_file(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the real suite takes many seconds: time 0.2 s of one scenario, one seed, one controller
    from dataclasses import replace

    from dzarm.envs import TEST_SET, get_scenario

    short = replace(get_scenario(TEST_SET[0]), episode_seconds=0.2)
    monkeypatch.setattr(speed_suite, "suite_config", lambda: ([short], [0], ["hinf"]))
    monkeypatch.setattr(speed_envs, "MEMORY_ARMS", 8)
    tracked = hashlib.sha256(TRACKED.read_bytes()).hexdigest()
    monkeypatch.chdir(tmp_path)  # the default --out is relative: results/SPEED.md here
    argv = ["speed", *TINY]
    assert main(argv) == 0
    assert hashlib.sha256(TRACKED.read_bytes()).hexdigest() == tracked
    out, png = tmp_path / "results" / "SPEED.md", tmp_path / "results" / "SPEED.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    captured = capsys.readouterr()
    assert "roofline (plant kernel, 1 core)" in captured.out and "targets:" in captured.out
    assert "wrote results/SPEED.md and results/SPEED.png" in captured.out
    assert "dzarm speed:" in captured.err and "100%" in captured.err  # plain progress lines

    md = out.read_text()
    assert md.startswith("# Simulator speed\n")
    assert f"Regenerate with `{shlex.join(['dzarm', *argv])}`" in md
    assert "](SPEED.png)" in md
    assert re.search(r"^- Date: \d{4}-\d\d-\d\d \d\d:\d\d UTC$", md, re.M)
    for word in ("Machine:", "cores", "shared", "numba", "torch", "stable-baselines3"):
        assert word in md, word

    goals = {row[0]: row for row in _table(md, "Targets")}
    assert len(goals) == 6 and all(row[3] in ("yes", "**no**", "—") for row in goals.values())
    assert goals["whole dzarm speed run (default settings)"][3] == "—"  # tiny, not the defaults

    sizes = _table(md, "Arm-steps/s against N")
    roofline = max(_number(row[1]) for row in sizes)
    assert f"**{roofline:,.0f} arm-steps/s**" in md
    assert [int(row[0]) for row in sizes] == [1, 8]
    for row in sizes:
        assert _number(row[3]) == pytest.approx(100 * _number(row[2]) / roofline, abs=0.06)
        assert _number(row[5]) == pytest.approx(100 * _number(row[4]) / roofline, abs=0.06)
    assert goals["vector env + hinf at N = 4096, share of the roofline"][3] == "—"  # not run

    single = _table(md, "Single env")
    assert [row[1] for row in single] == [
        "action_space.sample()",
        "uniform [-1, 1] N m",
        "action_space.sample()",
    ]
    acrobot = _number(single[2][2])
    for row in single[:2]:
        assert _number(row[3]) == pytest.approx(_number(row[2]) / acrobot, abs=0.01)
    resets = _table(md, "Resets")
    assert [row[:2] for row in resets] == [
        ["dzarm/DeadZoneArm-v1", "no"],
        ["dzarm/DeadZoneArm-v1", "yes"],
        ["Acrobot-v1", "no"],
        ["Acrobot-v1", "yes"],
    ]
    assert all(_number(row[2]) > 0 for row in resets)

    memory = _table(md, "Memory per arm")
    assert [row[0] for row in memory] == list(speed.MEMORY_SCENARIOS)
    paper, randomized = (_number(row[2]) for row in memory)
    assert paper >= 32 + 8 + 80  # at least state, time and observation
    assert randomized - paper >= bench_noise_block_bytes()  # sensor noise has its blocks

    suite = _table(md, "Test-suite evaluation")
    assert [row[0] for row in suite] == [
        "one batch per scenario (`run_batch` in a loop)",
        "`evaluate(controllers, scenarios, seeds)`, every per-step array kept",
        "`evaluate(controllers, scenarios, seeds, traces=False)`: the metrics (the target)",
    ]
    assert all(_number(row[1]) > 0 for row in suite)
    assert (
        f"Scenarios: {TEST_SET[0]}; seeds: 0; controllers: hinf (1 episodes, 400 arm-steps)" in md
    )
    assert "Skipped (--skip-train)." in md


def bench_noise_block_bytes() -> int:
    from dzarm.envs.batch import NOISE_BLOCK

    return NOISE_BLOCK * 4 * 8


def test_skip_suite_still_writes_the_section(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_suite() -> None:
        raise AssertionError("the suite ran despite --skip-suite")

    monkeypatch.setattr(speed, "time_test_suite", no_suite)
    monkeypatch.setattr(speed_envs, "MEMORY_ARMS", 4)
    out = tmp_path / "B.md"
    argv = [
        "speed",
        "--steps",
        "100",
        "--resets",
        "5",
        "--sizes",
        "2",
        "--arm-steps",
        "1",
        "--repeats",
        "1",
        "--skip-suite",
        "--skip-train",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    assert "test suite: skipped" in capsys.readouterr().out
    md = out.read_text()
    assert "## Test-suite evaluation\n\nSkipped (--skip-suite)." in md
    goals = {row[0]: row[3] for row in _table(md, "Targets")}
    assert goals["vector env + hinf at N = 4096, share of the roofline"] == "—"  # no N = 4096
    assert goals["test suite, evaluate(traces=False)"] == "—"


@pytest.mark.parametrize(
    ("flags", "expect"),
    [
        (["--sizes", "x"], "bad sizes 'x'"),
        (["--sizes", "1,0"], "bad sizes '1,0'"),
        (["--sizes", ""], "bad sizes ''"),
        (["--steps", "0"], "integer in [1, 1000000]"),
        (["--resets", "1.5"], "integer in [1, 1000000]"),
        (["--arm-steps", "lots"], "integer in [1, 1000000000]"),
        (["--repeats", "-1"], "integer in [1, 100]"),
        (["--train-rollouts", "0"], "integer in [1, 100]"),
        (["--out"], "expected one argument"),
        (["--bogus"], "unrecognized arguments"),
    ],
)
def test_bad_flags_exit_2_with_one_line(
    flags: list[str], expect: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["speed", *flags])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1, captured.err
    assert captured.err.startswith("dzarm") and ": error: " in captured.err
    assert expect in captured.err


def test_out_must_not_be_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["speed", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "is a folder" in err
    assert err.startswith("dzarm speed: error: --out")


def test_plot_path_must_not_be_a_directory(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "B.png").mkdir()
    assert main(["speed", "--out", str(tmp_path / "B.md")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "is a folder" in err and "plot" in err


def test_the_timed_suite_is_the_best_of_its_repeats(
    monkeypatch: pytest.MonkeyPatch, clock: FakeClock
) -> None:
    from dataclasses import replace

    import dzarm.eval.harness as harness
    from dzarm.envs import TEST_SET, get_scenario

    short = replace(get_scenario(TEST_SET[0]), episode_seconds=0.05)
    monkeypatch.setattr(speed_suite, "suite_config", lambda: ([short], [0], ["hinf"]))
    calls: list[float] = []
    real = harness.evaluate

    def slower_each_time(*args: Any, **kwargs: Any) -> Any:
        start = clock.now
        out = real(*args, **kwargs)
        clock.sleep(0.0625 * (3 - len(calls)))  # the first run is the slowest
        calls.append(clock.now - start)
        return out

    monkeypatch.setattr(harness, "evaluate", slower_each_time)
    result = speed.time_test_suite(per_scenario=False, traced=False, repeats=3)
    assert len(calls) == 3 and result.episodes == 1
    assert result.seconds == min(calls) == 0.0625 < calls[0]


def test_interleaved_rates_take_turns_and_keep_each_best(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    sleeps = iter([0.02, 0.01, 0.005, 0.03, 0.01, 0.02])  # a: 0.02, 0.005, 0.01; b: the rest
    clock = FakeClock()

    def run(name: str) -> Any:
        def go() -> None:
            calls.append(name)
            clock.sleep(next(sleeps))

        return go

    with monkeypatch.context() as mp:
        mp.setattr(speed_envs, "time", clock)
        a, b = speed.interleaved_rates([(1.0, run("a")), (2.0, run("b"))], repeats=3)
    assert calls == ["a", "b"] * 3
    assert a == pytest.approx(1 / 0.005) and b == pytest.approx(2 / 0.01)  # each fastest turn
    assert speed_envs.vector_arm_steps_per_second(2, 3, repeats=2) > (0.0, 0.0)


def test_ctrl_c_while_writing_keeps_the_earlier_markdown_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The markdown and its plot appear together: a Ctrl-C in the plot keeps both old files."""
    monkeypatch.setattr(speed_envs, "MEMORY_ARMS", 4)
    out = tmp_path / "B.md"
    out.write_text("old markdown")
    speed.plot_path(out).write_bytes(b"old plot")

    def interrupted(result: object, path: Path) -> Path:
        path.write_bytes(b"half a plot")
        raise KeyboardInterrupt

    monkeypatch.setattr(speed, "write_plot", interrupted)
    assert main(["speed", *TINY, "--skip-suite", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        err[-1] == f"dzarm speed: interrupted; it wrote nothing, and {tmp_path} holds what it "
        "held before"
    )
    assert out.read_text() == "old markdown" and speed.plot_path(out).read_bytes() == b"old plot"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["B.md", "B.png"]


# --- dzarm speed --against: this tree and a git revision side by side ------------------------


def _git_or_skip() -> None:
    import shutil

    from dzarm.eval.speed_against import THIS_TREE

    if shutil.which("git") is None or not (THIS_TREE / ".git").exists():
        pytest.skip("needs git and a checkout")


def test_against_head_times_both_trees_in_turns_and_prints_the_ratios(tmp_path: Path) -> None:
    """Tiny sizes against HEAD: both rates and their ratio, in the text and the markdown."""
    from dzarm.eval.speed_against import OtherTree

    _git_or_skip()
    other = OtherTree("HEAD")
    try:
        assert (other.folder / "tree" / "envs" / "__init__.py").is_file()
        result = other.compare([4], arm_steps=200, repeats=2, suite=True)
    finally:
        other.close()
    assert not other.folder.exists()  # the extracted tree is removed
    assert result.num_envs == 4 and result.steps == speed_envs.vector_steps(4, 200)
    assert result.suite is not None
    for rates in (result.closed_loop, result.suite):
        assert rates.new > 0 and rates.old > 0 and rates.ratio == rates.new / rates.old
    text = "\n".join(speed_report.against_lines(result))
    pattern = r"this tree [\d,]+ arm-steps/s, HEAD [\d,]+, ratio (\d+\.\d\d)x"
    ratios = [float(r) for r in re.findall(pattern, text)]
    assert len(ratios) == 2 and all(0.2 < r < 5 for r in ratios)  # the same code: near 1
    md = "\n".join(speed_report.against_lines(result, markdown=True))
    assert "## Side by side with HEAD (" in md
    rows = _table(md + "\n", "Side by side with HEAD (" + result.commit + ")")
    assert [row[0].split(",")[0] for row in rows] == ["closed loop", "test suite"]


def test_against_refuses_an_unknown_revision_or_a_foreign_tree_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import subprocess

    from dzarm.eval.speed_against import THIS_TREE, OtherTree

    _git_or_skip()
    assert main(["speed", "--against", "no-such-rev-xyz", "--out", str(tmp_path / "S.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"dzarm speed: error: --against 'no-such-rev-xyz': unknown revision in {THIS_TREE}"
    ]
    assert not (tmp_path / "S.md").exists()
    with pytest.raises(ValueError, match="needs a git checkout"):
        OtherTree("HEAD", repo=tmp_path)
    repo = tmp_path / "other"
    repo.mkdir()
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    (repo / "README").write_text("not dzarm")
    subprocess.run([*git, "add", "README"], check=True)
    subprocess.run([*git, "commit", "-qm", "x"], check=True)
    with pytest.raises(ValueError, match="is not a dzarm tree"):
        OtherTree("HEAD", repo=repo)


def test_bench_is_the_old_name_of_speed_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[dict[str, Any]] = []

    def fake(**kwargs: Any) -> Any:
        calls.append(kwargs)
        return _result(), [kwargs["out"], speed.plot_path(kwargs["out"])]

    monkeypatch.setattr(speed, "speed", fake)
    out = tmp_path / "S.md"
    assert main(["bench", "--sizes", "4", "--out", str(out)]) == 0
    assert main(["speed", "--sizes", "4", "--out", str(out)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "dzarm bench: warning: `dzarm bench` is deprecated; use `dzarm speed` (the same "
        "flags; its default report is results/SPEED.md)"
    ]
    assert calls[0] == calls[1] | {"command": calls[0]["command"]}
    assert calls[0]["command"].startswith("dzarm bench") and calls[0]["against"] is None


def test_the_old_module_name_forwards_to_the_speed_module_and_warns() -> None:
    import importlib
    import sys

    import dzarm.eval.speed as speed_module

    sys.modules.pop("dzarm.eval.bench", None)
    with pytest.warns(DeprecationWarning, match="dzarm.eval.speed"):
        old = importlib.import_module("dzarm.eval.bench")
    assert old.speed is speed_module.speed and set(old.__all__) == set(speed_module.__all__)
