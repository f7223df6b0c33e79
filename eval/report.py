"""Sinks for an :class:`dzarm.eval.harness.Evaluation`: the console table and ``results.json``.

``results.json`` schema (version 3; units rad, m, N m; errors over steady state t >= 2 s)::

    {"version": 3, "created": ISO-8601 UTC, "config": {...}, "software": {package: version},
     "episodes": [{"controller", "scenario", "seed", "diverged", "diverged_at",
                   "lost_tracking", "rms_error": [e1, e2], "max_error": [..],
                   "rms_tip_error", "rms_torque": [..], "max_torque": [..]}],
     "summary":  [{"controller", "scenario", "n", "n_averaged", "n_diverged",
                   "n_lost_tracking", "seeds",
                   "rms_error_mean": [..], "rms_error_std": [..], ... every metric ...,
                   "score", "score_error", "score_capped", "privileged"}],
     "score": null or {"formula", "error", "zero", "hundred", "privileged",
                       "diverged_error", "note", "anchors_added": [..],
                       "anchor_summary": [summary rows of the anchors run only for the score]}}

Means are over the ``n_averaged`` episodes that did not diverge; those that lost tracking
(:data:`dzarm.eval.metrics.LOST_TRACKING_RMS`) are in the means and counted. Undefined values
(a metric of an episode that diverged before steady state) are ``null``. Version 2 added the
lost-tracking flag and the counts; version 3 the normalised score (:mod:`dzarm.eval.score`:
``score``, and ``score_error`` [rad], its error, diverged episodes counted at the cap) next to
the raw errors. Anchors that were run only for the score (``anchors_added``) are kept out of
``episodes``, ``summary`` and ``config.controllers``.
"""

from __future__ import annotations

import json
import math
import textwrap
from collections.abc import Collection, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dzarm.eval.files import write_text
from dzarm.eval.harness import Evaluation
from dzarm.eval.metrics import nan_to_none
from dzarm.eval.score import HUNDRED, ZERO, ScoreRow, definition, table_scores

SCHEMA_VERSION = 3
EPISODE_KEYS = (
    "controller",
    "scenario",
    "seed",
    "diverged",
    "diverged_at",
    "lost_tracking",
    "rms_error",
    "max_error",
    "rms_tip_error",
    "rms_torque",
    "max_torque",
)


def to_json_dict(
    evaluation: Evaluation,
    scores: Sequence[ScoreRow] | None = None,
    added: Collection[str] = (),
) -> dict[str, Any]:
    """The results.json document for ``evaluation``.

    Args:
        evaluation: The run, anchors included.
        scores: :func:`dzarm.eval.score.score_rows` of the run, or None (no score).
        added: Controllers run only as the score's anchors: their rows go to
            ``score.anchor_summary``, not to ``episodes`` and ``summary``.
    """
    shown = evaluation.only(c for c in evaluation.controllers if c not in added)
    episodes = [
        {
            "controller": e.controller,
            "scenario": e.scenario.name,
            "seed": e.seed,
            **e.metrics.to_dict(),
        }
        for e in shown.episodes
    ]
    by_row = {(r.controller, r.scenario): r for r in scores or ()}

    def summary(ev: Evaluation) -> list[dict[str, Any]]:
        rows = ev.summary()
        if scores is not None:
            for row in rows:
                r = by_row[(row["controller"], row["scenario"])]
                row.update(
                    score=r.score,
                    score_error=r.error,
                    score_capped=r.n_capped,
                    privileged=r.privileged,
                )
        return nan_to_none(rows)

    score = None
    if scores is not None:
        anchors = evaluation.only(c for c in evaluation.controllers if c in added)
        score = {
            **definition(),
            "anchors_added": list(anchors.controllers),
            "anchor_summary": summary(anchors),
        }
    return {
        "version": SCHEMA_VERSION,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "config": shown.config,
        "software": software_versions(),
        "episodes": [{k: ep[k] for k in EPISODE_KEYS} for ep in episodes],
        "summary": summary(shown),
        "score": score,
    }


def write_json(
    evaluation: Evaluation,
    path: str | Path,
    scores: Sequence[ScoreRow] | None = None,
    added: Collection[str] = (),
) -> Path:
    """Write results.json (creating parent folders) and return its path (see ``to_json_dict``)."""
    text = json.dumps(to_json_dict(evaluation, scores, added), indent=2, allow_nan=False) + "\n"
    return write_text(path, text)


def _fmt(mean: float | None, std: float | None, scale: float, n: int) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "—"
    text = f"{mean * scale:.3f}"
    if n > 1 and std is not None and not math.isnan(std):
        text += f" ± {std * scale:.3f}"
    return text


def format_table(
    evaluation: Evaluation,
    markdown: bool = False,
    scores: Sequence[ScoreRow] | None = None,
    added: Collection[str] = (),
    *,
    score: bool = True,
) -> str:
    """Summary table, mean ± std over the seeds that did not diverge.

    Columns: steady-state RMS error per link [mrad], the score's error (both links and every
    seed, diverged episodes at the cap) [mrad] and the score beside them, RMS tip error [mm],
    RMS torque per link [N m], how many episodes the means average, and how many diverged or
    lost tracking. A privileged controller is labelled so, and the controllers in ``added``
    (run only as the score's anchors) are labelled "anchor"; a note under the table defines
    the score.

    The score columns are there whenever the anchors (``case1`` and ``oracle``) ran on some
    scenario: ``scores`` if given, else :func:`dzarm.eval.score.table_scores` of
    ``evaluation``. A scenario where they did not both run shows "—" as its scores, and the
    note says why. ``score=False`` leaves the score columns out.
    """
    if not score:
        scores = None
    elif scores is None:
        scores = table_scores(evaluation)
    with_score = scores is not None
    headers = [
        "scenario",
        "controller",
        "RMS e1 [mrad]",
        "RMS e2 [mrad]",
        *(["score e [mrad]", "score"] if with_score else []),
        "RMS tip [mm]",
        "RMS τ1 [N m]",
        "RMS τ2 [N m]",
        "averaged",
        "diverged",
        "lost tracking",
    ]
    by_row = {(r.controller, r.scenario): r for r in scores or ()}
    privileged = {e.controller for e in evaluation.episodes if e.controller_info.get("privileged")}
    rows = []
    for row in nan_to_none(evaluation.summary()):
        n, name = row["n_averaged"], row["controller"]
        extra = []
        if with_score:
            r = by_row[(name, row["scenario"])]
            extra = [
                f"{r.error * 1e3:#.4g}" + (f" ({r.n_capped} capped)" if r.n_capped else ""),
                f"{r.score:.1f}" if math.isfinite(r.score) else "—",
            ]
        tags = [
            t for t, on in (("privileged", name in privileged), ("anchor", name in added)) if on
        ]
        rows.append(
            [
                row["scenario"],
                name + (f" ({', '.join(tags)})" if tags else ""),
                _fmt(row["rms_error_mean"][0], row["rms_error_std"][0], 1e3, n),
                _fmt(row["rms_error_mean"][1], row["rms_error_std"][1], 1e3, n),
                *extra,
                _fmt(row["rms_tip_error_mean"], row["rms_tip_error_std"], 1e3, n),
                _fmt(row["rms_torque_mean"][0], row["rms_torque_std"][0], 1.0, n),
                _fmt(row["rms_torque_mean"][1], row["rms_torque_std"][1], 1.0, n),
                f"{n}/{row['n']}",
                str(row["n_diverged"]),
                str(row["n_lost_tracking"]),
            ]
        )
    table = _render(headers, rows, markdown)
    if not with_score:
        return table
    undefined = any(not math.isfinite(r.score) and not r.unscored for r in scores or ())
    unanchored = any(r.unscored for r in scores or ())
    return table + "\n\n" + score_note(markdown, undefined, unanchored)


def score_note(markdown: bool = False, undefined: bool = False, unanchored: bool = False) -> str:
    """The note under the table: what the score is, and that the oracle is privileged.

    With ``undefined`` (the anchors do not order) or ``unanchored`` (they did not both run on
    a scenario), it also says what a score of "—" means.
    """
    from dzarm.eval.score import DIVERGED_ERROR

    text = (
        f"score = 100 (ln e_{ZERO} - ln e) / (ln e_{ZERO} - ln e_{HUNDRED}) per scenario, e the "
        "'score e' column: the steady-state RMS error over both links and every seed, a "
        f"diverged episode counted as {DIVERGED_ERROR * 1e3:g} mrad ('capped'). 0 = {ZERO} "
        f"(uncompensated), 100 = {HUNDRED}. {HUNDRED} is PRIVILEGED: it reads the true "
        "dead-zone, an upper anchor, never a baseline to beat."
    )
    if undefined:
        text += f" A score of — : the anchors do not order there (e_{HUNDRED} >= e_{ZERO})."
    if unanchored:
        text += (
            f" A score of — : {ZERO} and {HUNDRED} did not both run on that scenario with the "
            "same seeds (run them beside it)."
        )
    return text if markdown else textwrap.fill(text, width=100, break_on_hyphens=False)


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
            div = ", ".join(notes)
            if not np.isfinite(ratio):
                cells.append(div)
                continue
            sums[c].append(ratio)
            cells.append(
                f"{_times(ratio)}, {torque[0]:.3f}/{torque[1]:.3f}" + (f", {div}" if div else "")
            )
        table.append(cells)
    table.append(
        [
            "mean over scenarios",
            *(_times(float(np.nanmean(sums[c]))) if sums[c] else "—" for c in others),
        ]
    )
    return _render(headers, table, markdown)


def _times(ratio: float) -> str:
    """``base / error`` as words that read right both ways: "3.10x lower", "1.96x higher"."""
    return f"{ratio:.2f}x lower" if ratio >= 1.0 else f"{1.0 / ratio:.2f}x higher"


def software_versions() -> dict[str, str | None]:
    """Python and the versions of the packages that shaped the results (None if absent)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for dist in (
        "deadzone-arm",
        "numpy",
        "numba",
        "gymnasium",
        "torch",
        "stable-baselines3",
        "safetensors",
        "rerun-sdk",
    ):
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
