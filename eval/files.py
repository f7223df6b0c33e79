"""Atomic file output, staged runs and preflight checks: the old outputs or the complete new ones.

Every file the project writes goes through :func:`atomic_path`: the content is written to a
temporary file in the destination's folder, flushed and fsynced, then renamed over the
destination (``os.replace``, atomic on POSIX). An exception, Ctrl-C or a full disk leaves the
destination untouched and removes the temporary file.

A run that writes several files into a folder writes them through :class:`StagedOutputs`: into
a staging folder inside the target, moved in together at the end, so an interrupted run leaves
the earlier run's files whole and never mixes the two. :func:`check_output_dir` and
:func:`check_output_file` prove, before any work, that each output can be written (by writing a
probe file), so a bad path costs nothing; :func:`check_distinct` refuses outputs that would
overwrite each other.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType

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


MANIFEST = ".dzarm-outputs.json"
"""The file, in an output folder, that lists what the last run wrote there."""

STAGING_PREFIX = ".dzarm-staging-"
"""A run writes into ``OUT/.dzarm-staging-*/`` and moves the files into ``OUT`` at its end."""

PROBE_PREFIX = ".dzarm-probe-"
"""The empty file the preflight creates and removes to prove a folder writable."""

RESERVED_PREFIX = ".dzarm-"
"""Names in an output folder that dzarm keeps for itself (manifest, staging, probes)."""

_JOURNAL = "commit.json"
_OWNER = "owner"


def _reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def output_path(text: str, what: str = "output path") -> Path:
    """A path as the user typed it, refusing the empty one (it would mean the current folder).

    Raises:
        ValueError: The text is empty or holds a NUL character.
    """
    if not text.strip():
        raise ValueError(f"{what} is empty; give a path, e.g. results")
    if "\0" in text:
        raise ValueError(f"{what} {text!r} holds a NUL character")
    return Path(text)


def _missing_folders(folder: Path) -> list[Path]:
    """``folder`` and those of its ancestors that do not exist, innermost first."""
    missing: list[Path] = []
    while not os.path.lexists(folder) and folder.parent != folder:
        missing.append(folder)
        folder = folder.parent
    return missing


def prove_writable(folder: str | Path, what: str = "output folder") -> Path:
    """Prove that ``folder`` can take new files: create what is missing of it and a probe file.

    ``os.access`` says yes to root everywhere (``/proc``, ``/sys``, a read-only mount); only a
    real write tells. The folders made for the probe are removed again, so a check leaves the
    disk as it found it.

    Raises:
        ValueError: A one-line reason naming the path.
    """
    folder = Path(folder)
    missing = _missing_folders(folder)
    existing = missing[-1].parent if missing else folder
    if not existing.is_dir():
        kind = "a file" if existing.is_file() else "a special file"
        where = f"{what} {str(folder)!r}" + ("" if existing == folder else f": {str(existing)!r}")
        raise ValueError(f"{where} is {kind}, not a folder")
    created: list[Path] = []
    try:
        for path in reversed(missing):
            try:
                path.mkdir()
            except OSError as exc:
                raise ValueError(
                    f"{what} {str(folder)!r}: cannot create {str(path)!r}: {_reason(exc)}"
                ) from None
            created.append(path)
        try:
            fd, probe = tempfile.mkstemp(prefix=PROBE_PREFIX, dir=folder)
        except OSError as exc:
            reason = _reason(exc)
            raise ValueError(f"{what} {str(folder)!r}: cannot write in it: {reason}") from None
        os.close(fd)
        os.unlink(probe)
    finally:
        for path in reversed(created):
            with contextlib.suppress(OSError):
                path.rmdir()
    return folder


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Check, before any work, that ``path`` is or can become a writable folder.

    Raises:
        ValueError: A one-line reason (empty path, a file in the way, no write, ...).
    """
    if isinstance(path, str):
        path = output_path(path, what)
    return prove_writable(path, what)


def check_output_file(path: str | Path, what: str = "output file") -> Path:
    """Check, before any work, that ``path`` can be written as a file.

    Raises:
        ValueError: If it is a folder, or its folder cannot be created or written.
    """
    target = output_path(path, what) if isinstance(path, str) else Path(path)
    if target.is_dir():
        raise ValueError(f"{what} {str(target)!r} is a folder; give a file path")
    if target.name in ("", ".", ".."):
        raise ValueError(f"{what} {str(target)!r} names no file")
    if target.exists() and not os.access(target, os.W_OK):
        raise ValueError(f"{what} {str(target)!r} is not writable")
    prove_writable(target.parent, f"folder of {what}")
    return target


def check_distinct(folder: str | Path, outputs: dict[str, Path | None]) -> None:
    """Refuse outputs that would overwrite each other, the folder, or dzarm's own files in it.

    Args:
        folder: The run's output folder.
        outputs: Each output file by the flag (or description) that names it; None: not written.

    Raises:
        ValueError: One line naming both sides of the first collision.
    """
    root = Path(folder).resolve()
    seen: dict[Path, str] = {}
    for flag, path in outputs.items():
        if path is None:
            continue
        resolved = path.resolve()
        if resolved == root:
            raise ValueError(f"{flag} {str(path)!r} is the output folder; give a file path")
        inside = resolved.relative_to(root).parts if root in resolved.parents else ()
        if inside and inside[0].startswith(RESERVED_PREFIX):
            raise ValueError(
                f"{flag} {str(path)!r} would be overwritten by dzarm's own "
                f"{inside[0]} ({RESERVED_PREFIX}* names are dzarm's)"
            )
        if resolved in seen:
            raise ValueError(f"{flag} {str(path)!r} would overwrite {seen[resolved]}")
        seen[resolved] = f"{flag} {str(path)!r}"


def _abspath(path: str | Path) -> Path:
    return Path(os.path.abspath(path))


def _read_manifest(folder: Path) -> list[str]:
    try:
        names = json.loads((folder / MANIFEST).read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return []  # no manifest, or a damaged one: nothing is known to be ours
    return [n for n in names if isinstance(n, str)] if isinstance(names, list) else []


def _move(staged: Path, target: Path) -> None:
    """Move a finished file to its place (a copy then a rename across file systems)."""
    if not staged.is_file():
        return  # moved already (a commit that resumes)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(staged, target)
    except OSError as exc:
        if exc.errno != errno.EXDEV:  # --json or --rerun on another file system
            raise
        with atomic_path(target) as temp:
            shutil.copyfile(staged, temp)
        staged.unlink()


def _remove_stale(folder: Path, names: Iterable[str]) -> list[Path]:
    """Delete the files ``names`` inside ``folder`` (never a folder, nothing outside it)."""
    root = folder.resolve()
    removed = []
    for name in sorted(names):
        path = (root / name).resolve()
        if root not in path.parents or not path.is_file():
            continue
        path.unlink()
        removed.append(path)
        parent = path.parent
        while parent != root and parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()
            parent = parent.parent
    return removed


def _apply(staging: Path) -> list[Path]:
    """Carry out the commit journal in ``staging`` (again, if a kill stopped it).

    Returns the earlier run's files it removed. The journal names files relative to the
    staging folder and its parent, the output folder, so a moved folder still resumes right.
    """
    folder = staging.parent
    plan = json.loads((staging / _JOURNAL).read_text())
    moves = [(staging / "files" / name, folder / name) for name in plan["names"]]
    moves += [(staging / staged, Path(target)) for staged, target in plan["outside"]]
    for staged, target in moves:
        _move(staged, target)
    for parent in {target.parent for _, target in moves}:
        _fsync_dir(parent)
    removed = _remove_stale(folder, plan["remove"])
    if plan["manifest"]:
        write_text(folder / MANIFEST, json.dumps({"files": plan["names"]}, indent=1) + "\n")
    shutil.rmtree(staging, ignore_errors=True)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # another user's process
    return True


def recover_staging(folder: str | Path) -> None:
    """Finish or discard the staging folders that killed runs left in ``folder``.

    A staging folder with a commit journal was complete: its moves are finished. One without
    was a run that stopped before its end: it is removed, unless its process still runs.
    """
    folder = _abspath(folder)
    if not folder.is_dir():
        return
    for staging in sorted(folder.glob(STAGING_PREFIX + "*")):
        if not staging.is_dir() or staging.is_symlink():
            continue
        if (staging / _JOURNAL).is_file():
            try:
                _apply(staging)
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise ValueError(
                    f"cannot finish the interrupted commit of an earlier run in "
                    f"{str(staging)!r} ({exc}); move its files by hand or remove "
                    "it"
                ) from None
            continue
        try:
            pid = int((staging / _OWNER).read_text())
        except (OSError, ValueError):
            pid = 0
        if pid and pid != os.getpid() and _alive(pid):
            continue  # a run in progress (another process): ignore it
        shutil.rmtree(staging, ignore_errors=True)


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold a Ctrl-C until the block ends, so that a commit never stops halfway."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda sig, frame: caught.append(sig))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):
        previous(signal.SIGINT, None)  # Python's handler: KeyboardInterrupt, now
    elif caught and previous == signal.SIG_DFL:
        signal.raise_signal(signal.SIGINT)


class StagedOutputs:
    """The outputs of one run, written into a staging folder and moved into place together.

    :meth:`path` gives, for each output, where to write it now; :meth:`commit` moves every
    staged file into place (a journal first, so a kill mid-way is finished by the next run;
    Ctrl-C waits for the moves). On an exception before the commit, :meth:`abort` removes the
    staging folder and any folder it created: the target holds what it held before.

    Args:
        folder: The output folder. Files outside it (``--json elsewhere/r.json``) are staged
            in it too and moved to their own place at the commit.
        manifest: Keep ``folder/.dzarm-outputs.json``: the next run removes the files of this
            one that it does not write again, and never touches a file no run wrote.
        owned: Without a manifest: the names this kind of run writes into ``folder``; those a
            run does not write again are removed at its commit (a plot it no longer makes).
    """

    def __init__(
        self, folder: str | Path, *, manifest: bool = False, owned: Iterable[str] = ()
    ) -> None:
        self.folder = _abspath(folder)
        self._named = Path(folder)  # as the user gave it, for messages
        self.manifest = manifest
        self.owned = list(owned)
        self.committed = False
        self.removed: list[Path] = []
        """The earlier run's files the commit removed (it did not write them again)."""
        self._journaled = False
        self.staging: Path | None = None
        self._outside: dict[Path, Path] = {}
        self._created: list[Path] = []

    def __enter__(self) -> StagedOutputs:
        recover_staging(self.folder)
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if kind is None:
            self.commit()
        else:
            self.abort()

    def _files(self) -> Path:
        if self.staging is None:
            for path in reversed(_missing_folders(self.folder)):
                path.mkdir()
                self._created.append(path)
            self.staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.folder))
            write_text(self.staging / _OWNER, f"{os.getpid()}\n")
        return self.staging / "files"

    def path(self, target: str | Path) -> Path:
        """Where to write ``target`` (a file, or the folder itself) now; its parent exists."""
        target = _abspath(target)
        try:
            relative = target.relative_to(self.folder)
        except ValueError:
            relative = None
        if relative is not None:
            if relative.parts and relative.parts[0].startswith(RESERVED_PREFIX):
                raise ValueError(f"{target} is a name dzarm keeps for itself")
            staged = self._files() / relative
            if not relative.parts:
                staged.mkdir(parents=True, exist_ok=True)
                return staged  # the folder itself, to write several files into
        else:
            staged = self._outside.get(target) or (
                self._files().parent / "outside" / str(len(self._outside)) / target.name
            )
            self._outside[target] = staged
        staged.parent.mkdir(parents=True, exist_ok=True)
        return staged

    def commit(self) -> list[Path]:
        """Move every staged file into place; returns the earlier run's files it removed."""
        if self.committed:
            return []
        files = self._files()
        assert self.staging is not None
        names = sorted(p.relative_to(files).as_posix() for p in files.rglob("*") if p.is_file())
        previous = _read_manifest(self.folder) if self.manifest else self.owned
        outside = [
            [staged.relative_to(self.staging).as_posix(), str(target)]
            for target, staged in self._outside.items()
        ]
        plan = {
            "names": names,
            "outside": outside,
            "manifest": self.manifest,
            "remove": sorted(set(previous) - set(names)),
        }
        with _sigint_deferred():
            write_text(self.staging / _JOURNAL, json.dumps(plan, indent=1) + "\n")
            self._journaled = True  # from here on, the next run finishes what a kill stops
            self.removed = _apply(self.staging)
            self.committed = True
        return self.removed

    def abort(self) -> None:
        """Drop the staged files; remove the folders this run created, if they are empty."""
        if self.committed or self._journaled:
            return  # a failed commit stays journaled: the next run into the folder finishes it
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        for path in reversed(self._created):
            with contextlib.suppress(OSError):
                path.rmdir()
        self._created = []

    def interrupted(self, command: str) -> str:
        """The true one-line message for a Ctrl-C of ``command``, before or after the commit."""
        if self.committed:
            return f"{command}: interrupted after its outputs in {self._named} were complete"
        return (
            f"{command}: interrupted; it wrote nothing, and {self._named} holds what it held before"
        )


def write_report(
    out: Path,
    names: tuple[str, str, str],
    json_text: str,
    markdown: str,
    plot: Callable[[Path], Path | None],
) -> list[Path]:
    """A report's JSON, markdown and plot (``names``, in that order) into ``out``, together.

    ``plot(path)`` draws into ``path``, or returns None when there is nothing to draw; an
    earlier run's plot is then removed, so it never stands beside the new numbers. Returns the
    files written.
    """
    paths = [out / name for name in names]
    with StagedOutputs(out, owned=names) as stage:
        write_text(stage.path(paths[0]), json_text)
        write_text(stage.path(paths[1]), markdown)
        drawn = plot(stage.path(paths[2]))
    return paths[:2] + ([paths[2]] if drawn is not None else [])
