"""``dzarm view``: open a ``.rrd`` recording in the Rerun viewer shipped with rerun-sdk."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path


class NoDisplay(RuntimeError):
    """No display to open a viewer window on; the message lists the ways that work."""


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view(path: str | Path, web: bool = False, bind: str = "127.0.0.1") -> int:
    """Open ``path`` in the native viewer, or serve the web viewer on ``bind``; its exit code.

    Raises:
        ValueError: No such recording, or no ``rerun`` executable.
        NoDisplay: A window was asked for where there is no display.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such recording {str(path)!r}")
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if rerun is None:
        raise ValueError("the `rerun` executable of rerun-sdk is not on PATH")
    if web:
        return subprocess.call([rerun, "--serve-web", "--bind", bind, str(path)])
    if not _has_display():
        raise NoDisplay(
            f"no display to open a viewer window here (DISPLAY is not set).\n"
            f"  - on a machine with a display: pip install 'rerun-sdk==0.41.*' && rerun {path}\n"
            f"  - or here: dzarm view {path} --web, then open the printed http:// address\n"
            f"  - or drag {path.name} onto the web viewer of the same Rerun version (0.41)"
        )
    return subprocess.call([rerun, str(path)])
