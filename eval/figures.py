"""Figures from harness results: the paper's Figs. 3-8 and an RMS-error chart (PNG).

Every figure overlays the run's controllers on one scenario (first seed), like the paper's
case 1 / case 2 comparison. Nothing here simulates; it only plots :class:`EpisodeResult`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dzarm.eval.files import atomic_path
from dzarm.eval.harness import EpisodeResult, Evaluation
from dzarm.eval.palette import mpl_color


def save_figure(fig: Figure, path: Path, dpi: int) -> None:
    """Save ``fig`` atomically in the format of ``path``'s suffix, then close it."""
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)


def _color(name: str, i: int) -> tuple[float, float, float]:
    return mpl_color(name, i)


def _label(ep: EpisodeResult) -> str:
    if ep.metrics.diverged:
        return f"{ep.controller} (diverged at {ep.metrics.diverged_at:.2f} s)"
    return ep.controller


def plot_reference(ax: Axes, ep: EpisodeResult) -> None:
    """Fig. 3: the reference trajectories theta_d1, theta_d2."""
    ax.plot(ep.t, ep.theta_d[:, 0], label=r"$\theta_{d1}$", color="k")
    ax.plot(ep.t, ep.theta_d[:, 1], label=r"$\theta_{d2}$", color="k", ls="--")
    ax.set(xlabel="time [s]", ylabel="angle [rad]", title="Fig. 3: reference trajectories")
    ax.legend(loc="upper right")


def plot_error(ax: Axes, episodes: Sequence[EpisodeResult], joint: int) -> None:
    """Figs. 4-5: the error angle of link ``joint`` (0 or 1) for each controller [mrad]."""
    for i, ep in enumerate(episodes):
        ax.plot(
            ep.t, 1e3 * ep.error[:, joint], lw=0.8, label=_label(ep), color=_color(ep.controller, i)
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set(xlabel="time [s]", ylabel=f"$e_{joint + 1}$ [mrad]",
           title=f"Fig. {4 + joint}: error angle, link {joint + 1}")  # fmt: skip
    _robust_ylim(ax, [1e3 * ep.error[:, joint] for ep in episodes])
    ax.legend(loc="upper right", fontsize=8)


def plot_tip(ax: Axes, episodes: Sequence[EpisodeResult]) -> None:
    """Fig. 6: tip position; y exaggerated in mm, the reference runs along y = 0."""
    ref = episodes[0].reference_tip
    ax.plot(ref[:, 0], 1e3 * ref[:, 1], color="k", lw=2, label="reference")
    for i, ep in enumerate(episodes):
        ax.plot(
            ep.tip[:, 0],
            1e3 * ep.tip[:, 1],
            lw=0.7,
            label=_label(ep),
            color=_color(ep.controller, i),
        )
    ax.set(xlabel="tip x [m]", ylabel="tip y [mm]", title="Fig. 6: tip position")
    _robust_ylim(ax, [1e3 * ep.tip[:, 1] for ep in episodes])
    ax.legend(loc="upper right", fontsize=8)


def plot_torque(ax: Axes, episodes: Sequence[EpisodeResult], joint: int) -> None:
    """Figs. 7-8: commanded input torque of link ``joint``, with the true dead-zone shaded."""
    dz = episodes[0].truth.deadzone
    ax.axhspan(dz.b_l[joint], dz.b_r[joint], color="0.85", label="dead-zone (true)")
    for i, ep in enumerate(episodes):
        ax.plot(ep.t, ep.torque[:, joint], lw=0.8, label=_label(ep), color=_color(ep.controller, i))
    ax.set(xlabel="time [s]", ylabel=rf"$\tau_{joint + 1}$ [N m]",
           title=f"Fig. {7 + joint}: input torque, link {joint + 1}")  # fmt: skip
    _robust_ylim(ax, [ep.torque[:, joint] for ep in episodes])
    ax.legend(loc="upper right", fontsize=8)


def _robust_ylim(ax: Axes, series: Sequence[np.ndarray]) -> None:
    """Clip the y-range to the 0.1-99.9 percentiles so one diverging trace does not flatten all."""
    finite = [s[np.isfinite(s)] for s in series if np.isfinite(s).any()]
    if not finite:
        return
    values = np.concatenate(finite)
    lo, hi = np.percentile(values, [0.1, 99.9])
    pad = 0.15 * max(hi - lo, 1e-9)
    ax.set_ylim(lo - pad, hi + pad)


def paper_figures(evaluation: Evaluation, scenario: str, out: Path) -> list[Path]:
    """Write Figs. 3-8 and a combined overview for ``scenario`` into ``out``; return the paths."""
    out.mkdir(parents=True, exist_ok=True)
    episodes = [evaluation.select(c, scenario)[0] for c in evaluation.controllers
                if evaluation.select(c, scenario)]  # fmt: skip
    if not episodes:
        return []
    plots = [
        ("fig3_reference", lambda ax: plot_reference(ax, episodes[0])),
        ("fig4_error_link1", lambda ax: plot_error(ax, episodes, 0)),
        ("fig5_error_link2", lambda ax: plot_error(ax, episodes, 1)),
        ("fig6_tip", lambda ax: plot_tip(ax, episodes)),
        ("fig7_torque_link1", lambda ax: plot_torque(ax, episodes, 0)),
        ("fig8_torque_link2", lambda ax: plot_torque(ax, episodes, 1)),
    ]
    paths = []
    for name, draw in plots:
        fig, ax = plt.subplots(figsize=(7, 3.6), layout="constrained")
        draw(ax)
        fig.suptitle(f"scenario {scenario}, seed {episodes[0].seed}", fontsize=9)
        paths.append(out / f"{name}.png")
        save_figure(fig, paths[-1], dpi=110)
    fig, axes = plt.subplots(3, 2, figsize=(13, 10.5), layout="constrained")
    for (_, draw), ax in zip(plots, axes.flat, strict=True):
        draw(ax)
    fig.suptitle(f"Paper Figs. 3-8 reproduced: scenario {scenario}, seed {episodes[0].seed}")
    paths.append(out / "overview.png")
    save_figure(fig, paths[-1], dpi=90)
    return paths


def rms_chart(evaluation: Evaluation, path: Path) -> Path:
    """Grouped bars of steady-state RMS error [mrad], controllers x scenarios, one panel per link.

    Bars are means over the seeds that did not diverge, with std whiskers; "k div" marks a
    cell where k seeds diverged (no bar when all did).
    """
    summary = {(r["controller"], r["scenario"]): r for r in evaluation.summary()}
    controllers, scenarios = evaluation.controllers, evaluation.scenarios
    width = 0.8 / len(controllers)
    x = np.arange(len(scenarios))
    fig, axes = plt.subplots(
        1, 2, figsize=(max(7, 1.6 * len(scenarios) + 4), 4), layout="constrained"
    )
    for joint, ax in enumerate(axes):
        for i, c in enumerate(controllers):
            means, stds, diverged = [], [], []
            for s in scenarios:
                row = summary.get((c, s))
                m = np.nan if row is None else row["rms_error_mean"][joint]
                means.append(1e3 * m)
                stds.append(
                    0.0 if row is None else 1e3 * np.nan_to_num(row["rms_error_std"][joint])
                )
                diverged.append(0 if row is None else int(row["n_diverged"]))
            pos = x - 0.4 + width * (i + 0.5)
            ax.bar(pos, np.nan_to_num(means), width, yerr=stds, label=c, color=_color(c, i))
            for p, d in zip(pos, diverged, strict=True):
                if d:  # x in data units, y in axes fraction: just above the x axis
                    ax.text(p, 0.02, f"{d} div", ha="center", va="bottom", fontsize=7,
                            rotation=90, transform=ax.get_xaxis_transform())  # fmt: skip
        ax.set_yscale("log")
        ax.set_xticks(x, scenarios, rotation=30, ha="right")
        ax.set(ylabel=f"steady-state RMS $e_{joint + 1}$ [mrad]", title=f"link {joint + 1}")
    axes[0].legend(fontsize=8)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
