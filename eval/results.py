"""What a harness run returns: one :class:`EpisodeResult` per episode, in an :class:`Evaluation`.

Sinks (tables, JSON, figures, recordings) read these; they never re-run the simulation.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from dzarm.envs import Scenario, Truth
from dzarm.envs.arrays import FloatArray
from dzarm.eval.metrics import EpisodeMetrics, summarize


@dataclass
class EpisodeResult:
    """Per-step arrays and metrics of one episode.

    Sample k is the state at t_k = k h (h the control period), the estimates that computed
    torque k, and the torque held over [t_k, t_k + h]. An untraced result (``traced`` False:
    ``evaluate(..., traces=False)``) has its metrics only: its per-step arrays have no rows
    and ``estimates`` is empty.

    Attributes:
        controller: Controller name.
        scenario: The scenario (its ``name`` labels tables, figures and recordings).
        seed: Reset seed.
        control_period: Control period [s] (``dt``: its deprecated name).
        t: Sample times, (T,) [s].
        theta: True joint angles, (T, 2) [rad].
        dtheta: True joint rates, (T, 2) [rad/s].
        theta_d: Reference angles, (T, 2) [rad].
        torque: Commanded torque after saturation, (T, 2) [N m].
        applied_torque: Torque after the dead-zone, (T, 2) [N m].
        tip: Tip position, (T, 2) [m].
        reference_tip: Reference tip position, (T, 2) [m].
        reward: Env reward of each step, (T,).
        estimates: Controller estimates by name, each (T, k).
        truth: The episode's true plant.
        metrics: docs/model.md §6 metrics.
        controller_info: The controller's ``describe()`` output, if it has one.
        traced: Whether the per-step arrays were kept.
    """

    controller: str
    scenario: Scenario
    seed: int
    control_period: float
    t: FloatArray
    theta: FloatArray
    dtheta: FloatArray
    theta_d: FloatArray
    torque: FloatArray
    applied_torque: FloatArray
    tip: FloatArray
    reference_tip: FloatArray
    reward: FloatArray
    estimates: dict[str, FloatArray]
    truth: Truth
    metrics: EpisodeMetrics
    controller_info: dict[str, Any] = field(default_factory=dict)
    traced: bool = True

    @property
    def error(self) -> FloatArray:
        """Joint tracking error e = theta - theta_d, (T, 2) [rad]."""
        return self.theta - self.theta_d

    @property
    def dt(self) -> float:
        """Deprecated name of :attr:`control_period` [s]."""
        warnings.warn(
            "EpisodeResult.dt is deprecated: use EpisodeResult.control_period",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.control_period


@dataclass
class Evaluation:
    """All episodes of one harness run, with summaries over seeds.

    Attributes:
        episodes: One result per (controller, scenario, seed), in run order.
        config: The run's settings (controllers, scenarios, seeds, control period).
    """

    episodes: list[EpisodeResult]
    config: dict[str, Any]

    def select(
        self, controller: str | None = None, scenario: str | None = None
    ) -> list[EpisodeResult]:
        """Episodes filtered by controller and/or scenario name."""
        return [
            e
            for e in self.episodes
            if (controller is None or e.controller == controller)
            and (scenario is None or e.scenario.name == scenario)
        ]

    def require_traces(self, what: str) -> None:
        """Raise a clear error if an episode kept no per-step arrays (``traces=False``)."""
        if any(not e.traced for e in self.episodes):
            raise ValueError(
                f"{what} needs the per-step arrays, but this evaluation kept the metrics only "
                "(evaluate(..., traces=False)); evaluate again with traces=True"
            )

    def only(self, controllers: Iterable[str]) -> Evaluation:
        """The episodes of ``controllers`` (names), with ``config["controllers"]`` to match."""
        keep = set(controllers)
        config = {**self.config}
        if "controllers" in config:
            config["controllers"] = [c for c in config["controllers"] if c in keep]
        return Evaluation([e for e in self.episodes if e.controller in keep], config)

    @property
    def controllers(self) -> list[str]:
        """Controller names in run order."""
        return list(dict.fromkeys(e.controller for e in self.episodes))

    @property
    def scenarios(self) -> list[str]:
        """Scenario names in run order."""
        return list(dict.fromkeys(e.scenario.name for e in self.episodes))

    def summary(self) -> list[dict[str, Any]]:
        """Mean and std over seeds per (controller, scenario), with the seeds listed."""
        rows = []
        for scenario in self.scenarios:
            for controller in self.controllers:
                eps = self.select(controller, scenario)
                if eps:
                    rows.append(
                        {
                            "controller": controller,
                            "scenario": scenario,
                            "seeds": [e.seed for e in eps],
                            **summarize([e.metrics for e in eps]),
                        }
                    )
        return rows
