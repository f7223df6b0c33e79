"""The report of a sweep: ``sweep.json``, ``sweep.md`` and ``learning_curves.png``.

Cells are grouped by their settings other than the training ``seed``; each group's numbers are
the mean over its finished seeds and a 95% bootstrap confidence interval of that mean
(:func:`dzarm.eval.stats.mean_ci`: percentile method, a fixed generator seed, so the file is
the same for the same cells). Per evaluation scenario: the policy's steady-state RMS joint error
and its ratio to the reference controller's on the same episodes (a residual cell's base
controller, hinf-proj for a Track-task cell); per validation point of
``evaluations.json``: the validation error (learning curves against agent steps and wall time).

``sweep.json`` keeps everything measured in wall-clock time under ``timing``, so two runs of
the same sweep give the same file apart from that key.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.eval import files, stats
from dzarm.train.sweep_manifest import (
    cells_dir,
    manifest_from_out,
    read_result,
)
from dzarm.train.validation import validation_error

REPORT_VERSION = 1
TEST_MEAN = "test (mean)"
"""The row that averages, per cell, the held-out test scenarios it was evaluated on."""


def mean_ci(values: list[float | None]) -> dict[str, Any]:
    """Mean of ``values`` and the 95% bootstrap interval of the mean (:mod:`dzarm.eval.stats`).

    None and non-finite values are left out (cells that did not finish or diverged); with no
    value left the mean is None, with one there is no interval.
    """
    v = [float(x) for x in values if x is not None and math.isfinite(x)]
    if not v:
        return {"n": 0, "mean": None, "low": None, "high": None}
    return stats.mean_ci(v)


def _label(setting: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in setting.items()) or "all cells"


def _evaluations(folder: Path) -> list[dict[str, Any]]:
    try:
        data = json.loads((folder / "evaluations.json").read_text())
    except (OSError, ValueError):
        return []
    return data if isinstance(data, list) else []


def sweep_document(out: str | Path) -> dict[str, Any]:
    """The ``sweep.json`` document of the sweep in ``out``."""
    from dzarm.envs import TEST_SET

    out = Path(out)
    manifest = manifest_from_out(out)
    cells = manifest.cells()
    results = {c.id: read_result(cells_dir(out) / c.id) for c in cells}
    scenarios = manifest.evaluation.expanded
    tests = [s for s in scenarios if s in TEST_SET]
    rows = [*scenarios, *([TEST_MEAN] if len(tests) > 1 else [])]
    cell_docs, timing_cells = [], {}
    groups: dict[str, dict[str, Any]] = {}
    for cell in cells:
        result = results[cell.id] or {}
        status = result.get("status", "not run")
        per = dict(result.get("scores") or {})
        if per and len(tests) > 1:
            per[TEST_MEAN] = {
                k: _mean([per[s][k] for s in tests]) for k in ("error", "ratio", "base_error")
            }
        cell_docs.append(
            {
                "id": cell.id,
                "settings": cell.settings,
                "status": status,
                "error": result.get("error"),
                "scores": per or None,
            }
        )
        timing_cells[cell.id] = {**(result.get("timing") or {}), **(result.get("node") or {})}
        setting = {k: v for k, v in cell.settings.items() if k != "seed"}
        group = groups.setdefault(_label(setting), {"setting": setting, "cells": []})
        group["cells"].append((cell, status, per))
    group_docs, timing_curves = [], {}
    for label, group in groups.items():
        done = [(c, per) for c, status, per in group["cells"] if status == "done"]
        table = {}
        for row in rows if manifest.kind == "train" else []:
            table[row] = {
                key: mean_ci([per[row][key] for _, per in done if row in per])
                for key in ("error", "ratio", "base_error")
            }
        curve, walls = _curve([cells_dir(out) / c.id for c, _ in done])
        group_docs.append(
            {
                "label": label,
                "setting": group["setting"],
                "cells": [c.id for c, _, _ in group["cells"]],
                "seeds": [c.config["seed"] for c, _ in done],
                "n_done": len(done),
                "n_failed": sum(s in ("error", "diverged") for _, s, _ in group["cells"]),
                "scenarios": table,
                "curve": curve,
            }
        )
        timing_curves[label] = walls
    return {
        "version": REPORT_VERSION,
        "name": manifest.name,
        "manifest": manifest.to_json(),
        "statistics": {
            "interval": "bootstrap of the mean over training seeds",
            "library": "dzarm.eval.stats (the resampling of scipy.stats.bootstrap)",
            "method": "percentile",
            "confidence": stats.CONFIDENCE,
            "n_resamples": stats.RESAMPLES,
            "seed": stats.BOOTSTRAP_SEED,
        },
        "rows": rows,
        "cells": cell_docs,
        "groups": group_docs,
        "timing": {
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "cells": timing_cells,
            "curve_wall_time_s": timing_curves,
        },
    }


def _mean(values: list[Any]) -> float | None:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if len(finite) == len(values) and finite else None


def _curve(folders: list[Path]) -> tuple[dict[str, Any], list[float]]:
    """Validation error per point common to every run: mean and CI; and the mean wall times."""
    histories = [_evaluations(f) for f in folders]
    if not histories or not all(histories):
        return {"timesteps": [], "error": []}, []
    common = sorted(set.intersection(*({int(e["timesteps"]) for e in h} for h in histories)))
    by_steps = [{int(e["timesteps"]): e for e in h} for h in histories]
    error = [mean_ci([validation_error(h[t]) for h in by_steps]) for t in common]
    walls = [float(np.mean([h[t]["wall_time"] for h in by_steps])) for t in common]
    return {"timesteps": common, "error": error}, walls


def _mrad(stat: dict[str, Any]) -> tuple[str, str]:
    if stat["mean"] is None:
        return "—", ""
    ci = "" if stat["low"] is None else f"[{1e3 * stat['low']:.3f}, {1e3 * stat['high']:.3f}]"
    return f"{1e3 * stat['mean']:.3f}", ci


def _plain(stat: dict[str, Any]) -> tuple[str, str]:
    if stat["mean"] is None:
        return "—", ""
    ci = "" if stat["low"] is None else f"[{stat['low']:.3f}, {stat['high']:.3f}]"
    return f"{stat['mean']:.3f}", ci


def markdown(doc: dict[str, Any]) -> str:
    """``sweep.md``: the tables of ``doc`` (mean and 95% CI over training seeds)."""
    counts: dict[str, int] = {}
    for cell in doc["cells"]:
        counts[cell["status"]] = counts.get(cell["status"], 0) + 1
    stats = doc["statistics"]
    lines = [
        f"# Sweep {doc['name']}",
        "",
        f"{len(doc['cells'])} cells: "
        + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
        + ".",
        "",
        f"Mean over training seeds and its {stats['confidence']:.0%} bootstrap confidence "
        f"interval ({stats['library']}, {stats['method']}, {stats['n_resamples']} resamples, "
        f"seed {stats['seed']}). Error: steady-state RMS joint error of the final policy "
        "(both joints and every evaluation seed) [mrad]; error / base: that divided by the base "
        "controller's on the same episodes (a residual cell's base; hinf-proj for a pure-RL "
        "track cell), below 1: better than the base.",
        "",
    ]
    if doc["manifest"]["kind"] == "train":
        lines += [
            "| scenario | setting | seeds | RMS error [mrad] | 95% CI | error / base | "
            "95% CI | base RMS error [mrad] |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in doc["rows"]:
            for group in doc["groups"]:
                stat = group["scenarios"].get(row)
                if stat is None:
                    continue
                err, err_ci = _mrad(stat["error"])
                ratio, ratio_ci = _plain(stat["ratio"])
                base, _ = _mrad(stat["base_error"])
                lines.append(
                    f"| {row} | {group['label']} | {group['n_done']} | {err} | {err_ci} "
                    f"| {ratio} | {ratio_ci} | {base} |"
                )
    failed = [c for c in doc["cells"] if c["status"] in ("error", "diverged")]
    if failed:
        lines += ["", "Failed cells (left out of the means):", ""]
        lines += [
            f"- `{c['id']}` ({c['status']}): {(c['error'] or '').splitlines()[0][:300]}"
            for c in failed
        ]
    return "\n".join(lines) + "\n"


def learning_curves(doc: dict[str, Any], path: Path) -> Path | None:
    """The validation error against agent steps and wall time, mean and CI band per group."""
    groups = [g for g in doc["groups"] if g["curve"]["timesteps"]]
    if not groups:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dzarm.eval.files import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for group in groups:
        curve = group["curve"]
        walls = doc["timing"]["curve_wall_time_s"].get(group["label"], [])
        mean = np.array([np.nan if e["mean"] is None else 1e3 * e["mean"] for e in curve["error"]])
        low = np.array(
            [
                m if e["low"] is None else 1e3 * e["low"]
                for e, m in zip(curve["error"], mean, strict=True)
            ]
        )
        high = np.array(
            [
                m if e["high"] is None else 1e3 * e["high"]
                for e, m in zip(curve["error"], mean, strict=True)
            ]
        )
        label = f"{group['label']} ({group['n_done']} seeds)"
        for ax, x in ((axes[0], np.array(curve["timesteps"])), (axes[1], np.array(walls))):
            if len(x) != len(mean):
                continue
            (line,) = ax.plot(x, mean, marker="o", ms=3, label=label)
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)
    axes[0].set_xlabel("agent steps (SB3 timesteps)")
    axes[1].set_xlabel("training wall time [s]")
    axes[0].set_ylabel("validation RMS error [mrad]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{doc['name']}: mean and {doc['statistics']['confidence']:.0%} bootstrap CI "
        "over training seeds"
    )
    fig.tight_layout()
    with atomic_path(path) as temp:
        fig.savefig(temp, format="png", dpi=110)
    plt.close(fig)
    return path


REPORT_FILES = ("sweep.json", "sweep.md", "learning_curves.png")
"""The report's files in a sweep's folder; a report without curves removes an earlier plot."""


def write_report(out: str | Path) -> list[Path]:
    """Write ``sweep.json``, ``sweep.md`` and ``learning_curves.png`` into ``out``."""
    out = Path(out)
    doc = sweep_document(out)
    return files.write_report(
        out,
        REPORT_FILES,
        json.dumps(doc, indent=2, allow_nan=False) + "\n",
        markdown(doc),
        lambda path: learning_curves(doc, path),
    )
