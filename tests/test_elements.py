"""The actuator elements and the declared schema: closed forms, the derived layout, and an
element added in one file plus one registration line, seen by the single env and the batch."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import numpy as np
import pytest

from dzarm.envs import SCENARIOS, Range
from dzarm.envs.elements import DEAD_ZONE, SATURATION, chain, dead_zone_terms, saturation_terms
from dzarm.envs.parts import draw_parts, layouts, model_table, plant_parts
from dzarm.envs.schema import Layout

ROOT = Path(__file__).resolve().parents[1]


def test_the_chain_is_saturation_then_dead_zone() -> None:
    assert chain()[:2] == (SATURATION, DEAD_ZONE)
    assert [e.commanded for e in chain()[:2]] == [True, False]


@pytest.mark.parametrize("compiled", [False, True])
def test_saturation_clips_to_the_limit(compiled: bool) -> None:
    f = numba.njit(lambda t, lim: saturation_terms(t, lim)) if compiled else saturation_terms
    for tau, limit, expected in [
        (5.0, 20.0, 5.0),
        (25.0, 20.0, 20.0),
        (-25.0, 20.0, -20.0),
        (-3.0, 3.0, -3.0),
        (0.0, 1.0, 0.0),
    ]:
        assert f(tau, limit) == expected


@pytest.mark.parametrize("compiled", [False, True])
def test_dead_zone_is_eq_10(compiled: bool) -> None:
    f = numba.njit(lambda *a: dead_zone_terms(*a)) if compiled else dead_zone_terms
    b_r, b_l, mu_r, mu_l = 2.0, -0.5, 1.5, 0.7
    for tau in np.linspace(-5.0, 5.0, 41):
        if tau >= b_r:
            expected = mu_r * (tau - b_r)
        elif tau <= b_l:
            expected = mu_l * (tau - b_l)
        else:
            expected = 0.0
        assert f(float(tau), b_r, b_l, mu_r, mu_l) == pytest.approx(expected, abs=1e-15)


def test_the_plant_row_is_the_declared_parameters_end_to_end() -> None:
    """Offsets are contiguous in declaration order, do not overlap, and the widths are the
    declared sizes; each field covers its parameters exactly."""
    layout, _ = layouts()
    column = 0
    for part in plant_parts():
        for p in part.params:
            key = f"{part.name}.{p.name}"
            assert layout.offsets[key] == column and layout.sizes[key] == p.size
            column += p.size
    assert layout.width == column
    covered = np.zeros(layout.width, dtype=int)
    for name in layout.fields:
        covered[layout.field_columns(name)] += 1
    assert (covered == 1).all()  # every column in exactly one field
    assert layout.fields["deadzone"][1] == (4, 2) and layout.fields["torque_limit"][1] == (2,)
    # the elements come last: the columns the kernel reads by constant never move
    assert layout.offsets["saturation.torque_limit"] == Layout(plant_parts()[:4]).width


def test_the_draw_vector_is_in_the_order_the_draws_were_always_made() -> None:
    _, slots = layouts()
    names = [(s.part, s.draw.setting) for s in slots]
    assert names[:18] == [
        ("arm", "payload"),
        ("arm", "mass_scale"),
        *[("deadzone", "deadzone_scale")] * 4,
        *[("deadzone", "slope_scale")] * 2,
        ("disturbance", "disturbance_scale"),
        *[("disturbance", "phase")] * 4,
        ("noise", "noise_scale"),
        *[("initial", "theta_offset")] * 2,
        *[("initial", "dtheta_offset")] * 2,
    ]
    assert [p.name for p in draw_parts()][:1] == ["arm"]
    # one slope draw per joint feeds mu_r and mu_l of that joint
    lay = layouts()[0]
    mu = [s.columns for s in slots if s.draw.setting == "slope_scale"]
    r, left = lay.offsets["deadzone.mu_r"], lay.offsets["deadzone.mu_l"]
    assert mu == [[r, left], [r + 1, left + 1]]


def test_docs_model_table_is_the_generated_one() -> None:
    text = (ROOT / "docs/model.md").read_text()
    start, end = "<!-- parameter-table:start -->", "<!-- parameter-table:end -->"
    block = text.split(start, 1)[1].split(end, 1)[0]
    assert block.strip() == model_table().strip(), "paste model_table() into docs/model.md"


def test_a_scenario_refuses_unknown_elements_and_settings() -> None:
    from dataclasses import replace

    paper = SCENARIOS["paper"]
    with pytest.raises(ValueError, match="no actuator element 'gain'"):
        replace(paper, elements={"gain": {"gain": (1.0, 1.0)}})
    with pytest.raises(ValueError, match="has no setting 'width'"):
        replace(paper, elements={"deadzone": {"width": (1.0, 1.0)}})
    with pytest.raises(ValueError, match=r"Scenario\.b_r\[0\] must be > 0"):
        replace(paper, elements={"deadzone": {"b_r": (-1.0, 1.0)}})
    with pytest.raises(ValueError, match=r"Scenario\.slope_scale must be > 0"):
        replace(paper, elements={"deadzone": {"slope_scale": Range(0.0, 1.0)}})
    # a setting by name is the field it stands for
    wide = replace(paper, elements={"deadzone": {"deadzone_scale": Range.fixed(1.5)}})
    assert (
        wide.sample(np.random.default_rng(0)).truth
        == SCENARIOS["wide-deadzone"].sample(np.random.default_rng(0)).truth
    )


GAIN_MODULE = '''
"""A per-joint gain after the dead-zone: u = k D(tau)."""
from numba.extending import register_jitable

from dzarm.envs.elements import Element, register_element
from dzarm.envs.schema import Draw, Param, Part


@register_jitable
def gain_terms(tau, gain):
    """The torque times the joint's gain."""
    return gain * tau


GAIN = Element(
    Part("gain", (Param("gain", "-", "per-joint gain", low=0.0, strict=True, default=(1.0, 1.0)),),
         draws=(Draw("gain_scale", ("gain",), per="joint", low=0.0, strict=True),),
         field="gain", shape=(2,)),
    gain_terms,
)
register_element(GAIN)
'''

RUN = """
import json, sys
import numpy as np
if sys.argv[1] == "gain":
    import gain_element  # noqa: F401  (registers the element)
import gymnasium as gym
from dzarm.envs import Range, Scenario, register_scenario
from dzarm.envs.batch import ArmBatch, step_kernel
from dzarm.envs.dynamics import dead_zone

settings = {"gain": {"gain": (2.0, 0.5), "gain_scale": Range(0.9, 1.1)}}
sc = Scenario("gain-test", "a gain after the dead-zone",
              elements=settings if sys.argv[1] == "gain" else ())
env = gym.make("dzarm/DeadZoneArm-v1", scenario=sc)
_, info = env.reset(seed=3)
truth = info["truth"]
_, _, _, _, info = env.step(np.array([5.0, -3.0]))
single = (info["applied_torque"], dead_zone(info["commanded_torque"], truth.deadzone))
sim = ArmBatch(3, sc)
sim.restart(np.arange(3), [1, 2, 3])
sim.step(np.array([[5.0, -3.0], [30.0, 1.0], [-4.0, 0.8]]))
episodes = sim.episodes
batch = [(sim.applied[i], dead_zone(sim.commanded[i], e.truth.deadzone)) for i, e in
         enumerate(episodes)]
gains = [dict(dict(e.truth.elements).get("gain", ())).get("gain", (1.0, 1.0)) for e in episodes]
from dzarm.eval.harness import evaluate

register_scenario(sc)  # what `dzarm eval --scenarios gain-test` resolves
traced = evaluate(["hinf+adzi"], ["gain-test"], [0], traces=True).episodes[0]
compiled = evaluate(["hinf+adzi"], ["gain-test"], [0], traces=False).episodes[0]
harness_gain = dict(dict(traced.truth.elements).get("gain", ())).get("gain", (1.0, 1.0))
dead = dead_zone(traced.torque, traced.truth.deadzone)
harness_ok = bool(np.array_equal(traced.applied_torque, np.array(harness_gain) * dead))
print(json.dumps({
    "harness_ok": harness_ok,
    "harness_same": repr(traced.metrics) == repr(compiled.metrics),
    "single": [list(map(float, a)) for a in single],
    "single_gain": list(dict(dict(truth.elements).get("gain", ())).get("gain", (1.0, 1.0))),
    "batch": [[list(map(float, a)), list(map(float, b))] for a, b in batch],
    "gains": [list(g) for g in gains],
    "plant_gain": sim.plant.gain.tolist() if hasattr(sim.plant, "gain") else None,
    "hits": sum(step_kernel.stats.cache_hits.values()),
}))
"""


def _run(tmp_path: Path, mode: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    out = subprocess.run(
        [sys.executable, str(tmp_path / "run.py"), mode],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_an_element_in_one_file_acts_in_the_env_and_the_batch(tmp_path: Path) -> None:
    """``gain_element.py`` (one file, its last line registers it) scales the dead-zone's
    output in the single env, the batch and the harness (by scenario name, through its
    compiled loop too); a normal process and one with the element alternate on numba's disk
    cache, and each reads its own chain's step from it (with the harness's loop cached under
    one name for every chain, the second process gets the first one's numbers: checked)."""
    (tmp_path / "gain_element.py").write_text(textwrap.dedent(GAIN_MODULE))
    (tmp_path / "run.py").write_text(textwrap.dedent(RUN))
    runs = [(mode, _run(tmp_path, mode)) for mode in ("gain", "plain", "gain")]
    for k, (mode, r) in enumerate(runs):
        gains = r["gains"] if mode == "gain" else [[1.0, 1.0]] * 3
        if mode == "gain":
            assert all(
                0.9 * 2.0 <= g[0] <= 1.1 * 2.0 and 0.9 * 0.5 <= g[1] <= 1.1 * 0.5 for g in gains
            )
            assert np.allclose(r["plant_gain"], gains, rtol=0, atol=0)
            assert r["single_gain"] != [1.0, 1.0]
        else:
            assert r["plant_gain"] is None and r["single_gain"] == [1.0, 1.0]
        applied, dead = r["single"]
        assert np.array_equal(np.array(applied), np.array(r["single_gain"]) * np.array(dead))
        for (applied, dead), g in zip(r["batch"], gains, strict=True):
            assert np.array_equal(np.array(applied), np.array(g) * np.array(dead))
        assert r["harness_ok"] and r["harness_same"], (mode, r)
        if k == 2:  # the gain chain again, after the plain one: its step comes from the cache
            assert r["hits"] >= 1, (mode, r)
    assert not math.isclose(runs[0][1]["single"][0][0], runs[1][1]["single"][0][0])


FRONT_ENDS = """
import contextlib, io, json, sys
import numpy as np
import dzarm.eval, dzarm.train  # importing every layer leaves the chain open for the element
import gain_element  # noqa: F401  (the one file; its last line registers the element)
import gymnasium as gym
from dzarm.envs import Range, Scenario, register_scenario
from dzarm.envs.dynamics import dead_zone

sc = Scenario("gain-front-ends", "a gain after the dead-zone", episode_seconds=0.5,
              elements={"gain": {"gain": (2.0, 0.5), "gain_scale": Range(0.9, 1.1)}})
register_scenario(sc)


def gain(truth):
    return np.array(dict(dict(truth.elements)["gain"])["gain"])


def scaled(info, truth, row=None):
    commanded, applied = info["commanded_torque"], info["applied_torque"]
    if row is not None:
        commanded, applied = commanded[row], applied[row]
    return bool(np.array_equal(applied, gain(truth) * dead_zone(commanded, truth.deadzone)))


checks = {}
env = gym.make("dzarm/DeadZoneArm-v1", scenario=sc)
env.reset(seed=3)
checks["single env"] = scaled(env.step(np.array([5.0, -3.0]))[4], env.unwrapped.truth)
vec = gym.make_vec("dzarm/DeadZoneArm-v1", num_envs=2, vectorization_mode="vector_entry_point",
                   scenario=sc)
vec.reset(seed=5)
info = vec.step(np.array([[5.0, -3.0], [-6.0, 2.0]]))[4]
checks["vector env"] = all(scaled(info, t, i) for i, t in enumerate(vec.unwrapped.truths))
residual = gym.make("dzarm/ResidualDeadZoneArm-v1", scenario=sc, base="hinf+adzi")
residual.reset(seed=7)
info = residual.step(np.array([0.5, -0.5], dtype=np.float32))[4]
checks["residual env"] = scaled(info, residual.unwrapped.truth)
track = gym.make("dzarm/DeadZoneArmTrack-v0", scenario=sc)
track.reset(seed=9)
info = track.step(np.array([0.4, -0.2], dtype=np.float32))[4]
checks["track task"] = scaled(info, track.unwrapped.truth)
from dzarm.train.cli import main

with contextlib.redirect_stdout(io.StringIO()) as printed:
    code = main(["eval", "--scenarios", "gain-front-ends", "--controllers", "hinf,case1",
                 "--seeds", "0", "--out", sys.argv[1], "--no-plots", "--no-rerun", "--no-score"])
results = json.load(open(sys.argv[1] + "/results.json"))
checks["dzarm eval"] = code == 0 and "gain-front-ends" in printed.getvalue()
print(json.dumps({"checks": checks, "results": json.dumps(results)[:20000]}))
"""


def test_an_element_in_one_file_reaches_every_front_end(tmp_path: Path) -> None:
    """The gain element (one file, one registration line) acts in the single env, the vector
    env, the residual env and the Track task (applied torque = gain x dead-zone output of the
    commanded torque, gain drawn per episode), and ``dzarm eval`` runs its scenario by name;
    the user's module is imported after every layer of dzarm."""
    (tmp_path / "gain_element.py").write_text(textwrap.dedent(GAIN_MODULE))
    (tmp_path / "front_ends.py").write_text(textwrap.dedent(FRONT_ENDS))
    out = subprocess.run(
        [sys.executable, str(tmp_path / "front_ends.py"), str(tmp_path / "eval")],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(tmp_path)),
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["checks"] == dict.fromkeys(
        ["single env", "vector env", "residual env", "track task", "dzarm eval"], True
    )
    assert "gain-front-ends" in report["results"]


def test_an_element_registered_after_the_first_step_is_refused(tmp_path: Path) -> None:
    """The chain freezes when a step kernel is built: a later element would not be in it."""
    (tmp_path / "gain_element.py").write_text(textwrap.dedent(GAIN_MODULE))
    code = (
        "import gymnasium as gym, numpy as np\n"
        "import dzarm.envs\n"
        "env = gym.make('dzarm/DeadZoneArm-v1')\n"
        "env.reset(seed=0)\n"
        "env.step(np.zeros(2))\n"
        "import gain_element\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(tmp_path)),
        timeout=300,
    )
    assert out.returncode != 0
    assert "RuntimeError: register actuator element 'gain' before the first step kernel" in (
        out.stderr
    )
