"""The ``dzarm`` command line, the composition root: each subcommand parses, calls one function.

=====================  ==================================================================
``dzarm eval``         :func:`dzarm.eval.compare` (the paper comparison with no flags)
``dzarm view``         :func:`dzarm.eval.viewer.view`
``dzarm speed``        :func:`dzarm.eval.speed.speed` (``dzarm bench``: the old name, warns)
``dzarm train``        :func:`dzarm.train.train.train`
``dzarm sweep``        :func:`dzarm.train.sweep.sweep`, ``sweep report``:
                       :func:`dzarm.train.sweep_report.write_report`
``dzarm benchmark``    :func:`dzarm.train.benchmark.benchmark` (the RL benchmark)
=====================  ==================================================================

It sits in the top layer because it composes all of them (``--trust-pickle`` is
:func:`dzarm.train.policy.trusting_pickle`). Errors are one line ``dzarm CMD: error: ...`` with
exit code 2, a Ctrl-C is one line with exit code 130. ``python -m dzarm.train.cli`` runs it too.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from dzarm.eval.comparison import DEFAULT_CONTROLLERS
from dzarm.train import cli_commands
from dzarm.train.cli_args import (
    MAX_DECIMATE,
    MAX_PERIOD,
    MAX_SEEDS,
    MIN_PERIOD,
    Parser,
    control_period,
    controller_list,
    controller_name,
    decimation,
    dpi,
    figure_formats,
    output_path_arg,
    package_version,
    parse_seeds,
    parse_sizes,
    scenario_list,
)

__all__ = [
    "DEFAULT_CONTROLLERS",
    "MAX_SEEDS",
    "build_parser",
    "controller_list",
    "main",
    "parse_seeds",
    "parse_sizes",
    "scenario_list",
]


def build_parser() -> argparse.ArgumentParser:
    """The ``dzarm`` parser with its subcommands."""
    parser = Parser(
        prog="dzarm",
        description="Dead-zone two-link arm: evaluate, view, train and benchmark controllers.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    _add_eval_parser(sub)
    _add_view_parser(sub)
    cli_commands.add_speed_parsers(sub)
    cli_commands.add_train_parser(sub)
    cli_commands.add_sweep_parser(sub)
    cli_commands.add_benchmark_parser(sub)
    return parser


def _add_eval_parser(sub: argparse._SubParsersAction[Parser]) -> None:
    ev = sub.add_parser(
        "eval",
        help="run controllers on scenarios x seeds; print the table, write JSON and figures",
        description="Run controllers on scenarios x seeds. With no flags: the paper comparison.",
    )
    ev.add_argument(
        "--scenarios",
        type=scenario_list,
        default=["paper"],
        help="comma list of scenarios, or the sets 'test' (held-out) and 'all' (default: paper)",
    )
    ev.add_argument(
        "--controllers",
        type=controller_list,
        default=list(DEFAULT_CONTROLLERS),
        help="comma list of controllers: registered names, residual:PATH.safetensors / "
        "track:PATH.safetensors for a saved policy (dzarm train --task residual / track), or "
        "MODULE:FACTORY for your own (a Controller class or callable in MODULE, importable from "
        "the current folder, called as FACTORY(control_period=h)) (default: "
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
        type=output_path_arg,
        default=Path("results"),
        help="output folder for results.json and figures (default: results)",
    )
    ev.add_argument(
        "--json",
        type=output_path_arg,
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
        type=figure_formats,
        default=["png"],
        metavar="LIST",
        help="comma list of figure formats among png, pdf, svg (default: png)",
    )
    ev.add_argument(
        "--dpi",
        type=dpi,
        default=None,
        metavar="N",
        help="resolution of PNG figures [dots per inch] (default: 200)",
    )
    ev.add_argument(
        "--baseline",
        type=controller_name,
        default=None,
        metavar="NAME",
        help="also print each controller's error ratio to this one's",
    )
    ev.add_argument(
        "--rerun",
        type=output_path_arg,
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
        type=decimation,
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
        type=control_period,
        default=None,
        metavar="SECONDS",
        help=f"override the scenarios' control period, in [{MIN_PERIOD:g}, {MAX_PERIOD:g}] "
        "(default: 0.0005)",
    )


def _add_view_parser(sub: argparse._SubParsersAction[Parser]) -> None:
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


def run_eval(args: argparse.Namespace) -> int:
    """``dzarm eval``: :func:`dzarm.eval.compare`, then print the tables and what it wrote."""
    from dzarm.eval import comparison
    from dzarm.train.policy import trusting_pickle

    start = time.perf_counter()
    looks = comparison.Looks(
        args.figure_format, args.dpi, args.rerun_decimate, args.rerun_full_rate
    )
    try:
        with trusting_pickle(args.trust_pickle):
            done = comparison.compare(
                args.controllers,
                args.scenarios,
                args.seeds,
                out=args.out,
                json_path=args.json,
                plots=not args.no_plots,
                score=not args.no_score,
                baseline=args.baseline,
                rerun=args.rerun,
                recording=not args.no_rerun,
                control_period=args.control_period,
                looks=looks,
            )
    except ValueError as exc:
        return cli_commands.fail("eval", exc)
    print(done.table)
    if done.ratio_table is not None:
        print("\n" + done.ratio_table)
    print(f"\nwrote {done.json} and {done.markdown}")
    if done.figures:
        print(f"wrote figures to {args.out}/")
    if done.recording is not None:
        size = done.recording.stat().st_size / 1e6
        print(f"wrote {done.recording} ({size:.1f} MB; open it with: dzarm view {done.recording})")
    if done.removed:
        print(
            f"removed {len(done.removed)} file(s) of the previous run in {args.out}/ "
            "that this run did not write again"
        )
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


def run_view(args: argparse.Namespace) -> int:
    """``dzarm view``: :func:`dzarm.eval.viewer.view`; no display is exit code 1."""
    from dzarm.eval import viewer

    try:
        return viewer.view(args.path, web=args.web, bind=args.bind)
    except ValueError as exc:
        return cli_commands.fail("view", exc)
    except viewer.NoDisplay as exc:
        print(f"dzarm view: {exc}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dzarm`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if not argv:  # `dzarm` alone: what it can do, not an error
        parser.print_help()
        return 0
    args = parser.parse_args(argv)
    runs = {
        "eval": lambda: run_eval(args),
        "view": lambda: run_view(args),
        "train": lambda: cli_commands.run_train(args),
        "sweep": lambda: cli_commands.run_sweep(args),
        "benchmark": lambda: cli_commands.run_benchmark(args, argv),
        "speed": lambda: cli_commands.run_speed(args, argv, parser),
        "bench": lambda: cli_commands.run_speed(args, argv, parser),
    }
    try:
        return runs[args.command]()
    except KeyboardInterrupt as exc:
        from dzarm.eval.files import StagedOutputs

        if args.command in ("eval", "speed", "bench"):  # their outputs appear together
            name = {"bench": "speed"}.get(args.command, args.command)
            out = args.out if args.command == "eval" else args.out.parent
            stage = getattr(exc, "stage", None) or StagedOutputs(out)
            print("\n" + stage.interrupted(f"dzarm {name}"), file=sys.stderr)
            return 130
        raise


if __name__ == "__main__":
    sys.exit(main())
