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

import argparse
import json
import re
import sys
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from eval.metrics import nan_to_none
from train.policy import algorithm_class
from train.residual import ResidualConfig, ResidualController, ResidualVectorEnv

ALGORITHMS = ("ppo", "sac", "td3")


def _opt(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run (the CLI of ``dzarm train`` is generated from these)."""

    algo: str = _opt("ppo", "SB3 algorithm: ppo (default: measured fastest here), sac or td3")
    base: str = _opt("hinf-proj", "base controller the residual is added to")
    scenario: str = _opt("randomized", "training scenario")
    timesteps: int = _opt(
        3_000_000, "agent steps to train for (one agent step = hold control steps)"
    )
    n_envs: int = _opt(16, "arms simulated in parallel (native vector env)")
    seed: int = _opt(0, "seed of the policy, the env seeds and SB3")
    hold: int = _opt(20, "control steps a residual action is held (20 = 10 ms)")
    alpha: tuple[float, float] = _opt((4.0, 1.0), "residual scale per joint [N m]")
    learning_rate: float = _opt(3e-4, "optimiser learning rate")
    gamma: float = _opt(0.98, "discount per agent step")
    n_steps: int = _opt(256, "PPO rollout length per env")
    batch_size: int = _opt(1024, "minibatch size")
    n_epochs: int = _opt(5, "PPO epochs per rollout")
    net_arch: tuple[int, ...] = _opt((64, 64), "hidden layer sizes of the policy and value nets")
    log_std_init: float = _opt(-1.0, "initial log std of the Gaussian policy (PPO)")
    eval_every: int = _opt(200_000, "agent steps between validation runs (0: never)")
    eval_seeds: tuple[int, ...] = _opt((100_000, 100_001, 100_002), "validation seeds")
    eval_scenarios: tuple[str, ...] = _opt(("paper", "randomized"), "validation scenarios")
    eval_seconds: float = _opt(4.0, "validation episode length [s]")
    checkpoint_every: int = _opt(500_000, "agent steps between checkpoints")
    out: str = _opt("runs", "output folder of runs")
    run_name: str = _opt("", "run folder name; default residual-<algo>-<scenario>-s<seed>")
    tensorboard: bool = _opt(False, "write TensorBoard logs")
    resume: bool = _opt(False, "continue from the newest checkpoint of this run")
    overwrite: bool = _opt(False, "start afresh even if the run folder already has a model")
    threads: int = _opt(1, "torch CPU threads (the simulator uses the other core)")

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo must be one of {', '.join(ALGORITHMS)}, got {self.algo!r}")
        for name in ("timesteps", "n_envs", "hold", "n_steps", "batch_size", "n_epochs", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if not self.learning_rate > 0.0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate!r}")
        if not self.net_arch or any(int(n) < 1 for n in self.net_arch):
            raise ValueError(
                f"net_arch must be one or more layer sizes >= 1, got {self.net_arch!r}"
            )
        if not self.eval_seeds:
            raise ValueError("eval_seeds must name at least one validation seed")
        if not self.eval_scenarios:
            raise ValueError("eval_scenarios must name at least one validation scenario")
        from controllers import CONTROLLERS
        from envs import SCENARIOS

        if self.base not in CONTROLLERS:
            raise ValueError(f"unknown base {self.base!r}; valid: {', '.join(CONTROLLERS)}")
        for label, name in (("scenario", self.scenario),
                            *(("eval_scenarios", n) for n in self.eval_scenarios)):  # fmt: skip
            if name not in SCENARIOS:
                raise ValueError(
                    f"{label}: unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}"
                )
        ResidualConfig(base=self.base, hold=self.hold, alpha=self.alpha)
        from eval.metrics import STEADY_STATE_START

        if self.eval_seconds <= STEADY_STATE_START:
            raise ValueError(
                f"eval_seconds must exceed the {STEADY_STATE_START} s transient the metrics skip,"
                f" got {self.eval_seconds!r}"
            )

    @property
    def residual(self) -> ResidualConfig:
        """The residual composition of this run."""
        return ResidualConfig(base=self.base, hold=self.hold, alpha=self.alpha)

    @property
    def name(self) -> str:
        """The run folder name."""
        return self.run_name or f"residual-{self.algo}-{self.scenario}-s{self.seed}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per :class:`TrainConfig` field, with its help and default."""
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not MISSING else None
        help_text = f"{f.metadata.get('help', '')} (default: {_show(default)})"
        if isinstance(default, bool):
            parser.add_argument(flag, action="store_true", help=help_text)
        elif isinstance(default, tuple):
            kind = type(default[0]) if default else str
            parser.add_argument(flag, type=_tuple_of(kind), default=default, metavar="A,B",
                                help=help_text)  # fmt: skip
        else:
            parser.add_argument(flag, type=type(default), default=default, help=help_text)


def _show(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _tuple_of(kind: type) -> Any:
    def parse(text: str) -> tuple[Any, ...]:
        try:
            return tuple(kind(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma list of {kind.__name__}") from None

    return parse


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Build the config from parsed flags."""
    return TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})


def validation_score(model: Any, config: TrainConfig) -> dict[str, Any]:
    """Harness metrics of ``model`` on the validation scenarios and seeds.

    Returns the mean steady-state RMS joint error over joints, seeds and scenarios [rad] (the
    score, lower is better), per scenario, and the number of diverged episodes.
    """
    from eval.harness import run_batch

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


def train(config: TrainConfig, progress: bool = True) -> Path:
    """Train a residual policy; returns the path of the final model."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from train.vec_env import SB3VecEnv

    torch.set_num_threads(config.threads)
    run_dir = Path(config.out) / config.name
    ckpt_dir = run_dir / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    env = SB3VecEnv(ResidualVectorEnv(config.n_envs, config.scenario, config.residual))
    env.seed(config.seed)
    log_dir = run_dir / "tb" if config.tensorboard else None
    resume_from = latest_checkpoint(run_dir) if config.resume else None
    if config.resume and resume_from is None:
        raise FileNotFoundError(f"--resume: no checkpoint in {ckpt_dir}")
    if not config.resume and not config.overwrite and latest_checkpoint(run_dir) is not None:
        raise FileExistsError(
            f"{run_dir} already holds a run; pass --resume to continue it, --overwrite to start "
            "afresh, or --run-name for a new folder"
        )
    if resume_from is not None:
        model = algorithm_class(config.algo).load(resume_from, env=env, device="cpu")
        buffer = resume_from.with_name(resume_from.stem + "_replay_buffer.pkl")
        if buffer.exists() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(buffer)
        print(f"resuming from {resume_from} at {model.num_timesteps} steps")
    else:
        model = _make_model(config, env, log_dir)
    (run_dir / "config.json").write_text(json.dumps(asdict(config), indent=2) + "\n")
    evaluations: list[dict[str, Any]] = []
    evals_path = run_dir / "evaluations.json"
    if resume_from is not None and evals_path.exists():
        evaluations = json.loads(evals_path.read_text())

    def save_checkpoint(m: Any) -> Path:
        path = ckpt_dir / f"model_{m.num_timesteps}_steps.zip"
        m.save(path)
        if hasattr(m, "save_replay_buffer"):
            m.save_replay_buffer(ckpt_dir / f"model_{m.num_timesteps}_steps_replay_buffer.pkl")
        return path

    class Periodic(BaseCallback):
        """Checkpoints, harness validation and a progress bar."""

        def __init__(self) -> None:
            super().__init__()
            self.bar: Any = None
            self.next_eval = model.num_timesteps + config.eval_every
            self.next_ckpt = model.num_timesteps + config.checkpoint_every
            self.best = min((e["score"] for e in evaluations), default=np.inf)

        def _on_training_start(self) -> None:
            if progress:
                from tqdm import tqdm

                self.bar = tqdm(total=config.timesteps, initial=self.model.num_timesteps,
                                unit="step", unit_scale=True, desc="training")  # fmt: skip

        def _on_step(self) -> bool:
            steps = self.model.num_timesteps
            if self.bar is not None:
                self.bar.update(steps - self.bar.n)
            if config.checkpoint_every and steps >= self.next_ckpt:
                save_checkpoint(self.model)
                self.next_ckpt += config.checkpoint_every
            if config.eval_every and steps >= self.next_eval:
                self.next_eval += config.eval_every
                result = {"timesteps": steps, "wall_time": time.perf_counter() - started,
                          **validation_score(self.model, config)}  # fmt: skip
                evaluations.append(result)
                evals_path.write_text(json.dumps(nan_to_none(evaluations), indent=2) + "\n")
                self.logger.record("validation/rms_error", result["score"])
                if result["score"] < self.best and result["diverged"] == 0:
                    self.best = result["score"]
                    _save_with_recipe(self.model, run_dir / "best_model.zip", config,
                                      {"validation": result})  # fmt: skip
                if self.bar is not None:
                    self.bar.set_postfix(val_rms_mrad=f"{1e3 * result['score']:.3f}")
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    started = time.perf_counter()
    remaining = max(config.timesteps - model.num_timesteps, 0)
    try:
        model.learn(remaining, callback=CallbackList([Periodic()]),
                    reset_num_timesteps=resume_from is None, tb_log_name="tb")  # fmt: skip
    except KeyboardInterrupt:
        path = save_checkpoint(model)
        print(f"\ninterrupted: saved {path}; continue with --resume")
        raise
    save_checkpoint(model)  # so that --resume continues from the final weights
    final = run_dir / "final_model.zip"
    summary = {"wall_time_s": time.perf_counter() - started,
               "validation": validation_score(model, config)}  # fmt: skip
    _save_with_recipe(model, final, config, summary)
    print(f"wrote {final} ({summary['wall_time_s']:.0f} s)")
    return final
