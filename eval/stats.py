"""Percentile-bootstrap intervals over training seeds, and the interquartile mean (IQM).

Plain numpy, so the evaluation layer needs no optional dependency. The resampling is that of
``scipy.stats.bootstrap(..., method="percentile", rng=np.random.default_rng(seed))``: one
``rng.integers(0, n, (n_resamples, n))`` draw of seed indices, then ``np.percentile`` of the
statistic at ``(1 - confidence) / 2`` and ``(1 + confidence) / 2``; for the mean the intervals
equal scipy's to rounding (``tests/test_score.py`` checks it). A resample draws whole seeds:
one training seed's scores on every scenario move together (a paired bootstrap), as one
trained policy gives all of them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from dzarm.envs.arrays import FloatArray

CONFIDENCE = 0.95
RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
IQM_TRIM = 0.25
"""The IQM drops ``floor(0.25 m)`` of the m values at each end, as
``scipy.stats.trim_mean(x, 0.25)`` and rliable's IQM do; below 4 values it is the mean."""


def iqm(values: Any, axis: int = -1) -> FloatArray:
    """Interquartile mean along ``axis``: the mean of the middle values (see :data:`IQM_TRIM`)."""
    x = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    m = x.shape[axis]
    cut = math.floor(IQM_TRIM * m)
    return np.asarray(np.take(x, np.arange(cut, m - cut), axis=axis).mean(axis=axis))


def bootstrap_interval(
    samples: FloatArray,
    statistic: Callable[[FloatArray], FloatArray],
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of ``statistic`` over the rows (seeds) of ``samples``.

    Args:
        samples: (n, ...) values, one row per training seed; n >= 2.
        statistic: Maps resampled rows (R, n, ...) to one value per resample, (R,).
        confidence: Coverage of the interval, in (0, 1).
        n_resamples: Bootstrap resamples.
        seed: Seed of the resampling generator (the interval is a function of the data).
    """
    x = np.asarray(samples, dtype=np.float64)
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"a bootstrap interval needs at least 2 seeds, got {n}")
    index = np.random.default_rng(seed).integers(0, n, (n_resamples, n))
    values = np.asarray(statistic(x[index]), dtype=np.float64)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(values, [100.0 * alpha, 100.0 * (1.0 - alpha)])
    return float(low), float(high)


def mean_ci(values: Sequence[float] | FloatArray, **bootstrap: Any) -> dict[str, Any]:
    """Mean of ``values`` (one per training seed) and its bootstrap interval.

    Returns ``{"n", "mean", "low", "high"}``; with one value there is no interval (None), and
    values all equal give the point interval. ``bootstrap`` goes to :func:`bootstrap_interval`.

    Raises:
        ValueError: For no values or a non-finite one.
    """
    v = _finite("values", values)
    mean = float(v.mean())
    if v.size < 2:
        return {"n": 1, "mean": mean, "low": None, "high": None}
    if float(np.ptp(v)) == 0.0:
        return {"n": int(v.size), "mean": mean, "low": mean, "high": mean}
    low, high = bootstrap_interval(v, lambda r: r.mean(axis=1), **bootstrap)
    return {"n": int(v.size), "mean": mean, "low": low, "high": high}


def aggregate_scores(scores: Mapping[str, Sequence[float]], **bootstrap: Any) -> dict[str, Any]:
    """The protocol aggregate of normalised scores over training seeds and scenarios.

    Args:
        scores: Per scenario, the score of each training seed, in the same seed order for
            every scenario (entry i of every list is the same trained policy).
        bootstrap: ``confidence``, ``n_resamples``, ``seed`` for :func:`bootstrap_interval`.

    Returns:
        ``{"n_seeds", "scenarios": {name: mean_ci}, "iqm": {"value", "low", "high"},
        "confidence", "n_resamples", "seed"}``: per scenario the mean over seeds and its
        interval; ``iqm`` the interquartile mean over scenarios of those means, with the
        interval of resampling the seeds (the same resample for every scenario).

    Raises:
        ValueError: For no scenarios, lists of different lengths, or a non-finite score.
    """
    if not scores:
        raise ValueError("aggregate_scores needs at least one scenario")
    names = list(scores)
    columns = [_finite(f"scores[{name!r}]", scores[name]) for name in names]
    n = columns[0].size
    if any(c.size != n for c in columns):
        sizes = {name: int(c.size) for name, c in zip(names, columns, strict=True)}
        raise ValueError(f"every scenario needs one score per training seed, got {sizes}")
    table = np.stack(columns, axis=1)  # (seeds, scenarios)
    settings = {
        "confidence": bootstrap.get("confidence", CONFIDENCE),
        "n_resamples": bootstrap.get("n_resamples", RESAMPLES),
        "seed": bootstrap.get("seed", BOOTSTRAP_SEED),
    }
    value = float(iqm(table.mean(axis=0)))
    if n < 2:
        low = high = None
    elif float(np.ptp(table, axis=0).max()) == 0.0:
        low = high = value
    else:
        low, high = bootstrap_interval(table, lambda r: iqm(r.mean(axis=1), axis=-1), **settings)
    return {
        "n_seeds": int(n),
        "scenarios": {name: mean_ci(table[:, j], **settings) for j, name in enumerate(names)},
        "iqm": {"value": value, "low": low, "high": high},
        **settings,
    }


def _finite(what: str, values: Sequence[float] | FloatArray) -> FloatArray:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError(f"{what} is empty")
    if not np.isfinite(v).all():
        raise ValueError(f"{what} has a non-finite value: {v.tolist()}")
    return v
