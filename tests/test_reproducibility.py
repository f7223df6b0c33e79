"""Learned evaluations give the same bits under other instruction sets and thread counts.

Shown without a second CPU (docs/reproducibility.md): a short evaluation of both shipped
policies and an analytic law runs in subprocesses under settings that change the code this CPU
runs, and its per-step arrays are compared with the host run's bit for bit. Each case first
checks that its setting took effect (numba's target CPU, numpy's dispatch, glibc's features).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

PROBE = """
import hashlib, json, sys
import numpy as np
import numba
from numba.core.registry import cpu_target
from numpy._core._multiarray_umath import __cpu_features__
from dzarm.controllers import make_controller
from dzarm.eval.harness import run_batch

def digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()

names = ["residual", "residual-adzi", "hinf-proj"]
runs = run_batch(names, "test-mixed", [0], seconds=3.0)
obs = np.random.default_rng(0).uniform(-10.0, 10.0, (256, 14))
codegen = cpu_target.target_context.codegen()
print(json.dumps({
    "loop": {n: digest(r.theta, r.dtheta, r.torque) for n, r in zip(names, runs)},
    "rms": {n: [float(x) for x in r.metrics.rms_error] for n, r in zip(names, runs)},
    "actions": {n: digest(make_controller(n).policy.act(obs)) for n in names[:2]},
    "numba_cpu": codegen._get_host_cpu_name(),
    "numba_avx2": "+avx2" in codegen._get_host_cpu_features(),
    "numba_threads": numba.config.NUMBA_NUM_THREADS,
    "numpy_x86_v3": bool(__cpu_features__.get("X86_V3", __cpu_features__.get("AVX2"))),
    "torch": "torch" in sys.modules,
}))
"""
LEARNED = ("residual", "residual-adzi")
NUMPY_BASELINE = "X86_V4,X86_V3,AVX512_ICL,AVX512_SPR"
"""numpy 2.4's dispatch groups above its x86-64-v2 baseline (older names such as AVX2 are
accepted but no longer change the dispatch)."""
GLIBC_NO_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA"
"""glibc >= 2.33 spells the tunable's features without ``_Usable`` (2.36 here)."""
LIBM_TOLERANCE = 1e-9
"""Relative |RMS error| difference the simulator's libm variants may make in 3 s: 1.3e-13
measured here (sin, cos and exp of glibc's FMA and SSE2 variants differ in the last bit)."""
LIBM_TABLE_TOLERANCE = 1e-3
"""Relative difference of an analytic row's printed numbers in the 20 s paper table under
glibc's SSE2 libm: 4e-4 measured (``hinf+dzi``'s score error, through libm's tanh)."""


def probe(**env: str) -> dict[str, Any]:
    """The probe's report in a subprocess with ``env`` added to this environment."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.fixture(scope="module")
def host() -> dict[str, Any]:
    report = probe()
    assert not report["torch"], "the evaluation of the shipped policies imports torch"
    return report


@pytest.mark.slow
def test_numba_compiled_for_a_generic_x86_64_gives_the_same_bits(
    host: dict[str, Any], request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    """SSE2 only: no AVX, no AVX2, no FMA in any kernel.

    Its own numba cache, kept in pytest's cache folder: the first run compiles every kernel
    (44 s here), later ones load them.
    """
    if not host["numba_avx2"]:
        pytest.skip("this CPU has no AVX2: generic code is what it runs already")
    store = getattr(request.config, "cache", None)  # None under -p no:cacheprovider
    cache = store.mkdir("numba-generic") if store is not None else None
    report = probe(NUMBA_CPU_NAME="generic", NUMBA_CACHE_DIR=str(cache or tmp_path))
    assert (report["numba_cpu"], report["numba_avx2"]) == ("generic", False)
    assert report["loop"] == host["loop"]
    assert report["actions"] == host["actions"]


def test_one_thread_gives_the_same_bits(host: dict[str, Any]) -> None:
    report = probe(NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    assert report["numba_threads"] == 1
    assert report["loop"] == host["loop"]


def test_numpy_without_its_avx_dispatch_gives_the_same_bits(host: dict[str, Any]) -> None:
    if not host["numpy_x86_v3"]:
        pytest.skip("numpy dispatches no x86-64-v3 code on this CPU anyway")
    report = probe(NPY_DISABLE_CPU_FEATURES=NUMPY_BASELINE)
    assert not report["numpy_x86_v3"]
    assert report["loop"] == host["loop"]


def _glibc_features(env: dict[str, str]) -> str:
    out = subprocess.run(
        ["/lib64/ld-linux-x86-64.so.2", "--list-diagnostics"],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
    )
    return "\n".join(line for line in out.stdout.splitlines() if ".active[" in line)


def test_glibc_without_fma_and_avx2_changes_the_simulator_not_the_policy(
    host: dict[str, Any],
) -> None:
    """libm's sin, cos and exp (which the simulator calls) come in FMA and SSE2 variants.

    The policy kernel calls none of them, so its actions stay the same bits; the closed loop
    then differs in the last bits through the simulator's trigonometry, for the analytic law
    as much as for the learned ones, within :data:`LIBM_TOLERANCE`.
    """
    if not Path("/lib64/ld-linux-x86-64.so.2").exists() or not _glibc_features({}):
        pytest.skip("needs glibc >= 2.33 (ld.so --list-diagnostics)")
    changed = _glibc_features({"GLIBC_TUNABLES": GLIBC_NO_FMA})
    if changed == _glibc_features({}):
        pytest.skip("the CPU has neither FMA nor AVX2 to turn off")
    # CPUID leaf 1 ECX bit 12 is FMA: the tunable cleared it
    ecx = re.search(r"features\[0x0\]\.active\[0x2\]=(0x[0-9a-f]+)", changed)
    assert ecx is not None and not int(ecx.group(1), 16) & (1 << 12)
    report = probe(GLIBC_TUNABLES=GLIBC_NO_FMA)
    assert report["actions"] == host["actions"]
    for name, rms in report["rms"].items():
        for ours, theirs in zip(rms, host["rms"][name], strict=True):
            assert ours == pytest.approx(theirs, rel=LIBM_TOLERANCE), name


def _rows(markdown: str) -> dict[str, list[str]]:
    """The table's rows by controller: their cells."""
    rows = [line.split("|")[1:-1] for line in markdown.splitlines() if line.startswith("| paper")]
    return {cells[1].strip(): [c.strip() for c in cells[2:]] for cells in rows}


def test_the_paper_table_without_fma_and_avx2(tmp_path: Path) -> None:
    """The README's table through the documented command under glibc's SSE2 libm.

    The learned rows print the same digits. The analytic rows hold to
    :data:`LIBM_TABLE_TOLERANCE`: ``hinf+dzi``'s smoothed inverse calls libm's tanh, and its
    score error moved in the fourth digit here (0.07580 to 0.07577 mrad).
    """
    if not _glibc_features({}) or _glibc_features({"GLIBC_TUNABLES": GLIBC_NO_FMA}) == (
        _glibc_features({})
    ):
        pytest.skip("needs glibc >= 2.33 and a CPU with FMA or AVX2 to turn off")
    root = Path(__file__).resolve().parent.parent
    command = [
        sys.executable,
        "-m",
        "dzarm.train.cli",
        "eval",
        "--out",
        str(tmp_path),
        "--no-plots",
        "--no-rerun",
    ]
    subprocess.run(
        command,
        env={**os.environ, "GLIBC_TUNABLES": GLIBC_NO_FMA},
        check=True,
        capture_output=True,
        timeout=900,
    )
    committed = _rows((root / "docs" / "paper" / "results.md").read_text())
    fresh = _rows((tmp_path / "results.md").read_text())
    assert set(fresh) == set(committed)
    for name, cells in committed.items():
        if name in LEARNED:
            assert fresh[name] == cells, name
            continue
        for ours, theirs in zip(fresh[name], cells, strict=True):
            if re.fullmatch(r"[-\d.]+", theirs):
                assert float(ours) == pytest.approx(float(theirs), rel=LIBM_TABLE_TOLERANCE)
            else:
                assert ours == theirs, name
