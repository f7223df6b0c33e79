"""One side of ``dzarm speed --against``: times runs on request, in its own process.

Run as ``python -c SOURCE ROOT N STEPS SEEDS`` with a ``dzarm/`` folder of links to ROOT's four
layer folders first on ``PYTHONPATH`` (:mod:`dzarm.eval.speed_against`), so that it imports that
tree's code. It uses only entry points both trees have: ``gym.make_vec`` of
``dzarm/DeadZoneArm-v1``, ``make_controller`` and ``dzarm.eval.harness.evaluate``. After one
untimed run of each measurement it prints ``ready``; then each line ``closed_loop`` or ``suite``
on stdin is answered with one JSON line ``{"rate": arm-steps per second}``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ARM_ID = "dzarm/DeadZoneArm-v1"


def _period(env: Any) -> float:
    """The env's control period [s], under either name a tree gives it."""
    value = getattr(env, "control_period", None)
    return float(value if value is not None else env.dt)


def closed_loop(num_envs: int, steps: int) -> tuple[float, Callable[[], None]]:
    """``steps`` steps of the vector env under ``hinf`` (obs -> act -> step): (arm-steps, run)."""
    import gymnasium as gym

    from dzarm.controllers import make_controller

    env = gym.make_vec(ARM_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")
    controller = make_controller("hinf", _period(env))
    obs = env.reset(seed=0)[0]
    controller.reset(num_envs)

    def run() -> None:
        nonlocal obs
        for _ in range(steps):
            obs = env.step(controller.act(obs))[0]

    return float(num_envs * steps), run


def suite(seeds: list[int]) -> tuple[float, Callable[[], None]]:
    """Every ``test`` scenario x ``seeds`` x every analytic controller, untraced: (arm-steps, run).

    Analytic: registered, neither learned nor privileged (the oracle reads the truth).
    """
    from dzarm.controllers import CONTROLLERS
    from dzarm.envs import TEST_SET
    from dzarm.eval.harness import evaluate, total_steps

    names = [
        n
        for n, e in CONTROLLERS.items()
        if not (getattr(e, "learned", False) or getattr(e, "privileged", False))
    ]
    scenarios = list(TEST_SET)

    def run() -> None:
        evaluate(names, scenarios, seeds, traces=False)

    return float(total_steps(scenarios) * len(seeds) * len(names)), run


def main(argv: list[str]) -> int:
    """Check which tree was imported, warm up, then answer timing requests until stdin ends."""
    root, num_envs, steps = Path(argv[0]).resolve(), int(argv[1]), int(argv[2])
    seeds = [int(s) for s in argv[3].split(",") if s]
    import dzarm.envs

    where = Path(dzarm.envs.__file__).resolve()
    if not where.is_relative_to(root):
        print(f"imported {where}, not the tree at {root}", file=sys.stderr)
        return 3
    runs = {"closed_loop": closed_loop(num_envs, steps)}
    if seeds:
        runs["suite"] = suite(seeds)
    for _, run in runs.values():
        run()  # loads or compiles every kernel before the clock runs
    print("ready", flush=True)
    for line in sys.stdin:
        work, run = runs[line.strip()]
        start = time.perf_counter()
        run()
        print(json.dumps({"rate": work / (time.perf_counter() - start)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
