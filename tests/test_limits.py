"""Every size a user gives has a limit, and every bad value is one line before any work.

Each case here was once a traceback, a late failure, unbounded work or silently accepted.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import dzarm.train  # noqa: F401  (registers the residual ids)
from dzarm.envs import ENV_ID, TRACK_ID
from dzarm.eval import speed as bench
from dzarm.train import benchmark as bm
from dzarm.train import sweep as sw
from dzarm.train.cli import MAX_SEEDS, main, parse_seeds, parse_sizes
from dzarm.train.config import TrainConfig
from dzarm.train.residual import MAX_ALPHA, ResidualConfig
from dzarm.train.residual_env import ResidualEnv, make_residual_env

RESIDUAL_ID = "dzarm/ResidualDeadZoneArm-v1"


def refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``dzarm ARGV``: it must exit 2 with one ``error:`` line; that line."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "error:" in lines[0], (code, err)
    return lines[0]


def one_line_value_error(fn: Any) -> str:
    with pytest.raises(ValueError) as info:
        fn()
    message = str(info.value)
    assert message and "\n" not in message
    return message


# --- sizes -----------------------------------------------------------------------------------


def test_a_huge_seed_range_is_refused_before_it_is_built() -> None:
    began = time.perf_counter()
    with pytest.raises(argparse.ArgumentTypeError, match=f"at most {MAX_SEEDS} seeds"):
        parse_seeds("0-100000000000")
    assert time.perf_counter() - began < 0.1
    assert len(parse_seeds(f"0-{MAX_SEEDS - 1}")) == MAX_SEEDS
    with pytest.raises(argparse.ArgumentTypeError, match="at most"):
        parse_seeds(f"0-{MAX_SEEDS - 1},{MAX_SEEDS}")


@pytest.mark.parametrize("text", ["+3", "1_0", "\u0663", "0-\u0663", " +1", "1e3", "9" * 20])
def test_seeds_are_ascii_digits_only(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="seeds"):
        parse_seeds(text)


def test_a_huge_grid_range_is_refused_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    began = time.perf_counter()
    line = refused(["sweep", "--grid", "seed=0-20000000", "--dry-run"], capsys)
    assert "at most 10000 cells" in line and time.perf_counter() - began < 5.0
    line = refused(["sweep", "--grid", "seed=0-99", "--grid", "n_envs=1-101", "--dry-run"], capsys)
    assert "100 x 101 = 10100 cells" in line


def test_bench_sizes_are_bounded_by_memory(capsys: pytest.CaptureFixture[str]) -> None:
    line = refused(["bench", "--sizes", "100000000"], capsys)
    assert f"[1, {bench.MAX_SIZE}]" in line and "2 GiB" in line
    assert bench.MAX_SIZE * bench.BYTES_PER_ARM <= bench.MEMORY_BUDGET
    assert parse_sizes(f"1,{bench.MAX_SIZE}") == [1, bench.MAX_SIZE]
    for text in ("+4", "1_6", ",".join(["1"] * (bench.MAX_SIZES + 1))):
        with pytest.raises(argparse.ArgumentTypeError, match="bad sizes"):
            parse_sizes(text)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["eval", "--rerun-decimate", "100000000000000000000"], "[1, 10000000]"),
        (["bench", "--steps", "10000001"], "[1, 1000000]"),
        (["bench", "--repeats", "1_0"], "[1, 100]"),
        (["sweep", "x", "--workers", "5000"], "[1, 4096]"),
        (["train", "--hold", "100001"], "hold must be in [1, 20000] control steps"),
        (["train", "--n-envs", "5000"], "n_envs must be an integer >= 1 and <= 4096"),
        (["train", "--timesteps", "+3"], "ASCII digits"),
        (["train", "--base", "oracle"], "'oracle' is PRIVILEGED"),
    ],
)
def test_a_size_beyond_its_limit_is_one_line(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert says in refused(argv, capsys)


def test_the_longest_hold_is_one_episode() -> None:
    assert TrainConfig(hold=20_000).hold == 20_000
    message = one_line_value_error(lambda: ResidualEnv("paper", ResidualConfig(hold=20_001)))
    assert "hold must be in [1, 20000]" in message


# --- the residual config ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"hold": True}, "hold must be an integer >= 1"),
        ({"hold": 2.0}, "hold must be an integer >= 1"),
        ({"hold": None}, "hold must be an integer >= 1"),
        ({"hold": 0}, "hold must be an integer >= 1"),
        ({"alpha": "12"}, "alpha must be 2 numbers in (0, 2000] [N m]"),
        ({"alpha": {1: 2, 3: 4}}, "alpha must be 2 numbers"),
        ({"alpha": (1e308, 1e308)}, "alpha[0] must be in (0, 2000] [N m]"),
        ({"alpha": None}, "alpha must be 2 numbers"),
        ({"alpha": (1.0, float("nan"))}, "alpha[1] must be in (0, 2000]"),
        ({"alpha": (1.0, 2.0, 3.0)}, "got 3 of them"),
        ({"base": 3}, "ResidualConfig.base must be a non-empty str, got 3"),
        ({"base": "nope"}, "unknown controller 'nope'"),
        ({"base": "oracle"}, "'oracle' is PRIVILEGED"),
        ({"error_scale": "1e-3"}, "error_scale must be > 0 and finite [rad]"),
    ],
)
def test_every_residual_field_is_checked_in_one_line(kwargs: dict[str, Any], says: str) -> None:
    message = one_line_value_error(lambda: ResidualConfig(**kwargs))
    assert says in message and message.count("ResidualConfig.") == 1, message
    made = one_line_value_error(lambda: gym.make(RESIDUAL_ID, **kwargs))  # the env's kwargs too
    assert says in made


def test_valid_residual_fields_keep_their_canonical_types() -> None:
    config = ResidualConfig(hold=np.int64(3), alpha=np.array([1, 2]), error_scale=1)
    assert (config.hold, config.alpha, config.error_scale) == (3, (1.0, 2.0), 1.0)
    assert type(config.hold) is int and ResidualConfig(alpha=(MAX_ALPHA, 1)).alpha[0] == MAX_ALPHA


def test_a_privileged_base_is_refused_when_the_env_is_made() -> None:
    assert "PRIVILEGED" in one_line_value_error(lambda: make_residual_env(base="oracle"))


# --- tracebacks that became one line ---------------------------------------------------------


@pytest.mark.parametrize("env_id", [ENV_ID, TRACK_ID, RESIDUAL_ID, "dzarm/DeadZoneArm-payload-v1"])
@pytest.mark.parametrize("mode", [3, b"x", 1.5, "nope"])
def test_gym_make_refuses_a_bad_render_mode_in_one_line(env_id: str, mode: Any) -> None:
    assert "render_mode must be" in one_line_value_error(lambda: gym.make(env_id, render_mode=mode))


@pytest.mark.parametrize("env_id", [ENV_ID, TRACK_ID])
def test_gymnasiums_render_wrappers_still_apply(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array_list")
    env.reset(seed=0)
    frames = env.render()
    assert isinstance(frames, list) and frames[0].shape[-1] == 3


@pytest.mark.parametrize(
    "text",
    ["train = 3\n", "grid = [1]\n", "evaluation = 2\n", "sweep = 'x'\n"],
)
def test_a_manifest_table_of_another_type_is_one_line(tmp_path: Path, text: str) -> None:
    path = tmp_path / "m.toml"
    path.write_text(text)
    raw = sw.read_manifest(path)
    with pytest.raises(sw.ManifestError, match="must be a table"):
        sw.check_manifest(sw.merge_flags(raw, ["seed=1"], [], None, str(path)), str(path))


@pytest.mark.parametrize("text", ["", "[sweep]\nname = 'x'\n", "[evaluation]\nseeds = [0]\n"])
def test_an_empty_manifest_does_not_start_a_default_run(
    tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "empty.toml"
    path.write_text(text)
    assert "no [train] or [grid] fields" in refused(["sweep", str(path), "--dry-run"], capsys)


PROTOCOL = Path(__file__).resolve().parents[1] / "benchmarks" / "track-v1.toml"


@pytest.mark.parametrize(
    ("old", "new", "says"),
    [
        ('fixed = ["case1"', 'fixed = 3\nunused = ["case1"', "unknown keys"),
        ("fixed = [", "fixed = 3\n#", "fixed must be a non-empty list of names, got 3"),
        ('env_id = "dzarm/DeadZoneArmTrack-v0"', 'env_id = "CartPole-v1"',
         "env_id must be one of 'dzarm/DeadZoneArmTrack-v0', got 'CartPole-v1'"),
        ("eval_seeds = [0, 1, 2, 3, 4]", "eval_seeds = [0, 1, 1]", "eval_seeds lists a seed twice"),
        ("eval_seeds = [0, 1, 2, 3, 4]", "eval_seeds = [0, true]", "eval_seeds[1] must be"),
        ("min_training_seeds = 5", "min_training_seeds = 5.0", "min_training_seeds must be"),
        ('name = "dzarm-track"', "name = 3", "name must be a non-empty str"),
        ('"paper", "test-payload"', '"paper", "paper"', "eval_scenarios lists a name twice"),
    ],
)  # fmt: skip
def test_a_bad_protocol_field_is_one_line(tmp_path: Path, old: str, new: str, says: str) -> None:
    text = PROTOCOL.read_text()
    assert old in text
    path = tmp_path / "p.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(bm.ProtocolError) as info:
        bm.read_protocol(path)
    assert says in str(info.value) and "\n" not in str(info.value)


def test_the_shipped_protocol_still_reads() -> None:
    protocol = bm.read_protocol(PROTOCOL)
    assert protocol.env_id == TRACK_ID and protocol.eval_seeds == (0, 1, 2, 3, 4)


def test_a_masked_action_is_refused_not_read_without_its_mask() -> None:
    masked = np.ma.array([1.0, 2.0], mask=[True, False])
    for env in (gym.make(ENV_ID), gym.make(RESIDUAL_ID)):
        env.reset(seed=0)
        assert "masked entries" in one_line_value_error(lambda e=env: e.step(masked))
        env.step(np.ma.array([0.0, 0.0]))  # nothing masked: a plain array


@pytest.mark.parametrize(
    ("kwargs", "says"),
    [
        ({"eval_seeds": {1: 2}}, "eval_seeds must be 1 to 1000 integers"),
        ({"eval_seeds": (1, 1)}, "eval_seeds lists a value twice"),
        ({"net_arch": (10**9,)}, "net_arch[0] must be an integer >= 1 and <= 4096"),
        ({"n_steps": 10**6, "n_envs": 100}, "n_steps * n_envs (the PPO rollout) must be at most"),
        ({"buffer_size": 10**8}, "buffer_size must be an integer >= 1 and <= 10000000"),
        ({"task": "track", "hold": 20_001}, "hold must be in [1, 20000]"),
        ({"eval_every": -1}, "eval_every must be an integer >= 0, got -1"),
        ({"checkpoint_every": 2.0}, "checkpoint_every must be an integer >= 0, got 2.0"),
        ({"gamma": "0.99"}, "gamma must be finite (an int or float), got '0.99'"),
        ({"learning_rate": True}, "learning_rate must be finite (an int or float), got True"),
        ({"tau": math.inf}, "tau must be finite, got inf"),
        ({"tensorboard": 1}, "tensorboard must be True or False, got 1"),
        ({"resume": "yes"}, "resume must be True or False, got 'yes'"),
    ],
)
def test_train_sizes_have_limits(kwargs: dict[str, Any], says: str) -> None:
    assert says in one_line_value_error(lambda: TrainConfig(**kwargs))


def test_the_track_env_holds_at_most_one_episode() -> None:
    message = one_line_value_error(lambda: gym.make(TRACK_ID, hold=20_001))
    assert "hold must be in [1, 20000] control steps" in message
    gym.make(TRACK_ID, hold=20_000).reset(seed=0)


def test_an_evaluation_beyond_the_memory_budget_is_refused_before_it_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    began = time.perf_counter()
    line = refused(["eval", "--seeds", "0-9999", "--out", str(tmp_path / "e")], capsys)
    assert "70000 episodes" in line and "above the 8 GiB" in line and "no traces" in line
    untraced = ["--no-plots", "--no-rerun", "--scenarios", "all"]
    line = refused(["eval", "--seeds", "0-9999", "--out", str(tmp_path / "e"), *untraced], capsys)
    assert "1400000 episodes" in line and "run fewer seeds" in line
    assert time.perf_counter() - began < 10.0
    from dzarm.eval.harness import check_memory

    check_memory(8, ["test-payload"] * 10, 5)  # the test set of the README fits


def test_the_help_states_each_limit(capsys: pytest.CaptureFixture[str]) -> None:
    from dzarm.eval.harness import MEMORY_BUDGET

    for argv, limits in (
        (["eval"], [f"at most {MAX_SEEDS}", f"{MEMORY_BUDGET // 2**30} GiB", "[1, 10000000]"]),
        (["bench"], [f"[1, {bench.MAX_SIZE}]", f"at most {bench.MAX_STEPS}"]),
        (["sweep"], [f"at most {sw.MAX_CELLS} cells"]),
        (["train"], ["hold", "at most 4096", "at most 10**7"]),
    ):
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert all(limit in text for limit in limits), (argv, limits)


@pytest.mark.parametrize(
    "env_id", ["dzarm/DeadZoneArm-v1", "dzarm/DeadZoneArmTrack-v0", "dzarm/ResidualDeadZoneArm-v1"]
)
def test_a_vector_env_beyond_the_arm_limit_is_one_line(env_id: str) -> None:
    from dzarm.envs.batch import MAX_ARMS

    with pytest.raises(ValueError, match=rf"^num_envs must be an integer >= 1 and <= {MAX_ARMS}"):
        gym.make_vec(env_id, num_envs=MAX_ARMS + 1, vectorization_mode="vector_entry_point")
