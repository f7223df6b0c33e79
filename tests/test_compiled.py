"""How the numba kernels compile: lazily, each into its own entry of numba's disk cache."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
import warnings

import numba
import numpy as np
import pytest
from numba.core import caching
from numba.core.registry import CPUDispatcher

from dzarm.envs.compiled import kernel

# The layers that define kernels (dzarm.train has none, and imports torch).
PACKAGES = ("dzarm.envs", "dzarm.controllers", "dzarm.eval")
DEPRECATED_MODULES = {"dzarm.eval.bench"}  # forwards to dzarm.eval.speed, and warns


def _kernels() -> dict[str, CPUDispatcher]:
    """Every numba kernel that a module of PACKAGES defines, by its module-level name."""
    found = {}
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if info.name in DEPRECATED_MODULES:
                continue
            module = importlib.import_module(info.name)
            for name, value in vars(module).items():
                if isinstance(value, CPUDispatcher) and value.py_func.__module__ == info.name:
                    found[f"{info.name}.{name}"] = value
    from dzarm.envs.kernels import step_kernels  # built per actuator chain, on first use

    serial, parallel = step_kernels()
    found["dzarm.envs.batch.step_kernel"] = serial
    found["dzarm.envs.batch.step_kernel_parallel"] = parallel
    return found


def test_every_kernel_has_its_own_cache_entry() -> None:
    kernels = _kernels()
    assert "dzarm.envs.batch.step_kernel_parallel" in kernels and len(kernels) > 20
    uncached = [name for name, k in kernels.items() if not isinstance(k._cache, caching.Cache)]
    assert not uncached, f"kernels without cache=True: {uncached}"
    # numba names an entry by function and line, not by options: a shared entry would load one
    # variant's machine code for the other (the serial step for the parallel one)
    entries: dict[str, str] = {}
    for name, k in kernels.items():
        entry = k._cache._cache_file._index_path
        assert entry not in entries, f"{name} and {entries[entry]} share the cache entry {entry}"
        entries[entry] = name


def test_importing_the_packages_compiles_nothing() -> None:
    code = (
        "import importlib, pkgutil\n"
        "from numba.core.registry import CPUDispatcher\n"
        "import dzarm.train.cli, dzarm.eval.warmup, dzarm.train\n"
        f"for package in {PACKAGES!r}:\n"
        "    root = importlib.import_module(package)\n"
        "    for info in pkgutil.walk_packages(root.__path__, package + '.'):\n"
        "        importlib.import_module(info.name)\n"
        "import sys\n"
        "compiled = sorted(f'{m}.{n}' for m, mod in list(sys.modules.items())\n"
        "                  if m.startswith('dzarm') for n, v in vars(mod).items()\n"
        "                  if isinstance(v, CPUDispatcher) and v.signatures)\n"
        "print(compiled)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", f"compiled at import: {out.stdout}"


def _double(x):  # pragma: no cover
    return 2.0 * x


def test_a_kernel_works_without_a_writable_cache_folder(monkeypatch: pytest.MonkeyPatch) -> None:
    # a read-only install with no writable user cache: numba finds no folder for the cache
    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setattr(numba.config, "CACHE_LOCATOR_CLASSES", "", raising=False)
    monkeypatch.setattr("dzarm.envs.compiled._warned", [])
    with pytest.raises(RuntimeError, match="cannot cache function"):
        numba.njit(cache=True)(_double)
    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR"):
        first = kernel()(_double)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # one warning, not one per kernel
        second = kernel(error_model="numpy")(_double)
    assert first(np.float64(1.5)) == second(np.float64(1.5)) == 3.0


def test_a_variant_is_a_copy_under_its_own_name() -> None:
    variant = kernel("other", error_model="numpy")(_double)
    assert variant.py_func.__name__ == "_double_other" and variant.py_func is not _double
    assert variant.py_func.__code__ is _double.__code__
    assert (
        variant._cache._cache_file._index_path != kernel()(_double)._cache._cache_file._index_path
    )
