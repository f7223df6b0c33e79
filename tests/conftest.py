"""Session-wide test settings: keep the rerun CLI from writing analytics or config files, give
every Ray instance of the session one auth token from the environment, and run each test marked
``after_module`` after the other tests of its module, whatever order pytest-randomly drew.

Ray's driver caches the token it first loads; a test that starts Ray with another token later
in the same process fails to connect. One session token (never ~/.ray/auth_token) avoids it.
"""

from __future__ import annotations

import os
import secrets
import tempfile
from typing import Any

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
            if info.name != "dzarm.eval.bench":  # the deprecated name of dzarm.eval.speed
                importlib.import_module(info.name)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Move each ``after_module`` test behind the rest of its module (a stable sort: the order
    pytest-randomly shuffled, which runs before this hook, is kept otherwise)."""
    first_seen: dict[str, int] = {}
    for item in items:
        first_seen.setdefault(item.nodeid.split("::")[0], len(first_seen))

    def key(item: pytest.Item) -> tuple[int, bool]:
        module = first_seen[item.nodeid.split("::")[0]]
        return module, item.get_closest_marker("after_module") is not None

    items.sort(key=key)


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    """Name the order's seed last (``-q`` hides pytest-randomly's header line with it)."""
    seed = getattr(config.option, "randomly_seed", None)
    if config.pluginmanager.hasplugin("randomly") and isinstance(seed, int):
        terminalreporter.write_line(f"test order: replay it with --randomly-seed={seed}")
