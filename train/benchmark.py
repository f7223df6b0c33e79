"""``dzarm benchmark``: the RL benchmark's results table and learning curves, under a protocol.

A protocol file (``benchmarks/track-v1.toml``) fixes the training scenario, the evaluation
scenarios and seeds, the minimum number of training seeds, the fixed rows (analytic laws, the
hand-made inverse and the privileged ``oracle``) and the learned rows, each a ``dzarm sweep``
manifest with its output folder. Every learned row's manifest must train on the protocol's
scenario and evaluate on its scenarios and seeds; that is checked before anything runs.

The report:

- **Fixed rows** are evaluated here (deterministic, a few seconds) next to the score's anchors.
- **Learned rows** come from the finished cells of their sweeps: one cell is one training
  seed, and its evaluation (:mod:`dzarm.train.sweep`) has its policy's episodes on the same
  scenarios and seeds. Per scenario a cell has an error (mean over the evaluation seeds of the
  steady-state RMS joint error, mean over joints, diverged episodes capped,
  :func:`dzarm.eval.score.scenario_error`) and a normalised score against the anchors'
  errors on the same episodes. A row reports, over its training seeds, the mean and 95%
  bootstrap interval of the score and of the error per scenario, and the interquartile mean
  of the score over scenarios (:func:`dzarm.eval.stats.aggregate_scores`).
- **Budget** of each learned row: agent steps and control steps (0.5 ms) per training run, and
  its training wall-clock time on the machine that ran it, summed over resumed parts (the
  final model's recipe; the cell's timing if it has none).
- **Learning curves**: each cell's validation error (``evaluations.json``) against agent
  steps, per row the median and the range over its seeds.

Writes ``benchmark.md``, ``benchmark.json`` and ``learning_curves.png`` into ``--out``.
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.eval import files
from dzarm.eval.metrics import EpisodeMetrics
from dzarm.train.benchmark_protocol import (
    DEFAULT_PROTOCOL,
    REPORT_VERSION,
    LearnedRow,
    Protocol,
    ProtocolError,
    read_protocol,
    row_manifest,
)
from dzarm.train.benchmark_report import REPORT_FILES, write_report
from dzarm.train.sweep_manifest import cells_dir, read_result
from dzarm.train.validation import validation_error

__all__ = [
    "DEFAULT_PROTOCOL",
    "REPORT_FILES",
    "LearnedRow",
    "Protocol",
    "ProtocolError",
    "benchmark",
    "build_report",
    "read_protocol",
    "row_manifest",
    "run_benchmark",
    "smoke_protocol",
    "write_report",
]

# --- fixed rows ------------------------------------------------------------------------------


def fixed_rows(protocol: Protocol) -> tuple[list[dict[str, Any]], dict[str, dict[str, float]]]:
    """Evaluate the fixed controllers and the anchors; ``(rows, anchors)``.

    ``anchors[scenario]`` holds the anchors' errors ``{"zero", "hundred"}`` [rad].
    """
    from dataclasses import replace

    from dzarm.envs import get_scenario
    from dzarm.eval.harness import evaluate
    from dzarm.eval.score import ANCHORS, HUNDRED, score_rows

    names = list(protocol.fixed) + [a for a in ANCHORS if a not in protocol.fixed]
    scenarios = [get_scenario(s) for s in protocol.expanded_scenarios]
    if protocol.seconds is not None:
        scenarios = [replace(s, episode_seconds=protocol.seconds) for s in scenarios]
    evaluation = evaluate(names, scenarios, list(protocol.eval_seeds), traces=False)
    scores = score_rows(evaluation)
    anchors = {r.scenario: {"zero": r.zero_error, "hundred": r.hundred_error} for r in scores}
    rows = []
    for name in protocol.fixed:
        per = {r.scenario: r for r in scores if r.controller == name}
        rows.append(
            {
                "label": name,
                "kind": "privileged" if name == HUNDRED else "fixed",
                "seeds": 1,
                "scenarios": {
                    s: {"score": _point(r.score), "error": _point(r.error), "capped": r.n_capped}
                    for s, r in per.items()
                },
                "iqm": _point(_iqm([r.score for r in per.values()])),
                "tracking": tracking([e.metrics for e in evaluation.select(name)]),
            }
        )
    return rows, anchors


def _mean(values: Sequence[float]) -> dict[str, Any]:
    finite = [v for v in values if math.isfinite(v)]
    mean = float(np.mean(finite)) if len(finite) == len(values) else math.nan
    return {**_point(mean), "n": len(values), "low": None, "high": None}


def _point(value: float) -> dict[str, Any]:
    v = None if not math.isfinite(value) else float(value)
    return {"n": 1, "mean": v, "low": v, "high": v}


def _iqm(values: Sequence[float]) -> float:
    from dzarm.eval.stats import iqm

    finite = [v for v in values if math.isfinite(v)]
    return float(iqm(finite)) if finite else math.nan


# --- learned rows ----------------------------------------------------------------------------


def _metrics(entry: dict[str, Any]) -> EpisodeMetrics:
    def tup(key: str) -> tuple[float, float]:
        value = entry.get(key) or [None, None]
        return (_num(value[0]), _num(value[1]))

    return EpisodeMetrics(
        rms_error=tup("rms_error"),
        max_error=tup("max_error"),
        rms_tip_error=_num(entry.get("rms_tip_error")),
        rms_torque=tup("rms_torque"),
        max_torque=tup("max_torque"),
        diverged=bool(entry["diverged"]),
        diverged_at=entry.get("diverged_at"),
        lost_tracking=bool(entry.get("lost_tracking")),
    )


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


def tracking(episodes: Sequence[EpisodeMetrics]) -> dict[str, Any]:
    """How many of a row's evaluation episodes diverged or lost tracking, and each link's error.

    The error is the mean steady-state RMS error of each link [rad] over the episodes that did
    neither: the success bar of the Track task is every episode finished with at most 1 mrad
    on each link.
    """
    kept = [m for m in episodes if not m.diverged and not m.lost_tracking]
    links = [[m.rms_error[j] for m in kept if math.isfinite(m.rms_error[j])] for j in (0, 1)]
    return {
        "episodes": len(episodes),
        "diverged": sum(m.diverged for m in episodes),
        "lost_tracking": sum(m.lost_tracking and not m.diverged for m in episodes),
        "rms_link": [float(np.mean(v)) if v else None for v in links],
    }


@dataclass
class CellNumbers:
    """One finished cell (training seed): per scenario its error and score, and its budget."""

    cell: str
    seed: int
    errors: dict[str, float]
    scores: dict[str, float]
    capped: dict[str, int]
    agent_steps: int
    control_steps: int
    wall_time_s: float | None
    curve: list[tuple[int, float]] = field(default_factory=list)
    tracking: dict[str, Any] = field(default_factory=dict)


def cell_numbers(
    result: dict[str, Any], folder: Path, anchors: dict[str, dict[str, float]]
) -> CellNumbers:
    """The numbers of one cell's ``result.json`` against the anchors."""
    from dzarm.eval.score import normalised_score, scenario_error

    evaluation = result["evaluation"]
    policy = evaluation["config"]["controllers"][0]
    errors, scores, capped = {}, {}, {}
    every = []
    for scenario in evaluation["config"]["scenarios"]:
        episodes = [
            _metrics(e)
            for e in evaluation["episodes"]
            if e["controller"] == policy and e["scenario"] == scenario
        ]
        every += episodes
        error, n_capped = scenario_error(episodes)
        anchor = anchors[scenario]
        errors[scenario], capped[scenario] = error, n_capped
        scores[scenario] = normalised_score(error, anchor["zero"], anchor["hundred"])
    config = result["config"]
    curve = []
    path = folder / "evaluations.json"
    if path.is_file():
        for point in json.loads(path.read_text()):
            validation = validation_error(point)
            if validation is not None:
                curve.append((int(point["timesteps"]), validation))
    # The training's own clock counts every resumed part; the cell's timing only its last run
    # (and the evaluation), so it is the fallback.
    wall = (result.get("timing") or {}).get("wall_time_s")
    recipe = folder / "final_model.json"
    if recipe.is_file():
        wall = json.loads(recipe.read_text()).get("wall_time_s", wall)
    return CellNumbers(
        result["id"],
        int(config["seed"]),
        errors,
        scores,
        capped,
        int(config["timesteps"]),
        int(config["timesteps"]) * int(config["hold"]),
        wall,
        curve,
        tracking(every),
    )


def learned_row(
    row: LearnedRow, manifest: Any, protocol: Protocol, anchors: dict[str, dict[str, float]]
) -> dict[str, Any]:
    """The aggregate of a learned row's finished cells (module docstring)."""
    from dzarm.eval.stats import aggregate_scores, mean_ci

    folder = cells_dir(row.out)
    cells, unfinished = [], []
    for cell in manifest.cells():
        result = read_result(folder / cell.id)
        if result is None or result.get("status") not in ("done", "diverged"):
            unfinished.append(cell.id)
            continue
        cells.append(cell_numbers(result, folder / cell.id, anchors))
    scenarios = protocol.expanded_scenarios
    out: dict[str, Any] = {
        "label": row.label,
        "kind": "learned",
        "seeds": len(cells),
        "unfinished": unfinished,
        "cells": [c.cell for c in cells],
        "complete": len(cells) >= protocol.min_training_seeds,
    }
    if not cells:
        out.update(scenarios={}, iqm=None, budget=None, curves=[])
        return out
    defined = all(math.isfinite(c.scores[s]) for c in cells for s in scenarios)
    if len(cells) >= 2 and defined:
        agg = aggregate_scores({s: [c.scores[s] for c in cells] for s in scenarios})
        per_score = agg["scenarios"]
        iqm = {
            "n": len(cells),
            "mean": agg["iqm"]["value"],
            "low": agg["iqm"]["low"],
            "high": agg["iqm"]["high"],
        }
    else:  # one seed, or a scenario whose anchors do not order: no interval
        per_score = {s: _mean([c.scores[s] for c in cells]) for s in scenarios}
        iqm = _mean([_iqm([c.scores[s] for s in scenarios]) for c in cells])
    out["scenarios"] = {
        s: {
            "score": per_score[s],
            "error": mean_ci([c.errors[s] for c in cells]),
            "capped": sum(c.capped[s] for c in cells),
        }
        for s in scenarios
    }
    out["iqm"] = iqm
    walls = [c.wall_time_s for c in cells if c.wall_time_s is not None]
    out["budget"] = {
        "agent_steps": max(c.agent_steps for c in cells),
        "control_steps": max(c.control_steps for c in cells),
        "wall_time_s_mean": float(np.mean(walls)) if walls else None,
        "wall_time_s_max": float(np.max(walls)) if walls else None,
    }
    out["curves"] = [{"seed": c.seed, "points": c.curve} for c in cells]
    out["tracking"] = {
        "episodes": sum(c.tracking["episodes"] for c in cells),
        "diverged": sum(c.tracking["diverged"] for c in cells),
        "lost_tracking": sum(c.tracking["lost_tracking"] for c in cells),
        # per link: mean [CI] over training seeds of each seed's mean over its episodes
        "rms_link": [_seed_mean([c.tracking["rms_link"][j] for c in cells]) for j in (0, 1)],
    }
    return out


def _seed_mean(values: Sequence[float | None]) -> dict[str, Any] | None:
    from dzarm.eval.stats import mean_ci

    finite = [v for v in values if v is not None and math.isfinite(v)]
    return mean_ci(finite) if finite else None


# --- the report ------------------------------------------------------------------------------


def build_report(protocol: Protocol, manifests: dict[str, Any]) -> dict[str, Any]:
    """Every row of the table, as plain data."""
    from dzarm.eval.score import definition

    fixed, anchors = fixed_rows(protocol)
    learned = [learned_row(r, manifests[r.label], protocol, anchors) for r in protocol.learned]
    return {
        "version": REPORT_VERSION,
        "protocol": protocol.to_json(),
        "score": definition(),
        "anchors": anchors,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{platform.platform()}",
        "rows": learned + fixed,
    }


# --- running ---------------------------------------------------------------------------------

SMOKE_SEEDS = (0, 1)
SMOKE_SETTINGS = (
    "timesteps=1024",
    "eval_every=0",
    "checkpoint_every=0",
    "n_envs=4",
    "n_steps=64",
    "batch_size=64",
)
SMOKE_EVAL_SECONDS = 2.5
"""The smoke run: 2 training seeds of 1024 agent steps, evaluated on seed 0 for 2.5 s."""


def smoke_protocol(protocol: Protocol, folder: Path) -> Protocol:
    """``protocol`` with tiny budgets: sweeps into ``folder``, one short evaluation episode."""
    from dataclasses import replace

    rows = tuple(replace(r, out=folder / r.out.name) for r in protocol.learned)
    return replace(protocol, learned=rows, eval_seeds=(0,), seconds=SMOKE_EVAL_SECONDS)


def manifests(protocol: Protocol, smoke: bool = False) -> dict[str, Any]:
    """Each learned row's checked manifest (the smoke overrides applied if ``smoke``)."""
    out = {}
    for row in protocol.learned:
        if smoke:
            grid = [f"seed={','.join(map(str, SMOKE_SEEDS))}"]
            evaluation = {"seeds": list(protocol.eval_seeds), "seconds": protocol.seconds}
            out[row.label] = row_manifest(protocol, row, SMOKE_SETTINGS, grid, evaluation)
        else:
            out[row.label] = row_manifest(protocol, row)
    return out


def run_benchmark(
    protocol: Protocol,
    out: str | Path,
    *,
    run_sweeps: bool = False,
    workers: int | None = None,
    smoke: bool = False,
    command: str = "dzarm benchmark",
) -> list[Path]:
    """Check every manifest, run the sweeps if asked (resumable), then write the report."""
    from dzarm.train.sweep import run_sweep

    checked = manifests(protocol, smoke)
    if run_sweeps:
        for row in protocol.learned:
            print(f"benchmark: {row.label}: sweep {row.manifest} into {row.out}", flush=True)
            run_sweep(checked[row.label], row.out, workers=workers)
    return write_report(build_report(protocol, checked), out, command)


def benchmark(
    protocol: str | Path = DEFAULT_PROTOCOL,
    out: str | Path = "results/benchmark",
    *,
    run: bool = False,
    smoke: bool = False,
    workers: int | None = None,
    command: str = "dzarm benchmark",
) -> list[Path]:
    """What ``dzarm benchmark`` does: check the protocol and the folders, run, report.

    ``run`` first runs (or resumes) every learned row's sweep; ``smoke`` runs all of it with
    tiny budgets and 2 seeds, its sweeps under ``out``. Returns the files written.

    Raises:
        ValueError: One line, before anything runs: a bad protocol or manifest, or an output
            folder that cannot be written or is a learned row's sweep folder.
    """
    out = Path(out)
    files.check_output_dir(out, "--out")
    checked = read_protocol(protocol)
    if smoke:
        checked = smoke_protocol(checked, out / "smoke-runs")
    for row in checked.learned:  # its sweep's report has a learning_curves.png too
        if row.out.resolve() == out.resolve():
            raise ValueError(
                f"--out {str(out)!r} is the sweep folder of learned row {row.label!r}; "
                "give another folder"
            )
        if run or smoke:
            files.check_output_dir(row.out, f"the sweep folder of {row.label!r}")
    files.recover_staging(out)
    return run_benchmark(
        checked, out, run_sweeps=run or smoke, workers=workers, smoke=smoke, command=command
    )
