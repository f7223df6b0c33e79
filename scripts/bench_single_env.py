"""Single-env steps per second: DeadZoneArm-v0 against Gymnasium's Acrobot-v1, same method.

Both go through ``gym.make`` with its default wrappers and step pre-drawn random actions.
Usage: ``python scripts/bench_single_env.py [--steps N]``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np


def steps_per_second(env_id: str, steps: int, repeats: int = 3) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    if isinstance(env.action_space, gym.spaces.Box):
        # small torques keep the arm on a sane trajectory for the whole run
        actions = list(rng.uniform(-1.0, 1.0, (steps, *env.action_space.shape)))
    for a in actions[:1000]:  # warm-up (JIT, caches)
        env.step(a)
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        best = max(best, steps / (time.perf_counter() - start))
    env.close()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per timed repeat")
    args = parser.parse_args()
    import envs  # noqa: F401  (registers DeadZoneArm-v0)

    arm = steps_per_second("DeadZoneArm-v0", args.steps)
    acrobot = steps_per_second("Acrobot-v1", args.steps)
    print(f"DeadZoneArm-v0 : {arm:10.0f} steps/s")
    print(f"Acrobot-v1     : {acrobot:10.0f} steps/s")
    print(f"ratio          : {arm / acrobot:10.2f}x")


if __name__ == "__main__":
    main()
