"""Atomic file output and preflight checks: a reader finds the old file or the complete new one.

Every file the project writes goes through :func:`atomic_path`: the content is written to a
temporary file in the destination's folder, flushed and fsynced, then renamed over the
destination (``os.replace``, atomic on POSIX). An exception, Ctrl-C or a full disk leaves the
destination untouched and removes the temporary file. :func:`check_output_dir` and
:func:`check_output_file` run before any work, so a bad path costs nothing.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

TEMP_PREFIX = ".tmp-"
"""Temporary files start with this; a crash can leave one behind, never a truncated target."""


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover  (platforms without directory fds)
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _mode_for(target: Path) -> int:
    """The existing file's permissions, or those of a new file under the current umask."""
    try:
        return target.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The caller writes (and closes) the temporary file inside the block. Parent folders are
    created. On any exception the temporary file is removed and ``path`` is left as it was.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=TEMP_PREFIX + target.name + ".", dir=target.parent)
    os.close(fd)
    temp = Path(name)
    os.chmod(temp, _mode_for(target))  # mkstemp makes 0600; keep what a plain write would give
    try:
        yield temp
        with open(temp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(temp, target)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    _fsync_dir(target.parent)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_path(path) as temp:
        temp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as temp:
        temp.write_bytes(data)
    return Path(path)


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Check, before any work, that ``path`` is or can become a writable folder.

    Raises:
        ValueError: A one-line reason (a file is in the way, no permission, ...).
    """
    folder = Path(path)
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing == folder and not folder.is_dir():
        raise ValueError(f"{what} {str(folder)!r} is a file, not a folder")
    if not existing.is_dir():
        raise ValueError(f"{what} {str(folder)!r}: {str(existing)!r} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {str(folder)!r}: no permission to write in {str(existing)!r}")
    return folder


def check_output_file(path: str | Path, what: str = "output file") -> Path:
    """Check, before any work, that ``path`` can be written as a file.

    Raises:
        ValueError: If it is a folder, or its folder cannot be created or written.
    """
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{what} {str(target)!r} is a folder; give a file path")
    if target.name in ("", ".", ".."):
        raise ValueError(f"{what} {str(target)!r} names no file")
    if target.exists() and not os.access(target, os.W_OK):
        raise ValueError(f"{what} {str(target)!r} is not writable")
    check_output_dir(target.parent, f"folder of {what}")
    return target


MANIFEST = ".dzarm-outputs.json"
"""The file, in an output folder, that lists what the last run wrote there."""


class OutputManifest:
    """What a run wrote into its output folder, so the next run removes only its stale files.

    A run owns the files it wrote: the next run into the same folder deletes those of the last
    run's files that it did not write again (figures of a scenario it no longer runs, say),
    and never touches a file that no run wrote. The list is ``OUT/.dzarm-outputs.json``; it
    grows as files are written, so an interrupted run still knows them.

    Args:
        folder: The output folder.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.previous = self._read()
        self.written: list[str] = []

    def _read(self) -> list[str]:
        import json

        try:
            names = json.loads((self.folder / MANIFEST).read_text())["files"]
        except (OSError, ValueError, KeyError, TypeError):
            return []  # no manifest, or a damaged one: nothing is known to be ours
        return [n for n in names if isinstance(n, str)]

    def _write(self, names: list[str]) -> None:
        import json

        write_text(self.folder / MANIFEST, json.dumps({"files": sorted(names)}, indent=1) + "\n")

    def add(self, *paths: str | Path) -> None:
        """Record files just written (those outside the folder are not the folder's)."""
        root = self.folder.resolve()
        for path in paths:
            try:
                name = Path(path).resolve().relative_to(root).as_posix()
            except ValueError:
                continue
            if name not in self.written:
                self.written.append(name)
        self._write(sorted(set(self.previous) | set(self.written)))

    def finish(self) -> list[Path]:
        """Delete the previous run's files that this run did not write; return them."""
        root = self.folder.resolve()
        removed = []
        for name in sorted(set(self.previous) - set(self.written)):
            path = (root / name).resolve()
            if root not in path.parents or not path.is_file():
                continue  # only files inside the folder, never a folder or a link's target
            path.unlink()
            removed.append(path)
            parent = path.parent
            while parent != root and parent.is_dir() and not any(parent.iterdir()):
                parent.rmdir()
                parent = parent.parent
        self._write(self.written)
        return removed
