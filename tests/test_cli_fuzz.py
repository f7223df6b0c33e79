"""Fuzz the ``dzarm`` command line: every generated command line either is refused with a
one-line error (exit 2) or passes validation and reaches the work, which is stubbed here.

No generated case may end in any other exception type, or print a traceback.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dzarm.eval.harness as harness
import dzarm.eval.speed as speed
from dzarm.train.cli import main

CASES: dict[str, int] = {}
"""Generated cases per command and outcome; the last test checks the total."""


class Reached(Exception):
    """Raised by the stubbed work: validation let the command through."""


def _stub(*args: Any, **kwargs: Any) -> Any:
    raise Reached


NAMES = ["paper", "test", "all", "long", "randomized", "nope", "", " ", "paper,", ",", "p a"]
CONTROLLERS = [
    "hinf",
    "case1",
    "hinf-proj",
    "residual",
    "nope",
    "hinf:3",
    "residual:",
    "residual:/no/such.zip",
    "case1+v,hinf",
    "",
    "hinf,,case1",
]
SEEDS = ["0", "0-4", "3,1", "-1", "1.5", "4-2", "x", "", "0-", "1e3", "7,7"]
NUMBERS = ["0.0005", "1e-3", "0", "-1", "nan", "inf", "x", "", "1", "1e-12"]
INTS = ["1", "0", "-3", "2.5", "x", "10"]


@st.composite
def eval_argv(draw: st.DrawFn, root: Path) -> list[str]:
    paths = [str(root / "out"), str(root / "a-file"), str(root), str(root / "a-file" / "x"),
             str(root / "deep" / "er"), ""]  # fmt: skip
    options: list[tuple[str, st.SearchStrategy[str] | None]] = [
        ("--scenarios", st.sampled_from(NAMES)),
        ("--controllers", st.sampled_from(CONTROLLERS)),
        ("--seeds", st.sampled_from(SEEDS)),
        ("--out", st.sampled_from(paths)),
        ("--json", st.sampled_from([*paths, str(root / "r.json")])),
        ("--rerun", st.sampled_from([*paths, str(root / "e.rrd")])),
        ("--control-period", st.sampled_from(NUMBERS)),
        ("--rerun-decimate", st.sampled_from(INTS)),
        ("--baseline", st.sampled_from(CONTROLLERS)),
        ("--no-plots", None),
        ("--no-rerun", None),
        ("--bogus", None),
    ]
    argv = ["eval"]
    for flag, values in draw(st.lists(st.sampled_from(options), max_size=6)):
        argv.append(flag)
        if values is not None:
            argv.append(draw(values))
    return argv


def _outcome(argv: list[str]) -> str:
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
    except Reached:
        return "reached"
    except SystemExit as exc:
        code = exc.code  # argparse's one-line error, or --help
    text = err.getvalue()
    assert "Traceback" not in text, (argv, text)
    if code == 0:
        return "help"
    assert code == 2, (argv, code, text)
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1 and "error:" in lines[0], (argv, text)
    return "refused"


@pytest.fixture
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fuzz")
    (folder / "a-file").write_text("x")
    return folder


@settings(
    max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_eval_flags(root: Path, data: st.DataObject, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(harness, "evaluate", _stub)
    outcome = _outcome(data.draw(eval_argv(root)))
    CASES[f"eval {outcome}"] = CASES.get(f"eval {outcome}", 0) + 1


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    flags=st.lists(
        st.sampled_from(
            [
                ("--steps", INTS),
                ("--sizes", ["1,16", "0", "x", "4,4", "-2", ""]),
                ("--arm-steps", INTS),
                ("--repeats", INTS),
                ("--out", None),
                ("--skip-suite", ()),
                ("--nope", ()),
            ]
        ),
        max_size=5,
    ),
    data=st.data(),
)
def test_bench_flags(
    root: Path, flags: list[tuple[str, Any]], data: st.DataObject, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(speed, "measure", _stub)
    argv = ["speed"]
    for flag, values in flags:
        argv.append(flag)
        if values is None:
            argv.append(data.draw(st.sampled_from([str(root), str(root / "b.md"),
                                                   str(root / "a-file" / "b.md")])))  # fmt: skip
        elif values:
            argv.append(data.draw(st.sampled_from(values)))
    outcome = _outcome(argv)
    CASES[f"speed {outcome}"] = CASES.get(f"speed {outcome}", 0) + 1


TRAIN_VALUES = {
    "--algo": ["ppo", "sac", "td3", "nope", ""],
    "--timesteps": INTS,
    "--n-envs": INTS,
    "--seed": [*INTS, "-1", "4294967296"],
    "--hold": INTS,
    "--alpha": ["4,1", "1", "0,1", "x,y", "nan,1", "1,1,1"],
    "--learning-rate": NUMBERS,
    "--gamma": ["0.98", "0", "1", "1.5", "nan"],
    "--net-arch": ["64,64", "0", "", "x", "8"],
    "--eval-every": INTS,
    "--eval-seconds": ["4", "2", "nan", "inf", "x"],
    "--checkpoint-every": INTS,
    "--eval-scenarios": ["paper", "nope", "paper,randomized", ""],
    "--eval-seeds": ["1", "1,2", "x", "-1", "1.5"],
    "--base": ["hinf-proj", "hinf", "nope", "residual:x", ""],
    "--scenario": ["randomized", "paper", "nope"],
    "--run-name": ["ok", "../x", "/abs", "a/b", ""],
    "--threads": INTS,
    "--resume": None,
    "--overwrite": None,
    "--nope": None,
}


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_train_flags(root: Path, data: st.DataObject, monkeypatch: pytest.MonkeyPatch) -> None:
    import dzarm.train.train as training

    monkeypatch.setattr(training, "train", _stub)
    argv = [
        "train",
        "--out",
        data.draw(st.sampled_from([str(root / "runs"), str(root / "a-file")])),
    ]
    for flag in data.draw(st.lists(st.sampled_from(sorted(TRAIN_VALUES)), max_size=6)):
        argv.append(flag)
        if TRAIN_VALUES[flag] is not None:
            argv.append(data.draw(st.sampled_from(TRAIN_VALUES[flag])))
    outcome = _outcome(argv)
    CASES[f"train {outcome}"] = CASES.get(f"train {outcome}", 0) + 1


@pytest.mark.after_module
def test_cases_were_generated_and_every_outcome_occurs() -> None:
    """Runs after the fuzzers (in any test order): at least 900 cases, refused and reached."""
    total = sum(CASES.values())
    print(f"\nCLI fuzz cases: {total} {dict(sorted(CASES.items()))}")
    assert total >= 900
    assert CASES.get("eval refused", 0) > 50 and CASES.get("eval reached", 0) > 20
    assert CASES.get("speed refused", 0) > 20 and CASES.get("speed reached", 0) > 5
    assert CASES.get("train refused", 0) > 50 and CASES.get("train reached", 0) > 5


# --- every subcommand, the limits' edge values, one self-contained count ---------------------

CLI_CASES = 1200
"""Examples of :func:`test_no_flag_of_any_subcommand_ends_in_a_traceback` (derandomized)."""
EDGE_INTS = [
    "1",
    "0",
    "-1",
    "+3",
    "1_0",
    "\u0663",
    "2.0",
    "1e3",
    "",
    " 7 ",
    "9" * 25,
    "100000000",
    "100000000000000000000",
    "10000000",
    "357913",
    "357914",
]
EDGE_SEEDS = [
    *EDGE_INTS,
    "0-4",
    "0-100000000000",
    "0-9999",
    "0-10000",
    "4-2",
    "1,,2",
    "0-\u0663",
    "9223372036854775807",
    "9223372036854775808",
]
SUBCOMMAND_FLAGS: dict[str, dict[str, list[str] | None]] = {
    "eval": {
        "--seeds": EDGE_SEEDS,
        "--rerun-decimate": EDGE_INTS,
        "--dpi": EDGE_INTS,
        "--control-period": NUMBERS,
        "--scenarios": NAMES,
        "--controllers": ["hinf", "nope"],
        "--no-rerun": None,
        "--no-plots": None,
    },
    "bench": {
        "--sizes": [*EDGE_INTS, "1,16", "1," * 40 + "1"],
        "--steps": EDGE_INTS,
        "--resets": EDGE_INTS,
        "--arm-steps": EDGE_INTS,
        "--repeats": EDGE_INTS,
        "--train-rollouts": EDGE_INTS,
        "--skip-suite": None,
    },
    "train": {
        "--hold": [*EDGE_INTS, "20000", "20001"],
        "--n-envs": EDGE_INTS,
        "--timesteps": EDGE_INTS,
        "--n-steps": EDGE_INTS,
        "--buffer-size": EDGE_INTS,
        "--seed": EDGE_INTS,
        "--alpha": ["4,1", "1e308,1e308", "0,1", "12", "inf,1", "2000,1"],
        "--base": ["hinf", "oracle", "3", "", "residual:x"],
        "--eval-seeds": EDGE_SEEDS,
        "--error-scale": NUMBERS,
        "--task": ["residual", "track", "x"],
    },
    "sweep": {
        "--grid": [
            "seed=0-3",
            "seed=0-20000000",
            "seed=0-10000",
            "seed=+3",
            "hold=1,2",
            "n_envs=1-101",
            "x=1",
            "seed",
            "seed=[]",
        ],
        "--set": [
            "hold=2.0",
            "hold=true",
            "base='oracle'",
            "alpha=[1e308, 1]",
            "seed=3",
            "train=3",
            "timesteps=0",
        ],
        "--eval-seeds": EDGE_SEEDS,
        "--workers": EDGE_INTS,
        "--dry-run": None,
    },
}
"""Flags of each subcommand and the values to try, the edges of every limit among them."""


@st.composite
def any_argv(draw: st.DrawFn, root: Path) -> list[str]:
    command = draw(st.sampled_from(sorted(SUBCOMMAND_FLAGS)))
    flags = SUBCOMMAND_FLAGS[command]
    argv = [command]
    if command == "sweep":
        argv += draw(st.sampled_from([[], ["--out", str(root / "sweep")]]))
        argv += draw(st.sampled_from([[], [str(root / "empty.toml")], [str(root / "table.toml")]]))
    elif command in ("train", "bench"):
        argv += ["--out", str(root / ("runs" if command == "train" else "b.md"))]
    else:  # hinf: the default controllers load torch policies (0.8 s a case)
        argv += ["--out", str(root / "out"), "--controllers", "hinf"]
    for flag in draw(st.lists(st.sampled_from(sorted(flags)), max_size=5)):
        values = flags[flag]
        argv.append(flag)
        if values is not None:
            argv.append(draw(st.sampled_from(values)))
    return argv


@pytest.mark.usefixtures("every_dzarm_module")
def test_no_flag_of_any_subcommand_ends_in_a_traceback(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """CLI_CASES command lines at every limit's edge: each is refused in one line or reached."""
    import time
    from collections import Counter

    import dzarm.train.sweep as sw
    import dzarm.train.train as training

    for module, name in (
        (harness, "evaluate"),
        (speed, "measure"),
        (training, "train"),
        (sw, "run_sweep"),
    ):
        monkeypatch.setattr(module, name, _stub)
    (root / "empty.toml").write_text("")
    (root / "table.toml").write_text("train = 3\n")
    outcomes: Counter[str] = Counter()

    @settings(
        max_examples=CLI_CASES,
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(argv=any_argv(root))
    def case(argv: list[str]) -> None:
        outcomes[f"{argv[0]} {_outcome(argv)}"] += 1

    began = time.perf_counter()
    case()
    seconds = time.perf_counter() - began
    total = sum(outcomes.values())
    print(f"\nCLI fuzz: {total} cases in {seconds:.1f} s: {dict(sorted(outcomes.items()))}")
    assert total >= 1000
    for command in SUBCOMMAND_FLAGS:
        assert outcomes[f"{command} refused"] > 20, outcomes
