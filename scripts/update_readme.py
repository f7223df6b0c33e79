"""Regenerate the generated blocks of README.md from the code and from docs/.

- the scenario table, from ``dzarm.envs.scenarios.scenario_table()``;
- the paper comparison table, from ``docs/paper/results.md`` (written by
  ``dzarm eval --out docs/paper --no-rerun``);
- the test-set table, from ``docs/test-set/results.md`` (the command is in README.md);
- the benchmark targets, from ``BENCHMARKS.md`` (written by ``dzarm bench --out BENCHMARKS.md``).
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


def bench_targets(markdown: str) -> str:
    """The Targets table of BENCHMARKS.md and the line saying when and how it was measured."""
    table = markdown.split("## Targets", 1)[1].split("\n## ", 1)[0].strip()
    date = re.search(r"^- Date: (.+)$", markdown, flags=re.M)
    roofline = re.search(r"\*\*([\d,]+) arm-steps/s\*\*", markdown)
    when = date.group(1) if date else "(no date)"
    roof = f"; roofline {roofline.group(1)} arm-steps/s on one core" if roofline else ""
    return f"{table}\n\nMeasured {when} by `dzarm bench --out BENCHMARKS.md`{roof}."


def render(text: str) -> str:
    """``text`` (the README) with every generated block regenerated from its source."""
    new = replace_block(text, "scenario-table", scenario_table())
    new = replace_block(new, "paper-table", (ROOT / "docs/paper/results.md").read_text())
    new = replace_block(new, "test-table", (ROOT / "docs/test-set/results.md").read_text())
    return replace_block(new, "bench-targets", bench_targets((ROOT / "BENCHMARKS.md").read_text()))


def main() -> None:
    text = README.read_text()
    new = render(text)
    README.write_text(new)
    print("README.md " + ("updated" if new != text else "already up to date"))


if __name__ == "__main__":
    main()
