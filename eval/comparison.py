"""The controller comparison behind ``dzarm eval``, as one function for Python users.

:func:`compare` checks every output path, builds the controllers, runs
:func:`dzarm.eval.harness.evaluate`, and writes ``results.json``, ``results.md``, the figures and
the Rerun recording together (:class:`dzarm.eval.files.StagedOutputs`: an interrupted run leaves
the earlier outputs whole). It returns the tables and what it wrote; printing is the caller's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dzarm.eval.files import StagedOutputs
    from dzarm.eval.harness import Evaluation
    from dzarm.eval.score import ScoreRow

DEFAULT_CONTROLLERS = ("hinf", "case1", "case1+v", "hinf-proj", "hinf+dzi", "residual")
"""The controllers of ``dzarm eval`` with no flags: the paper's four, hinf+dzi, the residual."""


class OutputsInterrupted(KeyboardInterrupt):
    """A Ctrl-C while the outputs were staged; ``stage`` tells whether they were complete."""

    def __init__(self, stage: StagedOutputs) -> None:
        super().__init__()
        self.stage = stage


@dataclass
class Comparison:
    """What :func:`compare` ran and wrote.

    Attributes:
        evaluation: The episodes of the requested controllers.
        full: The same with the score's anchors that ran beside them.
        table: The plain-text results table (with the score unless ``score=False``).
        ratio_table: The error ratios to ``baseline``, or None without one.
        json: The JSON written. markdown: the ``results.md`` written.
        figures: Whether the figures were drawn into ``out``.
        recording: The ``.rrd`` written, or None.
        removed: Files of the previous run in ``out`` that this run did not write again.
    """

    evaluation: Evaluation
    full: Evaluation
    table: str
    ratio_table: str | None
    json: Path
    markdown: Path
    figures: bool
    recording: Path | None
    removed: list[Path] = field(default_factory=list)


@dataclass(frozen=True)
class Looks:
    """How the outputs look: figure formats, PNG resolution and the recording's sampling."""

    figure_formats: Sequence[str] = ("png",)
    dpi: int | None = None
    rerun_decimate: int | None = None
    rerun_full_rate: bool = False


def preflight(
    out: Path,
    json_path: Path | None,
    rerun: Path | None,
    scenarios: Sequence[str],
    plots: bool,
    formats: Sequence[str],
) -> tuple[Path, Path | None]:
    """Prove every output path writable and distinct: (json, rrd; None for no recording).

    Runs before any simulation; also finishes or drops what an interrupted run left in ``out``.

    Raises:
        ValueError: One line naming the flag and the path.
    """
    from dzarm.eval import files

    markdown = out / "results.md"
    files.check_output_dir(out, "--out")
    json_out = files.check_output_file(json_path or out / "results.json", "--json")
    files.check_output_file(markdown, "results.md in --out")
    rrd = None if rerun is None else files.check_output_file(rerun, "--rerun")
    files.check_distinct(out, {"results.md": markdown, "--json": json_out, "--rerun": rrd})
    for flag, path in (("--json", json_out), ("--rerun", rrd)):
        if path is not None and plots:
            _check_clear_of_figures(flag, path, out, scenarios, formats)
    files.recover_staging(out)
    return json_out, rrd


def _check_clear_of_figures(
    flag: str, path: Path, out: Path, scenarios: Sequence[str], formats: Sequence[str]
) -> None:
    """Refuse a file inside ``out`` where figures go (a figure's suffix, a scenario's folder)."""
    try:
        inside = path.resolve().relative_to(out.resolve()).parts
    except ValueError:
        return
    suffix = path.suffix.lstrip(".")
    if suffix in formats:
        raise ValueError(
            f"{flag} {str(path)!r}: a .{suffix} file in --out may be overwritten by a figure; "
            "give another name"
        )
    if len(scenarios) > 1 and inside[0] in scenarios:
        raise ValueError(
            f"{flag} {str(path)!r} is inside the folder of scenario {inside[0]!r}'s figures; "
            "give another path"
        )


def load_controllers(specs: Sequence[str], control_period: float) -> list[Any]:
    """Build every controller before the run, so that a bad model fails before any simulation.

    Raises:
        ValueError: One line; a model file from elsewhere can fail in any way, named here.
    """
    from dzarm.controllers import make_controller

    built = []
    for spec in specs:
        try:
            built.append(make_controller(spec, control_period))
        except ValueError:
            raise
        except Exception as exc:
            raise ValueError(
                f"cannot load controller {spec!r}: {type(exc).__name__}: {exc}"
            ) from None
    return built


def compare(
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    scenarios: Sequence[str] = ("paper",),
    seeds: Sequence[int] = (0,),
    *,
    out: str | Path = "results",
    json_path: str | Path | None = None,
    plots: bool = True,
    score: bool = True,
    baseline: str | None = None,
    rerun: str | Path | None = None,
    recording: bool = True,
    control_period: float | None = None,
    looks: Looks = Looks(),
) -> Comparison:
    """Run ``controllers`` on ``scenarios`` x ``seeds`` and write the results into ``out``.

    Args:
        controllers: Registered names or specs such as ``residual:PATH.safetensors``.
        scenarios: Scenario names.
        seeds: Episode seeds.
        out: Folder of ``results.json``, ``results.md`` and the figures.
        json_path: Where the JSON goes (default ``out/results.json``).
        plots: Draw the figures.
        score: Add the normalised score, and run its anchors (``case1`` and ``oracle``)
            when they are not among ``controllers``.
        baseline: Also make the error-ratio table against this controller.
        rerun: Where the recording goes (default ``out/episodes.rrd``).
        recording: Write the Rerun recording.
        control_period: Override the scenarios' control period [s].
        looks: Figure formats, resolution and the recording's sampling.

    Raises:
        ValueError: A one-line reason, before any simulation.
        KeyboardInterrupt: :class:`OutputsInterrupted` once the outputs were being staged.
    """
    from dzarm.envs.arm_env import resolve_scenario
    from dzarm.eval import harness
    from dzarm.eval.progress import progress
    from dzarm.eval.score import missing_anchors

    out = Path(out)
    controllers, scenarios, seeds = list(controllers), list(scenarios), list(seeds)
    default_rrd = out / "episodes.rrd"
    rerun_path = None if not recording else Path(rerun) if rerun else default_rrd
    if baseline is not None and baseline not in controllers:
        raise ValueError(
            f"--baseline {baseline!r} is not among --controllers ({','.join(controllers)})"
        )
    json_out, rrd = preflight(
        out,
        Path(json_path) if json_path else None,
        rerun_path,
        scenarios,
        plots,
        looks.figure_formats,
    )
    total = harness.total_steps(scenarios, control_period)  # e.g. a period > the episode
    added = missing_anchors(controllers) if score else []
    traces = plots or rrd is not None  # else only the tables: metrics
    harness.check_memory(
        len(controllers) + len(added), scenarios, len(seeds), control_period, traces=traces
    )
    count = f"{len(controllers)}" + (f" (+{len(added)} anchors)" if added else "")
    desc = f"{len(scenarios)} scenario(s) x {count} x {len(seeds)} seed(s)"
    periods = {resolve_scenario(s, control_period).time.control_period for s in scenarios}
    built = load_controllers(controllers, min(periods))
    # Controllers are built for one period; scenarios of several periods rebuild per batch.
    runs = [*(built if len(periods) == 1 else controllers), *added]
    with progress(total, desc) as bar:
        full = harness.evaluate(
            runs,
            scenarios,
            seeds,
            control_period=control_period,
            progress=bar.update,
            traces=traces,
        )
    return _report(full, out, json_out, rrd, added, baseline, plots, score, looks)


def _report(
    full: Evaluation,
    out: Path,
    json_out: Path,
    rrd: Path | None,
    added: Sequence[str],
    baseline: str | None,
    plots: bool,
    score: bool,
    looks: Looks,
) -> Comparison:
    """Make the tables of ``full`` and write every output of :func:`compare` together."""
    from dzarm.eval.files import StagedOutputs
    from dzarm.eval.report import format_ratio_table, format_table
    from dzarm.eval.score import score_rows

    scores = score_rows(full) if score else None
    table = format_table(full, scores=scores, added=added, score=score)
    markdown = format_table(full, markdown=True, scores=scores, added=added, score=score)
    evaluation = full.only(c for c in full.controllers if c not in added)
    ratio = None
    if baseline is not None:
        ratio = format_ratio_table(evaluation, baseline)
        markdown += "\n\n" + format_ratio_table(evaluation, baseline, markdown=True)
    stage = StagedOutputs(out, manifest=True)
    try:
        with stage:
            _write(
                stage, out, full, evaluation, markdown, json_out, rrd, scores, added, plots, looks
            )
    except KeyboardInterrupt:
        raise OutputsInterrupted(stage) from None
    return Comparison(
        evaluation,
        full,
        table,
        ratio,
        json_out,
        out / "results.md",
        plots,
        rrd,
        list(stage.removed),
    )


def _write(
    stage: StagedOutputs,
    out: Path,
    full: Evaluation,
    evaluation: Evaluation,
    markdown: str,
    json_out: Path,
    rrd: Path | None,
    scores: Sequence[ScoreRow] | None,
    added: Sequence[str],
    plots: bool,
    looks: Looks,
) -> None:
    """Write the JSON, the markdown, the figures and the recording into ``stage``."""
    from dzarm.eval import figures, recording, report
    from dzarm.eval.files import write_text
    from dzarm.eval.progress import progress

    report.write_json(full, stage.path(json_out), scores, added)
    write_text(stage.path(out / "results.md"), markdown + "\n")
    if plots:
        # The figures show what the table shows: the anchors run for the score too, the
        # privileged oracle drawn as a reference (grey, dashed).
        formats, dpi = looks.figure_formats, looks.dpi or figures.DEFAULT_DPI
        with progress(len(full.scenarios) + 1, "figures", unit="scenario") as bar:
            for scenario in full.scenarios:
                folder = out if len(full.scenarios) == 1 else out / scenario
                figures.paper_figures(full, scenario, stage.path(folder), formats=formats, dpi=dpi)
                bar.update(1)
            figures.rms_chart(full, stage.path(out / "rms_errors.png"), formats=formats, dpi=dpi)
            bar.update(1)
    if rrd is not None:
        with progress(len(evaluation.episodes), "recording", unit="episode") as bar:
            recording.write_recording(
                evaluation,
                stage.path(rrd),
                looks.rerun_decimate,
                progress=bar.update,
                full_rate=looks.rerun_full_rate,
            )
