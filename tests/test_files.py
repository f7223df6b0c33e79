"""Outputs survive a full disk and a killed writer: the old file or the complete new one.

Also the preflight: a bad output path is refused in one line before any work.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import rerun as rr

from dzarm.eval.files import TEMP_PREFIX, check_output_dir, check_output_file, write_text


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 256 KiB tmpfs (needs root, as on this project's machines and CI)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)],
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def test_full_disk_keeps_the_old_file_and_no_temp(tiny_disk: Path) -> None:
    target = tiny_disk / "results.json"
    write_text(target, json.dumps({"ok": True}))
    with pytest.raises(OSError):
        write_text(target, "x" * 1_000_000)  # 1 MB into 256 KiB
    assert json.loads(target.read_text()) == {"ok": True}
    assert [p.name for p in tiny_disk.iterdir()] == ["results.json"]


WRITER = """
import sys
from dzarm.eval.files import write_text
path, a, b = sys.argv[1], "A" * 4_000_000, "B" * 4_000_000
print("ready", flush=True)
k = 0
while True:
    write_text(path, a if k % 2 else b)
    k += 1
"""


def _kill_after(cmd: list[str], delay: float) -> None:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


def test_a_killed_writer_leaves_the_old_or_the_new_file(tmp_path: Path) -> None:
    target = tmp_path / "big.txt"
    write_text(target, "A" * 4_000_000)
    rng = random.Random(0)
    for _ in range(12):
        _kill_after([sys.executable, "-c", WRITER, str(target)], rng.uniform(0.0, 0.4))
        text = target.read_text()
        assert text in ("A" * 4_000_000, "B" * 4_000_000), (len(text), text[:1])
    # The kills did land inside writes: each left its temporary file (never the target).
    assert len([p for p in tmp_path.iterdir() if p.name.startswith(TEMP_PREFIX)]) >= 3


RECORDER = """
import sys
from dzarm.eval.harness import Evaluation, run_episode
from dzarm.eval.recording import write_recording
ev = Evaluation([run_episode("hinf", "paper", 0, seconds=1.0)], {"test": True})
write_recording(ev, sys.argv[1])
print("ready", flush=True)
while True:
    write_recording(ev, sys.argv[1])
"""


def _rows(path: Path) -> dict[str, int]:
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_a_killed_recording_is_complete_or_absent(tmp_path: Path) -> None:
    """A recording only reaches its name once its footer is written."""
    from dzarm.eval.harness import Evaluation, run_episode
    from dzarm.eval.recording import write_recording

    ev = Evaluation([run_episode("hinf", "paper", 0, seconds=1.0)], {"test": True})
    complete = _rows(write_recording(ev, tmp_path / "reference.rrd"))
    assert complete["/paper/hinf/error/joint1"] >= 2000  # one row per control step
    target = tmp_path / "episodes.rrd"
    rng = random.Random(1)
    for _ in range(4):
        _kill_after([sys.executable, "-c", RECORDER, str(target)], rng.uniform(0.0, 0.5))
        assert _rows(target) == complete
        leftovers = [p for p in tmp_path.iterdir() if not p.name.endswith(".rrd")]
        assert all(p.name.startswith(TEMP_PREFIX) for p in leftovers)


def test_preflight_names_the_bad_path(tmp_path: Path) -> None:
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        check_output_dir(a_file)
    with pytest.raises(ValueError, match="is a file, not a folder"):
        check_output_dir(a_file / "sub")
    with pytest.raises(ValueError, match="is a folder"):
        check_output_file(tmp_path)
    with pytest.raises(ValueError, match="is a file"):
        check_output_file(a_file / "results.json")
    assert check_output_dir(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checking creates nothing


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_preflight_refuses_a_read_only_folder(tmp_path: Path) -> None:  # pragma: no cover
    folder = tmp_path / "ro"
    folder.mkdir(mode=0o500)
    with pytest.raises(ValueError, match="no permission"):
        check_output_dir(folder / "out")


def _bad_path_cases(tmp_path: Path) -> list[list[str]]:
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    return [
        ["--out", str(a_file)],
        ["--out", str(a_file / "sub")],
        ["--json", str(tmp_path)],
        ["--json", str(a_file / "r.json")],
        ["--rerun", str(tmp_path)],
        ["--rerun", str(a_file / "x.rrd")],
        ["--out", str(tmp_path / "ok"), "--json", str(tmp_path / "ok")],
    ]


def test_cli_refuses_bad_output_paths_before_running(tmp_path: Path) -> None:
    for flags in _bad_path_cases(tmp_path):
        code = textwrap.dedent(f"""
            import sys
            import dzarm.eval.harness as h
            def boom(*a, **k):
                raise SystemExit("evaluate ran")
            h.evaluate = boom
            from dzarm.eval.cli import main
            sys.exit(main(["eval", "--controllers", "case1", *{flags!r}]))
        """)
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              cwd=tmp_path, timeout=120)  # fmt: skip
        assert done.returncode == 2, (flags, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in done.stderr, flags


def test_new_files_get_the_umask_mode_and_old_files_keep_theirs(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        fresh = write_text(tmp_path / "fresh.txt", "x")
        assert fresh.stat().st_mode & 0o777 == 0o644
        kept = tmp_path / "kept.txt"
        kept.write_text("x")
        kept.chmod(0o600)
        write_text(kept, "y")
        assert kept.stat().st_mode & 0o777 == 0o600 and kept.read_text() == "y"
    finally:
        os.umask(old)
