"""The RL task ``dzarm/DeadZoneArmTrack-v0`` (envs/task.py): checkers, the reward over the hold,
the episode end, the features, the vector env against Gymnasium's reference, and bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import dzarm.envs
from dzarm.controllers import make_controller
from dzarm.envs import TRACK_ID, DeadZoneArmEnv
from dzarm.envs.task import (
    INFO_KEYS,
    LOST_TRACKING,
    TASK_OBS_DIM,
    TASK_TORQUE_LIMIT,
    DeadZoneArmTrackEnv,
    DeadZoneArmTrackVectorEnv,
    TaskBatch,
    task_observation,
)

HOLD = 20
LIMIT = np.asarray(TASK_TORQUE_LIMIT)


def random_policy_lengths(scenario: str, episodes: int) -> list[int]:
    env = gym.make(TRACK_ID, scenario=scenario)
    env.action_space.seed(0)
    lengths = []
    for seed in range(episodes):
        env.reset(seed=seed)
        n, done = 0, False
        while not done:
            *_, terminated, truncated, _ = env.step(env.action_space.sample())
            n, done = n + 1, terminated or truncated
        lengths.append(n)
    return lengths


def test_the_task_passes_both_env_checkers() -> None:
    env = gym.make(TRACK_ID)
    assert env.observation_space.dtype == np.float32 and env.action_space.dtype == np.float32
    assert env.observation_space.shape == (TASK_OBS_DIM,) and env.action_space.shape == (2,)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no checker warning either
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(gym.make(TRACK_ID))


def test_spec_says_agent_steps_for_make_and_make_vec() -> None:
    assert gym.make(TRACK_ID).spec.max_episode_steps == 1000  # 10 s at 10 ms
    assert gym.make(TRACK_ID, hold=40).spec.max_episode_steps == 500
    vec = gym.make_vec(TRACK_ID, num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec, DeadZoneArmTrackVectorEnv) and vec.spec.max_episode_steps == 1000


def test_random_policy_no_longer_ends_within_the_first_steps() -> None:
    """Under action_space.sample() the raw env diverged within about 8 control steps (4 ms)."""
    lengths = random_policy_lengths("randomized", 20)
    # measured: mean 12.65 agent steps (126 ms), shortest 5; paper: mean 7.7, shortest 4
    assert np.mean(lengths) > 8 and min(lengths) >= 3


def test_reward_is_the_mean_of_the_raw_rewards_over_the_hold() -> None:
    task, raw = DeadZoneArmTrackEnv("sensor-noise"), DeadZoneArmEnv("sensor-noise")
    task.reset(seed=3)
    raw.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(15):
        a = rng.uniform(-0.05, 0.05, 2).astype(np.float32)
        obs, reward, terminated, truncated, info = task.step(a)
        rewards = [raw.step(a.astype(np.float64) * LIMIT)[1] for _ in range(HOLD)]
        assert reward == pytest.approx(np.mean(rewards), rel=1e-12)
        assert 0.0 <= reward <= 1.0 and not (terminated or truncated)
        np.testing.assert_array_equal(task.state, raw.state)
        np.testing.assert_allclose(info["tracking_error"], raw.state[:2] - raw._sim.obs[0, 4:6])
        assert obs.dtype == np.float32


def test_tracking_beats_every_early_end() -> None:
    """A controller that tracks earns far more than a policy that loses the arm: the reward is
    never negative, so steps an episode skips earn nothing."""
    batch = TaskBatch(2, dzarm.envs.get_scenario("paper"))
    batch.restart(np.arange(2), [0, 0])
    hinf = make_controller("hinf-proj")
    hinf.reset(2)
    crash = np.array([[1.0, -1.0]]) * LIMIT

    def torque(obs: np.ndarray, active: np.ndarray) -> np.ndarray:
        return np.where(np.arange(2)[:, None] == 0, hinf.act(obs), crash)

    returns, steps = np.zeros(2), np.zeros(2, dtype=int)
    while batch.book.active.any():
        was_active = batch.book.active.copy()
        reward, _terminated, _truncated, info = batch.run(torque)
        assert np.all((reward >= 0.0) & (reward <= 1.0))
        returns += reward
        steps += was_active
    assert steps[0] == 1000 and info["lost_tracking"][1] and not info["lost_tracking"][0]
    assert steps[1] < 10 and returns[1] <= steps[1]
    assert returns[0] > 50 * returns[1]
    assert returns[0] / 1000 > 0.6  # hinf-proj holds about 1 mrad on paper


def test_lost_tracking_terminates_with_the_error_in_info() -> None:
    env = DeadZoneArmTrackEnv("paper")
    env.reset(seed=0)
    for _k in range(200):
        _, _reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["lost_tracking"] and not info["diverged"]
    assert np.abs(info["tracking_error"]).max() > LOST_TRACKING
    with pytest.raises(RuntimeError, match="ended"):
        env.step(np.zeros(2))


def test_a_tracking_episode_is_truncated_at_the_scenario_length() -> None:
    batch = TaskBatch(1, dzarm.envs.get_scenario("paper"), hold=400)  # 0.2 s agent steps
    batch.restart(np.arange(1), [0])
    hinf = make_controller("hinf-proj")  # at every control step, through the torque source
    steps, done = 0, False
    while not done:
        _, terminated, truncated, info = batch.run(lambda obs, active: hinf.act(obs))
        steps, done = steps + 1, bool(terminated[0] or truncated[0])
    assert truncated[0] and not terminated[0] and steps == batch.max_episode_steps == 50
    assert info["time"][0] == pytest.approx(10.0)


def test_features_are_log_scaled_errors_and_scaled_signals() -> None:
    obs = np.zeros((3, 10))
    obs[:, 4:6] = 0.5  # theta_d
    obs[0, 0:2] = 0.5 + np.array([1e-3, -1.0])  # e = 1 mrad, -1 rad
    obs[1, 0] = np.nan  # a diverged arm
    last = np.array([[0.5, -0.5], [0.0, 0.0], [1.0, 1.0]])
    f = task_observation(obs, last)
    assert f.dtype == np.float32 and f.shape == (3, TASK_OBS_DIM)
    assert f[0, 0] == pytest.approx(np.log(2.0) / np.log(1001.0), rel=1e-6)
    assert f[0, 1] == pytest.approx(-1.0, rel=1e-6)
    assert np.all(np.isfinite(f)) and f[1, 0] == 0.0
    np.testing.assert_array_equal(f[:, 14:16], last.astype(np.float32))
    np.testing.assert_allclose(f[0, 8:10], [0.25, 0.25])


def test_sub_env_i_is_the_single_env_seeded_s_plus_i() -> None:
    n, steps = 3, 12
    vec = DeadZoneArmTrackVectorEnv(n, "randomized")
    obs, _ = vec.reset(seed=10)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-0.05, 0.05, (steps, n, 2)).astype(np.float32)
    rows = [obs]
    for a in actions:
        rows.append(vec.step(a)[0])
    for i in range(n):
        single = DeadZoneArmTrackEnv("randomized")
        first, _ = single.reset(seed=10 + i)
        np.testing.assert_array_equal(rows[0][i], first)
        for k in range(steps):
            np.testing.assert_array_equal(rows[k + 1][i], single.step(actions[k, i])[0])


def test_vector_env_matches_gymnasium_sync_vector_env_with_same_step_autoreset() -> None:
    n, limit, steps = 3, 6, 20
    native = gym.make_vec(
        TRACK_ID, num_envs=n, vectorization_mode="vector_entry_point", max_episode_steps=limit
    )
    reference = gym.make_vec(
        TRACK_ID,
        num_envs=n,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        max_episode_steps=limit,
    )
    rng = np.random.default_rng(2)
    actions = rng.uniform(-0.05, 0.05, (steps, n, 2)).astype(np.float32)
    actions[3:6, 1] = 1.0  # sub-env 1 loses tracking
    np.testing.assert_array_equal(native.reset(seed=5)[0], reference.reset(seed=5)[0])
    ends = 0
    for k in range(steps):
        a, b = native.step(actions[k]), reference.step(actions[k])
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"step {k}")
        for key in INFO_KEYS:
            np.testing.assert_array_equal(a[4][key], b[4][key], err_msg=f"{k} {key}")
            np.testing.assert_array_equal(a[4][f"_{key}"], b[4][f"_{key}"])
        assert ("final_obs" in a[4]) == ("final_obs" in b[4])
        if "final_obs" in a[4]:
            done = b[4]["_final_obs"]
            np.testing.assert_array_equal(a[4]["_final_obs"], done)
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(a[4]["final_obs"][i], b[4]["final_obs"][i])
                for key in INFO_KEYS:
                    fa, fb = a[4]["final_info"][key][i], b[4]["final_info"][key][i]
                    np.testing.assert_array_equal(fa, fb)
            ends += int(done.sum())
        assert not a[4]["lost_tracking"][1] or k in (4, 5)  # reset in the step it was lost
    assert ends >= n * (steps // limit)


@pytest.mark.parametrize(
    ("action", "match"),
    [(np.zeros(3), "shape"), (np.array([np.nan, 0.0]), "finite"), ("up", "real numbers")],
)
def test_bad_actions_are_clear_errors_and_change_nothing(action: object, match: str) -> None:
    env = DeadZoneArmTrackEnv("paper")
    env.reset(seed=0)
    before = env.state
    with pytest.raises(ValueError, match=match):
        env.step(action)
    np.testing.assert_array_equal(env.state, before)


def test_out_of_range_actions_are_clipped() -> None:
    a, b = DeadZoneArmTrackEnv("paper"), DeadZoneArmTrackEnv("paper")
    a.reset(seed=0)
    b.reset(seed=0)
    np.testing.assert_array_equal(a.step(np.array([5.0, -5.0]))[0], b.step(np.array([1, -1]))[0])


def test_step_before_reset_and_bad_arguments() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        DeadZoneArmTrackEnv().step(np.zeros(2))
    with pytest.raises(ValueError, match="hold"):
        DeadZoneArmTrackEnv(hold=0)
    with pytest.raises(ValueError, match="render_mode"):
        DeadZoneArmTrackEnv(render_mode="human")
    with pytest.raises(ValueError, match="scenario"):
        DeadZoneArmTrackEnv(scenario="nope")


def test_rgb_array_rendering_draws_the_arm() -> None:
    env = gym.make(TRACK_ID, scenario="paper", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0


def test_symlog_features_are_libm_log1p_with_sign_zero_and_nan_kept() -> None:
    """The error features of task_observation: sign(x) ln(1 + |x| / unit) / ln(1001), from a
    compiled loop (libm's log1p, not numpy's CPU-dispatched one); 0 stays 0, NaN becomes 0."""
    import math

    from dzarm.envs.task import task_observation

    rng = np.random.default_rng(1)
    obs = rng.normal(size=(500, 10)) * rng.choice([1e-7, 1e-3, 1.0], size=(500, 10))
    obs[0] = 0.0
    obs[1, 0] = np.nan
    features = task_observation(obs, np.zeros((500, 2)))[:, :4].astype(np.float64)
    e = obs[:, 0:2] - obs[:, 4:6]
    de = obs[:, 2:4] - obs[:, 6:8]
    for i in range(2, 500):
        for j, (x, unit) in enumerate(
            [(e[i, 0], 1e-3), (e[i, 1], 1e-3), (de[i, 0], 1e-2), (de[i, 1], 1e-2)]
        ):
            want = math.copysign(math.log1p(abs(x) / unit) / math.log1p(1e3), x)
            assert features[i, j] == np.float32(np.clip(want, -10, 10))
    assert (features[0] == 0.0).all()
    assert features[1, 0] == 0.0 and np.isfinite(features[1]).all()
