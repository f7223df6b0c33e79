"""Regenerate the generated blocks of README.md and of the docs pages from their sources.

- README.md and docs/index.md: the paper's claims beside this project's numbers, from
  ``docs/paper/results.md``;
- docs/results.md: the paper and test-set tables, from ``docs/paper/results.md`` and
  ``docs/test-set/results.md`` (both written by ``python scripts/results.py``);
- docs/performance.md: the simulator's speed targets, from ``docs/speed.md`` (written by
  ``dzarm speed --out docs/speed.md``);
- docs/protocol.md: the RL benchmark's tables and learning curves, from
  ``docs/benchmark/benchmark.md`` (written by ``dzarm benchmark --out docs/benchmark``).

The score's definition is written once, in docs/model.md §6: the note that ``dzarm eval``
prints under its tables is left out of the pages, which link there.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
SCORE_ANCHOR = "model.md#6-metrics-and-the-score-dzarmevalmetrics-dzarmevalscore"
SCORE_LINK = f"Scores: 0 = `case1`, 100 = the privileged `oracle` ([model §6]({SCORE_ANCHOR}))."


def replace_block(text: str, name: str, content: str) -> str:
    """Replace what stands between ``<!-- name:start -->`` and ``<!-- name:end -->``."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    if start not in text or end not in text:
        raise ValueError(f"the page lacks the {start} ... {end} markers")
    pattern = re.escape(start) + ".*?" + re.escape(end)
    return re.sub(pattern, lambda _: f"{start}\n{content.strip()}\n{end}", text, flags=re.S)


def results_table(markdown: str) -> str:
    """A ``dzarm eval`` results.md without the score's note (one home: model §6)."""
    kept = [line for line in markdown.strip().splitlines() if not line.startswith("score = 100")]
    return re.sub(r"\n{3,}", "\n\n", "\n".join(kept)).strip() + f"\n\n{SCORE_LINK}"


def _rows(markdown: str) -> dict[str, dict[str, str]]:
    """The rows of a results.md table, by controller, keyed by column header."""
    lines = [line for line in markdown.splitlines() if line.startswith("|")]
    headers = [cell.strip() for cell in lines[0].strip("|").split("|")]
    rows = {}
    for line in lines[2:]:
        cells = dict(zip(headers, (c.strip() for c in line.strip("|").split("|")), strict=True))
        rows[cells["controller"]] = cells
    return rows


def claims(markdown: str) -> str:
    """The paper's claims beside this project's numbers on ``paper`` (docs/paper/results.md)."""
    rows = _rows(markdown)
    case2, case1 = rows["hinf"], rows["case1"]

    def num(row: dict[str, str], column: str) -> float:
        return float(row[column].split()[0])

    e1, e2 = "RMS e1 [mrad]", "RMS e2 [mrad]"
    ratio1, ratio2 = num(case1, e1) / num(case2, e1), num(case1, e2) / num(case2, e2)
    tip = "RMS tip [mm]"
    t1, t2 = "RMS τ1 [N m]", "RMS τ2 [N m]"
    table = [
        "| the paper | here, scenario `paper` at 2 kHz (`hinf` is case 2) | reproduced |",
        "|---|---|---|",
        f"| case 2 tracks better than case 1 (Figs. 4, 5) | steady-state RMS error "
        f"{case2[e1]} against "
        f"{case1[e1]} mrad on link 1 ({ratio1:.1f}× lower), {case2[e2]} against {case1[e2]} "
        f"on link 2 ({ratio2:.1f}×) | yes |",
        f"| case 2's tip converges to the reference, case 1's does not (Fig. 6) | RMS tip error "
        f"{case2[tip]} against {case1[tip]} mm: neither error goes to zero, and case 1's "
        "stays a bounded milliradian set by the dead-zone | in part |",
        f"| case 2's torques compensate the dead-zone (Figs. 7, 8) | the same effort as case 1: "
        f"RMS torque {case2[t1]} / "
        f"{case2[t2]} against {case1[t1]} / {case1[t2]} N·m | yes |",
        "| the law as written (eqs. 26-31) tracks | at 2 kHz; it diverges at 1 kHz, "
        "from rest without a "
        "torque limit, within a 60 s run and under sensor noise. `hinf-proj` (projected "
        "estimates) survives the last two | in part |",
    ]
    return "\n".join(table)


def speed_targets(markdown: str) -> str:
    """The Targets table of docs/speed.md and the line saying when and how it was measured."""
    table = markdown.split("## Targets", 1)[1].split("\n## ", 1)[0].strip()
    date = re.search(r"^- Date: (.+)$", markdown, flags=re.M)
    roofline = re.search(r"\*\*([\d,]+) arm-steps/s\*\*", markdown)
    when = date.group(1) if date else "(no date)"
    roof = f"; roofline {roofline.group(1)} arm-steps/s on one core" if roofline else ""
    return f"{table}\n\nMeasured {when} by `dzarm speed --out docs/speed.md`{roof}."


def benchmark_tables(markdown: str) -> str:
    """The sections of ``dzarm benchmark``'s report, one heading level down, links into docs/."""
    body = markdown.split("\n## ", 1)[1]
    body = re.sub(r"^## ", "### ", "## " + body, flags=re.M)
    body = body.replace("](learning_curves.png)", "](benchmark/learning_curves.png)")
    return f"{body.strip()}\n\nRegenerated by `dzarm benchmark --out docs/benchmark`."


def blocks() -> dict[Path, dict[str, str]]:
    """Every generated block, by the file it stands in."""
    paper = (DOCS / "paper/results.md").read_text()
    return {
        README: {"claims": claims(paper)},
        DOCS / "index.md": {"claims": claims(paper)},
        DOCS / "results.md": {
            "paper-table": results_table(paper),
            "test-table": results_table((DOCS / "test-set/results.md").read_text()),
        },
        DOCS / "performance.md": {"speed-targets": speed_targets((DOCS / "speed.md").read_text())},
        DOCS / "protocol.md": {
            "benchmark-tables": benchmark_tables((DOCS / "benchmark/benchmark.md").read_text())
        },
    }


def render(path: Path, text: str) -> str:
    """``text`` (the file at ``path``) with every generated block regenerated from its source."""
    for name, content in blocks()[path].items():
        text = replace_block(text, name, content)
    return text


def main() -> None:
    for path in blocks():
        text = path.read_text()
        new = render(path, text)
        path.write_text(new)
        print(f"{path.relative_to(ROOT)} " + ("updated" if new != text else "already up to date"))


if __name__ == "__main__":
    main()
