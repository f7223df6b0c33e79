"""The equal-budget tuning of PPO / SAC / TD3 on dzarm/DeadZoneArmTrack-v0 (docs/tuning.md).

Each configuration trains (``dzarm.train.train.train``, seed 0, 16 arms, torch on one thread)
for BUDGET seconds of this process's CPU time (``time.process_time``: one core, so other jobs
on a shared machine do not shorten it), stopping at the first agent step past it; then the
harness evaluates the final policy (``TrackController``) on ``paper`` seed 100 and
``randomized`` seeds 100000-100002, full length, never on the test set. One JSON per
configuration in OUT/results/; an existing one is skipped, so the run resumes.

Usage: ``python scripts/tune_track.py [BUDGET_S] [NAME_PREFIX] [--out=OUT]`` (BUDGET_S 120,
every configuration, OUT /tmp/tune-track by default). Run it in the background:
``nohup python scripts/tune_track.py 120 > tune.log 2>&1 &``; 18 configurations of 120 s took
42 min of training and evaluation here.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ARGS = [a for a in sys.argv[1:] if not a.startswith("--out")]
OUT = Path(
    next((a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--out=")), "/tmp/tune-track")
)
RESULTS = OUT / "results"
RUNS = OUT / "runs"
BUDGET = float(ARGS[0]) if ARGS else 120.0
ONLY = ARGS[1] if len(ARGS) > 1 else ""

COMMON = dict(
    task="track",
    scenario="randomized",
    n_envs=16,
    hold=20,
    seed=0,
    gamma=0.99,
    net_arch=(64, 64),
    eval_every=0,
    checkpoint_every=0,
    eval_seconds=2.1,
    eval_seeds=(100,),
    eval_scenarios=("paper",),
    timesteps=50_000_000,
    threads=1,
)
PPO = dict(
    algo="ppo", learning_rate=3e-4, n_steps=256, batch_size=1024, n_epochs=5, log_std_init=-1.0
)
OFF = dict(
    batch_size=256,
    buffer_size=300_000,
    learning_starts=1_000,
    train_freq=1,
    gradient_steps=1,
    tau=0.005,
)
SAC = dict(algo="sac", learning_rate=3e-4, ent_coef="auto", **OFF)
TD3 = dict(algo="td3", learning_rate=1e-3, action_noise=0.1, **OFF)

CONFIGS: dict[str, dict[str, Any]] = {
    "ppo-base": PPO,
    "ppo-logstd-2": {**PPO, "log_std_init": -2.0},
    "ppo-lr1e-3": {**PPO, "learning_rate": 1e-3},
    "ppo-net128": {**PPO, "net_arch": (128, 128)},
    "ppo-gamma0.95": {**PPO, "gamma": 0.95},
    "sac-base": SAC,
    "sac-gs4": {**SAC, "gradient_steps": 4},
    "sac-ent0.001": {**SAC, "ent_coef": "0.001"},
    "sac-lr1e-3": {**SAC, "learning_rate": 1e-3},
    "sac-gamma0.95": {**SAC, "gamma": 0.95},
    "td3-base": TD3,
    "td3-noise0.05": {**TD3, "action_noise": 0.05},
    "td3-noise0.2": {**TD3, "action_noise": 0.2},
    "td3-gs4": {**TD3, "gradient_steps": 4},
    "td3-lr3e-4": {**TD3, "learning_rate": 3e-4},
    # round 2: the two best levers of each algorithm together (td3: the lr the other way)
    "ppo-lr1e-3-logstd-2": {**PPO, "learning_rate": 1e-3, "log_std_init": -2.0},
    "sac-ent0.001-lr1e-3": {**SAC, "ent_coef": "0.001", "learning_rate": 1e-3},
    "td3-lr2e-3": {**TD3, "learning_rate": 2e-3},
}


def evaluate(model_path: Path) -> dict:
    from dzarm.eval.harness import run_batch
    from dzarm.train.policy import load_track_controller

    out = {}
    for scenario, seeds in (("paper", [100]), ("randomized", [100000, 100001, 100002])):
        results = run_batch([load_track_controller(model_path)], scenario, seeds)
        rms = np.array([r.metrics.rms_error for r in results])  # (seeds, 2) [rad]
        out[scenario] = {
            "rms_mrad": (1e3 * np.nanmean(rms, axis=0)).tolist(),
            "joint_mean_mrad": float(1e3 * np.nanmean(rms)),
            "diverged": int(sum(r.metrics.diverged for r in results)),
            "lost_tracking": int(sum(bool(r.metrics.lost_tracking) for r in results)),
        }
    worst = any(v["diverged"] for v in out.values())
    out["score_mrad"] = (
        float("inf")
        if worst
        else float(np.mean([out[s]["joint_mean_mrad"] for s in ("paper", "randomized")]))
    )
    return out


def run(name: str, settings: dict) -> None:
    import torch

    from dzarm.train import train as tr
    from dzarm.train.config import TrainConfig

    path = RESULTS / f"{name}.json"
    if path.is_file():
        print(f"{name}: done before, skipped", flush=True)
        return
    config = TrainConfig(**{**COMMON, **settings}, out=str(RUNS), run_name=name, overwrite=True)
    torch.set_num_threads(1)
    state: dict = {}
    original = tr.PeriodicCallback._on_step

    def on_step(self: tr.PeriodicCallback) -> bool:
        if "cpu0" not in state:
            state["cpu0"], state["wall0"] = time.process_time(), time.perf_counter()
        original(self)
        used = time.process_time() - state["cpu0"]
        state["steps"], state["cpu"] = int(self.model.num_timesteps), used
        state["wall"] = time.perf_counter() - state["wall0"]
        return used < BUDGET

    tr.PeriodicCallback._on_step = on_step  # type: ignore[method-assign]
    try:
        final = tr.train(config, progress=False)
    finally:
        tr.PeriodicCallback._on_step = original  # type: ignore[method-assign]
    began = time.perf_counter()
    ev = evaluate(final)
    result = {
        "name": name,
        "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()},
        "budget_cpu_s": BUDGET,
        "steps": state["steps"],
        "cpu_s": state["cpu"],
        "wall_s": state["wall"],
        "steps_per_cpu_s": state["steps"] / state["cpu"],
        "steps_per_wall_s": state["steps"] / state["wall"],
        "eval_wall_s": time.perf_counter() - began,
        "load": os.getloadavg(),
        **ev,
    }
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(path)
    print(
        f"{name}: {state['steps']} steps in {state['cpu']:.0f} s CPU / {state['wall']:.0f} s "
        f"wall; paper {ev['paper']['rms_mrad']} mrad, randomized "
        f"{ev['randomized']['rms_mrad']} mrad, score {ev['score_mrad']:.3f}",
        flush=True,
    )


def main() -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    for name, settings in CONFIGS.items():
        if name.startswith(ONLY):
            try:
                run(name, settings)
            except Exception as exc:  # record and go on
                print(f"{name}: FAILED {type(exc).__name__}: {exc}", flush=True)


if __name__ == "__main__":
    main()
