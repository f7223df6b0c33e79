"""Session-wide test settings: keep the rerun CLI from writing analytics or config files, and
give every Ray instance of the session one auth token from the environment.

Ray's driver caches the token it first loads; a test that starts Ray with another token later
in the same process fails to connect. One session token (never ~/.ray/auth_token) avoids it.
"""

from __future__ import annotations

import os
import secrets
import tempfile

import pytest


def pytest_configure(config: pytest.Config) -> None:
    home = tempfile.mkdtemp(prefix="dzarm-tests-")
    os.environ["CI"] = "1"
    os.environ["XDG_CONFIG_HOME"] = os.path.join(home, "config")
    os.environ["XDG_DATA_HOME"] = os.path.join(home, "data")
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"


@pytest.fixture
def every_dzarm_module() -> None:
    """Import every ``dzarm`` module, for a derandomized Hypothesis fuzz.

    Hypothesis also draws constants found in the loaded local modules, so the cases of a
    derandomized test depend on what is imported when it starts; with every ``dzarm`` module
    loaded they depend only on the test files collected, not on the tests that ran before.
    """
    import importlib
    import pkgutil

    for package in ("dzarm.envs", "dzarm.controllers", "dzarm.eval", "dzarm.train"):
        module = importlib.import_module(package)
        for info in pkgutil.walk_packages(module.__path__, f"{package}."):
            importlib.import_module(info.name)
