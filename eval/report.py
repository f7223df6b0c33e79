"""Sinks for an :class:`dzarm.eval.harness.Evaluation`: the console table and ``results.json``.

``results.json`` schema (version 2; units rad, m, N m; errors over steady state t >= 2 s)::

    {"version": 2, "created": ISO-8601 UTC, "config": {...}, "software": {package: version},
     "episodes": [{"controller", "scenario", "seed", "diverged", "diverged_at",
                   "lost_tracking", "rms_error": [e1, e2], "max_error": [..],
                   "rms_tip_error", "rms_torque": [..], "max_torque": [..]}],
     "summary":  [{"controller", "scenario", "n", "n_averaged", "n_diverged",
                   "n_lost_tracking", "seeds",
                   "rms_error_mean": [..], "rms_error_std": [..], ... every metric ...}]}

Means are over the ``n_averaged`` episodes that did not diverge; those that lost tracking
(:data:`dzarm.eval.metrics.LOST_TRACKING_RMS`) are in the means and counted. Undefined values
(a metric of an episode that diverged before steady state) are ``null``. Version 2 added the
lost-tracking flag and the counts.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.eval.files import write_text
from dzarm.eval.harness import Evaluation
from dzarm.eval.metrics import nan_to_none

SCHEMA_VERSION = 2
EPISODE_KEYS = (
    "controller", "scenario", "seed", "diverged", "diverged_at", "lost_tracking",
    "rms_error", "max_error", "rms_tip_error", "rms_torque", "max_torque",
)  # fmt: skip


def to_json_dict(evaluation: Evaluation) -> dict[str, Any]:
    """The results.json document for ``evaluation``."""
    episodes = [
        {
            "controller": e.controller,
            "scenario": e.scenario.name,
            "seed": e.seed,
            **e.metrics.to_dict(),
        }
        for e in evaluation.episodes
    ]
    return {
        "version": SCHEMA_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "config": evaluation.config,
        "software": software_versions(),
        "episodes": [{k: ep[k] for k in EPISODE_KEYS} for ep in episodes],
        "summary": nan_to_none(evaluation.summary()),
    }


def write_json(evaluation: Evaluation, path: str | Path) -> Path:
    """Write results.json (creating parent folders) and return its path."""
    text = json.dumps(to_json_dict(evaluation), indent=2, allow_nan=False) + "\n"
    return write_text(path, text)
    return path


def _fmt(mean: float | None, std: float | None, scale: float, n: int) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "—"
    text = f"{mean * scale:.3f}"
    if n > 1 and std is not None and not math.isnan(std):
        text += f" ± {std * scale:.3f}"
    return text


def format_table(evaluation: Evaluation, markdown: bool = False) -> str:
    """Summary table, mean ± std over the seeds that did not diverge.

    Columns: steady-state RMS error per link [mrad], RMS tip error [mm], RMS torque per link
    [N m], how many episodes the means average, and how many diverged or lost tracking.
    """
    headers = ["scenario", "controller", "RMS e1 [mrad]", "RMS e2 [mrad]", "RMS tip [mm]",
               "RMS τ1 [N m]", "RMS τ2 [N m]", "averaged", "diverged", "lost tracking"]  # fmt: skip
    rows = []
    for row in nan_to_none(evaluation.summary()):
        n = row["n_averaged"]
        rows.append([
            row["scenario"], row["controller"],
            _fmt(row["rms_error_mean"][0], row["rms_error_std"][0], 1e3, n),
            _fmt(row["rms_error_mean"][1], row["rms_error_std"][1], 1e3, n),
            _fmt(row["rms_tip_error_mean"], row["rms_tip_error_std"], 1e3, n),
            _fmt(row["rms_torque_mean"][0], row["rms_torque_std"][0], 1.0, n),
            _fmt(row["rms_torque_mean"][1], row["rms_torque_std"][1], 1.0, n),
            f"{n}/{row['n']}", str(row["n_diverged"]), str(row["n_lost_tracking"]),
        ])  # fmt: skip
    return _render(headers, rows, markdown)


def format_ratio_table(evaluation: Evaluation, baseline: str, markdown: bool = False) -> str:
    """How many times lower each controller's error is than ``baseline``'s, per scenario.

    The error is the steady-state RMS joint error averaged over both joints and over the
    seeds (episodes that diverged excluded); the torque column is the ratio of RMS commanded
    torques (link 1 / link 2) to the baseline's. A last row averages the per-scenario ratios.
    """
    rows = {(r["controller"], r["scenario"]): r for r in evaluation.summary()}
    others = [c for c in evaluation.controllers if c != baseline]
    headers = ["scenario", *(f"{c}: error ÷, torque ×" for c in others)]
    table: list[list[str]] = []
    sums: dict[str, list[float]] = {c: [] for c in others}
    for scenario in evaluation.scenarios:
        base = rows.get((baseline, scenario))
        if base is None:
            continue
        cells = [scenario]
        for c in others:
            row = rows.get((c, scenario))
            if row is None:
                cells.append("—")
                continue
            ratio = float(np.mean(base["rms_error_mean"]) / np.mean(row["rms_error_mean"]))
            torque = np.asarray(row["rms_torque_mean"]) / np.asarray(base["rms_torque_mean"])
            notes = [
                f"{row[key]}/{row['n']} {what}"
                for key, what in (("n_diverged", "diverged"), ("n_lost_tracking", "lost tracking"))
                if row[key]
            ]
            div = ", ".join(notes)  # fmt: skip
            if not np.isfinite(ratio):
                cells.append(div)
                continue
            sums[c].append(ratio)
            cells.append(
                f"{_times(ratio)}, {torque[0]:.3f}/{torque[1]:.3f}" + (f", {div}" if div else "")
            )
        table.append(cells)
    table.append(["mean over scenarios", *(
        _times(float(np.nanmean(sums[c]))) if sums[c] else "—" for c in others
    )])  # fmt: skip
    return _render(headers, table, markdown)


def _times(ratio: float) -> str:
    """``base / error`` as words that read right both ways: "3.10x lower", "1.96x higher"."""
    return f"{ratio:.2f}x lower" if ratio >= 1.0 else f"{1.0 / ratio:.2f}x higher"


def software_versions() -> dict[str, str | None]:
    """Python and the versions of the packages that shaped the results (None if absent)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for dist in ("deadzone-arm", "numpy", "numba", "gymnasium", "torch", "stable-baselines3",
                 "safetensors", "rerun-sdk"):  # fmt: skip
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def _render(headers: list[str], rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
    line = "  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True))
    out = [line, "-" * len(line)]
    return "\n".join(
        out + ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    )
