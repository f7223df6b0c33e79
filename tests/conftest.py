"""Session-wide test settings: keep the rerun CLI from writing analytics or config files."""

from __future__ import annotations

import os
import tempfile

import pytest


def pytest_configure(config: pytest.Config) -> None:
    home = tempfile.mkdtemp(prefix="dzarm-tests-")
    os.environ["CI"] = "1"
    os.environ["XDG_CONFIG_HOME"] = os.path.join(home, "config")
    os.environ["XDG_DATA_HOME"] = os.path.join(home, "data")
    os.environ.setdefault("MPLBACKEND", "Agg")
