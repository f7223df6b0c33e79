"""``dzarm train``: train a policy with SB3, for one of two tasks (``TrainConfig.task``).

- ``residual`` (the default): a residual on top of an analytic controller, on the residual
  vector env (:class:`dzarm.train.residual_env.ResidualVectorEnv`), evaluated as
  :class:`dzarm.train.residual.ResidualController`;
- ``track``: pure RL on ``dzarm/DeadZoneArmTrack-v0``
  (:class:`dzarm.envs.task.DeadZoneArmTrackVectorEnv`), evaluated as
  :class:`dzarm.train.track.TrackController`.

Settings are one typed dataclass, :class:`TrainConfig`; each field's ``help`` metadata is its
CLI help. A run writes into ``<out>/<run_name>/``: ``config.json``, checkpoints
(``checkpoints/checkpoint_<steps>.safetensors``), ``best_model.safetensors`` (best validation
score), ``final_model.safetensors`` (each with its ``.json`` recipe), ``evaluations.json`` and,
with ``--tensorboard``, TensorBoard logs. Every file is written atomically.

A checkpoint is the exact training state at a rollout boundary (:mod:`dzarm.train.state`). The
callback keeps the state of the last boundary in memory and writes it every
``checkpoint_every`` steps (at the first boundary past each multiple), when training ends, on
Ctrl-C and on any exception. ``--resume`` continues from the newest intact checkpoint (one that
reads and matches its checksum; each newer one is skipped with a one-line warning naming it),
and a PPO run resumed after any interruption ends with the same weights and evaluations, bit for
bit, as the run never interrupted.

Validation uses the harness's metric (mean steady-state RMS joint error, docs/model.md §6) on
held-out validation seeds, never the reward.
"""

from __future__ import annotations

import json
import re
import shutil
import sys
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from dzarm.envs.task import DeadZoneArmTrackVectorEnv
from dzarm.eval.files import TEMP_PREFIX, write_text
from dzarm.eval.metrics import nan_to_none
from dzarm.eval.progress import progress
from dzarm.train.config import TrainConfig, parse_ent_coef
from dzarm.train.policy import (
    algorithm_class,
    command_line,
    policy_kwargs,
    policy_section,
    save_policy,
)
from dzarm.train.residual import ResidualController
from dzarm.train.residual_env import ResidualVectorEnv
from dzarm.train.state import (
    CorruptSnapshot,
    Snapshot,
    TrainingEnv,
    env_state,
    model_state,
    set_env_state,
    set_model_state,
    with_replay,
)
from dzarm.train.track import TrackController
from dzarm.train.validation import RMS_ERROR, validation_error

CHECKPOINT = "checkpoint_{steps}.safetensors"
RESUME_MAY_CHANGE = ("timesteps", "resume", "overwrite", "tensorboard", "out", "run_name")
"""Settings ``--resume`` accepts when they differ from the run's config.json: a new budget
(not below the checkpoint's steps), the flags themselves, logging, and where the folder is.
Any other difference would make a different run, and is refused."""
RUN_FILES = (
    "config.json",
    "evaluations.json",
    "checkpoints",
    "tb",
    "best_model.safetensors",
    "best_model.json",
    "final_model.safetensors",
    "final_model.json",
)
"""What ``--overwrite`` removes from a run folder (with leftover temporary files)."""


def validation_score(model: Any, config: TrainConfig) -> dict[str, Any]:
    """Harness metrics of ``model`` on the validation scenarios and seeds.

    Returns the mean steady-state RMS joint error over joints, seeds and scenarios [rad]
    (:data:`dzarm.train.validation.RMS_ERROR`, lower is better), per scenario, and the number
    of diverged episodes.
    """
    from dzarm.eval.harness import run_batch

    per: dict[str, float] = {}
    diverged = 0
    for scenario in config.eval_scenarios:
        policy = policy_controller(model, config)
        results = run_batch(
            [policy], scenario, list(config.eval_seeds), seconds=config.eval_seconds
        )
        diverged += sum(r.metrics.diverged for r in results)
        errors = [float(np.mean(r.metrics.rms_error)) for r in results]
        finite = [e for e in errors if not np.isnan(e)]  # NaN: it ended before steady state
        per[scenario] = float(np.mean(finite)) if finite else float("nan")
    error = float(np.mean(list(per.values())))
    return {RMS_ERROR: error, "per_scenario": per, "diverged": diverged}


def policy_controller(model: Any, config: TrainConfig) -> ResidualController | TrackController:
    """``model`` as the harness controller of its task, exactly as it is trained."""
    if config.task == "track":
        return TrackController(model, hold=config.hold)
    return ResidualController(model, config.residual)


def make_env(config: TrainConfig) -> TrainingEnv:
    """The native vector env of ``config``'s task (seeded by SB3 through the adapter)."""
    if config.task == "track":
        return DeadZoneArmTrackVectorEnv(config.n_envs, config.scenario, config.hold)
    return ResidualVectorEnv(config.n_envs, config.scenario, config.residual)


def off_policy_kwargs(config: TrainConfig) -> dict[str, Any]:
    """The SAC / TD3 settings of ``config`` (SB3's defaults unless the config says otherwise)."""
    kwargs: dict[str, Any] = {
        "batch_size": config.batch_size,
        "buffer_size": config.buffer_size,
        "learning_starts": config.learning_starts,
        "train_freq": (config.train_freq, "step"),
        "gradient_steps": config.gradient_steps,
        "tau": config.tau,
    }
    if config.algo == "sac":
        kwargs["ent_coef"] = parse_ent_coef(config.ent_coef)
    if config.algo == "td3" and config.action_noise > 0.0:
        from stable_baselines3.common.noise import NormalActionNoise

        kwargs["action_noise"] = NormalActionNoise(np.zeros(2), np.full(2, config.action_noise))
    return kwargs


def _make_model(config: TrainConfig, env: Any, log_dir: Path | None) -> Any:
    algo = algorithm_class(config.algo)
    common: dict[str, Any] = {
        "learning_rate": config.learning_rate,
        "gamma": config.gamma,
        "seed": config.seed,
        "verbose": 0,
        "tensorboard_log": str(log_dir) if log_dir else None,
        "policy_kwargs": policy_kwargs(config.algo, config.net_arch, config.log_std_init),
    }
    if config.algo == "ppo":
        model = algo(
            "MlpPolicy",
            env,
            n_steps=config.n_steps,
            batch_size=config.batch_size,
            n_epochs=config.n_epochs,
            **common,
        )
    else:
        model = algo("MlpPolicy", env, **off_policy_kwargs(config), **common)
    if log_dir is None:  # SB3's default logger would leave an empty /tmp/SB3-<time> per run
        from stable_baselines3.common.logger import Logger

        model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def checkpoints(run_dir: Path) -> list[Path]:
    """The checkpoints in ``run_dir/checkpoints``, newest (most steps) first."""
    found = []
    for path in (run_dir / "checkpoints").glob("checkpoint_*.safetensors"):
        match = re.fullmatch(r"checkpoint_(\d+)\.safetensors", path.name)
        if match:
            found.append((int(match.group(1)), path))
    return [path for _, path in sorted(found, reverse=True)]


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The checkpoint with the most steps in ``run_dir/checkpoints``, if any."""
    found = checkpoints(run_dir)
    return found[0] if found else None


def newest_intact_checkpoint(run_dir: Path) -> tuple[tuple[Path, Snapshot] | None, list[str]]:
    """The newest checkpoint that reads and matches its checksum, and why newer ones did not.

    Returns ``((path, snapshot) or None, reasons)``: one line per skipped file, naming it.
    """
    skipped: list[str] = []
    for path in checkpoints(run_dir):
        try:
            return (path, Snapshot.read(path)), skipped
        except CorruptSnapshot as exc:
            skipped.append(str(exc))
    return None, skipped


def read_latest_checkpoint(run_dir: Path) -> tuple[Path, Snapshot] | None:
    """The newest intact checkpoint (see :func:`newest_intact_checkpoint`), or None."""
    return newest_intact_checkpoint(run_dir)[0]


def save_model(model: Any, path: Path, config: TrainConfig, extra: dict[str, Any]) -> Path:
    """Save ``model``'s policy to ``path`` (.safetensors) with its recipe beside it (.json)."""
    recipe = {
        "config": asdict(config),
        "command": command_line(),
        "timesteps": int(model.num_timesteps),
        "policy": policy_section(
            config.algo,
            policy_kwargs(config.algo, config.net_arch, config.log_std_init),
            config.task,
        ),
        **extra,
    }
    return save_policy(model.policy, path, recipe)


def _config_json(config: TrainConfig | dict[str, Any]) -> dict[str, Any]:
    """A config as its JSON values (tuples as lists)."""
    data = asdict(config) if isinstance(config, TrainConfig) else config
    return dict(json.loads(json.dumps(data)))


def _read_run_config(path: Path) -> dict[str, Any]:
    """A run's config.json as a dict.

    Raises:
        RunConflict: If it is not a JSON object (damaged); the checkpoint holds the config too.
    """
    try:
        saved = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        saved = f"unreadable ({' '.join(str(exc).split())})"
    if not isinstance(saved, dict):
        raise RunConflict(
            f"--resume: {path} is not a run config ({str(saved)[:80]}); delete it "
            "to resume with the checkpoint's own config"
        )
    return saved


def config_differences(saved: dict[str, Any], config: TrainConfig) -> list[str]:
    """The fields of ``config`` that differ from the ``saved`` run config (allowed ones aside).

    A field missing from ``saved`` (written by an older version) counts at its default.
    """
    now = _config_json(config)
    defaults = _config_json(TrainConfig())
    out = []
    for f in fields(TrainConfig):
        if f.name in RESUME_MAY_CHANGE:
            continue
        before = saved.get(f.name, defaults[f.name])
        if before != now[f.name]:
            out.append(f"{f.name} (run: {before!r}, now: {now[f.name]!r})")
    return out


class RunConflict(FileExistsError, ValueError):
    """Settings that do not fit the run folder (a ValueError; a FileExistsError for the CLI)."""


class TrainingRun:
    """The files of one run folder: config, checkpoints, validations and saved models."""

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        self.folder = Path(config.out) / config.name
        self.checkpoints = self.folder / "checkpoints"
        self.evaluations_path = self.folder / "evaluations.json"
        self.evaluations: list[dict[str, Any]] = []

    def check_start(self) -> tuple[Path, Snapshot] | None:
        """The checkpoint to resume from, or None for a new run; refuses to mix two runs.

        Raises:
            RunConflict: ``--resume`` with ``--overwrite``, with settings that differ from the
                run's (one line naming the fields), or with a budget below the checkpoint's.
            FileNotFoundError: ``--resume`` and no intact checkpoint.
            FileExistsError: A new run in a folder that holds one.
        """
        config = self.config
        if config.resume and config.overwrite:
            raise RunConflict("pass --resume or --overwrite, not both")
        if not config.resume:
            if config.overwrite:
                self.clear()
            elif latest_checkpoint(self.folder) is not None or any(
                (self.folder / name).exists() for name in RUN_FILES
            ):
                raise FileExistsError(
                    f"{self.folder} already holds a run; pass --resume to continue it, "
                    "--overwrite to start afresh, or --run-name for a new folder"
                )
            return None
        found, skipped = newest_intact_checkpoint(self.folder)
        if found is None:
            why = f" ({len(skipped)} corrupt; the newest: {skipped[0]})" if skipped else ""
            if list(self.checkpoints.glob("model_*_steps.zip")):
                why += "; model_*_steps.zip files of an earlier version are pickles, not resumed"
            which = "intact checkpoint" if skipped else "checkpoint"
            raise FileNotFoundError(f"--resume: no {which} in {self.checkpoints}{why}")
        for reason in skipped:
            print(f"warning: skipping corrupt checkpoint {reason}", file=sys.stderr)
        path, snapshot = found
        saved_path = self.folder / "config.json"
        saved = (
            _read_run_config(saved_path)
            if saved_path.is_file()
            else _config_json(snapshot.unpack()["config"])
        )
        differ = config_differences(saved, config)
        if differ:
            raise RunConflict(
                f"--resume: settings differ from {saved_path}: {', '.join(differ)}"
                f" (only {', '.join(RESUME_MAY_CHANGE)} may change)"
            )
        steps = int(snapshot.unpack()["model"]["counters"]["num_timesteps"])
        if config.timesteps < steps:
            raise RunConflict(
                f"--resume: timesteps {config.timesteps} is below the {steps} steps of {path.name}"
            )
        return path, snapshot

    def clear(self) -> None:
        """Remove a previous run's files (``--overwrite``): checkpoints, evaluations, models."""
        for name in RUN_FILES:
            path = self.folder / name
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
        for temp in self.folder.glob(TEMP_PREFIX + "*"):
            temp.unlink()

    def open(self, evaluations: list[dict[str, Any]] | None) -> None:
        """Create the folders; write config.json and the history (the checkpoint's, resuming)."""
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        write_text(self.folder / "config.json", json.dumps(asdict(self.config), indent=2) + "\n")
        self.evaluations = list(evaluations or [])
        self._write_evaluations()

    def add_evaluation(self, result: dict[str, Any]) -> None:
        """Append one validation result and rewrite evaluations.json."""
        self.evaluations.append(result)
        self._write_evaluations()

    def _write_evaluations(self) -> None:
        text = json.dumps(nan_to_none(self.evaluations), indent=2) + "\n"
        write_text(self.evaluations_path, text)

    def write_checkpoint(self, snapshot: Snapshot, model: Any, steps: int) -> Path:
        """Write ``snapshot`` (taken at ``steps``) as a checkpoint file."""
        path = self.checkpoints / CHECKPOINT.format(steps=steps)
        return with_replay(snapshot, model).write(path)

    @property
    def best_score(self) -> float:
        """The best validation score so far (inf if none)."""
        errors = (validation_error(e) for e in self.evaluations)
        return min((e for e in errors if e is not None), default=np.inf)


class PeriodicCallback(BaseCallback):
    """Rollout-boundary snapshots, checkpoints, harness validation (best model), progress bar.

    Args:
        run: The run folder.
        progress: Show a progress bar.
        resumed: The callback state of the checkpoint resumed from (None for a new run).
    """

    def __init__(
        self, run: TrainingRun, progress: bool, resumed: dict[str, Any] | None = None
    ) -> None:
        super().__init__()
        self.run, self.show_progress = run, progress
        self.bar: Any = None
        self.started = time.perf_counter()
        self.resumed = resumed
        self.schedule: dict[str, Any] = dict(resumed or {})
        self.last: Snapshot | None = None
        self.last_steps = 0

    @property
    def wall_time(self) -> float:
        """Training wall time [s], over every session of the run."""
        return float(self.schedule.get("wall_time", 0.0)) + time.perf_counter() - self.started

    def _on_training_start(self) -> None:
        config, steps = self.run.config, self.model.num_timesteps
        if self.resumed is None:
            self.schedule = {
                "next_eval": steps + config.eval_every,
                "next_ckpt": steps + config.checkpoint_every,
                "best": self.run.best_score,
                "wall_time": 0.0,
            }
        if self.show_progress:
            self.bar = progress(config.timesteps, "training", initial=steps)

    def _on_rollout_start(self) -> None:
        every, steps = self.run.config.checkpoint_every, int(self.model.num_timesteps)
        due = bool(every) and steps >= self.schedule["next_ckpt"]
        while every and self.schedule["next_ckpt"] <= steps:
            self.schedule["next_ckpt"] += every
        self.snapshot()
        if due:
            self.write_last()

    def snapshot(self) -> Snapshot:
        """Take (and keep) the exact state now; call it at a rollout boundary."""
        model = self.model
        schedule = {**self.schedule, "wall_time": self.wall_time}
        state = {
            "config": asdict(self.run.config),
            "model": model_state(model),
            "env": env_state(_training_env(model)),
            "run": {"evaluations": json.dumps(self.run.evaluations), "schedule": schedule},
        }
        self.last, self.last_steps = Snapshot.pack(state), int(model.num_timesteps)
        return self.last

    def write_last(self) -> Path | None:
        """Write the last boundary's snapshot as a checkpoint (None if there is none)."""
        if self.last is None:
            return None
        return self.run.write_checkpoint(self.last, self.model, self.last_steps)

    def _on_step(self) -> bool:
        config, steps = self.run.config, self.model.num_timesteps
        if self.bar is not None:
            self.bar.update(steps - self.bar.n)
        if config.eval_every and steps >= self.schedule["next_eval"]:
            self.schedule["next_eval"] += config.eval_every
            self._validate(steps)
        return True

    def _validate(self, steps: int) -> None:
        config = self.run.config
        result = {
            "timesteps": steps,
            "wall_time": self.wall_time,
            **validation_score(self.model, config),
        }
        self.run.add_evaluation(result)
        self.logger.record("validation/rms_error", result[RMS_ERROR])
        if result[RMS_ERROR] < self.schedule["best"] and result["diverged"] == 0:
            self.schedule["best"] = result[RMS_ERROR]
            save_model(
                self.model,
                self.run.folder / "best_model.safetensors",
                config,
                {"validation": result},
            )
        if self.bar is not None:
            self.bar.set_postfix(val_rms_mrad=f"{1e3 * result[RMS_ERROR]:.3f}")

    def _on_training_end(self) -> None:
        self.snapshot()  # learn() returns at a rollout boundary
        if self.bar is not None:
            self.bar.close()


def _training_env(model: Any) -> TrainingEnv:
    """The native vector env behind the model's SB3 adapter."""
    env = getattr(model.get_env(), "env", None)
    assert isinstance(env, ResidualVectorEnv | DeadZoneArmTrackVectorEnv), (
        "training runs on SB3VecEnv(ResidualVectorEnv or DeadZoneArmTrackVectorEnv)"
    )
    return env


def _resume(model: Any, snapshot: Snapshot) -> dict[str, Any]:
    """Restore ``snapshot`` into a freshly built ``model`` (and its env); returns its state."""
    state = snapshot.unpack()
    set_env_state(_training_env(model), state["env"])
    set_model_state(model, state["model"])  # the global generators last
    return state


def train(config: TrainConfig, progress: bool = True) -> Path:
    """Train a policy for ``config.task``; returns the path of the final model (.safetensors)."""
    import torch

    from dzarm.train.vec_env import SB3VecEnv

    torch.set_num_threads(config.threads)
    run = TrainingRun(config)
    start = run.check_start()
    env = SB3VecEnv(make_env(config))
    env.seed(config.seed)
    log_dir = run.folder / "tb" if config.tensorboard else None
    model = _make_model(config, env, log_dir)
    resumed: dict[str, Any] | None = None
    if start is not None:
        path, snapshot = start
        state = _resume(model, snapshot)
        resumed = state["run"]["schedule"]
        run.open(json.loads(state["run"]["evaluations"]))
        print(f"resuming from {path} at {model.num_timesteps} steps")
    else:
        run.open(None)
    callback = PeriodicCallback(run, progress, resumed)
    remaining = max(config.timesteps - model.num_timesteps, 0)
    try:
        model.learn(
            remaining, callback=callback, reset_num_timesteps=start is None, tb_log_name="tb"
        )
    except BaseException as exc:
        saved = callback.write_last()
        what = "interrupted" if isinstance(exc, KeyboardInterrupt) else f"failed ({exc!r})"
        if saved is not None:
            print(f"\n{what}: saved {saved} (the last rollout boundary); continue with --resume")
        raise
    callback.write_last()  # so that --resume continues from the final weights
    final = run.folder / "final_model.safetensors"
    summary = {"wall_time_s": callback.wall_time, "validation": validation_score(model, config)}
    save_model(model, final, config, summary)
    print(f"wrote {final} ({summary['wall_time_s']:.0f} s)")
    return final


def residual_training(config: TrainConfig | None = None) -> tuple[Any, int]:
    """The SB3 model ``dzarm train`` builds for ``config`` (its defaults), and the hold.

    ``dzarm speed`` times its training loop (:func:`dzarm.eval.speed_suite.time_training`).
    """
    import torch

    from dzarm.train.vec_env import SB3VecEnv

    config = TrainConfig() if config is None else config
    torch.set_num_threads(config.threads)
    env = SB3VecEnv(ResidualVectorEnv(config.n_envs, config.scenario, config.residual))
    env.seed(config.seed)
    return _make_model(config, env, None), config.hold
