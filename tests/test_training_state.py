"""Exact training state: a resumed run equals the uninterrupted one bit for bit.

Runs are tiny (1024 agent steps, 2 arms, rollouts of 2 x 128): four rollouts, a validation
every 384 steps (so inside rollouts), a checkpoint every 512. The reference run is trained
once per module; each interrupted run is stopped once, resumed, and compared with it: the
final policy weights, the best model, evaluations.json without its wall-clock field, and
every array and counter of the final checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

import dzarm.eval.files
from dzarm.envs import SCENARIOS
from dzarm.train.config import TrainConfig
from dzarm.train.residual_env import ResidualVectorEnv
from dzarm.train.state import FORMAT, CorruptSnapshot, Snapshot, env_state, set_env_state
from dzarm.train.train import checkpoints, latest_checkpoint, newest_intact_checkpoint, train

TINY = TrainConfig(
    timesteps=1024,
    n_envs=2,
    n_steps=128,
    batch_size=128,
    n_epochs=1,
    eval_every=384,
    eval_seconds=2.5,
    eval_seeds=(1,),
    eval_scenarios=("paper",),
    checkpoint_every=512,
    out="unused",
    run_name="reference",
)
WALL_CLOCK = ("wall_time", "wall_time_s")


def _strip(value: Any) -> Any:
    """``value`` without wall-clock fields (nested)."""
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in WALL_CLOCK}
    if isinstance(value, list | tuple):
        return [_strip(v) for v in value]
    return value


def _state(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """A checkpoint's JSON state (wall clock and config removed) and its tensors."""
    snapshot = Snapshot.read(path)
    meta = dict(snapshot.meta)
    run = dict(meta.pop("run"))
    meta.pop("config")
    meta["evaluations"] = _strip(json.loads(run["evaluations"]))
    meta["schedule"] = _strip(run["schedule"])
    return meta, snapshot.tensors


def assert_same_run(a: Path, b: Path) -> None:
    """Two run folders hold the same training, bit for bit (wall clock aside)."""
    for name in ("final_model.safetensors", "best_model.safetensors"):
        wa, wb = load_file(str(a / name)), load_file(str(b / name))
        assert wa.keys() == wb.keys()
        for key in wa:
            assert torch.equal(wa[key], wb[key]), f"{name}: {key}"
    evals_a = json.loads((a / "evaluations.json").read_text())
    evals_b = json.loads((b / "evaluations.json").read_text())
    assert _strip(evals_a) == _strip(evals_b)
    recipe_a = json.loads((a / "final_model.json").read_text())
    recipe_b = json.loads((b / "final_model.json").read_text())
    assert recipe_a["validation"] == recipe_b["validation"]
    final_a, final_b = latest_checkpoint(a), latest_checkpoint(b)
    assert final_a is not None and final_b is not None and final_a.name == final_b.name
    (meta_a, tensors_a), (meta_b, tensors_b) = _state(final_a), _state(final_b)
    assert meta_a == meta_b
    assert tensors_a.keys() == tensors_b.keys()
    for key in tensors_a:
        assert torch.equal(tensors_a[key], tensors_b[key]), key


class Stop(Exception):
    """An arbitrary failure inside training."""


def _interrupt_env_step(monkeypatch: pytest.MonkeyPatch, at: int) -> None:
    """Raise KeyboardInterrupt at the ``at``-th vector-env step (inside a rollout)."""
    original, calls = ResidualVectorEnv.step, [0]

    def step(self: ResidualVectorEnv, actions: Any) -> Any:
        calls[0] += 1
        if calls[0] == at:
            raise KeyboardInterrupt
        return original(self, actions)

    monkeypatch.setattr(ResidualVectorEnv, "step", step)


def _fail_in_update(monkeypatch: pytest.MonkeyPatch, at: int) -> None:
    """Raise an ordinary exception in the ``at``-th PPO update (after its rollout)."""
    import stable_baselines3 as sb3

    original, calls = sb3.PPO.train, [0]

    def update(self: Any) -> None:
        calls[0] += 1
        if calls[0] == at:
            raise Stop("boom")
        original(self)

    monkeypatch.setattr(sb3.PPO, "train", update)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted run, with every file replace recorded."""
    out = tmp_path_factory.mktemp("reference")
    replaced: list[str] = []
    original = dzarm.eval.files.os.replace

    def record(src: Any, dst: Any) -> None:
        replaced.append(str(dst))
        original(src, dst)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dzarm.eval.files.os, "replace", record)
        train(dataclasses.replace(TINY, out=str(out)), progress=False)
    folder = out / "reference"
    (folder / "replaced.txt").write_text("\n".join(replaced))
    return folder


# --- resume equivalence ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("where", "resumed_at"),
    [
        ("env-step-150", 256),  # mid-rollout 2 (agent step 300): back to its start
        ("env-step-200", 256),  # mid-rollout 2, after the validation at 384 it made
        ("update-3", 512),  # an exception in the 3rd PPO update: back to rollout 3's start
    ],
)
def test_resumed_run_equals_uninterrupted_run_bit_for_bit(
    reference: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    where: str,
    resumed_at: int,
) -> None:
    config = dataclasses.replace(TINY, out=str(tmp_path), run_name="interrupted")
    kind, at = where.rsplit("-", 1)
    with monkeypatch.context() as mp:
        if kind == "env-step":
            _interrupt_env_step(mp, int(at))
            with pytest.raises(KeyboardInterrupt):
                train(config, progress=False)
        else:
            _fail_in_update(mp, int(at))
            with pytest.raises(Stop):
                train(config, progress=False)
    run = tmp_path / "interrupted"
    assert latest_checkpoint(run) == run / "checkpoints" / f"checkpoint_{resumed_at}.safetensors"
    assert "continue with --resume" in capsys.readouterr().out
    assert not (run / "final_model.safetensors").exists()
    train(dataclasses.replace(config, resume=True), progress=False)
    assert f"at {resumed_at} steps" in capsys.readouterr().out
    assert_same_run(reference, run)


def test_resume_of_a_finished_run_with_a_larger_budget_equals_a_longer_run(
    reference: Path, tmp_path: Path
) -> None:
    """512 steps, then --resume --timesteps 1024, against 1024 at once (the reference run;
    constant schedules)."""
    short = dataclasses.replace(TINY, out=str(tmp_path), run_name="a", timesteps=512)
    train(short, progress=False)
    train(dataclasses.replace(short, timesteps=1024, resume=True), progress=False)
    assert TINY.timesteps == 1024
    a, b = tmp_path / "a", reference
    wa, wb = (
        load_file(str(a / "final_model.safetensors")),
        load_file(str(b / "final_model.safetensors")),
    )
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    evals = [json.loads((f / "evaluations.json").read_text()) for f in (a, b)]
    assert _strip(evals[0]) == _strip(evals[1])


def _tensor_data_offset(path: Path, name_part: str) -> int:
    """Where the bytes of the first tensor whose name holds ``name_part`` start in ``path``."""
    data = path.read_bytes()
    size = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + size])
    name = next(k for k in header if name_part in k)
    return int(8 + size + header[name]["data_offsets"][0])


def _corrupt(path: Path, how: str) -> None:
    """Damage a checkpoint as a disk, a crash or a stray write would."""
    data = bytearray(path.read_bytes())
    weights = _tensor_data_offset(path, "policy/mlp_extractor.policy_net.0.weight")
    if how == "overwritten-64":  # 64 bytes of a weight matrix: they read as NaN weights
        data[weights : weights + 64] = b"\xff" * 64
    elif how == "flipped-weight-bit":
        data[weights + 5] ^= 0x01
    elif how == "flipped-state-digit":  # the JSON state stays valid JSON: a counter changes
        at = data.index(b'\\"num_timesteps\\": ') + len(b'\\"num_timesteps\\": ')
        data[at] = ord("9") if data[at] != ord("9") else ord("8")
    elif how == "truncated-half":  # as by a crash mid-write elsewhere
        data = data[: len(data) // 2]
    elif how == "truncated-tail":
        data = data[:-9]
    else:
        raise AssertionError(how)
    path.write_bytes(bytes(data))


CORRUPTIONS = (
    "overwritten-64",
    "flipped-weight-bit",
    "flipped-state-digit",
    "truncated-half",
    "truncated-tail",
)


@pytest.mark.parametrize("how", CORRUPTIONS)
def test_a_damaged_checkpoint_is_corrupt_and_the_previous_one_is_chosen(
    reference: Path, tmp_path: Path, how: str
) -> None:
    run = tmp_path / "reference"
    shutil.copytree(reference / "checkpoints", run / "checkpoints")
    newest = run / "checkpoints" / "checkpoint_1024.safetensors"
    _corrupt(newest, how)
    with pytest.raises(CorruptSnapshot) as info:
        Snapshot.read(newest)
    assert str(newest) in str(info.value) and "\n" not in str(info.value)
    found, skipped = newest_intact_checkpoint(run)
    assert found is not None and found[0].name == "checkpoint_512.safetensors"
    assert len(skipped) == 1 and skipped[0].startswith(str(newest))


def test_overwritten_bytes_in_the_newest_checkpoint_resume_from_the_previous_one(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """64 overwritten bytes used to load as NaN weights; now: one warning, then checkpoint 512."""
    run = tmp_path / "reference"
    shutil.copytree(reference, run)
    newest = run / "checkpoints" / "checkpoint_1024.safetensors"
    _corrupt(newest, "overwritten-64")
    for name in ("final_model.safetensors", "final_model.json"):
        (run / name).unlink()
    train(dataclasses.replace(TINY, out=str(tmp_path), resume=True), progress=False)
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        f"warning: skipping corrupt checkpoint {newest}: checksum mismatch, the file changed "
        "after it was written (overwritten or flipped bytes)"
    ]
    assert "at 512 steps" in captured.out
    assert_same_run(reference, run)  # resumed from 512 and redid the rest exactly


def test_resume_without_the_run_config_and_evaluations_uses_the_checkpoints_own(
    reference: Path, tmp_path: Path
) -> None:
    """A checkpoint's companion files copy what it holds: without them, it still resumes."""
    run = tmp_path / "reference"
    shutil.copytree(reference, run)
    for name in ("config.json", "evaluations.json", "final_model.safetensors", "final_model.json"):
        (run / name).unlink()
    (run / "checkpoints" / "checkpoint_1024.safetensors").unlink()
    train(dataclasses.replace(TINY, out=str(tmp_path), resume=True), progress=False)
    assert_same_run(reference, run)


def test_resume_with_a_damaged_run_config_is_one_line(reference: Path, tmp_path: Path) -> None:
    run = tmp_path / "reference"
    shutil.copytree(reference, run)
    (run / "config.json").write_text('{"seed": 0')
    config = dataclasses.replace(TINY, out=str(tmp_path), resume=True)
    with pytest.raises(ValueError, match=r"config.json is not a run config .*delete it") as info:
        train(config, progress=False)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("damage", ["empty-and-invalid", "checksum"])
def test_resume_with_every_checkpoint_corrupt_is_a_clear_error(
    reference: Path, tmp_path: Path, damage: str, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "reference" / "checkpoints"
    if damage == "checksum":
        shutil.copytree(reference / "checkpoints", run)
        for path in run.iterdir():
            _corrupt(path, "overwritten-64")
    else:
        run.mkdir(parents=True)
        (run / "checkpoint_512.safetensors").write_bytes(b"")
        (run / "checkpoint_1024.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}")
    config = dataclasses.replace(TINY, out=str(tmp_path), resume=True)
    with pytest.raises(
        FileNotFoundError,
        match=r"no intact checkpoint .*\(2 corrupt; the newest: "
        r".*checkpoint_1024.safetensors: ",
    ) as info:
        train(config, progress=False)
    assert "\n" not in str(info.value)
    assert capsys.readouterr().err == ""  # the error says it all


def test_checkpoints_carry_a_checksum_and_version_1_files_still_read(
    reference: Path, tmp_path: Path
) -> None:
    """Version 2 needs its checksum; a version-1 file (written before checksums) has none."""
    path = latest_checkpoint(reference)
    assert path is not None
    with safe_open(str(path), framework="pt") as f:
        header = json.loads(f.metadata()[FORMAT])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    assert header["version"] == 2 and len(header["sha256"]) == 64
    unsealed = {k: v for k, v in header.items() if k != "sha256"}
    for version, readable in ((1, True), (2, False)):
        copy = tmp_path / f"v{version}.safetensors"
        save_file(
            tensors, str(copy), metadata={FORMAT: json.dumps({**unsealed, "version": version})}
        )
        if readable:
            assert Snapshot.read(copy).meta == header["state"]
        else:
            with pytest.raises(CorruptSnapshot, match="checksum mismatch"):
                Snapshot.read(copy)


# --- settings and folders ----------------------------------------------------------------------


def test_resume_refuses_changed_settings_naming_them(reference: Path, tmp_path: Path) -> None:
    shutil.copytree(reference, tmp_path / "reference")
    config = dataclasses.replace(TINY, out=str(tmp_path), resume=True, n_steps=64, seed=3)
    with pytest.raises(ValueError) as info:
        train(config, progress=False)
    message = str(info.value)
    assert "\n" not in message
    assert "n_steps (run: 128, now: 64)" in message and "seed (run: 0, now: 3)" in message
    assert "timesteps" in message  # named among the fields that may change
    smaller = dataclasses.replace(TINY, out=str(tmp_path), resume=True, timesteps=512)
    with pytest.raises(ValueError, match="below the 1024 steps"):
        train(smaller, progress=False)
    both = dataclasses.replace(TINY, out=str(tmp_path), resume=True, overwrite=True)
    with pytest.raises(ValueError, match="not both"):
        train(both, progress=False)


def test_new_run_refuses_a_used_folder_and_overwrite_empties_it(
    reference: Path, tmp_path: Path
) -> None:
    run = tmp_path / "reference"
    shutil.copytree(reference, run)
    (run / "checkpoints" / "checkpoint_99999.safetensors").write_bytes(b"stale")
    (run / ".tmp-evaluations.json.abc").write_text("left by a crash")
    with pytest.raises(FileExistsError, match="--overwrite"):
        train(dataclasses.replace(TINY, out=str(tmp_path)), progress=False)
    config = dataclasses.replace(
        TINY, out=str(tmp_path), overwrite=True, timesteps=256, eval_every=0, checkpoint_every=0
    )
    train(config, progress=False)
    assert [p.name for p in checkpoints(run)] == ["checkpoint_256.safetensors"]
    assert json.loads((run / "evaluations.json").read_text()) == []
    assert not (run / "best_model.safetensors").exists()
    assert not list(run.glob(".tmp-*"))
    assert json.loads((run / "config.json").read_text())["timesteps"] == 256


def test_every_file_of_a_run_is_written_atomically(reference: Path) -> None:
    replaced = set((reference / "replaced.txt").read_text().splitlines())
    written = {str(p) for p in reference.rglob("*") if p.is_file() and p.name != "replaced.txt"}
    assert written and written <= replaced
    assert not [p for p in reference.rglob(".tmp-*")]


def test_checkpoints_load_without_unpickling(
    reference: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pickle

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("unpickling")

    import cloudpickle

    for module, name in (
        (pickle, "loads"),
        (pickle, "load"),
        (cloudpickle, "loads"),
        (torch, "load"),
    ):
        monkeypatch.setattr(module, name, refuse)
    path = latest_checkpoint(reference)
    assert path is not None
    state = Snapshot.read(path).unpack()
    assert state["model"]["counters"]["num_timesteps"] == 1024
    assert state["model"]["counters"]["_n_updates"] == 4  # 4 rollouts x 1 epoch


# --- the env state on its own --------------------------------------------------------------------


def test_env_state_round_trip_continues_identically() -> None:
    """With sensor noise (noise blocks and cursors) and autoresets, a restored env is the same."""
    short = dataclasses.replace(SCENARIOS["randomized"], name="short", episode_seconds=0.05)
    a = ResidualVectorEnv(3, short)
    a.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(7):  # crosses an autoreset (4 agent steps per episode)
        a.step(rng.uniform(-1, 1, (3, 2)))
    snapshot = Snapshot.pack(env_state(a))
    b = ResidualVectorEnv(3, short)
    set_env_state(b, snapshot.unpack())
    assert b.truths == a.truths
    for step in range(300):  # > NOISE_BLOCK control steps: the noise blocks refill
        actions = rng.uniform(-1, 1, (3, 2))
        obs_a, rew_a, term_a, trunc_a, _ = a.step(actions)
        obs_b, rew_b, term_b, trunc_b, _ = b.step(actions)
        np.testing.assert_array_equal(obs_a, obs_b, err_msg=str(step))
        np.testing.assert_array_equal(rew_a, rew_b)
        np.testing.assert_array_equal(term_a | trunc_a, term_b | trunc_b)
    np.testing.assert_array_equal(
        a.composer.base.estimates()["beta_a"], b.composer.base.estimates()["beta_a"]
    )


# --- SAC and TD3: replay buffer and RNGs ------------------------------------------------------


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_off_policy_resume_mid_training_equals_uninterrupted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algo: str
) -> None:
    """SAC/TD3 with their replay buffer, stopped after learning started (at 100 steps)."""
    config = dataclasses.replace(
        TINY,
        algo=algo,
        timesteps=160,
        batch_size=32,
        eval_every=0,
        checkpoint_every=0,
        out=str(tmp_path),
        run_name="ref",
    )
    train(config, progress=False)
    run = dataclasses.replace(config, run_name="cut")
    with monkeypatch.context() as mp:
        _interrupt_env_step(mp, 70)  # agent step 140, after learning started
        with pytest.raises(KeyboardInterrupt):
            train(run, progress=False)
    train(dataclasses.replace(run, resume=True), progress=False)
    wa = load_file(str(tmp_path / "ref" / "final_model.safetensors"))
    wb = load_file(str(tmp_path / "cut" / "final_model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    paths = [latest_checkpoint(tmp_path / name) for name in ("ref", "cut")]
    assert paths[0] is not None and paths[1] is not None
    (meta_a, ta), (meta_b, tb) = _state(paths[0]), _state(paths[1])
    assert meta_a["model"]["replay"]["pos"] == 80  # 160 steps / 2 arms, the buffer restored
    assert meta_a == meta_b
    assert all(torch.equal(ta[k], tb[k]) for k in ta)


def test_cli_resume_with_changed_settings_exits_2_with_one_line(
    reference: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dzarm.train.cli import main

    shutil.copytree(reference, tmp_path / "reference")
    argv = [
        "train",
        "--resume",
        "--out",
        str(tmp_path),
        "--run-name",
        "reference",
        "--timesteps",
        "2048",
        "--n-envs",
        "2",
        "--n-steps",
        "64",
        "--batch-size",
        "128",
        "--n-epochs",
        "1",
        "--eval-every",
        "384",
        "--eval-seconds",
        "2.5",
        "--eval-seeds",
        "1",
        "--eval-scenarios",
        "paper",
        "--checkpoint-every",
        "512",
    ]
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "n_steps (run: 128, now: 64)" in err[0] and "Traceback" not in err[0]
