"""DeadZoneArmEnv: API checkers, registration, determinism, observation, actions, divergence."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from dzarm import envs
from dzarm.controllers import make_controller
from dzarm.envs import SCENARIOS, DeadZoneArmEnv, Reference, RewardParams, Truth, scenario_env_id
from dzarm.envs.batch import ArmBatch
from dzarm.envs.dynamics import dead_zone, tip_position
from dzarm.envs.registration import RemovedId

INFO_KEYS = {
    "time",
    "commanded_torque",
    "applied_torque",
    "tip",
    "reference_tip",
    "diverged",
    "truth",
}

# Warnings the checkers raise about deliberate design choices: the action is a physical torque
# in N m (not normalised to [-1, 1], float64), and the observation space is unbounded.
EXPECTED_CHECKER_WARNINGS = [
    r".*symmetric and normalized",
    r".*minimum value is -infinity",
    r".*maximum value is infinity",
    r".*action space has dtype float64",
]


@contextmanager
def only_expected_warnings() -> Iterator[None]:
    """Turn every warning into an error except the known design-choice ones."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for message in EXPECTED_CHECKER_WARNINGS:
            warnings.filterwarnings("ignore", message=message)
        yield


def rollout(
    env: gym.Env[Any, Any], seed: int, steps: int = 300, options: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Run a fixed, seeded open-loop torque sequence; return obs, rewards and infos."""
    obs, info = env.reset(seed=seed, options=options)
    actions = np.random.default_rng(1234).uniform(-4.0, 4.0, (steps, 2))
    all_obs, rewards, infos = [obs], [], [info]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        assert not terminated and not truncated
        all_obs.append(obs)
        rewards.append(reward)
        infos.append(info)
    return np.array(all_obs), np.array(rewards), infos


def assert_infos_equal(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert len(a) == len(b)
    for ia, ib in zip(a, b, strict=True):
        assert ia.keys() == ib.keys()
        for key in ia:
            if isinstance(ia[key], np.ndarray):
                assert np.array_equal(ia[key], ib[key]), key
            else:
                assert ia[key] == ib[key], key


# --- API checkers ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_gymnasium_env_checker(name: str) -> None:
    env = gym.make(scenario_env_id(name))
    with only_expected_warnings():
        # Unwrapped, but with its spec: the checker also re-makes it in every render mode.
        gym_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_sb3_env_checker(name: str) -> None:
    with only_expected_warnings():
        sb3_check_env(DeadZoneArmEnv(name), warn=True, skip_render_check=False)


def test_gymnasium_checker_on_wrapped_make() -> None:
    env = gym.make("dzarm/DeadZoneArm-v1", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the "wrapped env" advice; the checks still run
        gym_check_env(env)
    env.close()


# --- registration and the time limit ---------------------------------------------------------


@pytest.mark.parametrize(
    ("prelude", "env_id"),
    [("", "dzarm.envs:dzarm/DeadZoneArm-v1"), ("import dzarm.envs\n", "dzarm/DeadZoneArm-v1")],
)
def test_make_in_fresh_process(tmp_path: Any, prelude: str, env_id: str) -> None:
    """From another folder (no checkout on sys.path): the module prefix, or an import first."""
    code = (
        "import sys, gymnasium as gym\n"
        "assert not any(m.startswith('dzarm') for m in sys.modules)\n"
        f"{prelude}"
        f"env = gym.make({env_id!r})\n"
        "obs, info = env.reset(seed=0)\n"
        "assert obs.shape == (10,), obs.shape\n"
        "assert env.unwrapped.scenario.name == 'paper'\n"
        "assert 'envs' not in sys.modules and 'train' not in sys.modules\n"
        "print(env.spec.max_episode_steps)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.strip().splitlines()[-1]) == SCENARIOS["paper"].max_episode_steps


@pytest.mark.parametrize("old", ["dzarm/DeadZoneArm-v0", "dzarm/DeadZoneArm-long-v0"])
def test_v0_ids_are_not_registered_and_gymnasium_names_v1(old: str) -> None:
    """v1 changed the reward: no id keeps the v0 reward, and Gymnasium says what to use."""
    new = old.replace("-v0", "-v1")
    assert old not in gym.registry and new in gym.registry
    for make in (
        lambda: gym.make(old),
        lambda: gym.make_vec(old, num_envs=2, vectorization_mode="vector_entry_point"),
    ):
        with warnings.catch_warnings(record=True), pytest.raises(gym.error.DeprecatedEnv) as info:
            warnings.simplefilter("always")  # Gymnasium also warns "out of date"
            make()
        assert f"Please use `{new}` instead" in str(info.value)


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("DeadZoneArm-v0", "dzarm/DeadZoneArm-v1"),
        ("DeadZoneArm-long-v0", "dzarm/DeadZoneArm-long-v1"),
    ],
)
def test_removed_legacy_ids_raise_naming_the_new_id(old: str, new: str) -> None:
    """The un-namespaced ids of 0.1 build nothing (a v0 id must not get the v1 reward)."""
    for make in (
        lambda: gym.make(old),
        lambda: gym.make_vec(old, num_envs=2, vectorization_mode="vector_entry_point"),
    ):
        with pytest.raises(gym.error.DeprecatedEnv, match=re.escape(f"use {new!r}")) as info:
            make()
        assert "\n" not in str(info.value) and "reward" in str(info.value)


def test_every_id_is_namespaced_at_its_version_or_a_removed_alias() -> None:
    """The ids whose reward changed are at v1; the Track task was born under the new reward."""
    ours = [s for s in gym.registry.values() if "DeadZoneArm" in s.id]
    assert {s.namespace for s in ours} == {"dzarm", None}
    for spec in ours:
        if spec.namespace is None:
            assert isinstance(spec.entry_point, RemovedId), spec.id
            assert spec.version == 0 and spec.entry_point.new in gym.registry
        else:
            assert spec.version == (0 if spec.name == "DeadZoneArmTrack" else 1), spec.id


def test_make_default_id_with_scenario_kwarg() -> None:
    env = gym.make("dzarm/DeadZoneArm-v1", scenario="payload")
    _, info = env.reset(seed=0)
    assert env.unwrapped.scenario.name == "payload"  # type: ignore[attr-defined]
    assert info["truth"].payload == 1.0
    assert env.spec is not None
    assert env.spec.max_episode_steps == SCENARIOS["paper"].max_episode_steps == 20_000
    env.close()


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_ids_have_matching_time_limit(name: str) -> None:
    spec = gym.spec(scenario_env_id(name))
    assert spec.id == f"dzarm/DeadZoneArm-{name}-v1"
    assert spec.max_episode_steps is None  # the env ends its episodes itself, in seconds
    assert spec.kwargs["scenario"] == name
    env = gym.make(spec.id)
    assert env.unwrapped.scenario.name == name  # type: ignore[attr-defined]
    assert env.spec is not None and env.spec.max_episode_steps == SCENARIOS[name].max_episode_steps
    env.close()


def test_long_scenario_time_limit() -> None:
    env = gym.make(scenario_env_id("long"))
    assert env.spec is not None and env.spec.max_episode_steps == 120_000


def _run_to_truncation(env: gym.Env[Any, Any], limit: int) -> None:
    env.reset(seed=0)
    for k in range(1, limit + 1):
        _, reward, terminated, truncated, info = env.step(np.zeros(2))
        assert np.isfinite(reward)
        assert terminated is False
        assert truncated is (k == limit), k
    assert info["time"] == pytest.approx(limit * env.unwrapped.dt)  # type: ignore[attr-defined]


@pytest.mark.parametrize("env_id", ["dzarm/DeadZoneArm-v1", "dzarm/DeadZoneArm-paper-v1"])
def test_time_limit_truncates_exactly(env_id: str) -> None:
    env = gym.make(env_id, max_episode_steps=50)
    _run_to_truncation(env, 50)
    env.close()


def test_time_limit_of_short_custom_scenario() -> None:
    short = replace(SCENARIOS["paper"], name="short", episode_seconds=0.0125)
    assert short.max_episode_steps == 25
    env = gym.make(
        "dzarm/DeadZoneArm-v1", scenario=short, max_episode_steps=short.max_episode_steps
    )
    _run_to_truncation(env, 25)
    env.close()


# --- determinism and seeding -----------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "randomized", "sensor-noise", "test-mixed"])
def test_same_seed_gives_identical_rollouts(name: str) -> None:
    obs_a, rew_a, info_a = rollout(DeadZoneArmEnv(name), seed=7)
    obs_b, rew_b, info_b = rollout(DeadZoneArmEnv(name), seed=7)
    assert np.array_equal(obs_a, obs_b)
    assert np.array_equal(rew_a, rew_b)
    assert_infos_equal(info_a, info_b)
    # Re-seeding the same env instance reproduces it too.
    env = DeadZoneArmEnv(name)
    rollout(env, seed=3, steps=20)
    obs_c, rew_c, info_c = rollout(env, seed=7)
    assert np.array_equal(obs_a, obs_c)
    assert np.array_equal(rew_a, rew_c)
    assert_infos_equal(info_a, info_c)


def test_different_seeds_differ_for_randomized() -> None:
    obs_a, rew_a, info_a = rollout(DeadZoneArmEnv("randomized"), seed=1, steps=50)
    obs_b, rew_b, info_b = rollout(DeadZoneArmEnv("randomized"), seed=2, steps=50)
    assert info_a[0]["truth"] != info_b[0]["truth"]
    assert not np.array_equal(obs_a[0], obs_b[0])  # the initial offsets differ
    assert not np.array_equal(rew_a, rew_b)


def test_unseeded_reset_continues_the_stream() -> None:
    env = DeadZoneArmEnv("randomized")
    _, first = env.reset(seed=5)
    _, second = env.reset()
    assert first["truth"] != second["truth"]
    _, again = env.reset(seed=5)
    assert again["truth"] == first["truth"]


def test_same_seed_on_different_scenarios_draws_different_episodes() -> None:
    """The seed is salted by the scenario name, so identical families still differ."""
    randomized = SCENARIOS["randomized"]
    twin = replace(randomized, name="randomized-twin")
    _, info_a = DeadZoneArmEnv(randomized).reset(seed=11)
    _, info_b = DeadZoneArmEnv(twin).reset(seed=11)
    assert info_a["truth"] != info_b["truth"]
    assert randomized.seed_salt != twin.seed_salt
    # The documented stream: SeedSequence(seed, spawn_key=(crc32(name),)).
    for scenario, info in ((randomized, info_a), (twin, info_b)):
        sequence = np.random.SeedSequence(11, spawn_key=(scenario.seed_salt,))
        spec = scenario.sample(np.random.Generator(np.random.PCG64(sequence)))
        assert spec.truth == info["truth"]


def test_held_out_and_training_draws_differ_for_same_seed() -> None:
    _, train = DeadZoneArmEnv("randomized").reset(seed=0)
    _, test = DeadZoneArmEnv("test-mixed").reset(seed=0)
    assert train["truth"].payload != test["truth"].payload


# --- observation -----------------------------------------------------------------------------


def _check_reference_entries(obs: np.ndarray, t: float) -> None:
    qd, dqd, ddqd = Reference()(t)
    np.testing.assert_allclose(obs[4:6], qd, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(obs[6:8], dqd, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(obs[8:10], ddqd, rtol=1e-14, atol=1e-13)


def test_observation_layout_without_noise() -> None:
    env = DeadZoneArmEnv("paper")
    obs, info = env.reset(seed=0)
    assert obs.shape == (10,) and obs.dtype == np.float64
    assert env.observation_space.contains(obs)
    assert info["time"] == 0.0
    assert np.array_equal(obs[:4], env.state)
    _check_reference_entries(obs, 0.0)
    rng = np.random.default_rng(0)
    for _ in range(400):
        obs, _, _, _, info = env.step(rng.uniform(-3, 3, 2))
        assert np.array_equal(obs[:4], env.state)
        assert info["time"] == env.time
        _check_reference_entries(obs, info["time"])
    assert info["time"] == pytest.approx(400 * 5e-4)


def test_observation_with_sensor_noise() -> None:
    env = DeadZoneArmEnv("sensor-noise")
    obs, info = env.reset(seed=0)
    _check_reference_entries(obs, 0.0)
    assert not np.array_equal(obs[:4], env.state)
    errors = [obs[:4] - env.state]
    for _ in range(2000):
        obs, _, _, _, info = env.step(np.zeros(2))
        _check_reference_entries(obs, info["time"])
        errors.append(obs[:4] - env.state)
    err = np.array(errors)
    std = err.std(axis=0)
    noise = SCENARIOS["sensor-noise"].noise
    np.testing.assert_allclose(std[:2], noise.theta_std, rtol=0.1)
    np.testing.assert_allclose(std[2:], noise.dtheta_std, rtol=0.1)
    assert np.abs(err.mean(axis=0)).max() < 4 * std.max() / np.sqrt(len(err))
    # The tip in info is the true one, not the measured one.
    np.testing.assert_allclose(info["tip"], tip_position(env.state[:2]), atol=1e-15)


def test_noise_free_episode_after_a_noisy_one_has_exact_obs() -> None:
    env = DeadZoneArmEnv("sensor-noise")
    env.reset(seed=0)
    env.step(np.zeros(2))
    obs, _ = env.reset(seed=0, options={"scenario": "paper"})
    assert np.array_equal(obs[:4], env.state)
    obs, *_ = env.step(np.zeros(2))
    assert np.array_equal(obs[:4], env.state)


def test_observation_hides_the_true_plant() -> None:
    obs_paper, info_paper = DeadZoneArmEnv("paper").reset(seed=0)
    env = DeadZoneArmEnv("payload")
    obs_payload, info_payload = env.reset(seed=0)
    assert np.array_equal(obs_paper, obs_payload)
    assert info_paper["truth"] != info_payload["truth"]
    assert not np.allclose(info_paper["truth"].beta, info_payload["truth"].beta)
    assert info_payload["truth"] == env.truth
    # The plants do differ: the same torque moves them differently.
    a = DeadZoneArmEnv("paper")
    a.reset(seed=0)
    after_paper, *_ = a.step(np.array([8.0, 3.0]))
    after_payload, *_ = env.step(np.array([8.0, 3.0]))
    assert not np.array_equal(after_paper[:4], after_payload[:4])


def test_initial_state_rules() -> None:
    qd, dqd, _ = Reference()(0.0)
    obs, _ = DeadZoneArmEnv("paper").reset(seed=0)
    np.testing.assert_array_equal(obs[:4], np.concatenate([qd, dqd]))
    obs, _ = DeadZoneArmEnv("paper-rest").reset(seed=0)
    np.testing.assert_array_equal(obs[:4], np.concatenate([qd, [0.0, 0.0]]))


# --- actions ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "paper-rest", "wide-deadzone", "weak-actuator"])
def test_out_of_range_action_saturates(name: str) -> None:
    env = DeadZoneArmEnv(name)
    _, info = env.reset(seed=0)
    high = env.action_space.high
    np.testing.assert_array_equal(high, SCENARIOS[name].torque_limit)
    _, reward, _, _, info = env.step(np.array([3.0, -3.0]) * high)
    expected = np.array([high[0], -high[1]])
    np.testing.assert_array_equal(info["commanded_torque"], expected)
    np.testing.assert_array_equal(
        info["applied_torque"], dead_zone(expected, info["truth"].deadzone)
    )
    assert np.isfinite(reward)


@pytest.mark.parametrize("name", ["paper", "wide-deadzone", "weak-actuator"])
def test_in_range_action_goes_through_the_dead_zone(name: str) -> None:
    env = DeadZoneArmEnv(name)
    _, info = env.reset(seed=0)
    dz = info["truth"].deadzone
    for tau in ([0.5, 0.2], [2.5, -0.7], [-3.0, 0.9], [1.0, -0.1]):
        _, _, _, _, info = env.step(tau)  # a plain list is accepted
        np.testing.assert_array_equal(info["commanded_torque"], tau)
        np.testing.assert_array_equal(info["applied_torque"], dead_zone(np.array(tau), dz))
    # Inside the paper's dead-zone nothing reaches the links.
    _, _, _, _, info = env.step([0.5, 0.2])
    if name == "paper":
        np.testing.assert_array_equal(info["applied_torque"], [0.0, 0.0])


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([np.nan, 0.0]), r"action must be finite"),
        (np.array([0.0, np.inf]), r"action must be finite"),
        (np.array([-np.inf, 1.0]), r"action must be finite"),
        (np.zeros(3), r"action must have shape \(2,\)"),
        (np.zeros((1, 2)), r"action must have shape \(2,\)"),
        (1.0, r"action must have shape \(2,\)"),
    ],
)
def test_invalid_action_raises(action: Any, match: str) -> None:
    env = DeadZoneArmEnv("paper")
    env.reset(seed=0)
    state = env.state
    with pytest.raises(ValueError, match=match):
        env.step(action)
    assert np.array_equal(env.state, state)  # nothing was applied
    assert env.time == 0.0


def test_step_before_reset_raises() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        DeadZoneArmEnv("paper").step(np.zeros(2))


# --- divergence ------------------------------------------------------------------------------


@pytest.mark.parametrize("x0", [[0.0, 0.0, 100.0, 0.0], [0.0, 0.0, 0.0, -60.0], [7.0, 0, 0, 0]])
def test_divergence_from_initial_state_terminates(x0: list[float]) -> None:
    env = gym.make("dzarm/DeadZoneArm-paper-v1")
    obs, _ = env.reset(seed=0, options={"initial_state": x0})
    np.testing.assert_array_equal(obs[:4], x0)
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated is True and truncated is False
    assert info["diverged"] is True
    assert 0.0 <= reward < 1.0
    env.close()


def test_divergence_under_saturated_torque_is_flagged_not_raised() -> None:
    env = DeadZoneArmEnv("paper")
    _, info = env.reset(seed=0)
    assert info["diverged"] is False
    push = env.action_space.high
    steps_to_divergence = None
    for k in range(1, 2001):
        _, reward, terminated, _, info = env.step(push)
        assert np.isfinite(reward)
        assert info["diverged"] is terminated
        if terminated:
            steps_to_divergence = k
            break
    assert steps_to_divergence is not None
    # Stepping on past divergence (thousands of rad off) still raises nothing; the reward stays
    # in [0, 1] (0 for a non-finite state: test_reward_is_in_the_unit_interval_and_zero_...).
    for _ in range(3000):
        _, reward, terminated, _, info = env.step(push)
        assert 0.0 <= reward <= 1.0
        assert terminated and info["diverged"]
    assert np.abs(env.state[:2]).max() > 100.0 and reward < 1e-6


# --- info, reset options, rendering, reward --------------------------------------------------


def test_info_keys_and_types() -> None:
    env = DeadZoneArmEnv("disturbance")
    _, info = env.reset(seed=0)
    for k in range(2):
        if k:
            info = env.step(np.array([3.0, 1.0]))[4]
        assert set(info) >= INFO_KEYS
        assert isinstance(info["time"], float)
        assert isinstance(info["diverged"], bool)
        assert isinstance(info["truth"], Truth)
        for key in ("commanded_torque", "applied_torque", "tip", "reference_tip"):
            assert info[key].shape == (2,), key
        qd, _, _ = Reference()(info["time"])
        np.testing.assert_allclose(info["reference_tip"], tip_position(qd), atol=1e-15)
        np.testing.assert_allclose(info["tip"], tip_position(env.state[:2]), atol=1e-15)


def test_returned_arrays_are_copies() -> None:
    env = DeadZoneArmEnv("paper")
    obs0, info0 = env.reset(seed=0)
    saved = obs0.copy(), info0["tip"].copy()
    env.step(np.array([5.0, 2.0]))
    assert np.array_equal(obs0, saved[0]) and np.array_equal(info0["tip"], saved[1])


def test_reset_option_switches_scenario() -> None:
    env = DeadZoneArmEnv("paper")
    _, info = env.reset(seed=0, options={"scenario": "wide-deadzone"})
    assert env.scenario.name == "wide-deadzone"
    np.testing.assert_allclose(info["truth"].deadzone.b_r, [3.0, 0.75])
    np.testing.assert_allclose(info["truth"].deadzone.b_l, [-3.0, -0.75])
    _, _, _, _, info = env.step([2.5, 0.6])  # inside the wide dead-zone: nothing applied
    np.testing.assert_array_equal(info["applied_torque"], [0.0, 0.0])
    _, info = env.reset(seed=0, options={"scenario": "paper"})
    assert info["truth"].deadzone == envs.PAPER_DEADZONE


def test_reset_option_scenario_keeps_the_action_space() -> None:
    env = DeadZoneArmEnv("paper")
    with pytest.raises(ValueError, match="torque limit"):
        env.reset(options={"scenario": "paper-rest"})
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        env.reset(options={"scenario": "nope"})


def test_reset_option_keeps_control_period() -> None:
    env = DeadZoneArmEnv("paper", control_period=2.5e-4, substeps=2)
    env.reset(seed=0, options={"scenario": "payload"})
    assert env.scenario.time.control_period == 2.5e-4 and env.scenario.time.substeps == 2
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["time"] == 2.5e-4


def test_unknown_reset_option_raises() -> None:
    env = DeadZoneArmEnv("paper")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['bogus'\]"):
        env.reset(seed=0, options={"bogus": 1})


@pytest.mark.parametrize(
    "x0", [[0.0, 0.0, 1.0], [0.0, 0.0, np.nan, 0.0], [np.inf, 0, 0, 0], [[0, 0, 0, 0]], 1.0]
)
def test_bad_initial_state_raises(x0: Any) -> None:
    env = DeadZoneArmEnv("paper")
    with pytest.raises(ValueError, match=r"options\['initial_state'\] must be 4 finite values"):
        env.reset(seed=0, options={"initial_state": x0})


def test_non_numeric_initial_state_raises() -> None:
    with pytest.raises(ValueError):
        DeadZoneArmEnv("paper").reset(seed=0, options={"initial_state": ["a", "b", "c", "d"]})


def test_control_period_argument() -> None:
    env = DeadZoneArmEnv("paper", control_period=1e-3)
    assert env.dt == 1e-3
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    assert info["time"] == 1e-3
    with pytest.raises(ValueError, match=r"TimeParams\.control_period must be > 0"):
        DeadZoneArmEnv("paper", control_period=0.0)


def test_render_rgb_array_changes_as_the_arm_moves() -> None:
    env = DeadZoneArmEnv("paper", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray)
    assert first.dtype == np.uint8 and first.shape == (400, 400, 3)
    for _ in range(200):
        env.step(np.array([10.0, 3.0]))
    second = env.render()
    assert second is not None and second.shape == (400, 400, 3)
    assert not np.array_equal(first, second)
    assert (first != second).any(axis=-1).sum() > 100  # a visible change, not one pixel


def test_render_through_make() -> None:
    env = gym.make("dzarm/DeadZoneArm-v1", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.shape == (400, 400, 3)
    env.close()


@pytest.mark.parametrize("mode", ["human", "rgb", "ansi"])
def test_invalid_render_mode_raises(mode: str) -> None:
    with pytest.raises(ValueError, match="render_mode must be one of"):
        DeadZoneArmEnv("paper", render_mode=mode)


def test_render_without_mode_warns_and_returns_none() -> None:
    env = DeadZoneArmEnv("paper")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def expected_reward(e: np.ndarray, tau: np.ndarray, params: RewardParams | None = None) -> float:
    """The reward of docs/model.md §7, computed apart from the kernel (numpy, plain order)."""
    p = params or RewardParams()
    e_sq = float(np.mean(np.square(e)))
    u_sq = float(np.mean(np.square(np.asarray(tau) / p.torque_scale)))
    tolerance = np.mean([1.0 / (1.0 + e_sq / s**2) for s in p.error_scales])
    r = float(tolerance * (1.0 - p.torque_weight * min(1.0, u_sq)))
    return r if r >= 0.0 else 0.0  # NaN: 0


def true_error(env: DeadZoneArmEnv, t: float) -> np.ndarray:
    return env.state[:2] - Reference()(t)[0]


@pytest.mark.parametrize("name", ["paper", "payload", "disturbance"])
def test_reward_formula(name: str) -> None:
    """Against the formula on the true state and the saturated command; torques up to 30 N m
    cross the torque factor's clamp (u^2 = 1 at 20 N m on both joints)."""
    env = DeadZoneArmEnv(name)
    env.reset(seed=0, options={"initial_state": [0.002, -0.001, 3.5, -7.0]})
    rng = np.random.default_rng(5)
    clamped = 0
    for _ in range(40):
        action = rng.uniform(-30, 30, 2)
        _, reward, _, _, info = env.step(action)
        tau = info["commanded_torque"]
        clamped += np.mean((tau / 20.0) ** 2) >= 1.0
        expected = expected_reward(true_error(env, info["time"]), tau)
        assert reward == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert 0 < clamped < 40


def _one_step_rewards(x0s: list[np.ndarray], tau: np.ndarray, **kwargs: Any) -> np.ndarray:
    """The reward of one step from each initial state, (N,), and their true errors, (N, 2)."""
    n = len(x0s)
    sim = ArmBatch(n, SCENARIOS["paper"], **kwargs)
    for i, x0 in enumerate(x0s):
        sim.restart([i], [0] * n, tuple(float(v) for v in x0))
    sim.step(np.tile(np.asarray(tau, dtype=float), (n, 1)))
    return sim.reward.copy(), sim.state[:, :2] - sim.obs[:, 4:6]


def test_reward_defaults_and_one_on_the_reference_without_torque() -> None:
    params = RewardParams()
    assert params.error_scales == (1e-4, 1e-3, 1e-2, 1e-1)
    assert (params.torque_scale, params.torque_weight) == (20.0, 0.1)
    assert expected_reward(np.zeros(2), np.zeros(2)) == 1.0
    qd, dqd, _ = Reference()(0.0)
    (r,), (e,) = _one_step_rewards([np.concatenate([qd, dqd])], np.zeros(2))
    assert np.abs(e).max() < 1e-5 and 0.999 < r <= 1.0  # coasting on the reference for 0.5 ms


def test_reward_decreases_monotonically_with_the_error() -> None:
    """From 1 urad to 3 rad, both joints off: sorted by the true error after the step, the
    rewards fall strictly; every one is in (0, 1]."""
    qd, dqd, _ = Reference()(0.0)
    sizes = np.geomspace(1e-6, 3.0, 40)
    x0s = [np.concatenate([qd + np.array([e, -e]), dqd]) for e in sizes]
    rewards, errors = _one_step_rewards(x0s, np.zeros(2))
    order = np.argsort(np.mean(errors**2, axis=1))
    assert np.all(np.diff(rewards[order]) < 0.0)
    assert np.all((rewards > 0.0) & (rewards <= 1.0))
    for r, e in zip(rewards, errors, strict=True):
        assert r == pytest.approx(expected_reward(e, np.zeros(2)), rel=1e-12)


def test_reward_is_in_the_unit_interval_and_zero_for_non_finite_states() -> None:
    rng = np.random.default_rng(11)
    x0s = [np.concatenate([rng.uniform(-6, 6, 2), rng.uniform(-49, 49, 2)]) for _ in range(50)]
    for tau in (np.zeros(2), np.array([1000.0, -1000.0]), rng.uniform(-50, 50, 2)):
        rewards, _ = _one_step_rewards(x0s, tau)
        assert np.all((rewards >= 0.0) & (rewards <= 1.0))
    sim = ArmBatch(3, SCENARIOS["paper"])
    sim.restart(np.arange(3), [0, 1, 2])
    sim.state[0] = [np.nan, 0.0, 0.0, 0.0]
    sim.state[1] = [0.0, np.inf, 0.0, 0.0]
    sim.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(sim.reward[:2], 0.0)
    np.testing.assert_array_equal(sim.diverged, [True, True, False])
    assert 0.0 < sim.reward[2] <= 1.0


def test_torque_factor() -> None:
    """With a tolerance that ignores the error (s = 1 km), r = 1 - w min(1, u^2) of the
    commanded (saturated) torque."""
    qd, dqd, _ = Reference()(0.0)
    x0 = np.concatenate([qd, dqd])
    wide = (1e3,)
    for tau in ([0.0, 0.0], [10.0, 0.0], [20.0, -20.0], [5.0, 25.0], [40.0, 0.0], [2e3, 0.0]):
        commanded = np.clip(tau, -1000.0, 1000.0)
        u_sq = np.mean((commanded / 20.0) ** 2)
        for weight in (0.0, 0.1, 1.0):
            (r,), _ = _one_step_rewards(
                [x0], np.array(tau), reward=RewardParams(error_scales=wide, torque_weight=weight)
            )
            assert r == pytest.approx(1.0 - weight * min(1.0, u_sq), rel=1e-9, abs=1e-12), tau
    (r,), _ = _one_step_rewards([x0], np.array([40.0, 0.0]), reward=RewardParams(wide, 20.0, 1.0))
    assert r == 0.0  # the full weight at the clamp: nothing left


def test_custom_reward_params() -> None:
    params = RewardParams(error_scales=(1e-2,), torque_weight=0.0)
    env = DeadZoneArmEnv("paper", reward=params)
    env.reset(seed=0, options={"initial_state": [0.01, 0.0, 3.6, -7.2]})
    _, reward, _, _, info = env.step(np.array([50.0, 0.0]))
    e = true_error(env, info["time"])
    assert reward == pytest.approx(1.0 / (1.0 + np.mean(e**2) / 1e-2**2), rel=1e-12)
    assert reward == pytest.approx(expected_reward(e, info["commanded_torque"], params), rel=1e-12)


def test_model_md_reward_table_is_the_formula() -> None:
    """docs/model.md §7 tabulates r(e) with no torque; each entry is the formula's value."""
    text = (Path(__file__).resolve().parent.parent / "docs" / "model.md").read_text()
    section = text.split("\n## 7.", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| ([0-9.]+) (mrad|rad) \| ([0-9.]+) \|", section, flags=re.M)
    assert len(rows) == 7, rows
    for size, unit, value in rows:
        e = float(size) * (1e-3 if unit == "mrad" else 1.0)
        expected = expected_reward(np.array([e, e]), np.zeros(2))
        assert float(value) == pytest.approx(expected, abs=0.5 * 10 ** -len(value.split(".")[1]))


def test_a_crash_never_beats_tracking() -> None:
    """hinf-proj over a 10 s paper episode against the arm driven to diverge: each step earns
    at most 1, so a crash after k steps earns at most k; tracking earns more than any episode
    that ends before its last 40 %, and every one of its steps earns > 0, so ending it early
    at any step would lose."""
    from dzarm.eval.harness import run_episode

    tracking = run_episode("hinf-proj", "paper", 0)
    steps = SCENARIOS["paper"].max_episode_steps
    assert not tracking.metrics.diverged and len(tracking.reward) == steps
    assert np.all(tracking.reward > 0.0)
    tracking_return = float(np.sum(tracking.reward))
    assert tracking_return > 0.6 * steps

    env = DeadZoneArmEnv("paper")
    env.reset(seed=0)
    crash_return, crash_steps, terminated = 0.0, 0, False
    while not terminated:
        _, reward, terminated, truncated, _ = env.step(env.action_space.high)
        crash_return += reward
        crash_steps += 1
        assert not truncated
    assert crash_steps < steps // 10
    assert crash_return <= crash_steps < tracking_return


# --- issue "Nothing lost, nothing run blindly": kwargs, seeds, options, the time limit ---------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"control_period": "0.001"}, "control_period"),  # a string is refused, not parsed
        ({"control_period": True}, "control_period"),
        ({"control_period": np.array([1e-3])}, "control_period"),
        ({"control_period": math.nan}, "control_period"),
        ({"control_period": -1e-3}, "control_period"),
        ({"control_period": 100.0}, "control_period"),  # no control step in 10 s
        ({"substeps": 2.0}, "substeps"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": True}, "substeps"),
        ({"substeps": "2"}, "substeps"),
        ({"reward": "bogus"}, "reward"),
        ({"reward": {"error_scales": (1e-3,)}}, "reward"),
        ({"scenario": 5}, "scenario"),
        ({"scenario": None}, "scenario"),
        ({"render_mode": 5}, "render_mode"),
        ({"render_mode": ["rgb_array"]}, "render_mode"),
    ],
)
def test_env_kwargs_raise_one_line_value_errors_naming_the_field(
    kwargs: dict[str, Any], field: str
) -> None:
    with pytest.raises(ValueError) as excinfo:
        DeadZoneArmEnv(**kwargs)
    message = str(excinfo.value)
    assert "\n" not in message and field in message, message
    if field != "render_mode":  # gym.make itself calls str methods on render_mode first
        with pytest.raises(ValueError, match=field):  # the same through gym.make
            gym.make("dzarm/DeadZoneArm-v1", **kwargs)


def test_env_accepts_numpy_numbers_and_ints_for_timing() -> None:
    env = DeadZoneArmEnv(control_period=np.float64(1e-3), substeps=np.int64(2))
    assert env.dt == 1e-3 and type(env.dt) is float
    assert env.scenario.time.substeps == 2 and type(env.scenario.time.substeps) is int
    assert DeadZoneArmEnv(control_period=1).max_episode_steps == 10  # 1 s periods, 10 s


@pytest.mark.parametrize("name", ["paper", "long"])
def test_control_period_override_truncates_at_the_scenario_seconds(name: str) -> None:
    """1 ms on a 10 s scenario is 10,000 steps, not the 20,000 of the default period."""
    env = gym.make(scenario_env_id(name), control_period=1e-3)
    steps = round(SCENARIOS[name].episode_seconds / 1e-3)
    assert env.spec is not None and env.spec.max_episode_steps == steps
    assert env.unwrapped.max_episode_steps == steps  # type: ignore[attr-defined]
    if name == "paper":  # case 1 runs at 1 kHz (README, docs/model.md §4 facts)
        controller = make_controller("case1", 1e-3)
        obs, _ = env.reset(seed=0)
        for k in range(1, steps + 1):
            obs, _, terminated, truncated, info = env.step(controller.act(obs))
            assert terminated is False and truncated is (k == steps), k
        assert info["time"] == pytest.approx(SCENARIOS[name].episode_seconds)
    env.close()


def test_default_id_with_a_scenario_kwarg_gets_that_scenario_length() -> None:
    env = gym.make("dzarm/DeadZoneArm-v1", scenario="long")
    assert env.spec is not None and env.spec.max_episode_steps == 120_000
    short = replace(SCENARIOS["paper"], name="short", episode_seconds=0.005)
    env = gym.make("dzarm/DeadZoneArm-v1", scenario=short)
    assert env.spec is not None and env.spec.max_episode_steps == 10
    _run_to_truncation(env, 10)


def test_reset_option_scenario_gives_that_scenario_length() -> None:
    env = gym.make("dzarm/DeadZoneArm-v1")
    env.reset(seed=0, options={"scenario": "long"})
    assert env.unwrapped.max_episode_steps == 120_000  # type: ignore[attr-defined]
    assert env.unwrapped.spec is not None and env.unwrapped.spec.max_episode_steps == 120_000
    short = replace(SCENARIOS["paper"], name="short", episode_seconds=0.004)
    env.reset(seed=0, options={"scenario": short})
    for k in range(1, 9):
        *_, truncated, _ = env.step(np.zeros(2))
        assert truncated is (k >= 8), k
    env.reset(seed=0, options={"scenario": "paper"})
    assert env.unwrapped.max_episode_steps == 20_000  # type: ignore[attr-defined]


def test_make_max_episode_steps_still_shortens_and_is_the_spec() -> None:
    env = gym.make("dzarm/DeadZoneArm-v1", control_period=1e-3, max_episode_steps=7)
    assert env.spec is not None and env.spec.max_episode_steps == 7
    _run_to_truncation(env, 7)
    env = gym.make("dzarm/DeadZoneArm-v1", max_episode_steps=-1)  # Gymnasium's "no TimeLimit"
    assert env.spec is not None and env.spec.max_episode_steps == 20_000  # the env's own


def test_divergence_on_the_last_step_is_terminated_and_truncated() -> None:
    """As under Gymnasium's TimeLimit: both flags when the arm diverges on the last step."""
    env = DeadZoneArmEnv("paper")
    env.reset(seed=0, options={"initial_state": [0.0, 0.0, 49.0, 0.0]})
    steps = 0
    while True:
        steps += 1
        *_, terminated, _, _ = env.step(env.action_space.high)
        if terminated:
            break
    short = replace(SCENARIOS["paper"], name="short", episode_seconds=steps * 5e-4)
    for make in (
        lambda: DeadZoneArmEnv(short),
        lambda: gym.make("dzarm/DeadZoneArm-v1", scenario=short),
    ):
        env = make()
        env.reset(seed=0, options={"initial_state": [0.0, 0.0, 49.0, 0.0]})
        for k in range(1, steps + 1):
            *_, terminated, truncated, _ = env.step(np.array([1000.0, 1000.0]))
            assert (terminated, truncated) == ((True, True) if k == steps else (False, False))


@pytest.mark.parametrize("seed", [1.5, True, np.bool_(True), -1, "3", [3], 3.0])
def test_bad_reset_seed_raises_value_error_and_changes_nothing(seed: Any) -> None:
    env = DeadZoneArmEnv("randomized")
    _obs, _info = env.reset(seed=4)
    env.step(np.ones(2))
    state, truth = env.state, env.truth
    with pytest.raises(ValueError, match=r"reset\(seed=...\) must be None or an integer >= 0"):
        env.reset(seed=seed)
    assert np.array_equal(env.state, state) and env.truth == truth


def test_numpy_integer_reset_seed_is_the_int_seed() -> None:
    a, _ = DeadZoneArmEnv("randomized").reset(seed=np.int64(9))
    b, _ = DeadZoneArmEnv("randomized").reset(seed=9)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "options",
    [
        {"scenario": "payload", "initial_state": [0.0, 0.0, np.nan, 0.0]},
        {"scenario": "payload", "bogus": 1},
        {"scenario": "nope"},
        "scenario=payload",
        [("scenario", "payload")],
    ],
)
def test_bad_reset_options_leave_the_env_as_it_was(options: Any) -> None:
    env = DeadZoneArmEnv("paper")
    env.reset(seed=0)
    env.step(np.ones(2))
    state = env.state
    with pytest.raises(ValueError):
        env.reset(seed=1, options=options)
    assert env.scenario.name == "paper" and np.array_equal(env.state, state)
    env.step(np.ones(2))  # still a live episode


@pytest.mark.parametrize(
    "action",
    [
        ["1.0", "2.0"],
        np.array([1 + 1j, 0]),
        np.array([True, False]),
        [None, 1.0],
        [[1.0], [2.0, 3.0]],
    ],
)
def test_non_numeric_action_raises_value_error(action: Any) -> None:
    env = DeadZoneArmEnv("paper")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must"):
        env.step(action)
    assert env.time == 0.0


def _rollout(env: Any, steps: int) -> list[Any]:
    """Outputs of ``steps`` steps (resetting when an episode ends) and one unseeded reset."""
    out: list[Any] = []
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(np.array([np.sin(k), 2.0]))
        out += [obs, reward, terminated, truncated, info["tip"], info["applied_torque"]]
        if terminated or truncated:
            out.append(env.reset()[0])
    obs, info = env.reset()
    return [*out, obs, info["tip"], info["reference_tip"], info["time"]]


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_env_continues_as_the_original(how: str) -> None:
    """A deep copy or an unpickled env is independent and steps as the original does.

    The env and its batch keep views of their arrays' rows; a copy must rebuild them on its own
    arrays, or it would return the original's (or stale) values.
    """
    import copy
    import pickle

    env = gym.make("dzarm/DeadZoneArm-v1", scenario="test-mixed")
    env.reset(seed=1)
    _rollout(env, 40)
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    expected = _rollout(env, 300)
    _rollout(env, 50)  # the original moves on; the copy must not see it
    got = _rollout(twin, 300)
    assert len(got) == len(expected)
    for a, b in zip(got, expected, strict=True):
        assert np.array_equal(a, b)
