"""Screenshot of a recording in the Rerun web viewer (docs/assets/rerun-viewer.png).

Not a project dependency: needs ``pip install playwright`` (its Python package only; the
browser is the system's, e.g. Debian's ``chromium`` at /usr/bin/chromium). First serve the
recording in another shell::

    dzarm view results/episodes.rrd --web

then::

    python scripts/viewer_screenshot.py docs/assets/rerun-viewer.png --wait 90

The viewer streams the recording in after the page opens, so ``--wait`` [s] decides how much
of a large recording is drawn.
"""

from __future__ import annotations

import argparse
import time

URL = "http://127.0.0.1:9090?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy"
"""What ``rerun --serve-web`` serves by default (the viewer, and the gRPC proxy it reads)."""
FLAGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
"""Software rendering, and no background connections (this machine has no outside network)."""


def main() -> None:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="PNG file to write")
    parser.add_argument("--wait", type=float, default=120.0, help="seconds to let data stream in")
    parser.add_argument("--url", default=URL)
    parser.add_argument("--browser", default="/usr/bin/chromium")
    args = parser.parse_args()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=args.browser, headless=True, args=FLAGS)
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        page.goto(args.url)
        time.sleep(args.wait)
        page.screenshot(path=args.out, timeout=240_000)
        browser.close()


if __name__ == "__main__":
    main()
