"""Single-env steps per second: dzarm/DeadZoneArm-v1 against Gymnasium's Acrobot-v1, same method.

Both go through ``gym.make`` with its default wrappers and step pre-drawn actions: the arm under
``action_space.sample()`` and under small torques, Acrobot-v1 under its ``action_space.sample()``.
The measurement is :func:`dzarm.eval.speed_envs.single_env_comparison`, the one ``dzarm speed``
reports. Usage: ``python scripts/speed_single_env.py [--steps N] [--repeats N]``.
"""

from __future__ import annotations

import argparse

from dzarm.eval.speed_envs import format_single_env, single_env_comparison
from dzarm.eval.speed_settings import DEFAULT_REPEATS, DEFAULT_STEPS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="steps per timed repeat")
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS, help="timed repeats")
    args = parser.parse_args()
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    print(format_single_env(single_env_comparison(args.steps, args.repeats)))


if __name__ == "__main__":
    main()
