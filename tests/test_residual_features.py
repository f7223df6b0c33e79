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

SLOW = replace(SCENARIOS["paper"], name="slow-reference", episode_seconds=0.5,
               reference=Reference(amplitude=(0.5, -1.0), frequency=2.0))  # fmt: skip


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

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:  # fmt: skip
        self.calls.append(np.array(obs))
        return np.zeros((len(obs), 2)), None


def test_harness_gives_the_controller_each_arm_reference() -> None:
    spy = Spy()
    run_batch([ResidualController(spy)], SLOW, [0, 1], seconds=0.05)
    assert len(spy.calls) == 2 * 5  # two arms, 100 steps, hold 20
    for k, call in enumerate(spy.calls):
        _reference_features(call[0], (k // 2) * 20 * 5e-4, SLOW.reference)
