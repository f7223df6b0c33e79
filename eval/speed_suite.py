"""``dzarm speed``'s timings of the harness and the training loop, and the machine it ran on."""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from dzarm.eval.speed_settings import DEFAULT_TRAIN_ROLLOUTS, SUITE_SEEDS, SUITE_WARM_UP

# --- test suite ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SuiteResult:
    """Wall time of the test suite, one batch per scenario and through ``evaluate()``."""

    scenarios: list[str]
    """Their names."""
    seeds: list[int]
    controllers: list[str]
    episodes: int
    arm_steps: int
    seconds: float
    """``evaluate(..., traces=False)``: every episode's metrics, no per-step arrays."""
    per_scenario_seconds: float | None = None
    """``run_batch`` per scenario, arrays kept (None if not measured)."""
    traced_seconds: float | None = None
    """``evaluate()`` keeping every per-step array (None if not measured)."""

    @property
    def speedup(self) -> float | None:
        """One-batch-per-scenario wall time over ``evaluate()``'s (None if not measured)."""
        if self.per_scenario_seconds is None:
            return None
        return self.per_scenario_seconds / self.seconds


def analytic_controllers() -> list[str]:
    """The registered controllers that are analytic laws (not ``learned``, not ``privileged``).

    The privileged ``oracle`` reads the truth: an anchor of the score, not one of the laws the
    timed suite (and the targets of docs/speed.md) was defined on.
    """
    from dzarm.controllers import CONTROLLERS

    return [name for name, e in CONTROLLERS.items() if not (e.learned or e.privileged)]


def suite_config() -> tuple[list[Any], list[int], list[str]]:
    """The timed suite: (every ``test`` scenario, seeds 0-4, every analytic controller).

    Scenarios are names or :class:`dzarm.envs.Scenario` objects.
    """
    from dzarm.envs import TEST_SET

    return list(TEST_SET), list(SUITE_SEEDS), analytic_controllers()


def time_test_suite(
    per_scenario: bool = True, traced: bool = True, repeats: int = 1
) -> SuiteResult:
    """Time ``evaluate(controllers, scenarios, seeds, traces=False)`` on :func:`suite_config`.

    Its time is the best of ``repeats`` runs (each gives the same metrics), as for the rates.

    After a :data:`SUITE_WARM_UP`-step run of every controller (traced too if either later
    path is timed), so that loading numba's cache of each kernel is not timed. Then, with
    ``traced``, the same keeping every per-step array, and with ``per_scenario`` one
    ``run_batch`` per scenario (arrays kept). No sinks.
    """
    from dzarm.envs.arm_env import resolve_scenario
    from dzarm.eval.harness import evaluate, run_batch, total_steps

    scenarios, seeds, controllers = suite_config()
    warm_up = SUITE_WARM_UP * resolve_scenario(scenarios[0]).time.control_period
    for keep in (False, True) if traced or per_scenario else (False,):  # load numba's cache
        run_batch(controllers, scenarios[0], seeds[:1], seconds=warm_up, traces=keep)
    seconds = math.inf
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        evaluation = evaluate(controllers, scenarios, seeds, traces=False)
        seconds = min(seconds, time.perf_counter() - start)
    with_arrays = old = None
    if traced:
        start = time.perf_counter()
        evaluate(controllers, scenarios, seeds)
        with_arrays = time.perf_counter() - start
    if per_scenario:
        start = time.perf_counter()
        for scenario in scenarios:
            run_batch(controllers, scenario, seeds)
        old = time.perf_counter() - start
    arm_steps = total_steps(scenarios) * len(seeds) * len(controllers)
    names = [getattr(s, "name", s) for s in scenarios]
    return SuiteResult(
        names, seeds, controllers, len(evaluation.episodes), arm_steps, seconds, old, with_arrays
    )


# --- residual training loop ---------------------------------------------------------------


@dataclass(frozen=True)
class TrainingResult:
    """Timed PPO rollouts of the residual training loop, split by where the time goes [s]."""

    num_envs: int
    rollout_steps: int
    hold: int
    rollouts: int
    agent_steps: int
    seconds: float
    simulation: float
    inference: float
    updates: float

    @property
    def other(self) -> float:
        """Everything else: SB3's buffers, tensor conversions, callbacks."""
        return max(self.seconds - self.simulation - self.inference - self.updates, 0.0)

    @property
    def agent_steps_per_second(self) -> float:
        """Agent steps per second of the whole loop."""
        return self.agent_steps / self.seconds

    @property
    def arm_steps(self) -> int:
        """Control steps simulated (one agent step holds its action ``hold`` steps)."""
        return self.agent_steps * self.hold

    def parts(self) -> list[tuple[str, float]]:
        """(name, seconds) of each part, in loop order."""
        return [
            ("simulation (vector env step, base controller included)", self.simulation),
            ("policy inference (forward)", self.inference),
            ("gradient updates (train())", self.updates),
            ("other (buffers, tensors, callbacks)", self.other),
        ]

    @property
    def bottleneck(self) -> str:
        """The part that takes the most time."""
        return max(self.parts(), key=lambda part: part[1])[0]


@contextmanager
def _timed(obj: Any, name: str, totals: dict[str, float], key: str) -> Iterator[None]:
    """Add the time spent in ``obj.name(...)`` to ``totals[key]`` while the block runs."""
    original = getattr(obj, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            totals[key] += time.perf_counter() - start

    setattr(obj, name, wrapper)
    try:
        yield
    finally:
        try:
            delattr(obj, name)  # the instance attribute we set; the class's method is back
        except AttributeError:
            setattr(obj, name, original)


def time_training(model: Any, hold: int, rollouts: int = DEFAULT_TRAIN_ROLLOUTS) -> TrainingResult:
    """Time ``rollouts`` PPO iterations (collect + ``train()``) of an SB3 on-policy ``model``.

    One untimed iteration first warms everything up. The vector env's ``step``, the policy's
    ``forward`` and the model's ``train`` are wrapped with timers for the timed iterations.
    ``hold`` is the control steps per agent step (for the arm-steps figure).
    """
    if rollouts < 1:
        raise ValueError(f"rollouts must be >= 1, got {rollouts!r}")
    per_rollout = int(model.n_envs) * int(model.n_steps)
    model.learn(per_rollout)  # warm-up
    totals = {"simulation": 0.0, "inference": 0.0, "updates": 0.0}
    before = int(model.num_timesteps)
    with (
        _timed(model.env, "step", totals, "simulation"),
        _timed(model.policy, "forward", totals, "inference"),
        _timed(model, "train", totals, "updates"),
    ):
        start = time.perf_counter()
        model.learn(per_rollout * rollouts, reset_num_timesteps=False)
        seconds = time.perf_counter() - start
    return TrainingResult(
        num_envs=int(model.n_envs),
        rollout_steps=int(model.n_steps),
        hold=int(hold),
        rollouts=rollouts,
        agent_steps=int(model.num_timesteps) - before,
        seconds=seconds,
        **totals,
    )


TrainingSetup = Callable[[], tuple[Any, int]]
"""Builds the training model and returns it with its hold (the CLI's :mod:`dzarm.train` hook)."""


# --- the whole run ------------------------------------------------------------------------


def cpu_model() -> str:
    """The CPU model from /proc/cpuinfo, else :func:`platform.processor`, else 'unknown'."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Hardware", "Processor") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(package: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return "not installed"


def load_average() -> str:
    """The 1, 5 and 15 min load averages, or 'unknown'."""
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover  (no load average on this platform)
        return "unknown"


def machine_info() -> dict[str, str]:
    """CPU, platform, core count, load and library versions, as display strings."""
    info = {
        "cpu": cpu_model(),
        "platform": platform.platform(),
        "cores": str(os.cpu_count()),
        "load": load_average(),
        "python": platform.python_version(),
    }
    for package in ("numpy", "numba", "gymnasium", "torch", "stable-baselines3"):
        info[package] = _version(package)
    return info
