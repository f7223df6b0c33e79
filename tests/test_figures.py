"""The figures (dzarm.eval.figures): formats, resolution, layout rules and the estimates figure."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

import dzarm.eval.figures as figures
import dzarm.eval.harness as harness
from dzarm.controllers import DEFAULT_BOUNDS
from dzarm.eval.harness import EpisodeResult, Evaluation, run_batch
from dzarm.train.cli import main

SECONDS = 0.6
"""Episode length of the test runs [s]: short, so the figures are fast to draw."""

NAMES = (
    "fig3_reference",
    "fig4_error_link1",
    "fig5_error_link2",
    "fig6_tip",
    "fig7_torque_link1",
    "fig8_torque_link2",
    "fig_period_link2",
    "fig_estimates",
    "overview",
)
SIGNATURES = {"png": (b"\x89PNG\r\n\x1a\n",), "pdf": (b"%PDF",), "svg": (b"<?xml", b"<svg")}

ZOOM = {"zoom_after": 0.3, "zoom_seconds": 0.1}
"""Settings that make the short test episodes 'long' (zoom windows beside an envelope)."""


@pytest.fixture(scope="module")
def short() -> Evaluation:
    episodes = run_batch(["hinf", "hinf-proj", "case1"], "paper", [0], seconds=SECONDS)
    return Evaluation(episodes=episodes, config={})


@pytest.fixture(scope="module")
def single(short: Evaluation) -> Evaluation:
    """One controller: the cheapest run that still has every figure."""
    return Evaluation(episodes=short.select("hinf-proj"), config={})


@pytest.fixture(scope="module")
def drawn(short: Evaluation) -> Iterator[dict[str, dict[str, Figure]]]:
    """The figures of ``short``, laid out as plain and as long runs (zoom windows)."""
    out = {"short": _figures(short.episodes), "long": _figures(short.episodes, **ZOOM)}
    yield out
    for figs in out.values():
        for fig in figs.values():
            plt.close(fig)


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _figures(episodes: list[EpisodeResult], **zoom: float) -> dict[str, Figure]:
    """Every standalone figure of paper_figures, drawn (laid out) at a low resolution."""
    windows = figures.time_windows(episodes, **zoom)
    plots, estimates = figures._plots(episodes, windows)
    assert estimates is not None
    out = {}
    with figures.style():
        for plot in [*plots, estimates]:
            fig = plt.figure(figsize=(figures.WIDTH, plot.height), dpi=50)  # as paper_figures
            plot.draw(fig)
            fig.canvas.draw()
            out[plot.name] = fig
    return out


# --- files: formats and resolution --------------------------------------------------------


def test_every_requested_format_is_written_with_its_signature(
    single: Evaluation, tmp_path: Path
) -> None:
    paths = figures.paper_figures(single, "paper", tmp_path, formats=["png", "pdf", "svg"], dpi=50)
    assert sorted(p.name for p in paths) == sorted(
        f"{name}.{fmt}" for name in NAMES for fmt in ("png", "pdf", "svg")
    )
    for path in paths:
        head = path.read_bytes()[:64]
        assert head.startswith(SIGNATURES[path.suffix[1:]]), (path.name, head)
        if path.suffix == ".svg":
            assert b"<svg" in path.read_bytes()[:2000]
    (chart,) = figures.rms_chart(single, tmp_path / "rms_errors.png", formats=["svg"], dpi=50)
    assert chart.name == "rms_errors.svg" and b"<svg" in chart.read_bytes()[:2000]


def test_dpi_sets_the_png_size(single: Evaluation, tmp_path: Path) -> None:
    sizes = {}
    for dpi in (figures.DEFAULT_DPI, 100):
        (path,) = figures.rms_chart(single, tmp_path / f"rms{dpi}.png", dpi=dpi)
        sizes[dpi] = _png_size(path)
    width, height = sizes[100]
    assert width == round(figures.WIDTH * 100)
    assert sizes[figures.DEFAULT_DPI] == (2 * width, 2 * height)
    assert figures.DEFAULT_DPI >= 200  # printable by default


def test_eval_writes_the_requested_formats_at_the_requested_dpi(
    single: Evaluation, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The CLI flags reach the files (the simulation is replaced by the short evaluation)."""
    monkeypatch.setattr(harness, "evaluate", lambda *args, **kwargs: single)
    out = tmp_path / "res"
    # --no-score: the stub evaluation has no anchors to score against
    argv = [
        "eval",
        "--controllers",
        "hinf-proj",
        "--out",
        str(out),
        "--no-rerun",
        "--no-score",
        "--figure-format",
        "pdf,png",
        "--dpi",
        "60",
    ]
    assert main(argv) == 0
    assert _png_size(out / "fig4_error_link1.png")[0] == round(figures.WIDTH * 60)
    assert _png_size(out / "rms_errors.png")[0] == round(figures.WIDTH * 60)
    assert (out / "fig_estimates.pdf").read_bytes().startswith(b"%PDF")
    assert (out / "rms_errors.pdf").read_bytes().startswith(b"%PDF")
    assert not list(out.glob("*.svg"))


@pytest.mark.parametrize(
    ("flags", "expect"),
    [
        (["--figure-format", "png,jpg"], "unknown figure format 'jpg'; valid: png, pdf, svg"),
        (["--figure-format", "png,"], "empty figure format"),
        (["--dpi", "0"], "expected an integer in [50, 1200] dots per inch, got '0'"),
        (["--dpi", "72.5"], "dots per inch, got '72.5'"),
        (["--dpi", "5000"], "dots per inch, got '5000'"),
    ],
)
def test_bad_format_or_dpi_exits_2_with_one_line(
    flags: list[str], expect: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--out", str(tmp_path / "res"), *flags])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("dzarm eval: error: ")
    assert expect in err
    assert not (tmp_path / "res").exists()


def test_the_library_refuses_bad_formats_and_dpi(single: Evaluation, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown figure format 'eps'"):
        figures.paper_figures(single, "paper", tmp_path, formats=["eps"])
    for dpi in (10, 1201, 150.0, True):
        with pytest.raises(ValueError, match="dpi must be an integer"):
            figures.paper_figures(single, "paper", tmp_path, dpi=dpi)  # type: ignore[arg-type]
    assert not list(tmp_path.iterdir())


# --- layout rules --------------------------------------------------------------------------


def _inside(a, b) -> bool:  # type: ignore[no-untyped-def]
    """Whether box ``a`` lies within box ``b`` (1 px of slack)."""
    return a.x0 >= b.x0 - 1 and a.y0 >= b.y0 - 1 and a.x1 <= b.x1 + 1 and a.y1 <= b.y1 + 1


def _overlap(a, b) -> float:  # type: ignore[no-untyped-def]
    """Area of the intersection of two display-space boxes [px^2]."""
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return max(w, 0.0) * max(h, 0.0)


@pytest.mark.parametrize("layout", ["short", "long"])
def test_legends_lie_outside_every_axes_and_labels_on_the_canvas(
    short: Evaluation, drawn: dict[str, dict[str, Figure]], layout: str
) -> None:
    figs = dict(drawn[layout])
    with figures.style():
        figs["rms_errors"] = figures.rms_figure(short)
    figs["rms_errors"].canvas.draw()
    for name, fig in figs.items():
        renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
        legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
        assert legends, name
        for legend in legends:
            box = legend.get_window_extent(renderer)
            for ax in fig.axes:
                assert _overlap(box, ax.get_window_extent(renderer)) < 1.0, (name, legend)
            assert _inside(box, fig.bbox), (name, "legend off the canvas")
        for ax in fig.axes:  # the margins are set by hand: nothing may fall off the canvas
            for label in (ax.xaxis.label, ax.yaxis.label, ax.title):
                if label.get_text():
                    assert _inside(label.get_window_extent(renderer), fig.bbox), (name, label)
    plt.close(figs["rms_errors"])


def test_every_axis_label_has_a_unit(drawn: dict[str, dict[str, Figure]]) -> None:
    for name, fig in [*drawn["short"].items(), *drawn["long"].items()]:
        for ax in fig.axes:
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert not label or label.rstrip().endswith("]"), (name, label)
        assert any(ax.get_ylabel() for ax in fig.axes), name


def test_each_controller_gets_its_own_row(
    short: Evaluation, drawn: dict[str, dict[str, Figure]]
) -> None:
    for name in (
        "fig4_error_link1",
        "fig5_error_link2",
        "fig7_torque_link1",
        "fig8_torque_link2",
        "fig_period_link2",
    ):
        axes = drawn["short"][name].axes
        assert len(axes) == len(short.episodes), name
        colours = [tuple(ax.lines[-1].get_color()) for ax in axes]
        assert len(set(colours)) == len(axes), name  # one trace per panel
    tip = drawn["short"]["fig6_tip"].axes
    assert [ax.get_title().split("\n")[0] for ax in tip] == ["hinf", "hinf-proj", "case1"]


def test_the_period_figure_shows_the_last_reference_period(short: Evaluation) -> None:
    from dzarm.eval.figures import period_window

    episodes = short.select(scenario=short.scenarios[0])
    window = period_window(episodes)
    end = float(episodes[0].t[-1] + episodes[0].control_period)
    frequency = episodes[0].scenario.reference.frequency  # eq. 49
    assert window.stop == end
    assert window.start == pytest.approx(max(0.0, end - 2 * np.pi / frequency))


def test_a_long_episode_gets_zoom_panels_beside_an_envelope(
    short: Evaluation, drawn: dict[str, dict[str, Figure]]
) -> None:
    end = max(ep.t[-1] + ep.control_period for ep in short.episodes)
    windows = figures.time_windows(short.episodes, **ZOOM)
    assert [w.envelope for w in windows] == [False, True, False]
    assert windows[0].stop == pytest.approx(0.1) and windows[2].start == pytest.approx(end - 0.1)
    fig = drawn["long"]["fig7_torque_link1"]
    axes = np.array(fig.axes).reshape(len(short.episodes), 3)
    for ax, window in zip(axes[0], windows, strict=True):
        assert ax.get_xlim() == pytest.approx((window.start, window.stop))
    assert axes[0, 0].get_title() == "first 0.1 s" and axes[0, 2].get_title() == "last 0.1 s"
    assert "min/max" in axes[0, 1].get_title()
    assert all(ax.collections for ax in axes[:, 1])  # the envelope is a filled band
    assert all(not ax.collections and ax.lines for ax in axes[:, 0])  # the zooms are raw lines
    assert len(figures.time_windows(short.episodes)) == 1  # 0.6 s is short by default
    assert len(drawn["short"]["fig7_torque_link1"].axes) == len(short.episodes)


def test_envelope_is_the_min_and_max_of_each_time_bin() -> None:
    t = np.arange(1000) * 0.01
    y = np.sin(7 * t) + 0.1 * np.cos(53 * t)
    y[500] = np.nan
    centres, lo, hi = figures.envelope(t, y, 0.0, 10.0, bins=40)
    assert centres.shape == lo.shape == hi.shape == (40,)
    for c, a, b in zip(centres, lo, hi, strict=True):
        inside = y[(t >= c - 0.125) & (t < c + 0.125)]
        assert a == np.nanmin(inside) and b == np.nanmax(inside)
    centres, _, _ = figures.envelope(t[:300], y[:300], 0.0, 10.0, bins=40)
    assert centres.max() < 3.0  # bins without samples are left out


def test_a_row_far_larger_than_the_others_gets_its_own_range() -> None:
    small = [np.linspace(-1, 1, 100)]
    limits = figures.row_limits([small, [0.5 * small[0]], [100 * small[0]]])
    (a, own_a), (b, own_b), (c, own_c) = limits
    assert a == b and not own_a and not own_b
    assert own_c and c[1] > 90
    band = figures.row_limits([small], [(-3.0, 3.0)])[0][0]
    assert band[0] < -3 and band[1] > 3  # an extra range (the dead band) stays in view


# --- the estimates figure --------------------------------------------------------------------


def _bound_values(ax) -> list[float]:  # type: ignore[no-untyped-def]
    return sorted(line.get_ydata()[0] for line in ax.lines if line.get_gid() == "projection-bound")


def test_estimates_show_the_projection_bounds_of_hinf_proj(
    short: Evaluation, drawn: dict[str, dict[str, Figure]]
) -> None:
    fig = drawn["short"]["fig_estimates"]
    columns = [ep.controller for ep in short.episodes]
    rows = figures.estimate_rows(short.episodes)
    assert rows == list(figures.ESTIMATES[:5])  # no adaptive inverse here: beta_a and e_beta
    axes = np.array(fig.axes).reshape(len(rows), len(columns))
    lo, hi = DEFAULT_BOUNDS.beta_a_interval((1.0, 1.0))
    proj = columns.index("hinf-proj")
    for joint in (0, 1):
        assert _bound_values(axes[joint, proj]) == pytest.approx([lo[joint], hi[joint]])
        assert _bound_values(axes[joint, columns.index("hinf")]) == []  # hinf does not project
        assert axes[joint, columns.index("case1")].texts  # case 1 has no beta_a: said so
    for row in range(2, 5):  # e_beta rows: no bounds, and the true value beta - beta0 = 0 here
        assert all(_bound_values(ax) == [] for ax in axes[row])
        ideal = [line.get_ydata()[0] for line in axes[row, proj].lines if line.get_gid() == "ideal"]
        assert ideal == pytest.approx([0.0], abs=1e-12)
    beta_a = short.select("hinf-proj")[0].estimates["beta_a"]
    trace = axes[0, proj].lines[-1].get_ydata()
    np.testing.assert_array_equal(trace, beta_a[:, 0])
    assert beta_a.min() >= lo.min() - 1e-12 and beta_a.max() <= hi.max() + 1e-12


def test_estimates_show_the_adaptive_inverse_against_the_true_dead_zone() -> None:
    episodes = run_batch(["hinf-proj", "hinf+adzi"], "paper", [0], seconds=SECONDS)
    rows = figures.estimate_rows(episodes)
    assert rows == list(figures.ESTIMATES)  # hinf+adzi adds mu, b_r and b_l per joint
    fig = plt.figure(figsize=(8, 12))
    figures.draw_estimates(fig, episodes)
    axes = np.array(fig.axes).reshape(len(rows), 2)
    dz = episodes[1].truth.deadzone
    for row, (key, k) in enumerate(rows):
        if key not in figures.INVERSE_KEYS:
            continue
        assert axes[row, 0].texts[0].get_text() == "no adaptive\ninverse"  # hinf-proj
        truth = getattr(dz, figures.INVERSE_KEYS[key])[k]
        ideal = [line.get_ydata()[0] for line in axes[row, 1].lines if line.get_gid() == "ideal"]
        assert ideal == pytest.approx([truth])
        np.testing.assert_array_equal(
            axes[row, 1].lines[-1].get_ydata(), episodes[1].estimates[key][:, k]
        )
    plt.close(fig)


def test_projection_bounds_are_found_in_nested_descriptions(short: Evaluation) -> None:
    expect = DEFAULT_BOUNDS.beta_a_interval((1.0, 1.0))
    law = short.select("hinf-proj")[0].controller_info
    for info in (
        law,
        {"name": "hinf+dzi", "base": law},
        {"name": "residual", "dt": 5e-4, "residual": {"base": "hinf-proj"}},
    ):
        bounds = figures.projection_bounds(info)
        assert bounds is not None
        np.testing.assert_allclose(bounds, expect)
    assert figures.projection_bounds(short.select("hinf")[0].controller_info) is None
    assert figures.projection_bounds({"name": "policy"}) is None


def test_the_ideal_beta_a_uses_the_true_slopes(short: Evaluation) -> None:
    ep = short.select("hinf-proj")[0]
    np.testing.assert_allclose(figures.ideal_beta_a(ep), [0.0, 0.0])  # paper: mu = 1
    weak = dataclasses.replace(ep.truth.deadzone, mu_r=(0.8, 0.5), mu_l=(0.8, 0.6))
    weak_ep = dataclasses.replace(ep, truth=dataclasses.replace(ep.truth, deadzone=weak))
    ideal = figures.ideal_beta_a(weak_ep)
    assert ideal is not None
    assert ideal[0] == pytest.approx(1 / 0.8 - 1) and np.isnan(ideal[1])  # mu_l != mu_r: none
