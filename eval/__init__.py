"""The evaluation harness shared by every controller: episodes, metrics, tables, figures.

``dzarm.eval.compare(controllers, scenarios, seeds, out=...)`` is ``dzarm eval`` for Python
users (:func:`dzarm.eval.comparison.compare`): it runs the comparison and writes the results,
returning the tables and the paths. Its module imports nothing heavy until it is called.
"""

from dzarm.eval.comparison import compare

__all__ = ["compare"]
