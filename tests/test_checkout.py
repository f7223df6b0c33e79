"""The checkout itself: what git tracks, so that a merge cannot delete local work.

Git treats ignored files as expendable: a commit that tracks a path where a checkout keeps an
ignored folder (``runs/``: every training run and sweep) replaces that folder on merge. A
tracked symlink named ``runs`` did exactly that once, so no tracked path may be a symlink,
nor one of the folders the project writes its outputs to.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
OUTPUT_FOLDERS = ("runs", "results")
"""Where ``dzarm train``, ``dzarm sweep`` and ``dzarm eval`` write by default (ignored)."""


def _tracked() -> list[tuple[str, str]]:
    """``(mode, path)`` of every tracked file, or skip outside a git checkout."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(
        ["git", "ls-files", "-s"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    return [(line.split()[0], line.split("\t", 1)[1]) for line in out.splitlines()]


def test_no_tracked_symlinks() -> None:
    links = [path for mode, path in _tracked() if mode == "120000"]
    assert links == [], f"tracked symlinks: {links}"


def test_output_folders_are_ignored_and_untracked() -> None:
    tracked = _tracked()
    for name in OUTPUT_FOLDERS:
        assert not [p for _, p in tracked if p == name or p.startswith(f"{name}/")], name
        ignored = subprocess.run(["git", "check-ignore", "-q", "--no-index", name], cwd=ROOT)
        assert ignored.returncode == 0, f"{name} is not ignored"
