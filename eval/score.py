"""The normalised score: 0 = ``case1`` (uncompensated), 100 = ``oracle`` (privileged), per scenario.

Definition (docs/model.md §6). For one episode, ``e`` is the steady-state RMS joint error
(:attr:`EpisodeMetrics.rms_error`) averaged over both joints; an episode that diverged, or has
no steady state, counts as :data:`DIVERGED_ERROR`, and no episode counts above it. A
controller's error on a scenario is the mean of ``e`` over the evaluation seeds, and

    score = 100 (ln e_case1 - ln e) / (ln e_case1 - ln e_oracle)

with the anchors' errors on the same scenario and seeds. It is linear in ln e, so equal
factors of error are equal steps: 0 is no better than ignoring the dead-zone, 100 is the
paper's law with the true dead-zone exactly inverted, negative is worse than ``case1``, above
100 is better than that oracle (possible where the error is not the dead-zone's, e.g. under a
disturbance the oracle knows nothing of). The oracle reads the truth (it is ``privileged``):
an upper anchor, never a baseline. If the anchors do not order on a scenario (``e_oracle >=
e_case1``, e.g. at a control period where the oracle diverges) the score is NaN there.

The score is reported next to the raw errors (``dzarm eval``'s table and ``results.json``),
never instead of them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dzarm.eval.harness import EpisodeResult, Evaluation
from dzarm.eval.metrics import EpisodeMetrics

ZERO = "case1"
"""The anchor that scores 0: the uncompensated law (eq. 50)."""
HUNDRED = "oracle"
"""The anchor that scores 100: PRIVILEGED, ``hinf-proj`` + the exact inverse of the true
dead-zone (:mod:`dzarm.controllers.oracle`)."""
ANCHORS = (ZERO, HUNDRED)

DIVERGED_ERROR = 0.5
"""What a diverged episode counts as, and the most any episode counts as [rad]. Half a radian
of RMS error is no tracking at all: 50x the lost-tracking level (10 mrad), about 600x case 1
on ``paper``. A fixed value keeps one blow-up from weighing by when or how it blew up, and a
finite one keeps the log defined; one diverged seed of five still costs dozens of points."""


def episode_error(metrics: EpisodeMetrics) -> tuple[float, bool]:
    """``(e, capped)`` of one episode: its steady-state RMS error, mean over joints [rad].

    At most :data:`DIVERGED_ERROR`; ``capped`` when the episode diverged, had no steady state
    or reached the cap.
    """
    e = float(np.mean(metrics.rms_error))
    if metrics.diverged or not math.isfinite(e) or e >= DIVERGED_ERROR:
        return DIVERGED_ERROR, True
    return e, False


def scenario_error(episodes: Iterable[EpisodeResult | EpisodeMetrics]) -> tuple[float, int]:
    """``(error, n_capped)``: the mean of :func:`episode_error` over ``episodes`` (seeds)."""
    values = [episode_error(e.metrics if isinstance(e, EpisodeResult) else e) for e in episodes]
    if not values:
        raise ValueError("no episodes to average")
    return float(np.mean([v for v, _ in values])), sum(c for _, c in values)


def normalised_score(error: float, zero: float, hundred: float) -> float:
    """``100 (ln zero - ln error) / (ln zero - ln hundred)``; NaN unless ``hundred < zero``.

    Raises:
        ValueError: For an error that is not finite and > 0.
    """
    for name, value in (("error", error), ("zero", zero), ("hundred", hundred)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"the score needs errors > 0, got {name}={value!r}")
    if not hundred < zero:
        return math.nan
    top = math.log(zero)
    return 100.0 * ((top - math.log(error)) / (top - math.log(hundred)))  # x / x == 1 exactly


@dataclass(frozen=True)
class ScoreRow:
    """One controller's score on one scenario.

    Attributes:
        controller: Controller name.
        scenario: Scenario name.
        seeds: The evaluation seeds (the anchors ran the same ones).
        error: Mean over the seeds of :func:`episode_error` [rad].
        score: The normalised score (NaN if the anchors do not order on this scenario).
        n_capped: Episodes counted at :data:`DIVERGED_ERROR`.
        zero_error: ``case1``'s error on the scenario [rad].
        hundred_error: ``oracle``'s error on the scenario [rad].
        privileged: Whether the controller reads the truth (the oracle).
        unscored: Why there is no score (the anchors did not run here), or "" if there is.
    """

    controller: str
    scenario: str
    seeds: tuple[int, ...]
    error: float
    score: float
    n_capped: int
    zero_error: float
    hundred_error: float
    privileged: bool = False
    unscored: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain data; a NaN score is None (valid JSON)."""
        return {
            "controller": self.controller,
            "scenario": self.scenario,
            "seeds": list(self.seeds),
            "error": self.error,
            "score": self.score if math.isfinite(self.score) else None,
            "n_capped": self.n_capped,
            "privileged": self.privileged,
        }


def is_privileged(episodes: Sequence[EpisodeResult]) -> bool:
    """Whether the controller of ``episodes`` declared itself privileged (its ``describe()``)."""
    return any(bool(e.controller_info.get("privileged", False)) for e in episodes)


def missing_anchors(controllers: Iterable[str]) -> list[str]:
    """The anchors that are not among ``controllers`` (names), to run next to them."""
    names = set(controllers)
    return [a for a in ANCHORS if a not in names]


def _anchor_errors(
    evaluation: Evaluation, scenario: str
) -> tuple[tuple[int, ...], float, float] | str:
    """``(seeds, e_zero, e_hundred)`` of the anchors on ``scenario``, or why there are none."""
    found = {}
    for anchor in ANCHORS:
        eps = evaluation.select(anchor, scenario)
        if not eps:
            return (
                f"the score needs the anchors {ZERO} and {HUNDRED} on every scenario; "
                f"{anchor!r} did not run on {scenario!r} (dzarm eval adds them)"
            )
        found[anchor] = (tuple(sorted(e.seed for e in eps)), scenario_error(eps)[0])
    (zero_seeds, zero), (hundred_seeds, hundred) = found[ZERO], found[HUNDRED]
    if zero_seeds != hundred_seeds:
        return (
            f"the anchors ran different seeds on {scenario!r} ({ZERO}: {list(zero_seeds)}, "
            f"{HUNDRED}: {list(hundred_seeds)}): a score compares the same episodes"
        )
    return zero_seeds, zero, hundred


def score_rows(evaluation: Evaluation, *, require_anchors: bool = True) -> list[ScoreRow]:
    """The score of every controller on every scenario of ``evaluation``, scenario-major.

    With ``require_anchors`` False, a scenario where the anchors did not both run (or ran
    other seeds than the controller) gets rows of NaN score and anchor errors, the reason in
    :attr:`ScoreRow.unscored`, instead of an error.

    Raises:
        ValueError: With ``require_anchors``, if an anchor is missing on a scenario, or ran
            other seeds there.
    """
    rows = []
    for scenario in evaluation.scenarios:
        anchors = _anchor_errors(evaluation, scenario)
        if isinstance(anchors, str) and require_anchors:
            raise ValueError(anchors)
        for controller in evaluation.controllers:
            eps = evaluation.select(controller, scenario)
            if not eps:
                continue
            seeds = tuple(sorted(e.seed for e in eps))
            unscored = anchors if isinstance(anchors, str) else ""
            if not isinstance(anchors, str) and anchors[0] != seeds:
                unscored = (
                    f"{controller!r} ran seeds {list(seeds)} on {scenario!r} but the anchors "
                    f"ran {list(anchors[0])}: a score compares the same episodes"
                )
                if require_anchors:
                    raise ValueError(unscored)
            error, capped = scenario_error(eps)
            zero = hundred = score = math.nan
            if not isinstance(anchors, str) and not unscored:
                _, zero, hundred = anchors
                score = normalised_score(error, zero, hundred)  # exactly 0 / 100 on the anchors
            rows.append(
                ScoreRow(
                    controller,
                    scenario,
                    tuple(e.seed for e in eps),
                    error,
                    score,
                    capped,
                    zero,
                    hundred,
                    is_privileged(eps),
                    unscored,
                )
            )
    return rows


def table_scores(evaluation: Evaluation) -> list[ScoreRow] | None:
    """The scores a results table shows: None unless both anchors ran on some scenario.

    Scenarios without both anchors (on the same seeds) get a NaN score (:func:`score_rows`
    with ``require_anchors=False``).
    """
    if not any(isinstance(_anchor_errors(evaluation, s), tuple) for s in evaluation.scenarios):
        return None
    return score_rows(evaluation, require_anchors=False)


def definition() -> dict[str, Any]:
    """The score's definition as plain data, for ``results.json``."""
    return {
        "formula": "100 * (ln e_case1 - ln e) / (ln e_case1 - ln e_oracle), per scenario",
        "error": "mean over seeds of the steady-state RMS joint error averaged over both joints",
        "zero": ZERO,
        "hundred": HUNDRED,
        "privileged": [HUNDRED],
        "diverged_error": DIVERGED_ERROR,
        "note": f"{HUNDRED} is PRIVILEGED (reads the true dead-zone): an upper anchor, never "
        "a baseline; a diverged episode counts as diverged_error [rad], and no episode above it",
    }
