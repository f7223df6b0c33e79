"""Regenerate the site's harness results: all of them into results/site/, a curated few into docs/.

    python scripts/results.py                  # paper, period and test-set (about 6 min here)
    python scripts/results.py --only paper     # one of them
    python scripts/results.py --check          # exit 1 if a committed table would change

Each result is one documented ``dzarm eval`` command. Its full output (results.json,
results.md, every figure) goes to ``results/site/<name>/``, which git ignores; the tables and
the figures the pages show are then copied into ``docs/<name>/``, so ``docs/`` holds only what
the site needs. ``scripts/update_docs.py`` then pastes the tables into the pages.

The RL benchmark (``dzarm benchmark --out docs/benchmark``) and the sweep reports
(``dzarm sweep report``) need trained cells, hours of CPU: their pages give their commands.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SITE_RESULTS = ROOT / "results" / "site"


@dataclass(frozen=True)
class Result:
    """One ``dzarm eval`` command, and what of its output the pages show."""

    name: str
    arguments: tuple[str, ...]
    figures: tuple[str, ...]

    def command(self, out: Path) -> list[str]:
        return ["dzarm", "eval", *self.arguments, "--out", str(out), "--no-rerun", "--dpi", "100"]


PERIOD_CONTROLLERS = "hinf-proj,hinf+adzi,residual,residual-adzi,oracle"
TEST_SET_SEEDS = ("--seeds", "0-4", "--baseline", "hinf-proj")
TEST_SET_CONTROLLERS = "hinf,hinf-proj,case1,hinf+dzi,hinf+adzi,residual,residual-adzi"
RESULTS = (
    Result("paper", (), ("overview.png", "rms_errors.png")),
    Result(
        "period",
        ("--scenarios", "paper", "--controllers", PERIOD_CONTROLLERS, "--seeds", "0"),
        ("fig_period_link2.png",),
    ),
    Result(
        "test-set",
        ("--scenarios", "paper,test", "--controllers", TEST_SET_CONTROLLERS, *TEST_SET_SEEDS),
        ("rms_errors.png",),
    ),
)
TABLES = ("results.md", "results.json")


def regenerate(result: Result, dzarm: str) -> Path:
    """Run ``result``'s command into results/site/<name>/ and return that folder."""
    out = SITE_RESULTS / result.name
    command = result.command(out)
    print("$", " ".join(command), flush=True)
    subprocess.run([dzarm, *command[1:]], check=True)
    return out


def publish(result: Result, out: Path) -> None:
    """Copy the tables and the curated figures of ``out`` into docs/<name>/, and nothing else."""
    target = ROOT / "docs" / result.name
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for name in (*TABLES, *result.figures):
        shutil.copy2(out / name, target / name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    names = [r.name for r in RESULTS]
    parser.add_argument("--only", choices=names, action="append", help="regenerate only these")
    parser.add_argument(
        "--check", action="store_true", help="do not publish: exit 1 if a committed table differs"
    )
    args = parser.parse_args(argv)
    dzarm = shutil.which("dzarm", path=str(Path(sys.executable).parent)) or "dzarm"
    stale = []
    for result in RESULTS:
        if args.only and result.name not in args.only:
            continue
        out = regenerate(result, dzarm)
        committed = ROOT / "docs" / result.name / "results.md"
        if args.check:
            if not committed.is_file() or committed.read_text() != (out / "results.md").read_text():
                stale.append(result.name)
            continue
        publish(result, out)
        print(f"docs/{result.name}/: {', '.join((*TABLES, *result.figures))}")
    if stale:
        print(f"these committed tables differ from a fresh run: {', '.join(stale)}")
        return 1
    if not args.check:
        print("now run: python scripts/update_docs.py")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
