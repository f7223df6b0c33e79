"""The layout of the figures: time axes, grids with margins in inches, y-ranges, row labels.

A time axis shows a whole episode, or zoomed windows on its first and last seconds beside a
min/max envelope over time bins (episodes longer than :data:`ZOOM_AFTER`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure, SubFigure
from matplotlib.lines import Line2D

from dzarm.eval.harness import EpisodeResult
from dzarm.eval.palette import PRIVILEGED_LINESTYLE, mpl_color

Target = Figure | SubFigure
"""What a figure is drawn into: a figure of its own, or a cell of the overview."""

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


def _color(name: str, i: int) -> tuple[float, float, float]:
    return mpl_color(name, i)


def privileged(ep: EpisodeResult) -> bool:
    """Whether the episode's controller read the true plant (the ``oracle`` reference)."""
    return bool(ep.controller_info.get("privileged", False))


def line_style(ep: EpisodeResult) -> str:
    """Dashed for a privileged controller (a reference, not a competitor), else solid."""
    return PRIVILEGED_LINESTYLE if privileged(ep) else "-"


# --- time axes: whole episode, or zoom windows beside an envelope ---------------------------


@dataclass(frozen=True)
class Window:
    """One column of a time plot: samples in [start, stop] s, drawn raw or as an envelope."""

    start: float
    stop: float
    title: str
    envelope: bool = False


def time_windows(
    episodes: Sequence[EpisodeResult],
    zoom_after: float = ZOOM_AFTER,
    zoom_seconds: float = ZOOM_SECONDS,
) -> list[Window]:
    """The columns of a time plot: the whole run, or first / envelope / last for a long one."""
    end = max(float(ep.t[-1] + ep.control_period) for ep in episodes)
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

    end = max(float(ep.t[-1] + ep.control_period) for ep in episodes)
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
    target: Target,
    rows: int,
    cols: int,
    *,
    top: float,
    bottom: float,
    left: float = LEFT_IN,
    right: float = 0.15,
    hspace: float = 0.1,
    wspace: float = 0.1,
    **kwargs: Any,
) -> np.ndarray:
    """A rows x cols grid of axes with margins and gaps given in inches."""
    width = target.bbox.width / target.figure.dpi
    height = target.bbox.height / target.figure.dpi
    ax_w = (width - left - right - (cols - 1) * wspace) / cols
    ax_h = (height - top - bottom - (rows - 1) * hspace) / rows
    spec = {
        "left": left / width,
        "right": 1 - right / width,
        "top": 1 - top / height,
        "bottom": bottom / height,
        "hspace": hspace / ax_h,
        "wspace": wspace / ax_w,
        **kwargs.pop("gridspec_kw", {}),
    }
    return target.subplots(rows, cols, squeeze=False, gridspec_kw=spec, **kwargs)


def _legend_below(target: Target, handles: list[Any], labels: list[str], **kwargs: Any) -> None:
    """A figure legend in the bottom margin, under every axes."""
    kwargs |= {"loc": "lower center", "bbox_to_anchor": (0.5, 0.01)}
    target.legend(handles, labels, bbox_transform=target.transSubfigure, **kwargs)


def _time_grid(
    target: Target,
    rows: int,
    windows: Sequence[Window],
    *,
    right: float = LABELS_IN,
    legend: bool = False,
) -> np.ndarray:
    """A rows x len(windows) grid of axes; columns share x, zoom windows are narrow."""
    ratios = [3.0 if w.envelope else 1.0 for w in windows] if len(windows) > 1 else [1.0]
    titled = any(w.title for w in windows)
    axes = _grid(
        target,
        rows,
        len(windows),
        top=TITLE_IN + (LINE_IN + 0.06) * titled,
        bottom=XAXIS_IN + LEGEND_IN * legend,
        right=right,
        wspace=0.25 if titled else 0.12,
        sharex="col",
        gridspec_kw={"width_ratios": ratios},
    )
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
        own = [r is not None and typical > 0 and r[1] - r[0] > OWN_SCALE * typical for r in ranges]
    shared = [r for r, o in zip(ranges, own, strict=True) if r is not None and not o]
    common = (min(r[0] for r in shared), max(r[1] for r in shared)) if shared else (-1.0, 1.0)

    def padded(r: tuple[float, float]) -> tuple[float, float]:
        pad = 0.08 * max(r[1] - r[0], 1e-9 * max(1.0, abs(r[0])))
        return r[0] - pad, r[1] + pad

    return [
        (padded(r if o and r is not None else common), o) for r, o in zip(ranges, own, strict=True)
    ]


def _row_label(ax: Axes, color: Any, text: str, **style: Any) -> None:  # style: e.g. ls
    """The row's legend, at the right of its last axes: a line sample and the text."""
    handle = Line2D([], [], color=color, lw=1.5, **style)
    ax.legend(
        [handle],
        [text],
        loc="center left",
        bbox_to_anchor=(1.02, 0.5),
        handlelength=1.2,
        borderaxespad=0.0,
    )


def _longest(episodes: Sequence[EpisodeResult]) -> EpisodeResult:
    """The episode with the most samples: its reference covers the whole run."""
    return max(episodes, key=lambda ep: ep.t.size)


NAME_CHARACTERS = 20
"""A longer controller name (``my_ctrl:ComputedTorque``) is broken after its ``:`` to fit the
1.38 in of the row labels at 7 pt."""


def _name(ep: EpisodeResult) -> str:
    name = ep.controller
    if len(name) > NAME_CHARACTERS and ":" in name:
        name = name.replace(":", ":\n", 1)
    name += " (privileged)" if privileged(ep) else ""
    if ep.metrics.diverged and ep.metrics.diverged_at is not None:
        return f"{name}\ndiverged at {ep.metrics.diverged_at:.2f} s"
    return name


def window_rms(ep: EpisodeResult, y: np.ndarray, window: Window) -> float:
    """RMS of the per-sample series ``y`` over the samples with start <= t < stop (NaN if none)."""
    a, b = np.searchsorted(ep.t, [window.start, window.stop], side="left")
    return float(np.sqrt(np.mean(np.square(y[a:b])))) if b > a else math.nan


def row_text(ep: EpisodeResult, value: float, unit: str, own: bool) -> str:
    """A row's label: the controller, its RMS ``value`` [``unit``], and an own y-range if so."""
    return _name(ep) + _rms_text(value, unit, ep) + ("\n(own y-range)" if own else "")


def _rms_text(value: float, unit: str, ep: EpisodeResult) -> str:
    """The RMS value for a row label; nothing if undefined or diverged (as in the tables)."""
    if ep.metrics.diverged or not math.isfinite(value):
        return ""
    return f"\nRMS {value:.3f} {unit}" if abs(value) < 1000 else f"\nRMS {value:.3g} {unit}"
