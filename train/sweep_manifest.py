"""Sweep manifests, their cells and the cells' folders (:mod:`dzarm.train.sweep` runs them).

A manifest is a TOML file (or the same as flags) whose ``[grid]`` lists values of
:class:`dzarm.train.config.TrainConfig` fields, ``[train]`` fixes others, and ``[evaluation]``
(an :class:`EvaluationPlan`) says on which scenarios and seeds every cell is evaluated. The
product of the grid is the cells; each has its folder ``OUT/cells/<id>/`` (the id is the grid
values plus a hash of the whole training config).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

from dzarm.envs.validation import brief as _brief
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
ADDED_FIELDS = (
    "task",
    "buffer_size",
    "learning_starts",
    "train_freq",
    "gradient_steps",
    "tau",
    "ent_coef",
    "action_noise",
    "error_scale",
)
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
class EvaluationPlan:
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


def check_evaluation(table: dict[str, Any], source: str) -> EvaluationPlan:
    """The ``[evaluation]`` table as an :class:`EvaluationPlan` (defaults for missing keys)."""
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
    return EvaluationPlan(
        tuple(scenarios), tuple(seeds), None if seconds is None else float(seconds)
    )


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
    evaluation: EvaluationPlan = field(default_factory=EvaluationPlan)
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
        evaluation = EvaluationPlan(tuple(ev["scenarios"]), tuple(ev["seeds"]), ev["seconds"])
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
    hashed = {
        k: v
        for k, v in config.items()
        if k not in NOT_HASHED and not (k in ADDED_FIELDS and v == TRAIN_FIELDS[k].default)
    }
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
    evaluation: EvaluationPlan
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
            raise ManifestError(
                f"{key}: {len(values)} values; a sweep has at most {MAX_CELLS} cells"
            )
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
