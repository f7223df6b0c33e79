"""The subcommands of ``dzarm`` beyond ``eval`` and ``view``: their flags and their one call.

``speed`` (``bench``, its old name, warns), ``train``, ``sweep`` and ``benchmark``; each runner
turns a ``ValueError`` of its library function into one line ``dzarm CMD: error: ...`` (exit
code 2).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from dzarm.train.cli_args import (
    Parser,
    int_in,
    output_path_arg,
    parse_seeds,
    parse_sizes,
    positive_seconds,
)
from dzarm.train.sweep_manifest import MAX_CELLS

MAX_WORKERS = 4096
"""Most --workers (cells run at once, each its own process)."""


def fail(command: str, error: object) -> int:
    """Print ``dzarm COMMAND: error: ERROR`` on stderr; the exit code 2."""
    print(f"dzarm {command}: error: {error}", file=sys.stderr)
    return 2


def add_train_parser(sub: argparse._SubParsersAction[Parser]) -> None:
    """``dzarm train``: one flag per :class:`dzarm.train.config.TrainConfig` field."""
    from dzarm.train.config import add_arguments

    train = sub.add_parser(
        "train",
        help="train a policy with SB3: a residual on an analytic controller, or pure RL (--task)",
        description="Train a policy with Stable-Baselines3: a residual on top of an analytic "
        "controller (--task residual, docs/model.md §5) or pure RL on dzarm/DeadZoneArmTrack-v0 "
        "(--task track). Every flag is a field of dzarm.train.config.TrainConfig.",
    )
    add_arguments(train)


def add_sweep_parser(sub: argparse._SubParsersAction[Parser]) -> None:
    """``dzarm sweep MANIFEST`` and ``dzarm sweep report DIR``."""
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
        type=output_path_arg,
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
        type=positive_seconds,
        default=None,
        metavar="SECONDS",
        help="evaluation episode length (default: each scenario's own)",
    )


def add_benchmark_parser(sub: argparse._SubParsersAction[Parser]) -> None:
    """``dzarm benchmark``: the RL benchmark under its protocol."""
    parser = sub.add_parser(
        "benchmark",
        help="the RL benchmark's table and learning curves under a fixed protocol",
        description="Report the RL benchmark (benchmarks/track-v1.toml): the fixed rows are "
        "evaluated here, the learned rows come from their sweeps' finished cells (mean and 95%% "
        "bootstrap interval over training seeds of the normalised score and the raw errors, "
        "IQM over scenarios, budgets, learning curves). --run first runs (or resumes) every "
        "learned row's sweep; --smoke runs all of it with tiny budgets and 2 seeds.",
    )
    parser.add_argument(
        "--protocol",
        type=Path,
        default=Path("benchmarks/track-v1.toml"),
        metavar="FILE",
        help="the protocol (default: benchmarks/track-v1.toml)",
    )
    parser.add_argument(
        "--out",
        type=output_path_arg,
        default=Path("results/benchmark"),
        metavar="DIR",
        help="where benchmark.md, .json and learning_curves.png go (default: results/benchmark)",
    )
    parser.add_argument(
        "--run",
        action="store_true",
        help="run or resume every learned row's sweep first (hours: see README)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny budgets, 2 training seeds, one short evaluation episode; the "
        "sweeps go under --out (minutes; checks the whole pipeline)",
    )
    parser.add_argument(
        "--workers",
        type=int_in(1, MAX_WORKERS),
        default=None,
        metavar="N",
        help=f"cells run at once, at most {MAX_WORKERS} (default: every core)",
    )


def add_speed_parsers(sub: argparse._SubParsersAction[Parser]) -> None:
    """``dzarm speed``, and ``dzarm bench`` with the same flags (the old name)."""
    speed = sub.add_parser(
        "speed",
        help="measure the simulator's speed against its roofline; write results/SPEED.md",
        description="The plant-only roofline (one core), arm-steps/s against N of the plant "
        "kernel and the vector env (random and closed loop with hinf), single-env steps/s and "
        "resets/s against Acrobot-v1, memory per arm, the test-suite wall time (one batch per "
        "scenario and evaluate()) and the residual training loop split by part, with pass/fail "
        "against the targets. Writes the markdown and a log-log plot (.png) beside it. "
        "--against REV also times this tree and git revision REV side by side. Not the RL "
        "benchmark: that is `dzarm benchmark`.",
    )
    _add_speed_arguments(speed)
    bench = sub.add_parser(
        "bench",
        help="deprecated: the old name of `dzarm speed` (same flags)",
        description="Deprecated: the old name of `dzarm speed`, with the same flags.",
    )
    _add_speed_arguments(bench)


def run_speed(
    args: argparse.Namespace, argv: Sequence[str], parser: argparse.ArgumentParser
) -> int:
    """``dzarm speed``: :func:`dzarm.eval.speed.speed`, then print the summary."""
    from dzarm.eval import speed

    if args.command == "bench":
        print(
            "dzarm bench: warning: `dzarm bench` is deprecated; use `dzarm speed` (the same "
            f"flags; its default report is {speed.DEFAULT_OUT})",
            file=sys.stderr,
        )
    defaults = parser.parse_args([args.command, "--out", str(args.out)])
    try:
        result, paths = speed.speed(
            out=args.out,
            command=shlex.join(["dzarm", *argv]),
            skip_suite=args.skip_suite,
            training=None if args.skip_train else _residual_training,
            default_run=vars(args) == vars(defaults),
            against=args.against,
            steps=args.steps,
            resets=args.resets,
            sizes=args.sizes,
            arm_steps=args.arm_steps,
            repeats=args.repeats,
            train_rollouts=args.train_rollouts,
        )
    except ValueError as exc:
        return fail("speed", exc)
    print(speed.format_text(result))
    print(
        f"\nwrote {paths[0]} and {paths[1]} ({result.seconds:.1f} s, "
        f"{result.cpu_seconds:.1f} s of CPU)"
    )
    return 0


def _residual_training() -> tuple[object, int]:
    from dzarm.train.train import residual_training

    return residual_training()


def run_train(args: argparse.Namespace) -> int:
    """``dzarm train``: validate the settings and the output folder, then train."""
    from dzarm.eval.files import check_output_dir
    from dzarm.train.config import config_from_args

    try:
        config = config_from_args(args)
        check_output_dir(Path(config.out) / config.name, "--out")
    except ValueError as exc:
        return fail("train", exc)
    from dzarm.train import train  # torch: seconds to import, only once the flags hold

    try:
        train.train(config)
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        return fail("train", exc)
    except KeyboardInterrupt:
        return 130
    return 0


def run_sweep(args: argparse.Namespace) -> int:
    """``dzarm sweep``: list, run or report a sweep (:func:`dzarm.train.sweep.sweep`)."""
    from dzarm.train import sweep as sw

    try:
        if args.manifest == "report":
            if args.folder is None:
                return fail("sweep", "`dzarm sweep report DIR` needs the sweep's folder")
            from dzarm.eval.files import check_output_dir
            from dzarm.train.sweep_report import write_report

            check_output_dir(args.folder, "DIR")
            for path in write_report(args.folder):
                print(f"wrote {path}")
            return 0
        if args.folder is not None:
            return fail("sweep", f"unexpected argument {args.folder!r} (one MANIFEST per sweep)")
        evaluation = {
            "scenarios": args.eval_scenarios and args.eval_scenarios.split(","),
            "seeds": args.eval_seeds,
            "seconds": args.eval_seconds,
        }
        plan = sw.plan_sweep(args.manifest, args.out, args.set, args.grid, evaluation)
        if args.dry_run:
            cells = plan.cells()
            print(f"sweep {plan.name}: {len(cells)} cells")
            print(sw.describe_cells(cells, args.out))
            return 0
        outcome = sw.sweep(plan, args.out, address=args.address, workers=args.workers)
    except (ValueError, sw.MissingDependency) as exc:
        return fail("sweep", exc)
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


def run_benchmark(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``dzarm benchmark``: :func:`dzarm.train.benchmark.benchmark`, then the files it wrote."""
    from dzarm.train import benchmark as bm
    from dzarm.train.sweep import MissingDependency

    try:
        paths = bm.benchmark(
            args.protocol,
            args.out,
            run=args.run,
            smoke=args.smoke,
            workers=args.workers,
            command="dzarm " + " ".join(argv),
        )
    except (ValueError, MissingDependency) as exc:
        return fail("benchmark", exc)
    except KeyboardInterrupt:
        print(
            "\ndzarm benchmark: interrupted; finished cells are kept, rerun to resume",
            file=sys.stderr,
        )
        return 130
    for path in paths:
        print(f"wrote {path}")
    return 0


def _add_speed_arguments(parser: argparse.ArgumentParser) -> None:
    from dzarm.eval import speed as b

    sizes = ",".join(map(str, b.DEFAULT_SIZES))
    parser.add_argument(
        "--steps",
        type=int_in(1, b.MAX_STEPS),
        default=b.DEFAULT_STEPS,
        metavar="N",
        help=f"single-env steps per timed repeat, at most {b.MAX_STEPS} (default: "
        f"{b.DEFAULT_STEPS})",
    )
    parser.add_argument(
        "--resets",
        type=int_in(1, b.MAX_STEPS),
        default=b.DEFAULT_RESETS,
        metavar="N",
        help=f"single-env resets per timed repeat, at most {b.MAX_STEPS} (default: "
        f"{b.DEFAULT_RESETS})",
    )
    parser.add_argument(
        "--sizes",
        type=parse_sizes,
        default=list(b.DEFAULT_SIZES),
        help=f"comma list of at most {b.MAX_SIZES} batch sizes N, each in [1, {b.MAX_SIZE}]: "
        f"one size measurement takes about {b.BYTES_PER_ARM} B per arm, and the limit keeps "
        f"it within {b.MEMORY_BUDGET // 2**30} GiB (default: {sizes})",
    )
    parser.add_argument(
        "--arm-steps",
        type=int_in(1, b.MAX_ARM_STEPS),
        default=b.DEFAULT_ARM_STEPS,
        help=f"approximate arm-steps per measurement at each N: the vector env steps "
        f"ARM_STEPS / N times, clamped to [{b.MIN_VECTOR_STEPS}, {b.MAX_VECTOR_STEPS}], the "
        f"plant kernel ARM_STEPS / N times, clamped to [{b.MIN_KERNEL_STEPS}, "
        f"{b.MAX_KERNEL_STEPS}]; at most {b.MAX_ARM_STEPS} (default: {b.DEFAULT_ARM_STEPS})",
    )
    parser.add_argument(
        "--repeats",
        type=int_in(1, b.MAX_REPEATS),
        default=b.DEFAULT_REPEATS,
        metavar="N",
        help=f"timed repeats per measurement, the best is kept, at most {b.MAX_REPEATS} "
        f"(default: {b.DEFAULT_REPEATS})",
    )
    parser.add_argument(
        "--train-rollouts",
        type=int_in(1, b.MAX_REPEATS),
        default=b.DEFAULT_TRAIN_ROLLOUTS,
        metavar="N",
        help=f"timed PPO iterations of the training loop, after one warm-up, at most "
        f"{b.MAX_REPEATS} (default: {b.DEFAULT_TRAIN_ROLLOUTS})",
    )
    parser.add_argument("--skip-suite", action="store_true", help="skip the test-suite timing")
    parser.add_argument(
        "--skip-train", action="store_true", help="skip the training loop (no torch import)"
    )
    parser.add_argument(
        "--out",
        type=output_path_arg,
        default=b.DEFAULT_OUT,
        metavar="PATH",
        help=f"where to write the markdown, the plot beside it with suffix .png (default: "
        f"{b.DEFAULT_OUT}; the tracked docs/speed.md only when named)",
    )
    parser.add_argument(
        "--against",
        default=None,
        metavar="REV",
        help="also time the closed-loop vector env and the test suite of this tree and of git "
        "revision REV (e.g. a tag) side by side, in turns, and report their ratio",
    )
