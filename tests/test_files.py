"""Outputs survive a full disk and a killed writer: the old file or the complete new one.

Also staged runs (the old outputs or all the new ones, never a mix) and the preflight: a bad
output path is refused in one line before any work, proved by a real write (root passes every
``os.access``).
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import rerun as rr

from dzarm.eval import files
from dzarm.eval.files import (
    MANIFEST,
    STAGING_PREFIX,
    TEMP_PREFIX,
    StagedOutputs,
    check_distinct,
    check_output_dir,
    check_output_file,
    prove_writable,
    recover_staging,
    write_text,
)


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 256 KiB tmpfs (needs root, as on this project's machines and CI)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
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
    with pytest.raises(ValueError, match=r"cannot create .*: Permission denied"):
        check_output_dir(folder / "out")
    with pytest.raises(ValueError, match="cannot write in it: Permission denied"):
        check_output_dir(folder)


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
            from dzarm.train.cli import main
            sys.exit(main(["eval", "--controllers", "case1", *{flags!r}]))
        """)
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120
        )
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


# --- the preflight proves writability by writing ----------------------------------------------


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_preflight_refuses_proc_even_as_root() -> None:
    """``os.access`` says yes to root in /proc; the probe file says no."""
    with pytest.raises(ValueError, match="cannot create '/proc/no'") as info:
        check_output_dir("/proc/no/such", "--out")
    assert str(info.value).startswith("--out '/proc/no/such'") and "\n" not in str(info.value)
    with pytest.raises(ValueError, match="cannot write in it"):
        check_output_file(Path("/proc/results.json"), "--json")


@pytest.mark.skipif(not Path("/sys/kernel").is_dir(), reason="needs Linux's /sys")
def test_preflight_refuses_sys_even_as_root() -> None:
    with pytest.raises(ValueError, match=r"cannot create '/sys/x'|cannot write in it"):
        check_output_dir(Path("/sys/x"), "--out")
    with pytest.raises(ValueError, match="cannot write in it"):
        check_output_file(Path("/sys/x.rrd"), "--rerun")


def test_preflight_refuses_the_empty_path_and_a_device(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="empty"):
        check_output_dir("", "--out")
    with pytest.raises(ValueError, match="empty"):
        check_output_file("  ", "--json")
    with pytest.raises(ValueError, match="'/dev/null' is a special file, not a folder"):
        check_output_dir(Path("/dev/null/x"))


def test_preflight_refuses_a_read_only_mount(tmp_path: Path) -> None:
    mount = tmp_path / "ro"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        with pytest.raises(ValueError, match=r"cannot create .*: Read-only file system"):
            check_output_dir(mount / "out", "--out")
        with pytest.raises(ValueError, match="cannot write in it: Read-only file system"):
            check_output_file(mount / "r.json", "--json")
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def test_the_probe_leaves_the_disk_as_it_found_it(tmp_path: Path) -> None:
    (tmp_path / "old").mkdir()
    assert prove_writable(tmp_path / "old") == tmp_path / "old"
    prove_writable(tmp_path / "a" / "b" / "c")  # made, probed, removed again
    assert [p.name for p in tmp_path.iterdir()] == ["old"] and not any((tmp_path / "old").iterdir())


def test_preflight_removes_the_folders_it_made_when_the_probe_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(*args: object, **kwargs: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.tempfile, "mkstemp", full)
    with pytest.raises(ValueError, match="No space left on device"):
        check_output_dir(tmp_path / "a" / "b", "--out")
    assert not any(tmp_path.iterdir())


def test_outputs_that_collide_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "D"
    with pytest.raises(ValueError, match=r"--json '.*results\.md' would overwrite results\.md"):
        check_distinct(out, {"results.md": out / "results.md", "--json": out / "results.md"})
    with pytest.raises(ValueError, match=re.escape("dzarm's own .dzarm-outputs.json")):
        check_distinct(out, {"--json": out / MANIFEST})
    with pytest.raises(ValueError, match=re.escape("dzarm's own .dzarm-staging-x")):
        check_distinct(out, {"--rerun": out / (STAGING_PREFIX + "x") / "e.rrd"})
    with pytest.raises(ValueError, match="is the output folder"):
        check_distinct(out, {"--rerun": out / "sub" / ".."})
    with pytest.raises(ValueError, match=r"--rerun .* would overwrite --json"):
        check_distinct(out, {"--json": tmp_path / "x", "--rerun": out / ".." / "x"})
    check_distinct(out, {"--json": out / "r.json", "--rerun": out / "e.rrd", "x": None})


# --- staged runs: the old outputs or all the new ones ----------------------------------------


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _run(folder: Path, files_: dict[str, str], *, manifest: bool = True) -> StagedOutputs:
    with StagedOutputs(folder, manifest=manifest) as stage:
        for name, text in files_.items():
            write_text(stage.path(folder / name), text)
    return stage


def test_a_staged_run_replaces_its_files_together_and_keeps_foreign_ones(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run(out, {"a.json": "1", "sub/fig.png": "1", "old.png": "1"})
    (out / "mine.txt").write_text("user")
    stage = _run(out, {"a.json": "2", "sub/fig.png": "2"})
    assert _tree(out) == {
        MANIFEST: b'{\n "files": [\n  "a.json",\n  "sub/fig.png"\n ]\n}\n',
        "a.json": b"2",
        "mine.txt": b"user",
        "sub/fig.png": b"2",
    }
    assert stage.removed == [(out / "old.png").resolve()] and stage.committed


def test_an_interrupted_staged_run_leaves_the_old_files_and_no_trace(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _run(out, {"a.json": "1", "b.md": "1"})
    before = _tree(out)
    stage = StagedOutputs(out, manifest=True)
    with pytest.raises(KeyboardInterrupt), stage:
        write_text(stage.path(out / "a.json"), "2")
        raise KeyboardInterrupt
    assert _tree(out) == before
    assert stage.interrupted("dzarm x") == (
        f"dzarm x: interrupted; it wrote nothing, and {out} holds what it held before"
    )
    fresh = tmp_path / "new" / "deeper"
    stage = StagedOutputs(fresh)
    with pytest.raises(RuntimeError), stage:
        write_text(stage.path(fresh / "a.json"), "2")
        raise RuntimeError
    assert not (tmp_path / "new").exists()  # the folders it made for the staging are gone


def test_files_outside_the_folder_move_in_with_the_rest(tmp_path: Path) -> None:
    out, elsewhere = tmp_path / "out", tmp_path / "json" / "r.json"
    with StagedOutputs(out, manifest=True) as stage:
        write_text(stage.path(elsewhere), "j")
        write_text(stage.path(out / "results.md"), "m")
        assert not elsewhere.exists() and not (out / "results.md").exists()
    assert elsewhere.read_text() == "j" and (out / "results.md").read_text() == "m"
    assert json.loads((out / MANIFEST).read_text())["files"] == ["results.md"]


def test_a_file_on_another_file_system_is_copied_in_at_the_commit(
    tmp_path: Path, tiny_disk: Path
) -> None:
    """``--json`` on another disk: a rename cannot cross, so the commit copies, then renames."""
    out, elsewhere = tmp_path / "out", tiny_disk / "r.json"
    with StagedOutputs(out) as stage:
        write_text(stage.path(elsewhere), "j")
        write_text(stage.path(out / "a.md"), "m")
    assert elsewhere.read_text() == "j" and (out / "a.md").read_text() == "m"
    assert [p.name for p in tiny_disk.iterdir()] == ["r.json"] and len(list(out.iterdir())) == 1


def test_owned_names_a_run_no_longer_writes_are_removed(tmp_path: Path) -> None:
    (tmp_path / "learning_curves.png").write_text("old")
    (tmp_path / "cells").mkdir()
    with StagedOutputs(tmp_path, owned=("r.json", "learning_curves.png")) as stage:
        write_text(stage.path(tmp_path / "r.json"), "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cells", "r.json"]


def test_a_kill_mid_commit_is_finished_by_the_next_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    _run(out, {"a.json": "1", "b.md": "1", "c.png": "1"})
    moves = []
    real_move = files._move

    def dies_after_one(staged: Path, target: Path) -> None:
        if moves:
            raise SystemExit("killed")  # not a Ctrl-C: nothing defers it, as with SIGKILL
        moves.append(target)
        real_move(staged, target)

    monkeypatch.setattr(files, "_move", dies_after_one)
    with pytest.raises(SystemExit):
        _run(out, {"a.json": "2", "b.md": "2"})
    monkeypatch.setattr(files, "_move", real_move)
    assert [p.name for p in out.glob(STAGING_PREFIX + "*")]  # journaled: kept for the next run
    recover_staging(out)
    assert {k: v for k, v in _tree(out).items() if k != MANIFEST} == {"a.json": b"2", "b.md": b"2"}
    assert not list(out.glob(STAGING_PREFIX + "*"))


def test_leftover_staging_is_removed_unless_its_process_runs(tmp_path: Path) -> None:
    dead = tmp_path / (STAGING_PREFIX + "dead")
    (dead / "files").mkdir(parents=True)
    (dead / "files" / "results.json").write_text("half")
    (dead / "owner").write_text("999999999\n")
    running = tmp_path / (STAGING_PREFIX + "running")
    running.mkdir()
    (running / "owner").write_text(f"{os.getppid()}\n")  # the process that started pytest
    _run(tmp_path, {"results.json": "new"})
    assert not dead.exists() and running.is_dir()
    assert (tmp_path / "results.json").read_text() == "new"


@contextmanager
def _ctrl_c_mid_commit(monkeypatch: pytest.MonkeyPatch, handler: Any) -> Iterator[None]:
    """Within the block SIGINT's handler is ``handler``, and each move of a commit first sends
    the process a SIGINT; the inherited handler is put back at the block's end."""
    real_move = files._move

    def interrupted(staged: Path, target: Path) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        real_move(staged, target)

    previous = signal.signal(signal.SIGINT, handler)
    monkeypatch.setattr(files, "_move", interrupted)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_during_the_commit_waits_for_its_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Python's own Ctrl-C handler, whatever this process inherited: a process started in the
    # background by a non-interactive shell inherits SIGINT ignored (POSIX), and Python then
    # keeps it ignored; CI runs launched that way saw SIG_IGN here and no KeyboardInterrupt.
    with _ctrl_c_mid_commit(monkeypatch, signal.default_int_handler):
        stage = StagedOutputs(tmp_path)
        with pytest.raises(KeyboardInterrupt), stage:
            for name in ("a", "b", "c"):
                write_text(stage.path(tmp_path / name), name)
    assert stage.committed and sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c"]
    assert stage.interrupted("dzarm x") == (
        f"dzarm x: interrupted after its outputs in {tmp_path} were complete"
    )


def test_an_ignored_ctrl_c_stays_ignored_by_the_commit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with _ctrl_c_mid_commit(monkeypatch, signal.SIG_IGN):
        stage = StagedOutputs(tmp_path)
        with stage:
            write_text(stage.path(tmp_path / "a"), "a")
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    assert stage.committed and (tmp_path / "a").read_text() == "a"
