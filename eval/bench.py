"""``dzarm bench``: env throughput and test-suite wall time, printed and written to markdown.

Three measurements, in one run:

- **Single env**: steps/s of ``dzarm/DeadZoneArm-v0`` and of Gymnasium's ``Acrobot-v1``, both
  through ``gym.make`` with its default wrappers, stepping pre-drawn random actions (uniform in
  [-1, 1] N m for the arm: small torques keep it on a sane trajectory); best of a few repeats
  after a warm-up. ``scripts/bench_single_env.py`` calls :func:`single_env_comparison`.
- **Vector env**: arm-steps/s of the native vector env (``gym.make_vec(...,
  vectorization_mode="vector_entry_point")``) for each batch size N, with pre-drawn random
  actions (uniform in [-1, 1] N m) and in closed loop with ``hinf`` (obs -> ``act(obs)`` ->
  step; the controller is reset for N arms once per repeat, before the clock starts).
- **Test suite**: wall time of :func:`dzarm.eval.harness.evaluate` on every ``test`` scenario
  x 5 seeds x every analytic controller of :data:`dzarm.controllers.CONTROLLERS` (those not marked
  ``learned``), no plots, no files.

Timing uses :func:`time.perf_counter`; the numba kernels are warmed up before anything is timed.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from dzarm.eval.files import write_text

# gymnasium and numpy are imported where used, so that `dzarm --help` and the CLI's parser
# (which reads the defaults below) stay fast.

ARM_ID = "dzarm/DeadZoneArm-v0"
ACROBOT_ID = "Acrobot-v1"
DEFAULT_STEPS = 20_000
DEFAULT_SIZES = (1, 16, 256, 4096)
DEFAULT_ARM_STEPS = 4_000_000
DEFAULT_REPEATS = 3
DEFAULT_OUT = Path("BENCHMARKS.md")
MIN_VECTOR_STEPS = 200
"""Fewest vector-env steps per measurement, whatever N."""
MAX_VECTOR_STEPS = 20_000
"""Most vector-env steps per measurement (one ``paper`` episode): keeps small N from taking
minutes (4M arm-steps at N = 1 would be 4M Python-level steps)."""
ACTION_LIMIT = 1.0
"""Random actions are uniform in [-ACTION_LIMIT, ACTION_LIMIT] N m per joint."""
WARMUP_STEPS = 1000
SUITE_SEEDS = tuple(range(5))

TARGET_RATIO = 2.0
"""Single-env steps/s of dzarm/DeadZoneArm-v0 over Acrobot-v1, at least."""
TARGET_CLOSED_LOOP = 2_000_000.0
"""Closed-loop (env + hinf) arm-steps/s at N = TARGET_N, at least."""
TARGET_N = 4096
TARGET_SUITE_SECONDS = 30.0
"""Wall time of the whole test-suite evaluation, at most."""


# --- single env ---------------------------------------------------------------------------


def single_env_steps_per_second(env_id: str, steps: int, repeats: int = DEFAULT_REPEATS) -> float:
    """Best steps/s over ``repeats`` runs of ``steps`` pre-drawn random actions, after a warm-up.

    The env comes from ``gym.make(env_id)`` with its default wrappers and is reset (unseeded)
    whenever it terminates or truncates. Box actions are uniform in [-1, 1] (small torques keep
    the arm sane); other spaces use their seeded ``sample()``.
    """
    import gymnasium as gym
    import numpy as np

    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions: list[Any]
    if isinstance(env.action_space, gym.spaces.Box):
        rng = np.random.default_rng(0)
        shape = (steps, *env.action_space.shape)
        actions = list(rng.uniform(-ACTION_LIMIT, ACTION_LIMIT, shape))
    else:
        actions = [env.action_space.sample() for _ in range(steps)]
    for a in actions[:WARMUP_STEPS]:  # warm-up (JIT, caches)
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        best = max(best, steps / (time.perf_counter() - start))
    env.close()
    return best


@dataclass(frozen=True)
class SingleEnvResult:
    """Single-env steps/s of the arm and of Acrobot-v1, same method."""

    steps: int
    repeats: int
    arm: float
    acrobot: float

    @property
    def ratio(self) -> float:
        """Arm steps/s over Acrobot-v1 steps/s."""
        return self.arm / self.acrobot

    @property
    def met(self) -> bool:
        """Whether the ratio reaches :data:`TARGET_RATIO`."""
        return self.ratio >= TARGET_RATIO


def single_env_comparison(
    steps: int = DEFAULT_STEPS, repeats: int = DEFAULT_REPEATS
) -> SingleEnvResult:
    """Measure the arm and ``Acrobot-v1`` with :func:`single_env_steps_per_second`."""
    import dzarm.envs  # noqa: F401  (registers dzarm/DeadZoneArm-v0)

    arm = single_env_steps_per_second(ARM_ID, steps, repeats)
    acrobot = single_env_steps_per_second(ACROBOT_ID, steps, repeats)
    return SingleEnvResult(steps=steps, repeats=repeats, arm=arm, acrobot=acrobot)


def format_single_env(result: SingleEnvResult) -> str:
    """The single-env comparison as three aligned lines (the script's output)."""
    return (
        f"{ARM_ID:<15}: {result.arm:10.0f} steps/s\n"
        f"{ACROBOT_ID:<15}: {result.acrobot:10.0f} steps/s\n"
        f"{'ratio':<15}: {result.ratio:10.2f}x"
    )


# --- vector env ---------------------------------------------------------------------------


@dataclass(frozen=True)
class VectorResult:
    """Arm-steps/s of the vector env with N arms, random actions and closed loop."""

    num_envs: int
    steps: int
    random: float
    closed_loop: float

    @property
    def target(self) -> bool:
        """Whether the closed-loop target applies to this row."""
        return self.num_envs == TARGET_N

    @property
    def met(self) -> bool:
        """Whether the closed-loop rate reaches :data:`TARGET_CLOSED_LOOP`."""
        return self.closed_loop >= TARGET_CLOSED_LOOP


def vector_steps(num_envs: int, arm_steps: int) -> int:
    """Vector-env steps per measurement: ``arm_steps / N`` clamped to [MIN, MAX]_VECTOR_STEPS."""
    return min(MAX_VECTOR_STEPS, max(MIN_VECTOR_STEPS, arm_steps // num_envs))


def _make_vec(num_envs: int) -> Any:
    import gymnasium as gym

    import dzarm.envs  # noqa: F401  (registers dzarm/DeadZoneArm-v0)

    return gym.make_vec(ARM_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")


def vector_arm_steps_per_second(
    num_envs: int, steps: int, repeats: int = DEFAULT_REPEATS
) -> tuple[float, float]:
    """Best arm-steps/s over ``repeats`` runs of ``steps`` steps: (random actions, closed loop).

    Random actions are pre-drawn, uniform in [-1, 1] N m. Closed loop is obs ->
    ``hinf.act(obs)`` -> step, with the controller reset for ``num_envs`` arms once per repeat.
    Each repeat starts from ``reset(seed=0)``; the clock covers only the stepping loop.
    """
    import numpy as np

    from dzarm.controllers import make_controller

    env = _make_vec(num_envs)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-ACTION_LIMIT, ACTION_LIMIT, (steps, num_envs, 2))
    controller = make_controller("hinf", env.dt)
    best_random = best_closed = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        best_random = max(best_random, steps * num_envs / (time.perf_counter() - start))
    for _ in range(repeats):
        obs, _ = env.reset(seed=0)
        controller.reset(num_envs)
        start = time.perf_counter()
        for _ in range(steps):
            obs, _, _, _, _ = env.step(controller.act(obs))
        best_closed = max(best_closed, steps * num_envs / (time.perf_counter() - start))
    env.close()
    return best_random, best_closed


def warm_up() -> None:
    """One short closed-loop and random run so that numba's kernels are loaded before timing."""
    vector_arm_steps_per_second(2, 20, repeats=1)


# --- test suite ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SuiteResult:
    """Wall time of one :func:`dzarm.eval.harness.evaluate` call."""

    scenarios: list[str]
    seeds: list[int]
    controllers: list[str]
    episodes: int
    seconds: float

    @property
    def met(self) -> bool:
        """Whether the wall time is within :data:`TARGET_SUITE_SECONDS`."""
        return self.seconds <= TARGET_SUITE_SECONDS


def analytic_controllers() -> list[str]:
    """The registered controllers that are analytic laws (not marked ``learned``)."""
    from dzarm.controllers import CONTROLLERS

    return [name for name, entry in CONTROLLERS.items() if not entry.learned]


def suite_config() -> tuple[list[str], list[int], list[str]]:
    """The timed suite: (every ``test`` scenario, seeds 0-4, every analytic controller)."""
    from dzarm.envs import TEST_SET

    return list(TEST_SET), list(SUITE_SEEDS), analytic_controllers()


def time_test_suite() -> SuiteResult:
    """Time ``evaluate(controllers, scenarios, seeds)`` on :func:`suite_config` (no sinks)."""
    from dzarm.eval.harness import evaluate

    scenarios, seeds, controllers = suite_config()
    start = time.perf_counter()
    evaluation = evaluate(controllers, scenarios, seeds)
    seconds = time.perf_counter() - start
    return SuiteResult(scenarios, seeds, controllers, len(evaluation.episodes), seconds)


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


def machine_info() -> dict[str, str]:
    """CPU, platform, core count and library versions, as display strings."""
    import gymnasium as gym
    import numba
    import numpy as np

    return {
        "cpu": cpu_model(),
        "platform": platform.platform(),
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "gymnasium": gym.__version__,
    }


@dataclass
class BenchResult:
    """Everything ``dzarm bench`` measured, with how and where."""

    command: str
    date: str
    machine: dict[str, str]
    arm_steps: int
    repeats: int
    single: SingleEnvResult
    vector: list[VectorResult] = field(default_factory=list)
    suite: SuiteResult | None = None


def run_benchmarks(
    *,
    steps: int = DEFAULT_STEPS,
    sizes: Sequence[int] = DEFAULT_SIZES,
    arm_steps: int = DEFAULT_ARM_STEPS,
    repeats: int = DEFAULT_REPEATS,
    skip_suite: bool = False,
    command: str = "dzarm bench",
    log: Callable[[str], object] | None = None,
) -> BenchResult:
    """Run the three measurements; ``log`` gets one progress line before each."""

    def say(text: str) -> None:
        if log is not None:
            log(text)

    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    say("warming up the numba kernels")
    warm_up()
    say(f"single env: {ARM_ID} and {ACROBOT_ID}, {repeats} x {steps} steps")
    single = single_env_comparison(steps, repeats)
    result = BenchResult(command, date, machine_info(), arm_steps, repeats, single)
    for n in sizes:
        k = vector_steps(n, arm_steps)
        say(f"vector env: N = {n}, {k} steps")
        random, closed = vector_arm_steps_per_second(n, k, repeats)
        result.vector.append(VectorResult(n, k, random, closed))
    if not skip_suite:
        scenarios, seeds, controllers = suite_config()
        say(f"test suite: {len(scenarios)} scenarios x {len(seeds)} seeds x "
            f"{len(controllers)} controllers")  # fmt: skip
        result.suite = time_test_suite()
    return result


def _yes(met: bool) -> str:
    return "yes" if met else "no"


def _method(result: BenchResult) -> list[str]:
    return [
        f"Random actions are pre-drawn, uniform in [-{ACTION_LIMIT:g}, {ACTION_LIMIT:g}] N m per "
        "joint (small torques keep the arms sane).",
        f"Each figure is the best of {result.repeats} timed repeat(s) (time.perf_counter) after "
        "a warm-up of the numba kernels.",
    ]


def format_markdown(result: BenchResult) -> str:
    """BENCHMARKS.md: command, date, machine, then one table per measurement."""
    m, s = result.machine, result.single
    lines = [
        "# Benchmarks",
        "",
        f"- Command: `{result.command}`",
        f"- Date: {result.date}",
        f"- Machine: {m['cpu']}, {m['cores']} cores (os.cpu_count()), {m['platform']}",
        f"- Software: Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, "
        f"gymnasium {m['gymnasium']}",
        *(f"- {line}" for line in _method(result)),
        "",
        "## Single env (gym.make, default wrappers)",
        "",
        f"{s.steps} pre-drawn random actions per repeat; the env is reset when an episode ends.",
        "",
        f"| env | steps/s | ratio to {ACROBOT_ID} | target | met |",
        "|---|---:|---:|---|---|",
        f"| {ARM_ID} | {s.arm:.0f} | {s.ratio:.2f} | >= {TARGET_RATIO:g}x {ACROBOT_ID} "
        f"| {_yes(s.met)} |",
        f"| {ACROBOT_ID} | {s.acrobot:.0f} | 1.00 | | |",
        "",
        "## Vector env",
        "",
        f'`gym.make_vec("{ARM_ID}", num_envs=N, vectorization_mode="vector_entry_point")`. '
        "Closed loop: obs -> hinf.act(obs) -> step, hinf reset for N arms once per repeat. "
        f"Steps per measurement: {result.arm_steps} arm-steps / N, clamped to "
        f"[{MIN_VECTOR_STEPS}, {MAX_VECTOR_STEPS}].",
        "",
        "| N | steps | random actions arm-steps/s | closed loop (hinf) arm-steps/s "
        "| target | met |",
        "|---:|---:|---:|---:|---|---|",
    ]
    target = f"closed loop >= {TARGET_CLOSED_LOOP:.0f}"
    for v in result.vector:
        cells = f"{target} | {_yes(v.met)}" if v.target else " | "
        lines.append(f"| {v.num_envs} | {v.steps} | {v.random:.0f} | {v.closed_loop:.0f} "
                     f"| {cells} |")  # fmt: skip
    if not any(v.target for v in result.vector):
        lines += ["", f"The closed-loop target applies at N = {TARGET_N}, not measured here."]
    lines += ["", "## Test-suite evaluation", ""]
    suite = result.suite
    if suite is None:
        lines.append("Skipped (--skip-suite).")
    else:
        lines += [
            "`dzarm.eval.harness.evaluate(controllers, scenarios, seeds)`, no plots, no files. "
            f"Scenarios: {', '.join(suite.scenarios)}; seeds: "
            f"{', '.join(map(str, suite.seeds))}; controllers: {', '.join(suite.controllers)}.",
            "",
            "| scenarios | seeds | controllers | episodes | wall time s | target | met |",
            "|---:|---:|---:|---:|---:|---|---|",
            f"| {len(suite.scenarios)} | {len(suite.seeds)} | {len(suite.controllers)} "
            f"| {suite.episodes} | {suite.seconds:.1f} | <= {TARGET_SUITE_SECONDS:g} s "
            f"| {_yes(suite.met)} |",
        ]
    return "\n".join(lines) + "\n"


def format_text(result: BenchResult) -> str:
    """The compact console table: the same numbers as :func:`format_markdown`."""
    s = result.single
    lines = [
        f"single env (gym.make, default wrappers), best of {s.repeats} x {s.steps} steps",
        f"  {ARM_ID:<16}{s.arm:>12.0f} steps/s",
        f"  {ACROBOT_ID:<16}{s.acrobot:>12.0f} steps/s",
        f"  {'ratio':<16}{s.ratio:>12.2f}x   target >= {TARGET_RATIO:g}x: {_yes(s.met)}",
        f"vector env arm-steps/s (random: pre-drawn U[-{ACTION_LIMIT:g}, {ACTION_LIMIT:g}] N m; "
        "closed loop: hinf)",
        f"  {'N':>6} {'steps':>7} {'random':>12} {'closed loop':>12}",
    ]
    for v in result.vector:
        note = f"   target >= {TARGET_CLOSED_LOOP:.0f}: {_yes(v.met)}" if v.target else ""
        lines.append(f"  {v.num_envs:>6} {v.steps:>7} {v.random:>12.0f} {v.closed_loop:>12.0f}"
                     f"{note}")  # fmt: skip
    suite = result.suite
    if suite is None:
        lines.append("test suite: skipped")
    else:
        lines.append(
            f"test suite: {len(suite.scenarios)} scenarios x {len(suite.seeds)} seeds x "
            f"{len(suite.controllers)} controllers = {suite.episodes} episodes in "
            f"{suite.seconds:.1f} s   target <= {TARGET_SUITE_SECONDS:g} s: {_yes(suite.met)}"
        )
    return "\n".join(lines)


def run_bench(
    *,
    steps: int,
    sizes: Sequence[int],
    arm_steps: int,
    repeats: int,
    skip_suite: bool,
    out: Path,
    command: str,
) -> int:
    """``dzarm bench``: measure, print the table, write the markdown to ``out``."""
    start = time.perf_counter()
    result = run_benchmarks(
        steps=steps, sizes=sizes, arm_steps=arm_steps, repeats=repeats, skip_suite=skip_suite,
        command=command, log=lambda text: print(f"[bench] {text}", file=sys.stderr, flush=True),
    )  # fmt: skip
    print(format_text(result))
    write_text(out, format_markdown(result))
    print(f"\nwrote {out} in {time.perf_counter() - start:.1f} s")
    return 0
