"""``dzarm sweep``: many training runs (cells) on Ray, each trained, evaluated and kept on disk.

A sweep is a manifest of cells: a TOML file (or the same as flags) whose ``[grid]`` lists
values of :class:`dzarm.train.config.TrainConfig` fields, ``[train]`` fixes others, and
``[evaluation]`` says on which scenarios and seeds every cell is evaluated. The product of the
grid is the cells. Each cell is one ``dzarm train`` run in ``OUT/cells/<id>/`` (the id is the
grid values plus a hash of the whole training config), then one harness evaluation of its
final model next to a reference controller, with the same evaluation seeds for every cell: a
residual policy (``task = "residual"``) next to its base controller, a pure-RL policy of the
Track task (``task = "track"``) next to :data:`TRACK_REFERENCE`, the analytic law it has to
beat, so that both kinds of cell report an error ratio to the same kind of baseline.

Cells run as plain Ray tasks (one CPU each, torch on one thread) on a local Ray instance that
the sweep starts, or on an existing cluster (``address``). A cell writes ``result.json`` last,
atomically; a cell with a finished ``result.json`` is skipped on the next run, an unfinished
one resumes from its newest checkpoint (:class:`dzarm.train.train.TrainingRun`). A cell that
raises, or whose policy diverges in the evaluation, is recorded with its error; the others go
on. This module imports Ray only when a sweep runs.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import os
import re
import socket
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, TextIO

from dzarm.envs.validation import brief as _brief
from dzarm.eval.files import write_bytes, write_text
from dzarm.train.config import TrainConfig

MANIFEST_VERSION = 1
RESULT_VERSION = 1
KINDS = ("train", "sleep")
"""Cell kinds: ``train`` (a training run and its evaluation) and ``sleep``, a test kind that
only waits ``[sweep] sleep`` seconds and records where it ran (for scheduling checks)."""
SWEEP_MANAGED = ("out", "run_name", "resume", "overwrite")
"""TrainConfig fields the sweep sets itself (a manifest may not)."""
NOT_HASHED = ("out", "run_name", "resume", "overwrite", "tensorboard")
"""Fields that do not change what a run learns, so not part of a cell's id."""
ADDED_FIELDS = ("task", "buffer_size", "learning_starts", "train_freq", "gradient_steps", "tau",
                "ent_coef", "action_noise", "error_scale")  # fmt: skip
"""TrainConfig fields added after the first sweeps: left out of a cell's hash while at their
default (which trains what those sweeps trained), so earlier sweep folders keep their cells."""
TABLES = ("sweep", "train", "grid", "evaluation")
MAX_CELLS = 10_000
"""Most cells of one sweep (each is a training run): the grid's product is checked before any
cell is built, and a ``--grid`` range before its values are."""
SWEEP_KEYS = ("name", "kind", "sleep")
EVALUATION_KEYS = ("scenarios", "seeds", "seconds")
DEFAULT_EVAL_SCENARIOS = ("paper", "test")
DEFAULT_EVAL_SEEDS = (0, 1, 2, 3, 4)
FINISHED = ("done", "diverged")
"""Statuses of a finished cell (skipped on rerun); ``error`` cells are run again."""
CELL_FILES = (
    "config.json",
    "evaluations.json",
    "best_model.safetensors",
    "best_model.json",
    "final_model.safetensors",
    "final_model.json",
    "result.json",
)
"""The files a cell sends back to the driver (checkpoints stay where the cell ran)."""
TRACK_REFERENCE = "hinf-proj"
"""The controller a Track-task cell is evaluated next to (it has no base controller)."""
INSTALL_HINT = 'pip install "deadzone-arm[sweep]"  (or: pip install "ray==2.61.*" scipy)'
TRAIN_FIELDS = {f.name: f for f in fields(TrainConfig)}


class ManifestError(ValueError):
    """A manifest that cannot make cells (names the offending key)."""


class MissingDependency(RuntimeError):
    """An optional dependency of ``dzarm sweep`` is not installed."""


class ClusterUnreachable(ValueError):
    """``--address`` names no Ray cluster that answers."""


def require_ray() -> Any:
    """Import Ray, or say how to install it."""
    try:
        import ray
    except ImportError:
        raise MissingDependency(
            f"dzarm sweep runs its cells on Ray, which is not installed here: {INSTALL_HINT}"
        ) from None
    return ray


# --- the manifest ------------------------------------------------------------------------------


def _type_name(value: Any) -> str:
    return type(value).__name__


def check_field(key: str, name: str, value: Any) -> Any:
    """``value`` as the type of TrainConfig field ``name`` (JSON form: tuples as lists).

    Raises:
        ManifestError: Unknown field, a field the sweep sets, or a value of the wrong type.
    """
    if name in SWEEP_MANAGED:
        raise ManifestError(f"{key}: {name!r} is set by the sweep (each cell has its folder)")
    if name not in TRAIN_FIELDS:
        raise ManifestError(
            f"{key}: unknown TrainConfig field {name!r}; valid: "
            f"{', '.join(n for n in TRAIN_FIELDS if n not in SWEEP_MANAGED)}"
        )
    default = TRAIN_FIELDS[name].default
    bad = ManifestError(
        f"{key}: {name} takes {_kind_of(default)}, got {value!r} ({_type_name(value)})"
    )
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad
        return value
    if isinstance(default, int):
        if not isinstance(value, int) or isinstance(value, bool):
            raise bad
        return value
    if isinstance(default, float):
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise bad
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise bad
        return value
    if isinstance(default, tuple):
        item = type(default[0]) if default else str
        if not isinstance(value, list):
            raise bad
        out = []
        for v in value:
            ok = (
                isinstance(v, int | float) and not isinstance(v, bool)
                if item is float
                else isinstance(v, item) and not isinstance(v, bool)
            )
            if not ok:
                raise bad
            out.append(float(v) if item is float else v)
        return out
    raise bad  # pragma: no cover  (every TrainConfig field has one of these types)


def _kind_of(default: Any) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, tuple):
        item = type(default[0]).__name__ if default else "str"
        return f"a list of {item}"
    return {int: "an integer", float: "a number", str: "a string"}[type(default)]


@dataclass(frozen=True)
class Evaluation:
    """Where every cell is evaluated: scenarios (``test`` is the held-out set), seeds, length."""

    scenarios: tuple[str, ...] = DEFAULT_EVAL_SCENARIOS
    seeds: tuple[int, ...] = DEFAULT_EVAL_SEEDS
    seconds: float | None = None
    """Episode length [s]; None: each scenario's own length."""

    @property
    def expanded(self) -> list[str]:
        """The scenario names, with ``test`` and ``all`` expanded."""
        from dzarm.envs import SCENARIOS, TEST_SET

        sets = {"test": list(TEST_SET), "all": list(SCENARIOS)}
        names: list[str] = []
        for name in self.scenarios:
            names.extend(sets.get(name, [name]))
        return list(dict.fromkeys(names))

    def to_json(self) -> dict[str, Any]:
        """The JSON form."""
        return {
            "scenarios": list(self.scenarios),
            "seeds": list(self.seeds),
            "seconds": self.seconds,
        }


def check_evaluation(table: dict[str, Any], source: str) -> Evaluation:
    """The ``[evaluation]`` table as an :class:`Evaluation` (defaults for missing keys)."""
    from dzarm.envs import SCENARIOS
    from dzarm.eval.metrics import STEADY_STATE_START

    unknown = sorted(set(table) - set(EVALUATION_KEYS))
    if unknown:
        raise ManifestError(
            f"{source} [evaluation]: unknown key {unknown[0]!r}; valid: "
            f"{', '.join(EVALUATION_KEYS)}"
        )
    scenarios = table.get("scenarios", list(DEFAULT_EVAL_SCENARIOS))
    if (
        not isinstance(scenarios, list)
        or not scenarios
        or not all(isinstance(s, str) for s in scenarios)
    ):
        raise ManifestError(
            f"{source} [evaluation] scenarios: a non-empty list of scenario "
            f"names, got {scenarios!r}"
        )
    for s in scenarios:
        if s not in SCENARIOS and s not in ("test", "all"):
            raise ManifestError(
                f"{source} [evaluation] scenarios: unknown scenario {s!r}; "
                f"valid: {', '.join([*SCENARIOS, 'test', 'all'])}"
            )
    seeds = table.get("seeds", list(DEFAULT_EVAL_SEEDS))
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
        or len(set(seeds)) != len(seeds)
    ):
        raise ManifestError(
            f"{source} [evaluation] seeds: a non-empty list of distinct integers "
            f">= 0, got {seeds!r}"
        )
    seconds = table.get("seconds")
    if seconds is not None and (
        not isinstance(seconds, int | float)
        or isinstance(seconds, bool)
        or not math.isfinite(seconds)
        or seconds <= STEADY_STATE_START
    ):
        raise ManifestError(
            f"{source} [evaluation] seconds: a number of seconds above the "
            f"{STEADY_STATE_START} s transient, got {seconds!r}"
        )
    return Evaluation(tuple(scenarios), tuple(seeds), None if seconds is None else float(seconds))


@dataclass(frozen=True)
class Cell:
    """One training run of a sweep and its evaluation.

    Attributes:
        id: The folder name: the grid values and a hash of the training config.
        settings: The grid values of this cell (the fields that vary).
        config: Every TrainConfig field but those the sweep sets, as JSON values.
        kind: ``train`` or the test kind ``sleep``.
        evaluation: Where the final model is evaluated.
        sleep: Seconds a ``sleep`` cell waits.
    """

    id: str
    settings: dict[str, Any]
    config: dict[str, Any]
    kind: str = "train"
    evaluation: Evaluation = field(default_factory=Evaluation)
    sleep: float = 0.0

    def train_config(self, cells_dir: str | Path, **flags: Any) -> TrainConfig:
        """The TrainConfig of this cell's run in ``cells_dir/<id>``."""
        kwargs: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in self.config.items()
        }
        return TrainConfig(**kwargs, out=str(cells_dir), run_name=self.id, **flags)

    @property
    def cpus(self) -> int:
        """CPUs the cell asks Ray for: its torch threads (1 by default)."""
        return int(self.config.get("threads", 1)) if self.kind == "train" else 1

    def to_json(self) -> dict[str, Any]:
        """The JSON form (what a Ray task receives)."""
        return {
            "id": self.id,
            "settings": self.settings,
            "config": self.config,
            "kind": self.kind,
            "evaluation": self.evaluation.to_json(),
            "sleep": self.sleep,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Cell:
        """Inverse of :meth:`to_json`."""
        ev = data["evaluation"]
        evaluation = Evaluation(tuple(ev["scenarios"]), tuple(ev["seeds"]), ev["seconds"])
        return cls(
            data["id"],
            dict(data["settings"]),
            dict(data["config"]),
            data["kind"],
            evaluation,
            float(data["sleep"]),
        )


def _slug(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "x".join(_slug(v) for v in value)
    if isinstance(value, bool):
        return str(value).lower()
    return re.sub(r"[^A-Za-z0-9.+-]", "-", str(value))


def cell_id(settings: dict[str, Any], config: dict[str, Any], kind: str) -> str:
    """``key=value_key=value-<hash>``: readable grid values, and a hash of what is trained."""
    hashed = {k: v for k, v in config.items() if k not in NOT_HASHED
              and not (k in ADDED_FIELDS and v == TRAIN_FIELDS[k].default)}  # fmt: skip
    digest = hashlib.sha256(
        json.dumps({"kind": kind, "config": hashed}, sort_keys=True).encode()
    ).hexdigest()[:8]
    label = "_".join(f"{k}={_slug(v)}" for k, v in settings.items())[:100]
    return f"{label}-{digest}" if label else f"cell-{digest}"


@dataclass(frozen=True)
class Manifest:
    """A checked sweep: fixed fields, grid axes and the evaluation of every cell."""

    name: str
    kind: str
    train: dict[str, Any]
    grid: dict[str, list[Any]]
    evaluation: Evaluation
    sleep: float = 0.0

    def cells(self) -> list[Cell]:
        """The product of the grid, in manifest order (the first axis varies slowest).

        Raises:
            ManifestError: A cell whose settings TrainConfig refuses (names the cell).
        """
        defaults = {
            n: f.default
            for n, f in TRAIN_FIELDS.items()
            if n not in SWEEP_MANAGED and f.default is not MISSING
        }
        defaults = json.loads(json.dumps(defaults))  # tuples as lists
        keys = list(self.grid)
        out = []
        for values in itertools.product(*(self.grid[k] for k in keys)):
            settings = dict(zip(keys, values, strict=True))
            config = {**defaults, **self.train, **settings}
            cell = Cell(
                cell_id(settings, config, self.kind),
                settings,
                config,
                self.kind,
                self.evaluation,
                self.sleep,
            )
            try:
                cell.train_config("runs")
            except ValueError as exc:
                where = ", ".join(f"{k}={v!r}" for k, v in settings.items()) or "the only cell"
                raise ManifestError(f"{self.name}: cell {where}: {exc}") from None
            out.append(cell)
        return out

    def to_json(self) -> dict[str, Any]:
        """The JSON form (``OUT/manifest.json``)."""
        return {
            "version": MANIFEST_VERSION,
            "name": self.name,
            "kind": self.kind,
            "sleep": self.sleep,
            "train": self.train,
            "grid": self.grid,
            "evaluation": self.evaluation.to_json(),
        }


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML manifest file.

    Raises:
        ManifestError: A missing file or TOML syntax error (with the file's name).
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ManifestError(f"no manifest file {str(path)!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: cannot read the manifest ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(f"{path}: not valid TOML ({exc})") from None


def check_tables(raw: dict[str, Any], source: str = "manifest") -> None:
    """Refuse an unknown table, or a table given as another value (``train = 3``).

    Raises:
        ManifestError: One line naming the table.
    """
    for table in raw:
        if table not in TABLES:
            raise ManifestError(
                f"{source}: unknown table [{table}]; valid: {', '.join(f'[{t}]' for t in TABLES)}"
            )
        if not isinstance(raw[table], dict):
            raise ManifestError(
                f"{source}: {table!r} must be a table [{table}], got {_brief(raw[table])}"
            )


def check_manifest(raw: dict[str, Any], source: str = "manifest") -> Manifest:
    """Check a manifest's tables (TOML values) and build the :class:`Manifest`.

    Raises:
        ManifestError: One line naming the offending table or key.
    """
    check_tables(raw, source)
    sweep = raw.get("sweep", {})
    unknown = sorted(set(sweep) - set(SWEEP_KEYS))
    if unknown:
        raise ManifestError(
            f"{source} [sweep]: unknown key {unknown[0]!r}; valid: {', '.join(SWEEP_KEYS)}"
        )
    name = sweep.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ManifestError(f"{source} [sweep] name: a non-empty string, got {name!r}")
    kind = sweep.get("kind", "train")
    if kind not in KINDS:
        raise ManifestError(f"{source} [sweep] kind: one of {', '.join(KINDS)}, got {kind!r}")
    sleep = sweep.get("sleep", 0.0)
    if not isinstance(sleep, int | float) or isinstance(sleep, bool) or not 0 <= sleep < 3600:
        raise ManifestError(f"{source} [sweep] sleep: seconds in [0, 3600), got {sleep!r}")
    train = {k: check_field(f"{source} [train] {k}", k, v) for k, v in raw.get("train", {}).items()}
    grid: dict[str, list[Any]] = {}
    for k, values in raw.get("grid", {}).items():
        key = f"{source} [grid] {k}"
        if k in train:
            raise ManifestError(f"{key}: also set in [train]; give a field in one of them")
        if not isinstance(values, list):
            raise ManifestError(
                f"{key}: a list of values, got {values!r}; put a single value in [train]"
            )
        if not values:
            raise ManifestError(f"{key}: an empty list makes an empty product (no cells)")
        if len(values) > MAX_CELLS:
            raise ManifestError(f"{key}: {len(values)} values; a sweep has at most {MAX_CELLS} "
                                "cells")  # fmt: skip
        checked = [check_field(key, k, v) for v in values]
        seen: set[str] = set()
        for v in checked:
            if json.dumps(v) in seen:
                raise ManifestError(f"{key}: {v!r} is listed twice (two identical cells)")
            seen.add(json.dumps(v))
        grid[k] = checked
    cells = math.prod(len(v) for v in grid.values())
    if cells > MAX_CELLS:
        raise ManifestError(
            f"{source} [grid]: {' x '.join(str(len(v)) for v in grid.values())} = {cells} cells; "
            f"a sweep has at most {MAX_CELLS}"
        )
    evaluation = check_evaluation(raw.get("evaluation", {}), source)
    if kind == "train" and not train and not grid:
        raise ManifestError(
            f"{source}: no [train] or [grid] fields, so its one cell would train every default "
            "(3,000,000 steps); set or vary at least one TrainConfig field"
        )
    return Manifest(name, kind, train, grid, evaluation, float(sleep))


def parse_value(text: str) -> Any:
    """A flag's value: a TOML value (``3``, ``1e-4``, ``true``, ``[64, 64]``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_grid_values(text: str) -> list[Any]:
    """``0,1,2``, a range ``0-4``, a TOML list ``[[64, 64], [32, 32]]``, or names ``ppo,sac``."""
    text = text.strip()
    if text.startswith("["):
        value = parse_value(text)
        if isinstance(value, list):
            return value
    match = re.fullmatch(r"([0-9]{1,19})-([0-9]{1,19})", text)
    if match and int(match.group(1)) <= int(match.group(2)):
        lo, hi = int(match.group(1)), int(match.group(2))
        if hi - lo + 1 > MAX_CELLS:  # checked before the list is built
            raise ManifestError(
                f"--grid range {text!r} has {hi - lo + 1} values; a sweep has at most "
                f"{MAX_CELLS} cells"
            )
        return list(range(lo, hi + 1))
    return [parse_value(v.strip()) for v in text.split(",") if v.strip()]


def split_assignment(text: str, flag: str) -> tuple[str, str]:
    """``KEY=VALUE`` as (key with ``-`` as ``_``, value); a ManifestError otherwise."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ManifestError(f"{flag} takes KEY=VALUE, got {text!r}")
    return key.strip().replace("-", "_"), value


def merge_flags(
    raw: dict[str, Any],
    sets: Sequence[str] = (),
    grids: Sequence[str] = (),
    evaluation: dict[str, Any] | None = None,
    source: str = "manifest",
) -> dict[str, Any]:
    """The manifest tables with ``--set KEY=VALUE``, ``--grid KEY=V1,V2`` and evaluation flags.

    A flag replaces the manifest's entry for its key (in either table).
    """
    check_tables(raw, source)
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    train, grid = dict(out.get("train", {})), dict(out.get("grid", {}))
    for text in sets:
        key, value = split_assignment(text, "--set")
        grid.pop(key, None)
        train[key] = parse_value(value)
    for text in grids:
        key, value = split_assignment(text, "--grid")
        train.pop(key, None)
        grid[key] = parse_grid_values(value)
    out["train"], out["grid"] = train, grid
    if evaluation:
        out["evaluation"] = {**out.get("evaluation", {}), **evaluation}
    return {k: v for k, v in out.items() if v != {} or k in raw}


# --- the folders -------------------------------------------------------------------------------


def cells_dir(out: str | Path) -> Path:
    """Where the cells' folders are."""
    return Path(out) / "cells"


def read_result(folder: Path) -> dict[str, Any] | None:
    """A cell's ``result.json``, or None if it has none (or an unreadable one)."""
    try:
        data = json.loads((folder / "result.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def cell_state(cell: Cell, out: str | Path) -> str:
    """``done`` / ``diverged`` (finished), ``error``, ``partial`` (resumable) or ``new``.

    A finished result evaluated with other scenarios or seeds than the manifest's counts as
    ``partial``: its model is kept, and only the evaluation runs again.
    """
    from dzarm.train.train import checkpoints

    folder = cells_dir(out) / cell.id
    result = read_result(folder)
    if result is not None:
        status = result.get("status")
        if status in FINISHED and result.get("evaluation_spec") == cell.evaluation.to_json():
            return str(status)
        if status == "error":
            return "error"
    if (folder / "final_model.safetensors").is_file() or checkpoints(folder):
        return "partial"
    return "new"


def describe_cells(cells: Sequence[Cell], out: str | Path | None) -> str:
    """One line per cell: its id, state (with ``out``) and settings."""
    lines = []
    for i, cell in enumerate(cells):
        state = cell_state(cell, out) if out is not None else "new"
        settings = ", ".join(f"{k}={v}" for k, v in cell.settings.items()) or "(one cell)"
        lines.append(f"{i + 1:3d}. {cell.id}  [{state}]  {settings}")
    return "\n".join(lines)


# --- one cell (runs in a Ray worker) -----------------------------------------------------------


def _node() -> dict[str, Any]:
    info: dict[str, Any] = {"hostname": socket.gethostname(), "pid": os.getpid(), "node_id": None}
    try:
        import ray

        if ray.is_initialized():
            info["node_id"] = ray.get_runtime_context().get_node_id()
    except ImportError:
        pass
    return info


def _final_model_done(config: TrainConfig) -> Path | None:
    """The final model of a cell whose training already reached its budget, if any."""
    final = Path(config.out) / config.name / "final_model.safetensors"
    try:
        recipe = json.loads(final.with_suffix(".json").read_text())
    except (OSError, ValueError):
        return None
    if final.is_file() and int(recipe.get("timesteps", -1)) >= config.timesteps:
        return final
    return None


def _train(cell: Cell, cells: Path) -> Path:
    """Train the cell's policy, resuming from its newest checkpoint; returns the final model."""
    from dzarm.train.train import RUN_FILES, read_latest_checkpoint, train

    config = cell.train_config(cells)
    done = _final_model_done(config)
    if done is not None:
        print(f"training already done: {done}")
        return done
    folder = cells / cell.id
    if read_latest_checkpoint(folder) is not None:
        config = replace(config, resume=True)
    elif any((folder / name).exists() for name in RUN_FILES):
        config = replace(config, overwrite=True)  # a start with no checkpoint yet
    return train(config, progress=False)


def reference_controller(config: dict[str, Any]) -> str:
    """What a cell's policy is compared with: its base (residual), or hinf-proj (track)."""
    if config.get("task", "residual") == "track":
        return TRACK_REFERENCE
    return str(config["base"])


def _evaluate(cell: Cell, model: Path) -> dict[str, Any]:
    """The harness on the evaluation scenarios and seeds: the final model next to its reference.

    The policy is named after its task (``residual`` or ``track``); the reference is its base
    controller, or :data:`TRACK_REFERENCE` for a Track-task policy.
    """
    from dzarm.envs.arm_env import resolve_scenario
    from dzarm.eval.harness import Evaluation as HarnessEvaluation
    from dzarm.eval.harness import run_batch
    from dzarm.eval.report import to_json_dict
    from dzarm.train.policy import load_controller

    task = str(cell.config.get("task", "residual"))
    reference = reference_controller(cell.config)
    scenarios, seeds = cell.evaluation.expanded, list(cell.evaluation.seeds)
    episodes = []
    for scenario in scenarios:
        dt = resolve_scenario(scenario).time.control_period
        policy = load_controller(model, dt=dt, name=task)
        episodes += run_batch([policy, reference], scenario, seeds,
                              seconds=cell.evaluation.seconds, traces=False)  # fmt: skip
    evaluation = HarnessEvaluation(
        episodes,
        {
            "controllers": [task, reference],
            "scenarios": scenarios,
            "seeds": seeds,
            "seconds": cell.evaluation.seconds,
        },
    )
    doc = to_json_dict(evaluation)
    doc.pop("created")  # wall clock: kept out so that results compare
    return doc


def scores(evaluation: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per scenario: the policy's and the reference's errors [rad], their ratio, divergences.

    The policy is the evaluation's first controller, the reference (``base``: the residual's
    base controller, or hinf-proj for a Track-task policy) its second. The error is the
    steady-state RMS joint error, mean over joints and the episodes that did not diverge (as in
    the harness's ratio table).
    """
    rows = {(r["controller"], r["scenario"]): r for r in evaluation["summary"]}
    policy, base = evaluation["config"]["controllers"][:2]
    out = {}
    for scenario in evaluation["config"]["scenarios"]:
        mine, theirs = rows[(policy, scenario)], rows[(base, scenario)]
        error, base_error = _joint_mean(mine), _joint_mean(theirs)
        ratio = error / base_error if error is not None and base_error else None
        out[scenario] = {
            "error": error,
            "base_error": base_error,
            "ratio": ratio,
            "diverged": mine["n_diverged"],
            "base_diverged": theirs["n_diverged"],
            "lost_tracking": mine["n_lost_tracking"],
        }
    return out


def _joint_mean(row: dict[str, Any]) -> float | None:
    values = row["rms_error_mean"]
    if values is None or any(v is None for v in values):
        return None
    return float(sum(values) / len(values))


@contextlib.contextmanager
def _log_to(path: Path) -> Any:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as log:
        print(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} pid {os.getpid()}", file=log, flush=True)
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            yield


def run_cell(data: dict[str, Any], cells: str) -> dict[str, Any]:
    """Run one cell (a Ray task): train or resume, evaluate, write ``result.json`` last.

    An exception, or a policy that diverges in the evaluation, is recorded in ``result.json``
    (``status`` ``error`` or ``diverged``) rather than raised. Ctrl-C (a cancelled task) raises,
    after the training saved its checkpoint. Returns the result and the bytes of the cell's
    small files (:data:`CELL_FILES`), so that a driver on other storage can keep them.
    """
    cell = Cell.from_json(data)
    folder = Path(cells) / cell.id
    started, clock = time.time(), time.perf_counter()
    result: dict[str, Any] = {
        "version": RESULT_VERSION,
        "id": cell.id,
        "kind": cell.kind,
        "settings": cell.settings,
        "config": cell.config,
        "evaluation_spec": cell.evaluation.to_json(),
        "status": "done",
        "error": None,
    }
    node = _node()
    with _log_to(folder / "cell.log"):
        try:
            if cell.kind == "sleep":
                time.sleep(cell.sleep)
            else:
                import torch

                torch.set_num_threads(cell.cpus)
                model = _train(cell, Path(cells))
                result["evaluation"] = evaluation = _evaluate(cell, model)
                result["scores"] = per = scores(evaluation)
                diverged = {s: v["diverged"] for s, v in per.items() if v["diverged"]}
                if diverged:
                    result["status"] = "diverged"
                    result["error"] = "the policy diverged in the evaluation: " + ", ".join(
                        f"{s} ({n} of {len(cell.evaluation.seeds)} seeds)"
                        for s, n in diverged.items()
                    )
        except Exception as exc:
            result.update(
                status="error",
                error=f"{type(exc).__name__}: {exc}",
                traceback=traceback.format_exc(),
            )
            traceback.print_exc()
    result["timing"] = {"started": started, "wall_time_s": time.perf_counter() - clock}
    result["node"] = node
    write_text(folder / "result.json", json.dumps(_finite(result), indent=2) + "\n")
    files = {n: (folder / n).read_bytes() for n in CELL_FILES if (folder / n).is_file()}
    return {"result": result, "files": files}


def _finite(value: Any) -> Any:
    from dzarm.eval.metrics import nan_to_none

    return nan_to_none(value)


# --- the sweep ---------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What a sweep did: the cells' states at the end, and which ran now."""

    states: dict[str, str]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0

    @property
    def failed(self) -> list[str]:
        """Cells that ended with an error or a diverged evaluation."""
        return [c for c, s in self.states.items() if s not in ("done",)]


def _start_ray(ray: Any, address: str | None, workers: int | None) -> bool:
    """Connect to ``address``, or start a local instance; True if this call started it."""
    import logging

    if ray.is_initialized():
        return False
    common = {"log_to_driver": False, "logging_level": logging.WARNING, "include_dashboard": False}
    if address:
        common.pop("include_dashboard")
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ClusterUnreachable(
                f"cannot connect to the Ray cluster at {address}: {first}"
            ) from None
    else:
        ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, **common)
    return True


def _keep_files(folder: Path, files: dict[str, bytes]) -> None:
    """Write the cell's files where the driver reads them, unless they are already there."""
    for name, data in files.items():
        path = folder / name
        try:
            if path.read_bytes() == data:
                continue
        except OSError:
            pass
        write_bytes(path, data)


def _line(i: int, n: int, cell: Cell, result: dict[str, Any], seconds: float) -> str:
    status = result["status"]
    node = str(result.get("node", {}).get("node_id") or "?")[:8]
    text = f"[{i}/{n}] {cell.id}: {status} in {seconds:.1f} s on node {node}"
    per = result.get("scores")
    if status == "done" and per:
        errors = [v["error"] for v in per.values() if v["error"] is not None]
        ratios = [v["ratio"] for v in per.values() if v["ratio"] is not None]
        if errors and ratios:
            text += (
                f" (mean RMS error {1e3 * sum(errors) / len(errors):.3f} mrad, "
                f"{sum(ratios) / len(ratios):.3f}x the base)"
            )
    elif result.get("error"):
        text += f": {result['error'].splitlines()[0][:200]}"
    return text


def run_sweep(
    manifest: Manifest,
    out: str | Path,
    *,
    address: str | None = None,
    workers: int | None = None,
    stream: TextIO | None = None,
    report: bool = True,
    cancel_wait: float = 60.0,
) -> SweepOutcome:
    """Run every unfinished cell of ``manifest`` into ``out`` on Ray, then write the report.

    Args:
        manifest: The checked manifest.
        out: The sweep's folder (``manifest.json``, ``cells/``, the report).
        address: An existing Ray cluster (``ray start --head``'s address); None: ``RAY_ADDRESS``
            if set, else a local instance started here with ``workers`` CPUs.
        workers: Cells that run at once (the local instance's CPUs; on a cluster, a cap).
        stream: Where the per-cell lines go (default stdout).
        report: Write ``sweep.json`` and the rest of the report at the end.
        cancel_wait: On Ctrl-C, seconds to let running cells save their checkpoints.

    Raises:
        MissingDependency: Ray is not installed.
        KeyboardInterrupt: After cancelling the running cells (finished ones stay intact).
    """
    from dzarm.eval.progress import progress

    ray = require_ray()
    out = Path(out).absolute()  # the same path for every worker, whatever its cwd
    stream = sys.stdout if stream is None else stream
    cells = manifest.cells()
    write_text(
        out / "manifest.json",
        json.dumps(
            {**manifest.to_json(), "cells": [{"id": c.id, "settings": c.settings} for c in cells]},
            indent=2,
        )
        + "\n",
    )
    states = {c.id: cell_state(c, out) for c in cells}
    todo = [c for c in cells if states[c.id] not in FINISHED]
    outcome = SweepOutcome(states, skipped=[c.id for c in cells if states[c.id] in FINISHED])
    print(
        f"sweep {manifest.name}: {len(cells)} cells, {len(outcome.skipped)} finished "
        f"(skipped), {len(todo)} to run",
        file=stream,
        flush=True,
    )
    clock = time.perf_counter()
    if todo:
        address = address or os.environ.get("RAY_ADDRESS") or None
        started = _start_ray(ray, address, workers)
        try:
            _run(ray, todo, out, outcome, workers, stream, progress, len(cells), cancel_wait)
        finally:
            if started:
                ray.shutdown()
    outcome.wall_time_s = time.perf_counter() - clock
    if report:
        from dzarm.train.sweep_report import write_report

        paths = write_report(out)
        print(f"wrote {', '.join(str(p) for p in paths)}", file=stream, flush=True)
    return outcome


def _run(
    ray: Any,
    todo: list[Cell],
    out: Path,
    outcome: SweepOutcome,
    workers: int | None,
    stream: TextIO,
    progress: Callable[..., Any],
    total: int,
    cancel_wait: float,
) -> None:
    remote = ray.remote(run_cell)
    folder = cells_dir(out)
    queue, pending = list(todo), dict[Any, Cell]()
    limit = workers or len(queue)
    submitted: dict[Any, float] = {}
    finished = total - len(todo)
    bar = progress(total, "sweep", unit="cell", initial=finished)
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                cell = queue.pop(0)
                ref = remote.options(
                    num_cpus=cell.cpus, max_retries=0, name=f"cell {cell.id}"
                ).remote(cell.to_json(), str(folder))
                pending[ref], submitted[ref] = cell, time.perf_counter()
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    reply = ray.get(ref)
                    _keep_files(folder / cell.id, reply["files"])
                    result = reply["result"]
                except ray.exceptions.RayError as exc:  # the worker died: record it here
                    result = {
                        "version": RESULT_VERSION,
                        "id": cell.id,
                        "kind": cell.kind,
                        "settings": cell.settings,
                        "status": "error",
                        "error": f"{type(exc).__name__}: {str(exc).splitlines()[0]}",
                    }
                    write_text(folder / cell.id / "result.json", json.dumps(result, indent=2))
                finished += 1
                outcome.states[cell.id] = result["status"]
                outcome.ran.append(cell.id)
                line = _line(finished, total, cell, result, time.perf_counter() - submitted[ref])
                writer = getattr(bar, "write", None)
                (writer or (lambda s: print(s, file=stream, flush=True)))(line)
                bar.update(1)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted: stopping {len(pending)} running cell(s); each saves its "
            "checkpoint, finished cells are intact",
            file=stream,
            flush=True,
        )
        for ref in pending:
            ray.cancel(ref, force=False)
        with contextlib.suppress(Exception):
            ray.wait(list(pending), num_returns=len(pending), timeout=cancel_wait)
        raise
    finally:
        bar.close()


def manifest_from_out(out: str | Path) -> Manifest:
    """The manifest a sweep wrote into ``out`` (``manifest.json``)."""
    try:
        data = json.loads((Path(out) / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        raise ManifestError(f"{out}: no sweep here (manifest.json: {exc})") from None
    raw: dict[str, Any] = {
        "sweep": {"name": data["name"], "kind": data["kind"], "sleep": data["sleep"]},
        "train": data["train"],
        "grid": data["grid"],
        "evaluation": {k: v for k, v in data["evaluation"].items() if v is not None},
    }
    return check_manifest(raw, str(out))
