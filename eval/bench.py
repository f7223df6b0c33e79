"""``dzarm bench``: a roofline of the simulator and every figure against it, in one run.

What one run measures (each figure the best of ``repeats`` timed runs after a warm-up, with
:func:`time.perf_counter`, unless said otherwise):

- **Roofline**: arm-steps/s of :func:`dzarm.eval.roofline.plant_kernel` (dead-zone, RK4 under
  zero-order hold and the reference in one compiled loop on one core) for each batch size N;
  the best of them is the per-core limit, and every other step rate is given as a share of it.
- **Vector env** for each N: ``gym.make_vec(..., vectorization_mode="vector_entry_point")``
  stepped with pre-drawn random torques (uniform in [-1, 1] N m) and in closed loop with
  ``hinf`` (obs -> ``act(obs)`` -> step), one env per mode, reset before the clock starts.
  At each N the kernel and the two modes take turns, repeat by repeat
  (:func:`interleaved_rates`): the host's speed drifts, and their ratio should not.
- **Single env** (``gym.make`` with its default wrappers) under ``action_space.sample()`` and
  under small torques, against ``Acrobot-v1`` under its ``action_space.sample()`` (its actions
  are -1, 0 or 1 N m: small torques too). Actions are drawn before the clock starts; the env is
  reset whenever an episode ends, and those resets are timed with the steps.
- **Resets/s** of both envs, ``reset()`` and ``reset(seed=k)`` with a new k each time.
- **Memory per arm**: the bytes of the vector env's per-arm arrays (``nbytes`` of every array
  with a leading N axis, found by walking its attributes), and how much more of everything it
  allocates (:mod:`tracemalloc`: construction, reset, one step) each extra arm costs.
- **Test suite**: every ``test`` scenario x 5 seeds x every analytic controller through
  :func:`dzarm.eval.harness.evaluate` with ``traces=False`` (the metrics, as tables, scores and
  sweeps use them: the timed target, the best of ``repeats`` runs after a 10-step run that loads
  the compiled kernels), then with the per-step arrays kept, then one batch per scenario
  (:func:`dzarm.eval.harness.run_batch` in a loop, arrays kept), one timed run each.
- **Residual training loop**: agent steps/s of a short PPO run with ``dzarm train``'s settings,
  split into simulation (the vector env's ``step``), policy inference (the policy's
  ``forward``) and gradient updates (``train()``), after one warm-up rollout. The model comes
  from the caller (the CLI builds it with :mod:`dzarm.train`, which this layer must not
  import); torch is imported only there.

:func:`targets` turns a :class:`BenchResult` into pass/fail lines against the targets below.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from dzarm.eval.files import StagedOutputs, atomic_path, write_text

# gymnasium, numpy, numba and matplotlib are imported where used, so that `dzarm --help` and
# the CLI's parser (which reads the defaults below) stay fast.

ARM_ID = "dzarm/DeadZoneArm-v1"
ACROBOT_ID = "Acrobot-v1"
DEFAULT_OUT = Path("results/BENCHMARKS.md")
DEFAULT_STEPS = 10_000
DEFAULT_RESETS = 10_000
DEFAULT_SIZES = (1, 4, 16, 64, 256, 1024, 4096, 16384)
DEFAULT_ARM_STEPS = 1_000_000
DEFAULT_REPEATS = 3
DEFAULT_TRAIN_ROLLOUTS = 1
MEMORY_BUDGET = 2**31  # bytes
"""Memory one size measurement may take: 2 GiB."""
BYTES_PER_ARM = 6_000
"""Peak memory per arm of one size measurement (the plant kernel, two vector envs and their
pre-drawn actions): 5,586 B measured as the growth of the peak RSS at N = 65,536 on paper."""
MAX_SIZE = MEMORY_BUDGET // BYTES_PER_ARM
"""Largest ``--sizes`` entry: 357,913 arms fit in :data:`MEMORY_BUDGET`."""
MAX_SIZES = 32
"""Most entries of ``--sizes``."""
MAX_STEPS = 1_000_000
"""Most single-env steps (and resets) per timed repeat: the steps' actions are drawn first."""
MAX_ARM_STEPS = 10**9
"""Most ``--arm-steps``: beyond it the step counts are clamped anyway."""
MAX_REPEATS = 100
"""Most timed repeats per measurement, and most timed training rollouts."""
MIN_VECTOR_STEPS = 50
"""Fewest vector-env steps per measurement, whatever N."""
MAX_VECTOR_STEPS = 2_000
"""Most vector-env steps per measurement: keeps small N (Python-bound) from taking long."""
MIN_KERNEL_STEPS = 10
MAX_KERNEL_STEPS = 200_000
ACTION_LIMIT = 1.0
"""Small torques are uniform in [-ACTION_LIMIT, ACTION_LIMIT] N m per joint."""
WARMUP_STEPS = 500
SUITE_SEEDS = tuple(range(5))
SUITE_WARM_UP = 10
"""Control steps of the untimed run before the timed suite."""
MEMORY_ARMS = 512
MEMORY_SCENARIOS = ("paper", "randomized")
"""Scenarios whose memory per arm is measured (``randomized`` has sensor noise)."""

TARGET_SAMPLE_RATIO = 3.0
"""Single-env steps/s under ``action_space.sample()`` over Acrobot-v1's, at least."""
TARGET_RESETS = 100_000.0
"""Unseeded resets/s of the single env, at least."""
TARGET_N = 4096
TARGET_ROOFLINE_SHARE = 0.5
"""Closed-loop (vector env + hinf) arm-steps/s at N = TARGET_N over the roofline, at least."""
TARGET_SUITE_SECONDS = 2.0
"""Wall time of ``evaluate()`` on the test suite, at most."""
TARGET_SUITE_SPEEDUP = 5.0
""":data:`SUITE_BASELINE_SECONDS` over ``evaluate()``'s wall time, at least."""
SUITE_BASELINE_SECONDS = 11.3
"""The test suite's wall time before the one-batch harness, quoted from issue 12 (one quiet
``dzarm bench`` run on this 2-vCPU machine, one small batch per scenario and controller, 150
episodes x 20,000 steps). That path is gone; the same-run comparison, one batch per scenario
with today's simulator, is reported beside it but is not the target."""
TARGET_RUN_SECONDS = 120.0
"""Wall time of the whole default ``dzarm bench`` run, at most."""


def _best_rate(work: float, run: Callable[[], object], repeats: int) -> float:
    """Best ``work`` per second over ``repeats`` calls of ``run``."""
    return interleaved_rates([(work, run)], repeats)[0]


def kernel_steps(num_arms: int, arm_steps: int) -> int:
    """Steps per plant-kernel measurement: ``arm_steps / N`` clamped to [MIN, MAX]_KERNEL_STEPS."""
    return min(MAX_KERNEL_STEPS, max(MIN_KERNEL_STEPS, arm_steps // num_arms))


def vector_steps(num_envs: int, arm_steps: int) -> int:
    """Vector-env steps per measurement: ``arm_steps / N`` clamped to [MIN, MAX]_VECTOR_STEPS."""
    return min(MAX_VECTOR_STEPS, max(MIN_VECTOR_STEPS, arm_steps // num_envs))


# --- single env ---------------------------------------------------------------------------


def _actions(env: Any, steps: int, mode: str) -> list[Any]:
    """Pre-drawn actions: ``"sample"`` (the seeded action space) or ``"small"`` torques."""
    import numpy as np

    if mode == "small":
        rng = np.random.default_rng(0)
        return list(rng.uniform(-ACTION_LIMIT, ACTION_LIMIT, (steps, *env.action_space.shape)))
    env.action_space.seed(0)
    return [env.action_space.sample() for _ in range(steps)]


def single_env_steps_per_second(
    env_id: str, steps: int, repeats: int = DEFAULT_REPEATS, mode: str = "sample"
) -> float:
    """Best steps/s of ``gym.make(env_id)`` over ``repeats`` runs of ``steps`` pre-drawn actions.

    ``mode`` is ``"sample"`` (``action_space.sample()``) or ``"small"`` (uniform in [-1, 1] per
    joint). The env is reset (unseeded) whenever an episode ends, inside the timed loop.
    """
    import gymnasium as gym

    if mode not in ("sample", "small"):
        raise ValueError(f"mode must be 'sample' or 'small', got {mode!r}")
    env = gym.make(env_id)
    env.reset(seed=0)
    actions = _actions(env, steps, mode)

    def run(chunk: Sequence[Any]) -> None:
        for a in chunk:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()

    run(actions[:WARMUP_STEPS])
    env.reset(seed=0)
    best = _best_rate(steps, lambda: run(actions), repeats)
    env.close()
    return best


@dataclass(frozen=True)
class SingleEnvResult:
    """Single-env steps/s: the arm under sample() and small torques, Acrobot-v1 under sample()."""

    steps: int
    repeats: int
    arm_sample: float
    arm_small: float
    acrobot: float

    @property
    def sample_ratio(self) -> float:
        """Arm steps/s under ``action_space.sample()`` over Acrobot-v1's."""
        return self.arm_sample / self.acrobot

    @property
    def small_ratio(self) -> float:
        """Arm steps/s under small torques over Acrobot-v1's."""
        return self.arm_small / self.acrobot


def single_env_comparison(
    steps: int = DEFAULT_STEPS, repeats: int = DEFAULT_REPEATS
) -> SingleEnvResult:
    """Measure the arm (both action modes) and ``Acrobot-v1`` the same way."""
    import dzarm.envs  # noqa: F401  (registers dzarm/DeadZoneArm-v1)

    return SingleEnvResult(
        steps=steps,
        repeats=repeats,
        arm_sample=single_env_steps_per_second(ARM_ID, steps, repeats, "sample"),
        arm_small=single_env_steps_per_second(ARM_ID, steps, repeats, "small"),
        acrobot=single_env_steps_per_second(ACROBOT_ID, steps, repeats, "sample"),
    )


def format_single_env(result: SingleEnvResult) -> str:
    """The single-env comparison as aligned lines (``scripts/bench_single_env.py``'s output)."""
    return (
        f"{ARM_ID + ', sample()':<36}: {result.arm_sample:10.0f} steps/s "
        f"({result.sample_ratio:.2f}x)\n"
        f"{ARM_ID + ', small torques':<36}: {result.arm_small:10.0f} steps/s "
        f"({result.small_ratio:.2f}x)\n"
        f"{ACROBOT_ID + ', sample()':<36}: {result.acrobot:10.0f} steps/s"
    )


# --- resets -------------------------------------------------------------------------------


def resets_per_second(env_id: str, resets: int, repeats: int, seeded: bool) -> float:
    """Best resets/s of ``gym.make(env_id)``: ``reset()``, or ``reset(seed=k)`` for new k."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.reset(seed=0)
    counter = iter(range(1, 1 << 62))

    def run() -> None:
        if seeded:
            for _ in range(resets):
                env.reset(seed=next(counter))
        else:
            for _ in range(resets):
                env.reset()

    best = _best_rate(resets, run, repeats)
    env.close()
    return best


@dataclass(frozen=True)
class ResetResult:
    """Resets/s of the arm and of Acrobot-v1, unseeded and seeded."""

    resets: int
    arm: float
    arm_seeded: float
    acrobot: float
    acrobot_seeded: float


def reset_comparison(resets: int, repeats: int) -> ResetResult:
    """Measure :func:`resets_per_second` for both envs, with and without a seed."""
    import dzarm.envs  # noqa: F401  (registers dzarm/DeadZoneArm-v1)

    return ResetResult(
        resets=resets,
        arm=resets_per_second(ARM_ID, resets, repeats, seeded=False),
        arm_seeded=resets_per_second(ARM_ID, resets, repeats, seeded=True),
        acrobot=resets_per_second(ACROBOT_ID, resets, repeats, seeded=False),
        acrobot_seeded=resets_per_second(ACROBOT_ID, resets, repeats, seeded=True),
    )


# --- vector env and plant kernel against N ------------------------------------------------


@dataclass(frozen=True)
class SizeResult:
    """Arm-steps/s at batch size N: plant kernel, vector env (random and closed loop)."""

    num_envs: int
    kernel_steps: int
    kernel: float
    steps: int
    random: float
    closed_loop: float


def _make_vec(num_envs: int) -> Any:
    import gymnasium as gym

    import dzarm.envs  # noqa: F401  (registers dzarm/DeadZoneArm-v1)

    return gym.make_vec(ARM_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")


def vector_runs(num_envs: int, steps: int) -> tuple[Callable[[], None], Callable[[], None]]:
    """Runs of ``steps`` vector-env steps: (random actions, closed loop), each on its own env.

    Random actions are pre-drawn, uniform in [-1, 1] N m. Closed loop is obs ->
    ``hinf.act(obs)`` -> step. Each env starts from ``reset(seed=0)`` (and the controller is
    reset for N arms); later runs continue the episodes.
    """
    import numpy as np

    from dzarm.controllers import make_controller

    random_env, closed_env = _make_vec(num_envs), _make_vec(num_envs)
    actions = np.random.default_rng(0).uniform(-ACTION_LIMIT, ACTION_LIMIT, (steps, num_envs, 2))
    controller = make_controller("hinf", closed_env.dt)
    random_env.reset(seed=0)
    obs = closed_env.reset(seed=0)[0]
    controller.reset(num_envs)

    def random_run() -> None:
        for a in actions:
            random_env.step(a)

    def closed_run() -> None:
        nonlocal obs
        for _ in range(steps):
            obs = closed_env.step(controller.act(obs))[0]

    return random_run, closed_run


def interleaved_rates(
    runs: Sequence[tuple[float, Callable[[], object]]], repeats: int
) -> list[float]:
    """Best work/s of each ``(work, run)``, the runs taking turns ``repeats`` times.

    This host's speed drifts by up to 1.5x within seconds; in turns, each rate's best comes
    from the same stretch of time as the others', so their ratios are not the drift's.
    """
    best = [0.0] * len(runs)
    for _ in range(repeats):
        for j, (work, run) in enumerate(runs):
            start = time.perf_counter()
            run()
            best[j] = max(best[j], work / (time.perf_counter() - start))
    return best


def vector_arm_steps_per_second(
    num_envs: int, steps: int, repeats: int = DEFAULT_REPEATS
) -> tuple[float, float]:
    """Best arm-steps/s over ``repeats`` runs of ``steps`` steps: (random actions, closed loop).

    The two modes of :func:`vector_runs`, taking turns (:func:`interleaved_rates`).
    """
    random_run, closed_run = vector_runs(num_envs, steps)
    work = float(steps * num_envs)
    random, closed = interleaved_rates([(work, random_run), (work, closed_run)], repeats)
    return random, closed


def warm_up() -> None:
    """Short runs of every compiled kernel, so that none is loaded or compiled while timed."""
    from dzarm.eval.roofline import kernel_run

    vector_arm_steps_per_second(2, 20, repeats=1)
    vector_arm_steps_per_second(1024, 2, repeats=1)  # the parallel kernel
    kernel_run(2, 20)()


# --- memory -------------------------------------------------------------------------------


def per_arm_arrays(obj: Any, num_arms: int, prefix: str = "", depth: int = 3) -> dict[str, int]:
    """Bytes of the numpy arrays with a leading ``num_arms`` axis under ``obj``'s attributes.

    Walks the attributes of project objects (``dzarm.*`` classes) ``depth`` levels down. Views
    count once, as the array that owns their memory, under that array's attribute name if it
    has one (else the first view's).
    """
    import numpy as np

    owners: dict[int, tuple[str, int, bool]] = {}  # id(owner) -> (name, nbytes, named itself)

    def owner(a: np.ndarray) -> np.ndarray:
        while isinstance(a.base, np.ndarray):
            a = a.base
        return a

    def walk(o: Any, path: str, left: int) -> None:
        for name, value in getattr(o, "__dict__", {}).items():
            key = f"{path}{name}"
            if isinstance(value, np.ndarray):
                if value.ndim and value.shape[0] == num_arms:
                    root = owner(value)
                    known = owners.get(id(root))
                    if known is None or (value is root and not known[2]):
                        owners[id(root)] = (key, int(root.nbytes), value is root)
            elif left > 0 and type(value).__module__.startswith("dzarm."):
                walk(value, key + ".", left - 1)

    walk(obj, prefix, depth)
    return {name: size for name, size, _ in owners.values()}


@dataclass(frozen=True)
class MemoryResult:
    """Memory per arm of the vector env on ``scenario`` [bytes]."""

    scenario: str
    num_arms: int
    arrays: dict[str, int]
    """``nbytes`` of each per-arm array of an env of ``num_arms`` arms."""
    traced_per_arm: float
    """Growth of what tracemalloc sees with the number of arms, per arm."""

    @property
    def array_bytes(self) -> float:
        """Bytes of the per-arm arrays, per arm."""
        return sum(self.arrays.values()) / self.num_arms

    def largest(self, count: int = 3) -> list[tuple[str, float]]:
        """The ``count`` largest arrays, with their bytes per arm."""
        top = sorted(self.arrays.items(), key=lambda kv: -kv[1])[:count]
        return [(name, size / self.num_arms) for name, size in top]


def _env_in_use(scenario: str, num_arms: int) -> Any:
    """A vector env of ``num_arms`` on ``scenario``, built, reset and stepped once."""
    import gymnasium as gym
    import numpy as np

    import dzarm.envs  # noqa: F401  (registers dzarm/DeadZoneArm-v1)

    env = gym.make_vec(ARM_ID, num_envs=num_arms, vectorization_mode="vector_entry_point",
                       scenario=scenario)  # fmt: skip
    env.reset(seed=0)
    env.step(np.zeros((num_arms, 2)))
    return env


def _traced_env(scenario: str, num_arms: int) -> tuple[int, Any]:
    """Bytes tracemalloc sees for :func:`_env_in_use`, and the env."""
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        env = _env_in_use(scenario, num_arms)
        return tracemalloc.get_traced_memory()[0] - before, env
    finally:
        tracemalloc.stop()


def memory_per_arm(scenario: str, num_arms: int | None = None) -> MemoryResult:
    """Memory per arm of the vector env on ``scenario``, at ``num_arms`` (:data:`MEMORY_ARMS`).

    What tracemalloc sees (construction, ``reset(seed=0)``, one step) is measured at N / 4
    and N arms, after an untraced warm-up; the difference over the 3N / 4 extra arms leaves out
    what does not grow with N. Refused while something else is tracing.
    """
    if tracemalloc.is_tracing():
        raise RuntimeError("memory_per_arm needs tracemalloc to itself; it is already tracing")
    big = MEMORY_ARMS if num_arms is None else num_arms
    small = max(1, big // 4)
    if big <= small:
        raise ValueError(f"num_arms must be >= 2, got {big!r}")
    _env_in_use(scenario, small).close()  # one-time allocations (caches) happen here
    traced_small, env = _traced_env(scenario, small)
    env.close()
    traced_big, env = _traced_env(scenario, big)
    arrays = per_arm_arrays(env.unwrapped, big)
    env.close()
    return MemoryResult(scenario, big, arrays, (traced_big - traced_small) / (big - small))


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
    timed suite (and the targets of BENCHMARKS.md) was defined on.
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
    return SuiteResult(names, seeds, controllers, len(evaluation.episodes), arm_steps, seconds,
                       old, with_arrays)  # fmt: skip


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
        return [("simulation (vector env step, base controller included)", self.simulation),
                ("policy inference (forward)", self.inference),
                ("gradient updates (train())", self.updates),
                ("other (buffers, tensors, callbacks)", self.other)]  # fmt: skip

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
        num_envs=int(model.n_envs), rollout_steps=int(model.n_steps), hold=int(hold),
        rollouts=rollouts, agent_steps=int(model.num_timesteps) - before, seconds=seconds,
        **totals,
    )  # fmt: skip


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


@dataclass
class BenchResult:
    """Everything ``dzarm bench`` measured, with how and where."""

    command: str
    date: str
    machine: dict[str, str]
    arm_steps: int
    repeats: int
    sizes: list[SizeResult] = field(default_factory=list)
    single: SingleEnvResult | None = None
    resets: ResetResult | None = None
    memory: list[MemoryResult] = field(default_factory=list)
    suite: SuiteResult | None = None
    training: TrainingResult | None = None
    seconds: float = 0.0
    """Wall time of the whole run."""
    cpu_seconds: float = 0.0
    """CPU time of this process over the run (all its threads)."""
    default_run: bool = False
    """Whether the run used the default settings (the wall-time target applies to those)."""

    @property
    def roofline(self) -> float:
        """The per-core limit: the best plant-kernel arm-steps/s over N (0 if none)."""
        return max((s.kernel for s in self.sizes), default=0.0)

    @property
    def roofline_at(self) -> str:
        """`` at N = n`` for the size that set the roofline ('' if none)."""
        best = max(self.sizes, key=lambda s: s.kernel, default=None)
        return "" if best is None else f" at N = {best.num_envs}"

    def share(self, rate: float) -> float | None:
        """``rate`` [arm-steps/s] as a fraction of the roofline (None without a roofline)."""
        return rate / self.roofline if self.roofline > 0 else None


@dataclass(frozen=True)
class Target:
    """One target of the issue: what it asks, what was measured, and whether it is met."""

    name: str
    goal: str
    measured: str
    met: bool | None
    """None: not measured in this run."""


def _ratio(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f}x"


def targets(result: BenchResult) -> list[Target]:
    """The targets' pass/fail lines for ``result`` (``met`` None where nothing was measured)."""
    out: list[Target] = []
    suite = result.suite
    if suite is None:
        out += [Target("test suite, evaluate(traces=False)", f"<= {TARGET_SUITE_SECONDS:g} s",
                       "—", None),
                Target(f"test suite, speed-up over the {SUITE_BASELINE_SECONDS:g} s quoted "
                       "in issue 12", f">= {TARGET_SUITE_SPEEDUP:g}x", "—", None)]  # fmt: skip
    else:
        met = suite.seconds <= TARGET_SUITE_SECONDS
        out.append(Target("test suite, evaluate(traces=False)", f"<= {TARGET_SUITE_SECONDS:g} s",
                          f"{suite.seconds:.2f} s", met))  # fmt: skip
        speedup = SUITE_BASELINE_SECONDS / suite.seconds
        out.append(Target(
            f"test suite, speed-up over the {SUITE_BASELINE_SECONDS:g} s quoted in issue 12",
            f">= {TARGET_SUITE_SPEEDUP:g}x", _ratio(speedup), speedup >= TARGET_SUITE_SPEEDUP,
        ))  # fmt: skip
    single = result.single
    out.append(Target(
        f"single env under action_space.sample(), vs {ACROBOT_ID}",
        f">= {TARGET_SAMPLE_RATIO:g}x", _ratio(single.sample_ratio if single else None),
        None if single is None else single.sample_ratio >= TARGET_SAMPLE_RATIO,
    ))  # fmt: skip
    resets = result.resets
    out.append(Target(
        "single env resets/s (reset() without seed)", f">= {TARGET_RESETS:,.0f}/s",
        "—" if resets is None else f"{resets.arm:,.0f}/s",
        None if resets is None else resets.arm >= TARGET_RESETS,
    ))  # fmt: skip
    row = next((s for s in result.sizes if s.num_envs == TARGET_N), None)
    share = None if row is None else result.share(row.closed_loop)
    out.append(Target(
        f"vector env + hinf at N = {TARGET_N}, share of the roofline",
        f">= {TARGET_ROOFLINE_SHARE:.0%}", "—" if share is None else f"{share:.0%}",
        None if share is None else share >= TARGET_ROOFLINE_SHARE,
    ))  # fmt: skip
    out.append(Target(
        "whole dzarm bench run (default settings)", f"< {TARGET_RUN_SECONDS:g} s",
        f"{result.seconds:.0f} s ({result.cpu_seconds:.0f} s of CPU)"
        + ("" if result.default_run else ", not the defaults"),
        result.seconds < TARGET_RUN_SECONDS if result.default_run else None,
    ))  # fmt: skip
    return out


def run_benchmarks(
    *,
    steps: int = DEFAULT_STEPS,
    resets: int = DEFAULT_RESETS,
    sizes: Sequence[int] = DEFAULT_SIZES,
    arm_steps: int = DEFAULT_ARM_STEPS,
    repeats: int = DEFAULT_REPEATS,
    skip_suite: bool = False,
    training: TrainingSetup | None = None,
    train_rollouts: int = DEFAULT_TRAIN_ROLLOUTS,
    command: str = "dzarm bench",
    default_run: bool = False,
    progress: Callable[[str], object] | None = None,
) -> BenchResult:
    """Run every measurement; ``progress`` is called with a label before each one.

    ``training`` builds the residual training model (skipped when None).
    """
    began, cpu_began = time.perf_counter(), time.process_time()

    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    from dzarm.eval.roofline import kernel_run

    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    result = BenchResult(command, date, machine_info(), arm_steps, repeats, default_run=default_run)
    say("warm-up of the compiled kernels")
    warm_up()
    for n in sizes:
        k, v = kernel_steps(n, arm_steps), vector_steps(n, arm_steps)
        say(f"N = {n}: plant kernel ({k} steps), vector env ({v} steps)")
        runs = [
            (float(n * k), kernel_run(n, k)),
            *((float(n * v), run) for run in vector_runs(n, v)),
        ]
        kernel, random, closed = interleaved_rates(runs, repeats)  # in turns: the same host
        result.sizes.append(SizeResult(n, k, kernel, v, random, closed))
    say(f"single env: {ARM_ID} and {ACROBOT_ID}, {repeats} x {steps} steps")
    result.single = single_env_comparison(steps, repeats)
    say(f"resets: {repeats} x {resets}, with and without seed")
    result.resets = reset_comparison(resets, repeats)
    for scenario in MEMORY_SCENARIOS:
        say(f"memory per arm: {MEMORY_ARMS // 4} and {MEMORY_ARMS} arms of {scenario}")
        result.memory.append(memory_per_arm(scenario))
    if not skip_suite:
        scenarios, seeds, controllers = suite_config()
        say(f"test suite: {len(scenarios)} scenarios x {len(seeds)} seeds x "
            f"{len(controllers)} controllers, evaluate() x {repeats} untraced, then traced "
            "and per scenario")  # fmt: skip
        result.suite = time_test_suite(repeats=repeats)
    if training is not None:
        say(f"residual training loop: 1 warm-up + {train_rollouts} timed PPO rollout(s)")
        model, hold = training()
        result.training = time_training(model, hold, train_rollouts)
    result.seconds = time.perf_counter() - began
    result.cpu_seconds = time.process_time() - cpu_began
    result.machine["load_end"] = load_average()
    return result


def plan_size(sizes: Sequence[int], skip_suite: bool, train: bool) -> int:
    """How many progress labels :func:`run_benchmarks` gives for these settings."""
    return 3 + len(sizes) + len(MEMORY_SCENARIOS) + (not skip_suite) + train


# --- output -------------------------------------------------------------------------------


def plot_path(out: Path) -> Path:
    """Where the plot goes: beside the markdown, same name, ``.png``."""
    return out.with_suffix(".png")


def write_plot(result: BenchResult, path: Path) -> Path:
    """Arm-steps/s against N, log-log, with the roofline as a horizontal line (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [s.num_envs for s in result.sizes]
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    ax.plot(n, [s.kernel for s in result.sizes], "o-", color="0.45",
            label="plant kernel (1 core)")  # fmt: skip
    ax.plot(n, [s.random for s in result.sizes], "s-", color="tab:blue",
            label="vector env, random actions")  # fmt: skip
    ax.plot(n, [s.closed_loop for s in result.sizes], "^-", color="tab:red",
            label="vector env + hinf (closed loop)")  # fmt: skip
    if result.roofline > 0:
        ax.axhline(result.roofline, color="black", linestyle="--", linewidth=1.2,
                   label=f"roofline {result.roofline / 1e6:.2f}M arm-steps/s")  # fmt: skip
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(n, [str(x) for x in n])
    ax.minorticks_off()
    ax.set_xlabel("arms N")
    ax.set_ylabel("arm-steps/s")
    ax.set_title(f"dzarm bench, {result.date}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=110, format="png")
    plt.close(fig)
    return path


def _yes(met: bool | None) -> str:
    return "—" if met is None else ("yes" if met else "**no**")


def _pct(share: float | None) -> str:
    return "—" if share is None else f"{share:.1%}"


def _rate(x: float) -> str:
    return f"{x:,.0f}"


def format_markdown(result: BenchResult, plot: str | None = None) -> str:
    """BENCHMARKS.md: command, machine, the targets, then one table per measurement."""
    from dzarm.envs.batch import PARALLEL_FROM

    m = result.machine
    lines = [
        "# Benchmarks",
        "",
        f"Regenerate with `{result.command}` (the whole run took {result.seconds:.0f} s of wall "
        f"time and {result.cpu_seconds:.0f} s of this process's CPU time).",
        "",
        f"- Date: {result.date}",
        f"- Machine: {m['cpu']}, {m['cores']} cores (os.cpu_count()), {m['platform']}; load "
        f"averages (1, 5, 15 min) {m['load']} at the start, {m.get('load_end', 'unknown')} at "
        "the end. The machine may be shared: timings are noisy.",
        f"- Software: Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, "
        f"gymnasium {m['gymnasium']}, torch {m['torch']}, stable-baselines3 "
        f"{m['stable-baselines3']}",
        f"- Each rate is the best of {result.repeats} timed repeat(s) (time.perf_counter) after "
        "a warm-up; at each N the plant kernel and the two vector-env modes take turns, so "
        "that their bests come from the same stretch of this host's drifting speed. So is the "
        "test suite through evaluate(traces=False), after a 10-step run of every controller "
        "that loads its compiled kernels. Its traced and per-scenario paths and the training "
        "loop are timed once.",
        "- Roofline: the best arm-steps/s of the plant-only kernel (`dzarm.eval.roofline`: "
        "dead-zone, RK4 under zero-order hold and the reference in one compiled loop on one "
        f"core) over the sizes N: **{_rate(result.roofline)} arm-steps/s**"
        f'{result.roofline_at}. Each "share of roofline" is a rate over it.',
        "",
    ]
    if plot:
        lines += [f"![arm-steps/s against N, log-log, with the roofline]({plot})", ""]
    lines += ["## Targets", "", "| target | goal | measured | met |", "|---|---|---|---|"]
    lines += [f"| {t.name} | {t.goal} | {t.measured} | {_yes(t.met)} |" for t in targets(result)]
    lines += [
        "",
        "## Arm-steps/s against N",
        "",
        f'Vector env: `gym.make_vec("{ARM_ID}", num_envs=N, '
        'vectorization_mode="vector_entry_point")`, random actions pre-drawn in '
        f"[-{ACTION_LIMIT:g}, {ACTION_LIMIT:g}] N m, or closed loop obs -> hinf.act(obs) -> step. "
        f"Vector steps per measurement: {result.arm_steps} / N clamped to "
        f"[{MIN_VECTOR_STEPS}, {MAX_VECTOR_STEPS}]; kernel steps: {result.arm_steps} / N "
        f"clamped to [{MIN_KERNEL_STEPS}, {MAX_KERNEL_STEPS}]. "
        + (
            f"The vector env steps batches of {PARALLEL_FROM} arms or more on all cores "
            "(DZARM_PARALLEL_FROM); the plant kernel uses one."
            if PARALLEL_FROM
            else "The vector env and the plant kernel both run on one core (DZARM_PARALLEL_FROM "
            "unset)."
        ),
        "",
        "| N | plant kernel | vector env, random | share of roofline | vector env + hinf "
        "| share of roofline |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for s in result.sizes:
        lines.append(f"| {s.num_envs} | {_rate(s.kernel)} | {_rate(s.random)} "
                     f"| {_pct(result.share(s.random))} | {_rate(s.closed_loop)} "
                     f"| {_pct(result.share(s.closed_loop))} |")  # fmt: skip
    single = result.single
    if single is not None:
        lines += [
            "",
            "## Single env",
            "",
            f"`gym.make` with default wrappers, {single.steps} pre-drawn actions per repeat; "
            "the env is reset (inside the timed loop) whenever an episode ends. Under "
            "`action_space.sample()` the arm's torques span +-1000 N m, so it diverges within a "
            f"few steps and resets often. {ACROBOT_ID}'s sampled actions are -1, 0 or 1 N m.",
            "",
            f"| env | actions | steps/s | vs {ACROBOT_ID} | share of roofline |",
            "|---|---|---:|---:|---:|",
            f"| {ARM_ID} | action_space.sample() | {_rate(single.arm_sample)} "
            f"| {single.sample_ratio:.2f}x | {_pct(result.share(single.arm_sample))} |",
            f"| {ARM_ID} | uniform [-{ACTION_LIMIT:g}, {ACTION_LIMIT:g}] N m "
            f"| {_rate(single.arm_small)} | {single.small_ratio:.2f}x "
            f"| {_pct(result.share(single.arm_small))} |",
            f"| {ACROBOT_ID} | action_space.sample() | {_rate(single.acrobot)} | 1.00x | |",
        ]
    resets = result.resets
    if resets is not None:
        lines += [
            "",
            "## Resets",
            "",
            f"`gym.make` with default wrappers, {resets.resets} resets per repeat; seeded: "
            '`reset(seed=k)` with a new k each time. "steps per reset" is how many '
            "roofline arm-steps one reset costs.",
            "",
            f"| env | seed | resets/s | vs {ACROBOT_ID} | steps per reset |",
            "|---|---|---:|---:|---:|",
        ]
        for env, seed, rate, ref in (
            (ARM_ID, "no", resets.arm, resets.acrobot),
            (ARM_ID, "yes", resets.arm_seeded, resets.acrobot_seeded),
            (ACROBOT_ID, "no", resets.acrobot, resets.acrobot),
            (ACROBOT_ID, "yes", resets.acrobot_seeded, resets.acrobot_seeded),
        ):
            cost = _rate(result.roofline / rate) if result.roofline > 0 else "—"
            lines.append(f"| {env} | {seed} | {_rate(rate)} | {rate / ref:.2f}x | {cost} |")
    if result.memory:
        lines += [
            "",
            "## Memory per arm",
            "",
            'The vector env: "arrays" sums the `nbytes` of its arrays with a leading N axis, '
            'over N; "allocated" is what tracemalloc sees for its construction, `reset(seed=0)` '
            "and one step (arrays, generators, episode objects), as the growth from N / 4 to N "
            "arms per extra arm (what does not grow with N left out).",
            "",
            "| scenario | N | arrays [B/arm] | allocated [B/arm] | largest arrays [B/arm] |",
            "|---|---:|---:|---:|---|",
        ]
        for mem in result.memory:
            top = ", ".join(f"`{name}` {size:,.0f}" for name, size in mem.largest())
            lines.append(f"| {mem.scenario} | {mem.num_arms} | {mem.array_bytes:,.0f} "
                         f"| {mem.traced_per_arm:,.0f} | {top} |")  # fmt: skip
    lines += ["", "## Test-suite evaluation", ""]
    suite = result.suite
    if suite is None:
        lines.append("Skipped (--skip-suite).")
    else:
        lines += [
            f"Scenarios: {', '.join(suite.scenarios)}; seeds: "
            f"{', '.join(map(str, suite.seeds))}; controllers: {', '.join(suite.controllers)} "
            f"({suite.episodes} episodes, {suite.arm_steps:,} arm-steps); no plots, no files.",
            "",
            "| path | wall time [s] | arm-steps/s | share of roofline |",
            "|---|---:|---:|---:|",
        ]
        if suite.per_scenario_seconds is not None:
            rate = suite.arm_steps / suite.per_scenario_seconds
            lines.append(f"| one batch per scenario (`run_batch` in a loop) "
                         f"| {suite.per_scenario_seconds:.3g} | {_rate(rate)} "
                         f"| {_pct(result.share(rate))} |")  # fmt: skip
        if suite.traced_seconds is not None:
            rate = suite.arm_steps / suite.traced_seconds
            lines.append(f"| `evaluate(controllers, scenarios, seeds)`, every per-step array "
                         f"kept | {suite.traced_seconds:.3g} | {_rate(rate)} "
                         f"| {_pct(result.share(rate))} |")  # fmt: skip
        rate = suite.arm_steps / suite.seconds
        lines.append(f"| `evaluate(controllers, scenarios, seeds, traces=False)`: the metrics "
                     f"(the target) | {suite.seconds:.3g} | {_rate(rate)} "
                     f"| {_pct(result.share(rate))} |")  # fmt: skip
    lines += ["", "## Residual training loop", ""]
    tr = result.training
    if tr is None:
        lines.append("Skipped (--skip-train).")
    else:
        lines += [
            f"PPO with `dzarm train`'s settings: {tr.num_envs} arms, rollouts of "
            f"{tr.rollout_steps} agent steps per arm, one agent step = {tr.hold} control steps. "
            f"{tr.rollouts} timed iteration(s) (rollout + `train()`) after one warm-up: "
            f"{tr.agent_steps} agent steps in {tr.seconds:.2f} s = "
            f"**{tr.agent_steps_per_second:,.0f} agent steps/s** "
            f"({_rate(tr.arm_steps / tr.seconds)} arm-steps/s, "
            f"{_pct(result.share(tr.arm_steps / tr.seconds))} of the roofline). "
            f"Bottleneck: {tr.bottleneck}.",
            "",
            "| part | time [s] | share | agent steps/s if only this |",
            "|---|---:|---:|---:|",
        ]
        for name, seconds in tr.parts():
            alone = _rate(tr.agent_steps / seconds) if seconds > 0 else "—"
            lines.append(f"| {name} | {seconds:.2f} | {seconds / tr.seconds:.0%} | {alone} |")
    return "\n".join(lines) + "\n"


def format_text(result: BenchResult) -> str:
    """The console summary: the targets and the main rates."""
    lines = [f"roofline (plant kernel, 1 core): {_rate(result.roofline)} arm-steps/s",
             f"  {'N':>6} {'kernel':>12} {'random':>12} {'hinf':>12} {'hinf/roof':>9}"]  # fmt: skip
    for s in result.sizes:
        lines.append(f"  {s.num_envs:>6} {s.kernel:>12,.0f} {s.random:>12,.0f} "
                     f"{s.closed_loop:>12,.0f} {_pct(result.share(s.closed_loop)):>9}")  # fmt: skip
    if result.single is not None:
        lines += ["single env:", *("  " + line for line in
                                   format_single_env(result.single).splitlines())]  # fmt: skip
    if result.resets is not None:
        r = result.resets
        lines.append(f"resets/s: {ARM_ID} {r.arm:,.0f} (seeded {r.arm_seeded:,.0f}), "
                     f"{ACROBOT_ID} {r.acrobot:,.0f} (seeded {r.acrobot_seeded:,.0f})")  # fmt: skip
    for mem in result.memory:
        lines.append(f"memory per arm ({mem.scenario}): {mem.array_bytes:,.0f} B of arrays, "
                     f"{mem.traced_per_arm:,.0f} B allocated")  # fmt: skip
    suite = result.suite
    if suite is None:
        lines.append("test suite: skipped")
    else:
        old = ("" if suite.per_scenario_seconds is None
               else f", one batch per scenario {suite.per_scenario_seconds:.2f} s")  # fmt: skip
        kept = ("" if suite.traced_seconds is None
                else f", with every array {suite.traced_seconds:.2f} s")  # fmt: skip
        lines.append(f"test suite: {len(suite.scenarios)} scenarios x {len(suite.seeds)} seeds x "
                     f"{len(suite.controllers)} controllers = {suite.episodes} episodes: "
                     f"evaluate(traces=False) {suite.seconds:.2f} s{kept}{old}")  # fmt: skip
    tr = result.training
    if tr is None:
        lines.append("training loop: skipped")
    else:
        split = ", ".join(f"{name.split(' (')[0]} {s / tr.seconds:.0%}" for name, s in tr.parts())
        lines.append(f"training loop: {tr.agent_steps_per_second:,.0f} agent steps/s ({split})")
    lines.append("targets:")
    for t in targets(result):
        lines.append(f"  {_yes(t.met).strip('*'):>4}  {t.name}: {t.measured} (goal {t.goal})")
    return "\n".join(lines)


def run_bench(
    *,
    out: Path,
    command: str,
    skip_suite: bool = False,
    training: TrainingSetup | None = None,
    default_run: bool = False,
    **settings: Any,
) -> int:
    """``dzarm bench``: measure with progress, print the summary, write the markdown and plot.

    ``settings`` are :func:`run_benchmarks`'s (steps, resets, sizes, arm_steps, repeats,
    train_rollouts).
    """
    from dzarm.eval.progress import progress

    total = plan_size(settings.get("sizes", DEFAULT_SIZES), skip_suite, training is not None)
    plot = plot_path(out)
    stage = StagedOutputs(out.parent)  # the markdown and its plot appear together
    try:
        with progress(total, "dzarm bench", unit="part") as bar:
            first = True

            def step(label: str) -> None:
                nonlocal first
                bar.set_postfix(now=label)
                if not first:
                    bar.update(1)
                first = False

            result = run_benchmarks(skip_suite=skip_suite, training=training, command=command,
                                    default_run=default_run, progress=step,
                                    **settings)  # fmt: skip
            bar.update(1)
        print(format_text(result))
        with stage:
            write_plot(result, stage.path(plot))
            write_text(stage.path(out), format_markdown(result, plot.name))
        print(f"\nwrote {out} and {plot} ({result.seconds:.1f} s, "
              f"{result.cpu_seconds:.1f} s of CPU)")  # fmt: skip
    except KeyboardInterrupt:
        print("\n" + stage.interrupted("dzarm bench"), file=sys.stderr)
        return 130
    return 0
