"""The figure of the adaptive estimates: β̂a (eq. 31) and êβ (eq. 30) against time.

With the projection bounds of ``hinf-proj`` (docs/model.md §3) and each estimate's value on the
episode's true plant (k̄/μ − 1, β − β0).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.lines import Line2D

from dzarm.eval.figures_layout import (
    LEGEND_IN,
    LINE_IN,
    TITLE_IN,
    XAXIS_IN,
    Target,
    _color,
    _grid,
    _legend_below,
    _name,
    line_style,
    row_limits,
)
from dzarm.eval.harness import EpisodeResult

# --- adaptive estimates -----------------------------------------------------------------


def law_info(info: dict[str, Any], dt: float = 5e-4) -> dict[str, Any] | None:
    """The ``describe()`` of the adaptive law inside a controller's ``describe()`` output.

    The law itself has ``gains``; ``hinf+dzi`` nests it under ``base``; the residual names its
    base controller in ``residual.base``, which is rebuilt here to read its settings.
    """
    if "gains" in info:
        return info
    if isinstance(info.get("base"), dict):
        return law_info(info["base"], dt)
    base = info.get("residual", {}).get("base") if isinstance(info.get("residual"), dict) else None
    if isinstance(base, str):
        from dzarm.controllers import make_controller

        try:
            rebuilt = make_controller(base, info.get("control_period", info.get("dt", dt)))
        except (ValueError, KeyError):
            return None
        describe = getattr(rebuilt, "describe", None)
        return law_info(describe(), dt) if callable(describe) else None
    return None


def projection_bounds(info: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """The interval β̂a is projected onto (``hinf-proj``, docs/model.md §3), or None.

    From the controller's A4 bounds and k̄: [k̄/μmax − 1, k̄/μmin − 1] per joint.
    """
    from dzarm.controllers.hinf import DeadZoneBounds

    law = law_info(info)
    if law is None or not law.get("bounds"):
        return None
    lo, hi = DeadZoneBounds(**law["bounds"]).beta_a_interval(tuple(law["gains"]["kbar"]))
    return np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)


def ideal_beta_a(ep: EpisodeResult) -> np.ndarray | None:
    """β̂a = k̄/μ − 1 of the episode's true slopes per joint (NaN where μl ≠ μr), or None."""
    law = law_info(ep.controller_info)
    if law is None:
        return None
    dz = ep.truth.deadzone
    mu_r, mu_l = np.asarray(dz.mu_r, dtype=float), np.asarray(dz.left_slopes, dtype=float)
    ideal = np.asarray(law["gains"]["kbar"], dtype=float) / mu_r - 1.0
    return np.where(np.isclose(mu_r, mu_l), ideal, np.nan)


INVERSE_KEYS = {"mu": "mu_r", "b_r": "b_r", "b_l": "b_l"}
"""The adaptive inverse's estimates (``hinf+adzi``) and the true dead-zone fields they estimate."""


def ideal_estimate(ep: EpisodeResult, key: str) -> np.ndarray | None:
    """What an estimate would be on the episode's true plant.

    β̂a* (above), êβ* = β − β0, or the true dead-zone's slope and break points for the adaptive
    inverse's μ̂, b̂r and b̂l.
    """
    if key == "beta_a":
        return ideal_beta_a(ep)
    if key in INVERSE_KEYS:
        return np.asarray(getattr(ep.truth.deadzone, INVERSE_KEYS[key]), dtype=float)
    law = law_info(ep.controller_info)
    if law is None or "beta0" not in law:
        return None
    return np.asarray(ep.truth.beta, dtype=float) - np.asarray(law["beta0"], dtype=float)


ESTIMATES = (
    ("beta_a", 0),
    ("beta_a", 1),
    ("e_beta", 0),
    ("e_beta", 1),
    ("e_beta", 2),
    ("mu", 0),
    ("mu", 1),
    ("b_r", 0),
    ("b_r", 1),
    ("b_l", 0),
    ("b_l", 1),
)
"""The rows of the estimates figure: (key in ``EpisodeResult.estimates``, component)."""


def estimate_rows(episodes: Sequence[EpisodeResult]) -> list[tuple[str, int]]:
    """The rows of :data:`ESTIMATES` that at least one of ``episodes`` has."""
    return [
        (key, k)
        for key, k in ESTIMATES
        if any(key in ep.estimates and ep.estimates[key].shape[1] > k for ep in episodes)
    ]


def _estimate_label(key: str, k: int) -> str:
    if key == "beta_a":
        return rf"$\hat\beta_{{a,{k + 1}}}$ [–]"
    if key == "mu":
        return rf"$\hat\mu_{{{k + 1}}}$ [–]"
    if key in ("b_r", "b_l"):
        return rf"$\hat b_{{{key[-1]},{k + 1}}}$ [N m]"
    return rf"$\hat e_{{\beta,{k + 1}}}$ [kg m$^2$]"


def draw_estimates(target: Target, episodes: Sequence[EpisodeResult]) -> None:
    """The adaptive estimates against time: one column per adaptive controller, one row each.

    Rows: β̂a per joint (eq. 31), with the projection bounds where the controller projects
    (``hinf-proj`` and the controllers built on it); then êβ (eq. 30), the estimate of
    β − β0 = (a1, a2, a3) − β0 [kg m²]. A grey line marks each estimate's value on the true
    plant (k̄/μ − 1, β − β0); with the dead-zone the laws need not converge to it (docs/model.md
    §4, drift). Rows share their y-range.
    """
    cols = [ep for ep in episodes if ep.estimates]
    rows = estimate_rows(cols)
    end = max(float(ep.t[-1] + ep.control_period) for ep in cols)
    bounds = [projection_bounds(ep.controller_info) for ep in cols]
    panels = []  # per row: values, true values, limits
    for key, k in rows:
        values = [ep.estimates[key][:, k] if key in ep.estimates else None for ep in cols]
        truths = [ideal_estimate(ep, key) for ep in cols]
        ideals = [None if d is None or not np.isfinite(d[k]) else float(d[k]) for d in truths]
        extra = [
            _span(b if key == "beta_a" else None, k, d) for b, d in zip(bounds, ideals, strict=True)
        ]
        limits = row_limits([[] if v is None else [v] for v in values], extra)
        panels.append((values, ideals, limits))
    own_any = any(own for _, _, limits in panels for _, own in limits)
    lines = 2 if any(ep.metrics.diverged for ep in cols) else 1
    axes = _grid(
        target,
        len(rows),
        len(cols),
        top=TITLE_IN + lines * LINE_IN + 0.08,
        bottom=XAXIS_IN + LEGEND_IN + 0.04,
        left=0.72,
        sharex=True,
        wspace=0.42 if own_any else 0.2,
        hspace=0.22 if own_any else 0.1,
    )
    for i, ((key, k), (values, ideals, limits)) in enumerate(zip(rows, panels, strict=True)):
        for j, (ep, v) in enumerate(zip(cols, values, strict=True)):
            ax, color = axes[i, j], _color(ep.controller, episodes.index(ep))
            ax.set_ylim(*limits[j][0])
            # Only the first column labels a shared range; any own range labels every column.
            ax.tick_params(labelleft=j == 0 or any(own for _, own in limits))
            if v is None:
                text = "no adaptive\ninverse" if key in INVERSE_KEYS else "not adapted\n(eq. 50)"
                ax.text(
                    0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4"
                )
                continue
            if ideals[j] is not None:
                ax.axhline(ideals[j], color="0.55", lw=2.5, alpha=0.5, zorder=1, gid="ideal")
            interval = bounds[j]
            if key == "beta_a" and interval is not None:
                for value in (interval[0][k], interval[1][k]):
                    ax.axhline(value, color="k", ls="--", lw=0.7, zorder=3, gid="projection-bound")
            ax.plot(ep.t, v, color=color, lw=0.9, zorder=2, ls=line_style(ep))
        axes[i, 0].set_ylabel(_estimate_label(key, k))
    for j, ep in enumerate(cols):
        axes[0, j].set_xlim(0.0, end)
        axes[0, j].set_title(_name(ep), color=_color(ep.controller, episodes.index(ep)))
        axes[-1, j].set_xlabel("time [s]")
    handles = [
        Line2D([], [], color="k", ls="--", lw=0.7),
        Line2D([], [], color="0.55", lw=2.5, alpha=0.5),
    ]
    labels = [
        r"projection bounds of $\hat\beta_a$ (A4)",
        r"true value: $\bar k/\mu - 1$, $\beta - \beta_0$, the dead-zone's",
    ]
    _legend_below(target, handles, labels, ncols=2)


def _span(
    bounds: tuple[np.ndarray, np.ndarray] | None, k: int, ideal: float | None
) -> tuple[float, float] | None:
    """The range a panel must show besides its trace: projection bounds and ideal value."""
    values = ([float(bounds[0][k]), float(bounds[1][k])] if bounds is not None else []) + (
        [ideal] if ideal is not None else []
    )
    return (min(values), max(values)) if values else None
