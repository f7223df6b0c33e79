"""The compiled step and episode start of :class:`dzarm.envs.batch.ArmBatch`.

``step_kernel`` advances N independent arms by one control period: sensor noise, the actuator
chain (saturation, dead-zone eq. 10, any registered element: :mod:`dzarm.envs.elements`),
disturbance, RK4 under zero-order hold, the reference (eq. 49 or another of the family of
docs/model.md §2), the observation, the reward and the divergence test. It calls the
element-wise formulas of :mod:`dzarm.envs.dynamics`, so there is a single implementation of
the physics. Its arguments come grouped (:meth:`ArmBatch.kernel_arguments`):
``step_kernel(arms, action, arm, plant, setup, out, twins)`` with :class:`ArmState`, the plant
rows (:attr:`PlantBatch.packed`, laid out by :mod:`dzarm.envs.parts`), :class:`StepSetup`,
:class:`StepOutputs` and :class:`Twins`.

The step is compiled per actuator chain (:func:`chain_kernel`); ``start_kernel`` writes an
episode's plant row from its draw vector by the schema's map, the same for every chain.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, NamedTuple

import numba
import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from dzarm.envs import dynamics
from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel
from dzarm.envs.dynamics import (
    SINE_REFERENCE,
    TRAJECTORY_WIDTH,
    cached_trig_terms,
    disturbance_terms,
    rk4_terms,
    rk4_trig_terms,
    tip_terms,
    tip_trig_terms,
    trajectory_scale_terms,
    trajectory_terms,
)
from dzarm.envs.elements.chain import actuate_function, freeze
from dzarm.envs.observation import DDTHETA_D, DTHETA, DTHETA_D, THETA, THETA_D
from dzarm.envs.parts import (
    A_L2,
    A_P,
    BETA,
    DECAY,
    DISTURBANCE_COLUMNS,
    LENGTHS,
    NOISE_STD,
    PHASE_L2,
    PHASE_P,
    REFERENCE_KIND,
    REFERENCE_SCALE,
    TRAJECTORY,
    W_L2,
    W_P,
    plant_layout,
)

IntArray = NDArray[np.int64]

THETA_BOUND = 2.0 * np.pi
"""|theta_i| above this [rad] counts as divergence (every registered reference stays within
1.8 rad: tests/test_references.py)."""
DTHETA_BOUND = 50.0
"""|dtheta_i| above this [rad/s] counts as divergence (eq. 49 peaks at 7.2 rad/s, the other
registered references below it)."""
NOISE_BLOCK = 256
"""Sensor-noise draws are made in blocks of this many steps per arm (one RNG call per block)."""


def step_part(function: Any) -> Any:
    """A part of the step, inlined into it by numba (then as fast as one body).

    A new ``register_jitable(inline=...)`` per function: it pops ``inline`` from its options,
    so a shared one inlines only the first function it decorates.
    """
    return register_jitable(inline="always")(function)


class ArmState(NamedTuple):
    """What the step advances, per arm (leading N axis).

    ``state`` (N, 4) [theta1, theta2, dtheta1, dtheta2]; ``t`` (N,) [s]; ``trig`` (N, 3) the
    cache ``[theta2, cos theta2, sin theta2]`` of the last tip for the next step's first RK4
    stage (keyed by the value of theta2, so a state written elsewhere just misses it);
    ``noise`` (N, 4) the step's sensor noise; ``cursor`` (N,) each arm's next row of its
    standard normals ``blocks`` (N, NOISE_BLOCK, 4).
    """

    state: FloatArray
    t: FloatArray
    trig: FloatArray
    noise: FloatArray
    cursor: IntArray
    blocks: FloatArray


class StepSetup(NamedTuple):
    """The batch's constants.

    The control period [s], the RK4 substeps, whether to compute the tips, and the reward's
    weights (:class:`~dzarm.envs.reward.RewardParams`).
    """

    dt: float
    substeps: int
    tips: bool
    inverse_squares: FloatArray
    torque_scale: float
    torque_weight: float


class StepOutputs(NamedTuple):
    """What a step writes per arm.

    ``commanded`` (the saturation's output) and ``applied`` (the chain's) torques (N, 2),
    ``obs`` (N, 10), ``tip`` and ``ref_tip`` (N, 2) [m] (only with ``tips``), ``reward`` (N,)
    and ``diverged`` (N,) bool.
    """

    commanded: FloatArray
    applied: FloatArray
    obs: FloatArray
    tip: FloatArray
    ref_tip: FloatArray
    reward: FloatArray
    diverged: NDArray[np.bool_]


class Twins(NamedTuple):
    """Arms whose time-only terms are equal share them (see :func:`twin_link`).

    ``twin`` (N,) each arm's earlier arm to copy from (-1: none); ``links`` (N, LINK_WIDTH)
    int64 what is known of each pair; ``shared`` (N, SHARED_WIDTH) each arm's terms of this
    step; ``bits`` the plant rows as int64 (bit-for-bit comparisons); ``sweep`` (1,) int64 the
    count of step calls (the step adds one).
    """

    twin: IntArray
    links: IntArray
    shared: FloatArray
    bits: IntArray
    sweep: IntArray


LINK_STAMP, LINK_EPISODE, LINK_SEEN, LINK_FLAGS, LINK_WIDTH = 0, 1, 2, 3, 4
"""Columns of :attr:`Twins.links`: the step call each arm was last stepped in, its episode
count (a reset adds one), the twin's episode count when :data:`LINK_FLAGS` were found, and
those flags (``SAME_*``; -1: unknown)."""
SAME_DISTURBANCE, SAME_REFERENCE, SAME_LENGTHS = 1, 2, 4
"""Bits of an arm's link flags: its plant columns that the step reads for d(t), the reference
and the reference tip are bit-for-bit its twin's (:func:`twin_flags`)."""
UNKNOWN_LINK = -1
SHARED_T, SHARED_D, SHARED_REF, SHARED_WIDTH = 0, 1, 3, 9
"""Columns of :attr:`Twins.shared`: the step's start time, d(t) of each joint, then (theta_d,
dtheta_d, ddtheta_d) of each joint."""


@register_jitable
def observe_reference(i, t, plant, obs):
    """Fill arm i's theta_d, dtheta_d and ddtheta_d at its time ``t[i]``."""
    kind = plant[i, REFERENCE_KIND]
    if kind == SINE_REFERENCE:
        w = plant[i, REFERENCE_SCALE + 2]
        sin, cos = np.sin(w * t[i]), np.cos(w * t[i])  # eq. 49, shared by both joints
        for j in range(2):
            a = plant[i, REFERENCE_SCALE + j]  # the products of reference_terms, in its order
            qd, dqd, ddqd = a * sin, a * w * cos, -a * w * w * sin
            obs[i, THETA_D + j], obs[i, DTHETA_D + j], obs[i, DDTHETA_D + j] = qd, dqd, ddqd
    else:  # the rest of the family (docs/model.md §2)
        row = plant[i, TRAJECTORY : TRAJECTORY + TRAJECTORY_WIDTH]
        for j in range(2):
            qd, dqd, ddqd = trajectory_terms(kind, t[i], row, j)
            obs[i, THETA_D + j], obs[i, DTHETA_D + j], obs[i, DDTHETA_D + j] = qd, dqd, ddqd


@register_jitable
def observe_state(i, state, noise, obs):
    """Fill arm i's measured theta and dtheta (its true state plus its noise sample)."""
    for j in range(2):
        obs[i, THETA + j] = state[i, j] + noise[i, j]
        obs[i, DTHETA + j] = state[i, 2 + j] + noise[i, 2 + j]


@register_jitable
def reference_tip_arm(i, obs, plant, ref_tip):
    """Arm i's reference tip [m], from the theta_d of its observation."""
    ref_tip[i, 0], ref_tip[i, 1] = tip_terms(
        obs[i, THETA_D], obs[i, THETA_D + 1], plant[i, LENGTHS], plant[i, LENGTHS + 1]
    )


@register_jitable
def same_columns(bits, i, p, start, stop):
    """Arms i and p have bit-for-bit equal plant columns [start, stop) (``bits``: int64 view)."""
    for c in range(start, stop):
        if bits[i, c] != bits[p, c]:
            return False
    return True


@register_jitable
def twin_flags(bits, plant, i, p):
    """The ``SAME_*`` bits of arms i and p: which of their time-only terms are equal.

    The reference compares its kind, then a sine's scale row or another kind's parameter row.
    """
    flags = 0
    if same_columns(bits, i, p, DISTURBANCE_COLUMNS, DISTURBANCE_COLUMNS + 12):
        flags |= SAME_DISTURBANCE
    if bits[i, REFERENCE_KIND] == bits[p, REFERENCE_KIND]:
        if plant[i, REFERENCE_KIND] == SINE_REFERENCE:
            same = same_columns(bits, i, p, REFERENCE_SCALE, REFERENCE_SCALE + 3)
        else:
            same = same_columns(bits, i, p, TRAJECTORY, TRAJECTORY + TRAJECTORY_WIDTH)
        if same:
            flags |= SAME_REFERENCE
    if same_columns(bits, i, p, LENGTHS, LENGTHS + 2):
        flags |= SAME_LENGTHS
    return flags


@step_part
def twin_link(i, t, plant, twin, links, shared, bits, sweep):
    """Which time-only terms arm i copies from its twin p on this step: (flags, p).

    Arm i may copy, from ``twin[i]`` = p (an earlier arm, or -1), the disturbance d(t), the
    reference and the reference tip, if p was stepped by this call (its link stamp is this
    ``sweep``) from the same time and the plant columns those terms read are bit-for-bit
    equal. The copy is then exactly what arm i would compute: the harness points the arms of
    one episode under different controllers at each other, the vector env each arm at the one
    before it. Plant rows change only at a reset, so the columns are compared once per pair of
    episodes, not per step: the links keep the flags with the twin's episode count they hold
    for; a reset of arm i (:func:`start_kernel`) makes them unknown. Measured on the analytic
    test suite (``evaluate(..., traces=False)``): 1.4x faster with the sharing than without.
    """
    p = twin[i]
    flags = 0
    if p >= 0 and links[p, LINK_STAMP] == sweep and shared[p, SHARED_T] == t[i]:
        flags = links[i, LINK_FLAGS]
        if flags == UNKNOWN_LINK or links[i, LINK_SEEN] != links[p, LINK_EPISODE]:
            flags = twin_flags(bits, plant, i, p)
            links[i, LINK_FLAGS], links[i, LINK_SEEN] = flags, links[p, LINK_EPISODE]
    shared[i, SHARED_T], links[i, LINK_STAMP] = t[i], sweep
    return flags, p


@step_part
def sample_noise(i, plant, noise, cursor, blocks):
    """Arm i's sensor noise of this step: its next standard normals times its stds, or zeros.

    An arm with a nonzero std reads ``blocks[i, cursor[i]]`` and advances its cursor (the
    caller refills spent blocks first: :func:`noise_block_spent`).
    """
    std = plant[i, NOISE_STD : NOISE_STD + 4]
    if std[0] != 0.0 or std[1] != 0.0 or std[2] != 0.0 or std[3] != 0.0:
        c = cursor[i]
        for j in range(4):
            noise[i, j] = blocks[i, c, j] * std[j]
        cursor[i] = c + 1
    else:
        for j in range(4):
            noise[i, j] = 0.0


@step_part
def disturbed(i, j, plant):
    """Whether joint j of arm i has a disturbance (else d(t) is exactly 0 and not added)."""
    return plant[i, A_L2 + j] != 0.0 or plant[i, A_P + j] != 0.0


@step_part
def disturbance_arm(i, j, t, plant, shared, p, flags):
    """d(t) of joint j of arm i [N m], or its twin's copy; kept for arms that twin it."""
    if (flags & SAME_DISTURBANCE) != 0:
        dist = shared[p, SHARED_D + j]
    else:
        dist = disturbance_terms(
            t[i],
            plant[i, A_L2 + j],
            plant[i, PHASE_L2 + j],
            plant[i, W_L2],
            plant[i, DECAY],
            plant[i, A_P + j],
            plant[i, PHASE_P + j],
            plant[i, W_P],
        )
    shared[i, SHARED_D + j] = dist
    return dist


@step_part
def integrate(i, state, trig, plant, u1, u2, h, substeps):
    """RK4 of arm i over ``substeps`` steps of ``h`` under the held torques (u1, u2)."""
    q1, q2, dq1, dq2 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
    a1, a2, a3 = plant[i, BETA], plant[i, BETA + 1], plant[i, BETA + 2]
    cos2, sin2 = cached_trig_terms(trig, i, q2)
    q1, q2, dq1, dq2 = rk4_trig_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h, cos2, sin2)
    for _ in range(substeps - 1):
        q1, q2, dq1, dq2 = rk4_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h)
    state[i, 0], state[i, 1], state[i, 2], state[i, 3] = q1, q2, dq1, dq2


@step_part
def reference_arm(i, t, plant, obs, shared, p, flags):
    """Arm i's reference at its new time, or its twin's copy; kept for arms that twin it."""
    ref = SHARED_REF
    if (flags & SAME_REFERENCE) != 0:
        for j in range(2):
            obs[i, THETA_D + j] = shared[p, ref + 3 * j]
            obs[i, DTHETA_D + j] = shared[p, ref + 3 * j + 1]
            obs[i, DDTHETA_D + j] = shared[p, ref + 3 * j + 2]
    else:
        observe_reference(i, t, plant, obs)
    for j in range(2):
        shared[i, ref + 3 * j] = obs[i, THETA_D + j]
        shared[i, ref + 3 * j + 1] = obs[i, DTHETA_D + j]
        shared[i, ref + 3 * j + 2] = obs[i, DDTHETA_D + j]


@step_part
def tips_arm(i, state, trig, plant, obs, tip, ref_tip, p, flags):
    """Arm i's tip and reference tip [m]; fills the trig cache of theta2 for the next step."""
    q1, q2 = state[i, 0], state[i, 1]
    cos2, sin2 = np.cos(q2), np.sin(q2)
    trig[i, 0], trig[i, 1], trig[i, 2] = q2, cos2, sin2
    tip[i, 0], tip[i, 1] = tip_trig_terms(
        np.cos(q1), np.sin(q1), cos2, sin2, plant[i, LENGTHS], plant[i, LENGTHS + 1]
    )
    if (flags & SAME_REFERENCE) != 0 and (flags & SAME_LENGTHS) != 0:
        ref_tip[i, 0], ref_tip[i, 1] = ref_tip[p, 0], ref_tip[p, 1]
    else:
        reference_tip_arm(i, obs, plant, ref_tip)


@step_part
def reward_arm(i, state, obs, commanded, inverse_squares, torque_scale, torque_weight):
    """The reward of docs/model.md §7 for arm i (:class:`~dzarm.envs.batch.RewardParams`)."""
    e_sq = u_sq = 0.0
    for j in range(2):
        e = state[i, j] - obs[i, THETA_D + j]  # true error
        tn = commanded[i, j] / torque_scale
        e_sq += 0.5 * e * e
        u_sq += 0.5 * tn * tn
    tolerance = 0.0
    for k in range(inverse_squares.shape[0]):
        tolerance += 1.0 / (1.0 + e_sq * inverse_squares[k])
    r = tolerance / inverse_squares.shape[0] * (1.0 - torque_weight * min(u_sq, 1.0))
    return r if r >= 0.0 else 0.0  # a NaN state earns 0


@step_part
def diverged_arm(i, state):
    """Whether a joint angle or rate of arm i is beyond its bound or NaN."""
    bad = False
    for j in range(4):
        x = state[i, j]
        bound = THETA_BOUND if j < 2 else DTHETA_BOUND
        if not (abs(x) <= bound):  # also catches NaN
            bad = True
    return bad


def actuate(tau, i, j, plant):  # pragma: no cover
    """The actuator chain: replaced in each compiled copy of the step (:func:`chain_kernel`)."""
    raise RuntimeError("the step kernel is compiled per actuator chain: use chain_kernel")


def _step_arms(arms, action, arm, plant, setup, out, twins):
    """Advance the arms ``arms`` (int64 indices) by one control period ``dt``.

    Only the rows in ``arms`` are read or written, so the other arms are frozen. ``action``
    (N, 2) is the commanded torque before the chain; ``plant`` the plant rows (N, W); the
    groups are plain tuples in the order of :class:`ArmState`, :class:`StepSetup`,
    :class:`StepOutputs` and :class:`Twins`.
    """
    state, t, trig, noise, cursor, blocks = arm
    dt, substeps, tips, inverse_squares, torque_scale, torque_weight = setup
    commanded, applied, obs, tip, ref_tip, reward, diverged = out
    twin, links, shared, bits, sweeps = twins
    sweeps[0] += 1
    sweep = sweeps[0]
    h = dt / substeps
    for m in numba.prange(arms.shape[0]):
        i = arms[m]
        flags, p = twin_link(i, t, plant, twin, links, shared, bits, sweep)
        sample_noise(i, plant, noise, cursor, blocks)
        u1 = u2 = 0.0
        for j in range(2):
            commanded[i, j], applied[i, j] = actuate(action[i, j], i, j, plant)
            u = applied[i, j]
            if disturbed(i, j, plant):
                u += disturbance_arm(i, j, t, plant, shared, p, flags)
            if j == 0:
                u1 = u
            else:
                u2 = u
        integrate(i, state, trig, plant, u1, u2, h, substeps)
        t[i] += dt
        reference_arm(i, t, plant, obs, shared, p, flags)
        observe_state(i, state, noise, obs)
        if tips:
            tips_arm(i, state, trig, plant, obs, tip, ref_tip, p, flags)
        reward[i] = reward_arm(
            i, state, obs, commanded, inverse_squares, torque_scale, torque_weight
        )
        diverged[i] = diverged_arm(i, state)


def chain_kernel(function: Any, variant: str = "", **options: Any) -> Any:
    """``function`` compiled for the current actuator chain, cached on disk under its key.

    ``function`` is a module-level kernel that calls ``actuate`` (then it gets the chain's
    generated function, :func:`dzarm.envs.elements.chain.actuate_function`) or calls the step;
    its copy is named by the chain's key, so a process with another chain never loads this
    one's machine code. A compiled caller of the step must be compiled this way too (its cache
    would hold the step it was compiled with). The key also covers this module's and
    :mod:`dzarm.envs.dynamics`' sources: numba's cache of a caller keeps the step's machine code
    it was compiled with, whatever the step's source became (a stale harness loop ran 15%
    slower). Freezes the chain.
    """
    key = _step_key()
    name = f"{variant}_{key}" if variant else key
    calls_chain = "actuate" in function.__code__.co_names
    namespace = {"actuate": actuate_function(plant_layout())} if calls_chain else None
    return kernel(name, namespace, **options)(function)


def _step_key() -> str:
    """The chain's key and a hash of the step's sources (this module, the dynamics)."""
    digest = hashlib.sha1(freeze().encode())
    for module in (__file__, dynamics.__file__):
        digest.update(Path(module).read_bytes())
    return digest.hexdigest()[:10]


class LazyChainKernel:
    """A kernel compiled by :func:`chain_kernel` at its first call, not at import.

    For module-level kernels, called from Python, that inline the step: importing their module
    leaves the chain open, so a user's element registered after ``import dzarm`` still counts.
    ``before`` runs once before the kernel is built (e.g. to bind the step it calls).
    """

    def __init__(self, function: Any, before: Any = None, **options: Any) -> None:
        self.function, self.before, self.options = function, before, options
        self.__doc__, self.__name__ = function.__doc__, function.__name__
        self._kernel: Any = None

    @property
    def compiled(self) -> Any:
        """The numba dispatcher (built, and the chain frozen, on first use)."""
        if self._kernel is None:
            if self.before is not None:
                self.before()
            self._kernel = chain_kernel(self.function, **self.options)
        return self._kernel

    def __call__(self, *args: Any) -> Any:
        """Run the kernel (building it first, once)."""
        return self.compiled(*args)


SERIAL_STEP = LazyChainKernel(_step_arms, error_model="numpy", _nrt=False)
"""The serial step. error_model="numpy": a division by zero gives inf / NaN (the divergence
check flags it), not an exception, and drops a branch per division (8% faster here). _nrt=False,
parts inlined (:data:`step_part`): no allocation, no reference counts; with them, or with its
parts called, it was 2.2x and 1.2x slower at N = 1024 on ``paper`` (325, 173 us against 140)."""
PARALLEL_STEP = LazyChainKernel(_step_arms, variant="parallel", parallel=True, error_model="numpy")
"""The same step over the machine's cores, for large batches."""


def step_kernels() -> tuple[Any, Any]:
    """The (serial, parallel) step dispatchers of the chain, built at first use."""
    return SERIAL_STEP.compiled, PARALLEL_STEP.compiled


@register_jitable
def start_reference(i, v, options, choice, blocks, plant):
    """Write episode ``v``'s reference into arm i's plant row.

    That is the option its choice uniform ``v[choice]`` picks (``options`` (K, 2): each
    option's [threshold, kind]): the option's kind, its parameter row from ``v`` (option o's at
    ``blocks + o * TRAJECTORY_WIDTH``) and its scale row
    (:func:`dzarm.envs.dynamics.trajectory_scale_terms`).
    """
    count = options.shape[0]
    option = 0
    while option < count - 1 and not v[choice] < options[option, 0]:
        option += 1
    kind = options[option, 1]
    start = blocks + option * TRAJECTORY_WIDTH
    plant[i, REFERENCE_KIND] = kind
    for c in range(TRAJECTORY_WIDTH):
        plant[i, TRAJECTORY + c] = v[start + c]
    row = plant[i, TRAJECTORY : TRAJECTORY + TRAJECTORY_WIDTH]
    a1, a2, w = trajectory_scale_terms(kind, row)
    plant[i, REFERENCE_SCALE], plant[i, REFERENCE_SCALE + 1] = a1, a2
    plant[i, REFERENCE_SCALE + 2] = w


@register_jitable
def start_plant(i, v, beta, nominal, slot, scaled, plant):
    """Arm i's plant row from episode ``v``, then its beta.

    Per column fixed, nominal x scale, or drawn (:class:`~dzarm.envs.schema.EpisodeMap`).
    """
    for c in range(plant.shape[1]):
        k = slot[c]
        if k < 0:
            plant[i, c] = nominal[c]
        elif scaled[c] != 0:
            plant[i, c] = nominal[c] * v[k]
        else:
            plant[i, c] = v[k]
    for c in range(3):
        plant[i, BETA + c] = beta[c]


@register_jitable
def start_state(i, v, offsets, drawn, rest_start, start, plant, state):
    """Arm i's initial state before an override: its reference's start plus the offsets.

    A drawn reference starts at theta_d(0), dtheta_d(0) (0 for a ``rest_start``); a fixed
    one at ``start``, computed once. The offsets are ``v[offsets : offsets + 4]``.
    """
    if drawn:
        row = plant[i, TRAJECTORY : TRAJECTORY + TRAJECTORY_WIDTH]
        for j in range(2):
            qd, dqd, _ = trajectory_terms(plant[i, REFERENCE_KIND], 0.0, row, j)
            if rest_start:
                dqd = 0.0
            state[i, j] = qd + v[offsets + j]
            state[i, 2 + j] = dqd + v[offsets + 2 + j]
    else:
        for c in range(4):
            state[i, c] = start[c] + v[offsets + c]


@kernel()
def start_kernel(i, v, beta, plan, x0, override, noisy, arm, plant, out, links):
    """Write episode ``v`` (an :class:`~dzarm.envs.sampling.EpisodeSampler` vector) into arm i.

    ``plan`` is the sampler's :class:`~dzarm.envs.sampling.StartPlan`; ``beta`` the episode's
    true base parameters; ``x0`` replaces the drawn initial state when ``override``. When
    ``noisy``, the arm's noise block already holds its first draws. Sets the plant row, the
    state, t = 0, zero torques, reward and flags, and observes the initial state. Counts the
    episode in ``links`` (:func:`twin_link`: arm i's own link is now unknown, and its
    followers see the new count). The groups are plain tuples, as for the step.
    """
    nominal, slot, scaled, options, start, choice, blocks, offsets, drawn, rest_start = plan
    state, t, _, noise, cursor, noise_blocks = arm
    commanded, applied, obs, tip, ref_tip, reward, diverged = out
    start_plant(i, v, beta, nominal, slot, scaled, plant)
    if drawn:
        start_reference(i, v, options, choice, blocks, plant)
    start_state(i, v, offsets, drawn, rest_start, start, plant, state)
    if override:
        for c in range(4):
            state[i, c] = x0[c]
    t[i] = 0.0
    for j in range(2):
        commanded[i, j] = applied[i, j] = 0.0
    reward[i] = 0.0
    diverged[i] = False
    cursor[i] = 0
    links[i, LINK_EPISODE] += 1
    links[i, LINK_FLAGS] = UNKNOWN_LINK
    for c in range(4):
        noise[i, c] = 0.0
    if noisy:
        for c in range(4):
            noise[i, c] = noise_blocks[i, 0, c] * plant[i, NOISE_STD + c]
        cursor[i] = 1
    observe_reference(i, t, plant, obs)
    observe_state(i, state, noise, obs)
    reference_tip_arm(i, obs, plant, ref_tip)
    tip[i, 0], tip[i, 1] = tip_terms(
        state[i, 0], state[i, 1], plant[i, LENGTHS], plant[i, LENGTHS + 1]
    )


@register_jitable
def noise_block_spent(i, cursor, plant):
    """Arm i has read the last of its noise block and is noisy: it needs a new block to step.

    Only noisy arms advance their cursor, but a cursor restored from an older state may be
    anyone's, so the arm's noise std is checked too.
    """
    if cursor[i] < NOISE_BLOCK:
        return False
    for c in range(4):
        if plant[i, NOISE_STD + c] != 0.0:
            return True
    return False
