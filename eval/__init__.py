"""The evaluation harness shared by every controller: episodes, metrics, tables, figures.

``dzarm.eval.compare(controllers, scenarios, seeds, out=...)`` runs the comparison of
``dzarm eval`` (:func:`dzarm.eval.comparison.compare`); it is imported on first use.
"""

from __future__ import annotations

from typing import Any


def compare(*args: Any, **kwargs: Any) -> Any:
    """:func:`dzarm.eval.comparison.compare`: run controllers on scenarios, write the results."""
    from dzarm.eval.comparison import compare as run

    return run(*args, **kwargs)
