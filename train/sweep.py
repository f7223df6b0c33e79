"""``dzarm sweep``: many training runs (cells) on Ray, each trained, evaluated and kept on disk.

A sweep is a manifest of cells (:mod:`dzarm.train.sweep_manifest`). Each cell is one
``dzarm train`` run in ``OUT/cells/<id>/``, then one harness evaluation of its final model next
to a reference controller, with the same evaluation seeds for every cell: a residual policy
(``task = "residual"``) next to its base controller, a pure-RL policy of the Track task
(``task = "track"``) next to :data:`TRACK_REFERENCE`, the analytic law it has to beat, so that
both kinds of cell report an error ratio to the same kind of baseline.

Cells run as plain Ray tasks (one CPU each, torch on one thread) on a local Ray instance that
the sweep starts, or on an existing cluster (``address``). A cell writes ``result.json`` last,
atomically; a cell with a finished ``result.json`` is skipped on the next run, an unfinished
one resumes from its newest checkpoint (:class:`dzarm.train.train.TrainingRun`). A cell that
raises, or whose policy diverges in the evaluation, is recorded with its error; the others go
on. This module imports Ray only when a sweep runs.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

from dzarm.eval.files import write_bytes, write_text
from dzarm.train.config import TrainConfig
from dzarm.train.sweep_manifest import (
    CELL_FILES,
    FINISHED,
    INSTALL_HINT,
    MAX_CELLS,
    RESULT_VERSION,
    TRACK_REFERENCE,
    TRAIN_FIELDS,
    Cell,
    ClusterUnreachable,
    EvaluationPlan,
    Manifest,
    ManifestError,
    MissingDependency,
    cell_state,
    cells_dir,
    check_manifest,
    describe_cells,
    manifest_from_out,
    merge_flags,
    read_manifest,
)

__all__ = [
    "MAX_CELLS",
    "TRAIN_FIELDS",
    "Cell",
    "EvaluationPlan",
    "Manifest",
    "ManifestError",
    "MissingDependency",
    "SweepOutcome",
    "cell_state",
    "check_manifest",
    "describe_cells",
    "manifest_from_out",
    "merge_flags",
    "plan_sweep",
    "read_manifest",
    "run_sweep",
    "sweep",
]


def require_ray() -> Any:
    """Import Ray, or say how to install it."""
    try:
        import ray
    except ImportError:
        raise MissingDependency(
            f"dzarm sweep runs its cells on Ray, which is not installed here: {INSTALL_HINT}"
        ) from None
    return ray


def _node() -> dict[str, Any]:
    info: dict[str, Any] = {"hostname": socket.gethostname(), "pid": os.getpid(), "node_id": None}
    try:
        import ray

        if ray.is_initialized():
            info["node_id"] = ray.get_runtime_context().get_node_id()
    except ImportError:
        pass
    return info


def _final_model_done(config: TrainConfig) -> Path | None:
    """The final model of a cell whose training already reached its budget, if any."""
    final = Path(config.out) / config.name / "final_model.safetensors"
    try:
        recipe = json.loads(final.with_suffix(".json").read_text())
    except (OSError, ValueError):
        return None
    if final.is_file() and int(recipe.get("timesteps", -1)) >= config.timesteps:
        return final
    return None


def _train(cell: Cell, cells: Path) -> Path:
    """Train the cell's policy, resuming from its newest checkpoint; returns the final model."""
    from dzarm.train.train import RUN_FILES, read_latest_checkpoint, train

    config = cell.train_config(cells)
    done = _final_model_done(config)
    if done is not None:
        print(f"training already done: {done}")
        return done
    folder = cells / cell.id
    if read_latest_checkpoint(folder) is not None:
        config = replace(config, resume=True)
    elif any((folder / name).exists() for name in RUN_FILES):
        config = replace(config, overwrite=True)  # a start with no checkpoint yet
    return train(config, progress=False)


def reference_controller(config: dict[str, Any]) -> str:
    """What a cell's policy is compared with: its base (residual), or hinf-proj (track)."""
    if config.get("task", "residual") == "track":
        return TRACK_REFERENCE
    return str(config["base"])


def _evaluate(cell: Cell, model: Path) -> dict[str, Any]:
    """The harness on the evaluation scenarios and seeds: the final model next to its reference.

    The policy is named after its task (``residual`` or ``track``); the reference is its base
    controller, or :data:`TRACK_REFERENCE` for a Track-task policy.
    """
    from dzarm.envs.arm_env import resolve_scenario
    from dzarm.eval.harness import Evaluation as HarnessEvaluation
    from dzarm.eval.harness import run_batch
    from dzarm.eval.report import to_json_dict
    from dzarm.train.policy import load_controller

    task = str(cell.config.get("task", "residual"))
    reference = reference_controller(cell.config)
    scenarios, seeds = cell.evaluation.expanded, list(cell.evaluation.seeds)
    episodes = []
    for scenario in scenarios:
        dt = resolve_scenario(scenario).time.control_period
        policy = load_controller(model, control_period=dt, name=task)
        episodes += run_batch(
            [policy, reference], scenario, seeds, seconds=cell.evaluation.seconds, traces=False
        )
    evaluation = HarnessEvaluation(
        episodes,
        {
            "controllers": [task, reference],
            "scenarios": scenarios,
            "seeds": seeds,
            "seconds": cell.evaluation.seconds,
        },
    )
    doc = to_json_dict(evaluation)
    doc.pop("created")  # wall clock: kept out so that results compare
    return doc


def scores(evaluation: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per scenario: the policy's and the reference's errors [rad], their ratio, divergences.

    The policy is the evaluation's first controller, the reference (``base``: the residual's
    base controller, or hinf-proj for a Track-task policy) its second. The error is the
    steady-state RMS joint error, mean over joints and the episodes that did not diverge (as in
    the harness's ratio table).
    """
    rows = {(r["controller"], r["scenario"]): r for r in evaluation["summary"]}
    policy, base = evaluation["config"]["controllers"][:2]
    out = {}
    for scenario in evaluation["config"]["scenarios"]:
        mine, theirs = rows[(policy, scenario)], rows[(base, scenario)]
        error, base_error = _joint_mean(mine), _joint_mean(theirs)
        ratio = error / base_error if error is not None and base_error else None
        out[scenario] = {
            "error": error,
            "base_error": base_error,
            "ratio": ratio,
            "diverged": mine["n_diverged"],
            "base_diverged": theirs["n_diverged"],
            "lost_tracking": mine["n_lost_tracking"],
        }
    return out


def _joint_mean(row: dict[str, Any]) -> float | None:
    values = row["rms_error_mean"]
    if values is None or any(v is None for v in values):
        return None
    return float(sum(values) / len(values))


@contextlib.contextmanager
def _log_to(path: Path) -> Any:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as log:
        print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()}", file=log, flush=True)
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            yield


def run_cell(data: dict[str, Any], cells: str) -> dict[str, Any]:
    """Run one cell (a Ray task): train or resume, evaluate, write ``result.json`` last.

    An exception, or a policy that diverges in the evaluation, is recorded in ``result.json``
    (``status`` ``error`` or ``diverged``) rather than raised. Ctrl-C (a cancelled task) raises,
    after the training saved its checkpoint. Returns the result and the bytes of the cell's
    small files (:data:`CELL_FILES`), so that a driver on other storage can keep them.
    """
    cell = Cell.from_json(data)
    folder = Path(cells) / cell.id
    started, clock = time.time(), time.perf_counter()
    result: dict[str, Any] = {
        "version": RESULT_VERSION,
        "id": cell.id,
        "kind": cell.kind,
        "settings": cell.settings,
        "config": cell.config,
        "evaluation_spec": cell.evaluation.to_json(),
        "status": "done",
        "error": None,
    }
    node = _node()
    with _log_to(folder / "cell.log"):
        try:
            if cell.kind == "sleep":
                time.sleep(cell.sleep)
            else:
                import torch

                torch.set_num_threads(cell.cpus)
                model = _train(cell, Path(cells))
                result["evaluation"] = evaluation = _evaluate(cell, model)
                result["scores"] = per = scores(evaluation)
                diverged = {s: v["diverged"] for s, v in per.items() if v["diverged"]}
                if diverged:
                    result["status"] = "diverged"
                    result["error"] = "the policy diverged in the evaluation: " + ", ".join(
                        f"{s} ({n} of {len(cell.evaluation.seeds)} seeds)"
                        for s, n in diverged.items()
                    )
        except Exception as exc:
            result.update(
                status="error",
                error=f"{type(exc).__name__}: {exc}",
                traceback=traceback.format_exc(),
            )
            traceback.print_exc()
    result["timing"] = {"started": started, "wall_time_s": time.perf_counter() - clock}
    result["node"] = node
    write_text(folder / "result.json", json.dumps(_finite(result), indent=2) + "\n")
    files = {n: (folder / n).read_bytes() for n in CELL_FILES if (folder / n).is_file()}
    return {"result": result, "files": files}


def _finite(value: Any) -> Any:
    from dzarm.eval.metrics import nan_to_none

    return nan_to_none(value)


# --- the sweep ---------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What a sweep did: the cells' states at the end, and which ran now."""

    states: dict[str, str]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0

    @property
    def failed(self) -> list[str]:
        """Cells that ended with an error or a diverged evaluation."""
        return [c for c, s in self.states.items() if s not in ("done",)]


def _start_ray(ray: Any, address: str | None, workers: int | None) -> bool:
    """Connect to ``address``, or start a local instance; True if this call started it."""
    import logging

    if ray.is_initialized():
        return False
    common = {"log_to_driver": False, "logging_level": logging.WARNING, "include_dashboard": False}
    if address:
        common.pop("include_dashboard")
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ClusterUnreachable(
                f"cannot connect to the Ray cluster at {address}: {first}"
            ) from None
    else:
        # Ray starts its workers at niceness 15, so on a shared machine a cell starved (4 s of
        # CPU in its first 3 min 46 s); they run at the caller's. A cluster started by
        # `ray start` keeps its own setting (RAY_worker_niceness there).
        system = {"worker_niceness": os.nice(0)}
        cpus = workers or os.cpu_count() or 1
        ray.init(address="local", num_cpus=cpus, _system_config=system, **common)
    return True


def _keep_files(folder: Path, files: dict[str, bytes]) -> None:
    """Write the cell's files where the driver reads them, unless they are already there."""
    for name, data in files.items():
        path = folder / name
        try:
            if path.read_bytes() == data:
                continue
        except OSError:
            pass
        write_bytes(path, data)


def _line(i: int, n: int, cell: Cell, result: dict[str, Any], seconds: float) -> str:
    status = result["status"]
    node = str(result.get("node", {}).get("node_id") or "?")[:8]
    text = f"[{i}/{n}] {cell.id}: {status} in {seconds:.1f} s on node {node}"
    per = result.get("scores")
    if status == "done" and per:
        errors = [v["error"] for v in per.values() if v["error"] is not None]
        ratios = [v["ratio"] for v in per.values() if v["ratio"] is not None]
        if errors and ratios:
            text += (
                f" (mean RMS error {1e3 * sum(errors) / len(errors):.3f} mrad, "
                f"{sum(ratios) / len(ratios):.3f}x the base)"
            )
    elif result.get("error"):
        text += f": {result['error'].splitlines()[0][:200]}"
    return text


def run_sweep(
    manifest: Manifest,
    out: str | Path,
    *,
    address: str | None = None,
    workers: int | None = None,
    stream: TextIO | None = None,
    report: bool = True,
    cancel_wait: float = 60.0,
) -> SweepOutcome:
    """Run every unfinished cell of ``manifest`` into ``out`` on Ray, then write the report.

    Args:
        manifest: The checked manifest.
        out: The sweep's folder (``manifest.json``, ``cells/``, the report).
        address: An existing Ray cluster (``ray start --head``'s address); None: ``RAY_ADDRESS``
            if set, else a local instance started here with ``workers`` CPUs.
        workers: Cells that run at once (the local instance's CPUs; on a cluster, a cap).
        stream: Where the per-cell lines go (default stdout).
        report: Write ``sweep.json`` and the rest of the report at the end.
        cancel_wait: On Ctrl-C, seconds to let running cells save their checkpoints.

    Raises:
        MissingDependency: Ray is not installed.
        KeyboardInterrupt: After cancelling the running cells (finished ones stay intact).
    """
    from dzarm.eval.progress import progress

    ray = require_ray()
    out = Path(out).absolute()  # the same path for every worker, whatever its cwd
    stream = sys.stdout if stream is None else stream
    cells = manifest.cells()
    write_text(
        out / "manifest.json",
        json.dumps(
            {**manifest.to_json(), "cells": [{"id": c.id, "settings": c.settings} for c in cells]},
            indent=2,
        )
        + "\n",
    )
    states = {c.id: cell_state(c, out) for c in cells}
    todo = [c for c in cells if states[c.id] not in FINISHED]
    outcome = SweepOutcome(states, skipped=[c.id for c in cells if states[c.id] in FINISHED])
    print(
        f"sweep {manifest.name}: {len(cells)} cells, {len(outcome.skipped)} finished "
        f"(skipped), {len(todo)} to run",
        file=stream,
        flush=True,
    )
    clock = time.perf_counter()
    if todo:
        address = address or os.environ.get("RAY_ADDRESS") or None
        started = _start_ray(ray, address, workers)
        try:
            _run(ray, todo, out, outcome, workers, stream, progress, len(cells), cancel_wait)
        finally:
            if started:
                ray.shutdown()
    outcome.wall_time_s = time.perf_counter() - clock
    if report:
        from dzarm.train.sweep_report import write_report

        paths = write_report(out)
        print(f"wrote {', '.join(str(p) for p in paths)}", file=stream, flush=True)
    return outcome


def _run(
    ray: Any,
    todo: list[Cell],
    out: Path,
    outcome: SweepOutcome,
    workers: int | None,
    stream: TextIO,
    progress: Callable[..., Any],
    total: int,
    cancel_wait: float,
) -> None:
    remote = ray.remote(run_cell)
    folder = cells_dir(out)
    queue, pending = list(todo), dict[Any, Cell]()
    limit = workers or len(queue)
    submitted: dict[Any, float] = {}
    finished = total - len(todo)
    bar = progress(total, "sweep", unit="cell", initial=finished)
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                cell = queue.pop(0)
                ref = remote.options(
                    num_cpus=cell.cpus, max_retries=0, name=f"cell {cell.id}"
                ).remote(cell.to_json(), str(folder))
                pending[ref], submitted[ref] = cell, time.perf_counter()
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    reply = ray.get(ref)
                    _keep_files(folder / cell.id, reply["files"])
                    result = reply["result"]
                except ray.exceptions.RayError as exc:  # the worker died: record it here
                    result = {
                        "version": RESULT_VERSION,
                        "id": cell.id,
                        "kind": cell.kind,
                        "settings": cell.settings,
                        "status": "error",
                        "error": f"{type(exc).__name__}: {str(exc).splitlines()[0]}",
                    }
                    write_text(folder / cell.id / "result.json", json.dumps(result, indent=2))
                finished += 1
                outcome.states[cell.id] = result["status"]
                outcome.ran.append(cell.id)
                line = _line(finished, total, cell, result, time.perf_counter() - submitted[ref])
                writer = getattr(bar, "write", None)
                (writer or (lambda s: print(s, file=stream, flush=True)))(line)
                bar.update(1)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: stopping {len(pending)} running cell(s); each saves its "
            "checkpoint, finished cells are intact",
            file=stream,
            flush=True,
        )
        for ref in pending:
            ray.cancel(ref, force=False)
        with contextlib.suppress(Exception):
            ray.wait(list(pending), num_returns=len(pending), timeout=cancel_wait)
        raise
    finally:
        bar.close()


def plan_sweep(
    manifest: str | Path | None = None,
    out: str | Path | None = None,
    settings: Sequence[str] = (),
    grid: Sequence[str] = (),
    evaluation: dict[str, Any] | None = None,
) -> Manifest:
    """The checked manifest of a TOML file and/or flags (``--set``, ``--grid``, evaluation).

    ``evaluation`` holds ``scenarios``, ``seeds`` and ``seconds``; None values are left to the
    manifest. With no file, the sweep is named after ``out``.

    Raises:
        ValueError: One line naming the key (:class:`ManifestError`).
    """
    if manifest is None and not (grid or settings):
        raise ValueError("give a MANIFEST file, or the cells as --grid/--set flags")
    raw = read_manifest(manifest) if manifest else {}
    if manifest is None and out is not None:
        raw["sweep"] = {"name": Path(out).name}
    flags = {k: v for k, v in (evaluation or {}).items() if v is not None}
    source = str(manifest) if manifest else "flags"
    return check_manifest(merge_flags(raw, settings, grid, flags, source), source)


def sweep(
    manifest: Manifest,
    out: str | Path | None,
    *,
    address: str | None = None,
    workers: int | None = None,
) -> SweepOutcome:
    """Check the folder ``out``, then :func:`run_sweep` (what ``dzarm sweep`` runs).

    Raises:
        ValueError: No ``out``, or one that cannot be written.
    """
    from dzarm.eval.files import check_output_dir, recover_staging

    if out is None:
        raise ValueError("--out DIR is required to run a sweep (or pass --dry-run)")
    check_output_dir(out, "--out")
    recover_staging(out)
    return run_sweep(manifest, out, address=address, workers=workers)
