"""The batched simulator shared by the single env, the vector env and the harness.

``step_kernel`` advances N independent arms by one control period: saturation, dead-zone
(eq. 10), disturbance, RK4 under zero-order hold, the reference (eq. 49 or another of the
family of docs/model.md §2), the observation,
the reward and the divergence test. It is compiled once with numba and calls the element-wise
formulas of :mod:`dzarm.envs.dynamics`, so there is a single implementation of the physics.

:class:`PlantBatch` packs the per-arm episode constants into contiguous arrays;
:class:`ArmBatch` owns N episodes (state, random generators, noise) and steps them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numba.extending import register_jitable
from numpy.typing import NDArray

from dzarm.envs.compiled import kernel
from dzarm.envs.dynamics import (
    SINE_REFERENCE,
    TRAJECTORY_WIDTH,
    cached_trig_terms,
    dead_zone_terms,
    disturbance_terms,
    rk4_terms,
    rk4_trig_terms,
    tip_terms,
    tip_trig_terms,
    trajectory_scale_terms,
    trajectory_terms,
)
from dzarm.envs.observation import DDTHETA_D, DTHETA, DTHETA_D, OBS_DIM, THETA, THETA_D
from dzarm.envs.params import TrackedReference, Truth
from dzarm.envs.scenarios import (
    DTHETA_OFF,
    NOISE_SCALE,
    REFERENCE_BLOCKS,
    REFERENCE_CHOICE,
    THETA_OFF,
    EpisodeSampler,
    EpisodeSpec,
    Scenario,
)
from dzarm.envs.validation import brief, integer, real_number, seed_list

FloatArray = NDArray[np.float64]

THETA_BOUND = 2.0 * np.pi
"""|theta_i| above this [rad] counts as divergence (every registered reference stays within
1.8 rad: tests/test_references.py)."""
DTHETA_BOUND = 50.0
"""|dtheta_i| above this [rad/s] counts as divergence (eq. 49 peaks at 7.2 rad/s, the other
registered references below it)."""
MAX_ARMS = 2**18
"""Most arms of one batch (``num_envs``): 262,144. Peak memory per arm, measured at N = 65,536
after a reset and a step: 3.4 kB for ``DeadZoneArm-v1``'s vector env, 14 kB for the Track
task's (3.7 GB at this limit)."""
LOST_TRACKING = 0.5
"""A true joint error |theta_j - theta_d_j| above this [rad], on either joint at a control
step, is lost tracking: the task envs (the residual env, the Track task) end the episode there
(terminated). Far below divergence (2 pi rad), far above any error a working controller
makes (about 1 mrad on ``paper``); the reward there is below 0.02 a step (docs/model.md §7)."""


@dataclass(frozen=True)
class RewardParams:
    """The per-control-step tracking reward, in [0, 1] (docs/model.md §7).

    ``r = mean_k 1 / (1 + e^2 / s_k^2) * (1 - torque_weight * min(1, u^2))`` with
    ``e^2 = (e1^2 + e2^2) / 2`` the mean squared true joint error, ``s_k`` the
    ``error_scales`` and ``u^2 = (tau1^2 + tau2^2) / (2 torque_scale^2)`` of the commanded
    torque. One Cauchy tolerance per decade of error, so the reward moves by about 1 /
    len(error_scales) per decade, from far off the reference (0.3 rad: 0.025) down to
    sub-milliradian errors (1 mrad: 0.63, 0.1 mrad: 0.87). It is never negative, so no
    episode scores more by ending early: a crash earns 0 for every step it skips.

    Attributes:
        error_scales: Joint errors at which each tolerance halves [rad], each > 0.
        torque_scale: Torque normaliser [N m], > 0 (the Track task's actuator limit).
        torque_weight: Weight of the torque factor, in [0, 1].
    """

    error_scales: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1)
    torque_scale: float = 20.0
    torque_weight: float = 0.1

    def __post_init__(self) -> None:
        scales = self.error_scales
        if not isinstance(scales, (tuple, list)) or not 1 <= len(scales) <= 8:
            raise ValueError(
                f"RewardParams.error_scales must be 1 to 8 errors [rad], got {brief(scales)}"
            )
        value = tuple(real_number("RewardParams.error_scales", s, positive=True) for s in scales)
        object.__setattr__(self, "error_scales", value)
        torque = real_number("RewardParams.torque_scale", self.torque_scale, positive=True)
        object.__setattr__(self, "torque_scale", torque)
        weight = real_number("RewardParams.torque_weight", self.torque_weight)
        if not 0.0 <= weight <= 1.0:
            raise ValueError(
                f"RewardParams.torque_weight must be in [0, 1], got {brief(self.torque_weight)}"
            )
        object.__setattr__(self, "torque_weight", weight)

    @property
    def inverse_squares(self) -> FloatArray:
        """``1 / s_k^2`` for the kernel."""
        return np.array([1.0 / s**2 for s in self.error_scales])


# Columns of PlantBatch.packed: one row of per-arm episode constants (the kernels read these).
BETA, LENGTHS, DEADZONE, DISTURBANCE, REFERENCE, TORQUE_LIMIT, NOISE_STD = 0, 3, 5, 13, 25, 28, 30
REFERENCE_KIND, TRAJECTORY = 34, 35
PLANT_WIDTH = TRAJECTORY + TRAJECTORY_WIDTH
_PLANT_COLUMNS = {"beta": (BETA, (3,)), "lengths": (LENGTHS, (2,)),
                  "deadzone": (DEADZONE, (4, 2)), "disturbance": (DISTURBANCE, (4, 3)),
                  "reference": (REFERENCE, (3,)), "torque_limit": (TORQUE_LIMIT, (2,)),
                  "noise_std": (NOISE_STD, (4,)), "reference_kind": (REFERENCE_KIND, ()),
                  "trajectory": (TRAJECTORY, (TRAJECTORY_WIDTH,))}  # fmt: skip


@dataclass
class PlantBatch:
    """Per-arm constants of N episodes, with a leading N axis.

    The fields are views into one contiguous (N, 55) float64 array, :attr:`packed` (arm i's
    constants are its row i, columns :data:`BETA` ... :data:`TRAJECTORY`), which is what the
    kernels read and what a reset writes in one go. Arrays given to the constructor are
    copied in.

    Attributes:
        beta: True base parameters, (N, 3) [kg m^2].
        lengths: Link lengths, (N, 2) [m].
        deadzone: Packed dead-zones (rows b_r, b_l, mu_r, mu_l), (N, 4, 2).
        disturbance: Packed disturbances (see ``Disturbance.as_array``), (N, 4, 3).
        reference: The reference's scale row, (N, 3): [A1, A2, w], eq. 49's amplitudes and
            frequency, else a bound on |theta_d_j| and a characteristic angular frequency
            (:func:`dzarm.envs.dynamics.trajectory_scale_terms`); what controllers are given.
        torque_limit: Saturation per joint, (N, 2) [N m].
        noise_std: Measurement noise std, (N, 4): [theta1, theta2, dtheta1, dtheta2].
        reference_kind: The reference's kind (:data:`dzarm.envs.dynamics.SINE_REFERENCE`, ...),
            (N,).
        trajectory: The reference's parameter row (its ``as_row()``), (N, TRAJECTORY_WIDTH).
    """

    beta: FloatArray
    lengths: FloatArray
    deadzone: FloatArray
    disturbance: FloatArray
    reference: FloatArray
    torque_limit: FloatArray
    noise_std: FloatArray
    reference_kind: FloatArray
    trajectory: FloatArray

    def __post_init__(self) -> None:
        values = {name: getattr(self, name) for name in _PLANT_COLUMNS}
        self._bind(np.zeros((len(self.beta), PLANT_WIDTH)))
        for name, value in values.items():
            getattr(self, name)[...] = value

    @staticmethod
    def columns(name: str) -> slice:
        """The columns of :attr:`packed` that hold field ``name`` (a ValueError if none)."""
        if name not in _PLANT_COLUMNS:
            raise ValueError(f"no plant field {name!r}; the fields are {', '.join(_PLANT_COLUMNS)}")
        start, shape = _PLANT_COLUMNS[name]
        return slice(start, start + int(np.prod(shape)))

    def _bind(self, packed: FloatArray, locked: bool = False) -> None:
        """Make every field a view of ``packed``, and :attr:`bits` its int64 view."""
        self.packed = packed
        self.locked = locked
        n = len(packed)
        for name, (_, shape) in _PLANT_COLUMNS.items():
            view = packed[:, self.columns(name)].reshape(n, *shape)
            assert np.shares_memory(view, packed)
            view.flags.writeable = not locked
            setattr(self, name, view)
        self.bits = packed.view(np.int64)
        """The same memory as int64: bit-for-bit comparisons of rows (the step's twins)."""

    def lock(self) -> None:
        """Make the fields read-only: the rows are then written by the owner's kernels only.

        :class:`ArmBatch` locks its plant: a reset writes a row (:func:`start_kernel`), and the
        step relies on rows changing only then. Writing a field raises numpy's
        ``ValueError: assignment destination is read-only``.
        """
        self._bind(self.packed, locked=True)

    # A copy (copy.deepcopy, pickle) would copy each view on its own: keep the one array.
    def __getstate__(self) -> dict[str, Any]:
        return {"packed": self.packed, "locked": self.locked}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._bind(state["packed"], state.get("locked", False))

    @classmethod
    def empty(cls, n: int) -> PlantBatch:
        """Allocate a batch of ``n`` arms (values to be set with :meth:`set`)."""
        return cls(
            beta=np.zeros((n, 3)), lengths=np.zeros((n, 2)), deadzone=np.zeros((n, 4, 2)),
            disturbance=np.zeros((n, 4, 3)), reference=np.zeros((n, 3)),
            torque_limit=np.zeros((n, 2)), noise_std=np.zeros((n, 4)),
            reference_kind=np.zeros(n), trajectory=np.zeros((n, TRAJECTORY_WIDTH)),
        )  # fmt: skip

    def set(
        self,
        i: int,
        truth: Truth,
        reference: TrackedReference,
        torque_limit: Sequence[float],
        noise_std: Sequence[float],
    ) -> None:
        """Write arm ``i``'s episode constants in place."""
        self.beta[i] = truth.beta
        self.lengths[i] = truth.arm.lengths
        self.deadzone[i] = truth.deadzone.as_array()
        self.disturbance[i] = truth.disturbance.as_array()
        self.reference_kind[i] = reference.kind
        self.trajectory[i] = reference.as_row()
        self.reference[i] = reference.scale
        self.torque_limit[i] = torque_limit
        self.noise_std[i] = noise_std


@register_jitable
def observe_reference(i, t, plant, obs):
    """Fill arm i's theta_d, dtheta_d and ddtheta_d at its time ``t[i]``."""
    kind = plant[i, REFERENCE_KIND]
    if kind == SINE_REFERENCE:
        w = plant[i, REFERENCE + 2]
        sin, cos = np.sin(w * t[i]), np.cos(w * t[i])  # eq. 49, shared by both joints
        for j in range(2):
            a = plant[i, REFERENCE + j]  # the products of reference_terms, in its order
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
def observe_arm(i, state, t, plant, noise, obs):
    """Fill arm i's observation (layout of :mod:`dzarm.envs.observation`)."""
    observe_reference(i, t, plant, obs)
    observe_state(i, state, noise, obs)


@register_jitable
def same_columns(bits, i, p, start, stop):
    """Arms i and p have bit-for-bit equal plant columns [start, stop) (``bits``: int64 view)."""
    for c in range(start, stop):
        if bits[i, c] != bits[p, c]:
            return False
    return True


@register_jitable
def same_reference(bits, plant, i, p):
    """Arms i and p have bit-for-bit the reference :func:`observe_reference` reads.

    Its kind, then a sine's scale row or another kind's parameter row: a sine arm's unread
    trajectory row is not compared, and its memory not touched.
    """
    if bits[i, REFERENCE_KIND] != bits[p, REFERENCE_KIND]:
        return False
    if plant[i, REFERENCE_KIND] == SINE_REFERENCE:
        return same_columns(bits, i, p, REFERENCE, REFERENCE + 3)
    return same_columns(bits, i, p, TRAJECTORY, PLANT_WIDTH)


LINK_STAMP, LINK_EPISODE, LINK_SEEN, LINK_FLAGS, LINK_WIDTH = 0, 1, 2, 3, 4
"""Columns of :class:`ArmBatch`'s (N, LINK_WIDTH) int64 record of each arm's link to its twin:
the step kernel call it was last stepped in, its episode count (a reset adds one), the twin's
episode count when :data:`LINK_FLAGS` were found, and those flags (``SAME_*``; -1: unknown)."""
SAME_DISTURBANCE, SAME_REFERENCE, SAME_LENGTHS = 1, 2, 4
"""Bits of an arm's link flags: its plant columns that :func:`_step_arms` reads for d(t), the
reference and the reference tip are bit-for-bit its twin's (:func:`twin_flags`)."""
UNKNOWN_LINK = -1


@register_jitable
def twin_flags(bits, plant, i, p):
    """The ``SAME_*`` bits of arms i and p: which of their time-only terms are equal."""
    flags = 0
    if same_columns(bits, i, p, DISTURBANCE, DISTURBANCE + 12):
        flags |= SAME_DISTURBANCE
    if same_reference(bits, plant, i, p):
        flags |= SAME_REFERENCE
    if same_columns(bits, i, p, LENGTHS, LENGTHS + 2):
        flags |= SAME_LENGTHS
    return flags


SHARED_T, SHARED_D, SHARED_REF, SHARED_WIDTH = 0, 1, 3, 9
"""Columns of :class:`ArmBatch`'s scratch of each arm's time-only terms, which its twin may
reuse (see :func:`_step_arms`): the step's start time, d(t) of each joint, then (theta_d,
dtheta_d, ddtheta_d) of each joint."""


@register_jitable
def reference_tip_arm(i, obs, plant, ref_tip):
    """Arm i's reference tip [m], from the theta_d of its observation."""
    ref_tip[i, 0], ref_tip[i, 1] = tip_terms(
        obs[i, THETA_D], obs[i, THETA_D + 1], plant[i, LENGTHS], plant[i, LENGTHS + 1]
    )


def _step_arms(
    arms, action, sweep, state, t, plant, blocks, cursor, noise, dt, substeps, inverse_squares,
    torque_scale, torque_weight, commanded, applied, obs, tips, tip, ref_tip, trig, reward,
    diverged, twin, bits, links, shared,
):  # fmt: skip
    """Advance the arms ``arms`` (int64 indices) by one control period ``dt``.

    Arrays have a leading N axis; only the rows in ``arms`` are read or written, so the other
    arms are frozen. ``state`` (N, 4) and ``t`` (N,) are updated in place. ``action`` (N, 2)
    is the commanded torque; ``plant`` is :attr:`PlantBatch.packed` (N, 34). Sensor noise: an
    arm with a nonzero noise std reads its standard normals ``blocks[i, cursor[i]]``
    (N, NOISE_BLOCK, 4), scaled into ``noise``, and advances its ``cursor`` (the caller
    refills used-up blocks first); the others get zeros. Outputs:
    ``commanded`` (saturated torque), ``applied`` (after the dead-zone), ``obs`` (N, 10),
    ``tip`` and ``ref_tip`` (N, 2) [m] (only if ``tips``), ``reward`` (N,), ``diverged`` (N,)
    bool. ``trig`` (N, 3) caches ``[theta2, cos theta2, sin theta2]`` of the state from the
    tip for the next step's first RK4 stage; it is keyed by the value of theta2, so a state
    written elsewhere (a reset) just misses it.

    Time-only terms are computed once per group of arms that share them. Arm i may copy, from
    its ``twin[i]`` = p (an earlier arm, or -1), the disturbance d(t), the reference and the
    reference tip, if p was stepped by this call (its ``links[p, LINK_STAMP] == sweep``) from
    the same time and the plant columns those terms read are bit-for-bit equal (``bits``, an
    int64 view of ``plant``). The copy is then exactly what arm i would compute: the harness
    points the arms of one episode under different controllers at each other, the vector env
    each arm at the one before it (arms of a scenario that fixes its draws, in lockstep).
    ``shared`` (N, SHARED_WIDTH) holds each arm's terms of this call. Plant rows change only at
    a reset, so the columns are compared once per pair of episodes, not per step: ``links``
    (N, LINK_WIDTH) keeps the result (:data:`LINK_FLAGS`) with the twin's episode count it
    holds for; a reset of arm i (:func:`start_kernel`) makes it unknown.
    """
    h = dt / substeps
    for m in numba.prange(arms.shape[0]):
        i = arms[m]
        p = twin[i]
        flags = 0  # what arm i takes from p on this step (SAME_* bits)
        if p >= 0 and links[p, LINK_STAMP] == sweep and shared[p, SHARED_T] == t[i]:
            flags = links[i, LINK_FLAGS]
            if flags == UNKNOWN_LINK or links[i, LINK_SEEN] != links[p, LINK_EPISODE]:
                flags = twin_flags(bits, plant, i, p)
                links[i, LINK_FLAGS], links[i, LINK_SEEN] = flags, links[p, LINK_EPISODE]
        share_d = (flags & SAME_DISTURBANCE) != 0
        share_r = (flags & SAME_REFERENCE) != 0
        shared[i, SHARED_T], links[i, LINK_STAMP] = t[i], sweep
        std = plant[i, NOISE_STD : NOISE_STD + 4]
        if std[0] != 0.0 or std[1] != 0.0 or std[2] != 0.0 or std[3] != 0.0:
            c = cursor[i]
            for j in range(4):
                noise[i, j] = blocks[i, c, j] * std[j]
            cursor[i] = c + 1
        else:
            for j in range(4):
                noise[i, j] = 0.0
        u1 = u2 = 0.0
        dz, d = DEADZONE, DISTURBANCE  # (4, 2) and (4, 3) blocks, row-major
        for j in range(2):
            limit = plant[i, TORQUE_LIMIT + j]
            tau = min(max(action[i, j], -limit), limit)
            commanded[i, j] = tau
            applied[i, j] = dead_zone_terms(
                tau, plant[i, dz + j], plant[i, dz + 2 + j], plant[i, dz + 4 + j],
                plant[i, dz + 6 + j],
            )  # fmt: skip
            u = applied[i, j]
            if plant[i, d + j] != 0.0 or plant[i, d + 6 + j] != 0.0:  # else d(t) is exactly 0
                if share_d:
                    dist = shared[p, SHARED_D + j]
                else:
                    dist = disturbance_terms(
                        t[i], plant[i, d + j], plant[i, d + 3 + j], plant[i, d + 2],
                        plant[i, d + 5], plant[i, d + 6 + j], plant[i, d + 9 + j], plant[i, d + 8],
                    )  # fmt: skip
                shared[i, SHARED_D + j] = dist
                u += dist
            if j == 0:
                u1 = u
            else:
                u2 = u
        q1, q2, dq1, dq2 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
        a1, a2, a3 = plant[i, BETA], plant[i, BETA + 1], plant[i, BETA + 2]
        cos2, sin2 = cached_trig_terms(trig, i, q2)
        q1, q2, dq1, dq2 = rk4_trig_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h, cos2, sin2)
        for _ in range(substeps - 1):
            q1, q2, dq1, dq2 = rk4_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h)
        state[i, 0], state[i, 1], state[i, 2], state[i, 3] = q1, q2, dq1, dq2
        t[i] += dt
        ref = SHARED_REF
        if share_r:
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
        observe_state(i, state, noise, obs)
        if tips:
            cos2, sin2 = np.cos(q2), np.sin(q2)
            trig[i, 0], trig[i, 1], trig[i, 2] = q2, cos2, sin2
            tip[i, 0], tip[i, 1] = tip_trig_terms(
                np.cos(q1), np.sin(q1), cos2, sin2, plant[i, LENGTHS], plant[i, LENGTHS + 1]
            )
            if share_r and (flags & SAME_LENGTHS) != 0:
                ref_tip[i, 0], ref_tip[i, 1] = ref_tip[p, 0], ref_tip[p, 1]
            else:
                reference_tip_arm(i, obs, plant, ref_tip)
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
        bad = False
        for j in range(4):
            x = state[i, j]
            bound = THETA_BOUND if j < 2 else DTHETA_BOUND
            if not (abs(x) <= bound):  # also catches NaN
                bad = True
        diverged[i] = bad
        reward[i] = r if r >= 0.0 else 0.0  # a NaN state earns 0


# error_model="numpy": a division by zero gives inf / NaN (which the divergence check flags)
# instead of a Python exception, and drops a branch per division (8% faster here).
step_kernel = kernel(error_model="numpy")(_step_arms)
"""The fused step, one thread (every arm is independent, so results do not depend on it)."""
step_kernel_parallel = kernel("parallel", parallel=True, error_model="numpy")(_step_arms)
"""The same step over the machine's cores, for large batches."""


def _parallel_from(raw: str) -> int | None:
    """``DZARM_PARALLEL_FROM`` as a number of arms (None for 0: never), or a clear error."""
    try:
        arms = int(raw)
    except ValueError:
        arms = -1
    if arms < 0:
        raise ValueError(f"DZARM_PARALLEL_FROM must be an integer >= 0 (arms), got {raw!r}")
    return arms or None


PARALLEL_FROM = _parallel_from(os.environ.get("DZARM_PARALLEL_FROM", "0"))
"""Batches of at least this many arms use :data:`step_kernel_parallel` (``DZARM_PARALLEL_FROM``
arms; unset or 0: never). Off by default: on the 2-vCPU machine of BENCHMARKS.md the parallel
kernel was slower than the serial one at every N tried from 1,024 to 16,384 (README,
"Benchmarks")."""


@register_jitable
def start_reference(i, v, consts, plant):
    """Write episode ``v``'s reference into arm i's plant row.

    That is the option its choice uniform picks: the option's kind, its parameter row from
    ``v`` and its scale row (:func:`dzarm.envs.dynamics.trajectory_scale_terms`).
    """
    table = PLANT_WIDTH + 26  # the options' [threshold, kind] (EpisodeSampler.consts)
    count = int(consts[table - 2])
    option = 0
    while option < count - 1 and not v[REFERENCE_CHOICE] < consts[table + 2 * option]:
        option += 1
    kind = consts[table + 2 * option + 1]
    start = REFERENCE_BLOCKS + option * TRAJECTORY_WIDTH
    plant[i, REFERENCE_KIND] = kind
    for c in range(TRAJECTORY_WIDTH):
        plant[i, TRAJECTORY + c] = v[start + c]
    row = plant[i, TRAJECTORY : TRAJECTORY + TRAJECTORY_WIDTH]
    a1, a2, w = trajectory_scale_terms(kind, row)
    plant[i, REFERENCE], plant[i, REFERENCE + 1], plant[i, REFERENCE + 2] = a1, a2, w


@kernel()
def start_kernel(i, v, beta, consts, x0, override, noisy, plant, quads, pairs, t, reward, obs,
                 diverged, cursor, links, blocks):  # fmt: skip
    """Write episode ``v`` (an :class:`dzarm.envs.scenarios.EpisodeSampler` vector) into arm i.

    The batch's arrays of one shape come stacked: ``quads`` (state, noise) and ``pairs``
    (commanded, applied, tip, ref_tip). Numba unboxes each array argument on every call, the
    largest cost of a reset.

    ``consts`` is the sampler's :attr:`~dzarm.envs.scenarios.EpisodeSampler.consts`; ``beta``
    the episode's true base parameters; ``x0`` replaces the drawn initial state when
    ``override``. When ``noisy``, ``blocks[i]`` already holds the arm's first noise block.
    Sets the plant row (the arithmetic of ``PlantBatch.set`` on the sampled dataclasses), the
    state (on the episode's reference at t = 0, or at rest on it, plus the drawn offsets),
    t = 0, zero torques, reward and flags, and observes the initial state. Counts the episode in
    ``links`` (the twin links of :func:`_step_arms`: arm i's own is now unknown, and its
    followers see the new count).
    """
    state, noise = quads[0], quads[1]
    commanded, applied, tip, ref_tip = pairs[0], pairs[1], pairs[2], pairs[3]
    for c in range(PLANT_WIDTH):
        plant[i, c] = consts[c]
    for c in range(3):
        plant[i, BETA + c] = beta[c]
    nominal = PLANT_WIDTH  # nominal b_r, b_l, mu_r, mu_l, amplitudes, stds, flags, x0, options
    for j in range(2):
        plant[i, DEADZONE + j] = consts[nominal + j] * v[2 + j]  # b_r * scale
        plant[i, DEADZONE + 2 + j] = consts[nominal + 2 + j] * v[4 + j]  # b_l * scale
        plant[i, DEADZONE + 4 + j] = consts[nominal + 4 + j] * v[6 + j]  # mu_r * scale
        plant[i, DEADZONE + 6 + j] = consts[nominal + 6 + j] * v[6 + j]  # mu_l * scale
        k = v[8]
        plant[i, DISTURBANCE + j] = k * consts[nominal + 8 + j]
        plant[i, DISTURBANCE + 6 + j] = k * consts[nominal + 10 + j]
        plant[i, DISTURBANCE + 3 + j] = v[9 + j]
        plant[i, DISTURBANCE + 9 + j] = v[11 + j]
    for c in range(4):
        plant[i, NOISE_STD + c] = consts[nominal + 12 + c] * v[13]
        noise[i, c] = 0.0
    if consts[nominal + 25] != 0.0:  # a reference drawn per episode: its rows and its start
        start_reference(i, v, consts, plant)
        rest_start = consts[nominal + 19] != 0.0
        row = plant[i, TRAJECTORY : TRAJECTORY + TRAJECTORY_WIDTH]
        for j in range(2):
            qd, dqd, _ = trajectory_terms(plant[i, REFERENCE_KIND], 0.0, row, j)
            if rest_start:
                dqd = 0.0
            state[i, j] = x0[j] if override else qd + v[THETA_OFF + j]
            state[i, 2 + j] = x0[2 + j] if override else dqd + v[DTHETA_OFF + j]
    else:  # a fixed one: its rows came with the plant row, its start (computed once) here
        for c in range(4):
            state[i, c] = x0[c] if override else consts[nominal + 20 + c] + v[THETA_OFF + c]
    t[i] = 0.0
    for j in range(2):
        commanded[i, j] = applied[i, j] = 0.0
    reward[i] = 0.0
    diverged[i] = False
    cursor[i] = 0
    links[i, LINK_EPISODE] += 1
    links[i, LINK_FLAGS] = UNKNOWN_LINK
    if noisy:
        for c in range(4):
            noise[i, c] = blocks[i, 0, c] * plant[i, NOISE_STD + c]
        cursor[i] = 1
    observe_arm(i, state, t, plant, noise, obs)
    reference_tip_arm(i, obs, plant, ref_tip)
    tip[i, 0], tip[i, 1] = tip_terms(state[i, 0], state[i, 1], plant[i, LENGTHS],
                                     plant[i, LENGTHS + 1])  # fmt: skip


def expand_seeds(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-arm seeds from a vector env's ``reset(seed=...)``: s gives arm i the seed s + i.

    Every seed is checked here, before any arm restarts (:func:`dzarm.envs.validation.seed_list`:
    integers >= 0 or None; floats, bools and strings are refused), so a bad list changes nothing.
    """
    return seed_list(seed, n)


class _KnownSeedSequence(np.random.bit_generator.ISpawnableSeedSequence):
    """``SeedSequence(entropy, spawn_key=key)`` whose PCG64 seed words are already known.

    PCG64 asks its sequence for 4 uint64 words; those are returned from the cache. Anything
    else (other word counts, ``spawn``) goes to the real ``SeedSequence``, built on demand.
    """

    def __init__(self, entropy: int, spawn_key: tuple[int, ...], words: NDArray[Any]):
        self.entropy, self.spawn_key, self._words = entropy, spawn_key, words
        self._real: np.random.SeedSequence | None = None

    @property
    def real(self) -> np.random.SeedSequence:
        """The ``SeedSequence`` this one stands for."""
        if self._real is None:
            self._real = np.random.SeedSequence(self.entropy, spawn_key=self.spawn_key)
        return self._real

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> NDArray[Any]:
        """The sequence's first ``n_words`` words (cached for PCG64's four uint64)."""
        if n_words == 4 and np.dtype(dtype) == np.uint64:
            return self._words.copy()
        return self.real.generate_state(n_words, dtype)

    def spawn(self, n_children: int) -> list[Any]:
        """Children of the real sequence (``Generator.spawn`` and friends)."""
        return self.real.spawn(n_children)


SEED_CACHE = 65_536
"""Seeds whose PCG64 words :func:`seeded_generator` remembers (32 bytes each)."""
_SEED_WORDS: dict[tuple[int, int], NDArray[Any]] = {}


def seeded_generator(salt: int, seed: int) -> np.random.Generator:
    """``Generator(PCG64(SeedSequence(seed, spawn_key=(salt,))))``, the same stream, faster.

    Hashing a seed sequence costs about 20 us, most of a reset; its words are kept for the
    last :data:`SEED_CACHE` (salt, seed) pairs, so a repeated seed skips it.
    """
    key = (salt, seed)
    words = _SEED_WORDS.get(key)
    if words is None:
        words = np.random.SeedSequence(seed, spawn_key=(salt,)).generate_state(4, np.uint64)
        if len(_SEED_WORDS) >= SEED_CACHE:
            _SEED_WORDS.clear()
        _SEED_WORDS[key] = words
    sequence: Any = _KnownSeedSequence(seed, (salt,), words)  # PCG64 takes any ISeedSequence
    return np.random.Generator(np.random.PCG64(sequence))


def lost_tracking_reward(params: RewardParams, limit: float = LOST_TRACKING) -> float:
    """A reward above which no step has lost tracking (an error above ``limit`` [rad]).

    Lost tracking, |e_j| > ``limit`` on a joint, means a mean squared error
    ``e^2 = (e1^2 + e2^2) / 2`` above ``limit^2 / 2``, so (the reward falls with the error and
    the torque factor is at most 1) a reward below the error tolerance there; with a margin
    for the kernel's rounding.
    """
    e_sq = limit**2 / 2.0
    tolerance = np.mean([1.0 / (1.0 + e_sq / s**2) for s in params.error_scales])
    return float(tolerance) * (1.0 + 1e-9)


NOISE_BLOCK = 256
"""Sensor-noise draws are made in blocks of this many steps per arm (one RNG call per block)."""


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


STEP_OUTPUTS = ("obs", "commanded", "applied", "tip", "ref_tip", "reward", "diverged")
"""The :class:`ArmBatch` arrays a step overwrites row by row (``t`` and ``state`` it advances)."""


class ArmBatch:
    """N independent episodes, stepped together by :func:`step_kernel`.

    This is the simulator behind the single env (N = 1), the vector env and the batched
    harness, so all three give the same numbers for the same seeds. Each arm has its own
    random generator: its episode draw and its sensor noise come from it alone, so an arm's
    numbers do not depend on which other arms share the batch.

    Args:
        num_arms: Batch size N, >= 1.
        scenario: One scenario for every arm, or a sequence of N scenarios (one per arm, e.g.
            the harness's mix of scenarios). They must share one ``time`` (control period and
            substeps): a batch steps with one period.
        reward: Reward weights (the defaults when None).

    After :meth:`reset_arm` or :meth:`step`, the public arrays hold the current values:
    ``state`` (N, 4), ``t`` (N,), ``obs`` (N, 10), ``commanded``, ``applied``, ``tip``,
    ``ref_tip`` (N, 2), ``reward`` (N,) and ``diverged`` (N,). ``plant`` holds each arm's
    episode constants, read-only (:meth:`PlantBatch.lock`): a new episode is a reset.

    Raises:
        ValueError: For ``num_arms`` < 1, a sequence of the wrong length, or scenarios whose
            ``time`` differs.
    """

    def __init__(
        self,
        num_arms: int,
        scenario: Scenario | Sequence[Scenario],
        reward: RewardParams | None = None,
    ):
        n = integer("num_arms", num_arms, 1, MAX_ARMS)
        scenarios = [scenario] * n if isinstance(scenario, Scenario) else list(scenario)
        if len(scenarios) != n:
            raise ValueError(f"ArmBatch needs {n} scenarios (one per arm), got {len(scenarios)}")
        if not all(isinstance(sc, Scenario) for sc in scenarios):
            raise ValueError("ArmBatch scenarios must be Scenario objects")
        times = {sc.time for sc in scenarios}
        if len(times) != 1:
            raise ValueError(
                "the arms of one ArmBatch must share a control period and substeps, got "
                + ", ".join(f"{t.control_period:g} s x {t.substeps}" for t in times)
            )
        self.num_arms = num_arms
        self.scenarios = scenarios
        """Each arm's scenario."""
        self.scenario = scenarios[0]
        """Arm 0's scenario (the scenario of every arm when the batch has one)."""
        self.reward_params = reward or RewardParams()
        self._inverse_squares = self.reward_params.inverse_squares
        self._lost_rewards: dict[float, float] = {}  # limit -> lost_tracking_reward
        self.time = self.scenario.time
        self.dt = self.time.control_period
        self.plant = PlantBatch.empty(n)
        self.plant.lock()  # rows change only at resets, which the twin links count
        self._stacks = (np.zeros((2, n, 4)), np.zeros((4, n, 2)))
        """(state, noise) and (commanded, applied, tip, ref_tip): arrays of one shape stacked
        (each a C-contiguous view), which :func:`start_kernel` takes as one argument each."""
        self.t = np.zeros(n)
        self.reward = np.zeros(n)
        self.obs = np.zeros((n, OBS_DIM))
        self.tips = True
        """Compute :attr:`tip` and :attr:`ref_tip` on every step (a caller that derives them
        from the states afterwards, like the harness's traced runs, turns it off: a quarter of
        the step's transcendental calls; the trig cache of theta2 is then not filled)."""
        self._trig = np.full((n, 3), np.nan)  # see step_kernel: no entry is valid yet
        self.diverged = np.zeros(n, dtype=np.bool_)
        self._episodes: list[EpisodeSpec | None] = [None] * n
        self._drawn: list[tuple[EpisodeSampler, FloatArray, Any, Any] | None] = [None] * n
        self._x0 = np.zeros(4)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self._blocks: FloatArray | None = None  # (n, NOISE_BLOCK, 4) standard normals
        self._no_blocks = np.zeros((1, 1, 4))  # what the kernel reads when no arm is noisy
        self._cursor = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)
        self._twin = np.arange(-1, n - 1, dtype=np.int64)  # each arm's twin: the one before it
        self._no_twins = np.full(n, -1, dtype=np.int64)  # for the parallel kernel
        self._links = np.zeros((n, LINK_WIDTH), dtype=np.int64)
        self._links[:, LINK_STAMP], self._links[:, LINK_FLAGS] = -1, UNKNOWN_LINK
        self.sweep = 0
        """Calls of the step kernel so far (each arm's link stamp is the call it was stepped in)."""
        self._shared = np.zeros((n, SHARED_WIDTH))
        self._bind()
        self.share_noise = False
        """Let an arm copy its :attr:`twins`' noise block when their generators are in the
        same state (compared exactly; the same numbers either way). Three generator-state reads
        per refill: worth it where twins share streams, as the harness's episodes do."""

    _QUADS = ("state", "_noise")
    _PAIRS = ("commanded", "applied", "tip", "ref_tip")
    """The arrays that are views of :attr:`_stacks`, in their order (set by :meth:`_bind`)."""
    state: FloatArray
    _noise: FloatArray
    commanded: FloatArray
    applied: FloatArray
    tip: FloatArray
    ref_tip: FloatArray
    _VIEWS = (*_QUADS, *_PAIRS, "_start_arrays")

    def _bind(self) -> None:
        """Set the views of :attr:`_stacks` and :func:`start_kernel`'s array arguments.

        Again whenever an array is replaced (:meth:`detach_outputs`, a copy).
        """
        quads, pairs = self._stacks
        for names, stack in ((self._QUADS, quads), (self._PAIRS, pairs)):
            for name, view in zip(names, stack, strict=True):
                setattr(self, name, view)
        self._start_arrays = (self.plant.packed, quads, pairs, self.t, self.reward, self.obs,
                              self.diverged, self._cursor, self._links)  # fmt: skip
        """What :func:`start_kernel` writes after its scalars, in its order."""

    # A copy (copy.deepcopy, pickle) would copy each view on its own: rebind them instead.
    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind()

    @property
    def twins(self) -> NDArray[np.int64]:
        """Per arm i, the earlier arm whose time-only terms it may reuse (-1: none), (N,).

        Only a hint for speed: the step reuses arm p's disturbance, reference and reference tip
        only when they are bit for bit what arm i would compute (:func:`_step_arms`), so the
        results never depend on it. By default each arm's twin is the arm before it.
        """
        return self._twin.copy()

    @twins.setter
    def twins(self, twins: Sequence[int] | NDArray[np.integer[Any]]) -> None:
        n = self.num_arms
        values = np.asarray(twins)
        if values.shape != (n,) or not np.issubdtype(values.dtype, np.integer):
            raise ValueError(f"ArmBatch.twins must be {n} integers, got {brief(twins)}")
        bad = (values < -1) | (values >= np.arange(n))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"ArmBatch.twins[{i}] must be -1 or an earlier arm in [0, {i}), "
                             f"got {int(values[i])}")  # fmt: skip
        self._twin[:] = values
        self._links[:, LINK_FLAGS] = UNKNOWN_LINK

    def restore_plant(self, fields: dict[str, Any]) -> None:
        """Overwrite :attr:`plant` fields by name (a saved state), each of its full shape.

        The one write of the plant besides a reset: every arm compares its twin's columns again.
        """
        packed = self.plant.packed
        for name, value in fields.items():
            columns = PlantBatch.columns(name)
            packed[:, columns] = np.reshape(value, (self.num_arms, -1))
        self._links[:, LINK_FLAGS] = UNKNOWN_LINK

    @staticmethod
    def seeded_rng(scenario: Scenario, seed: int) -> np.random.Generator:
        """The generator of seed ``seed`` on ``scenario``: SeedSequence(seed, (crc32(name),)).

        Bit for bit ``Generator(PCG64(SeedSequence(seed, spawn_key=(salt,))))``; the words
        that sequence gives PCG64 are remembered for the last :data:`SEED_CACHE` seeds, so a
        seed used again costs a few microseconds instead of about twenty.
        """
        return seeded_generator(scenario.seed_salt, seed)

    def restart(
        self,
        arms: Sequence[int] | np.ndarray,
        seeds: Sequence[int | None],
        initial_state: tuple[float, float, float, float] | None = None,
    ) -> None:
        """Start new episodes for ``arms``.

        Arm i is seeded with ``seeds[i]`` (on its own scenario) when that is not None;
        otherwise it continues its own generator (a fresh one the first time).
        ``initial_state`` overrides the drawn one.
        """
        for i in arms:
            seed, rng = seeds[i], self.rngs[i]
            if seed is not None:
                rng = self.seeded_rng(self.scenarios[i], int(seed))
            elif rng is None:
                rng = np.random.default_rng()
            self.reset_arm(int(i), rng, initial_state)

    def reset_arm(
        self,
        i: int,
        rng: np.random.Generator,
        initial_state: tuple[float, float, float, float] | None = None,
    ) -> None:
        """Draw a new episode for arm ``i`` from ``rng`` and observe its initial state.

        The draws are those of ``scenario.sample(rng)`` (one vector of uniforms, then the
        first noise block if the episode is noisy), written straight into the batch's
        arrays; the episode's dataclasses are built only when :attr:`episodes` is read.
        """
        sampler = self.scenarios[i].sampler
        v = sampler.draw(rng)
        arm = sampler.arm(v) if sampler.mass_varies else None
        self._drawn[i] = (sampler, v, initial_state, arm)
        self._episodes[i], self.rngs[i] = None, rng
        noisy = sampler.noisy and v[NOISE_SCALE] > 0.0
        if noisy:
            if self._blocks is None:
                self._blocks = np.zeros((self.num_arms, NOISE_BLOCK, 4))
            self._blocks[i] = rng.standard_normal((NOISE_BLOCK, 4))
        override = initial_state is not None
        if override:
            self._x0[:] = initial_state
        start_kernel(i, v, sampler.beta if arm is None else arm.beta, sampler.consts, self._x0,
                     override, noisy, *self._start_arrays,
                     self._no_blocks if self._blocks is None else self._blocks)  # fmt: skip

    @property
    def episodes(self) -> list[EpisodeSpec | None]:
        """Each arm's current episode (None before its first), built from its draws if needed."""
        for i, drawn in enumerate(self._drawn):
            if drawn is not None:
                self.episode(i)
        return self._episodes

    @episodes.setter
    def episodes(self, episodes: Sequence[EpisodeSpec | None]) -> None:
        if len(episodes) != self.num_arms:
            raise ValueError(f"need {self.num_arms} episodes, got {len(episodes)}")
        self._episodes = list(episodes)
        self._drawn = [None] * self.num_arms

    def episode(self, i: int) -> EpisodeSpec | None:
        """Arm i's current episode (None before its first)."""
        drawn = self._drawn[i]
        if drawn is not None:
            sampler, v, x0, arm = drawn
            self._episodes[i], self._drawn[i] = sampler.episode(v, x0, arm), None
        return self._episodes[i]

    def _refill(self, i: int, drawn: dict[int, tuple[Any, Any]] | None) -> None:
        """Arm i's next noise block; with ``drawn``, its twin's if their generators agree.

        ``drawn`` maps the arms refilled so far in this call to their generator's state before
        and after. A twin whose state before was arm i's drew exactly the block arm i would, so
        arm i copies it and takes the state after: the same numbers, one draw fewer.
        """
        rng = self.rngs[i]
        assert rng is not None and self._blocks is not None
        if drawn is None:
            self._blocks[i] = rng.standard_normal((NOISE_BLOCK, 4))
        else:
            bits = rng.bit_generator
            before = bits.state
            twin = drawn.get(int(self._twin[i]))
            if twin is not None and twin[0] == before:
                self._blocks[i] = self._blocks[self._twin[i]]
                bits.state = twin[1]
                drawn[i] = twin
            else:
                self._blocks[i] = rng.standard_normal((NOISE_BLOCK, 4))
                drawn[i] = (before, bits.state)
        self._cursor[i] = 0

    def kernel_arguments(self, parallel: bool = False) -> tuple[Any, ...]:
        """What :func:`step_kernel` takes after ``arms``, ``action`` and ``sweep``, in order.

        ``(state, t, plant, blocks, cursor, noise, dt, substeps, inverse_squares, torque_scale,
        torque_weight, commanded, applied, obs, tips, tip, ref_tip, trig, reward, diverged,
        twin, bits, links, shared)``: the batch's own arrays, so a compiled caller that steps
        them (passing :attr:`sweep` + 1 each step and storing it back) leaves the batch as
        :meth:`step` would. Valid until the next reset (a reset may allocate the noise blocks).
        ``parallel``: for :data:`step_kernel_parallel`, whose threads must not read another
        arm's terms (no twins).
        """
        p, r = self.plant, self.reward_params
        blocks = self._no_blocks if self._blocks is None else self._blocks
        return (self.state, self.t, p.packed, blocks, self._cursor, self._noise, float(self.dt),
                int(self.time.substeps), self._inverse_squares, float(r.torque_scale),
                float(r.torque_weight), self.commanded, self.applied, self.obs, bool(self.tips),
                self.tip, self.ref_tip, self._trig, self.reward, self.diverged,
                self._no_twins if parallel else self._twin, p.bits, self._links,
                self._shared)  # fmt: skip

    def refill_noise(self, arms: NDArray[np.int64] | None = None) -> None:
        """Draw a new noise block for each arm of ``arms`` (all if None) that spent its own.

        The rule is :func:`noise_block_spent`.

        :meth:`step` does it before each step; a compiled caller of :func:`step_kernel`
        (:meth:`kernel_arguments`) must do it before a step that an arm's spent block would
        take.
        """
        cursor = self._cursor if arms is None else self._cursor[arms]
        if cursor.max() < NOISE_BLOCK:
            return
        rows = self._rows if arms is None else arms
        drawn: dict[int, tuple[Any, Any]] | None = {} if self.share_noise else None
        for i in rows[cursor >= NOISE_BLOCK]:
            if noise_block_spent(int(i), self._cursor, self.plant.packed):
                self._refill(int(i), drawn)

    def tracking_error(self) -> FloatArray:
        """The true joint errors theta - theta_d of every arm now, (N, 2) [rad]."""
        return self.state[:, :2] - self.obs[:, THETA_D : THETA_D + 2]

    def lost_tracking(
        self, active: NDArray[np.bool_], limit: float = LOST_TRACKING
    ) -> NDArray[np.bool_]:
        """The ``active`` arms whose true error exceeds ``limit`` [rad] on a joint now, (N,).

        A NaN error is not lost tracking (the divergence test catches it). Only a step whose
        reward is below :func:`lost_tracking_reward` can have lost tracking, so the errors are
        looked at only then: one reduction per step, not four.
        """
        bound = self._lost_rewards.get(limit)
        if bound is None:
            bound = self._lost_rewards[limit] = lost_tracking_reward(self.reward_params, limit)
        if not self.reward.min() < bound:
            return np.zeros(self.num_arms, dtype=np.bool_)
        return active & (np.abs(self.tracking_error()).max(axis=1) > limit)

    def detach_outputs(self, *, every_row: bool) -> None:
        """Give :data:`STEP_OUTPUTS` new memory, so that arrays handed out are never rewritten.

        A caller that returns these arrays without copying them (the vector env) calls it
        before each step or reset. ``every_row``: the next step writes every arm's row, so the
        new arrays start empty (no copy); otherwise they start as copies.
        """
        quads, pairs = self._stacks  # commanded, applied, tip, ref_tip: tips only if self.tips
        self._stacks = (quads, np.empty_like(pairs) if every_row and self.tips else pairs.copy())
        for name in STEP_OUTPUTS:
            if name not in self._PAIRS:
                old = getattr(self, name)
                setattr(self, name, np.empty_like(old) if every_row else old.copy())
        self._bind()

    def step(
        self,
        action: FloatArray,
        active: NDArray[np.bool_] | None = None,
        *,
        arms: NDArray[np.int64] | None = None,
    ) -> None:
        """Advance the arms by one control period with commanded torques ``action`` (N, 2).

        Args:
            action: Commanded torques (N, 2) [N m]; only the stepped arms' rows are read.
            active: The arms to step, a boolean mask (all by default). The others are frozen
                and draw no sensor noise, so an arm's random stream depends only on its own
                steps.
            arms: Instead of ``active``: the indices of the arms to step, distinct int64 in
                [0, N) (the harness keeps this list compact as arms finish).
        """
        if arms is None:
            arms = self._rows if active is None or active.all() else np.flatnonzero(active)
        elif active is not None:
            raise ValueError("pass either active or arms to ArmBatch.step, not both")
        if len(arms) == 0:
            return
        if self._blocks is not None:
            self.refill_noise(None if arms is self._rows else arms)
        parallel = PARALLEL_FROM is not None and len(arms) >= PARALLEL_FROM
        kernel = step_kernel_parallel if parallel else step_kernel
        self.sweep += 1
        kernel(arms, action, self.sweep, *self.kernel_arguments(parallel))
