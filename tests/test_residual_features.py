"""The agent's features scale by each episode's own reference (eq. 49's A and w), in the
residual env and in the harness alike."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from dzarm.envs import SCENARIOS, Reference
from dzarm.eval.harness import run_batch
from dzarm.train.residual import ResidualController
from dzarm.train.residual_env import ResidualEnv

SLOW = replace(
    SCENARIOS["paper"],
    name="slow-reference",
    episode_seconds=0.5,
    reference=Reference(amplitude=(0.5, -1.0), frequency=2.0),
)


def _reference_features(obs: np.ndarray, t: float, reference: Reference) -> None:
    """Entries 4-9: theta_d / |A|, dtheta_d / (|A| w), ddtheta_d / (|A| w^2)."""
    sign, wt = np.sign(reference.amplitude), reference.frequency * t
    atol = 1e-12 if obs.dtype == np.float64 else 1e-7  # the env's float32: half an ulp of 1
    np.testing.assert_allclose(obs[4:6], sign * np.sin(wt), atol=atol)
    np.testing.assert_allclose(obs[6:8], sign * np.cos(wt), atol=atol)
    np.testing.assert_allclose(obs[8:10], -sign * np.sin(wt), atol=atol)


def test_env_features_use_the_episode_reference() -> None:
    env = ResidualEnv(SLOW)
    obs, _ = env.reset(seed=0)
    _reference_features(obs, 0.0, SLOW.reference)
    for _ in range(5):
        obs, *_, info = env.step(np.zeros(2))
    _reference_features(obs, info["time"], SLOW.reference)


class Spy:
    def __init__(self) -> None:
        self.calls: list[np.ndarray] = []

    def predict(
        self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        self.calls.append(np.array(obs))
        return np.zeros((len(obs), 2)), None


def test_harness_gives_the_controller_each_arm_reference() -> None:
    spy = Spy()
    run_batch([ResidualController(spy)], SLOW, [0, 1], seconds=0.05)
    assert len(spy.calls) == 2 * 5  # two arms, 100 steps, hold 20
    for k, call in enumerate(spy.calls):
        _reference_features(call[0], (k // 2) * 20 * 5e-4, SLOW.reference)


def test_the_error_scale_sets_what_the_agent_reads_of_the_error() -> None:
    """error_scale s: the error features are e / s and de / (10 s), clipped at 10; the other
    features do not change. Bad scales are clear errors; recipes without it read 1 mrad."""
    import pytest

    from dzarm.train.residual import (
        ERROR_SCALE,
        OBS_CLIP,
        ResidualConfig,
        agent_observation,
    )

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(6, 10))
    obs[:, :4] = rng.normal(scale=1e-5, size=(6, 4))  # small errors: theta, dtheta near 0
    obs[:, 4:8] = 0.0  # theta_d = dtheta_d = 0: the errors are theta and dtheta
    beta = np.ones((6, 2))
    coarse = agent_observation(obs, beta)
    fine = agent_observation(obs, beta, error_scale=ERROR_SCALE / 100)
    assert np.allclose(fine[:, :4], np.clip(100 * coarse[:, :4], -OBS_CLIP, OBS_CLIP))
    assert np.array_equal(fine[:, 4:], coarse[:, 4:])
    assert np.abs(coarse[:, :4]).max() < 0.1 < np.abs(fine[:, :4]).max()
    for bad in (0.0, -1e-3, float("nan"), True, "1e-3"):
        with pytest.raises(ValueError, match="error_scale"):
            ResidualConfig(error_scale=bad)  # type: ignore[arg-type]
    assert ResidualConfig().error_scale == ERROR_SCALE
