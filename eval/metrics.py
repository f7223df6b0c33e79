"""The metrics of docs/model.md §6: one definition, used by the table, the JSON and the plots."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel

STEADY_STATE_START = 2.0
"""Errors are measured over t >= 2 s (docs/model.md §6) [s]."""

TIME_TOLERANCE = 1e-6
"""Slack on the window start [s]: sample times accumulate dt, so t_k = 2 s may read 1.9999999."""

LOST_TRACKING_RMS = 10e-3
"""An episode that did not diverge "lost tracking" when its steady-state RMS error on either
joint exceeds this [rad]: 10 mrad, about 7x the uncompensated case 1 on ``paper`` (1.5 mrad)
and 20x the paper's law. Such an episode still counts in the means, and is flagged."""


@dataclass(frozen=True)
class EpisodeMetrics:
    """Metrics of one episode. NaN where undefined (e.g. diverged before steady state).

    Attributes:
        rms_error: Steady-state RMS joint error per joint [rad].
        max_error: Steady-state maximum |e| per joint [rad].
        rms_tip_error: Steady-state RMS Cartesian tip error [m].
        rms_torque: RMS commanded torque per joint over the episode [N m].
        max_torque: Peak |commanded torque| per joint over the episode [N m].
        diverged: Whether the episode ended by divergence.
        diverged_at: Time of divergence [s], or None.
        lost_tracking: Not diverged, but a steady-state RMS error above
            :data:`LOST_TRACKING_RMS` on either joint (or no steady state reached).
    """

    rms_error: tuple[float, float]
    max_error: tuple[float, float]
    rms_tip_error: float
    rms_torque: tuple[float, float]
    max_torque: tuple[float, float]
    diverged: bool
    diverged_at: float | None
    lost_tracking: bool = False

    def to_dict(self) -> dict[str, Any]:
        """Plain data with NaN as None (valid JSON)."""
        return nan_to_none(asdict(self))


def nan_to_none(value: Any) -> Any:
    """Replace non-finite floats (nested in dicts, lists, tuples) by None, for valid JSON."""
    if isinstance(value, dict):
        return {k: nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [nan_to_none(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _pair(x: FloatArray) -> tuple[float, float]:
    return (float(x[0]), float(x[1]))


@kernel()
def _max(m, a):  # pragma: no cover
    """max(m, a) that keeps a NaN once seen (m or a), as numpy's ``max`` does."""
    return m if (m != m or a <= m) else a


@kernel()
def _moments(t, error, tip_error, torque, start):  # pragma: no cover
    """The sums and maxima of :func:`episode_metrics`, in one pass over an episode.

    Returns (steady samples, sum e^2 (2), max |e| (2), sum |tip error|^2, sum tau^2 (2),
    max |tau| (2)): errors over ``t >= start``, torques over every sample.

    A NaN propagates into the sums and maxima, as in numpy's ``mean`` and ``max``.
    """
    out = empty_moments()
    for k in range(t.shape[0]):
        add_sample(
            out,
            t[k] >= start,
            error[k, 0],
            error[k, 1],
            tip_error[k, 0],
            tip_error[k, 1],
            torque[k, 0],
            torque[k, 1],
        )
    return out


@kernel()
def empty_moments():  # pragma: no cover
    """The sums and maxima of :func:`_moments` before any sample."""
    out = np.zeros(10)
    out[3] = out[4] = out[8] = out[9] = -np.inf
    return out


@kernel()
def add_sample(out, steady, e1, e2, tip_x, tip_y, tau1, tau2):  # pragma: no cover
    """Add one sample to the sums and maxima ``out`` of :func:`_moments` (in place).

    The one definition of the arithmetic: the harness's untraced path calls it step by step,
    so its metrics are those of the recorded arrays, bit for bit.
    """
    if steady:
        out[0] += 1.0
        out[5] += tip_x**2 + tip_y**2
        out[1] += e1**2
        out[3] = _max(out[3], abs(e1))
        out[2] += e2**2
        out[4] = _max(out[4], abs(e2))
    out[6] += tau1**2
    out[8] = _max(out[8], abs(tau1))
    out[7] += tau2**2
    out[9] = _max(out[9], abs(tau2))


def episode_metrics(
    t: FloatArray,
    error: FloatArray,
    tip_error: FloatArray,
    torque: FloatArray,
    diverged: bool = False,
    diverged_at: float | None = None,
    steady_state_start: float = STEADY_STATE_START,
) -> EpisodeMetrics:
    """Compute the section 6 metrics from per-step arrays.

    Args:
        t: Sample times, (T,) [s].
        error: Joint errors theta - theta_d, (T, 2) [rad].
        tip_error: Tip position minus reference tip position, (T, 2) [m].
        torque: Commanded torque, (T, 2) [N m].
        diverged: Whether the episode diverged.
        diverged_at: Time of divergence [s].
        steady_state_start: Start of the steady-state window [s].
    """
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (t, error, tip_error, torque)]
    m = _moments(f64[0], f64[1], f64[2], f64[3], steady_state_start - TIME_TOLERANCE)
    return metrics_from_moments(m, len(torque), diverged, diverged_at)


def metrics_from_moments(
    m: FloatArray, samples: int, diverged: bool = False, diverged_at: float | None = None
) -> EpisodeMetrics:
    """The metrics from the 10 sums and maxima of :func:`_moments` over ``samples`` samples.

    The harness's untraced path accumulates the same sums step by step, in the same order.
    """
    nan2 = np.full(2, np.nan)
    n = m[0]
    if n > 0:
        rms_error, max_error = np.sqrt(m[1:3] / n), m[3:5]
        rms_tip = float(np.sqrt(m[5] / n))
    else:
        rms_error, max_error, rms_tip = nan2, nan2, float("nan")
    if samples:
        rms_torque, max_torque = np.sqrt(m[6:8] / samples), m[8:10]
    else:
        rms_torque, max_torque = nan2, nan2
    lost = not diverged and not bool(np.all(rms_error <= LOST_TRACKING_RMS))  # NaN counts as lost
    return EpisodeMetrics(
        lost_tracking=lost,
        rms_error=_pair(rms_error),
        max_error=_pair(max_error),
        rms_tip_error=rms_tip,
        rms_torque=_pair(rms_torque),
        max_torque=_pair(max_torque),
        diverged=bool(diverged),
        diverged_at=diverged_at,
    )


PER_JOINT = ("rms_error", "max_error", "rms_torque", "max_torque")
SCALAR = ("rms_tip_error",)


def summarize(metrics: list[EpisodeMetrics]) -> dict[str, Any]:
    """Mean and std over episodes of each metric, over the episodes that did not diverge.

    Returns keys ``n`` (episodes), ``n_averaged`` (those in the means: every one that did not
    diverge), ``n_diverged``, ``n_lost_tracking`` (averaged, but flagged) and
    ``<metric>_mean`` / ``<metric>_std`` (lists per joint for per-joint metrics); NaN (None in
    JSON) where no episode survived.
    """
    kept = [m for m in metrics if not m.diverged]
    out: dict[str, Any] = {
        "n": len(metrics),
        "n_averaged": len(kept),
        "n_diverged": len(metrics) - len(kept),
        "n_lost_tracking": sum(m.lost_tracking for m in kept),
    }
    for name in (*PER_JOINT, *SCALAR):
        values = np.array([getattr(m, name) for m in kept], dtype=np.float64)
        if len(values) and not np.isnan(values).all():
            mean, std = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
        else:
            shape = (2,) if name in PER_JOINT else ()
            mean, std = np.full(shape, np.nan), np.full(shape, np.nan)
        out[f"{name}_mean"] = mean.tolist()
        out[f"{name}_std"] = std.tolist()
    return out
