"""Figures from harness results: the paper's Figs. 3-8, the adaptive estimates, RMS errors.

Nothing here simulates; it only plots :class:`EpisodeResult` (first seed of each controller).
Figures are sized for a printed page (7 in wide, 8 pt text) and follow three rules:

- **No overlay hides a trace.** Figs. 4, 5, 7 and 8 are small multiples, one row per
  controller, with a common y-range (a row whose range is far larger, a diverging controller
  say, gets its own and says so). Fig. 6 is a grid of panels, one per controller.
- **Legends outside the data.** Each row is labelled at its right (name, RMS value); what
  several rows share (the dead band, line styles) is a figure legend below the axes.
- **Long runs stay readable.** An episode longer than ``zoom_after`` seconds is drawn as a
  min/max envelope over time bins, between zoomed windows on its first and last seconds.

``fig_estimates`` plots the adaptive estimates β̂a (eq. 31) and êβ (eq. 30) against time,
with the projection bounds of ``hinf-proj`` (docs/model.md §3) and each estimate's value on
the episode's true plant (k̄/μ − 1, β − β0). Margins are fixed in inches (:func:`_grid`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from dzarm.eval.figures_estimates import (
    ESTIMATES,
    INVERSE_KEYS,
    draw_estimates,
    estimate_rows,
    ideal_beta_a,
    ideal_estimate,
    law_info,
    projection_bounds,
)
from dzarm.eval.figures_layout import (
    LEGEND_IN,
    LINE_IN,
    TITLE_IN,
    WIDTH,
    XAXIS_IN,
    ZOOM_AFTER,
    ZOOM_SECONDS,
    Target,
    Window,
    _color,
    _draw_series,
    _grid,
    _legend_below,
    _longest,
    _name,
    _rms_text,
    _row_label,
    _time_grid,
    envelope,
    line_style,
    period_window,
    privileged,
    row_limits,
    row_text,
    time_windows,
    window_rms,
)
from dzarm.eval.files import atomic_path
from dzarm.eval.harness import EpisodeResult, Evaluation

__all__ = [
    "DEFAULT_DPI",
    "ESTIMATES",
    "FORMATS",
    "INVERSE_KEYS",
    "WIDTH",
    "check_formats",
    "draw_estimates",
    "envelope",
    "estimate_rows",
    "ideal_beta_a",
    "ideal_estimate",
    "law_info",
    "paper_figures",
    "period_window",
    "projection_bounds",
    "rms_chart",
    "rms_figure",
    "row_limits",
    "style",
    "time_windows",
]

FORMATS = ("png", "pdf", "svg")
"""Formats ``--figure-format`` accepts."""

DEFAULT_DPI = 200
"""Resolution of raster output [dots per inch]: enough to print at the figures' size."""

MIN_DPI, MAX_DPI = 50, 1200

STYLE: dict[str, Any] = {
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "figure.titlesize": 9,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "lines.linewidth": 0.8,
    "axes.linewidth": 0.6,
    "legend.frameon": False,
    "savefig.dpi": DEFAULT_DPI,
    "svg.hashsalt": "dzarm",
    "path.simplify_threshold": 0.5,
}


def style() -> Any:
    """A context with :data:`STYLE` in force (matplotlib's rc_context)."""
    return plt.rc_context(STYLE)  # type: ignore[arg-type]


_METADATA: dict[str, dict[str, Any]] = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}
"""No time stamps, so the same run writes the same vector files."""


def check_formats(formats: Sequence[str]) -> tuple[str, ...]:
    """Validate figure formats (see :data:`FORMATS`); return them de-duplicated, in order."""
    valid = ", ".join(FORMATS)
    if not formats or any(not f for f in formats):
        raise ValueError(f"empty figure format in {','.join(formats)!r}; valid: {valid}")
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"unknown figure format {unknown[0]!r}; valid: {valid}")
    return tuple(dict.fromkeys(formats))


def check_dpi(dpi: int) -> int:
    """Validate a resolution in [MIN_DPI, MAX_DPI] dots per inch."""
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not MIN_DPI <= dpi <= MAX_DPI:
        raise ValueError(f"dpi must be an integer in [{MIN_DPI}, {MAX_DPI}], got {dpi!r}")
    return dpi


def save_figure(fig: Figure, path: Path, dpi: int) -> None:
    """Save ``fig`` atomically in the format of ``path``'s suffix, then close it."""
    fmt = path.suffix.lstrip(".") or "png"
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=dpi, format=fmt, metadata=_METADATA.get(fmt))
    plt.close(fig)


def save_formats(fig: Figure, stem: Path, formats: Sequence[str], dpi: int) -> list[Path]:
    """Save ``fig`` as ``stem.<format>`` for each format, then close it; return the paths."""
    return _save(fig, stem, formats, dpi)[0]


def _save(
    fig: Figure, stem: Path, formats: Sequence[str], dpi: int
) -> tuple[list[Path], np.ndarray | None]:
    """Save and close ``fig``; also return its PNG pixels (RGBA) if PNG is among the formats.

    The PNG is drawn once, on an Agg canvas, and written from that buffer, which the
    overview then reuses instead of drawing every axes again.
    """
    paths, pixels = [], None
    for fmt in formats:
        path = stem.with_name(f"{stem.name}.{fmt}")
        if fmt == "png":
            pixels = _pixels(fig, dpi)
            _write_png(pixels, path, dpi)
        else:
            with atomic_path(path) as temp:
                fig.savefig(temp, dpi=dpi, format=fmt, metadata=_METADATA.get(fmt))
        paths.append(path)
    plt.close(fig)
    return paths, pixels


def _pixels(fig: Figure, dpi: int) -> np.ndarray:
    """``fig`` drawn at ``dpi`` as an (H, W, 4) uint8 array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy()


def _write_png(pixels: np.ndarray, path: Path, dpi: int) -> None:
    from PIL import Image

    with atomic_path(path) as temp:
        rgb = np.ascontiguousarray(pixels[..., :3])  # opaque: the alpha channel adds nothing
        Image.fromarray(rgb).save(temp, format="png", dpi=(dpi, dpi), compress_level=3)


def _tile(rows: Sequence[Sequence[np.ndarray]]) -> np.ndarray:
    """Images side by side in rows, on white, each row as tall as its tallest image."""
    width = max(sum(im.shape[1] for im in row) for row in rows)
    strips = []
    for row in rows:
        height = max(im.shape[0] for im in row)
        strip = np.full((height, width, 4), 255, dtype=np.uint8)
        x = 0
        for im in row:
            strip[: im.shape[0], x : x + im.shape[1]] = im
            x += im.shape[1]
        strips.append(strip)
    return np.concatenate(strips, axis=0)


# --- Figs. 3-8 --------------------------------------------------------------------------


def draw_reference(target: Target, ep: EpisodeResult, windows: Sequence[Window]) -> None:
    """Fig. 3: the reference trajectories θd1, θd2 (eq. 49)."""
    axes = _time_grid(target, 1, windows, right=0.7)
    for ax, window in zip(axes[0], windows, strict=True):
        for joint, ls in enumerate(("-", "--")):
            _draw_series(ax, ep.t, ep.theta_d[:, joint], window, color="k", ls=ls, lw=1.0)
    axes[0, 0].set_ylabel("angle [rad]")
    handles = [Line2D([], [], color="k", ls=ls) for ls in ("-", "--")]
    axes[0, -1].legend(
        handles,
        [r"$\theta_{d1}$", r"$\theta_{d2}$"],
        loc="center left",
        bbox_to_anchor=(1.02, 0.5),
        borderaxespad=0.0,
    )


def draw_errors(
    target: Target,
    episodes: Sequence[EpisodeResult],
    joint: int,
    windows: Sequence[Window],
    *,
    rms_of_window: bool = False,
) -> None:
    """Figs. 4-5: the error angle e = θ − θd of link ``joint`` [mrad], one row per controller.

    Each row's label gives the steady-state RMS error (t >= 2 s, as in the tables), or with
    ``rms_of_window`` the RMS over the samples of the one plotted window (``fig_period_link2``).
    """
    axes = _time_grid(target, len(episodes), windows)
    series = [1e3 * ep.error[:, joint] for ep in episodes]
    limits = row_limits([[s] for s in series])
    for i, (ep, y, (ylim, own)) in enumerate(zip(episodes, series, limits, strict=True)):
        color, ls = _color(ep.controller, i), line_style(ep)
        for ax, window in zip(axes[i], windows, strict=True):
            ax.axhline(0.0, color="0.6", lw=0.5, zorder=1)
            _draw_series(ax, ep.t, y, window, color=color, lw=0.7, ls=ls)
            ax.set_ylim(*ylim)
        axes[i, 0].set_ylabel(f"$e_{joint + 1}$ [mrad]")
        steady = 1e3 * ep.metrics.rms_error[joint]  # t >= 2 s, as in the tables
        value = window_rms(ep, y, windows[0]) if rms_of_window else steady
        _row_label(axes[i, -1], color, row_text(ep, value, "mrad", own), ls=ls)


def draw_tip(target: Target, episodes: Sequence[EpisodeResult]) -> None:
    """Fig. 6: tip paths, y exaggerated [mm]; eq. 49's reference runs along y = 0. One panel each.

    Panels share their axes, except a path far off the others (a diverging one), which gets
    its own and says so.
    """
    n = len(episodes)
    cols = min(3, n)
    ref = _longest(episodes).reference_tip  # a diverged episode's reference stops early
    ylims = row_limits([[1e3 * ep.tip[:, 1]] for ep in episodes])
    own = [o for _, o in ylims]
    titles = (2 + max(_name(ep).count("\n") for ep in episodes)) * LINE_IN + 0.1  # name, RMS
    # An upper panel carries x ticks when axes are not shared, or when nothing is below it.
    below = XAXIS_IN if any(own) or n % cols else 0.0
    axes = _grid(
        target,
        math.ceil(n / cols),
        cols,
        top=TITLE_IN + titles,
        bottom=XAXIS_IN + LEGEND_IN,
        hspace=titles + below,
        wspace=0.45 if any(own) else 0.12,
    )
    ref_x = (float(ref[:, 0].min()), float(ref[:, 0].max()))
    xlims = row_limits([[ep.tip[:, 0]] for ep in episodes], [ref_x] * n, own)
    for i, ep in enumerate(episodes):
        ax, color = axes.flat[i], _color(ep.controller, i)
        ax.plot(ref[:, 0], 1e3 * ref[:, 1], color="k", lw=1.0, zorder=1)
        ax.plot(ep.tip[:, 0], 1e3 * ep.tip[:, 1], color=color, lw=0.6, ls=line_style(ep))
        rms = _rms_text(1e3 * ep.metrics.rms_tip_error, "mm", ep)
        ax.set_title(_name(ep) + rms + (" (own axes)" if own[i] else ""), color=color)
        ax.set(xlim=xlims[i][0], ylim=ylims[i][0])
        # Shared axes are labelled on the outer panels only; own axes everywhere.
        ax.tick_params(labelleft=i % cols == 0 or any(own), labelbottom=i + cols >= n or any(own))
        if i % cols == 0:
            ax.set_ylabel("tip y [mm]")
        if i + cols >= n:
            ax.set_xlabel("tip x [m]")
    for ax in axes.flat[n:]:
        ax.remove()
    on_axis = bool(np.all(np.abs(ref[:, 1]) < 1e-9))  # eq. 49's tip runs along y = 0
    label = "reference (y = 0)" if on_axis else "reference"
    _legend_below(target, [Line2D([], [], color="k", lw=1.0)], [label])


def draw_torques(
    target: Target, episodes: Sequence[EpisodeResult], joint: int, windows: Sequence[Window]
) -> None:
    """Figs. 7-8: commanded torque τ of link ``joint`` [N m], one row per controller.

    The grey band is the true dead band [b_l, b_r] of the episode's plant (eq. 10), where the
    command has no effect.
    """
    axes = _time_grid(target, len(episodes), windows, legend=True)
    bands = [(ep.truth.deadzone.b_l[joint], ep.truth.deadzone.b_r[joint]) for ep in episodes]
    limits = row_limits([[ep.torque[:, joint]] for ep in episodes], bands)
    for i, (ep, (ylim, own)) in enumerate(zip(episodes, limits, strict=True)):
        color, ls = _color(ep.controller, i), line_style(ep)
        for ax, window in zip(axes[i], windows, strict=True):
            ax.axhspan(*bands[i], color="0.87", lw=0, zorder=0)
            for edge in bands[i]:  # the band's edges stay visible over a dense trace
                ax.axhline(edge, color="0.45", ls="--", lw=0.5, zorder=3)
            _draw_series(ax, ep.t, ep.torque[:, joint], window, color=color, lw=0.6, ls=ls)
            ax.set_ylim(*ylim)
        axes[i, 0].set_ylabel(rf"$\tau_{joint + 1}$ [N m]")
        text = row_text(ep, ep.metrics.rms_torque[joint], "N m", own)
        _row_label(axes[i, -1], color, text, ls=ls)
    lo, hi = bands[0]
    same = all(b == bands[0] for b in bands)
    text = f"true dead band [{lo:.3g}, {hi:.3g}] N m" if same else "true dead band of each plant"
    band = Patch(facecolor="0.87", edgecolor="0.45", ls="--", lw=0.5)
    _legend_below(target, [band], [text])


# --- writing ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Plot:
    name: str
    title: str
    height: float
    """Height of the standalone figure [in]."""
    draw: Callable[[Target], None]


def _rows_height(rows: int) -> float:
    return 1.1 + 0.82 * rows


def _plots(
    episodes: Sequence[EpisodeResult], windows: Sequence[Window]
) -> tuple[list[_Plot], _Plot | None]:
    """Figs. 3-8 and, if any controller adapts, the estimates figure."""
    n = len(episodes)
    tip_rows = math.ceil(n / min(3, n))
    plots = [
        _Plot(
            "fig3_reference",
            "Fig. 3: reference trajectories",
            2.3,
            lambda f: draw_reference(f, _longest(episodes), windows),
        ),
        _Plot(
            "fig4_error_link1",
            "Fig. 4: error angle, link 1",
            _rows_height(n),
            lambda f: draw_errors(f, episodes, 0, windows),
        ),
        _Plot(
            "fig5_error_link2",
            "Fig. 5: error angle, link 2",
            _rows_height(n),
            lambda f: draw_errors(f, episodes, 1, windows),
        ),
        _Plot(
            "fig6_tip",
            "Fig. 6: tip position",
            1.2 + 1.7 * tip_rows,
            lambda f: draw_tip(f, episodes),
        ),
        _Plot(
            "fig7_torque_link1",
            "Fig. 7: input torque, link 1",
            _rows_height(n) + 0.2,
            lambda f: draw_torques(f, episodes, 0, windows),
        ),
        _Plot(
            "fig8_torque_link2",
            "Fig. 8: input torque, link 2",
            _rows_height(n) + 0.2,
            lambda f: draw_torques(f, episodes, 1, windows),
        ),
    ]
    plots.append(
        _Plot(
            "fig_period_link2",
            "Error angle of link 2 over the last reference period (RMS over that period)",
            _rows_height(n),
            lambda f: draw_errors(f, episodes, 1, [period_window(episodes)], rms_of_window=True),
        )
    )
    adaptive = [ep for ep in episodes if ep.estimates]
    estimates = None
    if adaptive:
        rows = len(estimate_rows(adaptive))
        estimates = _Plot(
            "fig_estimates",
            "Adaptive estimates",
            0.5 + _rows_height(rows),
            lambda f: draw_estimates(f, episodes),
        )
    return plots, estimates


def paper_figures(
    evaluation: Evaluation,
    scenario: str,
    out: Path,
    *,
    formats: Sequence[str] = ("png",),
    dpi: int = DEFAULT_DPI,
    zoom_after: float = ZOOM_AFTER,
    zoom_seconds: float = ZOOM_SECONDS,
) -> list[Path]:
    """Write Figs. 3-8, ``fig_estimates`` and an overview of Figs. 3-8 for ``scenario``.

    Each figure is written once per format (``out/<name>.<format>``); returns the paths.
    """
    formats, dpi = check_formats(formats), check_dpi(dpi)
    evaluation.require_traces("the figures")
    out.mkdir(parents=True, exist_ok=True)
    episodes = [
        evaluation.select(c, scenario)[0]
        for c in evaluation.controllers
        if evaluation.select(c, scenario)
    ]
    if not episodes:
        return []
    windows = time_windows(episodes, zoom_after, zoom_seconds)
    plots, estimates = _plots(episodes, windows)
    caption = f"scenario {scenario}, seed {episodes[0].seed}"
    paths: list[Path] = []
    pixels: dict[str, np.ndarray] = {}
    with style():
        for plot in [*plots, *([estimates] if estimates else [])]:
            fig = plt.figure(figsize=(WIDTH, plot.height))
            plot.draw(fig)
            fig.suptitle(f"{plot.title}: {caption}")
            written, image = _save(fig, out / plot.name, formats, dpi)
            paths += written
            if image is not None:
                pixels[plot.name] = image
        paths += _overview(plots, pixels, out / "overview", formats, dpi, caption)
    return paths


OVERVIEW = (
    ("fig3_reference", "fig6_tip"),
    ("fig4_error_link1", "fig5_error_link2"),
    ("fig7_torque_link1", "fig8_torque_link2"),
)
"""The overview's grid of Figs. 3-8: the compact figures first."""


def _overview(
    plots: Sequence[_Plot],
    pixels: dict[str, np.ndarray],
    stem: Path,
    formats: Sequence[str],
    dpi: int,
    caption: str,
) -> list[Path]:
    """Figs. 3-8 on one page: the PNG tiles the figures' own pixels; vector formats redraw."""
    title = f"Paper Figs. 3-8 reproduced: {caption}"
    paths = []
    if "png" in formats:
        head = plt.figure(figsize=(2 * WIDTH, 0.35))
        head.text(0.5, 0.5, title, ha="center", va="center", fontsize=10)
        banner = _pixels(head, dpi)
        plt.close(head)
        image = _tile([[banner], *[[pixels[name] for name in row] for row in OVERVIEW]])
        paths.append(stem.with_name(f"{stem.name}.png"))
        _write_png(image, paths[-1], dpi)
    vector = [f for f in formats if f != "png"]
    if vector:
        by_name = {p.name: p for p in plots}
        grid = [[by_name[name] for name in row] for row in OVERVIEW]
        heights = [max(p.height for p in row) for row in grid]
        fig = plt.figure(figsize=(2 * WIDTH, sum(heights) + 0.3))
        parts = fig.subfigures(2, 1, height_ratios=[0.3, sum(heights)])
        assert isinstance(parts, np.ndarray)
        head, body = parts
        head.text(0.5, 0.5, title, ha="center", va="center", fontsize=10)
        cells = body.subfigures(len(grid), 2, height_ratios=heights)
        assert isinstance(cells, np.ndarray)
        for sub, plot in zip(cells.flat, [p for row in grid for p in row], strict=True):
            plot.draw(sub)
            sub.suptitle(plot.title)
        paths += _save(fig, stem, vector, dpi)[0]
    return paths


def rms_chart(
    evaluation: Evaluation,
    path: Path,
    *,
    formats: Sequence[str] | None = None,
    dpi: int = DEFAULT_DPI,
) -> list[Path]:
    """Write :func:`rms_figure` as ``path`` with each format's suffix (default: ``path``'s own).

    Returns the paths.
    """
    formats = check_formats(formats or [path.suffix.lstrip(".") or "png"])
    dpi = check_dpi(dpi)
    with style():
        return save_formats(rms_figure(evaluation), path.with_suffix(""), formats, dpi)


def _minor_log_label(value: float, _: object) -> str:
    """Label the minor ticks 2 and 5 of each decade of a log axis, as plain numbers."""
    if value <= 0:
        return ""
    mantissa = round(value / 10 ** math.floor(math.log10(value)), 6)
    return f"{value:g}" if mantissa in (2.0, 5.0) else ""


def rms_figure(evaluation: Evaluation) -> Figure:
    """Grouped bars of steady-state RMS error [mrad], controllers x scenarios, one panel per link.

    Bars are means over the seeds that did not diverge, with std whiskers; "k div" marks a
    cell where k seeds diverged (no bar when all did).
    """
    from matplotlib.ticker import FuncFormatter

    summary = {(r["controller"], r["scenario"]): r for r in evaluation.summary()}
    controllers, scenarios = evaluation.controllers, evaluation.scenarios
    refs = {ep.controller for ep in evaluation.episodes if privileged(ep)}
    width = 0.8 / len(controllers)
    x = np.arange(len(scenarios))
    fig, axes = plt.subplots(
        1, 2, figsize=(max(WIDTH, 0.9 * len(scenarios) + 3), 3.4), layout="constrained"
    )
    for joint, ax in enumerate(axes):
        tops: list[float] = []
        for i, c in enumerate(controllers):
            means, stds, diverged = [], [], []
            for s in scenarios:
                row = summary.get((c, s))
                means.append(np.nan if row is None else 1e3 * row["rms_error_mean"][joint])
                stds.append(
                    0.0 if row is None else 1e3 * np.nan_to_num(row["rms_error_std"][joint])
                )
                diverged.append(0 if row is None else int(row["n_diverged"]))
            pos = x - 0.4 + width * (i + 0.5)
            tops += [m + d for m, d in zip(means, stds, strict=True) if m > 0]
            ax.bar(
                pos,
                np.nan_to_num(means),
                width,
                yerr=stds,
                label=c + (" (privileged)" if c in refs else ""),
                color=_color(c, i),
                error_kw={"lw": 0.6},
                hatch="///" if c in refs else None,  # the reference, not a competitor
                edgecolor="white" if c in refs else None,
            )
            for p, d in zip(pos, diverged, strict=True):
                if d:  # x in data units, y in axes fraction: just above the x axis
                    ax.text(
                        p,
                        0.02,
                        f"{d} div",
                        ha="center",
                        va="bottom",
                        fontsize=6,
                        rotation=90,
                        transform=ax.get_xaxis_transform(),
                    )
        heights = [bar.get_height() for bar in ax.patches if bar.get_height() > 0]
        if heights:  # else no steady state at all: a linear axis
            ax.set_yscale("log")
            # Bars start below the smallest: on a log axis the bottom is arbitrary otherwise.
            ax.set_ylim(min(heights) / 2.5, max(tops) * 1.6)
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))  # 0.1, not 10^-1
            ax.yaxis.set_minor_formatter(FuncFormatter(_minor_log_label))
        ax.set_xticks(x, scenarios, rotation=30, ha="right")
        ax.set(ylabel=f"steady-state RMS $e_{joint + 1}$ [mrad]", title=f"link {joint + 1}")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper")
    return fig
