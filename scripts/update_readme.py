"""Regenerate the generated blocks of README.md (the scenario table) from the code."""

from __future__ import annotations

import re
from pathlib import Path

from envs.scenarios import scenario_table

README = Path(__file__).resolve().parent.parent / "README.md"


def main() -> None:
    text = README.read_text()
    block = f"<!-- scenario-table:start -->\n{scenario_table()}\n<!-- scenario-table:end -->"
    new = re.sub(r"<!-- scenario-table:start -->.*?<!-- scenario-table:end -->", block, text,
                 flags=re.S)  # fmt: skip
    README.write_text(new)
    print("README.md " + ("updated" if new != text else "already up to date"))


if __name__ == "__main__":
    main()
