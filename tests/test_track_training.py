"""Pure RL on the Track task: ``dzarm train --task track``, its controller, resume, the CLI.

The runs are tiny (a few hundred agent steps on 2 arms): they check the plumbing, not learning.
The central check is that the harness evaluates a Track policy exactly as it was trained: the
harness episode of :class:`dzarm.train.track.TrackController` equals the env episode of
``dzarm/DeadZoneArmTrack-v0`` driven by the same policy, bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from dzarm.controllers import make_controller, parse_spec
from dzarm.envs import SCENARIOS
from dzarm.envs.task import (
    TASK_OBS_DIM,
    TASK_TORQUE_LIMIT,
    DeadZoneArmTrackEnv,
    DeadZoneArmTrackVectorEnv,
)
from dzarm.eval.harness import run_batch
from dzarm.eval.metrics import nan_to_none
from dzarm.train.actor import deterministic_actor
from dzarm.train.cli import main
from dzarm.train.config import TrainConfig, parse_ent_coef
from dzarm.train.policy import (
    load_controller,
    load_policy,
    load_residual_controller,
    load_track_controller,
    shipped_policy,
)
from dzarm.train.state import Snapshot, env_state, set_env_state
from dzarm.train.track import TrackController
from dzarm.train.train import latest_checkpoint, policy_controller, train, validation_score

HOLD = 20
TINY = TrainConfig(
    task="track",
    timesteps=512,
    n_envs=2,
    n_steps=64,
    batch_size=64,
    n_epochs=1,
    buffer_size=2_000,
    learning_starts=64,
    action_noise=0.1,
    eval_every=256,
    eval_seconds=2.1,
    eval_seeds=(1,),
    eval_scenarios=("paper",),
    checkpoint_every=256,
    out="unused",
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One tiny Track run per algorithm; their final models."""
    out = tmp_path_factory.mktemp("track")
    return {
        algo: train(dataclasses.replace(TINY, algo=algo, out=str(out)), progress=False)
        for algo in ("ppo", "sac", "td3")
    }


# --- training writes what the harness loads ---------------------------------------------------


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_a_track_run_writes_a_model_that_dzarm_eval_loads(
    runs: dict[str, Path], algo: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    final = runs[algo]
    assert final.parent.name == f"track-{algo}-randomized-s0"
    recipe = json.loads(final.with_suffix(".json").read_text())
    assert recipe["config"]["task"] == "track" and recipe["timesteps"] == 512
    assert recipe["policy"]["task"] == "track" and recipe["policy"]["algo"] == algo
    assert recipe["policy"]["observation_shape"] == [TASK_OBS_DIM]
    assert [
        e["timesteps"] for e in json.loads((final.parent / "evaluations.json").read_text())
    ] == [
        256,
        512,
    ]
    spec = f"track:{final}"
    argv = [
        "eval",
        "--controllers",
        f"hinf-proj,{spec}",
        "--scenarios",
        "paper",
        "--seeds",
        "0",
        "--no-plots",
        "--no-rerun",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    assert spec in capsys.readouterr().out
    doc = json.loads((tmp_path / "results.json").read_text())
    assert {row["controller"] for row in doc["summary"]} == {"hinf-proj", spec}
    controller = make_controller(spec)
    assert isinstance(controller, TrackController) and controller.hold == HOLD


def test_validation_is_the_harness_on_the_track_controller(runs: dict[str, Path]) -> None:
    """The recipe's final validation equals the harness's error of the saved policy."""
    final = runs["ppo"]
    recipe = json.loads(final.with_suffix(".json").read_text())
    config = TrainConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in recipe["config"].items()}
    )
    assert isinstance(policy_controller(object(), config), TrackController)
    policy, _ = load_policy(final)
    assert nan_to_none(validation_score(policy, config)) == recipe["validation"]


def test_a_policy_is_loaded_by_the_task_its_recipe_names(runs: dict[str, Path]) -> None:
    final = runs["ppo"]
    assert isinstance(load_controller(final), TrackController)
    with pytest.raises(ValueError, match=r"is a track policy .*evaluate it as track:PATH"):
        load_residual_controller(final)
    with pytest.raises(ValueError, match=r"is a track policy"):
        make_controller(f"residual:{final}")
    with shipped_policy() as shipped:
        with pytest.raises(ValueError, match=r"is a residual policy .*as residual:PATH"):
            load_track_controller(shipped)
        assert not isinstance(load_controller(shipped), TrackController)
    with pytest.raises(ValueError, match="track needs a saved policy"):
        make_controller("track")
    with pytest.raises(ValueError, match="names the weights, not the recipe"):
        parse_spec(f"track:{final.with_suffix('.json')}")
    with pytest.raises(ValueError, match="no track policy"):
        parse_spec("track:nowhere.safetensors")


# --- the harness episode is the env episode ---------------------------------------------------


class ScriptedPD:
    """A float32 PD law on the task's features (their symlog errors decoded): it tracks."""

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[Any, None]:
        from dzarm.envs.task import ERROR_UNIT, RATE_ERROR_UNIT

        o, norm = np.asarray(obs, dtype=np.float64), np.log1p(1e3)
        e = np.sign(o[:, 0:2]) * np.expm1(np.abs(o[:, 0:2]) * norm) * ERROR_UNIT
        de = np.sign(o[:, 2:4]) * np.expm1(np.abs(o[:, 2:4]) * norm) * RATE_ERROR_UNIT
        torque = -np.array([500.0, 100.0]) * e - np.array([30.0, 6.0]) * de
        return (torque / np.array(TASK_TORQUE_LIMIT)).astype(np.float32), None


@pytest.mark.parametrize(
    ("algo", "scenario", "seed"),
    [
        ("ppo", "paper", 0),
        ("ppo", "randomized", 3),
        ("ppo", "test-sensor-noise", 1),
        ("sac", "test-mixed", 2),
        ("td3", "paper", 4),
        ("pd", "paper", 0),
        ("pd", "test-mixed", 1),
    ],
)
def test_track_controller_episode_equals_the_env_episode_bit_for_bit(
    runs: dict[str, Path], algo: str, scenario: str, seed: int
) -> None:
    """States at every agent step, actions, and the hold's rewards: equal, not just close.

    A tiny trained policy loses tracking within a second or so, which ends the env's episode
    (the harness runs on): both are compared up to there, including the state the env ended
    in. The scripted PD policy tracks the whole episode (1000 agent steps). The env's agent
    asks what the controller asks: the float64 kernel for an SB3 policy, ``predict`` else.
    """
    policy = ScriptedPD() if algo == "pd" else load_policy(runs[algo])[0]
    actor = deterministic_actor(policy)
    assert (actor is None) == (algo == "pd")
    env = DeadZoneArmTrackEnv(scenario)
    obs, _ = env.reset(seed=seed)
    states, actions, rewards, done = [env.state], [], [], False
    info: dict[str, Any] = {}
    while not done:
        action = (
            policy.predict(obs[None], deterministic=True)[0]
            if actor is None
            else actor.act(obs[None])
        )
        actions.append(np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0))
        obs, reward, terminated, truncated, info = env.step(action[0])
        states.append(env.state)
        rewards.append(reward)
        done = terminated or truncated
    steps = len(actions)
    print(f"{algo} {scenario} {seed}: {steps} agent steps")
    assert steps >= 3
    # seed + 1 shares the batch: an arm's episode does not depend on who runs beside it
    result = run_batch([TrackController(policy)], scenario, [seed, seed + 1])[0]
    x = np.concatenate([result.theta, result.dtheta], axis=1)
    full = steps if truncated else steps - 1  # holds the env ran to their end
    # the harness records the state before each control step: not the one after the last
    sampled = x[0 : full * HOLD + 1 : HOLD]
    assert len(sampled) == (full if truncated else full + 1)
    np.testing.assert_array_equal(sampled, np.array(states[: len(sampled)]))
    np.testing.assert_array_equal(
        result.torque[0 : steps * HOLD : HOLD], np.array(actions) * np.array(TASK_TORQUE_LIMIT)
    )
    held = np.repeat(result.torque[0 : full * HOLD : HOLD], HOLD, axis=0)
    np.testing.assert_array_equal(result.torque[: full * HOLD], held)
    for k in range(full):
        total = 0.0
        for j in range(HOLD):  # the env's order of summation
            total += result.reward[k * HOLD + j]
        assert rewards[k] == total / HOLD, k
    if terminated:  # the control step where the env ended its episode
        end = round(info["time"] / result.control_period)
        np.testing.assert_array_equal(x[end], states[-1])


def test_track_controller_asks_only_active_arms_every_hold_steps() -> None:
    class Spy:
        def __init__(self) -> None:
            self.calls = 0

        def predict(self, obs: Any, deterministic: bool = True) -> tuple[Any, None]:
            assert obs.shape == (1, TASK_OBS_DIM) and obs.dtype == np.float32
            self.calls += 1
            return np.array([[2.0, -0.5]], dtype=np.float32), None

    spy = Spy()
    controller = TrackController(spy, hold=7)
    controller.reset(3)
    obs = np.zeros((3, 10))
    torques = [controller.act(obs) for _ in range(8)]
    assert spy.calls == 3 * 2  # control steps 0 and 7
    np.testing.assert_array_equal(torques[0], [[20.0, -5.0]] * 3)  # clipped to [-1, 1]
    controller.set_active(np.array([True, False, True]))
    for _ in range(7):
        controller.act(obs)
    assert spy.calls == 6 + 2
    controller.reset_arms(np.array([False, True, False]))
    np.testing.assert_array_equal(controller.last_action[1], [0.0, 0.0])
    controller.act(obs)
    assert spy.calls == 8 + 1  # the reset arm acts at once, the others at their next hold


# --- checkpoints and resume -------------------------------------------------------------------


def test_track_env_state_round_trip_continues_identically() -> None:
    """With sensor noise and autoresets (and lost tracking), a restored env is the same."""
    short = dataclasses.replace(SCENARIOS["randomized"], name="short", episode_seconds=0.2)
    a = DeadZoneArmTrackVectorEnv(3, short)
    a.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(13):  # crosses autoresets (10 agent steps per episode)
        a.step(rng.uniform(-1, 1, (3, 2)))
    snapshot = Snapshot.pack(env_state(a))
    b = DeadZoneArmTrackVectorEnv(3, short)
    set_env_state(b, snapshot.unpack())
    assert b.truths == a.truths
    np.testing.assert_array_equal(a.batch.last_action, b.batch.last_action)
    for step in range(60):
        actions = rng.uniform(-1, 1, (3, 2))
        obs_a, rew_a, term_a, trunc_a, _ = a.step(actions)
        obs_b, rew_b, term_b, trunc_b, _ = b.step(actions)
        np.testing.assert_array_equal(obs_a, obs_b, err_msg=str(step))
        np.testing.assert_array_equal(rew_a, rew_b)
        np.testing.assert_array_equal(term_a, term_b)
        np.testing.assert_array_equal(trunc_a, trunc_b)
    from dzarm.train.residual_env import ResidualVectorEnv

    with pytest.raises(ValueError, match="the state is of a Track-task env, the env a residual"):
        set_env_state(ResidualVectorEnv(3, short), snapshot.unpack())


def _interrupt_track_step(monkeypatch: pytest.MonkeyPatch, at: int) -> None:
    original, calls = DeadZoneArmTrackVectorEnv.step, [0]

    def step(self: DeadZoneArmTrackVectorEnv, actions: Any) -> Any:
        calls[0] += 1
        if calls[0] == at:
            raise KeyboardInterrupt
        return original(self, actions)

    monkeypatch.setattr(DeadZoneArmTrackVectorEnv, "step", step)


def _same_weights(a: Path, b: Path) -> None:
    wa, wb = load_file(str(a)), load_file(str(b))
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize(("algo", "at"), [("ppo", 150), ("sac", 100)])
def test_a_resumed_track_run_equals_the_uninterrupted_one(
    runs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algo: str, at: int
) -> None:
    """Stopped inside a rollout (PPO: agent step 300; SAC: 200, after learning started)."""
    reference = runs[algo].parent
    config = dataclasses.replace(TINY, algo=algo, out=str(tmp_path))
    with monkeypatch.context() as mp:
        _interrupt_track_step(mp, at)
        with pytest.raises(KeyboardInterrupt):
            train(config, progress=False)
    cut = tmp_path / reference.name
    assert latest_checkpoint(cut) is not None
    train(dataclasses.replace(config, resume=True), progress=False)
    for name in ("final_model.safetensors", "best_model.safetensors"):
        if (reference / name).is_file() or (cut / name).is_file():
            _same_weights(reference / name, cut / name)
    strip = [
        {k: v for k, v in e.items() if k != "wall_time"}
        for e in json.loads((reference / "evaluations.json").read_text())
    ]
    again = [
        {k: v for k, v in e.items() if k != "wall_time"}
        for e in json.loads((cut / "evaluations.json").read_text())
    ]
    assert strip == again
    paths = [latest_checkpoint(folder) for folder in (reference, cut)]
    assert paths[0] is not None and paths[1] is not None and paths[0].name == paths[1].name
    ta, tb = Snapshot.read(paths[0]).tensors, Snapshot.read(paths[1]).tensors
    assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)


# --- settings -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "says"),
    [
        ({"task": "pure"}, "task must be one of residual, track, got 'pure'"),
        ({"task": "track", "base": "case1"}, "base apply to task residual only"),
        ({"task": "track", "alpha": (2.0, 1.0)}, "alpha apply to task residual only"),
        ({"buffer_size": 0}, "buffer_size must be an integer >= 1"),
        ({"buffer_size": 8}, "buffer_size must hold at least one row per env (n_envs = 16)"),
        ({"learning_starts": -1}, "learning_starts must be an integer >= 0"),
        ({"train_freq": 0}, "train_freq must be an integer >= 1"),
        ({"gradient_steps": 0}, "gradient_steps must be an integer >= 1, or -1"),
        ({"gradient_steps": 1.5}, "gradient_steps must be an integer >= 1, or -1"),
        ({"tau": 0.0}, "tau must be in (0, 1]"),
        ({"tau": math.nan}, "tau must be finite"),
        ({"action_noise": -0.1}, "action_noise must be >= 0"),
        ({"ent_coef": "sometimes"}, "ent_coef must be auto, auto_INIT"),
        ({"ent_coef": "auto_0"}, "ent_coef must be auto, auto_INIT"),
        ({"ent_coef": "-1"}, "ent_coef must be auto, auto_INIT"),
    ],
)
def test_bad_settings_are_refused_in_one_line(changes: dict[str, Any], says: str) -> None:
    with pytest.raises(ValueError) as info:
        TrainConfig(**changes)
    assert says in str(info.value) and "\n" not in str(info.value)


def test_settings_of_the_track_task() -> None:
    config = TrainConfig(task="track", algo="td3", seed=3, scenario="paper")
    assert config.name == "track-td3-paper-s3"
    assert TrainConfig().name == "residual-ppo-randomized-s0"  # unchanged default
    assert parse_ent_coef("auto") == "auto" and parse_ent_coef("auto_0.1") == "auto_0.1"
    assert parse_ent_coef("0.01") == 0.01 and parse_ent_coef("0") == 0.0


def test_cli_track_with_a_base_exits_2_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--task", "track", "--base", "case1", "--out", str(tmp_path)]
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "base apply to task residual only" in err[0]
    assert not any(tmp_path.iterdir())


def test_track_is_found_through_its_entry_point_without_torch() -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from dzarm.controllers import CONTROLLERS, controller_names\n"
        "assert 'track' not in CONTROLLERS and 'dzarm.train' not in sys.modules\n"
        "assert 'track' in controller_names() and CONTROLLERS['track'].learned\n"
        "assert CONTROLLERS['track'].argument == 'PATH.safetensors'\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'stable_baselines3')]\n"
        "assert not bad, bad\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


def test_training_leaves_no_logger_folder_in_the_temp_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SB3's default logger makes an empty ``SB3-<time>`` folder in the temp dir per run (1,588
    of them had piled up here); without tensorboard, training installs a logger with none."""
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    config = dataclasses.replace(
        TINY,
        algo="ppo",
        timesteps=128,
        eval_every=128,
        checkpoint_every=128,
        out=str(tmp_path / "out"),
    )
    assert train(config, progress=False).exists()
    assert list(scratch.glob("SB3-*")) == []
