"""``dzarm speed``: a roofline of the simulator and every figure against it, in one run.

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

:func:`targets` turns a :class:`SpeedResult` into pass/fail lines against the targets below.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dzarm.eval.files import StagedOutputs, write_text
from dzarm.eval.speed_envs import (
    MemoryResult,
    ResetResult,
    SingleEnvResult,
    SizeResult,
    interleaved_rates,
    kernel_steps,
    memory_per_arm,
    reset_comparison,
    single_env_comparison,
    vector_runs,
    vector_steps,
    warm_up,
)
from dzarm.eval.speed_report import SpeedResult, format_markdown, format_text, plot_path, write_plot
from dzarm.eval.speed_settings import (
    ACROBOT_ID,
    ARM_ID,
    BYTES_PER_ARM,
    DEFAULT_ARM_STEPS,
    DEFAULT_OUT,
    DEFAULT_REPEATS,
    DEFAULT_RESETS,
    DEFAULT_SIZES,
    DEFAULT_STEPS,
    DEFAULT_TRAIN_ROLLOUTS,
    MAX_ARM_STEPS,
    MAX_KERNEL_STEPS,
    MAX_REPEATS,
    MAX_SIZE,
    MAX_SIZES,
    MAX_STEPS,
    MAX_VECTOR_STEPS,
    MEMORY_ARMS,
    MEMORY_BUDGET,
    MEMORY_SCENARIOS,
    MIN_KERNEL_STEPS,
    MIN_VECTOR_STEPS,
)
from dzarm.eval.speed_suite import (
    SuiteResult,
    TrainingResult,
    TrainingSetup,
    load_average,
    machine_info,
    suite_config,
    time_test_suite,
    time_training,
)

if TYPE_CHECKING:
    from dzarm.eval.speed_against import OtherTree

__all__ = [
    "BYTES_PER_ARM",
    "DEFAULT_ARM_STEPS",
    "DEFAULT_OUT",
    "DEFAULT_REPEATS",
    "DEFAULT_RESETS",
    "DEFAULT_SIZES",
    "DEFAULT_STEPS",
    "DEFAULT_TRAIN_ROLLOUTS",
    "MAX_ARM_STEPS",
    "MAX_KERNEL_STEPS",
    "MAX_REPEATS",
    "MAX_SIZE",
    "MAX_SIZES",
    "MAX_STEPS",
    "MAX_VECTOR_STEPS",
    "MEMORY_BUDGET",
    "MIN_KERNEL_STEPS",
    "MIN_VECTOR_STEPS",
    "MemoryResult",
    "ResetResult",
    "SingleEnvResult",
    "SizeResult",
    "SpeedResult",
    "SuiteResult",
    "TrainingResult",
    "format_text",
    "measure",
    "plot_path",
    "speed",
]


def measure(
    *,
    steps: int = DEFAULT_STEPS,
    resets: int = DEFAULT_RESETS,
    sizes: Sequence[int] = DEFAULT_SIZES,
    arm_steps: int = DEFAULT_ARM_STEPS,
    repeats: int = DEFAULT_REPEATS,
    skip_suite: bool = False,
    training: TrainingSetup | None = None,
    train_rollouts: int = DEFAULT_TRAIN_ROLLOUTS,
    command: str = "dzarm speed",
    default_run: bool = False,
    progress: Callable[[str], object] | None = None,
    against: OtherTree | None = None,
) -> SpeedResult:
    """Run every measurement; ``progress`` is called with a label before each one.

    ``training`` builds the residual training model (skipped when None).
    """
    began, cpu_began = time.perf_counter(), time.process_time()

    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    from dzarm.eval.roofline import kernel_run

    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    result = SpeedResult(command, date, machine_info(), arm_steps, repeats, default_run=default_run)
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
        say(
            f"test suite: {len(scenarios)} scenarios x {len(seeds)} seeds x "
            f"{len(controllers)} controllers, evaluate() x {repeats} untraced, then traced "
            "and per scenario"
        )
        result.suite = time_test_suite(repeats=repeats)
    if training is not None:
        say(f"residual training loop: 1 warm-up + {train_rollouts} timed PPO rollout(s)")
        model, hold = training()
        result.training = time_training(model, hold, train_rollouts)
    if against is not None:
        say(f"side by side with {against.revision}: closed loop and test suite, in turns")
        result.against = against.compare(sizes, arm_steps, repeats, suite=not skip_suite)
    result.seconds = time.perf_counter() - began
    result.cpu_seconds = time.process_time() - cpu_began
    result.machine["load_end"] = load_average()
    return result


def plan_size(sizes: Sequence[int], skip_suite: bool, train: bool) -> int:
    """How many progress labels :func:`measure` gives for these settings."""
    return 3 + len(sizes) + len(MEMORY_SCENARIOS) + (not skip_suite) + train


def speed(
    *,
    out: Path = DEFAULT_OUT,
    command: str = "dzarm speed",
    skip_suite: bool = False,
    training: TrainingSetup | None = None,
    default_run: bool = False,
    against: str | None = None,
    **settings: Any,
) -> tuple[SpeedResult, list[Path]]:
    """Measure with a progress bar, write the markdown ``out`` and its plot; the result and files.

    ``settings`` are :func:`measure`'s (steps, resets, sizes, arm_steps, repeats,
    train_rollouts). ``against`` names a git revision to time side by side with this tree
    (:mod:`dzarm.eval.speed_against`).

    Raises:
        ValueError: An output path that cannot be written, or an unusable ``against``; one line,
            before any measurement.
        KeyboardInterrupt: :class:`dzarm.eval.comparison.OutputsInterrupted`, whose stage says
            whether the outputs were complete.
    """
    from dzarm.eval import files
    from dzarm.eval.comparison import OutputsInterrupted
    from dzarm.eval.progress import progress

    plot = plot_path(out)
    files.check_output_file(out, "--out")
    files.check_output_file(plot, "the plot beside --out")
    files.check_distinct(out.parent, {"the plot beside --out": plot, "--out": out})
    files.recover_staging(out.parent)
    other = None
    if against is not None:
        from dzarm.eval.speed_against import OtherTree

        other = OtherTree(against)  # checks the revision before any measurement
    total = plan_size(settings.get("sizes", DEFAULT_SIZES), skip_suite, training is not None)
    stage = StagedOutputs(out.parent)  # the markdown and its plot appear together
    try:
        with progress(total + (other is not None), "dzarm speed", unit="part") as bar:
            result = measure(
                skip_suite=skip_suite,
                training=training,
                command=command,
                default_run=default_run,
                progress=_stepper(bar),
                against=other,
                **settings,
            )
            bar.update(1)
        with stage:
            write_plot(result, stage.path(plot))
            write_text(stage.path(out), format_markdown(result, plot.name))
    except KeyboardInterrupt:
        raise OutputsInterrupted(stage) from None
    finally:
        if other is not None:
            other.close()
    return result, [out, plot]


def _stepper(bar: Any) -> Callable[[str], None]:
    """A progress callback that shows each label and counts the part before it as done."""
    first = True

    def step(label: str) -> None:
        nonlocal first
        bar.set_postfix(now=label)
        if not first:
            bar.update(1)
        first = False

    return step
