"""Regenerate the generated blocks of the documentation pages and the README.

Each block stands between ``<!-- name:start -->`` and ``<!-- name:end -->`` in a page of
docs/ (or README.md); :data:`BLOCKS` maps each page to its blocks and each block to the
function that writes it. The reference pages come from the code (the env ids, the scenario
registry, the CLI parsers); the results blocks from the files their commands wrote
(``scripts/results.py``: docs/paper, docs/test-set; ``dzarm speed --out docs/speed.md``;
``dzarm benchmark --out docs/benchmark``). The score's definition is written once, in
docs/model.md §6: the note ``dzarm eval`` prints under its tables is left out of the pages.

``python scripts/update_docs.py`` rewrites the pages; ``--check`` only says which are stale
and exits 1 (tests/test_docs.py runs it in a fresh interpreter, so that no scenario
or element that a test registered can leak into a page).

To add a block: put the two markers in the page, write a function returning the block's
Markdown, add it to :data:`BLOCKS`, and run this script.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

# What each info key holds, for the env reference. A key that an env reports and this table
# does not describe stops the script: describe it here.
INFO_MEANINGS = {
    "time": "the episode's time after the step [s]",
    "commanded_torque": "the commanded torque after the saturation, per joint [N m]",
    "applied_torque": "the torque after the dead-zone (and any element), per joint [N m]",
    "tip": "the tip's position (x, y) [m]",
    "reference_tip": "the reference's tip position (x, y) [m]",
    "tracking_error": "the true joint error theta - theta_d, per joint [rad]",
    "torque_rms": "the RMS of the commanded torque over the agent step's control steps [N m]",
    "diverged": "the true state left the bounds (|theta| > 2 pi, |dtheta| > 50 rad/s) or is NaN",
    "lost_tracking": "a true joint error above the task's 0.5 rad ended the episode",
    "truth": "the episode's true plant (`dzarm.envs.params.Truth`): analysis only, never input",
}


def replace_block(text: str, name: str, content: str) -> str:
    """Replace what stands between ``<!-- name:start -->`` and ``<!-- name:end -->``."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    if start not in text or end not in text:
        raise ValueError(f"the page has no block {name!r}: add {start} and {end}")
    pattern = re.escape(start) + ".*?" + re.escape(end)
    return re.sub(pattern, lambda _: f"{start}\n{content.strip()}\n{end}", text, flags=re.S)


def _registered_ids() -> dict[str, Any]:
    """The ``dzarm/`` ids that the packages register, id -> Gymnasium spec."""
    import gymnasium as gym

    import dzarm.envs
    import dzarm.train
    import dzarm.train.track  # noqa: F401  (registers the Track controller)

    return {k: v for k, v in gym.registry.items() if k.startswith("dzarm/")}


def _space(space: Any) -> str:
    """A Box as ``Box(low, high, shape, dtype)`` with its bounds shortened when uniform."""
    import numpy as np

    low, high = np.unique(space.low), np.unique(space.high)
    bounds = (
        f"{low[0]:g}, {high[0]:g}"
        if len(low) == 1 and len(high) == 1
        else f"{list(map(float, space.low))}, {list(map(float, space.high))}"
    )
    return f"`Box({bounds}, {space.shape}, {np.dtype(space.dtype).name})`"


def _kind(value: Any) -> str:
    """The type of an info value: ``float``, ``bool``, ``(2,) float64``, or the class name."""
    import numpy as np

    if isinstance(value, np.ndarray):
        return f"{value.shape} {value.dtype.name}"
    return type(value).__name__


def env_ids() -> str:
    """The table of the main ids: class, scenario, spaces and episode length."""
    import gymnasium as gym

    specs = _registered_ids()
    rows = [
        "| id | class | scenario | observation | action | steps per episode |",
        "|---|---|---|---|---|---|",
    ]
    for env_id in MAIN_IDS:
        env = gym.make(env_id)
        rows.append(
            f"| `{env_id}` | `{type(env.unwrapped).__name__}` "
            f"| `{env.unwrapped.scenario.name}` "
            f"| {_space(env.observation_space)} | {_space(env.action_space)} "
            f"| {env.spec.max_episode_steps} |"
        )
        env.close()
    scenario_ids = sorted(set(specs) - set(MAIN_IDS))
    listed = ", ".join(f"`{i}`" for i in scenario_ids)
    return "\n".join(rows) + f"\n\nOne id per scenario, with the `paper` id's spaces: {listed}."


MAIN_IDS = ("dzarm/DeadZoneArm-v1", "dzarm/DeadZoneArmTrack-v0", "dzarm/ResidualDeadZoneArm-v1")
"""The ids described one by one; the per-scenario ids of the arm are listed after them."""


def action_scales() -> str:
    """What an action of each main id means, from the constants that scale it."""
    from dzarm.envs.episode_batch import DEFAULT_HOLD
    from dzarm.envs.params import DEFAULT_CONTROL_PERIOD
    from dzarm.envs.task import TASK_TORQUE_LIMIT
    from dzarm.train.residual import ResidualConfig

    hold_ms = DEFAULT_HOLD * DEFAULT_CONTROL_PERIOD * 1e3
    period_ms = DEFAULT_CONTROL_PERIOD * 1e3
    track = "/".join(f"{v:g}" for v in TASK_TORQUE_LIMIT)
    alpha = "/".join(f"{v:g}" for v in ResidualConfig(base="hinf-proj").alpha)
    return "\n".join(
        [
            "| id | an action is | held for |",
            "|---|---|---|",
            f"| `{MAIN_IDS[0]}` | the commanded torque per joint [N m], within the scenario's "
            f"torque limit | one control step ({period_ms:g} ms) |",
            f"| `{MAIN_IDS[1]}` | a fraction of the task's torque {track} N m (joint 1/2), "
            f"clipped to [-1, 1] | {DEFAULT_HOLD} control steps ({hold_ms:g} ms) |",
            f"| `{MAIN_IDS[2]}` | a residual torque added to the base controller's, as a fraction "
            f"of `alpha` = {alpha} N m (the default), clipped to [-1, 1] "
            f"| `hold` = {DEFAULT_HOLD} control steps ({hold_ms:g} ms) by default |",
        ]
    )


def info_keys() -> str:
    """Which info keys each main id reports after ``reset`` and ``step``, and what they hold."""
    import gymnasium as gym

    seen: dict[str, dict[str, str]] = {}
    for env_id in MAIN_IDS:
        env = gym.make(env_id)
        env.reset(seed=0)
        info = env.step(env.action_space.sample() * 0)[4]
        env.close()
        for key, value in info.items():
            seen.setdefault(key, {})[env_id] = _kind(value)
    missing = sorted(set(seen) - set(INFO_MEANINGS))
    if missing:
        raise SystemExit(f"describe the info keys {missing} in INFO_MEANINGS ({__file__})")
    short = [i.removeprefix("dzarm/") for i in MAIN_IDS]
    rows = [f"| key | {' | '.join(short)} | what it holds |", "|---" * (len(short) + 2) + "|"]
    for key in sorted(seen, key=list(INFO_MEANINGS).index):
        kinds = " | ".join(f"`{seen[key][i]}`" if i in seen[key] else "—" for i in MAIN_IDS)
        rows.append(f"| `{key}` | {kinds} | {_cell(INFO_MEANINGS[key])} |")
    return "\n".join(rows)


def observation_layout() -> str:
    """The arm env's observation entries, from ``dzarm.envs.observation``."""
    from dzarm.envs import observation

    offsets = {
        "theta": (observation.THETA, "measured joint angle", "rad"),
        "dtheta": (observation.DTHETA, "measured joint rate", "rad/s"),
        "theta_d": (observation.THETA_D, "reference angle", "rad"),
        "dtheta_d": (observation.DTHETA_D, "reference rate", "rad/s"),
        "ddtheta_d": (observation.DDTHETA_D, "reference acceleration", "rad/s^2"),
    }
    noisy = range(observation.MEASURED.start, observation.MEASURED.stop)
    rows = ["| index | name | what it is | unit | sensor noise |", "|---|---|---|---|---|"]
    for index, name in enumerate(observation.NAMES):
        block, joint = name[:-1], name[-1]
        start, meaning, unit = offsets[block]
        assert start + int(joint) - 1 == index, f"{name} is not at offset {index}"
        rows.append(
            f"| {index} | `{name}` | {meaning}, joint {joint} | {unit} "
            f"| {'yes' if index in noisy else 'no'} |"
        )
    return "\n".join(rows) + f"\n\n`OBS_DIM` = {observation.OBS_DIM}."


def scenario_table() -> str:
    """The scenario registry's table (``dzarm.envs.scenarios.scenario_table``)."""
    from dzarm.envs.scenarios import scenario_table as table

    return table()


def parameter_table() -> str:
    """The plant's declared parameters (``dzarm.envs.parts.model_table``)."""
    from dzarm.envs.parts import model_table

    return model_table()


def _flags(action: Any) -> str:
    """An option's flags and metavar, or a positional's name."""
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    if action.nargs == 0:
        return ", ".join(f"`{flag}`" for flag in action.option_strings)
    metavar = action.metavar or action.dest.upper()
    if isinstance(metavar, tuple):
        metavar = " ".join(metavar)
    return ", ".join(f"`{flag} {metavar}`" for flag in action.option_strings)


def _cell(text: str) -> str:
    """Text made safe for one table cell."""
    return " ".join(text.split()).replace("|", "\\|")


def _argument_rows(subparser: Any) -> list[str]:
    """One table row per argument: its flags and its help (which states its default)."""
    import argparse

    formatter = subparser._get_formatter()
    rows = []
    for action in subparser._actions:
        if isinstance(action, argparse._HelpAction) or action.help == argparse.SUPPRESS:
            continue
        text = formatter._expand_help(action) if action.help else ""
        rows.append(f"| {_flags(action)} | {_cell(text)} |")
    return rows


def cli_reference() -> str:
    """One section per ``dzarm`` subcommand: its description and a table of its arguments."""
    import argparse

    from dzarm.train.cli import build_parser

    os.environ["COLUMNS"] = "100"  # argparse wraps at the terminal's width
    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {choice.dest: choice.help for choice in sub._choices_actions}
    tables: dict[tuple[str, ...], str] = {}  # a subcommand with another's arguments points at it
    sections = []
    for name, subparser in sub.choices.items():
        rows = _argument_rows(subparser)
        lines = [f"### `dzarm {name}`", "", _cell(subparser.description or helps[name]), ""]
        if tuple(rows) in tables:
            lines.append(f"The arguments of `dzarm {tables[tuple(rows)]}`.")
        else:
            tables[tuple(rows)] = name
            lines += ["| argument | what it does |", "|---|---|", *rows]
        sections.append("\n".join(lines))
    return "\n\n".join(sections)


# --- results: the tables that scripts/results.py and the other commands wrote -------------------

SCORE_ANCHOR = "model.md#6-metrics-and-the-score-dzarmevalmetrics-dzarmevalscore"
SCORE_LINK = f"Scores: 0 = `case1`, 100 = the privileged `oracle` ([model §6]({SCORE_ANCHOR}))."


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


def paper_claims() -> str:
    return claims((DOCS / "paper/results.md").read_text())


def paper_table() -> str:
    return results_table((DOCS / "paper/results.md").read_text())


def test_set_table() -> str:
    return results_table((DOCS / "test-set/results.md").read_text())


def speed_table() -> str:
    return speed_targets((DOCS / "speed.md").read_text())


def benchmark_report() -> str:
    return benchmark_tables((DOCS / "benchmark/benchmark.md").read_text())


BLOCKS: dict[str, dict[str, Callable[[], str]]] = {
    "reference/envs.md": {
        "env-ids": env_ids,
        "action-scales": action_scales,
        "observation-layout": observation_layout,
        "info-keys": info_keys,
    },
    "reference/scenarios.md": {
        "scenario-table": scenario_table,
        "parameter-table": parameter_table,
    },
    "reference/cli.md": {"cli-reference": cli_reference},
    "../README.md": {"claims": paper_claims},
    "index.md": {"claims": paper_claims},
    "results.md": {"paper-table": paper_table, "test-table": test_set_table},
    "performance.md": {"speed-targets": speed_table},
    "protocol.md": {"benchmark-tables": benchmark_report},
}
"""Page (relative to docs/) -> block name -> the function that writes the block."""


def render(page: str, text: str) -> str:
    """``text`` (the page ``page``) with each of its generated blocks regenerated."""
    for name, make in BLOCKS[page].items():
        text = replace_block(text, name, make())
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale pages")
    args = parser.parse_args(argv)
    stale = []
    for page in BLOCKS:
        path = DOCS / page
        text = path.read_text()
        new = render(page, text)
        if new != text:
            stale.append(page)
            if not args.check:
                path.write_text(new)
    verb = "stale" if args.check else "updated"
    print(f"docs/: {verb}: {', '.join(stale)}" if stale else "docs/: up to date")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    sys.exit(main())
