"""Progress for long work: a tqdm bar on a terminal, periodic plain lines in a log.

tqdm redraws its bar with carriage returns, which a file or CI log keeps as one long line.
:func:`progress` returns a tqdm bar when ``stream`` is a terminal, and otherwise a
:class:`LineProgress` that prints one line per tenth of the work (``desc: 30% (6.0k/20.0k
steps)``). Both have ``update(n)``, ``set_postfix(**values)`` and are context managers.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO

LINES = 10
"""A plain-line progress prints this many lines over the whole work (plus the last one)."""


def _count(n: float) -> str:
    return f"{n / 1e3:.1f}k" if n >= 1e3 else f"{n:g}"


class LineProgress:
    """Progress as plain lines, for output that is not a terminal.

    Args:
        total: Amount of work, > 0.
        desc: What is being done.
        unit: Unit of the work.
        stream: Where the lines go.
        initial: Work already done.
    """

    def __init__(self, total: float, desc: str, unit: str, stream: TextIO, initial: float = 0):
        self.total, self.desc, self.unit, self.stream = max(float(total), 1e-12), desc, unit, stream
        self.n = float(initial)
        self._next = self._step = self.total / LINES
        while self._next <= self.n:
            self._next += self._step
        self._postfix = ""

    def update(self, n: float = 1) -> None:
        """Add ``n`` units of work done; print a line at each tenth and at the end."""
        self.n += n
        if self.n >= self._next or self.n >= self.total:
            while self._next <= self.n:
                self._next += self._step
            self._print()

    def set_postfix(self, **values: Any) -> None:
        """Show ``key=value`` pairs at the end of the next lines."""
        self._postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def _print(self) -> None:
        share = min(self.n / self.total, 1.0)
        extra = f", {self._postfix}" if self._postfix else ""
        print(
            f"{self.desc}: {share:4.0%} ({_count(self.n)}/{_count(self.total)} {self.unit}{extra})",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        """Nothing to clean up (the lines are already out)."""

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress(
    total: float, desc: str, unit: str = "step", stream: TextIO | None = None, initial: float = 0
) -> Any:
    """A progress bar for ``total`` units: tqdm on a terminal, :class:`LineProgress` elsewhere."""
    out = sys.stderr if stream is None else stream
    if out.isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, unit_scale=True, file=out, initial=initial)
    return LineProgress(total, desc, unit, out, initial)
