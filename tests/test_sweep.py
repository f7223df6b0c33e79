"""``dzarm sweep``: manifests, cells on Ray (local and a two-node cluster), resume, the report."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from dzarm.envs import TEST_SET
from dzarm.train import sweep as sw
from dzarm.train.benchmark import read_protocol
from dzarm.train.cli import main
from dzarm.train.sweep_report import mean_ci

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "sweeps" / "shipped-residual.toml"
TOKEN = os.environ["RAY_AUTH_TOKEN"]  # the session's (conftest.py)
"""One Ray token for the session (Ray caches it in the process): nothing is written to ~/.ray."""

TINY = """
[sweep]
name = "tiny"

[train]
timesteps = 512
n_steps = 64
batch_size = 128
n_epochs = 1
eval_every = 256
checkpoint_every = 256
eval_seeds = [100000]
eval_scenarios = ["paper"]
eval_seconds = 2.1

[grid]
seed = [0, 1]
n_envs = [2, 4]

[evaluation]
scenarios = ["paper", "test-payload"]
seeds = [0]
seconds = 2.1
"""


def _manifest(text: str, name: str = "m") -> sw.Manifest:
    import tomllib

    return sw.check_manifest(tomllib.loads(text), name)


def _sleepers(n: int, seconds: float) -> sw.Manifest:
    return _manifest(
        f'[sweep]\nkind = "sleep"\nsleep = {seconds}\n[grid]\nseed = {list(range(n))}\n', "sleepers"
    )


def _init_env(mp: pytest.MonkeyPatch) -> None:
    mp.setenv("RAY_USAGE_STATS_ENABLED", "0")
    mp.setenv("RAY_AUTH_TOKEN", TOKEN)
    mp.delenv("RAY_ADDRESS", raising=False)


def _shutdown() -> None:
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


@pytest.fixture(autouse=True)
def _ray_env(monkeypatch: pytest.MonkeyPatch) -> Any:
    """No usage stats, a token in the environment (not ~/.ray)."""
    _init_env(monkeypatch)


@pytest.fixture
def no_ray() -> Any:
    """No Ray instance before or after the test, which starts its own. Only these tests stop
    the module's warm instance (``_module_ray`` stops it at the end): a restart costs its
    workers' imports of torch and SB3 again, whatever the test order."""
    _shutdown()
    yield
    _shutdown()


@pytest.fixture(scope="module")
def _module_ray() -> Any:
    mp = pytest.MonkeyPatch()
    _init_env(mp)
    yield
    _shutdown()
    mp.undo()


@pytest.fixture
def warm_ray(_module_ray: None) -> Any:
    """A local 2-CPU Ray instance kept for this module's training tests: its workers have
    torch and SB3 imported once (a sweep uses an instance that is already up)."""
    import logging

    import ray

    if not ray.is_initialized():
        ray.init(
            num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING
        )
    return ray


# --- manifests (no Ray) ---------------------------------------------------------------------


def test_the_grid_product_makes_the_cells() -> None:
    cells = _manifest(TINY).cells()
    assert [c.settings for c in cells] == [
        {"seed": 0, "n_envs": 2},
        {"seed": 0, "n_envs": 4},
        {"seed": 1, "n_envs": 2},
        {"seed": 1, "n_envs": 4},
    ]
    assert len({c.id for c in cells}) == 4 and cells[0].id.startswith("seed=0_n_envs=2-")
    assert all(c.config["timesteps"] == 512 and c.config["threads"] == 1 for c in cells)
    config = cells[0].train_config("/tmp/x")
    assert config.eval_seeds == (100000,) and config.run_name == cells[0].id


def test_flags_make_the_same_cells_as_the_toml() -> None:
    import tomllib

    raw = tomllib.loads(TINY)
    flags = sw.merge_flags(
        {"sweep": raw["sweep"], "evaluation": raw["evaluation"]},
        [f"{k}={json.dumps(v)}" for k, v in raw["train"].items()],
        ["seed=0-1", "n-envs=2,4"],
    )
    assert [c.id for c in sw.check_manifest(flags).cells()] == [
        c.id for c in _manifest(TINY).cells()
    ]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[grid]\nsed = [0, 1]\n", "[grid] sed: unknown TrainConfig field 'sed'"),
        ("[train]\ntimesteps = 'many'\n", "[train] timesteps: timesteps takes an integer"),
        ("[train]\nlearning_rate = true\n", "[train] learning_rate: learning_rate takes a number"),
        ("[grid]\nnet_arch = [64, 64]\n", "[grid] net_arch: net_arch takes a list of int"),
        ("[grid]\nseed = []\n", "[grid] seed: an empty list makes an empty product"),
        ("[grid]\nseed = 3\n", "[grid] seed: a list of values"),
        ("[grid]\nseed = [1, 1]\n", "[grid] seed: 1 is listed twice"),
        ("[train]\nout = 'x'\n", "[train] out: 'out' is set by the sweep"),
        ("[train]\nseed = 0\n[grid]\nseed = [0]\n", "[grid] seed: also set in [train]"),
        ("[trian]\nseed = 0\n", "unknown table [trian]"),
        ("[sweep]\nkind = 'cook'\n", "[sweep] kind: one of train, sleep"),
        ("[evaluation]\nscenarios = ['moon']\n", "[evaluation] scenarios: unknown scenario 'moon'"),
        ("[evaluation]\nseeds = [-1]\n", "[evaluation] seeds: a non-empty list"),
        ("[evaluation]\nseconds = 1.0\n", "[evaluation] seconds: a number of seconds above"),
        ("[grid]\ntimesteps = [0]\n", "cell timesteps=0: timesteps must be an integer >= 1"),
    ],
)
def test_a_bad_manifest_is_refused_naming_its_key(text: str, says: str) -> None:
    with pytest.raises(sw.ManifestError, match=None) as info:
        _manifest(text).cells()
    assert says in str(info.value)


def test_a_toml_syntax_error_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid\nseed = [0]\n")
    assert main(["sweep", str(bad), "--dry-run"]) == 2
    assert f"{bad}: not valid TOML" in capsys.readouterr().err


def test_the_shipped_manifest_is_the_shipped_recipe_with_five_seeds(
    capsys: pytest.CaptureFixture[str],
) -> None:
    recipe = json.loads((ROOT / "train" / "policies" / "residual.json").read_text())["config"]
    cells = sw.check_manifest(sw.read_manifest(SHIPPED), str(SHIPPED)).cells()
    assert [c.config["seed"] for c in cells] == [0, 1, 2, 3, 4]
    for cell in cells:
        for name, value in cell.config.items():
            if name not in ("seed", "tensorboard"):  # fields newer than the recipe: defaults
                assert recipe.get(name, sw.TRAIN_FIELDS[name].default) == value, name
        assert cell.evaluation.expanded == ["paper", *TEST_SET]  # "test": the held-out set
        assert cell.evaluation.seeds == (0, 1, 2, 3, 4) and cell.evaluation.seconds is None
    assert main(["sweep", str(SHIPPED), "--dry-run"]) == 0
    assert "5 cells" in capsys.readouterr().out


def test_without_ray_the_sweep_says_how_to_install_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    manifest = tmp_path / "tiny.toml"
    manifest.write_text(TINY)
    assert main(["sweep", str(manifest), "--dry-run"]) == 0  # listing needs no Ray
    assert main(["sweep", str(manifest), "--out", str(tmp_path / "out")]) == 2
    assert 'pip install "deadzone-arm[sweep]"' in capsys.readouterr().err
    assert not (tmp_path / "out" / "cells").exists()


def test_the_interval_is_the_one_bootstrap_and_deterministic() -> None:
    from dzarm.eval import stats

    values = [1.0, 2.0, 4.0, 3.0, 2.5]
    a, b = mean_ci(values), mean_ci(values)
    assert a == stats.mean_ci(values) == mean_ci([*values, None, float("nan")])
    assert a == b and a["n"] == 5 and a["mean"] == pytest.approx(2.5)
    assert a["low"] < a["mean"] < a["high"]
    assert mean_ci([1.0])["low"] is None and mean_ci([])["mean"] is None


# --- sweeps on Ray ----------------------------------------------------------------------------


def test_the_sweep_starts_its_own_local_ray_and_stops_it(tmp_path: Path, no_ray: None) -> None:
    import ray

    outcome = sw.run_sweep(_sleepers(2, 0.0), tmp_path / "out", workers=2)
    assert set(outcome.states.values()) == {"done"} and not ray.is_initialized()
    assert (tmp_path / "out" / "sweep.json").is_file()


def test_the_local_cells_run_at_the_callers_niceness(no_ray: None) -> None:
    """Ray's default is 15: a cell then starves beside any other work on the machine."""
    import ray

    assert sw._start_ray(ray, None, 1)
    try:

        @ray.remote
        def niceness() -> int:
            return os.nice(0)

        assert ray.get(niceness.remote()) == os.nice(0)
    finally:
        ray.shutdown()


def test_on_a_two_node_cluster_the_cells_run_on_both_nodes(tmp_path: Path, no_ray: None) -> None:
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False}
    )
    try:  # the sweep connects with --address and disconnects at the end
        cluster.add_node(num_cpus=1)
        out, manifest = tmp_path / "out", tmp_path / "sleepers.toml"
        manifest.write_text('[sweep]\nkind = "sleep"\nsleep = 1.0\n[grid]\nseed = [0, 1, 2, 3]\n')
        assert main(["sweep", str(manifest), "--out", str(out), "--address", cluster.address]) == 0
        results = [json.loads(p.read_text()) for p in (out / "cells").glob("*/result.json")]
        assert len(results) == 4 and {r["status"] for r in results} == {"done"}
        assert len({r["node"]["node_id"] for r in results}) == 2
    finally:
        _shutdown()
        cluster.shutdown()


def _comparable(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k != "timing"}


_TINY: dict[str, Any] = {}


@pytest.fixture
def tiny(warm_ray: Any, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, sw.SweepOutcome]:
    """A 2 seeds x 2 settings sweep on the warm local instance (2 CPUs), run once."""
    if not _TINY:
        out = tmp_path_factory.mktemp("tiny") / "out"
        _TINY["run"] = out, sw.run_sweep(_manifest(TINY, "tiny"), out)
    return _TINY["run"]


def test_a_tiny_sweep_writes_every_cell_and_the_report(tiny: tuple[Path, Any]) -> None:
    out, outcome = tiny
    assert sorted(outcome.ran) == sorted(outcome.states) and len(outcome.states) == 4
    assert set(outcome.states.values()) == {"done"}
    for cell_id in outcome.states:
        folder = out / "cells" / cell_id
        for name in (
            "config.json",
            "evaluations.json",
            "final_model.safetensors",
            "final_model.json",
            "result.json",
        ):
            assert (folder / name).is_file(), (cell_id, name)
        result = json.loads((folder / "result.json").read_text())
        assert result["status"] == "done" and result["node"]["node_id"]
        assert set(result["scores"]) == {"paper", "test-payload"}
        assert json.loads((folder / "evaluations.json").read_text())[-1]["timesteps"] >= 512
    doc = json.loads((out / "sweep.json").read_text())
    assert [g["label"] for g in doc["groups"]] == ["n_envs=2", "n_envs=4"]
    for group in doc["groups"]:
        assert group["n_done"] == 2 and group["seeds"] == [0, 1]
        for scenario in ("paper", "test-payload"):
            for key in ("error", "ratio"):
                stat = group["scenarios"][scenario][key]
                assert stat["n"] == 2 and stat["low"] <= stat["mean"] <= stat["high"]
        assert group["curve"]["timesteps"] == [256, 512]
    table = (out / "sweep.md").read_text()
    assert table.count("| paper | n_envs=") == 2 and table.count("| test-payload | n_envs=") == 2
    assert (out / "learning_curves.png").stat().st_size > 10_000


def test_sweep_report_rewrites_the_same_report(
    tiny: tuple[Path, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    shutil.copytree(tiny[0], out)
    before = json.loads((out / "sweep.json").read_text())
    (out / "sweep.json").unlink()
    assert main(["sweep", "report", str(out)]) == 0
    assert f"wrote {out / 'sweep.json'}" in capsys.readouterr().out
    assert _comparable(json.loads((out / "sweep.json").read_text())) == _comparable(before)
    assert main(["sweep", "report"]) == 2


def test_a_rerun_skips_finished_cells_and_resumes_the_cut_one(
    tiny: tuple[Path, Any], tmp_path: Path
) -> None:
    source, _ = tiny
    out = tmp_path / "out"
    shutil.copytree(source, out)
    before = json.loads((out / "sweep.json").read_text())
    cut = sorted(p.name for p in (out / "cells").iterdir())[0]
    folder = out / "cells" / cut
    original = json.loads((folder / "result.json").read_text())
    # As if killed after the first checkpoint: no result, no final model, no later checkpoint.
    for name in ("result.json", "final_model.safetensors", "final_model.json"):
        (folder / name).unlink()
    (folder / "checkpoints" / "checkpoint_512.safetensors").unlink()
    others = {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*/*") if p.parent.name != cut}
    outcome = sw.run_sweep(_manifest(TINY, "tiny"), out)
    assert outcome.ran == [cut] and len(outcome.skipped) == 3
    assert {p: p.stat().st_mtime_ns for p in others} == others  # not retrained, not rewritten
    assert "resuming from" in (folder / "cell.log").read_text()
    again = json.loads((folder / "result.json").read_text())
    assert again["evaluation"] == original["evaluation"]  # deterministic given the seeds
    assert _comparable(json.loads((out / "sweep.json").read_text())) == _comparable(before)


def test_a_cell_that_raises_is_recorded_and_the_others_finish(
    warm_ray: Any, tmp_path: Path
) -> None:
    manifest = _manifest(
        "[train]\ntimesteps = 128\nn_envs = 1\nbatch_size = 64\n"
        "n_epochs = 1\neval_every = 0\ncheckpoint_every = 0\neval_seconds = 2.1\n"
        "eval_seeds = [100000]\neval_scenarios = ['paper']\n"
        "[grid]\nn_steps = [1, 64]\n"
        "[evaluation]\nscenarios = ['paper']\nseeds = [0]\nseconds = 2.1\n",
        "failing",
    )
    out = tmp_path / "out"
    outcome = sw.run_sweep(manifest, out)
    bad, good = (c.id for c in manifest.cells())  # n_steps * n_envs = 1: PPO refuses it
    assert outcome.states == {bad: "error", good: "done"} and outcome.failed == [bad]
    result = json.loads((out / "cells" / bad / "result.json").read_text())
    assert result["error"].startswith("AssertionError: `n_steps * n_envs` must be greater")
    assert (out / "cells" / good / "final_model.safetensors").is_file()
    assert f"`{bad}` (error): AssertionError" in (out / "sweep.md").read_text()
    assert sw.cell_state(manifest.cells()[0], out) == "error"  # run again next time


def test_two_workers_finish_waiting_cells_at_least_1_8x_faster(
    warm_ray: Any, tmp_path: Path
) -> None:
    sw.run_sweep(_sleepers(2, 0.0), tmp_path / "warm", report=False)  # both workers up
    times = {}
    for workers in (1, 2):
        began = time.perf_counter()
        outcome = sw.run_sweep(
            _sleepers(4, 2.0), tmp_path / f"w{workers}", workers=workers, report=False
        )
        times[workers] = time.perf_counter() - began
        assert set(outcome.states.values()) == {"done"}
    # `pytest tests/test_sweep.py -k two_workers -s` shows the figures the README quotes
    print(
        f"4 waiting cells: {times[1]:.2f} s with 1 worker, {times[2]:.2f} s with 2 "
        f"({times[1] / times[2]:.2f}x)"
    )
    assert times[1] / times[2] >= 1.8, times


# --- pure RL on the Track task -----------------------------------------------------------------

BENCHMARKS = {
    algo: ROOT / "sweeps" / f"benchmark-{algo}.toml" for algo in ("ppo", "sac", "td3", "residual")
}

TINY_TRACK = """
[sweep]
name = "tiny-track"

[train]
task = "track"
algo = "td3"
timesteps = 256
n_envs = 2
n_steps = 64
batch_size = 64
n_epochs = 1
buffer_size = 2000
learning_starts = 64
action_noise = 0.1
eval_every = 256
checkpoint_every = 256
eval_seeds = [100000]
eval_scenarios = ["paper"]
eval_seconds = 2.1

[grid]
seed = [0, 1]

[evaluation]
scenarios = ["paper"]
seeds = [0]
seconds = 2.1
"""


@pytest.mark.parametrize("name", list(BENCHMARKS))
def test_the_benchmark_manifests_are_five_seeds_on_paper_and_the_test_set(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = BENCHMARKS[name]
    cells = sw.check_manifest(sw.read_manifest(path), str(path)).cells()
    assert [c.config["seed"] for c in cells] == [0, 1, 2, 3, 4]
    for cell in cells:
        config = cell.train_config("/tmp/x")
        if name == "residual":
            assert config.task == "residual" and config.algo == "ppo"
            assert config.base == "hinf-proj"
        else:
            assert config.task == "track" and config.algo == name
        assert config.eval_scenarios == ("paper", "randomized")  # validation: not the test set
        protocol = read_protocol(ROOT / "benchmarks" / "track-v1.toml")
        assert cell.evaluation.scenarios == protocol.eval_scenarios  # v1's names
        assert cell.evaluation.seeds == (0, 1, 2, 3, 4) and cell.evaluation.seconds is None
    assert main(["sweep", str(path), "--dry-run"]) == 0
    assert "5 cells" in capsys.readouterr().out


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3", "residual"])
def test_the_rl_zoo_hyperparameters_are_the_benchmark_manifests(algo: str) -> None:
    """hyperparams/<algo>.yml (rl_zoo3's format) trains what sweeps/benchmark-<algo>.toml does;
    the residual task's entry is in ppo.yml, under the residual env id, whose defaults are the
    manifest's base, hold, alpha and scenario."""
    yaml = pytest.importorskip("yaml")
    from dzarm.envs.task import TRACK_ID
    from dzarm.train import RESIDUAL_ENV_ID
    from dzarm.train.residual import ResidualConfig

    train = sw.read_manifest(BENCHMARKS[algo])["train"]
    if algo == "residual":
        zoo = yaml.safe_load((ROOT / "hyperparams" / "ppo.yml").read_text())[RESIDUAL_ENV_ID]
        defaults = ResidualConfig()
        assert (defaults.base, defaults.hold) == (train["base"], train["hold"])
        assert list(defaults.alpha) == train["alpha"] and train["scenario"] == "randomized"
        algo = "ppo"
    else:
        zoo = yaml.safe_load((ROOT / "hyperparams" / f"{algo}.yml").read_text())[TRACK_ID]
    kwargs = zoo.pop("policy_kwargs")
    assert kwargs.startswith("dict(") and kwargs.endswith(")")
    policy_kwargs = eval(kwargs, {"dict": dict})  # the format: a dict(...) expression
    assert policy_kwargs["net_arch"] == train["net_arch"]
    if algo == "ppo":
        assert policy_kwargs["log_std_init"] == train["log_std_init"]
    assert zoo.pop("policy") == "MlpPolicy"
    assert zoo.pop("n_envs") == train["n_envs"]
    assert zoo.pop("n_timesteps") == train["timesteps"]
    if algo == "td3":
        assert zoo.pop("noise_type") == "normal"
        assert zoo.pop("noise_std") == train["action_noise"]
    if algo == "sac":
        from dzarm.train.config import parse_ent_coef

        assert zoo.pop("ent_coef") == parse_ent_coef(train["ent_coef"])
    for key, value in zoo.items():
        assert train[key] == value, key


def test_a_tiny_track_sweep_evaluates_each_policy_next_to_hinf_proj(
    warm_ray: Any, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    outcome = sw.run_sweep(_manifest(TINY_TRACK, "tiny-track"), out)
    assert len(outcome.states) == 2 and set(outcome.states.values()) <= {"done", "diverged"}
    for cell_id in outcome.states:
        result = json.loads((out / "cells" / cell_id / "result.json").read_text())
        assert result["config"]["task"] == "track"
        assert result["evaluation"]["config"]["controllers"] == ["track", "hinf-proj"]
        paper = result["scores"]["paper"]
        assert paper["base_error"] is not None and 0.0 < paper["base_error"] < 2e-3
        recipe = json.loads((out / "cells" / cell_id / "final_model.json").read_text())
        assert recipe["policy"]["task"] == "track" and recipe["timesteps"] == 256
    doc = json.loads((out / "sweep.json").read_text())
    assert len(doc["groups"]) == 1 and len(doc["groups"][0]["cells"]) == 2
    assert "hinf-proj for a pure-RL track cell" in (out / "sweep.md").read_text()


def test_new_train_fields_at_their_defaults_keep_earlier_cell_ids() -> None:
    """The shipped sweep's report (run before task and the off-policy fields existed) names the
    cells this manifest still makes, so rerunning it into that folder skips them."""
    doc = json.loads((ROOT / "docs" / "sweeps" / "shipped-residual" / "sweep.json").read_text())
    earlier = sorted(c["id"] for c in doc["cells"])
    cells = sw.check_manifest(sw.read_manifest(SHIPPED), str(SHIPPED)).cells()
    assert sorted(c.id for c in cells) == earlier
    track = sw.check_manifest({"train": {"task": "track"}, "grid": {"seed": [0]}}).cells()[0]
    residual = sw.check_manifest({"grid": {"seed": [0]}}).cells()[0]
    assert track.id != residual.id


def test_the_sweep_report_appears_whole_or_not_at_all(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ctrl-C in the plot keeps the earlier report; a report without curves drops the old plot."""
    import dzarm.train.sweep_report as report

    for name in report.REPORT_FILES:
        (tmp_path / name).write_text("old")
    (tmp_path / "cells").mkdir()
    monkeypatch.setattr(report, "sweep_document", lambda out: {"name": "s"})
    monkeypatch.setattr(report, "markdown", lambda doc: "new\n")

    def interrupted(doc: Any, path: Path) -> None:
        path.write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "learning_curves", interrupted)
    with pytest.raises(KeyboardInterrupt):
        report.write_report(tmp_path)
    assert {p.name: p.read_text() for p in tmp_path.iterdir() if p.is_file()} == dict.fromkeys(
        report.REPORT_FILES, "old"
    )
    monkeypatch.setattr(report, "learning_curves", lambda doc, path: None)
    assert report.write_report(tmp_path) == [tmp_path / "sweep.json", tmp_path / "sweep.md"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cells", "sweep.json", "sweep.md"]
