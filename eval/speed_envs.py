"""``dzarm speed``'s measurements of the envs: single env, resets, vector env against N, memory.

Each rate is the best of ``repeats`` timed runs after a warm-up (:func:`time.perf_counter`);
runs that are compared take turns (:func:`interleaved_rates`).
"""

from __future__ import annotations

import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from dzarm.eval.speed_settings import (
    ACROBOT_ID,
    ACTION_LIMIT,
    ARM_ID,
    DEFAULT_REPEATS,
    DEFAULT_STEPS,
    MAX_KERNEL_STEPS,
    MAX_VECTOR_STEPS,
    MEMORY_ARMS,
    MIN_KERNEL_STEPS,
    MIN_VECTOR_STEPS,
    WARMUP_STEPS,
)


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

    env = gym.make_vec(
        ARM_ID, num_envs=num_arms, vectorization_mode="vector_entry_point", scenario=scenario
    )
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
