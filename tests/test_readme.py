"""The README's Python snippets run as written, from a folder that holds no checkout."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_snippets() -> None:
    assert len(SNIPPETS) >= 4


@pytest.mark.parametrize("code", SNIPPETS, ids=[f"snippet{i}" for i in range(len(SNIPPETS))])
def test_snippet_runs_as_written(code: str, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_the_readme_stands_alone() -> None:
    """No pointer outside the repository; the model's math is in docs/model.md, linked."""
    text = README.read_text()
    assert "shared/" not in text and "SPEC" not in text
    assert "(docs/model.md)" in text and (README.parent / "docs" / "model.md").is_file()


def test_generated_blocks_are_up_to_date() -> None:
    """The README's tables equal what scripts/update_readme.py makes of their sources
    (scenario registry, docs/paper, docs/test-set, docs/speed.md)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "update_readme", README.parent / "scripts" / "update_readme.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text = README.read_text()
    assert module.render(text) == text, "run: python scripts/update_readme.py"
