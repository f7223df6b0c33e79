"""Compile every numba kernel of the usual runs into numba's cache, ahead of the first run.

``python -m dzarm.eval.warmup`` (``make install`` runs it) takes the code paths of
``gym.make("dzarm/DeadZoneArm-v1")``, of ``dzarm eval`` of the shipped controllers with and
without figures or a recording, and of a run of analytic controllers only (one compiled
loop), on the scenario ``paper`` and the test set, with episodes of a few steps. The kernels
compile for the argument types of the full runs, which then load them from the cache. Without
it the first runs after an install compile them (:mod:`dzarm.envs.compiled`).
"""

from __future__ import annotations

import dataclasses
import time

import gymnasium as gym
import numpy as np

from dzarm.envs import ENV_ID, TEST_SET, get_scenario
from dzarm.eval.comparison import DEFAULT_CONTROLLERS
from dzarm.eval.harness import evaluate
from dzarm.eval.score import missing_anchors

WARMUP_SECONDS = 0.01
"""Each warm-up episode's length [s]: 20 control steps of 0.5 ms, enough to call every kernel
(the types they compile for do not depend on the length)."""


def warm_cache() -> None:
    """Run the usual code paths once on short episodes, which compiles their kernels."""
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.step(np.zeros(2))
    env.close()
    scenarios = [
        dataclasses.replace(get_scenario(name), episode_seconds=WARMUP_SECONDS)
        for name in ("paper", *TEST_SET)
    ]
    # the shipped controllers (a traced run compiles the estimates' recorder for the estimates
    # of each), the score's anchors among them
    shipped = [*DEFAULT_CONTROLLERS, "hinf+adzi", "residual-adzi"]
    everything = [*shipped, *missing_anchors(shipped)]
    analytic = ["hinf", "case1", "case1+v", "hinf-proj", "hinf+dzi", "hinf+adzi"]
    for names, traces in ((everything, True), (everything, False), (analytic, False)):
        evaluate(names, scenarios, [0], traces=traces)


def main() -> None:
    """``python -m dzarm.eval.warmup``: warm the cache and say how long it took."""
    start = time.perf_counter()
    warm_cache()
    print(
        f"dzarm: numba kernels compiled or loaded from the cache in "
        f"{time.perf_counter() - start:.1f} s"
    )


if __name__ == "__main__":
    main()
