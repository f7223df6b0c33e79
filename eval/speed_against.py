"""``dzarm speed --against REV``: this tree and git revision REV timed side by side, in turns.

REV's layer folders (``envs``, ``controllers``, ``eval``, ``train``) come out of ``git archive``
into a temporary folder; each tree runs in its own worker process
(:mod:`dzarm.eval.speed_worker`) whose ``PYTHONPATH`` starts with a ``dzarm/`` folder of links to
that tree's layers (``dzarm`` is a namespace package, so the links are the whole package). The two
workers take turns, repeat by repeat and in alternating order: this host's speed drifts by up to
1.5x within seconds, and the ratio of rates taken in turns does not. The temporary folder is
removed afterwards.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from dzarm.eval.speed_envs import vector_steps
from dzarm.eval.speed_settings import SUITE_SEEDS, TARGET_N

LAYERS = ("envs", "controllers", "eval", "train")
"""The folders a dzarm tree is made of; each is imported as ``dzarm.<layer>``."""
THIS_TREE = Path(__file__).resolve().parent.parent
"""The folder holding this code's four layers: a checkout's root, or an install's ``dzarm/``."""


@dataclass(frozen=True)
class Rates:
    """The best arm-steps/s of this tree (``new``) and of the revision (``old``)."""

    new: float
    old: float

    @property
    def ratio(self) -> float:
        """This tree's rate over the revision's."""
        return self.new / self.old


@dataclass(frozen=True)
class AgainstResult:
    """The side-by-side rates: the closed-loop vector env and the test suite (None if skipped)."""

    revision: str
    commit: str
    num_envs: int
    steps: int
    repeats: int
    closed_loop: Rates
    suite: Rates | None


def _git(args: Sequence[str], cwd: Path) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, check=False)


def _link_tree(tree: Path, into: Path) -> Path:
    """A folder holding ``dzarm/<layer>`` links to ``tree``'s layers: the PYTHONPATH entry."""
    package = into / "dzarm"
    package.mkdir(parents=True)
    for layer in LAYERS:
        (package / layer).symlink_to(tree / layer, target_is_directory=True)
    return into


class OtherTree:
    """Git revision ``revision`` of the repository holding this tree, extracted for timing.

    Raises:
        ValueError: One line: no git repository here, an unknown revision, or a revision
            without the four layer folders.
    """

    def __init__(self, revision: str, repo: Path = THIS_TREE) -> None:
        self.revision = revision
        if shutil.which("git") is None:
            raise ValueError("--against needs git on PATH")
        found = _git(["rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}"], repo)
        if found.returncode != 0:
            inside = _git(["rev-parse", "--git-dir"], repo).returncode == 0
            raise ValueError(
                f"--against {revision!r}: unknown revision in {repo}"
                if inside
                else f"--against needs a git checkout; {repo} is not one"
            )
        self.commit = found.stdout.decode().strip()
        self.folder = Path(tempfile.mkdtemp(prefix="dzarm-speed-"))
        try:
            archive = _git(["archive", "--format=tar", self.commit, *LAYERS], repo)
            if archive.returncode != 0:
                raise ValueError(
                    f"--against {revision!r} is not a dzarm tree: it lacks one of the folders "
                    f"{', '.join(LAYERS)}"
                )
            with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
                if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4: refuse odd members
                    tar.extractall(self.folder / "tree", filter="data")
                else:  # pragma: no cover
                    tar.extractall(self.folder / "tree")  # git archive of a commit
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Remove the extracted tree and the links."""
        shutil.rmtree(self.folder, ignore_errors=True)

    def compare(
        self, sizes: Sequence[int], arm_steps: int, repeats: int, suite: bool = True
    ) -> AgainstResult:
        """Time both trees in turns; the best of ``repeats`` runs of each.

        The closed loop runs at N = TARGET_N (else the largest of ``sizes``); with ``suite``,
        the analytic test suite too.
        """
        num_envs = TARGET_N if TARGET_N in sizes else max(sizes)
        steps = vector_steps(num_envs, arm_steps)
        seeds = ",".join(map(str, SUITE_SEEDS)) if suite else ""
        args = [str(num_envs), str(steps), seeds]
        new = _Worker(THIS_TREE, self.folder / "this", args)
        try:
            old = _Worker(self.folder / "tree", self.folder / "old", args)
            try:
                names = ["closed_loop", *(["suite"] if suite else [])]
                best = _in_turns((new, old), names, repeats)
            finally:
                old.close()
        finally:
            new.close()
        rates = {name: Rates(*best[name]) for name in best}
        return AgainstResult(
            self.revision,
            self.commit[:12],
            num_envs,
            steps,
            repeats,
            rates["closed_loop"],
            rates.get("suite"),
        )


def _in_turns(workers: Sequence[_Worker], names: Sequence[str], repeats: int) -> dict[str, Any]:
    """Best rate of each worker for each measurement; the order of the workers flips each repeat."""
    best = {name: [0.0] * len(workers) for name in names}
    for r in range(repeats):
        order = list(range(len(workers)))[:: 1 if r % 2 == 0 else -1]
        for name in names:
            for i in order:
                best[name][i] = max(best[name][i], workers[i].rate(name))
    return best


class _Worker:
    """A :mod:`dzarm.eval.speed_worker` process importing ``tree``'s code."""

    def __init__(self, tree: Path, links: Path, args: Sequence[str]) -> None:
        self.tree = tree
        path = [str(_link_tree(tree, links)), os.environ.get("PYTHONPATH", "")]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in path if p)}
        source = (Path(__file__).parent / "speed_worker.py").read_text(encoding="utf-8")
        self.process = subprocess.Popen(
            [sys.executable, "-c", source, str(links / "dzarm" / "envs"), *args],
            cwd=links,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self._expect("ready")

    def _line(self) -> str:
        out: IO[str] | None = self.process.stdout
        line = "" if out is None else out.readline()
        if not line:
            code = self.process.wait()
            raise RuntimeError(f"the timing process of {self.tree} ended (exit code {code})")
        return line.strip()

    def _expect(self, word: str) -> None:
        line = self._line()
        if line != word:
            raise RuntimeError(f"the timing process of {self.tree} said {line!r}")

    def rate(self, name: str) -> float:
        """One timed run of measurement ``name`` [arm-steps/s]."""
        assert self.process.stdin is not None
        self.process.stdin.write(name + "\n")
        self.process.stdin.flush()
        return float(json.loads(self._line())["rate"])

    def close(self) -> None:
        """End the process: its stdin closes, it returns."""
        if self.process.stdin is not None:
            self.process.stdin.close()
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
