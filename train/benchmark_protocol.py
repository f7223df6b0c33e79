"""The protocol of the RL benchmark (``benchmarks/track-v1.toml``) and its learned rows' manifests.

The protocol fixes the training scenario, the evaluation scenarios and seeds, the minimum
number of training seeds, the fixed rows and the learned rows (each a ``dzarm sweep`` manifest
and its output folder); every learned row's manifest must train on the protocol's scenario and
evaluate on its scenarios and seeds.
"""

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dzarm.envs import validation
from dzarm.envs.validation import brief
from dzarm.train.config import MAX_SEED
from dzarm.train.sweep_manifest import (
    ManifestError,
    check_manifest,
    read_manifest,
)

REPORT_VERSION = 1
PROTOCOL_KEYS = (
    "name",
    "version",
    "env_id",
    "train_scenario",
    "eval_scenarios",
    "eval_seeds",
    "min_training_seeds",
    "fixed",
)
LEARNED_KEYS = ("label", "manifest", "out")
DEFAULT_PROTOCOL = Path("benchmarks/track-v1.toml")


class ProtocolError(ValueError):
    """A protocol file, or a manifest it names, that does not hold together."""


@dataclass(frozen=True)
class LearnedRow:
    """A learned row: a label, its sweep manifest and the sweep's folder."""

    label: str
    manifest: Path
    out: Path


@dataclass(frozen=True)
class Protocol:
    """A fixed, versioned benchmark protocol (module docstring)."""

    name: str
    version: int
    env_id: str
    train_scenario: str
    eval_scenarios: tuple[str, ...]
    eval_seeds: tuple[int, ...]
    min_training_seeds: int
    fixed: tuple[str, ...]
    learned: tuple[LearnedRow, ...] = ()
    source: str = ""
    seconds: float | None = None
    """Evaluation episode length [s]; None: each scenario's own (the protocol's; the smoke
    run alone shortens it)."""

    @property
    def tag(self) -> str:
        """``name-vN``."""
        return f"{self.name}-v{self.version}"

    @property
    def expanded_scenarios(self) -> list[str]:
        """The evaluation scenarios with ``test`` expanded to the held-out set."""
        from dzarm.envs import TEST_SET

        out: list[str] = []
        for name in self.eval_scenarios:
            out += list(TEST_SET) if name == "test" else [name]
        return out

    def to_json(self) -> dict[str, Any]:
        """Plain data."""
        return {
            "name": self.name,
            "version": self.version,
            "env_id": self.env_id,
            "train_scenario": self.train_scenario,
            "eval_scenarios": list(self.eval_scenarios),
            "eval_seeds": list(self.eval_seeds),
            "min_training_seeds": self.min_training_seeds,
            "fixed": list(self.fixed),
            "learned": [
                {"label": r.label, "manifest": str(r.manifest), "out": str(r.out)}
                for r in self.learned
            ],
        }


def read_protocol(path: str | Path = DEFAULT_PROTOCOL) -> Protocol:
    """Read and check a protocol file; paths in it are relative to the current folder.

    Raises:
        ProtocolError: For a missing file, bad TOML, or a bad or missing key.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ProtocolError(
            f"no protocol file {str(path)!r} (run from a clone of the project, or pass --protocol)"
        ) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ProtocolError(f"{path}: not a readable TOML file: {exc}") from None
    table = raw.get("protocol")
    if not isinstance(table, dict):
        raise ProtocolError(f"{path}: needs a [protocol] table")
    unknown = sorted(set(raw) - {"protocol", "learned"}) + sorted(set(table) - set(PROTOCOL_KEYS))
    missing = [k for k in PROTOCOL_KEYS if k not in table]
    if unknown or missing:
        raise ProtocolError(f"{path}: unknown keys {unknown} / missing keys {missing}")
    try:
        return _checked_protocol(table, raw.get("learned", []), path)
    except ValueError as exc:
        raise ProtocolError(f"{path}: {exc}") from None


def _name(key: str, value: Any, valid: Sequence[str], kind: str) -> str:
    """``value`` if it is one of the ``valid`` names of ``kind`` (a scenario, a controller)."""
    name = validation.text(key, value)
    if name not in valid:
        raise ValueError(f"{key}: unknown {kind} {name!r}; valid: {', '.join(valid)}")
    return name


def _names(key: str, value: Any, valid: Sequence[str], kind: str) -> tuple[str, ...]:
    """A non-empty list of distinct names among ``valid``."""
    if not isinstance(value, list) or not value:
        raise ValueError(f"{key} must be a non-empty list of names, got {brief(value)}")
    names = tuple(_name(f"{key}[{i}]", v, valid, kind) for i, v in enumerate(value))
    if len(set(names)) != len(names):
        raise ValueError(f"{key} lists a name twice: {list(names)}")
    return names


def _checked_protocol(table: dict[str, Any], learned: Any, path: Path) -> Protocol:
    """The protocol of the ``[protocol]`` table and the ``[[learned]]`` rows, each field checked.

    Raises:
        ValueError: One line naming the field and what it accepts.
    """
    from dzarm.controllers import controller_names
    from dzarm.envs import SCENARIOS, TRACK_ID

    name = validation.text("name", table["name"])
    version = validation.integer("version", table["version"])
    env_id = validation.text("env_id", table["env_id"], [TRACK_ID])  # the env it trains on
    train_scenario = _name("train_scenario", table["train_scenario"], list(SCENARIOS), "scenario")
    scenarios = _names("eval_scenarios", table["eval_scenarios"], [*SCENARIOS, "test"], "scenario")
    seeds = table["eval_seeds"]
    if not isinstance(seeds, list) or not seeds:
        raise ValueError(f"eval_seeds must be a non-empty list of integers, got {brief(seeds)}")
    seeds = tuple(
        validation.integer(f"eval_seeds[{i}]", s, 0, MAX_SEED) for i, s in enumerate(seeds)
    )
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"eval_seeds lists a seed twice: {list(seeds)}")
    fixed = _names("fixed", table["fixed"], controller_names(), "fixed controller")
    minimum = validation.integer("min_training_seeds", table["min_training_seeds"], 2)
    if not isinstance(learned, list):
        raise ValueError(f"[[learned]] must be an array of tables, got {brief(learned)}")
    rows = []
    for entry in learned:
        if not isinstance(entry, dict) or sorted(entry) != sorted(LEARNED_KEYS):
            raise ValueError(f"each [[learned]] needs exactly {list(LEARNED_KEYS)}")
        label, manifest, out = (
            validation.text(f"[[learned]] {key}", entry[key]) for key in LEARNED_KEYS
        )
        rows.append(LearnedRow(label, Path(manifest), Path(out)))
    return Protocol(
        name,
        version,
        env_id,
        train_scenario,
        scenarios,
        seeds,
        minimum,
        fixed,
        tuple(rows),
        str(path),
    )


def row_manifest(
    protocol: Protocol,
    row: LearnedRow,
    overrides: Sequence[str] = (),
    grid: Sequence[str] = (),
    evaluation: dict[str, Any] | None = None,
) -> Any:
    """The checked manifest of ``row`` (with ``--set``/``--grid`` style overrides).

    Raises:
        ProtocolError: If the manifest trains or evaluates other than the protocol says.
    """
    from dzarm.train.sweep_manifest import merge_flags

    try:
        raw = merge_flags(
            read_manifest(row.manifest), list(overrides), list(grid), evaluation or {}
        )
        manifest = check_manifest(raw, str(row.manifest))
    except (ManifestError, ValueError) as exc:
        raise ProtocolError(f"{row.label}: {exc}") from None
    spec = manifest.evaluation
    if (
        list(spec.scenarios) != list(protocol.eval_scenarios)
        or list(spec.seeds) != list(protocol.eval_seeds)
        or spec.seconds != protocol.seconds
    ):
        raise ProtocolError(
            f"{row.label}: {row.manifest} evaluates on {list(spec.scenarios)} seeds "
            f"{list(spec.seeds)}, the protocol on {list(protocol.eval_scenarios)} seeds "
            f"{list(protocol.eval_seeds)} (full-length episodes)"
        )
    for cell in manifest.cells():
        if cell.config.get("scenario") != protocol.train_scenario:
            raise ProtocolError(
                f"{row.label}: cell {cell.id} trains on {cell.config.get('scenario')!r}, the "
                f"protocol on {protocol.train_scenario!r}"
            )
    return manifest
