"""The project as a user installs it: a wheel in a fresh venv (not editable), used elsewhere.

Builds the wheel from this checkout, installs it with its dependencies into a new virtual
environment (the CPU torch of constraints.txt), and runs it from a folder that holds no
checkout, so that nothing can come from the source tree. Slow (a full install): marked slow,
run by ``make test``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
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
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
         cwd=out)  # fmt: skip
    (path,) = out.glob("deadzone_arm-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the wheel and its dependencies; returns its bin folder."""
    folder = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", str(folder)], cwd=folder)
    pip = [str(folder / "bin" / "python"), "-m", "pip", "install", "-q"]
    _run([*pip, "-c", str(ROOT / "constraints.txt"), str(wheel)], cwd=folder)
    return folder / "bin"


def test_wheel_holds_one_import_root_and_the_policy(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    roots = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert roots == {"dzarm"}
    for data in ("residual.safetensors", "residual.json", "residual-adzi.safetensors",
                 "residual-adzi.json"):  # fmt: skip
        assert f"dzarm/train/policies/{data}" in names
    for layer in ("envs", "controllers", "eval", "train"):
        assert f"dzarm/{layer}/py.typed" in names
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "dzarm = dzarm.eval.cli:main" in text and "residual = dzarm.train" in text
    assert "track = dzarm.train.track" in text


def test_installed_package_is_not_the_checkout(venv: Path, tmp_path: Path) -> None:
    code = (
        "import dzarm.envs, dzarm.train.policies as p, importlib.resources as r\n"
        "print(dzarm.envs.__file__)\n"
        "print(r.files(p) / 'residual.safetensors')\n"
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


def test_default_eval_runs_from_another_folder(venv: Path, tmp_path: Path) -> None:
    proc = _run([str(venv / "dzarm"), "eval"], cwd=tmp_path)
    table = proc.stdout
    for controller in ("hinf", "case1", "case1+v", "hinf-proj", "hinf+dzi", "residual"):
        assert f"paper     {controller} " in table
    for output in ("results.json", "results.md", "overview.png", "episodes.rrd"):
        assert (tmp_path / "results" / output).is_file(), output


def test_after_the_warmup_the_first_runs_compile_nothing(venv: Path, tmp_path: Path) -> None:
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
        "from dzarm.eval.cli import main\n"
        "quick = ['--scenarios', 'test', '--seeds', '0', '--no-plots', '--no-rerun']\n"
        "analytic = ['--controllers', 'hinf,case1']\n"
        "for argv in (['eval'], ['eval', *quick], ['eval', *analytic, *quick]):\n"
        "    assert main(argv) == 0\n"
        "print('compiled:', sorted(set(compiled)))\n"
    )
    out = _run([str(venv / "python"), "-c", code], cwd=tmp_path, NUMBA_CACHE_DIR=cache).stdout
    assert "compiled: []" in out, out[-2000:]
