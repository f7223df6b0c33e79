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
from matplotlib.axes import Axes
from matplotlib.figure import Figure, SubFigure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from dzarm.eval.files import atomic_path
from dzarm.eval.harness import EpisodeResult, Evaluation
from dzarm.eval.palette import mpl_color

Target = Figure | SubFigure
"""What a figure is drawn into: a figure of its own, or a cell of the overview."""

FORMATS = ("png", "pdf", "svg")
"""Formats ``--figure-format`` accepts."""

DEFAULT_DPI = 200
"""Resolution of raster output [dots per inch]: enough to print at the figures' size."""

MIN_DPI, MAX_DPI = 50, 1200

ZOOM_AFTER = 20.0
"""Episodes longer than this [s] get zoomed windows beside a min/max envelope."""

ZOOM_SECONDS = 2.0
"""Length of each zoomed window [s]: the first and the last seconds of the episode."""

ENVELOPE_BINS = 600
"""Time bins of the min/max envelope over a long episode."""

OWN_SCALE = 5.0
"""A row whose y-span exceeds this multiple of the median row's gets its own y-range."""

WIDTH = 7.0
"""Figure width [in]: the text width of a two-column paper."""

STYLE: dict[str, Any] = {
    "font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "figure.titlesize": 9,
    "legend.fontsize": 7, "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 0.8,
    "axes.linewidth": 0.6, "legend.frameon": False, "savefig.dpi": DEFAULT_DPI,
    "svg.hashsalt": "dzarm", "path.simplify_threshold": 0.5,
}  # fmt: skip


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


def _color(name: str, i: int) -> tuple[float, float, float]:
    return mpl_color(name, i)


# --- time axes: whole episode, or zoom windows beside an envelope ---------------------------


@dataclass(frozen=True)
class Window:
    """One column of a time plot: samples in [start, stop] s, drawn raw or as an envelope."""

    start: float
    stop: float
    title: str
    envelope: bool = False


def time_windows(
    episodes: Sequence[EpisodeResult], zoom_after: float = ZOOM_AFTER,
    zoom_seconds: float = ZOOM_SECONDS,
) -> list[Window]:  # fmt: skip
    """The columns of a time plot: the whole run, or first / envelope / last for a long one."""
    end = max(float(ep.t[-1] + ep.dt) for ep in episodes)
    if end <= zoom_after:
        return [Window(0.0, end, "")]
    width = end / ENVELOPE_BINS
    return [
        Window(0.0, zoom_seconds, f"first {zoom_seconds:g} s"),
        Window(0.0, end, f"whole run: min/max per {width:.2g} s", envelope=True),
        Window(end - zoom_seconds, end, f"last {zoom_seconds:g} s"),
    ]


def period_window(episodes: Sequence[EpisodeResult]) -> Window:
    """The time window of ``fig_period_link2``: the last period of the reference.

    Eq. 49's period is 2 pi / w; a scenario whose reference is drawn per episode has no one
    period, and gets the last ``ZOOM_SECONDS``.
    """
    from dzarm.envs import Reference

    end = max(float(ep.t[-1] + ep.dt) for ep in episodes)
    reference = episodes[0].scenario.reference
    if isinstance(reference, Reference):
        period = 2.0 * math.pi / reference.frequency
        return Window(max(0.0, end - period), end, f"last reference period ({period:.3g} s)")
    return Window(max(0.0, end - ZOOM_SECONDS), end, f"last {ZOOM_SECONDS:g} s")


def envelope(
    t: np.ndarray, y: np.ndarray, start: float, stop: float, bins: int = ENVELOPE_BINS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min and max of ``y`` over ``bins`` equal time bins of [start, stop]: (centres, lo, hi).

    Empty bins are left out; non-finite samples are ignored (a bin of them only is NaN).
    """
    edges = np.linspace(start, stop, bins + 1)
    first = np.searchsorted(t, edges[:-1])
    keep = np.searchsorted(t, edges[1:]) > first
    first = first[keep]
    if first.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    y = np.where(np.isfinite(y), y, np.nan)[: np.searchsorted(t, stop)]
    centres = 0.5 * (edges[:-1] + edges[1:])[keep]
    return centres, np.fmin.reduceat(y, first), np.fmax.reduceat(y, first)


def _draw_series(ax: Axes, t: np.ndarray, y: np.ndarray, window: Window, **style: Any) -> None:
    if window.envelope:
        c, lo, hi = envelope(t, y, window.start, window.stop)
        ax.fill_between(c, lo, hi, color=style.get("color"), lw=0.3, alpha=0.85, zorder=2)
        return
    a, b = np.searchsorted(t, [window.start, window.stop], side="left")
    if b > a:
        ax.plot(t[a : b + 1], y[a : b + 1], zorder=2, **style)


TITLE_IN, LINE_IN, XAXIS_IN, LEGEND_IN = 0.34, 0.16, 0.42, 0.26
"""Fixed margins [in]: the suptitle, one line of 8 pt axes title, an x axis with its label, a
figure legend below the axes. Laid out by hand: constrained layout cost as much as drawing."""

LEFT_IN, LABELS_IN = 0.62, 1.38
"""Left margin (y tick labels and label) and right margin for the row labels [in]."""


def _grid(
    target: Target, rows: int, cols: int, *, top: float, bottom: float,
    left: float = LEFT_IN, right: float = 0.15, hspace: float = 0.1, wspace: float = 0.1,
    **kwargs: Any,
) -> np.ndarray:  # fmt: skip
    """A rows x cols grid of axes with margins and gaps given in inches."""
    width = target.bbox.width / target.figure.dpi
    height = target.bbox.height / target.figure.dpi
    ax_w = (width - left - right - (cols - 1) * wspace) / cols
    ax_h = (height - top - bottom - (rows - 1) * hspace) / rows
    spec = {"left": left / width, "right": 1 - right / width, "top": 1 - top / height,
            "bottom": bottom / height, "hspace": hspace / ax_h, "wspace": wspace / ax_w,
            **kwargs.pop("gridspec_kw", {})}  # fmt: skip
    return target.subplots(rows, cols, squeeze=False, gridspec_kw=spec, **kwargs)


def _legend_below(target: Target, handles: list[Any], labels: list[str], **kwargs: Any) -> None:
    """A figure legend in the bottom margin, under every axes."""
    kwargs |= {"loc": "lower center", "bbox_to_anchor": (0.5, 0.01)}
    target.legend(handles, labels, bbox_transform=target.transSubfigure, **kwargs)


def _time_grid(
    target: Target, rows: int, windows: Sequence[Window], *, right: float = LABELS_IN,
    legend: bool = False,
) -> np.ndarray:  # fmt: skip
    """A rows x len(windows) grid of axes; columns share x, zoom windows are narrow."""
    ratios = [3.0 if w.envelope else 1.0 for w in windows] if len(windows) > 1 else [1.0]
    titled = any(w.title for w in windows)
    axes = _grid(target, rows, len(windows), top=TITLE_IN + (LINE_IN + 0.06) * titled,
                 bottom=XAXIS_IN + LEGEND_IN * legend, right=right, wspace=0.25 if titled else 0.12,
                 sharex="col", gridspec_kw={"width_ratios": ratios})  # fmt: skip
    for j, window in enumerate(windows):
        axes[0, j].set_xlim(window.start, window.stop)
        if window.title:
            axes[0, j].set_title(window.title)
        axes[-1, j].set_xlabel("time [s]")
        for ax in axes[:, j]:
            ax.margins(x=0)
            if j:
                ax.tick_params(labelleft=False)
    return axes


def _robust_range(series: Sequence[np.ndarray]) -> tuple[float, float] | None:
    """The 0.1-99.9 percentile range of the finite values, so one spike does not flatten all."""
    finite = [s[np.isfinite(s)] for s in series]
    finite = [s for s in finite if s.size]
    if not finite:
        return None
    lo, hi = np.percentile(np.concatenate(finite), [0.1, 99.9])
    return float(lo), float(hi)


def row_limits(
    rows: Sequence[Sequence[np.ndarray]],
    extra: Sequence[tuple[float, float] | None] | None = None,
    own: Sequence[bool] | None = None,
) -> list[tuple[tuple[float, float], bool]]:
    """Y-limits per row and whether the row has its own scale (see :data:`OWN_SCALE`).

    Rows share one range, except those whose span exceeds OWN_SCALE x the median span (or
    those ``own`` names). ``extra`` adds a range a row must show (the dead band, a bound).
    """
    ranges: list[tuple[float, float] | None] = []
    for i, series in enumerate(rows):
        r = _robust_range(series)
        more = extra[i] if extra is not None else None
        if more is not None:
            r = more if r is None else (min(r[0], more[0]), max(r[1], more[1]))
        ranges.append(r)
    spans = [hi - lo for lo, hi in (r for r in ranges if r is not None)]
    typical = float(np.median(spans)) if spans else 0.0
    if own is None:
        own = [r is not None and typical > 0 and r[1] - r[0] > OWN_SCALE * typical
               for r in ranges]  # fmt: skip
    shared = [r for r, o in zip(ranges, own, strict=True) if r is not None and not o]
    common = (min(r[0] for r in shared), max(r[1] for r in shared)) if shared else (-1.0, 1.0)

    def padded(r: tuple[float, float]) -> tuple[float, float]:
        pad = 0.08 * max(r[1] - r[0], 1e-9 * max(1.0, abs(r[0])))
        return r[0] - pad, r[1] + pad

    return [(padded(r if o and r is not None else common), o)
            for r, o in zip(ranges, own, strict=True)]  # fmt: skip


def _row_label(ax: Axes, color: Any, text: str, **style: Any) -> None:
    """The row's legend, at the right of its last axes: a line sample and the text."""
    handle = Line2D([], [], color=color, lw=1.5, **style)
    ax.legend([handle], [text], loc="center left", bbox_to_anchor=(1.02, 0.5),
              handlelength=1.2, borderaxespad=0.0)  # fmt: skip


def _longest(episodes: Sequence[EpisodeResult]) -> EpisodeResult:
    """The episode with the most samples: its reference covers the whole run."""
    return max(episodes, key=lambda ep: ep.t.size)


def _name(ep: EpisodeResult) -> str:
    if ep.metrics.diverged and ep.metrics.diverged_at is not None:
        return f"{ep.controller}\ndiverged at {ep.metrics.diverged_at:.2f} s"
    return ep.controller


def _rms_text(value: float, unit: str, ep: EpisodeResult) -> str:
    """The RMS value for a row label; nothing if undefined or diverged (as in the tables)."""
    if ep.metrics.diverged or not math.isfinite(value):
        return ""
    return f"\nRMS {value:.3f} {unit}" if abs(value) < 1000 else f"\nRMS {value:.3g} {unit}"


# --- Figs. 3-8 --------------------------------------------------------------------------


def draw_reference(target: Target, ep: EpisodeResult, windows: Sequence[Window]) -> None:
    """Fig. 3: the reference trajectories θd1, θd2 (eq. 49)."""
    axes = _time_grid(target, 1, windows, right=0.7)
    for ax, window in zip(axes[0], windows, strict=True):
        for joint, ls in enumerate(("-", "--")):
            _draw_series(ax, ep.t, ep.theta_d[:, joint], window, color="k", ls=ls, lw=1.0)
    axes[0, 0].set_ylabel("angle [rad]")
    handles = [Line2D([], [], color="k", ls=ls) for ls in ("-", "--")]
    axes[0, -1].legend(handles, [r"$\theta_{d1}$", r"$\theta_{d2}$"], loc="center left",
                       bbox_to_anchor=(1.02, 0.5), borderaxespad=0.0)  # fmt: skip


def draw_errors(
    target: Target, episodes: Sequence[EpisodeResult], joint: int, windows: Sequence[Window]
) -> None:
    """Figs. 4-5: the error angle e = θ − θd of link ``joint`` [mrad], one row per controller."""
    axes = _time_grid(target, len(episodes), windows)
    series = [1e3 * ep.error[:, joint] for ep in episodes]
    limits = row_limits([[s] for s in series])
    for i, (ep, y, (ylim, own)) in enumerate(zip(episodes, series, limits, strict=True)):
        color = _color(ep.controller, i)
        for ax, window in zip(axes[i], windows, strict=True):
            ax.axhline(0.0, color="0.6", lw=0.5, zorder=1)
            _draw_series(ax, ep.t, y, window, color=color, lw=0.7)
            ax.set_ylim(*ylim)
        axes[i, 0].set_ylabel(f"$e_{joint + 1}$ [mrad]")
        rms = _rms_text(1e3 * ep.metrics.rms_error[joint], "mrad", ep)
        _row_label(axes[i, -1], color, _name(ep) + rms + ("\n(own y-range)" if own else ""))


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
    titles = 2 * LINE_IN + 0.1  # name and RMS
    # An upper panel carries x ticks when axes are not shared, or when nothing is below it.
    below = XAXIS_IN if any(own) or n % cols else 0.0
    axes = _grid(target, math.ceil(n / cols), cols, top=TITLE_IN + titles,
                 bottom=XAXIS_IN + LEGEND_IN, hspace=titles + below,
                 wspace=0.45 if any(own) else 0.12)  # fmt: skip
    ref_x = (float(ref[:, 0].min()), float(ref[:, 0].max()))
    xlims = row_limits([[ep.tip[:, 0]] for ep in episodes], [ref_x] * n, own)
    for i, ep in enumerate(episodes):
        ax, color = axes.flat[i], _color(ep.controller, i)
        ax.plot(ref[:, 0], 1e3 * ref[:, 1], color="k", lw=1.0, zorder=1)
        ax.plot(ep.tip[:, 0], 1e3 * ep.tip[:, 1], color=color, lw=0.6)
        rms = _rms_text(1e3 * ep.metrics.rms_tip_error, "mm", ep)
        ax.set_title(_name(ep) + rms + (" (own axes)" if own[i] else ""), color=color)
        ax.set(xlim=xlims[i][0], ylim=ylims[i][0])
        # Shared axes are labelled on the outer panels only; own axes everywhere.
        ax.tick_params(labelleft=i % cols == 0 or any(own),
                       labelbottom=i + cols >= n or any(own))  # fmt: skip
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
        color = _color(ep.controller, i)
        for ax, window in zip(axes[i], windows, strict=True):
            ax.axhspan(*bands[i], color="0.87", lw=0, zorder=0)
            for edge in bands[i]:  # the band's edges stay visible over a dense trace
                ax.axhline(edge, color="0.45", ls="--", lw=0.5, zorder=3)
            _draw_series(ax, ep.t, ep.torque[:, joint], window, color=color, lw=0.6)
            ax.set_ylim(*ylim)
        axes[i, 0].set_ylabel(rf"$\tau_{joint + 1}$ [N m]")
        rms = _rms_text(ep.metrics.rms_torque[joint], "N m", ep)
        _row_label(axes[i, -1], color, _name(ep) + rms + ("\n(own y-range)" if own else ""))
    lo, hi = bands[0]
    same = all(b == bands[0] for b in bands)
    text = f"true dead band [{lo:.3g}, {hi:.3g}] N m" if same else "true dead band of each plant"
    band = Patch(facecolor="0.87", edgecolor="0.45", ls="--", lw=0.5)
    _legend_below(target, [band], [text])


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


ESTIMATES = (("beta_a", 0), ("beta_a", 1), ("e_beta", 0), ("e_beta", 1), ("e_beta", 2),
             ("mu", 0), ("mu", 1), ("b_r", 0), ("b_r", 1), ("b_l", 0), ("b_l", 1))  # fmt: skip
"""The rows of the estimates figure: (key in ``EpisodeResult.estimates``, component)."""


def estimate_rows(episodes: Sequence[EpisodeResult]) -> list[tuple[str, int]]:
    """The rows of :data:`ESTIMATES` that at least one of ``episodes`` has."""
    return [(key, k) for key, k in ESTIMATES if any(
        key in ep.estimates and ep.estimates[key].shape[1] > k for ep in episodes)]  # fmt: skip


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
    end = max(float(ep.t[-1] + ep.dt) for ep in cols)
    bounds = [projection_bounds(ep.controller_info) for ep in cols]
    panels = []  # per row: values, true values, limits
    for key, k in rows:
        values = [ep.estimates[key][:, k] if key in ep.estimates else None for ep in cols]
        truths = [ideal_estimate(ep, key) for ep in cols]
        ideals = [None if d is None or not np.isfinite(d[k]) else float(d[k]) for d in truths]
        extra = [_span(b if key == "beta_a" else None, k, d)
                 for b, d in zip(bounds, ideals, strict=True)]  # fmt: skip
        limits = row_limits([[] if v is None else [v] for v in values], extra)
        panels.append((values, ideals, limits))
    own_any = any(own for _, _, limits in panels for _, own in limits)
    lines = 2 if any(ep.metrics.diverged for ep in cols) else 1
    axes = _grid(target, len(rows), len(cols), top=TITLE_IN + lines * LINE_IN + 0.08,
                 bottom=XAXIS_IN + LEGEND_IN + 0.04, left=0.72, sharex=True,
                 wspace=0.42 if own_any else 0.2, hspace=0.22 if own_any else 0.1)  # fmt: skip
    for i, ((key, k), (values, ideals, limits)) in enumerate(zip(rows, panels, strict=True)):
        for j, (ep, v) in enumerate(zip(cols, values, strict=True)):
            ax, color = axes[i, j], _color(ep.controller, episodes.index(ep))
            ax.set_ylim(*limits[j][0])
            # Only the first column labels a shared range; any own range labels every column.
            ax.tick_params(labelleft=j == 0 or any(own for _, own in limits))
            if v is None:
                text = "no adaptive\ninverse" if key in INVERSE_KEYS else "not adapted\n(eq. 50)"
                ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
                        color="0.4")  # fmt: skip
                continue
            if ideals[j] is not None:
                ax.axhline(ideals[j], color="0.55", lw=2.5, alpha=0.5, zorder=1, gid="ideal")
            interval = bounds[j]
            if key == "beta_a" and interval is not None:
                for value in (interval[0][k], interval[1][k]):
                    ax.axhline(value, color="k", ls="--", lw=0.7, zorder=3, gid="projection-bound")
            ax.plot(ep.t, v, color=color, lw=0.9, zorder=2)
        axes[i, 0].set_ylabel(_estimate_label(key, k))
    for j, ep in enumerate(cols):
        axes[0, j].set_xlim(0.0, end)
        axes[0, j].set_title(_name(ep), color=_color(ep.controller, episodes.index(ep)))
        axes[-1, j].set_xlabel("time [s]")
    handles = [Line2D([], [], color="k", ls="--", lw=0.7),
               Line2D([], [], color="0.55", lw=2.5, alpha=0.5)]  # fmt: skip
    labels = [r"projection bounds of $\hat\beta_a$ (A4)",
              r"true value: $\bar k/\mu - 1$, $\beta - \beta_0$, the dead-zone's"]  # fmt: skip
    _legend_below(target, handles, labels, ncols=2)


def _span(
    bounds: tuple[np.ndarray, np.ndarray] | None, k: int, ideal: float | None
) -> tuple[float, float] | None:
    """The range a panel must show besides its trace: projection bounds and ideal value."""
    values = ([float(bounds[0][k]), float(bounds[1][k])] if bounds is not None else []) + (
        [ideal] if ideal is not None else [])  # fmt: skip
    return (min(values), max(values)) if values else None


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
        _Plot("fig3_reference", "Fig. 3: reference trajectories", 2.3,
              lambda f: draw_reference(f, _longest(episodes), windows)),
        _Plot("fig4_error_link1", "Fig. 4: error angle, link 1", _rows_height(n),
              lambda f: draw_errors(f, episodes, 0, windows)),
        _Plot("fig5_error_link2", "Fig. 5: error angle, link 2", _rows_height(n),
              lambda f: draw_errors(f, episodes, 1, windows)),
        _Plot("fig6_tip", "Fig. 6: tip position", 1.2 + 1.7 * tip_rows,
              lambda f: draw_tip(f, episodes)),
        _Plot("fig7_torque_link1", "Fig. 7: input torque, link 1", _rows_height(n) + 0.2,
              lambda f: draw_torques(f, episodes, 0, windows)),
        _Plot("fig8_torque_link2", "Fig. 8: input torque, link 2", _rows_height(n) + 0.2,
              lambda f: draw_torques(f, episodes, 1, windows)),
    ]  # fmt: skip
    plots.append(_Plot(
        "fig_period_link2", "Error angle of link 2 over the last reference period",
        _rows_height(n), lambda f: draw_errors(f, episodes, 1, [period_window(episodes)]),
    ))  # fmt: skip
    adaptive = [ep for ep in episodes if ep.estimates]
    estimates = None
    if adaptive:
        rows = len(estimate_rows(adaptive))
        estimates = _Plot("fig_estimates", "Adaptive estimates", 0.5 + _rows_height(rows),
                          lambda f: draw_estimates(f, episodes))  # fmt: skip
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
    episodes = [evaluation.select(c, scenario)[0] for c in evaluation.controllers
                if evaluation.select(c, scenario)]  # fmt: skip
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


OVERVIEW = (("fig3_reference", "fig6_tip"), ("fig4_error_link1", "fig5_error_link2"),
            ("fig7_torque_link1", "fig8_torque_link2"))  # fmt: skip
"""The overview's grid of Figs. 3-8: the compact figures first."""


def _overview(
    plots: Sequence[_Plot], pixels: dict[str, np.ndarray], stem: Path, formats: Sequence[str],
    dpi: int, caption: str,
) -> list[Path]:  # fmt: skip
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
    width = 0.8 / len(controllers)
    x = np.arange(len(scenarios))
    fig, axes = plt.subplots(1, 2, figsize=(max(WIDTH, 0.9 * len(scenarios) + 3), 3.4),
                             layout="constrained")  # fmt: skip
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
            ax.bar(pos, np.nan_to_num(means), width, yerr=stds, label=c, color=_color(c, i),
                   error_kw={"lw": 0.6})  # fmt: skip
            for p, d in zip(pos, diverged, strict=True):
                if d:  # x in data units, y in axes fraction: just above the x axis
                    ax.text(p, 0.02, f"{d} div", ha="center", va="bottom", fontsize=6,
                            rotation=90, transform=ax.get_xaxis_transform())  # fmt: skip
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
