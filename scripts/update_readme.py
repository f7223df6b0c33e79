"""Regenerate the generated blocks of README.md from the code and from docs/.

- the scenario table, from ``dzarm.envs.scenarios.scenario_table()``;
- the paper comparison table, from ``docs/paper/results.md`` (written by
  ``dzarm eval --out docs/paper --no-rerun``);
- the test-set table, from ``docs/test-set/results.md`` (the command is in README.md).
"""

from __future__ import annotations

import re
from pathlib import Path

from dzarm.envs.scenarios import scenario_table

README = Path(__file__).resolve().parent.parent / "README.md"


ROOT = README.parent


def replace_block(text: str, name: str, content: str) -> str:
    """Replace what stands between ``<!-- name:start -->`` and ``<!-- name:end -->``."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    pattern = re.escape(start) + ".*?" + re.escape(end)
    return re.sub(pattern, lambda _: f"{start}\n{content.strip()}\n{end}", text, flags=re.S)


def main() -> None:
    text = README.read_text()
    new = replace_block(text, "scenario-table", scenario_table())
    new = replace_block(new, "paper-table", (ROOT / "docs/paper/results.md").read_text())
    new = replace_block(new, "test-table", (ROOT / "docs/test-set/results.md").read_text())
    README.write_text(new)
    print("README.md " + ("updated" if new != text else "already up to date"))


if __name__ == "__main__":
    main()
