"""The ``dzarm`` command line: ``dzarm eval`` runs the controller comparison.

``dzarm eval`` with no flags reproduces the paper's comparison on scenario ``paper`` with
hinf, case1, case1+v and hinf-proj, plus the hand-made hinf+dzi and the shipped residual
policy, prints the table, and writes ``results.json`` and the
figures to ``results/``. The table has the normalised score (:mod:`dzarm.eval.score`) beside
the raw errors; its anchors ``case1`` and the privileged ``oracle`` run too when they are not
among the controllers (``--no-score``: neither). ``dzarm bench`` measures the simulator
against its roofline and writes ``results/BENCHMARKS.md`` with a plot (see
:mod:`dzarm.eval.bench`).
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    from dzarm.eval.files import StagedOutputs
    from dzarm.eval.harness import Evaluation
    from dzarm.eval.score import ScoreRow

DEFAULT_CONTROLLERS = ("hinf", "case1", "case1+v", "hinf-proj", "hinf+dzi", "residual")
SCENARIO_SETS = ("test", "all")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, with no usage dump or traceback."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_names(
    text: str, valid: Sequence[str], kind: str, sets: dict[str, Sequence[str]]
) -> list[str]:
    """Split a comma list, expand set names, and reject unknown names with the valid choices."""
    names: list[str] = []
    for raw in text.split(","):
        name = raw.strip()
        if not name:
            raise argparse.ArgumentTypeError(f"empty {kind} name in {text!r}")
        if name in sets:
            names.extend(sets[name])
        elif name in valid:
            names.append(name)
        else:
            choices = ", ".join([*valid, *sets])
            raise argparse.ArgumentTypeError(f"unknown {kind} {name!r}; valid: {choices}")
    return list(dict.fromkeys(names))


MAX_SEEDS = 10_000
"""Most seeds of one ``--seeds`` (episodes per scenario and controller): checked on the text,
before the list is built."""
MAX_SEED = 2**63 - 1
"""Largest seed: an int64, what numpy's seeding and the kernels' counters hold."""
_SEED_PART = re.compile(r"([0-9]{1,19})(?:-([0-9]{1,19}))?")
"""One entry of ``--seeds``: ``N`` or ``LO-HI``, ASCII digits only (no sign, ``_`` or other
scripts' digits, which ``int()`` would take), at most 19 of them (MAX_SEED has 19)."""


def ascii_int(text: str) -> int | None:
    """:func:`dzarm.envs.validation.ascii_integer`: ASCII digits only, else None.

    Imported on first use: that module loads numba, which ``dzarm --help`` does not need.
    """
    from dzarm.envs.validation import ascii_integer

    return ascii_integer(text)


def parse_seeds(text: str) -> list[int]:
    """Parse ``0,1,2``, ``0-4`` or a mix like ``0-2,7`` into a list of at most MAX_SEEDS seeds."""
    ranges: list[tuple[int, int]] = []
    for part in text.split(","):
        match = _SEED_PART.fullmatch(part.strip())
        if match is None:
            if part.strip().startswith("-") and ascii_int(part.strip()[1:]) is not None:
                raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {text!r}")
            raise argparse.ArgumentTypeError(
                f"bad seeds {text!r}; use a comma list and/or ranges of ASCII digits, "
                "e.g. 0,1,2 or 0-4"
            )
        lo = int(match.group(1))
        hi = lo if match.group(2) is None else int(match.group(2))
        if hi < lo:
            raise argparse.ArgumentTypeError(
                f"bad seeds {text!r}: the range {part.strip()} runs backwards; write LO-HI "
                "with LO <= HI"
            )
        if hi > MAX_SEED:
            raise argparse.ArgumentTypeError(f"seeds must be in [0, {MAX_SEED}], got {text!r}")
        ranges.append((lo, hi))
    count = sum(hi - lo + 1 for lo, hi in ranges)
    if count > MAX_SEEDS:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_SEEDS} seeds per run, got {count} in {text!r}"
        )
    return list(dict.fromkeys(s for lo, hi in ranges for s in range(lo, hi + 1)))


def _scenario_arg(text: str) -> list[str]:
    from dzarm.envs import SCENARIOS, TEST_SET

    return parse_names(
        text, list(SCENARIOS), "scenario", {"test": TEST_SET, "all": list(SCENARIOS)}
    )


def _controller_arg(text: str) -> list[str]:
    """Controller specs: registered names, or ``NAME:ARGUMENT`` (``residual:PATH.safetensors``)."""
    from dzarm.controllers import parse_spec

    specs: list[str] = []
    for raw in text.split(","):
        spec = raw.strip()
        if not spec:
            raise argparse.ArgumentTypeError(f"empty controller name in {text!r}")
        try:
            parse_spec(spec)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        specs.append(spec)
    return list(dict.fromkeys(specs))


def _controller_name(text: str) -> str:
    return _controller_arg(text)[0] if "," not in text else _bad_baseline(text)


def _bad_baseline(text: str) -> str:
    raise argparse.ArgumentTypeError(f"--baseline takes one controller name, got {text!r}")


MIN_PERIOD, MAX_PERIOD = 1e-6, 0.1
"""The range of --control-period [s]: 1 MHz (a 10 s episode is 1e7 steps) to 10 Hz."""


def _control_period(text: str) -> float:
    value = _positive_float(text)
    if not MIN_PERIOD <= value <= MAX_PERIOD:
        raise argparse.ArgumentTypeError(
            f"control period must be in [{MIN_PERIOD:g}, {MAX_PERIOD:g}] s, got {text!r}"
        )
    return value


MAX_DECIMATE = round(10.0 / MIN_PERIOD)
"""Largest --rerun-decimate: the control steps of a 10 s episode at the shortest period."""


def _decimation(text: str) -> int:
    return int(int_in(1, MAX_DECIMATE, "control steps")(text))


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(
            f"expected a finite positive number of seconds, got {text!r}"
        )
    return value


def _figure_formats(text: str) -> list[str]:
    from dzarm.eval.figures import check_formats

    try:
        return list(check_formats([part.strip() for part in text.split(",")]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _dpi(text: str) -> int:
    from dzarm.eval.figures import MAX_DPI, MIN_DPI

    return int(int_in(MIN_DPI, MAX_DPI, "dots per inch")(text))


def parse_sizes(text: str) -> list[int]:
    """Parse a comma list of batch sizes like ``1,16,256`` (in [1, MAX_SIZE], de-duplicated)."""
    from dzarm.eval.bench import MAX_SIZE, MAX_SIZES

    sizes = [ascii_int(part) for part in text.split(",")]
    if not sizes or len(sizes) > MAX_SIZES or any(n is None or not 1 <= n <= MAX_SIZE
                                                 for n in sizes):  # fmt: skip
        raise argparse.ArgumentTypeError(
            f"bad sizes {text!r}; use a comma list of at most {MAX_SIZES} integers in "
            f"[1, {MAX_SIZE}] (the arms that fit in 2 GiB), e.g. 1,16,256,4096"
        )
    return list(dict.fromkeys(n for n in sizes if n is not None))


def _output_path(text: str) -> Path:
    """An output path flag's value; the empty one is refused (it would mean this folder)."""
    from dzarm.eval.files import output_path

    try:
        return output_path(text, "the path")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


@functools.cache  # importlib.metadata reads the installed files: 20 ms a call
def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("deadzone-arm")
    except PackageNotFoundError:  # pragma: no cover  (a source tree that is not installed)
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The ``dzarm`` parser with its subcommands."""
    parser = _Parser(
        prog="dzarm",
        description="Dead-zone two-link arm: evaluate, view, train and benchmark controllers.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    ev = sub.add_parser(
        "eval",
        help="run controllers on scenarios x seeds; print the table, write JSON and figures",
        description="Run controllers on scenarios x seeds. With no flags: the paper comparison.",
    )
    ev.add_argument(
        "--scenarios",
        type=_scenario_arg,
        default=["paper"],
        help="comma list of scenarios, or the sets 'test' (held-out) and 'all' (default: paper)",
    )
    ev.add_argument(
        "--controllers",
        type=_controller_arg,
        default=list(DEFAULT_CONTROLLERS),
        help="comma list of controllers, or residual:PATH.safetensors / track:PATH.safetensors "
        "for a saved policy (dzarm train --task residual / track) (default: "
        f"{','.join(DEFAULT_CONTROLLERS)})",
    )
    ev.add_argument(
        "--seeds",
        type=parse_seeds,
        default=[0],
        help=f"seeds as a comma list and/or ranges, e.g. 0,1,2 or 0-4: at most {MAX_SEEDS} "
        "seeds in [0, 2**63 - 1], and a run's episodes (and traces) within 8 GiB (default: 0)",
    )
    ev.add_argument(
        "--out",
        type=_output_path,
        default=Path("results"),
        help="output folder for results.json and figures (default: results)",
    )
    ev.add_argument(
        "--json",
        type=_output_path,
        default=None,
        metavar="PATH",
        help="where to write the JSON (default: OUT/results.json)",
    )
    ev.add_argument("--no-plots", action="store_true", help="skip the figures")
    ev.add_argument(
        "--no-score",
        action="store_true",
        help="skip the normalised score (0 = case1, 100 = the privileged oracle) and the "
        "anchors it runs when they are not among --controllers",
    )
    ev.add_argument(
        "--figure-format",
        type=_figure_formats,
        default=["png"],
        metavar="LIST",
        help="comma list of figure formats among png, pdf, svg (default: png)",
    )
    ev.add_argument(
        "--dpi",
        type=_dpi,
        default=None,
        metavar="N",
        help="resolution of PNG figures [dots per inch] (default: 200)",
    )
    ev.add_argument("--baseline", type=_controller_name, default=None, metavar="NAME",
                    help="also print each controller's error ratio to this one's")  # fmt: skip
    ev.add_argument(
        "--rerun",
        type=_output_path,
        default=None,
        metavar="PATH",
        help="where to write the Rerun recording (default: OUT/episodes.rrd)",
    )
    ev.add_argument("--no-rerun", action="store_true", help="skip the Rerun recording")
    ev.add_argument(
        "--trust-pickle",
        action="store_true",
        help="let residual:PATH and track:PATH load a Stable-Baselines3 .zip, which unpickles "
        "(runs) code stored in the file: only for files from a source you trust",
    )
    ev.add_argument(
        "--rerun-decimate",
        type=_decimation,
        default=None,
        metavar="N",
        help=f"log every N-th control step to the recording, N in [1, {MAX_DECIMATE}] (a 10 s "
        "episode at the shortest --control-period) (default: one sample per 2 ms, and every "
        "step in each episode's first and last second)",
    )
    ev.add_argument(
        "--rerun-full-rate",
        action="store_true",
        help="log every control step to the recording (large: about 4x the default)",
    )
    ev.add_argument(
        "--control-period",
        type=_control_period,
        default=None,
        metavar="SECONDS",
        help=f"override the scenarios' control period, in [{MIN_PERIOD:g}, {MAX_PERIOD:g}] "
        "(default: 0.0005)",
    )
    view = sub.add_parser(
        "view",
        help="open a .rrd recording in the Rerun viewer",
        description="Open a recording in the Rerun viewer shipped with rerun-sdk.",
    )
    view.add_argument("path", type=Path, help="the .rrd file, e.g. results/episodes.rrd")
    view.add_argument(
        "--web",
        action="store_true",
        help="serve the web viewer over HTTP instead of opening a window",
    )
    view.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDRESS",
        help="with --web: the address to serve on (default: 127.0.0.1, this machine only; "
        "0.0.0.0 serves every interface)",
    )
    _add_bench_parser(sub)
    _add_train_parser(sub)
    _add_sweep_parser(sub)
    _add_benchmark_parser(sub)
    return parser


def _add_train_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    from dzarm.train.config import add_arguments

    train = sub.add_parser(
        "train",
        help="train a policy with SB3: a residual on an analytic controller, or pure RL (--task)",
        description="Train a policy with Stable-Baselines3: a residual on top of an analytic "
        "controller (--task residual, docs/model.md §5) or pure RL on dzarm/DeadZoneArmTrack-v0 "
        "(--task track). Every flag is a field of dzarm.train.config.TrainConfig.",
    )
    add_arguments(train)


def run_train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """``dzarm train``: validate the settings, then train."""
    from dzarm.eval.files import check_output_dir
    from dzarm.train.config import config_from_args

    try:
        config = config_from_args(args)
        check_output_dir(Path(config.out) / config.name, "--out")
    except ValueError as exc:
        print(f"dzarm train: error: {exc}", file=sys.stderr)
        return 2
    from dzarm.train.train import train  # torch: seconds to import, only once the flags hold

    try:
        train(config)
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        print(f"dzarm train: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


def _add_sweep_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    from dzarm.train.sweep import MAX_CELLS

    sweep = sub.add_parser(
        "sweep",
        help="train and evaluate a manifest of runs (cells) on Ray; `sweep report DIR` sums up",
        description="Run the cells of a sweep manifest (a TOML file, or --grid/--set flags): each "
        "cell is one `dzarm train` run and its evaluation on the same seeds. Finished cells are "
        "skipped and unfinished ones resume. `dzarm sweep report DIR` rewrites the report.",
    )
    sweep.add_argument(
        "manifest",
        nargs="?",
        metavar="MANIFEST",
        help="the TOML manifest, or the word `report` followed by DIR",
    )
    sweep.add_argument("folder", nargs="?", metavar="DIR", help="after `report`: a sweep's --out")
    sweep.add_argument(
        "--out",
        type=_output_path,
        default=None,
        metavar="DIR",
        help="the sweep's folder (cells/, manifest.json, sweep.json)",
    )
    sweep.add_argument(
        "--dry-run",
        action="store_true",
        help="list the cells (and their state in --out), run nothing",
    )
    sweep.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="an existing Ray cluster, e.g. HEAD_IP:6379 (default: RAY_ADDRESS, "
        "else a local Ray instance on this machine's cores)",
    )
    sweep.add_argument(
        "--workers",
        type=int_in(1, MAX_WORKERS),
        default=None,
        metavar="N",
        help=f"cells run at once, at most {MAX_WORKERS} (default: every core of the local "
        "instance; on a cluster: as many as it has CPUs)",
    )
    sweep.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fix a TrainConfig field for every cell (repeatable)",
    )
    sweep.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="an axis of the grid: values as a comma list, a range 0-4 or a TOML list "
        f"(repeatable); at most {MAX_CELLS} cells in all",
    )
    sweep.add_argument(
        "--eval-scenarios",
        default=None,
        metavar="LIST",
        help="evaluation scenarios of every cell (default: paper,test)",
    )
    sweep.add_argument(
        "--eval-seeds",
        type=parse_seeds,
        default=None,
        metavar="SEEDS",
        help="evaluation seeds of every cell (default: 0-4)",
    )
    sweep.add_argument(
        "--eval-seconds",
        type=_positive_float,
        default=None,
        metavar="SECONDS",
        help="evaluation episode length (default: each scenario's own)",
    )


def _add_benchmark_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    bench = sub.add_parser(
        "benchmark",
        help="the RL benchmark's table and learning curves under a fixed protocol",
        description="Report the RL benchmark (benchmarks/track-v1.toml): the fixed rows are "
        "evaluated here, the learned rows come from their sweeps' finished cells (mean and 95%% "
        "bootstrap interval over training seeds of the normalised score and the raw errors, "
        "IQM over scenarios, budgets, learning curves). --run first runs (or resumes) every "
        "learned row's sweep; --smoke runs all of it with tiny budgets and 2 seeds.",
    )
    bench.add_argument(
        "--protocol",
        type=Path,
        default=Path("benchmarks/track-v1.toml"),
        metavar="FILE",
        help="the protocol (default: benchmarks/track-v1.toml)",
    )
    bench.add_argument("--out", type=_output_path, default=Path("results/benchmark"),
                       metavar="DIR", help="where benchmark.md, .json and learning_curves.png go "
                       "(default: results/benchmark)")  # fmt: skip
    bench.add_argument(
        "--run",
        action="store_true",
        help="run or resume every learned row's sweep first (hours: see README)",
    )
    bench.add_argument("--smoke", action="store_true",
                       help="tiny budgets, 2 training seeds, one short evaluation episode; the "
                       "sweeps go under --out (minutes; checks the whole pipeline)")  # fmt: skip
    bench.add_argument("--workers", type=int_in(1, MAX_WORKERS), default=None, metavar="N",
                       help=f"cells run at once, at most {MAX_WORKERS} (default: every "
                       "core)")  # fmt: skip


def run_benchmark(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``dzarm benchmark``: check the protocol and manifests, run sweeps if asked, report."""
    from dzarm.eval.files import check_output_dir, recover_staging
    from dzarm.train import benchmark as bm
    from dzarm.train.sweep import MissingDependency

    try:
        check_output_dir(args.out, "--out")
        protocol = bm.read_protocol(args.protocol)
        if args.smoke:
            protocol = bm.smoke_protocol(protocol, args.out / "smoke-runs")
        for row in protocol.learned:  # its sweep's report has a learning_curves.png too
            if row.out.resolve() == args.out.resolve():
                raise ValueError(f"--out {str(args.out)!r} is the sweep folder of learned row "
                                 f"{row.label!r}; give another folder")  # fmt: skip
            if args.run or args.smoke:
                check_output_dir(row.out, f"the sweep folder of {row.label!r}")
        recover_staging(args.out)
        command = "dzarm " + " ".join(argv)
        paths = bm.run_benchmark(
            protocol,
            args.out,
            run_sweeps=args.run or args.smoke,
            workers=args.workers,
            smoke=args.smoke,
            command=command,
        )
    except (ValueError, MissingDependency) as exc:
        print(f"dzarm benchmark: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ndzarm benchmark: interrupted; finished cells are kept, rerun to resume",
              file=sys.stderr)  # fmt: skip
        return 130
    for path in paths:
        print(f"wrote {path}")
    return 0


def run_sweep(args: argparse.Namespace) -> int:
    """``dzarm sweep``: list, run or report a sweep (:mod:`dzarm.train.sweep`)."""
    from dzarm.eval.files import check_output_dir, recover_staging
    from dzarm.train import sweep as sw

    def fail(message: str) -> int:
        print(f"dzarm sweep: error: {message}", file=sys.stderr)
        return 2

    try:
        if args.manifest == "report":
            if args.folder is None:
                return fail("`dzarm sweep report DIR` needs the sweep's folder")
            from dzarm.train.sweep_report import write_report

            check_output_dir(args.folder, "DIR")
            for path in write_report(args.folder):
                print(f"wrote {path}")
            return 0
        if args.folder is not None:
            return fail(f"unexpected argument {args.folder!r} (one MANIFEST per sweep)")
        if args.manifest is None and not (args.grid or args.set):
            return fail("give a MANIFEST file, or the cells as --grid/--set flags")
        raw = sw.read_manifest(args.manifest) if args.manifest else {}
        if args.manifest is None and args.out is not None:
            raw["sweep"] = {"name": args.out.name}
        evaluation = {
            k: v
            for k, v in (
                ("scenarios", args.eval_scenarios and args.eval_scenarios.split(",")),
                ("seeds", args.eval_seeds),
                ("seconds", args.eval_seconds),
            )
            if v is not None
        }
        source = args.manifest or "flags"
        raw = sw.merge_flags(raw, args.set, args.grid, evaluation, source)
        manifest = sw.check_manifest(raw, source)
        cells = manifest.cells()
        if args.dry_run:
            print(f"sweep {manifest.name}: {len(cells)} cells")
            print(sw.describe_cells(cells, args.out))
            return 0
        if args.out is None:
            return fail("--out DIR is required to run a sweep (or pass --dry-run)")
        check_output_dir(args.out, "--out")
        recover_staging(args.out)
        outcome = sw.run_sweep(manifest, args.out, address=args.address, workers=args.workers)
    except (ValueError, sw.MissingDependency) as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        print(
            "\ndzarm sweep: interrupted; finished cells are intact, and the same command "
            "resumes the others",
            file=sys.stderr,
        )
        return 130
    failed = outcome.failed
    print(
        f"done in {outcome.wall_time_s:.1f} s: {len(outcome.ran)} cell(s) ran, "
        f"{len(outcome.skipped)} skipped, {len(failed)} failed"
    )
    return 1 if failed else 0


def _add_bench_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    from dzarm.eval import bench as b

    sizes = ",".join(map(str, b.DEFAULT_SIZES))
    bench = sub.add_parser(
        "bench",
        help="measure the simulator against its roofline; print it, write results/BENCHMARKS.md",
        description="The plant-only roofline (one core), arm-steps/s against N of the plant "
        "kernel and the vector env (random and closed loop with hinf), single-env steps/s and "
        "resets/s against Acrobot-v1, memory per arm, the test-suite wall time (one batch per "
        "scenario and evaluate()) and the residual training loop split by part, with pass/fail "
        "against the targets. Writes the markdown and a log-log plot (.png) beside it.",
    )
    bench.add_argument(
        "--steps",
        type=int_in(1, b.MAX_STEPS),
        default=b.DEFAULT_STEPS,
        metavar="N",
        help=f"single-env steps per timed repeat, at most {b.MAX_STEPS} (default: "
        f"{b.DEFAULT_STEPS})",
    )
    bench.add_argument(
        "--resets",
        type=int_in(1, b.MAX_STEPS),
        default=b.DEFAULT_RESETS,
        metavar="N",
        help=f"single-env resets per timed repeat, at most {b.MAX_STEPS} (default: "
        f"{b.DEFAULT_RESETS})",
    )
    bench.add_argument(
        "--sizes",
        type=parse_sizes,
        default=list(b.DEFAULT_SIZES),
        help=f"comma list of at most {b.MAX_SIZES} batch sizes N, each in [1, {b.MAX_SIZE}]: "
        f"one size measurement takes about {b.BYTES_PER_ARM} B per arm, and the limit keeps "
        f"it within {b.MEMORY_BUDGET // 2**30} GiB (default: {sizes})",
    )
    bench.add_argument(
        "--arm-steps",
        type=int_in(1, b.MAX_ARM_STEPS),
        default=b.DEFAULT_ARM_STEPS,
        help=f"approximate arm-steps per measurement at each N: the vector env steps "
        f"ARM_STEPS / N times, clamped to [{b.MIN_VECTOR_STEPS}, {b.MAX_VECTOR_STEPS}], the "
        f"plant kernel ARM_STEPS / N times, clamped to [{b.MIN_KERNEL_STEPS}, "
        f"{b.MAX_KERNEL_STEPS}]; at most {b.MAX_ARM_STEPS} (default: {b.DEFAULT_ARM_STEPS})",
    )
    bench.add_argument(
        "--repeats",
        type=int_in(1, b.MAX_REPEATS),
        default=b.DEFAULT_REPEATS,
        metavar="N",
        help=f"timed repeats per measurement, the best is kept, at most {b.MAX_REPEATS} "
        f"(default: {b.DEFAULT_REPEATS})",
    )
    bench.add_argument(
        "--train-rollouts",
        type=int_in(1, b.MAX_REPEATS),
        default=b.DEFAULT_TRAIN_ROLLOUTS,
        metavar="N",
        help=f"timed PPO iterations of the training loop, after one warm-up, at most "
        f"{b.MAX_REPEATS} (default: {b.DEFAULT_TRAIN_ROLLOUTS})",
    )
    bench.add_argument("--skip-suite", action="store_true", help="skip the test-suite timing")
    bench.add_argument(
        "--skip-train", action="store_true", help="skip the training loop (no torch import)"
    )
    bench.add_argument(
        "--out",
        type=_output_path,
        default=b.DEFAULT_OUT,
        metavar="PATH",
        help=f"where to write the markdown, the plot beside it with suffix .png (default: "
        f"{b.DEFAULT_OUT}; the tracked BENCHMARKS.md only when named)",
    )


MAX_WORKERS = 4096
"""Most --workers (cells run at once, each its own process)."""


def int_in(low: int, high: int, what: str = "") -> Any:
    """An argparse ``type`` for integers in ``[low, high]`` (ASCII digits), named in its errors."""

    def parse(text: str) -> int:
        value = ascii_int(text)
        if value is None or not low <= value <= high:
            unit = f" {what}" if what else ""
            raise argparse.ArgumentTypeError(
                f"expected an integer in [{low}, {high}]{unit}, got {text!r}"
            )
        return value

    return parse


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run_view(args: argparse.Namespace) -> int:
    """``dzarm view``: open a recording in the native viewer, or serve the web viewer."""
    path: Path = args.path
    if not path.is_file():
        print(f"dzarm view: error: no such recording {str(path)!r}", file=sys.stderr)
        return 2
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if rerun is None:
        print(
            "dzarm view: error: the `rerun` executable of rerun-sdk is not on PATH", file=sys.stderr
        )
        return 2
    if args.web:
        return subprocess.call([rerun, "--serve-web", "--bind", args.bind, str(path)])
    if not _has_display():
        print(
            f"dzarm view: no display to open a viewer window here (DISPLAY is not set).\n"
            f"  - on a machine with a display: pip install 'rerun-sdk==0.41.*' && rerun {path}\n"
            f"  - or here: dzarm view {path} --web, then open the printed http:// address\n"
            f"  - or drag {path.name} onto the web viewer of the same Rerun version (0.41)",
            file=sys.stderr,
        )
        return 1
    return subprocess.call([rerun, str(path)])


def _preflight(args: argparse.Namespace) -> tuple[Path, Path | None] | str:
    """Prove every output path of ``dzarm eval`` writable and distinct: (json, rrd) or an error.

    Runs before any simulation; also finishes or drops what an interrupted run left in --out.
    """
    from dzarm.eval import files

    out: Path = args.out
    markdown = out / "results.md"
    try:
        files.check_output_dir(out, "--out")
        json_out = files.check_output_file(args.json or out / "results.json", "--json")
        files.check_output_file(markdown, "results.md in --out")
        rrd = None
        if not args.no_rerun:
            rrd = files.check_output_file(args.rerun or out / "episodes.rrd", "--rerun")
        files.check_distinct(out, {"results.md": markdown, "--json": json_out, "--rerun": rrd})
        for flag, path in (("--json", json_out), ("--rerun", rrd)):
            if path is not None and not args.no_plots:
                _check_clear_of_figures(flag, path, out, args.scenarios, args.figure_format)
        files.recover_staging(out)
    except ValueError as exc:
        return str(exc)
    return json_out, rrd


def _check_clear_of_figures(
    flag: str, path: Path, out: Path, scenarios: Sequence[str], formats: Sequence[str]
) -> None:
    """Refuse a file inside --out where the figures go (a figure's suffix, a scenario's folder)."""
    try:
        inside = path.resolve().relative_to(out.resolve()).parts
    except ValueError:
        return
    if path.suffix.lstrip(".") in formats:
        raise ValueError(f"{flag} {str(path)!r}: a .{path.suffix.lstrip('.')} file in --out "
                         "may be overwritten by a figure; give another name")  # fmt: skip
    if len(scenarios) > 1 and inside[0] in scenarios:
        raise ValueError(f"{flag} {str(path)!r} is inside the folder of scenario "
                         f"{inside[0]!r}'s figures; give another path")  # fmt: skip


def _load_controllers(specs: Sequence[str], dt: float) -> list[Any] | str:
    """Build every controller before the run (the run then uses them), or a one-line error.

    A bad model thus fails early, before any simulation.
    """
    from dzarm.controllers import make_controller

    built = []
    for spec in specs:
        try:
            built.append(make_controller(spec, dt))
        except ValueError as exc:
            return str(exc)
        except Exception as exc:  # a model file from elsewhere can fail in any way
            return f"cannot load controller {spec!r}: {type(exc).__name__}: {exc}"
    return built


def run_eval(args: argparse.Namespace) -> int:
    """``dzarm eval``: evaluate, print the table, write the JSON and the figures."""
    from dzarm.envs.arm_env import resolve_scenario
    from dzarm.eval.files import StagedOutputs
    from dzarm.eval.harness import check_memory, evaluate, total_steps
    from dzarm.eval.progress import progress
    from dzarm.eval.report import format_ratio_table, format_table
    from dzarm.eval.score import missing_anchors, score_rows
    from dzarm.train.policy import trusting_pickle  # the CLI composes every layer

    if args.baseline is not None and args.baseline not in args.controllers:
        print(f"dzarm eval: error: --baseline {args.baseline!r} is not among --controllers "
              f"({','.join(args.controllers)})", file=sys.stderr)  # fmt: skip
        return 2
    outputs = _preflight(args)
    if isinstance(outputs, str):
        print(f"dzarm eval: error: {outputs}", file=sys.stderr)
        return 2
    json_out, rrd = outputs
    start = time.perf_counter()
    try:
        total = total_steps(args.scenarios, args.control_period)
    except ValueError as exc:  # e.g. a control period longer than the episode
        print(f"dzarm eval: error: {exc}", file=sys.stderr)
        return 2
    # The score's anchors run next to the controllers (cheap), unless already among them.
    added = [] if args.no_score else missing_anchors(args.controllers)
    try:
        check_memory(len(args.controllers) + len(added), args.scenarios, len(args.seeds),
                     args.control_period, traces=not args.no_plots or rrd is not None)  # fmt: skip
    except ValueError as exc:
        print(f"dzarm eval: error: {exc}", file=sys.stderr)
        return 2
    count = f"{len(args.controllers)}" + (f" (+{len(added)} anchors)" if added else "")
    desc = f"{len(args.scenarios)} scenario(s) x {count} x {len(args.seeds)} seed(s)"
    periods = {resolve_scenario(s, args.control_period).time.control_period
               for s in args.scenarios}  # fmt: skip
    with trusting_pickle(args.trust_pickle):
        built = _load_controllers(args.controllers, min(periods))
        if isinstance(built, str):
            print(f"dzarm eval: error: {built}", file=sys.stderr)
            return 2
        # Controllers are built for one period; scenarios of several periods rebuild per batch.
        controllers = [*(built if len(periods) == 1 else args.controllers), *added]
        with progress(total, desc) as bar:
            evaluation = evaluate(
                controllers,
                args.scenarios,
                args.seeds,
                control_period=args.control_period,
                progress=bar.update,
                traces=not args.no_plots or rrd is not None,  # else only the tables: metrics
            )
    scores = None if args.no_score else score_rows(evaluation)
    print(format_table(evaluation, scores=scores, added=added))
    markdown = format_table(evaluation, markdown=True, scores=scores, added=added)
    full, evaluation = evaluation, evaluation.only(c for c in evaluation.controllers
                                                   if c not in added)  # fmt: skip
    if args.baseline is not None:
        print("\n" + format_ratio_table(evaluation, args.baseline))
        markdown += "\n\n" + format_ratio_table(evaluation, args.baseline, markdown=True)
    stage = StagedOutputs(args.out, manifest=True)
    try:
        with stage:
            _write_eval_outputs(args, stage, full, evaluation, markdown, json_out, rrd, scores,
                                added)  # fmt: skip
        print(f"\nwrote {json_out} and {args.out / 'results.md'}")
        if not args.no_plots:
            print(f"wrote figures to {args.out}/")
        if rrd is not None:
            print(f"wrote {rrd} ({rrd.stat().st_size / 1e6:.1f} MB; open it with: "
                  f"dzarm view {rrd})")  # fmt: skip
        if stage.removed:
            print(f"removed {len(stage.removed)} file(s) of the previous run in {args.out}/ "
                  "that this run did not write again")  # fmt: skip
    except KeyboardInterrupt:
        print("\n" + stage.interrupted("dzarm eval"), file=sys.stderr)
        return 130
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


def _write_eval_outputs(
    args: argparse.Namespace,
    stage: StagedOutputs,
    full: Evaluation,
    evaluation: Evaluation,
    markdown: str,
    json_out: Path,
    rrd: Path | None,
    scores: Sequence[ScoreRow] | None,
    added: Sequence[str],
) -> None:
    """Write the JSON, the markdown, the figures and the recording into ``stage``."""
    from dzarm.eval.files import write_text
    from dzarm.eval.progress import progress
    from dzarm.eval.report import write_json

    write_json(full, stage.path(json_out), scores, added)
    write_text(stage.path(args.out / "results.md"), markdown + "\n")
    if not args.no_plots:
        from dzarm.eval.figures import DEFAULT_DPI, paper_figures, rms_chart

        look = {"formats": args.figure_format, "dpi": args.dpi or DEFAULT_DPI}
        with progress(len(evaluation.scenarios) + 1, "figures", unit="scenario") as bar:
            for scenario in evaluation.scenarios:
                folder = args.out if len(evaluation.scenarios) == 1 else args.out / scenario
                paper_figures(evaluation, scenario, stage.path(folder), **look)
                bar.update(1)
            rms_chart(evaluation, stage.path(args.out / "rms_errors.png"), **look)
            bar.update(1)
    if rrd is not None:
        from dzarm.eval.recording import write_recording

        with progress(len(evaluation.episodes), "recording", unit="episode") as bar:
            write_recording(evaluation, stage.path(rrd), args.rerun_decimate,
                            progress=bar.update, full_rate=args.rerun_full_rate)  # fmt: skip


def residual_training(config: Any = None) -> tuple[Any, int]:
    """The SB3 model ``dzarm train`` builds for ``config`` (its defaults), and the hold.

    ``dzarm bench`` times its training loop; this layer may import :mod:`dzarm.train`.
    """
    import torch

    from dzarm.train.config import TrainConfig
    from dzarm.train.residual_env import ResidualVectorEnv
    from dzarm.train.train import _make_model
    from dzarm.train.vec_env import SB3VecEnv

    config = TrainConfig() if config is None else config
    torch.set_num_threads(config.threads)
    env = SB3VecEnv(ResidualVectorEnv(config.n_envs, config.scenario, config.residual))
    env.seed(config.seed)
    return _make_model(config, env, None), config.hold


def run_bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``dzarm bench``: measure, print the summary, write the markdown and the plot."""
    from dzarm.eval import bench
    from dzarm.eval.files import check_distinct, check_output_file, recover_staging

    plot = bench.plot_path(args.out)
    try:
        check_output_file(args.out, "--out")
        check_output_file(plot, "the plot beside --out")
        check_distinct(args.out.parent, {"the plot beside --out": plot, "--out": args.out})
        recover_staging(args.out.parent)
    except ValueError as exc:
        print(f"dzarm bench: error: {exc}", file=sys.stderr)
        return 2
    defaults = build_parser().parse_args(["bench", "--out", str(args.out)])
    return bench.run_bench(
        out=args.out,
        command=shlex.join(["dzarm", *argv]),
        skip_suite=args.skip_suite,
        training=None if args.skip_train else residual_training,
        default_run=vars(args) == vars(defaults),
        steps=args.steps,
        resets=args.resets,
        sizes=args.sizes,
        arm_steps=args.arm_steps,
        repeats=args.repeats,
        train_rollouts=args.train_rollouts,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dzarm`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if not argv:  # `dzarm` alone: what it can do, not an error
        parser.print_help()
        return 0
    args = parser.parse_args(argv)
    if args.command == "eval":
        try:
            return run_eval(args)
        except KeyboardInterrupt:  # before the outputs were staged: nothing was written
            from dzarm.eval.files import StagedOutputs

            print("\n" + StagedOutputs(args.out).interrupted("dzarm eval"), file=sys.stderr)
            return 130
    if args.command == "view":
        return run_view(args)
    if args.command == "train":
        return run_train(args, parser)
    if args.command == "sweep":
        return run_sweep(args)
    if args.command == "benchmark":
        return run_benchmark(args, argv)
    if args.command == "bench":
        return run_bench(args, argv)
    raise AssertionError(args.command)  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
