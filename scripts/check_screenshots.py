"""Check that the site's screenshots (``make screenshot``) show a rendered page, not a blank one.

    python scripts/check_screenshots.py build/screenshots/*.png

A page rendered by Material has its indigo header bar (64, 81, 181) across the top and some
hundreds of colours below it (text, code, figures); a blank or error page has neither.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib.image
import numpy as np

HEADER_RGB = (64, 81, 181)  # Material's "indigo" primary, mkdocs.yml
MIN_COLOURS = 200  # measured: 995 on the home page, 1355 on a tutorial


def problems(path: str) -> list[str]:
    """What is wrong with the screenshot at ``path`` (nothing: an empty list)."""
    if not Path(path).is_file():
        return ["missing: Chromium wrote no screenshot"]
    rgb = (matplotlib.image.imread(path)[..., :3] * 255).round().astype(np.int64)
    found = []
    header = rgb[5:40].reshape(-1, 3)
    if np.mean(np.all(header == HEADER_RGB, axis=1)) < 0.5:
        found.append("no Material header bar across the top")
    colours = len(np.unique(rgb.reshape(-1, 3), axis=0))
    if colours < MIN_COLOURS:
        found.append(f"only {colours} colours: a blank page?")
    return found


def main(paths: list[str]) -> int:
    if not paths:
        print("usage: check_screenshots.py PNG...", file=sys.stderr)
        return 2
    failed = 0
    for path in paths:
        found = problems(path)
        print(f"{path}: " + ("; ".join(found) if found else "a rendered page"))
        failed += bool(found)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
