"""Settings of ``dzarm train``: one typed dataclass whose fields are the CLI's flags.

Each field's ``help`` metadata is its CLI help. This module is light (no torch), so the
``dzarm`` parser can import it.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import MISSING, dataclass, field, fields
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any

from dzarm.envs import validation
from dzarm.envs.episodes import check_hold
from dzarm.train.residual import DEFAULT_HOLD, ResidualConfig

ALGORITHMS = ("ppo", "sac", "td3")
TASKS = ("residual", "track")
"""``residual``: a residual on top of ``base`` (``dzarm/ResidualDeadZoneArm-v0``); ``track``:
pure RL, the policy's action is the torque (``dzarm/DeadZoneArmTrack-v0``)."""
POSITIVE_INTS = (
    "timesteps",
    "n_envs",
    "hold",
    "n_steps",
    "batch_size",
    "n_epochs",
    "threads",
    "buffer_size",
    "train_freq",
)
"""Integer fields that must be >= 1."""
PERIODS = ("eval_every", "checkpoint_every", "learning_starts")
"""Integer fields that must be >= 0 (0: never)."""
RESIDUAL_ONLY = ("base", "alpha", "error_scale")
"""Fields of the residual composition: ``--task track`` refuses values other than the defaults."""
MAX_INT64 = validation.MAX_INT64
MAX_ROLLOUT = 10**7
"""Most agent steps of one PPO rollout (n_steps * n_envs): about 1 GB of buffer."""
SIZE_LIMITS = {"n_envs": 4096, "buffer_size": 10**7, "threads": 1024}
"""Upper limits of the sizes that allocate: arms simulated at once; the SAC/TD3 replay buffer
[transitions], about 1.3 GB at 10**7; torch threads."""
MAX_LAYERS, MAX_LAYER = 16, 4096
"""Most hidden layers of net_arch, and most units per layer (a 4096-wide layer pair is 64 MB)."""
MAX_EVAL_SEEDS = 1000
"""Most validation seeds (each an episode per scenario at every validation)."""
MAX_SEED = 2**32 - 1
"""numpy's global seeding (SB3's set_random_seed) takes seeds in [0, 2**32 - 1]."""


def _int_tuple(
    name: str, value: Any, low: int, high: int, most: int, distinct: bool = True
) -> None:
    """Refuse ``value`` unless it is 1 to ``most`` integers in [low, high] (``distinct`` ones)."""
    if not isinstance(value, tuple | list) or not 1 <= len(value) <= most:
        raise ValueError(
            f"{name} must be 1 to {most} integers in [{low}, {high}], got {validation.brief(value)}"
        )
    entries = [validation.integer(f"{name}[{i}]", v, low, high) for i, v in enumerate(value)]
    if distinct and len(set(entries)) != len(entries):
        raise ValueError(f"{name} lists a value twice: {validation.brief(value)}")


def check_run_name(name: str) -> None:
    """Refuse a run name that is not one plain folder name (so runs stay inside ``--out``)."""
    if not isinstance(name, str):
        raise ValueError(f"run_name must be a folder name, got {name!r}")
    if name == "":
        return
    posix, windows = PurePosixPath(name), PureWindowsPath(name)
    if (
        name in (".", "..")
        or "/" in name
        or "\\" in name
        or "\0" in name
        or posix.is_absolute()
        or windows.is_absolute()
        or windows.drive
        or len(posix.parts) != 1
    ):
        raise ValueError(
            f"run_name must be a plain folder name (no '/', '\\', '..' or absolute path), "
            f"got {name!r}"
        )


def _opt(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run (the CLI of ``dzarm train`` is generated from these)."""

    task: str = _opt(
        "residual",
        "residual (a residual on top of --base) or track (pure RL on dzarm/DeadZoneArmTrack-v0: "
        "the action is the torque; --base and --alpha do not apply)",
    )
    algo: str = _opt("ppo", "SB3 algorithm: ppo (default: measured fastest here), sac or td3")
    base: str = _opt("hinf-proj", "base controller the residual is added to (task residual)")
    scenario: str = _opt("randomized", "training scenario")
    timesteps: int = _opt(
        3_000_000, "agent steps to train for (one agent step = hold control steps)"
    )
    n_envs: int = _opt(16, "arms simulated in parallel (native vector env), at most 4096")
    seed: int = _opt(0, "seed of the policy, the env seeds and SB3")
    hold: int = _opt(
        DEFAULT_HOLD,
        "control steps an agent action is held (20 = 10 ms), in [1, the training episode's "
        "control steps] (20000 for 10 s at 0.5 ms)",
    )
    alpha: tuple[float, float] = _opt(
        ResidualConfig.alpha, "residual scale per joint [N m] (task residual)"
    )
    error_scale: float = _opt(
        ResidualConfig.error_scale,
        "joint error that reads 1 in the agent's observation [rad] (task residual)",
    )
    learning_rate: float = _opt(3e-4, "optimiser learning rate")
    gamma: float = _opt(0.98, "discount per agent step")
    n_steps: int = _opt(256, "PPO rollout length per env; n_steps * n_envs at most 10**7")
    batch_size: int = _opt(1024, "minibatch size (PPO), or batch of each gradient step (SAC/TD3)")
    n_epochs: int = _opt(5, "PPO epochs per rollout")
    net_arch: tuple[int, ...] = _opt(
        (64, 64), "hidden layer sizes of the policy and value nets (1 to 16 layers of 1 to 4096)"
    )
    log_std_init: float = _opt(-1.0, "initial log std of the Gaussian policy (PPO)")
    buffer_size: int = _opt(
        1_000_000, "SAC/TD3 replay buffer size [transitions], at most 10**7 (SB3's default)"
    )
    learning_starts: int = _opt(
        100, "SAC/TD3: agent steps of uniformly random actions before learning (SB3's default)"
    )
    train_freq: int = _opt(
        1, "SAC/TD3: vector-env steps (n_envs agent steps each) between updates (SB3's default)"
    )
    gradient_steps: int = _opt(
        1, "SAC/TD3 gradient steps per update; -1: one per agent step collected (SB3's default 1)"
    )
    tau: float = _opt(0.005, "SAC/TD3 soft update coefficient of the target networks, in (0, 1]")
    ent_coef: str = _opt(
        "auto",
        "SAC entropy coefficient: auto (learned, from 1), auto_INIT (learned, from INIT) or a "
        "fixed number",
    )
    action_noise: float = _opt(
        0.0,
        "TD3 exploration: std of Gaussian action noise, in units of the action range [-1, 1] "
        "(0: none, SB3's default)",
    )
    eval_every: int = _opt(200_000, "agent steps between validation runs (0: never)")
    eval_seeds: tuple[int, ...] = _opt(
        (100_000, 100_001, 100_002), "validation seeds: 1 to 1000 distinct, in [0, 2**32 - 1]"
    )
    eval_scenarios: tuple[str, ...] = _opt(("paper", "randomized"), "validation scenarios")
    eval_seconds: float = _opt(4.0, "validation episode length [s]")
    checkpoint_every: int = _opt(
        500_000, "agent steps between checkpoints (0: only at the end and on interruption)"
    )
    out: str = _opt("runs", "output folder of runs")
    run_name: str = _opt(
        "", "run folder name; default <task>-<algo>-<scenario>-s<seed> (task residual or track)"
    )
    tensorboard: bool = _opt(False, "write TensorBoard logs")
    resume: bool = _opt(False, "continue from the newest checkpoint of this run")
    overwrite: bool = _opt(False, "start afresh even if the run folder already has a model")
    threads: int = _opt(1, "torch CPU threads (the simulator uses the other core)")

    def __post_init__(self) -> None:
        self._check_numbers()
        self._check_scenarios()

    def _check_numbers(self) -> None:
        """Names, integer and real fields, flags and paths, in the order they are reported."""
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {', '.join(TASKS)}, got {self.task!r}")
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo must be one of {', '.join(ALGORITHMS)}, got {self.algo!r}")
        for name in POSITIVE_INTS:
            validation.integer(name, getattr(self, name), 1, SIZE_LIMITS.get(name, MAX_INT64))
        for name in PERIODS:  # 0: never
            validation.integer(name, getattr(self, name), 0)
        if self.n_steps * self.n_envs > MAX_ROLLOUT:
            raise ValueError(
                f"n_steps * n_envs (the PPO rollout) must be at most {MAX_ROLLOUT} agent steps, "
                f"got {self.n_steps} * {self.n_envs}"
            )
        validation.integer("seed", self.seed, 0, MAX_SEED)
        _int_tuple("eval_seeds", self.eval_seeds, 0, MAX_SEED, MAX_EVAL_SEEDS)
        for name in (
            "learning_rate",
            "gamma",
            "log_std_init",
            "eval_seconds",
            "tau",
            "action_noise",
        ):
            validation.real_number(name, getattr(self, name))
        for name in ("tensorboard", "resume", "overwrite"):
            validation.boolean(name, getattr(self, name))
        check_run_name(self.run_name)
        if not isinstance(self.out, str) or not self.out:
            raise ValueError(f"out must be a folder path, got {self.out!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if not self.learning_rate > 0.0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate!r}")
        self._check_off_policy()
        _int_tuple("net_arch", self.net_arch, 1, MAX_LAYER, MAX_LAYERS, distinct=False)

    def _check_scenarios(self) -> None:
        """The scenarios, the hold on the training scenario, the task's own fields, eval_seconds."""
        if not self.eval_scenarios:
            raise ValueError("eval_scenarios must name at least one validation scenario")
        from dzarm.envs import SCENARIOS

        residual = self.residual  # base, hold, alpha and error_scale, checked by ResidualConfig
        for label, name in (
            ("scenario", self.scenario),
            *(("eval_scenarios", n) for n in self.eval_scenarios),
        ):
            if name not in SCENARIOS:
                raise ValueError(
                    f"{label}: unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}"
                )
        check_hold(residual.hold, SCENARIOS[self.scenario])
        if self.task == "track":
            now = {
                "base": self.base,
                "alpha": tuple(float(a) for a in self.alpha),
                "error_scale": self.error_scale,
            }
            changed = [n for n in RESIDUAL_ONLY if now[n] != _DEFAULTS[n]]
            if changed:
                raise ValueError(
                    f"{' and '.join(changed)} apply to task residual only (the composition with "
                    f"a base controller); task track has no base: leave them at their defaults"
                )
        from dzarm.eval.metrics import STEADY_STATE_START

        if self.eval_seconds <= STEADY_STATE_START:
            raise ValueError(
                f"eval_seconds must exceed the {STEADY_STATE_START} s transient the metrics skip,"
                f" got {self.eval_seconds!r}"
            )

    def _check_off_policy(self) -> None:
        """The SAC/TD3 fields (checked whatever the algorithm, so a sweep fails early)."""
        if not validation.is_integer(self.gradient_steps) or not (
            self.gradient_steps >= 1 or self.gradient_steps == -1
        ):
            raise ValueError(
                f"gradient_steps must be an integer >= 1, or -1 (one per agent step collected), "
                f"got {self.gradient_steps!r}"
            )
        if self.buffer_size < self.n_envs:
            raise ValueError(
                f"buffer_size must hold at least one row per env (n_envs = {self.n_envs}), got "
                f"{self.buffer_size!r}"
            )
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau!r}")
        if self.action_noise < 0.0:
            raise ValueError(f"action_noise must be >= 0 (0: none), got {self.action_noise!r}")
        parse_ent_coef(self.ent_coef)

    @property
    def residual(self) -> ResidualConfig:
        """The residual composition of this run."""
        return ResidualConfig(
            base=self.base, hold=self.hold, alpha=self.alpha, error_scale=self.error_scale
        )

    @property
    def name(self) -> str:
        """The run folder name."""
        return self.run_name or f"{self.task}-{self.algo}-{self.scenario}-s{self.seed}"


def parse_ent_coef(value: Any) -> str | float:
    """SAC's ``ent_coef`` from its text: ``auto``, ``auto_INIT`` (INIT > 0) or a number >= 0.

    Raises:
        ValueError: For anything else (one line, naming the valid forms).
    """
    bad = ValueError(
        f"ent_coef must be auto, auto_INIT (INIT > 0, e.g. auto_0.1) or a number >= 0, "
        f"got {value!r}"
    )
    if not isinstance(value, str):
        raise bad
    text = value.strip()
    if text == "auto":
        return text
    learned = text.startswith("auto_")
    try:
        x = float(text[len("auto_") :] if learned else text)
    except ValueError:
        raise bad from None
    if not math.isfinite(x) or x < 0.0 or (learned and x == 0.0):
        raise bad
    return text if learned else x


_DEFAULTS: dict[str, Any] = {
    "base": "hinf-proj",
    "alpha": tuple(ResidualConfig.alpha),
    "error_scale": ResidualConfig.error_scale,
}
"""The residual-only fields' defaults (what task track requires them to be)."""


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
            parser.add_argument(
                flag, type=_tuple_of(kind), default=default, metavar="A,B", help=help_text
            )
        else:
            parser.add_argument(flag, type=_scalar(type(default)), default=default, help=help_text)


def _show(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def _scalar(kind: type) -> Any:
    """A flag's parser for a field of type ``kind``: integers are ASCII digits (and ``-``)."""
    if kind is not int:
        return kind

    def parse(text: str) -> int:
        digits = text.strip()
        value = validation.ascii_integer(digits.removeprefix("-"))
        if value is None:
            raise argparse.ArgumentTypeError(f"expected an integer (ASCII digits), got {text!r}")
        return -value if digits.startswith("-") else value

    return parse


def _tuple_of(kind: type) -> Any:
    item = _scalar(kind)

    def parse(text: str) -> tuple[Any, ...]:
        try:
            return tuple(item(v) for v in text.split(",") if v.strip())
        except (ValueError, argparse.ArgumentTypeError):
            raise argparse.ArgumentTypeError(f"expected a comma list of {kind.__name__}") from None

    return parse


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Build the config from parsed flags."""
    return TrainConfig(**{f.name: getattr(args, f.name) for f in fields(TrainConfig)})
