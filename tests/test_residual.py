"""Residual RL (docs/model.md §5): the composition, its three views (gym wrapper, vector env,
controller), exact reproduction of the base controller by a zero residual, the reward and
observation, and the ``dzarm train`` pipeline (checkpoints, resume, Ctrl-C, validation).

Training here is a smoke run of ~1k agent steps: it checks the plumbing, not learning.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import subprocess
import sys
import warnings
from dataclasses import fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import dzarm.train  # registers dzarm/ResidualDeadZoneArm-v1
from dzarm.controllers import DEFAULT_BOUNDS, make_controller
from dzarm.envs import SCENARIOS, DeadZoneArmEnv, Range, Reference
from dzarm.envs.batch import LOST_TRACKING, lost_tracking_reward
from dzarm.envs.scenarios import InitialState
from dzarm.eval.harness import EpisodeResult, run_batch, run_episode
from dzarm.train.config import TrainConfig
from dzarm.train.policy import load_residual_controller
from dzarm.train.residual import (
    AGENT_OBS_DIM,
    OBS_CLIP,
    ResidualComposer,
    ResidualConfig,
    ResidualController,
    agent_observation,
)
from dzarm.train.residual_env import (
    INFO_KEYS,
    ResidualEnv,
    ResidualVectorEnv,
    make_residual_env,
)
from dzarm.train.train import latest_checkpoint, train

DT = 5e-4
HOLD = 20
ALPHA = np.array([4.0, 1.0])
LIMIT = 1000.0  # N m, torque limit of 'paper' and 'randomized'

ARRAYS = ("t", "theta", "dtheta", "theta_d", "torque", "applied_torque", "tip", "reward")
"""Per-step arrays of an EpisodeResult compared bit for bit."""

SMOKE = TrainConfig(
    timesteps=1024,
    n_envs=2,
    n_steps=256,
    batch_size=256,
    n_epochs=1,
    eval_every=512,
    eval_seconds=2.5,
    eval_seeds=(1,),
    eval_scenarios=("paper",),
    checkpoint_every=512,
    out="unused",
    run_name="smoke",
)
"""A training run of 1024 agent steps (2 rollouts of 2 x 256), validated and saved every 512."""


class ZeroPolicy:
    """An SB3-style policy that always proposes the zero residual; counts its calls."""

    def __init__(self) -> None:
        self.calls: list[np.ndarray] = []

    def predict(
        self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        obs = np.asarray(obs)
        self.calls.append(obs.copy())
        return np.zeros((obs.shape[0], 2)), None


class RandomPolicy(ZeroPolicy):
    """Proposes fresh random residuals (scaled by ``scale``) at each call and remembers them."""

    def __init__(self, seed: int = 0, scale: float = 1.0) -> None:
        super().__init__()
        self.rng = np.random.default_rng(seed)
        self.scale = scale
        self.actions: list[np.ndarray] = []

    def predict(
        self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        super().predict(obs)
        action = self.scale * self.rng.uniform(-1.0, 1.0, (np.asarray(obs).shape[0], 2))
        self.actions.append(action)
        return action, None


def _assert_same_arrays(a: EpisodeResult, b: EpisodeResult, estimates: tuple[str, ...]) -> None:
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in estimates:
        np.testing.assert_array_equal(a.estimates[name], b.estimates[name], err_msg=name)


# --- 1. A zero residual is exactly the base controller ---------------------------------------


def test_zero_residual_env_reproduces_base_controller_bit_for_bit() -> None:
    """After agent step n the residual env's arm is in the state of the harness at control step
    20n, it commanded the harness's torques, and its reward is the mean of the harness's
    rewards over the hold."""
    seed, n_agent = 3, 40
    reference = run_episode("hinf-proj", "randomized", seed, seconds=(HOLD * n_agent + 1) * DT)
    env = gym.make("dzarm/ResidualDeadZoneArm-v1", base="hinf-proj", scenario="randomized")
    env.reset(seed=seed)
    for n in range(1, n_agent + 1):
        _, reward, terminated, truncated, info = env.step(np.zeros(2))
        assert not (terminated or truncated)
        k = HOLD * n
        expected = np.concatenate([reference.theta[k], reference.dtheta[k]])
        np.testing.assert_array_equal(env.unwrapped.state, expected, err_msg=f"agent step {n}")
        np.testing.assert_array_equal(info["commanded_torque"], reference.torque[k - 1])
        assert info["time"] == reference.t[k]
        total, sq = 0.0, np.zeros(2)
        for j in range(k - HOLD, k):  # the same order of additions as the env
            total += reference.reward[j]
            sq += reference.torque[j] ** 2
        assert reward == total / HOLD and 0.0 < reward <= 1.0
        np.testing.assert_array_equal(info["torque_rms"], np.sqrt(sq / HOLD))
        np.testing.assert_array_equal(
            info["tracking_error"], reference.theta[k] - reference.theta_d[k]
        )
        assert info["lost_tracking"] is False and info["diverged"] is False


def test_zero_residual_controller_reproduces_base_controller_in_harness() -> None:
    """ResidualController with a policy that proposes zeros gives the base controller's arrays."""
    policy = ZeroPolicy()
    results = run_batch(
        [ResidualController(policy), "hinf-proj"], "randomized", [0, 1], seconds=2.5
    )
    assert [r.controller for r in results] == ["residual", "residual", "hinf-proj", "hinf-proj"]
    for res, ref in zip(results[:2], results[2:], strict=True):
        assert res.seed == ref.seed
        assert not ref.metrics.diverged
        _assert_same_arrays(res, ref, estimates=("e_beta", "beta_a"))
        assert set(res.estimates) == {"e_beta", "beta_a"}
        assert res.metrics.rms_error == ref.metrics.rms_error
    assert len(policy.calls) == 2 * math.ceil(round(2.5 / DT) / HOLD)  # per arm


def test_finished_arms_cost_no_policy_calls_when_episodes_differ_in_length() -> None:
    """One batch holds a 1 s and a 2.5 s scenario: the residual asks its policy for each arm's
    own episode only, not for the finished arm while the other runs on."""
    from dzarm.eval.harness import evaluate

    short = dataclasses.replace(SCENARIOS["randomized"], name="short", episode_seconds=1.0)
    long = dataclasses.replace(SCENARIOS["randomized"], name="longer", episode_seconds=2.5)
    policy = ZeroPolicy()
    ev = evaluate([ResidualController(policy)], [short, long], [0])
    assert [len(e.t) for e in ev.episodes] == [round(1.0 / DT), round(2.5 / DT)]
    per_arm = [math.ceil(round(s / DT) / HOLD) for s in (1.0, 2.5)]
    assert len(policy.calls) == sum(per_arm)


# --- 2. Env checkers -------------------------------------------------------------------------

ALLOWED_WARNINGS = ("different from the unwrapped",)
"""check_env on a wrapper warns that it differs from its unwrapped env (the float32 spaces leave
no dtype warning)."""


def _unexpected(caught: list[warnings.WarningMessage]) -> list[str]:
    messages = [str(w.message) for w in caught]
    return [m for m in messages if not any(a in m for a in ALLOWED_WARNINGS)]


def test_sb3_check_env_passes() -> None:
    from stable_baselines3.common.env_checker import check_env

    env = gym.make("dzarm/ResidualDeadZoneArm-v1")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    assert _unexpected(caught) == []


def test_gymnasium_check_env_passes() -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make("dzarm/ResidualDeadZoneArm-v1")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert _unexpected(caught) == []


def test_registered_env_spaces_and_episode_length() -> None:
    env = gym.make("dzarm/ResidualDeadZoneArm-v1")
    assert isinstance(env.unwrapped, ResidualEnv)  # the residual env, not the arm env inside
    for e in (env, env.unwrapped):  # the agent's spaces all the way down
        assert e.observation_space.shape == (AGENT_OBS_DIM,)
        assert e.action_space.shape == (2,)
        assert e.observation_space.dtype == e.action_space.dtype == np.float32
        np.testing.assert_array_equal(e.observation_space.high, OBS_CLIP)
        np.testing.assert_array_equal(e.action_space.low, -1.0)
        np.testing.assert_array_equal(e.action_space.high, 1.0)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert set(info) == {*INFO_KEYS, "truth"}  # a reset's info has a step's keys
    assert info["time"] == 0.0 and not info["diverged"] and not info["lost_tracking"]
    # The episode ends at the scenario's own length whatever the hold; 20000 / 30 leaves a
    # last hold of 20 control steps.
    for scenario, hold, agent_steps in (
        ("paper", 20, 1000),
        ("paper", 50, 400),
        ("paper", 30, 667),
    ):
        env = gym.make("dzarm/ResidualDeadZoneArm-v1", scenario=scenario, hold=hold)
        assert env.spec is not None and env.spec.max_episode_steps == agent_steps  # not 20,000
        env.reset(seed=0)
        steps, truncated = 0, False
        while not truncated and steps < agent_steps + 5:
            _, _, terminated, truncated, _ = env.step(np.zeros(2))
            assert not terminated
            steps += 1
        assert truncated and steps == agent_steps


def test_make_and_make_vec_report_the_episode_in_agent_steps() -> None:
    """``spec.max_episode_steps`` counts agent steps, for gym.make and gym.make_vec alike; the
    vector entry point takes the single env's keyword arguments."""
    short = gym.make("dzarm/ResidualDeadZoneArm-v1", scenario="paper", max_episode_steps=7)
    assert short.spec is not None and short.spec.max_episode_steps == 7  # TimeLimit's own
    kwargs = {
        "base": "hinf",
        "scenario": "paper",
        "hold": 50,
        "alpha": (2.0, 0.5),
        "control_period": 2.5e-4,
    }
    single = gym.make("dzarm/ResidualDeadZoneArm-v1", **kwargs)
    vec = gym.make_vec(
        "dzarm/ResidualDeadZoneArm-v1",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        **kwargs,
    )
    assert isinstance(vec, ResidualVectorEnv) and vec.num_envs == 3
    for env in (single.unwrapped, vec):
        assert env.config == ResidualConfig(base="hinf", hold=50, alpha=(2.0, 0.5))
        assert env.scenario.time.control_period == 2.5e-4
    assert single.spec is not None and vec.spec is not None
    assert single.spec.max_episode_steps == vec.spec.max_episode_steps == 40_000 // 50
    assert vec.spec.id == "dzarm/ResidualDeadZoneArm-v1"
    default = gym.make_vec(
        "dzarm/ResidualDeadZoneArm-v1",
        num_envs=2,
        scenario="paper",
        vectorization_mode="vector_entry_point",
    )
    assert default.spec is not None and default.spec.max_episode_steps == 1000
    capped = gym.make_vec(
        "dzarm/ResidualDeadZoneArm-v1",
        num_envs=2,
        max_episode_steps=5,
        vectorization_mode="vector_entry_point",
    )
    assert capped.spec is not None and capped.spec.max_episode_steps == 5
    with pytest.raises(ValueError, match="render"):
        gym.make_vec(
            "dzarm/ResidualDeadZoneArm-v1",
            num_envs=2,
            render_mode="rgb_array",
            vectorization_mode="vector_entry_point",
        )


# --- 3. The vector env is the single env, arm by arm -----------------------------------------


def test_vector_env_matches_single_envs() -> None:
    """Arm i of ResidualVectorEnv reset with seed s is ResidualEnv reset with seed s + i."""
    n, seed, steps = 3, 10, 50
    vec = ResidualVectorEnv(n, "randomized")
    singles = [make_residual_env(scenario="randomized") for _ in range(n)]
    obs, _ = vec.reset(seed=seed)
    assert obs.shape == (n, AGENT_OBS_DIM)
    for i, env in enumerate(singles):
        single_obs, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], single_obs)
    rng = np.random.default_rng(0)
    for step in range(steps):
        actions = rng.uniform(-1.0, 1.0, (n, 2))
        obs, reward, terminated, truncated, _ = vec.step(actions)
        for i, env in enumerate(singles):
            single_obs, single_reward, term, trunc, _ = env.step(actions[i])
            np.testing.assert_array_equal(obs[i], single_obs, err_msg=f"arm {i} step {step}")
            assert reward[i] == single_reward, (i, step)
            assert (terminated[i], truncated[i]) == (term, trunc) == (False, False)


def _compare_sub_env_0(vec: ResidualVectorEnv, single: ResidualEnv, steps: int, seed: int) -> int:
    """Step both with the same actions for arm 0; assert equality; return episodes ended."""
    obs, _ = vec.reset(seed=seed)
    single_obs, _ = single.reset(seed=seed)
    np.testing.assert_array_equal(obs[0], single_obs)
    rng, ended = np.random.default_rng(seed), 0
    for step in range(steps):
        actions = rng.uniform(-1.0, 1.0, (vec.num_envs, 2))
        obs, reward, terminated, truncated, info = vec.step(actions)
        s_obs, s_reward, s_term, s_trunc, s_info = single.step(actions[0])
        assert (terminated[0], truncated[0], reward[0]) == (s_term, s_trunc, s_reward), step
        done = bool(terminated[0] or truncated[0])
        # An arm that ended has restarted: its step's info is in final_info (SAME_STEP).
        step_info = info["final_info"] if done else info
        for key in INFO_KEYS:
            np.testing.assert_array_equal(step_info[key][0], s_info[key], err_msg=f"{key} {step}")
        if done:
            ended += 1
            assert info["_final_obs"][0] and info["final_info"]["_time"][0]
            np.testing.assert_array_equal(info["final_obs"][0], s_obs)
            s_obs, s_info = single.reset()  # the vector env autoresets; its arm's stream goes on
            for key in INFO_KEYS:
                np.testing.assert_array_equal(info[key][0], s_info[key], err_msg=f"reset {key}")
        np.testing.assert_array_equal(obs[0], s_obs, err_msg=f"step {step}")
    return ended


def test_single_env_is_sub_env_0_when_the_hold_does_not_divide_the_episode() -> None:
    """100 control steps with hold 30: agent episodes of 4 steps (30, 30, 30, 10)."""
    short = dataclasses.replace(SCENARIOS["randomized"], name="short", episode_seconds=0.05)
    config = ResidualConfig(hold=30)
    vec, single = ResidualVectorEnv(3, short, config), ResidualEnv(short, config)
    assert vec.max_episode_steps == 4
    assert _compare_sub_env_0(vec, single, steps=10, seed=8) == 2  # truncated at steps 4 and 8
    single.reset(seed=0)
    for _ in range(4):
        *_, truncated, info = single.step(np.zeros(2))
    assert truncated and info["time"] == pytest.approx(100 * DT)


def test_single_env_is_sub_env_0_when_the_arm_loses_tracking_mid_hold() -> None:
    """Paper-exact hinf at 1 kHz diverges (docs/model.md §4): it loses tracking first, here at a
    step inside a hold."""
    config = ResidualConfig(base="hinf", hold=30)
    vec = ResidualVectorEnv(3, "randomized", config, control_period=1e-3)
    single = ResidualEnv("randomized", config, control_period=1e-3)
    single.reset(seed=5)
    terminated, steps = False, 0
    while not terminated:
        *_, terminated, truncated, info = single.step(np.zeros(2))
        steps += 1
        assert not truncated
    control_steps = round(info["time"] / 1e-3)
    assert info["lost_tracking"] and not info["diverged"]
    assert np.abs(info["tracking_error"]).max() > LOST_TRACKING
    assert control_steps % 30 != 0 and control_steps < 30 * steps
    with pytest.raises(RuntimeError, match="ended"):
        single.step(np.zeros(2))
    assert _compare_sub_env_0(vec, single, steps=3 * steps, seed=5) >= 2


def test_vector_env_reset_mask_restarts_only_those_arms() -> None:
    vec = ResidualVectorEnv(2, "randomized")
    vec.reset(seed=1)
    moved, *_ = vec.step(np.full((2, 2), 0.3))
    obs, _ = vec.reset(seed=[9, None], options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs[0], make_residual_env(scenario="randomized").reset(seed=9)[0])
    np.testing.assert_array_equal(obs[1], moved[1])
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([True])})


def test_vector_env_reset_seed_list_and_truncation() -> None:
    vec = ResidualVectorEnv(2, "paper", max_episode_steps=3)
    obs, _ = vec.reset(seed=[5, 7])
    single = make_residual_env(scenario="paper")
    np.testing.assert_array_equal(obs[1], single.reset(seed=7)[0])
    for _ in range(2):
        _, _, terminated, truncated, info = vec.step(np.zeros((2, 2)))
        assert not truncated.any() and not terminated.any() and "final_obs" not in info
    _, _, terminated, truncated, info = vec.step(np.zeros((2, 2)))
    assert truncated.all() and not terminated.any()
    assert info["_final_obs"].all() and info["final_obs"][0].shape == (AGENT_OBS_DIM,)


WILD = dataclasses.replace(
    SCENARIOS["randomized"],
    name="wild",
    episode_seconds=0.1,
    initial=InitialState(theta_offset=Range(-0.6, 0.6), dtheta_offset=Range(-55.0, 55.0)),
)
"""Episodes of 200 control steps (7 agent steps at hold 30, the last of 20) that often start
beyond LOST_TRACKING or the rate bound: every way an episode ends, within a few steps."""


def _assert_infos_equal(a: dict[str, Any], b: dict[str, Any], where: str) -> None:
    assert set(a) == set(b), (where, set(a) ^ set(b))
    for key in a:
        if key in ("truth", "final_obs", "final_info"):
            continue
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{where} {key}")
        assert a[key].dtype == b[key].dtype, (where, key)
    assert list(a["truth"]) == list(b["truth"]), where


def test_vector_env_matches_gymnasium_sync_vector_env_with_same_step_autoreset() -> None:
    """Gymnasium's reference SAME_STEP implementation over the single env is the oracle: obs,
    rewards, flags and the whole info (masks, final_obs, final_info) agree, through ends by
    divergence, lost tracking and truncation."""
    n, steps = 3, 30
    kwargs = {"scenario": WILD, "hold": 30}
    native = gym.make_vec(
        "dzarm/ResidualDeadZoneArm-v1",
        num_envs=n,
        vectorization_mode="vector_entry_point",
        **kwargs,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the passive checker's notes
        reference = gym.make_vec(
            "dzarm/ResidualDeadZoneArm-v1",
            num_envs=n,
            vectorization_mode="sync",
            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
            **kwargs,
        )
        obs_a, info_a = native.reset(seed=17)
        obs_b, info_b = reference.reset(seed=17)
        np.testing.assert_array_equal(obs_a, obs_b)
        assert obs_a.dtype == obs_b.dtype == np.float32
        _assert_infos_equal(info_a, info_b, "reset")
        rng = np.random.default_rng(0)
        ends = {"diverged": 0, "lost_tracking": 0, "truncated": 0}
        for k in range(steps):
            actions = rng.uniform(-1.0, 1.0, (n, 2)).astype(np.float32)
            a, b = native.step(actions), reference.step(actions)
            for x, y, name in zip(
                a[:4], b[:4], ("obs", "reward", "terminated", "truncated"), strict=True
            ):
                np.testing.assert_array_equal(x, y, err_msg=f"{k} {name}")
                assert x.dtype == y.dtype, name
            info_a, info_b = a[4], b[4]
            _assert_infos_equal(info_a, info_b, f"step {k}")
            if "final_obs" in info_a:
                done = info_b["_final_obs"]
                np.testing.assert_array_equal(info_a["_final_obs"], done)
                for i in np.flatnonzero(done):
                    np.testing.assert_array_equal(info_a["final_obs"][i], info_b["final_obs"][i])
                final_a, final_b = info_a["final_info"], info_b["final_info"]
                assert set(final_a) == set(final_b)
                for key in (*INFO_KEYS, "truth"):
                    np.testing.assert_array_equal(final_a[f"_{key}"], final_b[f"_{key}"])
                    if key == "truth":
                        assert list(final_a[key][done]) == list(final_b[key][done]), k
                    else:
                        np.testing.assert_array_equal(final_a[key][done], final_b[key][done])
                ends["diverged"] += int(final_a["diverged"][done].sum())
                ends["lost_tracking"] += int(final_a["lost_tracking"][done].sum())
                ends["truncated"] += int(a[3].sum())
    assert min(ends.values()) > 0, ends


# --- 4. Reward, observation, action ----------------------------------------------------------


def test_reward_is_the_mean_of_the_inner_rewards_over_the_hold() -> None:
    """Manual loop: arm env + base controller + clip(tau_base + alpha a), same seed and actions."""
    seed = 4
    wrapped = make_residual_env(scenario="randomized")
    arm = DeadZoneArmEnv("randomized")
    base = make_controller("hinf-proj")
    base.reset(1)
    obs, _ = wrapped.reset(seed=seed)
    arm_obs, _ = arm.reset(seed=seed)
    features = agent_observation(arm_obs[None], np.zeros((1, 2)))[0]
    np.testing.assert_array_equal(obs, features.astype(np.float32))
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = rng.uniform(-1.2, 1.2, 2)  # partly out of range: clipped
        obs, reward, *_ = wrapped.step(a)
        total = 0.0
        for _ in range(HOLD):
            tau = np.clip(base.act(arm_obs) + ALPHA * np.clip(a, -1, 1), -LIMIT, LIMIT)
            arm_obs, r, *_ = arm.step(tau)
            total += r
        assert reward == total / HOLD and 0.0 <= reward <= 1.0
        beta_a = base.estimates()["beta_a"]
        features = agent_observation(arm_obs[None], beta_a)[0]
        np.testing.assert_array_equal(obs, features.astype(np.float32))  # rounded once
        assert obs.shape == (AGENT_OBS_DIM,) and obs.dtype == np.float32
        assert np.all(np.abs(obs) <= OBS_CLIP)


def test_observation_clip_and_a_small_reward_far_off_reference() -> None:
    env = make_residual_env(scenario="paper")
    obs, _ = env.reset(seed=0, options={"initial_state": [0.3, -0.3, 0.0, 0.0]})
    assert obs.shape == (AGENT_OBS_DIM,)
    np.testing.assert_array_equal(obs[:2], [OBS_CLIP, -OBS_CLIP])  # errors of 300 mrad
    obs, reward, terminated, _, info = env.step(np.zeros(2))
    assert 0.0 < reward < 0.05  # the reward at 0.3 rad is 0.025 (docs/model.md §7)
    assert not terminated and not info["lost_tracking"]
    assert np.all(np.abs(obs) <= OBS_CLIP) and np.abs(obs).max() == OBS_CLIP
    assert info["torque_rms"].shape == info["tracking_error"].shape == (2,)


def _first_control_step(x0: list[float]) -> tuple[float, dict[str, Any]]:
    """The arm env's reward and info after one step of hinf-proj from ``x0`` (seed 0)."""
    arm, base = DeadZoneArmEnv("paper"), make_controller("hinf-proj")
    base.reset(1)
    arm_obs, _ = arm.reset(seed=0, options={"initial_state": x0})
    _, r, _, _, info = arm.step(np.clip(base.act(arm_obs), -LIMIT, LIMIT))
    return r, info


@pytest.mark.parametrize(
    ("x0", "lost", "diverged"),
    [([0.6, 0.0, 0.0, 0.0], True, False), ([0.0, -0.7, 0.0, 0.0], True, False),
     ([0.0, 0.0, 60.0, 0.0], False, True), ([0.0, 1.2, 60.0, 0.0], True, True)],
)  # fmt: skip
def test_lost_tracking_and_divergence_end_the_episode_at_the_control_step(
    x0: list[float], lost: bool, diverged: bool
) -> None:
    """An arm beyond LOST_TRACKING (0.5 rad) or the divergence bounds ends at the first control
    step: terminated, flagged, and the one step's reward divided by the whole hold."""
    env = make_residual_env(scenario="paper")
    env.reset(seed=0, options={"initial_state": x0})
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated and not truncated
    assert (info["lost_tracking"], info["diverged"]) == (lost, diverged)
    assert info["time"] == pytest.approx(DT)  # the arm stopped at its first control step
    r, arm_info = _first_control_step(x0)
    assert reward == r / HOLD  # a short hold earns less
    np.testing.assert_array_equal(info["tracking_error"], env.state[:2] - Reference()(DT)[0])
    assert (np.abs(info["tracking_error"]).max() > LOST_TRACKING) == lost
    np.testing.assert_array_equal(info["commanded_torque"], arm_info["commanded_torque"])
    with pytest.raises(RuntimeError, match="ended"):
        env.step(np.zeros(2))


def test_no_step_that_lost_tracking_earns_the_lost_tracking_reward_bound() -> None:
    """The residual batch tests for lost tracking only on steps whose reward is below
    ``lost_tracking_reward``: every step that lost tracking is, with the kernel's rounding,
    whatever the torque and however the error splits between the joints."""
    from dzarm.envs.batch import ArmBatch

    n, rng = 400, np.random.default_rng(3)
    qd, dqd, _ = Reference()(0.0)
    sim = ArmBatch(n, SCENARIOS["paper"])
    for i in range(n):
        e = rng.uniform(0.49, 0.51) * rng.choice([-1.0, 1.0], 2) * [1.0, rng.uniform(0.0, 1.0)]
        x0 = np.concatenate([qd + e[rng.permutation(2)], dqd])
        sim.restart([i], [0] * n, tuple(float(v) for v in x0))
    sim.step(rng.uniform(-30.0, 30.0, (n, 2)) * rng.choice([0.0, 1.0], (n, 1)))
    error = np.abs(sim.state[:, :2] - sim.obs[:, 4:6]).max(axis=1)
    lost = error > LOST_TRACKING
    assert 0 < lost.sum() < n
    assert np.all(sim.reward[lost] < lost_tracking_reward(sim.reward_params))
    assert lost_tracking_reward(sim.reward_params) == pytest.approx(0.0187, abs=1e-4)


def test_just_inside_lost_tracking_goes_on() -> None:
    env = make_residual_env(scenario="paper")
    env.reset(seed=0, options={"initial_state": [0.45, 0.0, 0.0, 0.0]})
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert not (terminated or truncated or info["lost_tracking"])
    assert 0.0 < reward < 0.1 and np.abs(info["tracking_error"]).max() < LOST_TRACKING


def test_a_crash_never_beats_tracking_for_the_agent() -> None:
    """The agent's return over a 10 s paper episode with a zero residual (hinf-proj) exceeds
    the agent steps of any episode that ends early, the most such an episode can earn."""
    env = make_residual_env(scenario="paper")
    env.reset(seed=0)
    tracking, steps, done = 0.0, 0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(np.zeros(2))
        assert 0.0 < reward <= 1.0
        tracking += reward
        steps += 1
        done = terminated or truncated
    assert truncated and not terminated and steps == env.max_episode_steps == 1000
    assert tracking > 0.6 * steps  # so any episode shorter than 600 agent steps earns less
    env.reset(seed=0, options={"initial_state": [0.0, 0.0, 60.0, 0.0]})
    _, crash, terminated, _, _ = env.step(np.ones(2))
    assert terminated and crash <= 1.0 / HOLD < tracking


def test_out_of_range_action_is_clipped() -> None:
    envs_ = [make_residual_env(scenario="randomized") for _ in range(2)]
    for env in envs_:
        env.reset(seed=2)
    for a in ([5.0, -3.0], [-1.5, 0.25], [1.0, 1e9]):
        clipped = np.clip(a, -1.0, 1.0)
        out_big = envs_[0].step(np.array(a))
        out_clipped = envs_[1].step(clipped)
        np.testing.assert_array_equal(out_big[0], out_clipped[0])
        assert out_big[1] == out_clipped[1]
        np.testing.assert_array_equal(envs_[0].composer.residual, clipped[None])


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), np.zeros(()), np.zeros((2, 2))])
def test_wrong_action_shape_raises(action: np.ndarray) -> None:
    env = make_residual_env(scenario="paper")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(action)


def test_non_finite_action_raises_and_step_before_reset() -> None:
    env = make_residual_env(scenario="paper")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


# --- 5. The composition tau = clip(tau_base + alpha a) and the hold --------------------------


def test_residual_config_defaults_and_validation() -> None:
    config = ResidualConfig()
    assert config.base == "hinf-proj" and config.hold == HOLD
    assert config.alpha == (4.0, 1.0) == DEFAULT_BOUNDS.b_r_max
    for bad in (
        {"hold": 0},
        {"hold": 2.5},
        {"alpha": (1.0,)},
        {"alpha": (1.0, 0.0)},
        {"alpha": (1.0, math.nan)},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ResidualConfig(**bad)  # type: ignore[arg-type]


def test_composer_torque_is_clipped_sum_and_held() -> None:
    """Against a separate base controller fed the same observations, for 3 arms."""
    n, limit = 3, (3.0, 0.8)
    composer = ResidualComposer(ResidualConfig(), n, DT, limit)
    base = make_controller("hinf-proj")
    base.reset(n)
    rng = np.random.default_rng(0)
    a = np.array([[1.0, -1.0], [0.3, 0.7], [-0.5, 0.05]])
    composer.set_action(a)
    clipped = unclipped = 0
    t = rng.uniform(0.0, 2.0, n)[:, None]
    qd = np.array([0.9, -1.8]) * np.sin(4.0 * t)  # on the eq. 49 reference, off by ~mrad
    dqd, ddqd = np.array([3.6, -7.2]) * np.cos(4.0 * t), np.array([-14.4, 28.8]) * np.sin(4 * t)
    for _ in range(HOLD):  # the action is held for the whole hold
        noise = 1e-3 * rng.standard_normal((n, 4))
        obs = np.concatenate([qd + noise[:, :2], dqd + 10 * noise[:, 2:], qd, dqd, ddqd], axis=1)
        tau = composer.torque(obs)
        raw = base.act(obs) + ALPHA * a
        np.testing.assert_array_equal(tau, np.clip(raw, -np.array(limit), np.array(limit)))
        clipped += int((np.abs(raw) > limit).sum())
        unclipped += int((np.abs(raw) < limit).sum())
    assert clipped > 0 and unclipped > 0  # both branches of the saturation were exercised
    composer.set_action([[2.0, -7.0], [0.0, 0.0], [0.5, -1.5]])
    np.testing.assert_array_equal(composer.residual, [[1.0, -1.0], [0.0, 0.0], [0.5, -1.0]])
    with pytest.raises(ValueError, match="finite"):
        composer.set_action(np.full((n, 2), np.inf))


def test_composer_reset_mask_zeroes_only_those_residuals() -> None:
    composer = ResidualComposer(ResidualConfig(), 3, DT, (LIMIT, LIMIT))
    composer.set_action(np.full((3, 2), 0.5))
    composer.reset(np.array([False, True, False]))
    np.testing.assert_array_equal(composer.residual, [[0.5, 0.5], [0.0, 0.0], [0.5, 0.5]])
    composer.reset()
    np.testing.assert_array_equal(composer.residual, 0.0)


def test_controller_asks_policy_every_hold_steps() -> None:
    """100 control steps with hold 20: 5 predictions per arm, each on one arm's (1, 14) features
    (batch-independent: an arm's action never depends on the other arms of its batch)."""
    policy = ZeroPolicy()
    run_batch([ResidualController(policy)], "paper", [0, 1], seconds=100 * DT)
    assert len(policy.calls) == 2 * 5
    assert all(c.shape == (1, AGENT_OBS_DIM) for c in policy.calls)
    policy = ZeroPolicy()
    run_batch([ResidualController(policy, ResidualConfig(hold=7))], "paper", [0], seconds=0.05)
    assert len(policy.calls) == math.ceil(100 / 7)


def test_controller_torque_is_base_plus_held_residual() -> None:
    """A ResidualController driving the arm, against a base controller on the same observations:
    the difference is alpha times the policy's latest action, which changes every 20 steps."""
    arm = DeadZoneArmEnv("paper")
    obs, _ = arm.reset(seed=0)
    policy = RandomPolicy(seed=3, scale=1.5)  # partly out of [-1, 1]: the controller clips
    controller = ResidualController(policy)
    controller.reset(1)
    base = make_controller("hinf-proj")
    base.reset(1)
    for k in range(100):
        tau = controller.act(obs)
        tau_base = base.act(obs)
        assert len(policy.actions) == k // HOLD + 1
        held = np.clip(policy.actions[k // HOLD][0], -1.0, 1.0)
        np.testing.assert_array_equal(tau, np.clip(tau_base + ALPHA * held, -LIMIT, LIMIT))
        np.testing.assert_array_equal(controller.composer.residual[0], held)
        obs, *_ = arm.step(tau)
    assert controller.describe()["residual"] == dataclasses.asdict(ResidualConfig())


# --- 6. Training: artifacts, resume, Ctrl-C --------------------------------------------------


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One smoke training run (1024 agent steps); returns its run folder."""
    out = tmp_path_factory.mktemp("train")
    final = train(dataclasses.replace(SMOKE, out=str(out)), progress=False)
    assert final == out / "smoke" / "final_model.safetensors"
    return final.parent


def _checkpoint_steps(path: Path | None) -> int:
    """The agent steps a training-state checkpoint was taken at."""
    from dzarm.train.state import Snapshot

    assert path is not None
    return int(Snapshot.read(path).unpack()["model"]["counters"]["num_timesteps"])


def _no_nan_json(path: Path) -> Any:
    def reject(token: str) -> None:
        raise AssertionError(f"{path.name} contains {token}")

    return json.loads(path.read_text(), parse_constant=reject)


def test_train_writes_model_recipe_checkpoints_and_evaluations(smoke_run: Path) -> None:
    assert (smoke_run / "final_model.safetensors").is_file()
    recipe = _no_nan_json(smoke_run / "final_model.json")
    assert recipe["timesteps"] == 1024
    assert recipe["config"] == json.loads(
        json.dumps(dataclasses.asdict(dataclasses.replace(SMOKE, out=str(smoke_run.parent))))
    )
    assert recipe["validation"]["diverged"] == 0
    assert 0.0 < recipe["validation"]["rms_error"] < 1e-2  # rad; hinf-proj on 'paper': ~0.5 mrad
    config = _no_nan_json(smoke_run / "config.json")
    assert config["timesteps"] == 1024
    checkpoints = sorted(p.name for p in (smoke_run / "checkpoints").iterdir())
    assert checkpoints == ["checkpoint_1024.safetensors", "checkpoint_512.safetensors"]
    assert latest_checkpoint(smoke_run) == smoke_run / "checkpoints" / "checkpoint_1024.safetensors"
    evaluations = _no_nan_json(smoke_run / "evaluations.json")
    assert [e["timesteps"] for e in evaluations] == [512, 1024]
    for e in evaluations:
        # the validation error [rad], named for what it is: "score" is the 0-100 number
        assert set(e) >= {"timesteps", "wall_time", "rms_error", "per_scenario", "diverged"}
        assert "score" not in e and set(e["per_scenario"]) == {"paper"}
        assert math.isfinite(e["rms_error"]) and e["rms_error"] > 0.0
    assert (smoke_run / "best_model.safetensors").is_file()
    best = _no_nan_json(smoke_run / "best_model.json")
    assert best["validation"]["rms_error"] == min(e["rms_error"] for e in evaluations)


def test_a_validation_is_read_under_its_name_and_under_the_old_one() -> None:
    """The shipped recipes and runs written before the rename call the error "score"."""
    from dzarm.train.validation import validation_error

    assert validation_error({"rms_error": 2e-4, "score": 9.0}) == 2e-4
    assert validation_error({"score": 3e-4}) == 3e-4
    assert validation_error({"timesteps": 512}) is None
    shipped = json.loads((Path(dzarm.train.__file__).parent / "policies/residual.json").read_text())
    assert 0.0 < validation_error(shipped["validation"]) < 1e-3


def test_train_resume_continues_to_new_budget(
    smoke_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "smoke"
    shutil.copytree(smoke_run, run_dir)
    before = _no_nan_json(run_dir / "evaluations.json")
    config = dataclasses.replace(SMOKE, out=str(tmp_path), timesteps=2048, resume=True)
    final = train(config, progress=False)
    assert "resuming from" in capsys.readouterr().out
    recipe = _no_nan_json(final.with_suffix(".json"))
    assert recipe["timesteps"] == 2048
    assert recipe["config"]["resume"] is True and recipe["config"]["timesteps"] == 2048
    assert _checkpoint_steps(latest_checkpoint(run_dir)) == 2048
    evaluations = _no_nan_json(run_dir / "evaluations.json")
    assert evaluations[: len(before)] == before  # the earlier history is kept
    assert [e["timesteps"] for e in evaluations] == [512, 1024, 1536, 2048]
    assert latest_checkpoint(run_dir) == run_dir / "checkpoints" / "checkpoint_2048.safetensors"


def test_resume_without_checkpoint_raises(tmp_path: Path) -> None:
    config = dataclasses.replace(SMOKE, out=str(tmp_path), resume=True)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(config, progress=False)


def test_ctrl_c_saves_checkpoint_and_reraises(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import stable_baselines3 as sb3

    original = sb3.PPO.learn

    def interrupted(self: Any, total_timesteps: int, **kwargs: Any) -> Any:
        original(self, 256, **kwargs)  # one rollout of 2 x 128, then Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(sb3.PPO, "learn", interrupted)
    config = dataclasses.replace(
        SMOKE, out=str(tmp_path), n_steps=128, batch_size=128, eval_every=0
    )
    with pytest.raises(KeyboardInterrupt):
        train(config, progress=False)
    run_dir = tmp_path / "smoke"
    assert latest_checkpoint(run_dir) == run_dir / "checkpoints" / "checkpoint_256.safetensors"
    assert "interrupted" in capsys.readouterr().out
    assert not (run_dir / "final_model.safetensors").exists()
    assert _checkpoint_steps(latest_checkpoint(run_dir)) == 256


def test_trained_policy_loads_and_runs_in_harness(smoke_run: Path) -> None:
    controller = load_residual_controller(smoke_run / "final_model.safetensors")
    assert controller.config == SMOKE.residual
    result = run_episode(controller, "paper", 0, seconds=2.5)
    assert not result.metrics.diverged
    assert result.theta.shape == (round(2.5 / DT), 2)
    assert np.isfinite(result.metrics.rms_error).all()
    assert set(result.estimates) == {"e_beta", "beta_a"}


TINY_RUN = "--timesteps 64 --n-envs 1 --n-steps 64 --batch-size 64 --eval-every 0".split()
"""The smallest training run the CLI takes (a safety net should a refusal ever let it through)."""


def test_load_missing_policy_raises(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no residual policy"):
        load_residual_controller(tmp_path / "nope.zip")


# --- 7. TrainConfig validation and the CLI ---------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("algo", "nope", "algo"),
        ("timesteps", 0, "timesteps"),
        ("n_envs", 0, "n_envs"),
        ("hold", 0, "hold"),
        ("gamma", 0.0, "gamma"),
        ("gamma", 1.5, "gamma"),
        ("learning_rate", 0.0, "learning_rate"),
        ("base", "nope", "base"),
        ("scenario", "nope", "scenario"),
        ("eval_scenarios", ("paper", "nope"), "scenario"),
        ("alpha", (1.0, -1.0), "alpha"),
        ("eval_seconds", 2.0, "eval_seconds"),
        ("eval_seconds", 1.0, "eval_seconds"),
        ("eval_seconds", math.inf, "eval_seconds"),
        ("eval_seconds", math.nan, "eval_seconds"),
        ("learning_rate", math.inf, "learning_rate"),
        ("log_std_init", math.nan, "log_std_init"),
        ("gamma", math.nan, "gamma"),
        ("checkpoint_every", -1, "checkpoint_every"),
        ("eval_every", -5, "eval_every"),
        ("eval_every", 2.5, "eval_every"),
        ("timesteps", 10.5, "timesteps"),
        ("seed", 1.5, "seed"),
        ("seed", -1, "seed"),
        ("seed", True, "seed"),
        ("eval_seeds", (1, "2"), "eval_seeds"),
        ("net_arch", (64, 0), "net_arch"),
        ("run_name", "../escape", "run_name"),
        ("run_name", "a/b", "run_name"),
        ("run_name", "/abs", "run_name"),
        ("run_name", "..", "run_name"),
        ("run_name", ".", "run_name"),
        ("run_name", "a\\b", "run_name"),
    ],
)
def test_train_config_validation(field: str, value: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TrainConfig(**{field: value})


def test_train_config_errors_are_one_line_with_the_valid_range() -> None:
    for kwargs, expected in (
        ({"checkpoint_every": -1}, ">= 0"),
        ({"eval_seconds": math.inf}, "finite"),
        ({"run_name": "../x"}, "plain folder name"),
    ):
        with pytest.raises(ValueError) as info:
            TrainConfig(**kwargs)  # type: ignore[arg-type]
        message = str(info.value)
        assert "\n" not in message and expected in message and next(iter(kwargs)) in message
    assert TrainConfig(checkpoint_every=0, eval_every=0).checkpoint_every == 0  # 0 = never


def test_train_config_defaults_are_valid() -> None:
    config = TrainConfig()
    assert config.name == "residual-ppo-randomized-s0"
    assert config.residual == ResidualConfig()


def test_cli_bad_algo_exits_2_with_one_line_error(tmp_path: Path) -> None:
    # Safety flags: should validation ever let this through, the run is tiny and in tmp_path.
    cmd = [
        sys.executable,
        "-m",
        "dzarm.train.cli",
        "train",
        "--algo",
        "nope",
        "--out",
        str(tmp_path),
        *TINY_RUN,
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parent.parent
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and "algo" in errors[0] and "nope" in errors[0]
    assert not any(tmp_path.iterdir())


def test_cli_resume_without_checkpoint_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dzarm.train.cli import main

    argv = [
        "train",
        "--resume",
        "--out",
        str(tmp_path),
        *TINY_RUN,
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "Traceback" not in err


def test_cli_help_lists_every_train_config_field(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from dzarm.train.cli import main

    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    tokens = set(capsys.readouterr().out.replace(",", " ").split())
    missing = [f.name for f in fields(TrainConfig) if "--" + f.name.replace("_", "-") not in tokens]
    assert missing == []


# --- 8. Evaluation of a policy is deterministic ----------------------------------------------


def test_policy_evaluation_is_deterministic(smoke_run: Path) -> None:
    model = smoke_run / "final_model.safetensors"
    first = run_batch([load_residual_controller(model)], "randomized", [0, 1], seconds=2.5)
    controller = load_residual_controller(model)
    second = run_batch([controller], "randomized", [0, 1], seconds=2.5)
    third = run_batch([controller], "randomized", [0, 1], seconds=2.5)  # the same object again
    for a, b, c in zip(first, second, third, strict=True):
        _assert_same_arrays(a, b, estimates=("e_beta", "beta_a"))
        _assert_same_arrays(a, c, estimates=("e_beta", "beta_a"))
    # The trained policy does act: its torques differ from the base controller's.
    base = run_batch(["hinf-proj"], "randomized", [0], seconds=2.5)[0]
    assert np.abs(first[0].torque - base.torque).max() > 0.0


# --- The shipped policy ----------------------------------------------------------------------


def test_shipped_policy_loads_and_runs() -> None:
    """``residual`` of the registry: train/policies/residual.safetensors and its recipe."""
    controller = make_controller("residual")
    assert isinstance(controller, ResidualController)
    result, base = run_batch([controller, "hinf-proj"], "paper", [0], seconds=2.5)
    assert not result.metrics.diverged
    assert np.isfinite(result.metrics.rms_error).all()
    assert result.controller_info["residual"]["base"] == "hinf-proj"
    # Trained on top of hinf-proj, it must at least not be worse than hinf-proj on 'paper'.
    assert np.mean(result.metrics.rms_error) < np.mean(base.metrics.rms_error)


def test_cli_evaluates_a_saved_policy_by_path(
    smoke_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dzarm.train.cli import main

    model = smoke_run / "final_model.safetensors"
    spec = f"residual:{model}"
    argv = [
        "eval",
        "--controllers",
        f"hinf-proj,{spec}",
        "--out",
        str(tmp_path),
        "--no-plots",
        "--no-rerun",
    ]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert [e["controller"] for e in doc["episodes"]] == ["hinf-proj", spec]
    assert spec in capsys.readouterr().out
    expected = run_episode(load_residual_controller(model), "paper", 0)
    assert doc["episodes"][1]["rms_error"] == list(expected.metrics.rms_error)


@pytest.mark.parametrize(
    "suffix", ["missing.safetensors", "no-recipe.safetensors", "missing.zip", "no-recipe.zip"]
)
def test_cli_rejects_a_bad_policy_path_before_running(
    tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from dzarm.train.cli import main

    path = tmp_path / suffix
    if suffix.startswith("no-recipe"):
        path.write_bytes(b"not checked yet")
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--controllers", f"residual:{path}", "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert ("no residual policy" in err or "no recipe" in err) and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_residual_registers_itself_under_its_namespaced_ids() -> None:
    from dzarm.controllers import CONTROLLERS
    from dzarm.train import RESIDUAL_ENV_ID

    assert RESIDUAL_ENV_ID == "dzarm/ResidualDeadZoneArm-v1" and RESIDUAL_ENV_ID in gym.registry
    assert (
        CONTROLLERS["residual"].learned and CONTROLLERS["residual"].argument == "PATH.safetensors"
    )
    # v1 changed the reward: the v0 ids build nothing, and say which id to use.
    with pytest.raises(gym.error.DeprecatedEnv, match=re.escape(repr(RESIDUAL_ENV_ID))):
        gym.make("ResidualDeadZoneArm-v0")
    with warnings.catch_warnings(record=True), pytest.raises(gym.error.DeprecatedEnv) as info:
        warnings.simplefilter("always")  # Gymnasium also warns "out of date"
        gym.make("dzarm/ResidualDeadZoneArm-v0")
    assert f"Please use `{RESIDUAL_ENV_ID}` instead" in str(info.value)


def test_shipped_policy_is_found_as_package_data() -> None:
    from importlib import resources

    from dzarm.train.policy import shipped_policy

    with shipped_policy() as path:
        assert path.is_file() and path.with_suffix(".json").is_file()
        assert path.parent == Path(str(resources.files("dzarm.train.policies")))
