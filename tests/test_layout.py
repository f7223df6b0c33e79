"""The code's shape, held by CI: file sizes, one-way layers, and the complexity budget."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("envs", "controllers", "eval", "train")
MAX_LINES = 600
"""Most lines of one module of the package: a longer one holds more than one concern."""


def _package_files() -> list[Path]:
    return sorted(p for layer in LAYERS for p in (ROOT / layer).rglob("*.py"))


def test_no_module_of_the_package_is_over_600_lines() -> None:
    sizes = {str(p.relative_to(ROOT)): len(p.read_text().splitlines()) for p in _package_files()}
    assert len(sizes) > 40  # the layout was found
    over = {name: n for name, n in sizes.items() if n > MAX_LINES}
    assert not over, f"modules over {MAX_LINES} lines: {over}"


def test_the_layers_hold_without_exceptions_and_complexity_is_capped() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    contracts = config["tool"]["importlinter"]["contracts"]
    layers = [c for c in contracts if c["type"] == "layers"]
    assert layers and layers[0]["layers"] == [f"dzarm.{name}" for name in reversed(LAYERS)]
    assert all(not c.get("ignore_imports") for c in contracts), "an import climbs the layers"
    lint = config["tool"]["ruff"]["lint"]
    assert "C90" in lint["select"] and lint["mccabe"]["max-complexity"] == 15
    assert not any("C90" in ignores for ignores in lint.get("per-file-ignores", {}).values())
