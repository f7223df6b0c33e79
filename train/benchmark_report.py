"""The report of ``dzarm benchmark``: ``benchmark.md``, ``benchmark.json`` and the learning curves.

:func:`dzarm.train.benchmark.build_report` makes the report's document; this module renders it.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.eval import files


def _ci(entry: dict[str, Any] | None, scale: float = 1.0, digits: int = 0) -> str:
    if not entry or entry.get("mean") is None:
        return "—"
    mean = entry["mean"] * scale
    low, high = entry.get("low"), entry.get("high")
    if low is None or high is None or entry.get("n", 1) < 2:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low * scale:.{digits}f}, {high * scale:.{digits}f}]"


def _error(entry: dict[str, Any] | None) -> str:
    if not entry or entry.get("mean") is None:
        return "—"
    return _ci(entry, 1e3, 3 if entry["mean"] < 1e-3 else 2)


def _link(value: dict[str, Any] | float | None) -> str:
    if value is None:
        return "—"
    if isinstance(value, dict):
        return _ci(value, 1e3, 3)
    return f"{value * 1e3:.3f}"


def render_markdown(report: dict[str, Any], command: str) -> str:
    """``benchmark.md``: the score table, the raw-error table, budgets and notes."""
    protocol = report["protocol"]
    scenarios = list(report["anchors"])
    head = "| row | seeds | IQM score | " + " | ".join(scenarios) + " |"
    rule = "|---|---:|---:|" + "---:|" * len(scenarios)
    lines = [
        f"# Benchmark {protocol['name']}-v{protocol['version']} ({protocol['env_id']})",
        "",
        f"Regenerate with `{command}`. Train on `{protocol['train_scenario']}`; evaluated by the "
        f"harness at 0.5 ms on {', '.join(f'`{s}`' for s in scenarios)}, seeds "
        f"{', '.join(map(str, protocol['eval_seeds']))}, full-length episodes. Learned rows: "
        "mean [95% bootstrap interval] over training seeds; IQM: the interquartile mean over "
        "scenarios. Score: 0 = `case1`, 100 = `oracle` (PRIVILEGED: it reads the true "
        "dead-zone; an upper anchor, never a baseline), linear in the log of the error.",
        "",
        "## Normalised score",
        "",
        head,
        rule,
    ]
    for row in report["rows"]:
        label = row["label"] + (" (privileged)" if row["kind"] == "privileged" else "")
        if row["kind"] == "learned" and not row["complete"]:
            label += f" (incomplete: {row['seeds']} of {protocol['min_training_seeds']} seeds)"
        cells = [_ci(row["scenarios"].get(s, {}).get("score")) for s in scenarios]
        seeds = str(row["seeds"]) if row["kind"] == "learned" else "—"
        lines.append(f"| {label} | {seeds} | {_ci(row['iqm'])} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Raw error [mrad]",
        "",
        "Steady-state RMS joint error, mean over both joints and the evaluation seeds "
        "(a diverged episode counts as 500 mrad).",
        "",
        "| row | " + " | ".join(scenarios) + " |",
        "|---|" + "---:|" * len(scenarios),
    ]
    for row in report["rows"]:
        cells = []
        for s in scenarios:
            entry = row["scenarios"].get(s, {})
            text = _error(entry.get("error"))
            if entry.get("capped"):
                text += f" ({entry['capped']} capped)"
            cells.append(text)
        lines.append(f"| {row['label']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Tracking, per link",
        "",
        "Every evaluation episode of the row (learned rows: every training seed's): how "
        "many diverged or lost tracking, and the steady-state RMS error of each link "
        "[mrad], the mean over the episodes that did neither (learned rows: mean [95% "
        "bootstrap interval] over training seeds).",
        "",
        "| row | episodes | diverged | lost tracking | RMS e1 [mrad] | RMS e2 [mrad] |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in report["rows"]:
        track = row.get("tracking")
        if not track:
            continue
        links = [_link(v) for v in track["rms_link"]]
        lines.append(
            f"| {row['label']} | {track['episodes']} | {track['diverged']} | "
            f"{track['lost_tracking']} | {links[0]} | {links[1]} |"
        )
    lines += [
        "",
        "## Budget",
        "",
        f"Machine: {report['machine']}.",
        "",
        "| row | seeds | agent steps per run | control steps (0.5 ms) "
        "| training wall time per run [min] |",
        "|---|---:|---:|---:|---:|",
    ]
    for row in report["rows"]:
        budget = row.get("budget")
        if row["kind"] != "learned" or not budget:
            continue
        wall = budget["wall_time_s_mean"]
        wall_text = (
            "—" if wall is None else f"{wall / 60:.1f} (max {budget['wall_time_s_max'] / 60:.1f})"
        )
        lines.append(
            f"| {row['label']} | {row['seeds']} | {budget['agent_steps']:,} | "
            f"{budget['control_steps']:,} | {wall_text} |"
        )
    if any(c["points"] for r in report["rows"] for c in r.get("curves") or []):
        lines += ["", "![learning curves](learning_curves.png)"]
    lines.append("")
    return "\n".join(lines)


def plot_curves(report: dict[str, Any], path: Path, dpi: int = 120) -> Path | None:
    """Validation error against agent steps, per learned row: median and range over seeds."""
    rows = [
        r
        for r in report["rows"]
        if r["kind"] == "learned" and any(c["points"] for c in r.get("curves") or [])
    ]
    if not rows:
        return None  # no validation points (e.g. the smoke run validates never)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for row in rows:
        curves = [c["points"] for c in row["curves"] if c["points"]]
        if not curves:
            continue
        steps = sorted({s for c in curves for s, _ in c})
        table = np.full((len(curves), len(steps)), np.nan)
        for i, c in enumerate(curves):
            for s, e in c:
                table[i, steps.index(s)] = e * 1e3
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a step only some seeds reached
            median = np.nanmedian(table, axis=0)
            low, high = np.nanmin(table, axis=0), np.nanmax(table, axis=0)
        (line,) = ax.plot(steps, median, label=f"{row['label']} ({len(curves)} seeds)")
        ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("agent steps")
    ax.set_ylabel("validation error [mrad]")
    ax.set_title("Validation error during training (median, range over seeds)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


REPORT_FILES = ("benchmark.json", "benchmark.md", "learning_curves.png")
"""The report's files in ``--out``; a report without curves removes an earlier plot."""


def write_report(report: dict[str, Any], out: str | Path, command: str) -> list[Path]:
    """Write ``benchmark.json``, ``benchmark.md`` and ``learning_curves.png`` into ``out``."""
    from dzarm.eval.metrics import nan_to_none

    return files.write_report(
        Path(out),
        REPORT_FILES,
        json.dumps(nan_to_none(report), indent=2) + "\n",
        render_markdown(report, command),
        lambda path: plot_curves(report, path),
    )
