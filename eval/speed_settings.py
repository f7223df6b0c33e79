"""The settings and targets of ``dzarm speed``: defaults, limits of its flags, and the goals.

Plain constants, so that the command line's parser reads them without importing numpy or numba.
"""

from __future__ import annotations

from pathlib import Path

# gymnasium, numpy, numba and matplotlib are imported where used, so that `dzarm --help` and
# the CLI's parser (which reads the defaults below) stay fast.

ARM_ID = "dzarm/DeadZoneArm-v1"
ACROBOT_ID = "Acrobot-v1"
DEFAULT_OUT = Path("results/SPEED.md")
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
"""The test suite's wall time with the earlier harness, one small batch per scenario and
controller (150 episodes x 20,000 steps), measured in one quiet run on this 2-vCPU machine.
That path is gone; the same-run comparison, one batch per scenario with today's simulator, is
reported beside it but is not the target."""
TARGET_RUN_SECONDS = 120.0
"""Wall time of the whole default ``dzarm speed`` run, at most."""
