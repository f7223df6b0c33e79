"""The project as a user installs it: a wheel in a fresh venv (not editable), used elsewhere.

Builds the wheel from this checkout, installs it into a new virtual environment that sees its
dependencies and nothing else, and runs it from a folder that holds no checkout, so that nothing
can come from the source tree. Slow (an install and a cold start): marked slow, run by
``make test``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


def _run(
    cmd: list[str], cwd: Path, timeout: float = 900, **extra_env: str
) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(extra_env)
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, f"{cmd}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
        cwd=out,
    )
    (path,) = out.glob("deadzone_arm-*.whl")
    return path


def _link_dependencies(requirements: list[str], into: Path) -> None:
    """Link this interpreter's installed copies of ``requirements`` and of what they require in
    turn (markers and extras honoured) into the folder ``into``: those, and nothing else."""
    from importlib.metadata import distribution

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    into.mkdir()
    todo, seen = [(Requirement(r), "") for r in requirements], set()
    while todo:
        requirement, extra = todo.pop()
        if requirement.marker is not None and not requirement.marker.evaluate({"extra": extra}):
            continue
        name = canonicalize_name(requirement.name)
        for wanted in ("", *sorted(requirement.extras)):
            if (name, wanted) in seen:
                continue
            seen.add((name, wanted))
            dist = distribution(name)
            todo += [(Requirement(r), wanted) for r in dist.requires or []]
            for top in {f.parts[0] for f in dist.files or []} - {"..", "__pycache__"}:
                link = into / top
                if not link.is_symlink():
                    link.symlink_to(Path(str(dist.locate_file(top))))


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel; returns its bin folder.

    Its dependencies are the ones installed here (the CPU torch of constraints.txt), linked
    into one folder on the venv's path: exactly the closure of the wheel's Requires-Dist, not
    the checkout's editable install nor the dev extras. pip finds them satisfied and installs
    the wheel alone, instead of unpacking torch again (about 2 of this file's 4 minutes).
    """
    folder = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", str(folder)], cwd=folder)
    python = str(folder / "bin" / "python")
    purelib = "import sysconfig; print(sysconfig.get_path('purelib'))"
    site = Path(_run([python, "-c", purelib], cwd=folder).stdout.strip())
    with zipfile.ZipFile(wheel) as archive:
        (metadata,) = [n for n in archive.namelist() if n.endswith(".dist-info/METADATA")]
        requires = Parser().parsestr(archive.read(metadata).decode()).get_all("Requires-Dist")
    _link_dependencies(requires or [], folder / "dependencies")
    (site / "dependencies.pth").write_text(f"{folder / 'dependencies'}\n")
    pip = [python, "-m", "pip", "install", "-q"]
    _run([*pip, "-c", str(ROOT / "constraints.txt"), str(wheel)], cwd=folder)
    return folder / "bin"


def test_wheel_holds_one_import_root_and_the_policy(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    roots = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert roots == {"dzarm"}
    for data in (
        "residual.safetensors",
        "residual.json",
        "residual-adzi.safetensors",
        "residual-adzi.json",
    ):
        assert f"dzarm/train/policies/{data}" in names
    for layer in ("envs", "controllers", "eval", "train"):
        assert f"dzarm/{layer}/py.typed" in names
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "dzarm = dzarm.train.cli:main" in text and "residual = dzarm.train" in text
    assert "track = dzarm.train.track" in text


def test_installed_package_is_not_the_checkout(venv: Path, tmp_path: Path) -> None:
    code = (
        "import dzarm.envs, dzarm.train.policies as p, importlib.resources as r\n"
        "print(dzarm.envs.__file__)\n"
        "print(r.files(p) / 'residual.safetensors')\n"
        "import importlib.util as u\n"  # the dev and sweep extras are not installed
        "assert not [m for m in ('ray', 'scipy', 'pytest') if u.find_spec(m)]\n"
    )
    out = _run([str(venv / "python"), "-c", code], cwd=tmp_path).stdout.splitlines()
    for line in out:
        assert str(venv.parent) in line and str(ROOT) not in line
    assert Path(out[1]).is_file()


def test_gym_make_in_a_fresh_interpreter(venv: Path, tmp_path: Path) -> None:
    code = (
        "import sys, gymnasium as gym\n"
        "env = gym.make('dzarm.envs:dzarm/DeadZoneArm-v1')\n"
        "obs, _ = env.reset(seed=0)\n"
        "assert obs.shape == (10,)\n"
        "import dzarm.train\n"
        "res = gym.make('dzarm/ResidualDeadZoneArm-v1')\n"
        "assert res.reset(seed=0)[0].shape == (14,)\n"
        "assert 'envs' not in sys.modules and 'train' not in sys.modules\n"
    )
    _run([str(venv / "python"), "-c", code], cwd=tmp_path)


def test_after_the_warmup_the_first_runs_compile_nothing(venv: Path, tmp_path: Path) -> None:
    """The warm-up compiles what gym.make and the usual dzarm eval runs need; and the default
    ``dzarm eval`` of the installed wheel runs from another folder, writing every output."""
    # an empty cache of its own, whatever the other tests compiled into the venv's
    cache = str(tmp_path / "numba-cache")
    _run([str(venv / "python"), "-m", "dzarm.eval.warmup"], cwd=tmp_path, NUMBA_CACHE_DIR=cache)
    code = (
        "from numba.core import event\n"
        "compiled = []\n"
        "class Listener(event.Listener):\n"
        "    def on_start(self, ev): compiled.append(ev.data['dispatcher'].py_func.__name__)\n"
        "    def on_end(self, ev): pass\n"
        "event.register('numba:compile', Listener())\n"
        "import gymnasium as gym, dzarm.envs\n"
        "env = gym.make('dzarm/DeadZoneArm-v1'); env.reset(seed=0)\n"
        "env.step(env.action_space.sample())\n"
        "from dzarm.train.cli import main\n"
        "quick = ['--scenarios', 'test', '--seeds', '0', '--no-plots', '--no-rerun']\n"
        "analytic = ['--controllers', 'hinf,case1']\n"
        "for argv in (['eval'], ['eval', *quick, '--out', 'quick'],\n"
        "             ['eval', *analytic, *quick, '--out', 'analytic']):\n"
        "    assert main(argv) == 0\n"
        "print('compiled:', sorted(set(compiled)))\n"
    )
    out = _run([str(venv / "python"), "-c", code], cwd=tmp_path, NUMBA_CACHE_DIR=cache).stdout
    assert "compiled: []" in out, out[-2000:]
    for controller in ("hinf", "case1", "case1+v", "hinf-proj", "hinf+dzi", "residual"):
        assert f"paper     {controller} " in out
    for output in ("results.json", "results.md", "overview.png", "episodes.rrd"):
        assert (tmp_path / "results" / output).is_file(), output
