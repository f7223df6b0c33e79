"""Extension points: a user's Controller, ``MODULE:FACTORY`` specs, the table's score, figures."""

from __future__ import annotations

import dataclasses
import json
import math
import textwrap
import uuid
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

import dzarm.eval.figures as figures
from dzarm.controllers import Controller, check_spec, make_controller
from dzarm.controllers.registry import is_import_path
from dzarm.envs import get_scenario
from dzarm.envs.observation import split
from dzarm.eval.harness import Evaluation, evaluate
from dzarm.eval.palette import PRIVILEGED_LINESTYLE, mpl_color
from dzarm.eval.report import format_table
from dzarm.eval.score import score_rows, table_scores
from dzarm.train.cli import main

SHORT = dataclasses.replace(get_scenario("paper"), episode_seconds=2.5)
"""The paper scenario cut to 2.5 s: half a second of steady state (t >= 2 s)."""


class PD(Controller):
    """A user's controller as the docs describe it: ``reset`` and ``compute_torque``."""

    def __init__(self, control_period: float = 5e-4, kp: float = 2500.0, kd: float = 100.0):
        super().__init__(control_period)
        self.kp, self.kd = kp, kd
        self.calls = 0

    def reset(self, num_arms: int = 1) -> None:
        self.num_arms = num_arms

    def compute_torque(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        o = split(obs)
        return -self.kp * o.error - self.kd * o.rate_error


# --- 1. the method a user implements ----------------------------------------------------------


def test_a_user_controller_implements_reset_and_compute_torque() -> None:
    pd = PD()
    assert pd.name == "PD"  # no name set: the class's name
    obs = np.zeros(10)
    obs[0], obs[2] = 0.01, 0.1  # theta1, dtheta1
    tau = pd.act(obs)  # one (10,) observation: a batch of one, reset on first use
    assert tau.shape == (2,) and pd.num_arms == 1
    np.testing.assert_allclose(tau, [-2500.0 * 0.01 - 100.0 * 0.1, 0.0])
    pd.reset(3)
    assert pd.act(np.tile(obs, (3, 1))).shape == (3, 2)
    action, state = pd.predict(np.tile(obs, (3, 1)), None, np.zeros(3, bool))
    assert action.shape == (3, 2) and state is None
    calls = pd.calls
    bad = np.tile(obs, (3, 1))
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="arm 1 theta_d1=nan"):
        pd.act(bad)
    with pytest.raises(ValueError, match=r"shape \(10,\) or \(N, 10\)"):
        pd.act(np.zeros((3, 9)))
    with pytest.raises(ValueError, match="real numbers"):
        pd.act(np.array(["a"] * 10))
    with pytest.raises(ValueError, match="reset for 3 arm"):
        pd.act(np.zeros((2, 10)))
    assert pd.calls == calls  # refused before the user's code ran


def test_overriding_act_fails_at_class_creation_naming_compute_torque() -> None:
    for method in ("act", "_act"):
        with pytest.raises(TypeError, match=r"defines act\(\)|defines _act\(\)") as info:
            type("P", (Controller,), {method: lambda self, obs: obs, "reset": lambda self, n: n})
        assert "implement compute_torque(obs) instead" in str(info.value)
        assert "\n" not in str(info.value)


def test_a_controller_without_compute_torque_cannot_be_built() -> None:
    class NoTorque(Controller):
        def reset(self, num_arms: int = 1) -> None:
            self.num_arms = num_arms

    with pytest.raises(TypeError, match="compute_torque"):
        NoTorque()  # type: ignore[abstract]


# --- 2. MODULE:FACTORY -----------------------------------------------------------------------

MODULE = """
import numpy as np
from dzarm.controllers import Controller

class PD(Controller):
    name = "pd"

    def __init__(self, control_period=5e-4, kp=2500.0):
        super().__init__(control_period)
        self.kp = kp

    def reset(self, num_arms=1):
        self.num_arms = num_arms

    def compute_torque(self, obs):
        return -self.kp * (obs[:, 0:2] - obs[:, 4:6]) - 100.0 * (obs[:, 2:4] - obs[:, 6:8])

def soft(control_period):
    return PD(control_period=control_period, kp=400.0)

def no_period():
    return PD()

def not_a_controller(control_period):
    return 42

def fixed_period(control_period):
    return PD(control_period=1e-3)

def broken(control_period):
    raise RuntimeError("no gains file")

GAINS = 3
"""


@pytest.fixture
def user_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A module written to a fresh folder, the current folder (as for ``dzarm eval``)."""
    name = f"user_ctrl_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(textwrap.dedent(MODULE))
    monkeypatch.chdir(tmp_path)
    return name


def test_an_import_path_builds_the_users_controller(user_module: str) -> None:
    assert is_import_path(f"{user_module}:PD") and not is_import_path("hinf-proj")
    assert not is_import_path("residual:model.safetensors")  # a registered name wins
    check_spec(f"{user_module}:PD")
    pd = make_controller(f"{user_module}:PD", 1e-3)
    assert type(pd).__name__ == "PD" and pd.control_period == 1e-3
    assert pd.name == f"{user_module}:PD"  # named by the spec, as residual:PATH is
    soft = make_controller(f"{user_module}:soft")
    assert soft.kp == 400.0  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("attribute", "message"),
    [
        ("Missing", "has no attribute 'Missing'"),
        ("GAINS", "is a int, not a Controller class or callable"),
        ("no_period", r"called as no_period\(control_period=h\)"),
        ("not_a_controller", "returned a int, not a dzarm.controllers.Controller"),
        ("fixed_period", "control_period=0.001 s but the run steps at 0.0005 s"),
        ("broken", "raised RuntimeError: no gains file"),
    ],
)
def test_a_bad_factory_is_a_one_line_error(user_module: str, attribute: str, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        make_controller(f"{user_module}:{attribute}")
    assert "\n" not in str(info.value) and f"{user_module}:{attribute}" in str(info.value)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_such_module_here:PD", "no module named 'no_such_module_here'"),
        ("no_such_pkg.sub:PD", "no module named 'no_such_pkg'"),
        ("my_ctrl:runs/x.safetensors", "dotted Python names"),
        ("nope", "or a controller of your own as MODULE:FACTORY"),
        ("hinf:3", "takes no argument"),
    ],
)
def test_a_bad_spec_is_a_one_line_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, spec: str, message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message) as info:
        check_spec(spec)
    assert "\n" not in str(info.value)


def test_a_module_that_fails_to_import_says_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "needs_missing.py").write_text("import not_installed_anywhere\n")
    (tmp_path / "bad_syntax.py").write_text("def (:\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="importing 'needs_missing' failed: ModuleNotFound"):
        check_spec("needs_missing:PD")
    with pytest.raises(ValueError, match="importing 'bad_syntax' failed: SyntaxError"):
        check_spec("bad_syntax:PD")


def test_dzarm_eval_runs_a_module_factory_beside_the_anchors(
    user_module: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = f"{user_module}:PD"
    out = tmp_path / "run"
    argv = ["eval", "--controllers", f"{spec},case1,oracle", "--scenarios", "paper"]
    assert main([*argv, "--seeds", "0", "--out", str(out), "--no-plots", "--no-rerun"]) == 0
    printed = capsys.readouterr().out
    row = next(line for line in printed.splitlines() if line.startswith(f"paper     {spec}"))
    doc = json.loads((out / "results.json").read_text())
    assert doc["config"]["controllers"] == [spec, "case1", "oracle"]
    (mine,) = [r for r in doc["summary"] if r["controller"] == spec]
    assert f"{mine['score']:.1f}" in row.split()  # the score column, from the harness's numbers
    assert mine["score"] < 100.0


def test_dzarm_eval_refuses_a_bad_factory_in_one_line(
    user_module: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--controllers", f"{user_module}:Missing", "--no-plots", "--no-rerun"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "has no attribute 'Missing'" in err


def test_evaluate_takes_a_module_factory_by_name(user_module: str) -> None:
    ev = evaluate([f"{user_module}:PD", "case1", "oracle"], [SHORT], [0])
    assert ev.controllers == [f"{user_module}:PD", "case1", "oracle"]
    assert table_scores(ev) is not None


# --- 3. the table's score ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def with_anchors() -> Evaluation:
    return evaluate([PD(), "hinf-proj", "case1", "oracle"], [SHORT], [0])


def _cells(table: str, controller: str) -> list[str]:
    line = next(li for li in table.splitlines() if li.startswith("|") and f" {controller} " in li)
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_table_scores_a_user_controller_when_the_anchors_ran(with_anchors: Evaluation) -> None:
    md = format_table(with_anchors, markdown=True)
    header = _cells(md, "controller")
    score = header.index("score")
    expected = {r.controller: r.score for r in score_rows(with_anchors)}
    assert _cells(md, "PD")[score] == f"{expected['PD']:.1f}"
    assert _cells(md, "case1")[score] == "0.0"
    assert _cells(md, "oracle (privileged)")[score] == "100.0"
    assert "0 = case1 (uncompensated), 100 = oracle" in md
    assert "score" not in format_table(with_anchors, score=False)


def test_a_scenario_without_the_anchors_shows_a_dash(with_anchors: Evaluation) -> None:
    other = dataclasses.replace(get_scenario("payload"), episode_seconds=2.5)
    alone = evaluate([PD()], [other], [0])
    both = Evaluation([*with_anchors.episodes, *alone.episodes], {})
    md = format_table(both, markdown=True)
    score = _cells(md, "controller").index("score")
    rows = [li for li in md.splitlines() if li.startswith("| payload |")]
    assert len(rows) == 1 and rows[0].strip("|").split("|")[score].strip() == "—"
    assert _cells(md, "case1")[score] == "0.0"  # the scenario with anchors is still scored
    assert "did not both run on that scenario" in md
    with pytest.raises(ValueError, match="did not run on 'payload'"):
        score_rows(both)  # the strict form, for results.json
    assert table_scores(alone) is None
    assert "score" not in format_table(alone)  # no anchors at all: no score columns


# --- 4. figures ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def drawn_with_oracle() -> dict[str, plt.Figure]:
    scenario = dataclasses.replace(get_scenario("paper"), episode_seconds=4.0)
    long = PD()
    long.name = "my_module:ComputedTorque"  # as a MODULE:FACTORY spec names it
    ev = evaluate([long, "hinf-proj", "case1", "oracle"], [scenario], [0])
    episodes = [ev.select(c)[0] for c in ev.controllers]
    plots, estimates = figures._plots(episodes, figures.time_windows(episodes))
    out = {"episodes": episodes}
    with figures.style():
        for plot in [*plots, *([estimates] if estimates else [])]:
            fig = plt.figure(figsize=(figures.WIDTH, plot.height), dpi=50)
            plot.draw(fig)
            fig.canvas.draw()
            out[plot.name] = fig
    yield out  # type: ignore[misc]
    for name, fig in out.items():
        if name != "episodes":
            plt.close(fig)


def _row_labels(fig: plt.Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]


def test_the_period_legend_gives_the_rms_over_the_plotted_period(drawn_with_oracle) -> None:
    episodes = drawn_with_oracle["episodes"]
    end = float(episodes[0].t[-1] + episodes[0].control_period)
    start = end - 2 * math.pi / episodes[0].scenario.reference.frequency  # eq. 49's period
    labels = _row_labels(drawn_with_oracle["fig_period_link2"])
    assert len(labels) == 4
    differs = 0
    for ep, label in zip(episodes, labels, strict=True):
        inside = (ep.t >= start) & (ep.t < end)
        rms = 1e3 * float(np.sqrt(np.mean(ep.error[inside, 1] ** 2)))
        assert f"RMS {rms:.3f} mrad" in label, (label, rms)
        differs += f"{1e3 * ep.metrics.rms_error[1]:.3f}" != f"{rms:.3f}"
    assert differs  # not the t >= 2 s value of the tables
    (period,) = [p for p in figures._plots(episodes, [])[0] if p.name == "fig_period_link2"]
    assert period.title.endswith("(RMS over that period)")  # the caption says which RMS


def test_oracle_is_in_every_figure_as_a_dashed_grey_reference(drawn_with_oracle) -> None:
    grey = mpl_color("oracle")
    assert len(set(grey)) == 1  # a grey
    for name in ("fig4_error_link1", "fig5_error_link2", "fig7_torque_link1", "fig_period_link2"):
        fig = drawn_with_oracle[name]
        labels = _row_labels(fig)
        assert [label.split("\n")[0] for label in labels] == [
            "my_module:",  # a long spec is broken after its ':'
            "hinf-proj",
            "case1",
            "oracle (privileged)",
        ], name
        renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
        for ax in fig.axes:
            box = ax.get_legend().get_window_extent(renderer)
            assert box.x1 <= fig.bbox.x1 and box.y0 >= fig.bbox.y0, (name, "label off the canvas")
        line = fig.axes[-1].lines[-1]
        assert line.get_linestyle() == PRIVILEGED_LINESTYLE and line.get_color() == grey, name
        assert fig.axes[0].lines[-1].get_linestyle() == "-", name
    tip = drawn_with_oracle["fig6_tip"].axes
    assert tip[-1].get_title().startswith("oracle (privileged)")
    assert tip[-1].lines[-1].get_linestyle() == PRIVILEGED_LINESTYLE
    episodes = drawn_with_oracle["episodes"]
    with figures.style():
        bars = figures.rms_figure(Evaluation(list(episodes), {}))
    labels = [t.get_text() for t in bars.legends[0].texts]
    assert labels == ["my_module:ComputedTorque", "hinf-proj", "case1", "oracle (privileged)"]
    hatched = [p.get_hatch() for p in bars.axes[0].patches]
    assert hatched == [None, None, None, "///"]
    plt.close(bars)


def test_dzarm_eval_draws_the_anchors_it_adds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    drawn: list[list[str]] = []
    monkeypatch.setattr(
        figures, "paper_figures", lambda ev, *a, **k: drawn.append(ev.controllers) or []
    )
    monkeypatch.setattr(figures, "rms_chart", lambda ev, *a, **k: drawn.append(ev.controllers))
    out = tmp_path / "run"
    assert main(["eval", "--controllers", "hinf-proj", "--out", str(out), "--no-rerun"]) == 0
    assert drawn == [["hinf-proj", "case1", "oracle"]] * 2  # as the table lists them


def test_two_controllers_of_one_name_are_refused() -> None:
    with pytest.raises(ValueError, match="two controllers are named 'PD'"):
        evaluate([PD(), PD(kp=400.0)], [SHORT], [0])
    other = PD(kp=400.0)
    other.name = "soft PD"
    assert evaluate([PD(), other], [SHORT], [0]).controllers == ["PD", "soft PD"]
