"""``dzarm train``: train a residual policy on top of an analytic controller with SB3.

Settings are one typed dataclass, :class:`TrainConfig`; each field's ``help`` metadata is its
CLI help. A run writes into ``<out>/<run_name>/``: ``config.json``, periodic checkpoints
(``checkpoints/``, plus the replay buffer for off-policy algorithms), ``best_model.zip`` (best
validation score), ``final_model.zip``, ``evaluations.json`` and, with ``--tensorboard``,
TensorBoard logs. ``--resume`` continues from the newest checkpoint of the run; Ctrl-C saves a
checkpoint before exiting.

Validation uses the harness's metric (mean steady-state RMS joint error, SPEC section 6) on
held-out validation seeds, never the reward.
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from dzarm.eval.metrics import nan_to_none
from dzarm.train.config import TrainConfig
from dzarm.train.policy import algorithm_class
from dzarm.train.residual import ResidualController
from dzarm.train.residual_env import ResidualVectorEnv


def validation_score(model: Any, config: TrainConfig) -> dict[str, Any]:
    """Harness metrics of ``model`` on the validation scenarios and seeds.

    Returns the mean steady-state RMS joint error over joints, seeds and scenarios [rad] (the
    score, lower is better), per scenario, and the number of diverged episodes.
    """
    from dzarm.eval.harness import run_batch

    per: dict[str, float] = {}
    diverged = 0
    for scenario in config.eval_scenarios:
        policy = ResidualController(model, config.residual)
        results = run_batch(
            [policy], scenario, list(config.eval_seeds), seconds=config.eval_seconds
        )
        diverged += sum(r.metrics.diverged for r in results)
        per[scenario] = float(np.nanmean([np.mean(r.metrics.rms_error) for r in results]))
    return {"score": float(np.mean(list(per.values()))), "per_scenario": per, "diverged": diverged}


def _make_model(config: TrainConfig, env: Any, log_dir: Path | None) -> Any:
    algo = algorithm_class(config.algo)
    common: dict[str, Any] = {
        "learning_rate": config.learning_rate,
        "gamma": config.gamma,
        "seed": config.seed,
        "verbose": 0,
        "tensorboard_log": str(log_dir) if log_dir else None,
    }
    if config.algo == "ppo":
        return algo(
            "MlpPolicy", env, n_steps=config.n_steps, batch_size=config.batch_size,
            n_epochs=config.n_epochs, **common,
            policy_kwargs={"net_arch": list(config.net_arch), "log_std_init": config.log_std_init},
        )  # fmt: skip
    return algo("MlpPolicy", env, batch_size=config.batch_size, **common,
                policy_kwargs={"net_arch": list(config.net_arch)})  # fmt: skip


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint with the most steps in ``run_dir/checkpoints``, if any."""
    found = []
    for path in (run_dir / "checkpoints").glob("model_*_steps.zip"):
        match = re.search(r"model_(\d+)_steps", path.name)
        if match:
            found.append((int(match.group(1)), path))
    return max(found)[1] if found else None


def _save_with_recipe(model: Any, path: Path, config: TrainConfig, extra: dict[str, Any]) -> None:
    """Save ``model`` to ``path`` and its recipe (config, command, budget) beside it (.json)."""
    model.save(path)
    recipe = {"config": asdict(config), "command": "dzarm " + " ".join(sys.argv[1:])
              if Path(sys.argv[0]).name == "dzarm" else None,
              "timesteps": int(model.num_timesteps), **extra}  # fmt: skip
    path.with_suffix(".json").write_text(json.dumps(nan_to_none(recipe), indent=2) + "\n")


def save_checkpoint(model: Any, checkpoints: Path) -> Path:
    """Save ``model`` (and the replay buffer of off-policy algorithms) as a step checkpoint."""
    path = checkpoints / f"model_{model.num_timesteps}_steps.zip"
    model.save(path)
    if hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(
            checkpoints / f"model_{model.num_timesteps}_steps_replay_buffer.pkl"
        )
    return path


class TrainingRun:
    """The files of one run folder: config, checkpoints, validations and saved models."""

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        self.folder = Path(config.out) / config.name
        self.checkpoints = self.folder / "checkpoints"
        self.evaluations_path = self.folder / "evaluations.json"
        self.evaluations: list[dict[str, Any]] = []

    def check_start(self) -> Path | None:
        """The checkpoint to resume from, or None for a new run; refuses to mix two runs."""
        latest = latest_checkpoint(self.folder)
        if self.config.resume and latest is None:
            raise FileNotFoundError(f"--resume: no checkpoint in {self.checkpoints}")
        if not self.config.resume and not self.config.overwrite and latest is not None:
            raise FileExistsError(
                f"{self.folder} already holds a run; pass --resume to continue it, --overwrite to "
                "start afresh, or --run-name for a new folder"
            )
        return latest if self.config.resume else None

    def open(self, resuming: bool) -> None:
        """Create the folders, write config.json and load the history of a resumed run."""
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        (self.folder / "config.json").write_text(json.dumps(asdict(self.config), indent=2) + "\n")
        if resuming and self.evaluations_path.exists():
            self.evaluations = json.loads(self.evaluations_path.read_text())

    def add_evaluation(self, result: dict[str, Any]) -> None:
        """Append one validation result and rewrite evaluations.json."""
        self.evaluations.append(result)
        self.evaluations_path.write_text(json.dumps(nan_to_none(self.evaluations), indent=2) + "\n")

    @property
    def best_score(self) -> float:
        """The best validation score so far (inf if none)."""
        return min((e["score"] for e in self.evaluations), default=np.inf)


class PeriodicCallback(BaseCallback):
    """Checkpoints, harness validation (keeping the best model) and a progress bar."""

    def __init__(self, run: TrainingRun, progress: bool) -> None:
        super().__init__()
        self.run, self.show_progress = run, progress
        self.bar: Any = None
        self.started = time.perf_counter()
        self.next_eval = self.next_ckpt = 0
        self.best = run.best_score

    def _on_training_start(self) -> None:
        config, steps = self.run.config, self.model.num_timesteps
        self.next_eval, self.next_ckpt = steps + config.eval_every, steps + config.checkpoint_every
        if self.show_progress:
            from tqdm import tqdm

            self.bar = tqdm(total=config.timesteps, initial=steps, unit="step", unit_scale=True,
                            desc="training")  # fmt: skip

    def _on_step(self) -> bool:
        config, steps = self.run.config, self.model.num_timesteps
        if self.bar is not None:
            self.bar.update(steps - self.bar.n)
        if config.checkpoint_every and steps >= self.next_ckpt:
            save_checkpoint(self.model, self.run.checkpoints)
            self.next_ckpt += config.checkpoint_every
        if config.eval_every and steps >= self.next_eval:
            self.next_eval += config.eval_every
            self._validate(steps)
        return True

    def _validate(self, steps: int) -> None:
        config = self.run.config
        result = {"timesteps": steps, "wall_time": time.perf_counter() - self.started,
                  **validation_score(self.model, config)}  # fmt: skip
        self.run.add_evaluation(result)
        self.logger.record("validation/rms_error", result["score"])
        if result["score"] < self.best and result["diverged"] == 0:
            self.best = result["score"]
            _save_with_recipe(self.model, self.run.folder / "best_model.zip", config,
                              {"validation": result})  # fmt: skip
        if self.bar is not None:
            self.bar.set_postfix(val_rms_mrad=f"{1e3 * result['score']:.3f}")

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _load_or_make(
    config: TrainConfig, env: Any, resume_from: Path | None, log_dir: Path | None
) -> Any:
    if resume_from is None:
        return _make_model(config, env, log_dir)
    model = algorithm_class(config.algo).load(resume_from, env=env, device="cpu")
    buffer = resume_from.with_name(resume_from.stem + "_replay_buffer.pkl")
    if buffer.exists() and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(buffer)
    print(f"resuming from {resume_from} at {model.num_timesteps} steps")
    return model


def train(config: TrainConfig, progress: bool = True) -> Path:
    """Train a residual policy; returns the path of the final model."""
    import torch

    from dzarm.train.vec_env import SB3VecEnv

    torch.set_num_threads(config.threads)
    run = TrainingRun(config)
    resume_from = run.check_start()
    env = SB3VecEnv(ResidualVectorEnv(config.n_envs, config.scenario, config.residual))
    env.seed(config.seed)
    log_dir = run.folder / "tb" if config.tensorboard else None
    model = _load_or_make(config, env, resume_from, log_dir)
    run.open(resuming=resume_from is not None)
    callback = PeriodicCallback(run, progress)
    remaining = max(config.timesteps - model.num_timesteps, 0)
    try:
        model.learn(remaining, callback=callback, reset_num_timesteps=resume_from is None,
                    tb_log_name="tb")  # fmt: skip
    except KeyboardInterrupt:
        path = save_checkpoint(model, run.checkpoints)
        print(f"\ninterrupted: saved {path}; continue with --resume")
        raise
    save_checkpoint(model, run.checkpoints)  # so that --resume continues from the final weights
    final = run.folder / "final_model.zip"
    summary = {"wall_time_s": time.perf_counter() - callback.started,
               "validation": validation_score(model, config)}  # fmt: skip
    _save_with_recipe(model, final, config, summary)
    print(f"wrote {final} ({summary['wall_time_s']:.0f} s)")
    return final
