"""The README: its snippets run as written from a folder with no checkout, it stays a front
door (at most 200 lines), and its claims follow the paper table."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
MAX_LINES = 200


def test_the_readme_has_its_snippets() -> None:
    """gym.make and a controller of one's own, both as Python."""
    assert len(SNIPPETS) >= 2
    assert any("gym.make(" in s for s in SNIPPETS)
    assert any("class " in s and "evaluate(" in s for s in SNIPPETS)


@pytest.mark.parametrize("code", SNIPPETS, ids=[f"snippet{i}" for i in range(len(SNIPPETS))])
def test_snippet_runs_as_written(code: str, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_the_readme_is_a_front_door() -> None:
    """At most 200 lines; it cites the paper by its title and links the docs it leans on."""
    text = README.read_text()
    lines = text.count("\n")
    assert lines <= MAX_LINES, f"README.md has {lines} lines; move reference material to docs/"
    assert "shared/" not in text and "SPEC" not in text
    assert "An adaptive H∞ control for robotic manipulator" in text
    for page in ("docs/model.md", "docs/getting-started.md", "docs/protocol.md"):
        assert f"]({page}" in text, f"README.md does not link {page}"


def _update_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "update_docs", ROOT / "scripts" / "update_docs.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_claims_follow_the_paper_table() -> None:
    """The claims block is computed from the table: another table gives other ratios. (That the
    README's block is current is tests/test_docs.py's check of every generated block.)"""
    module = _update_script()
    table = (ROOT / "docs/paper/results.md").read_text()
    claims = module.claims(table)
    assert "3.1× lower" in claims and "| yes |" in claims
    doubled = table.replace("| paper | case1 | 1.484 |", "| paper | case1 | 2.968 |")
    assert doubled != table and "6.1× lower" in module.claims(doubled)


def test_a_table_loses_the_score_note_and_links_its_definition() -> None:
    module = _update_script()
    table = module.results_table((ROOT / "docs/paper/results.md").read_text())
    assert "score = 100 (ln" not in table and module.SCORE_ANCHOR in table
