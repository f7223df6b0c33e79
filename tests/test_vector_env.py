"""DeadZoneArmVectorEnv, the SB3 adapter and the batched harness.

Gymnasium 1.4 ships no checker for vector envs (``gymnasium.utils.env_checker`` and
``passive_env_checker`` only accept a single ``gym.Env``), so the equivalent checks are written
here: spaces, the reset/step contract, seeding determinism, returned data not reused, the
array-plus-mask info convention (also through Gymnasium's own ``DictInfoToList`` and
``RecordEpisodeStatistics`` wrappers), and SAME_STEP autoreset, checked against Gymnasium's
reference ``SyncVectorEnv(autoreset_mode=SAME_STEP)`` of the single env. Batched paths (vector
env, batched controllers, ``dzarm.eval.harness.run_batch``) are compared with single-env loops and
must be bit-identical.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections import defaultdict
from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.vector import DictInfoToList, RecordEpisodeStatistics
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecCheckNan, VecEnv, VecMonitor, VecNormalize

from dzarm.controllers import make_controller
from dzarm.envs import SCENARIOS, DeadZoneArmEnv, DeadZoneArmVectorEnv, Truth, scenario_env_id
from dzarm.envs.batch import DTHETA_BOUND, NOISE_BLOCK, THETA_BOUND
from dzarm.envs.vector_env import INFO_KEYS
from dzarm.eval.harness import run_batch
from dzarm.eval.metrics import episode_metrics
from dzarm.train.vec_env import SB3VecEnv

ENV_ID = "dzarm/DeadZoneArm-v1"
DT = 5e-4
LIMIT = 1000.0  # the default torque limit [N m]
BIG = np.array([LIMIT, -LIMIT])  # saturating torques that diverge an arm within a few steps

INFO_SHAPES: dict[str, tuple[tuple[int, ...], type]] = {
    "time": ((), np.float64),
    "commanded_torque": ((2,), np.float64),
    "applied_torque": ((2,), np.float64),
    "tip": ((2,), np.float64),
    "reference_tip": ((2,), np.float64),
    "diverged": ((), np.bool_),
}
"""Per-env shape and dtype of each ``INFO_KEYS`` entry."""

NOISY = ["paper", "randomized", "sensor-noise", "test-mixed"]
"""Scenarios for the batched-vs-single checks: deterministic, randomised, noisy, held-out."""


def make_vec(num_envs: int = 3, env_id: str = ENV_ID, **kwargs: Any) -> DeadZoneArmVectorEnv:
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(env, DeadZoneArmVectorEnv)
    return env


def open_loop_actions(steps: int, n: int, seed: int = 0, scale: float = 4.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, (steps, n, 2))


def check_info(info: dict[str, Any], n: int, mask: np.ndarray | None = None) -> None:
    """Gymnasium's vector info convention: an (n, ...) array plus a bool (n,) mask per key."""
    assert isinstance(info, dict)
    for key in INFO_KEYS:
        shape, dtype = INFO_SHAPES[key]
        value, flags = info[key], info[f"_{key}"]
        assert isinstance(value, np.ndarray), key
        assert value.shape == (n, *shape) and value.dtype == dtype, (key, value.shape, value.dtype)
        assert isinstance(flags, np.ndarray) and flags.shape == (n,) and flags.dtype == np.bool_
        if mask is not None:
            np.testing.assert_array_equal(flags, mask)


def check_step(env: VectorEnv, out: tuple[Any, ...]) -> None:
    """The step 5-tuple: types, shapes, dtypes, obs in the observation space."""
    n = env.num_envs
    assert isinstance(out, tuple) and len(out) == 5
    obs, reward, terminated, truncated, info = out
    assert isinstance(obs, np.ndarray) and obs.shape == (n, 10) and obs.dtype == np.float64
    assert obs in env.observation_space
    assert isinstance(reward, np.ndarray) and reward.shape == (n,)
    assert np.issubdtype(reward.dtype, np.floating) and np.all(np.isfinite(reward))
    for flag in (terminated, truncated):
        assert isinstance(flag, np.ndarray) and flag.shape == (n,) and flag.dtype == np.bool_
    check_info(info, n)


def vector_rollout(
    env: DeadZoneArmVectorEnv, actions: np.ndarray, seed: int | list[int | None] | None
) -> dict[str, Any]:
    obs, info = env.reset(seed=seed)
    out: dict[str, list[Any]] = defaultdict(list)
    out["obs"].append(obs)
    out["reset_info"].append(info)
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        for key, value in zip(
            ("obs", "reward", "terminated", "truncated", "info"),
            (obs, reward, terminated, truncated, info),
            strict=True,
        ):
            out[key].append(value)
    return out


# --- construction and spaces ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("env_id", "name"),
    [(ENV_ID, "paper")] + [(scenario_env_id(n), n) for n in SCENARIOS],
)
def test_make_vec_builds_the_native_vector_env_for_every_id(env_id: str, name: str) -> None:
    n = 3
    env = make_vec(n, env_id)
    scenario = SCENARIOS[name]
    assert env.num_envs == n and env.scenario.name == name
    assert env.spec is not None and env.spec.max_episode_steps == scenario.max_episode_steps
    assert env.max_episode_steps == scenario.max_episode_steps  # the TimeLimit of the spec
    limit = np.asarray(scenario.torque_limit)
    assert env.single_action_space == spaces.Box(-limit, limit, (2,), np.float64)
    assert env.action_space == batch_space(env.single_action_space, n)
    assert env.action_space.shape == (n, 2) and env.action_space.dtype == np.float64
    assert env.single_observation_space == spaces.Box(-np.inf, np.inf, (10,), np.float64)
    assert env.observation_space.shape == (n, 10) and env.observation_space.dtype == np.float64
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, _ = env.reset(seed=0)
    assert obs.shape == (n, 10) and obs.dtype == np.float64 and obs in env.observation_space
    env.close()


def test_long_scenario_id_truncates_at_its_length() -> None:
    env = make_vec(2, scenario_env_id("long"))
    assert env.max_episode_steps == round(60.0 / DT) == SCENARIOS["long"].max_episode_steps


def test_default_vectorization_mode_is_the_vector_entry_point() -> None:
    env = gym.make_vec(ENV_ID, num_envs=2)
    assert isinstance(env, DeadZoneArmVectorEnv)


def test_scenario_and_timing_kwargs() -> None:
    env = make_vec(4, scenario="randomized")
    assert env.scenario.name == "randomized"
    _, info = env.reset(seed=0)
    truths = info["truth"]
    assert len({t.payload for t in truths}) == 4  # each sub-env draws its own episode
    env = make_vec(2, scenario="randomized", max_episode_steps=11, control_period=1e-3)
    assert env.max_episode_steps == 11 and env.dt == 1e-3
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros((2, 2)))
    np.testing.assert_array_equal(info["time"], [1e-3, 1e-3])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"num_envs": 0},
        {"num_envs": 1.5},
        {"render_mode": "rgb_array"},
        {"max_episode_steps": 0},
        {"scenario": "no-such-scenario"},
    ],
)
def test_invalid_constructor_arguments_raise(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        DeadZoneArmVectorEnv(**{"num_envs": 2, **kwargs})


# --- the checks a vector env checker would make ----------------------------------------------


def test_reset_and_step_follow_the_vector_api() -> None:
    n = 3
    env = make_vec(n, scenario="randomized")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((n, 2)))
    obs, info = env.reset(seed=123)
    assert isinstance(obs, np.ndarray) and obs.shape == (n, 10) and obs.dtype == np.float64
    assert obs in env.observation_space
    check_info(info, n, np.ones(n, bool))
    env.action_space.seed(0)
    for _ in range(20):
        action = env.action_space.sample() * 0.004  # within +-4 N m
        check_step(env, env.step(action))
    env.close()


def test_reset_seed_gives_identical_rollouts() -> None:
    actions = open_loop_actions(300, 3)
    env = make_vec(3, scenario="randomized")
    first = vector_rollout(env, actions, seed=42)
    again = vector_rollout(env, actions, seed=42)  # same instance, reseeded
    other = vector_rollout(make_vec(3, scenario="randomized"), actions, seed=42)
    for run in (again, other):
        for key in ("obs", "reward", "terminated", "truncated", "info"):
            assert data_equivalence(first[key], run[key], exact=True), key
        assert list(first["reset_info"][0]["truth"]) == list(run["reset_info"][0]["truth"])
    different = vector_rollout(env, actions, seed=43)
    assert not np.array_equal(first["obs"][0], different["obs"][0])
    # an unseeded reset continues each sub-env's stream: a new draw, not a repeat
    env.reset(seed=42)
    obs, _ = env.reset()
    assert not np.array_equal(obs, first["obs"][0])


def test_returned_data_is_not_reused() -> None:
    env = make_vec(2, scenario="sensor-noise")
    obs0, info0 = env.reset(seed=0)
    kept_obs, kept_time = obs0.copy(), info0["time"].copy()
    obs1, reward1, _, _, info1 = env.step(np.ones((2, 2)))
    np.testing.assert_array_equal(obs0, kept_obs)
    np.testing.assert_array_equal(info0["time"], kept_time)
    snapshot = (obs1.copy(), reward1.copy(), info1["tip"].copy())
    obs1[:] = np.nan  # the caller may write into what it got
    reward1[:] = np.nan
    info1["tip"][:] = np.nan
    obs2, reward2, *_ = env.step(np.ones((2, 2)))
    assert np.all(np.isfinite(obs2)) and np.all(np.isfinite(reward2))
    assert not np.shares_memory(obs2, snapshot[0])
    # and the stepped values match a run that never touched its outputs
    ref = make_vec(2, scenario="sensor-noise")
    ref.reset(seed=0)
    ref.step(np.ones((2, 2)))
    ref_obs2, ref_reward2, *_ = ref.step(np.ones((2, 2)))
    np.testing.assert_array_equal(obs2, ref_obs2)
    np.testing.assert_array_equal(reward2, ref_reward2)


def test_arrays_handed_out_are_never_rewritten() -> None:
    """step and reset return the simulator's arrays uncopied; later calls must not touch them."""
    env = make_vec(3, scenario="sensor-noise", max_episode_steps=4)
    held: list[tuple[np.ndarray, np.ndarray]] = []

    def hold(*values: Any) -> None:
        for value in values:
            if isinstance(value, dict):
                hold(*value.values())
            elif isinstance(value, np.ndarray) and value.dtype != object:
                held.append((value, value.copy()))

    hold(*env.reset(seed=0))
    controller = make_controller("hinf")
    obs = env.reset(seed=0)[0]
    for k in range(11):  # two truncations with autoreset
        obs, reward, *_, info = env.step(controller.act(obs))
        hold(obs, reward, info)
        if k == 5:
            hold(*env.reset(options={"reset_mask": np.array([True, False, True])}))
            controller.reset(3)
    assert len(held) > 100
    for value, snapshot in held:
        np.testing.assert_array_equal(value, snapshot)


def test_metadata_declares_same_step_autoreset() -> None:
    env = make_vec(2)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert isinstance(env.metadata["autoreset_mode"], AutoresetMode)
    assert DeadZoneArmVectorEnv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP


# --- batched path == single env ------------------------------------------------------------


@pytest.mark.parametrize("scenario", NOISY)
def test_sub_env_i_is_the_single_env_seeded_s_plus_i(scenario: str) -> None:
    n, seed, steps = 3, 7, 1000
    assert steps > 3 * NOISE_BLOCK  # several sensor-noise blocks per arm
    env = make_vec(n, scenario=scenario)
    controller = make_controller("hinf", env.dt)
    controller.reset(n)
    obs, info = env.reset(seed=seed)
    vec: dict[str, list[Any]] = defaultdict(list)
    vec["obs"].append(obs)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(controller.act(obs))
        assert not terminated.any() and not truncated.any()
        vec["obs"].append(obs)
        vec["reward"].append(reward)
        for key in INFO_KEYS:
            vec[key].append(info[key])
    arrays = {key: np.array(value) for key, value in vec.items()}
    truths = env.truths
    for i in range(n):
        single = DeadZoneArmEnv(scenario=scenario)
        c = make_controller("hinf", single.dt)
        c.reset(1)
        o, single_info = single.reset(seed=seed + i)
        assert single_info["truth"] == truths[i]
        rows: dict[str, list[Any]] = defaultdict(list)
        rows["obs"].append(o)
        for _ in range(steps):
            o, r, term, _, single_info = single.step(c.act(o))
            assert not term
            rows["obs"].append(o)
            rows["reward"].append(r)
            for key in INFO_KEYS:
                rows[key].append(single_info[key])
        for key, value in rows.items():
            assert np.array_equal(arrays[key][:, i], np.array(value)), (scenario, i, key)
    if scenario != "paper":
        assert not np.array_equal(arrays["obs"][:, 0], arrays["obs"][:, 1])  # distinct draws


def test_reset_with_a_seed_list_seeds_each_sub_env() -> None:
    seeds: list[int | None] = [11, 3, 11, None]
    actions = open_loop_actions(2 * NOISE_BLOCK + 10, len(seeds))
    actions[:, 2] = actions[:, 0]
    run = vector_rollout(make_vec(len(seeds), scenario="randomized"), actions, seed=seeds)
    obs = np.array(run["obs"])
    np.testing.assert_array_equal(obs[:, 0], obs[:, 2])  # same seed, same episode
    for i, seed in enumerate(seeds):
        if seed is None:
            continue
        single = DeadZoneArmEnv(scenario="randomized")
        rows = [single.reset(seed=seed)[0]]
        rows += [single.step(a)[0] for a in actions[:, i]]
        assert np.array_equal(obs[:, i], np.array(rows)), i
    assert not np.array_equal(obs[:, 3], obs[:, 0])  # None draws fresh entropy
    env = make_vec(len(seeds))
    with pytest.raises(ValueError, match="seeds"):
        env.reset(seed=[1, 2])
    # numpy integers are accepted as a base seed
    np.testing.assert_array_equal(env.reset(seed=np.int64(5))[0], env.reset(seed=5)[0])


@pytest.mark.parametrize("name", ["hinf", "hinf-proj", "case1", "case1+v"])
def test_batched_controller_equals_single_controllers_in_closed_loop(name: str) -> None:
    """One controller for N arms acts as N controllers, across autoresets (episode_start)."""
    n, episode, steps = 4, NOISE_BLOCK + 44, 700
    env = make_vec(n, scenario="test-mixed", max_episode_steps=episode)
    batch = make_controller(name, env.dt)
    singles = [make_controller(name, env.dt) for _ in range(n)]
    obs, _ = env.reset(seed=5)
    start = np.ones(n, dtype=bool)
    resets = 0
    for _ in range(steps):
        action, _ = batch.predict(obs, None, start, True)
        assert action.shape == (n, 2)
        for i, c in enumerate(singles):
            single_action, _ = c.predict(obs[i : i + 1], None, start[i : i + 1], True)
            assert np.array_equal(action[i], single_action[0]), (name, i)
        estimates = batch.estimates()
        for i, c in enumerate(singles):
            for key, value in c.estimates().items():
                assert np.array_equal(estimates[key][i], value[0]), (name, i, key)
        obs, _, terminated, truncated, _ = env.step(action)
        start = terminated | truncated
        resets += int(start.sum())
    assert resets == n * (steps // episode)
    assert np.any(batch.e_beta != 0.0)


def test_autoreset_episodes_continue_the_single_env_rng_stream() -> None:
    """After an autoreset, sub-env i plays the single env's next ``reset()`` episode."""
    n, seed, episode, steps = 2, 21, NOISE_BLOCK + 44, 700
    actions = open_loop_actions(steps, n, seed=3)
    run = vector_rollout(make_vec(n, scenario="randomized", max_episode_steps=episode), actions, 21)
    for i in range(n):
        single = DeadZoneArmEnv(scenario="randomized")
        obs, _ = single.reset(seed=seed + i)
        assert np.array_equal(run["obs"][0][i], obs)
        for k in range(steps):
            obs, reward, *_ = single.step(actions[k, i])
            assert run["reward"][k][i] == reward
            if (k + 1) % episode == 0:
                assert run["truncated"][k][i]
                assert np.array_equal(run["info"][k]["final_obs"][i], obs)
                obs, _ = single.reset()
            else:
                assert not run["truncated"][k][i]
            assert np.array_equal(run["obs"][k + 1][i], obs), (i, k)


# --- the batched harness -------------------------------------------------------------------


def single_env_episode(
    name: str, scenario: str, seed: int, steps: int, control_period: float | None = None
) -> dict[str, Any]:
    """The harness by hand: one DeadZoneArmEnv and one single-arm controller."""
    env = DeadZoneArmEnv(scenario=scenario, control_period=control_period)
    controller = make_controller(name, env.dt)
    controller.reset(1)
    obs, info = env.reset(seed=seed)
    rows: dict[str, list[Any]] = defaultdict(list)
    estimates: dict[str, list[np.ndarray]] = defaultdict(list)
    diverged_at = None
    for _ in range(steps):
        state = env.unwrapped.state
        rows["t"].append(env.unwrapped.time)
        rows["theta"].append(state[:2])
        rows["dtheta"].append(state[2:])
        rows["theta_d"].append(obs[4:6])
        rows["tip"].append(info["tip"])
        rows["reference_tip"].append(info["reference_tip"])
        for key, value in controller.estimates().items():  # recorded before act at step k
            estimates[key].append(value[0])
        obs, reward, terminated, truncated, info = env.step(controller.act(obs))
        assert not truncated
        rows["torque"].append(info["commanded_torque"])
        rows["applied_torque"].append(info["applied_torque"])
        rows["reward"].append(reward)
        if terminated:
            diverged_at = info["time"]
            break
    out: dict[str, Any] = {key: np.array(value) for key, value in rows.items()}
    out["estimates"] = {key: np.array(value) for key, value in estimates.items()}
    out["truth"] = env.unwrapped.truth
    out["metrics"] = episode_metrics(
        out["t"],
        out["theta"] - out["theta_d"],
        out["tip"] - out["reference_tip"],
        out["torque"],
        diverged=diverged_at is not None,
        diverged_at=diverged_at,
    )
    return out


HARNESS_ARRAYS = (
    "t",
    "theta",
    "dtheta",
    "theta_d",
    "torque",
    "applied_torque",
    "tip",
    "reference_tip",
    "reward",
)


def check_against_single_env(
    results: list[Any],
    controllers: list[str],
    seeds: list[int],
    scenario: str,
    steps: int,
    **kwargs: Any,
) -> None:
    """``run_batch`` results are bit-identical to :func:`single_env_episode`, in order."""
    assert [(r.controller, r.seed) for r in results] == [(c, s) for c in controllers for s in seeds]
    for r in results:
        expected = single_env_episode(r.controller, scenario, r.seed, steps, **kwargs)
        assert r.scenario.name == scenario
        for key in HARNESS_ARRAYS:
            got = getattr(r, key)
            assert got.shape == expected[key].shape, (r.controller, r.seed, key)
            assert np.array_equal(got, expected[key]), (r.controller, r.seed, key)
        assert sorted(r.estimates) == sorted(expected["estimates"])
        for key, value in expected["estimates"].items():
            assert np.array_equal(r.estimates[key], value), (r.controller, r.seed, key)
        assert r.truth == expected["truth"]
        np.testing.assert_equal(asdict(r.metrics), asdict(expected["metrics"]))


def test_run_batch_equals_a_single_env_loop_per_episode() -> None:
    controllers, seeds, seconds = ["hinf", "case1+v"], [3, 4, 5], 2.1  # past the 2 s window
    steps = round(seconds / DT)
    results = run_batch(controllers, "randomized", seeds, seconds=seconds)
    check_against_single_env(results, controllers, seeds, "randomized", steps)
    for r in results:
        assert len(r.t) == steps and not r.metrics.diverged
        assert np.all(np.isfinite(r.metrics.rms_error))  # the steady-state window was reached
        assert set(r.estimates) == ({"e_beta", "beta_a"} if r.controller == "hinf" else {"e_beta"})


def test_run_batch_divergence_matches_the_single_env_termination() -> None:
    """At 1 ms the paper's law diverges; the arm stops there and its batch-mates carry on."""
    controllers, seeds, seconds = ["hinf", "case1"], [0], 1.0
    steps = round(seconds / 1e-3)
    results = run_batch(controllers, "paper", seeds, control_period=1e-3, seconds=seconds)
    check_against_single_env(results, controllers, seeds, "paper", steps, control_period=1e-3)
    hinf, case1 = results
    assert hinf.metrics.diverged and len(hinf.t) < steps
    assert not case1.metrics.diverged and len(case1.t) == steps


# --- autoreset -------------------------------------------------------------------------------


def test_truncation_resets_in_the_same_step() -> None:
    n, limit = 3, 5
    env = make_vec(n, max_episode_steps=limit)  # paper: deterministic, noise-free
    obs0, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs0[:, :4], obs0[:, 4:8])  # starts on the reference
    actions = open_loop_actions(limit + 1, n)
    for k in range(limit - 1):
        obs, _, terminated, truncated, info = env.step(actions[k])
        assert not terminated.any() and not truncated.any() and "final_obs" not in info
    single = DeadZoneArmEnv()
    terminal = []
    for i in range(n):
        single.reset(seed=i)
        terminal.append([single.step(a)[0] for a in actions[:limit, i]][-1])
    obs, _, terminated, truncated, info = env.step(actions[limit - 1])
    assert truncated.all() and not terminated.any()
    # the returned observation is already the first of the next episode
    np.testing.assert_array_equal(info["time"], np.zeros(n))
    np.testing.assert_array_equal(obs, obs0)
    np.testing.assert_array_equal(obs[:, :4], obs[:, 4:8])  # the initial state
    check_info(info, n, np.ones(n, bool))
    # the finished episode's last observation and info
    assert info["final_obs"].dtype == object and info["final_obs"].shape == (n,)
    np.testing.assert_array_equal(info["_final_obs"], np.ones(n, bool))
    np.testing.assert_array_equal(info["_final_info"], np.ones(n, bool))
    for i in range(n):
        assert np.array_equal(info["final_obs"][i], terminal[i])
    final = info["final_info"]
    check_info(final, n, np.ones(n, bool))
    np.testing.assert_allclose(final["time"], limit * DT, rtol=0, atol=1e-15)
    assert not final["diverged"].any()
    # the next step is the first of the new episode
    obs, _, terminated, truncated, info = env.step(actions[limit])
    assert not truncated.any() and "final_obs" not in info
    np.testing.assert_array_equal(info["time"], np.full(n, DT))


def test_truncation_draws_the_next_episode_from_the_same_stream() -> None:
    n, limit = 3, 5
    env = make_vec(n, scenario="randomized", max_episode_steps=limit)
    obs0, info0 = env.reset(seed=8)
    for _ in range(limit):
        obs, _, _, truncated, info = env.step(np.zeros((n, 2)))
    assert truncated.all()
    np.testing.assert_array_equal(info["time"], np.zeros(n))
    for i in range(n):
        single = DeadZoneArmEnv(scenario="randomized")
        single.reset(seed=8 + i)
        for _ in range(limit):
            last = single.step(np.zeros(2))[0]
        assert np.array_equal(info["final_obs"][i], last)
        first, single_info = single.reset()  # the single env's next episode
        assert np.array_equal(obs[i], first)
        assert env.truths[i] == single_info["truth"] != info0["truth"][i]
        assert not np.array_equal(obs[i, :4], obs0[i, :4])  # a new initial draw


def diverge_env_1(env: DeadZoneArmVectorEnv, steps: int, push: bool) -> dict[str, Any]:
    """Closed-loop hinf on every arm; arm 1 gets saturating torques until it diverges."""
    n = env.num_envs
    controller = make_controller("hinf", env.dt)
    obs, _ = env.reset(seed=0)
    out: dict[str, list[Any]] = defaultdict(list)
    out["obs"].append(obs)
    start = np.ones(n, dtype=bool)
    pushing = push
    for _ in range(steps):
        action, _ = controller.predict(obs, None, start, True)  # resets finished arms
        if pushing:
            action[1] = BIG
        obs, reward, terminated, truncated, info = env.step(action)
        start = terminated | truncated
        pushing = pushing and not terminated[1]
        for key, value in zip(
            ("obs", "reward", "terminated", "truncated", "info"),
            (obs, reward, terminated, truncated, info),
            strict=True,
        ):
            out[key].append(value)
    return out


def test_divergence_terminates_and_resets_only_that_env() -> None:
    n, steps = 3, 30
    env = make_vec(n)
    obs0, _ = env.reset(seed=0)
    pushed = diverge_env_1(env, steps, push=True)
    calm = diverge_env_1(make_vec(n), steps, push=False)
    hits = [k for k in range(steps) if pushed["terminated"][k].any()]
    assert len(hits) == 1  # arm 1 diverges once, then is left alone
    k = hits[0]
    info = pushed["info"][k]
    np.testing.assert_array_equal(pushed["terminated"][k], [False, True, False])
    assert not any(t.any() for t in pushed["truncated"]) and not any(
        t.any() for t in calm["terminated"]
    )
    # only arm 1 was reset, to a fresh first observation
    np.testing.assert_allclose(info["time"], [(k + 1) * DT, 0.0, (k + 1) * DT], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(pushed["obs"][k + 1][1], obs0[1])
    np.testing.assert_array_equal(info["diverged"], [False, False, False])  # the new episode's
    np.testing.assert_array_equal(info["_final_obs"], [False, True, False])
    np.testing.assert_array_equal(info["_final_info"], [False, True, False])
    assert info["final_obs"][0] is None and info["final_obs"][2] is None
    theta, dtheta = info["final_obs"][1][:2], info["final_obs"][1][2:4]
    assert not (np.all(np.abs(theta) <= THETA_BOUND) and np.all(np.abs(dtheta) <= DTHETA_BOUND))
    final = info["final_info"]
    check_info(final, n, np.array([False, True, False]))
    assert final["diverged"][1]
    np.testing.assert_allclose(final["time"][1], (k + 1) * DT, rtol=0, atol=1e-15)
    # the other arms are unaffected: identical to a run where nothing diverged
    for j in range(steps + 1):
        np.testing.assert_array_equal(pushed["obs"][j][[0, 2]], calm["obs"][j][[0, 2]])
    for j in range(steps):
        np.testing.assert_array_equal(pushed["reward"][j][[0, 2]], calm["reward"][j][[0, 2]])
    # and arm 1, restarted at step k + 1, runs on from its initial state
    assert np.all(np.isfinite(pushed["obs"][-1]))


def test_matches_gymnasium_sync_vector_env_with_same_step_autoreset() -> None:
    """Gymnasium's reference SAME_STEP implementation over the single env is the oracle."""
    n, limit, steps = 3, 7, 30
    native = make_vec(n, scenario_env_id("randomized"), max_episode_steps=limit)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # passive-checker notes on the float64 torque space
        reference = gym.make_vec(
            scenario_env_id("randomized"),
            num_envs=n,
            vectorization_mode="sync",
            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
            max_episode_steps=limit,
        )
        actions = open_loop_actions(steps, n, seed=4)
        actions[9:13, 1] = BIG  # sub-env 1 diverges mid-episode
        obs_a, info_a = native.reset(seed=17)
        obs_b, info_b = reference.reset(seed=17)
        np.testing.assert_array_equal(obs_a, obs_b)
        assert list(info_a["truth"]) == list(info_b["truth"])
        terminations = truncations = 0
        for k in range(steps):
            a = native.step(actions[k])
            b = reference.step(actions[k])
            check_step(native, a)
            for x, y in zip(a[:4], b[:4], strict=True):
                np.testing.assert_array_equal(x, y)
            terminations += int(a[2].sum())
            truncations += int(a[3].sum())
            info_a, info_b = a[4], b[4]
            for key in INFO_KEYS:
                np.testing.assert_array_equal(info_a[key], info_b[key], err_msg=f"{k} {key}")
            assert ("final_obs" in info_a) == ("final_obs" in info_b)
            if "final_obs" in info_a:
                done = info_b["_final_obs"]
                np.testing.assert_array_equal(info_a["_final_obs"], done)
                np.testing.assert_array_equal(info_a["_final_info"], info_b["_final_info"])
                for i in np.flatnonzero(done):
                    np.testing.assert_array_equal(info_a["final_obs"][i], info_b["final_obs"][i])
                final_a, final_b = info_a["final_info"], info_b["final_info"]
                for key in INFO_KEYS:
                    np.testing.assert_array_equal(final_a[f"_{key}"], final_b[f"_{key}"])
                    np.testing.assert_array_equal(final_a[key][done], final_b[key][done])
    assert terminations == 1 and truncations == n * (steps // limit) - 1


@pytest.mark.parametrize("scenario", ["paper", "randomized"])
def test_reset_mask_resets_only_the_masked_envs(scenario: str) -> None:
    n, before, after = 3, 10, 5
    actions = open_loop_actions(before + after, n)
    mask = np.array([False, True, False])
    env = make_vec(n, scenario=scenario)
    env.reset(seed=0)
    for a in actions[:before]:
        last, *_ = env.step(a)
    obs, info = env.reset(options={"reset_mask": mask})
    np.testing.assert_allclose(info["time"], [before * DT, 0.0, before * DT], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(obs[~mask], last[~mask])
    single = DeadZoneArmEnv(scenario=scenario)
    single.reset(seed=1)
    for a in actions[:before, 1]:
        single.step(a)
    assert np.array_equal(obs[1], single.reset()[0])  # continues sub-env 1's stream
    assert info["truth"][1] == single.truth
    # a seeded partial reset seeds only the masked envs
    obs, info = env.reset(seed=[None, 42, None], options={"reset_mask": mask})
    assert np.array_equal(obs[1], single.reset(seed=42)[0])
    np.testing.assert_array_equal(obs[~mask], last[~mask])
    for a in actions[before:]:
        obs, *_ = env.step(a)
    ref = vector_rollout(make_vec(n, scenario=scenario), actions, seed=0)
    np.testing.assert_array_equal(obs[~mask], ref["obs"][-1][~mask])  # the others ran on
    for a in actions[before:, 1]:
        expected = single.step(a)[0]
    assert np.array_equal(obs[1], expected)


def test_reset_rejects_bad_options() -> None:
    env = make_vec(3)
    with pytest.raises(ValueError, match="first reset"):
        env.reset(options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"scenario": "payload"})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"reset_mask": np.array([True, False])})
    obs, _ = env.reset(options={"reset_mask": np.zeros(3, bool)})  # a no-op partial reset
    np.testing.assert_array_equal(obs, env.reset(seed=0)[0])


@pytest.mark.parametrize(
    "action",
    [np.zeros(2), np.zeros((3, 3)), np.zeros((4, 2)), np.zeros((3, 2, 1)), [[0.0, 0.0]] * 2],
)
def test_step_rejects_a_wrong_action_shape(action: Any) -> None:
    env = make_vec(3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(action)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_step_rejects_non_finite_actions_without_stepping(bad: float) -> None:
    env = make_vec(3)
    env.reset(seed=0)
    action = np.zeros((3, 2))
    action[2, 1] = bad
    with pytest.raises(ValueError, match="finite"):
        env.step(action)
    _, _, _, _, info = env.step(np.zeros((3, 2)))  # the rejected call did not advance time
    np.testing.assert_array_equal(info["time"], np.full(3, DT))


def test_out_of_range_actions_saturate() -> None:
    env = make_vec(2, scenario="paper-rest")  # torque limit 50 N m
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([[80.0, -80.0], [1.0, -2.0]]))
    np.testing.assert_array_equal(info["commanded_torque"], [[50.0, -50.0], [1.0, -2.0]])


# --- the info convention -------------------------------------------------------------------


def test_info_arrays_have_a_num_envs_axis_and_a_mask() -> None:
    n = 4
    env = make_vec(n, scenario="randomized", max_episode_steps=3)
    _, info = env.reset(seed=2)
    check_info(info, n, np.ones(n, bool))
    truth = info["truth"]
    assert isinstance(truth, np.ndarray) and truth.dtype == object and truth.shape == (n,)
    assert all(isinstance(t, Truth) for t in truth)
    np.testing.assert_array_equal(info["_truth"], np.ones(n, bool))
    assert list(truth) == env.truths
    for i in range(n):
        assert truth[i] == DeadZoneArmEnv(scenario="randomized").reset(seed=2 + i)[1]["truth"]
    for _ in range(3):
        _, _, _, truncated, info = env.step(np.zeros((n, 2)))
        check_info(info, n, np.ones(n, bool))
        assert "truth" not in info
    assert truncated.all()
    check_info(info["final_info"], n, truncated)


def test_gymnasium_info_wrappers_accept_the_info_convention() -> None:
    n, limit = 3, 5
    env = DictInfoToList(make_vec(n, scenario="randomized", max_episode_steps=limit))
    _, infos = env.reset(seed=0)
    assert isinstance(infos, list) and len(infos) == n
    for item in infos:
        assert set(item) == {*INFO_KEYS, "truth"} and isinstance(item["truth"], Truth)
    for _ in range(limit):
        _, _, _, _, infos = env.step(np.zeros((n, 2)))
    assert [item["time"] for item in infos] == [0.0] * n
    assert all(item["final_info"]["time"] == pytest.approx(limit * DT) for item in infos)
    assert all(item["final_obs"].shape == (10,) for item in infos)

    stats = RecordEpisodeStatistics(make_vec(n, scenario="randomized", max_episode_steps=limit))
    stats.reset(seed=0)
    total = np.zeros(n)
    for k in range(limit):
        _, reward, _, _, info = stats.step(np.zeros((n, 2)))
        total += reward
        assert ("episode" in info) == (k == limit - 1)
    np.testing.assert_array_equal(info["episode"]["l"], np.full(n, limit))
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-12)


# --- the SB3 adapter -------------------------------------------------------------------------


def sb3_env(num_envs: int = 3, **kwargs: Any) -> SB3VecEnv:
    return SB3VecEnv(make_vec(num_envs, scenario="randomized", **kwargs))


def test_sb3_adapter_is_a_vecenv_with_the_single_spaces() -> None:
    venv = sb3_env(3)
    assert isinstance(venv, VecEnv) and venv.num_envs == 3
    assert venv.observation_space == venv.env.single_observation_space
    assert venv.action_space == venv.env.single_action_space
    obs = venv.reset()
    assert isinstance(obs, np.ndarray) and obs.shape == (3, 10) and obs.dtype == np.float64
    assert len(venv.reset_infos) == 3
    assert all(isinstance(item["truth"], Truth) for item in venv.reset_infos)
    venv.close()


def test_sb3_seed_then_reset_equals_the_gymnasium_seeded_reset() -> None:
    venv = sb3_env(3)
    assert venv.seed(9) == [9, 10, 11]
    obs = venv.reset()
    expected, _ = make_vec(3, scenario="randomized").reset(seed=9)
    np.testing.assert_array_equal(obs, expected)
    assert not np.array_equal(venv.reset(), expected)  # the seeds are used once


def test_sb3_step_translates_same_step_autoreset() -> None:
    n, limit, steps = 3, 5, 12
    venv = sb3_env(n, max_episode_steps=limit)
    gym_env = make_vec(n, scenario="randomized", max_episode_steps=limit)
    venv.seed(4)
    np.testing.assert_array_equal(venv.reset(), gym_env.reset(seed=4)[0])
    actions = open_loop_actions(steps, n)
    actions[6:9, 0] = BIG  # sub-env 0 diverges in its second episode
    kinds = set()
    for k in range(steps):
        obs, rewards, dones, infos = venv.step(actions[k].astype(np.float32))
        g_obs, g_reward, terminated, truncated, g_info = gym_env.step(actions[k].astype(np.float32))
        np.testing.assert_array_equal(obs, g_obs)
        assert rewards.dtype == np.float32 and rewards.shape == (n,)
        np.testing.assert_array_equal(rewards, g_reward.astype(np.float32))
        assert dones.dtype == np.bool_
        np.testing.assert_array_equal(dones, terminated | truncated)
        assert isinstance(infos, list) and len(infos) == n
        for i, item in enumerate(infos):
            assert isinstance(item, dict) and set(INFO_KEYS) <= set(item)
            assert item["TimeLimit.truncated"] == bool(truncated[i])
            if dones[i]:
                assert np.array_equal(item["terminal_observation"], g_info["final_obs"][i])
                assert item["time"] == g_info["final_info"]["time"][i]  # the finished episode's
                assert item["diverged"] == terminated[i]
                kinds.add("terminated" if terminated[i] else "truncated")
            else:
                assert "terminal_observation" not in item
                assert item["time"] == g_info["time"][i]
    assert kinds == {"terminated", "truncated"}


def test_sb3_adapter_rejects_a_next_step_vector_env() -> None:
    cartpole = gym.make_vec("CartPole-v1", 2, vectorization_mode="sync")
    assert cartpole.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(cartpole)
    cartpole.close()


def test_sb3_get_attr_is_per_sub_env() -> None:
    venv = sb3_env(3)
    venv.reset()
    assert venv.get_attr("dt") == [DT] * 3  # shared: the same value for each index
    assert venv.get_attr("num_envs", indices=1) == [3]
    assert venv.get_attr("max_episode_steps", indices=[0, 2]) == [20000, 20000]
    truths = venv.get_attr("truths", indices=[2, 0])  # per sub-env: indexed
    assert truths == [venv.env.truths[2], venv.env.truths[0]] and truths[0] != truths[1]
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * 3


def test_sb3_set_attr_all_or_refuse() -> None:
    venv = sb3_env(3)
    venv.set_attr("max_episode_steps", 7)
    assert venv.env.max_episode_steps == 7
    venv.reset()
    for _ in range(6):
        _, _, dones, _ = venv.step(np.zeros((3, 2)))
        assert not dones.any()
    assert venv.step(np.zeros((3, 2)))[2].all()  # the new limit is the one in force
    with pytest.raises(ValueError, match="shared by all 3 sub-envs"):
        venv.set_attr("max_episode_steps", 9, indices=[1])
    assert venv.env.max_episode_steps == 7


def test_sb3_env_method_reset_acts_on_the_given_sub_envs_only() -> None:
    venv, twin = sb3_env(3), sb3_env(3)  # the twin never resets sub-env 0
    for v in (venv, twin):
        v.seed(0)
        v.reset()
        for _ in range(5):
            v.step(np.full((3, 2), 0.5))
    ((obs, info),) = venv.env_method("reset", seed=6, indices=[0])
    single = DeadZoneArmEnv("randomized")
    np.testing.assert_array_equal(obs, single.reset(seed=6)[0])
    assert info["truth"] == single.truth
    after, *_ = venv.step(np.zeros((3, 2)))
    untouched, *_ = twin.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(after[0], single.step(np.zeros(2))[0])  # sub-env 0 restarted
    np.testing.assert_array_equal(after[1:], untouched[1:])  # the others went on, bit for bit
    assert not np.array_equal(after[0], untouched[0])
    results = venv.env_method("reset", indices=None)
    assert len(results) == 3 and all(o.shape == (10,) for o, _ in results)
    with pytest.raises(NotImplementedError, match="only 'reset'"):
        venv.env_method("render")


def test_sb3_wrappers_vecnormalize_vecmonitor_veccheck_nan() -> None:
    n, limit = 3, 16
    venv = VecNormalize(VecCheckNan(VecMonitor(sb3_env(n, max_episode_steps=limit))))
    obs = venv.reset()
    assert obs.shape == (n, 10) and np.all(np.isfinite(obs))
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(2 * limit):
        obs, rewards, dones, infos = venv.step(rng.uniform(-4.0, 4.0, (n, 2)))
        assert obs.shape == (n, 10) and np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        for i in np.flatnonzero(dones):
            assert infos[i]["terminal_observation"].shape == (10,)
            episodes.append(infos[i]["episode"]["l"])
    assert episodes == [limit] * (2 * n)
    assert venv.obs_rms.count > 2 * limit * n


def test_ppo_collects_and_updates_on_the_adapter_and_predicts_a_batch() -> None:
    """PPO runs on the adapter: 512 agent steps (2 rollouts, 2 updates), then a batch of
    actions in the space. It checks the plumbing, not that PPO learns."""
    venv = SB3VecEnv(make_vec(4, scenario="randomized", max_episode_steps=64))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 2) and action in batch_space(venv.action_space, 4)


def test_parallel_and_serial_kernels_agree_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """Large batches may step on several threads (DZARM_PARALLEL_FROM); every arm is
    independent, so nothing changes."""
    import dzarm.envs.batch as b

    scenario = SCENARIOS["randomized"]
    n = 64 + 3
    runs = []
    for parallel_from in (64, None):
        monkeypatch.setattr(b, "PARALLEL_FROM", parallel_from)
        sim = b.ArmBatch(n, scenario)
        for i in range(n):
            sim.reset_arm(i, b.ArmBatch.seeded_rng(scenario, i))
        actions = np.random.default_rng(0).uniform(-3, 3, (50, n, 2))
        states = []
        for a in actions:
            sim.step(a)
            states.append((sim.state.copy(), sim.obs.copy(), sim.reward.copy()))
        runs.append(states)
    for (s1, o1, r1), (s2, o2, r2) in zip(*runs, strict=True):
        assert np.array_equal(s1, s2) and np.array_equal(o1, o2) and np.array_equal(r1, r2)


# --- issue "Nothing lost, nothing run blindly": kwargs, reset checks, the time limit ---------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"num_envs": 2.0}, "num_envs"),
        ({"num_envs": True}, "num_envs"),
        ({"num_envs": "2"}, "num_envs"),
        ({"max_episode_steps": 1.5}, "max_episode_steps"),
        ({"max_episode_steps": 5.0}, "max_episode_steps"),
        ({"max_episode_steps": "5"}, "max_episode_steps"),
        ({"max_episode_steps": True}, "max_episode_steps"),
        ({"control_period": "0.001"}, "control_period"),
        ({"control_period": 0.0}, "control_period"),
        ({"substeps": 1.5}, "substeps"),
        ({"reward": "bogus"}, "reward"),
        ({"scenario": 3}, "scenario"),
        ({"render_mode": "rgb_array"}, "render_mode"),
    ],
)
def test_vector_env_kwargs_raise_one_line_value_errors_naming_the_field(
    kwargs: dict[str, Any], field: str
) -> None:
    with pytest.raises(ValueError) as excinfo:
        DeadZoneArmVectorEnv(**{"num_envs": 2, **kwargs})
    message = str(excinfo.value)
    assert "\n" not in message and field in message, message


def test_make_vec_control_period_override_keeps_the_scenario_seconds() -> None:
    env = make_vec(2, control_period=1e-3)
    assert env.max_episode_steps == 10_000
    assert env.spec is not None and env.spec.max_episode_steps == 10_000
    env = make_vec(2, scenario_env_id("long"), control_period=1e-3)
    assert env.max_episode_steps == 60_000
    env = make_vec(2, scenario="long")  # the default id with a scenario kwarg
    assert env.max_episode_steps == 120_000
    env = make_vec(2, control_period=1e-3, max_episode_steps=9)  # an explicit count wins
    assert env.max_episode_steps == 9 and env.spec is not None and env.spec.max_episode_steps == 9
    env.max_episode_steps = 4
    assert env.spec is not None and env.spec.max_episode_steps == 4  # the spec follows


def test_vector_and_single_env_truncate_at_the_same_step_at_1khz() -> None:
    short = dataclasses.replace(SCENARIOS["paper"], name="short", episode_seconds=0.012)
    single = gym.make(ENV_ID, scenario=short, control_period=1e-3)
    vec = make_vec(2, scenario=short, control_period=1e-3)
    single.reset(seed=0)
    vec.reset(seed=0)
    for k in range(1, 13):
        *_, truncated, _ = single.step(np.zeros(2))
        *_, vec_truncated, _ = vec.step(np.zeros((2, 2)))
        assert truncated is (k == 12) and vec_truncated.tolist() == [k == 12] * 2, k


def _live_vector_env(seed_after: int = 0) -> tuple[DeadZoneArmVectorEnv, np.ndarray]:
    env = make_vec(3, scenario="randomized")
    env.reset(seed=seed_after)
    for a in open_loop_actions(5, 3):
        obs, *_ = env.step(a)
    return env, obs


@pytest.mark.parametrize(
    "seed",
    [
        [1, 2, -1],  # the last one is bad: arms 0 and 1 must not have restarted
        [1, 2, 1.5],
        [1, 2, 3.0],
        [1, True, 2],
        [1, 2, "3"],
        [1, 2],
        1.5,
        -3,
        True,
        "7",
        {"seed": 1},
        np.array([1.0, 2.0, 3.0]),
        np.array([[1, 2, 3]]),
    ],
)
def test_bad_seeds_raise_before_any_arm_restarts(seed: Any) -> None:
    env, _obs = _live_vector_env()
    twin, _twin_obs = _live_vector_env()
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)
    after, *_ = env.step(np.zeros((3, 2)))
    expected, *_ = twin.step(np.zeros((3, 2)))
    np.testing.assert_array_equal(after, expected)  # every arm went on, bit for bit


@pytest.mark.parametrize(
    "seed", [[np.int64(1), np.uint8(2), None], np.array([1, 2, 3]), np.int32(1), (1, 2, 3)]
)
def test_numpy_integer_seeds_are_accepted(seed: Any) -> None:
    env = make_vec(3, scenario="randomized")
    obs, _ = env.reset(seed=seed)
    ints = [None if s is None else int(s) for s in seed] if np.ndim(seed) else int(seed)
    expected, _ = make_vec(3, scenario="randomized").reset(seed=ints)
    if ints == [1, 2, None]:
        np.testing.assert_array_equal(obs[:2], expected[:2])
    else:
        np.testing.assert_array_equal(obs, expected)


@pytest.mark.parametrize(
    "mask",
    [
        [0, 1, 2],
        [0, 1, 0],
        np.array([0, 1, 0]),
        np.array([0.0, 1.0, 0.0]),
        "all",
        None,
        [[True] * 3],
    ],
)
def test_reset_mask_must_be_boolean(mask: Any) -> None:
    env, _ = _live_vector_env()
    twin, _ = _live_vector_env()
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(env.step(np.zeros((3, 2)))[0], twin.step(np.zeros((3, 2)))[0])
    _obs, info = env.reset(options={"reset_mask": [False, True, False]})  # a list of bools is fine
    np.testing.assert_allclose(info["time"][[0, 2]], np.full(2, 6 * DT), rtol=0, atol=1e-15)
    assert info["time"][1] == 0.0


def test_residual_envs_check_seeds_and_masks_before_restarting() -> None:
    from dzarm.train.residual_env import ResidualEnv, ResidualVectorEnv

    vec, twin = ResidualVectorEnv(3, "randomized"), ResidualVectorEnv(3, "randomized")
    for v in (vec, twin):
        v.reset(seed=0)
        v.step(np.full((3, 2), 0.3))
    for seed, options in (
        ([1, 2, -1], None),
        ([1, 2.5, 3], None),
        (None, {"reset_mask": [0, 1, 1]}),
    ):
        with pytest.raises(ValueError):
            vec.reset(seed=seed, options=options)
    np.testing.assert_array_equal(vec.step(np.zeros((3, 2)))[0], twin.step(np.zeros((3, 2)))[0])
    single = ResidualEnv("paper")
    single.reset(seed=0)
    for seed in (1.5, True, -2, "1"):
        with pytest.raises(ValueError, match="seed"):
            single.reset(seed=seed)
    np.testing.assert_array_equal(single.reset(seed=np.int64(3))[0], single.reset(seed=3)[0])


def _steps_to_divergence_under_big() -> int:
    env = DeadZoneArmEnv("paper")
    env.reset(seed=1)
    for k in range(1, 1000):
        if env.step(BIG)[2]:
            return k
    raise AssertionError("no divergence")


def test_episode_book_truncates_on_the_last_step_even_when_terminated() -> None:
    from dzarm.envs.episodes import EpisodeBook

    book = EpisodeBook(3, 2)
    book.start(np.arange(3))
    assert [x.tolist() for x in book.advance(np.array([True, False, False]))] == [
        [True, False, False],
        [False, False, False],
    ]
    terminated, truncated = book.advance(np.array([False, True, False]))
    assert terminated.tolist() == [False, True, False]  # arm 0 ended already
    assert truncated.tolist() == [False, True, True]  # TimeLimit: the last step truncates


def test_divergence_on_the_last_step_matches_time_limit_and_sync_vector_env() -> None:
    """Sub-env 1 diverges exactly on its last step: terminated and truncated, as Gymnasium does."""
    limit, n = _steps_to_divergence_under_big(), 3
    native = make_vec(n, max_episode_steps=limit)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # passive-checker notes on the float64 torque space
        reference = gym.make_vec(
            ENV_ID,
            num_envs=n,
            vectorization_mode="sync",
            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
            max_episode_steps=limit,
        )
    native.reset(seed=0)
    reference.reset(seed=0)
    actions = np.zeros((n, 2))
    actions[1] = BIG
    for _ in range(limit):
        a = native.step(actions)
        b = reference.step(actions)
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[2].tolist() == [False, True, False] and a[3].tolist() == [True, True, True]
    venv = SB3VecEnv(make_vec(n, max_episode_steps=limit))  # SB3 must not bootstrap a divergence
    venv.reset()
    for _ in range(limit):
        _, _, dones, infos = venv.step(actions)
    assert dones.all() and [item["TimeLimit.truncated"] for item in infos] == [True, False, True]
