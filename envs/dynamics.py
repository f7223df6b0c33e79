"""Pure dynamics of the planar two-link arm with actuator dead-zones (docs/model.md §1).

One implementation serves everything. The formulas are written once, element-wise, as
``*_terms`` functions marked ``register_jitable``: called from Python they broadcast over numpy
arrays; called from a numba kernel they compile to scalar code. The public functions below
(`inertia`, `coriolis`, `regressor`, `dead_zone`, `forward_dynamics`, `rk4_step`,
`tip_position`, `kinetic_energy`) take arrays with any leading batch shape. The compiled
kernels (`rk4_step` and the env's fused step in :mod:`dzarm.envs.batch`) loop over a batch axis and
call the same ``*_terms`` functions.

State layout: ``x = [theta1, theta2, dtheta1, dtheta2]`` (rad, rad/s). Base parameters
``beta = (a1, a2, a3)`` [kg m^2]. Torques in N m.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike

from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel
from dzarm.envs.elements.deadzone import dead_zone_terms as dead_zone_terms  # eq. 10, one source


@runtime_checkable
class _Packable(Protocol):
    def as_array(self) -> FloatArray: ...


__all__ = [
    "coriolis",
    "dead_zone",
    "forward_dynamics",
    "inertia",
    "kinetic_energy",
    "regressor",
    "rk4_step",
    "tip_position",
    "trajectory",
]


# --- element-wise formulas (one source for numpy and numba) --------------------------------


@register_jitable
def inertia_terms(a1, a2, a3, cos2):
    """Entries (M11, M12, M22) of the inertia matrix M(theta); M21 = M12."""
    return a1 + 2.0 * a3 * cos2, a2 + a3 * cos2, a2 + 0.0 * cos2


@register_jitable
def coriolis_terms(a3, sin2, dq1, dq2):
    """Entries (C11, C12, C21, C22) of C = a3 sin(theta2) [[-dq2, -(dq1 + dq2)], [dq1, 0]]."""
    h = a3 * sin2
    return -h * dq2, -h * (dq1 + dq2), h * dq1, 0.0 * h


@register_jitable
def regressor_terms(cos2, sin2, dq1, dq2, xi1, xi2, dxi1, dxi2):
    """Nonzero entries (Y11, Y12, Y13, Y22, Y23) of Y with M dxi + C xi = Y beta; Y21 = 0."""
    y13 = cos2 * (2.0 * dxi1 + dxi2) - sin2 * (dq2 * xi1 + (dq1 + dq2) * xi2)
    y23 = cos2 * dxi1 + sin2 * dq1 * xi1
    return dxi1, dxi2, y13, dxi1 + dxi2, y23


@register_jitable
def acceleration_terms(a1, a2, a3, q2, dq1, dq2, u1, u2):
    """Joint accelerations solving M(theta) ddtheta = u - C(theta, dtheta) dtheta (g = 0)."""
    return acceleration_trig_terms(a1, a2, a3, np.cos(q2), np.sin(q2), dq1, dq2, u1, u2)


@register_jitable
def acceleration_trig_terms(a1, a2, a3, cos2, sin2, dq1, dq2, u1, u2):
    """:func:`acceleration_terms` given cos(theta2) and sin(theta2)."""
    m11, m12, m22 = inertia_terms(a1, a2, a3, cos2)
    c11, c12, c21, c22 = coriolis_terms(a3, sin2, dq1, dq2)
    r1 = u1 - (c11 * dq1 + c12 * dq2)
    r2 = u2 - (c21 * dq1 + c22 * dq2)
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@register_jitable
def rk4_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h):
    """One classical RK4 step of length ``h`` with the torque ``u`` held constant (ZOH)."""
    return rk4_trig_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h, np.cos(q2), np.sin(q2))


@register_jitable
def rk4_trig_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h, cos2, sin2):
    """:func:`rk4_terms` given cos(theta2) and sin(theta2) of the start state (stage k1).

    The fused step keeps them from the previous step's tip (:func:`tip_trig_terms`), which
    saves two of the eight transcendental calls of a step; the result is bit-identical.
    """
    k1a, k1b = acceleration_trig_terms(a1, a2, a3, cos2, sin2, dq1, dq2, u1, u2)
    # No gravity: the accelerations depend on theta2 only, so theta1's stages are not needed.
    p2, v1, v2 = q2 + 0.5 * h * dq2, dq1 + 0.5 * h * k1a, dq2 + 0.5 * h * k1b
    k2a, k2b = acceleration_terms(a1, a2, a3, p2, v1, v2, u1, u2)
    r2, w1, w2 = q2 + 0.5 * h * v2, dq1 + 0.5 * h * k2a, dq2 + 0.5 * h * k2b
    k3a, k3b = acceleration_terms(a1, a2, a3, r2, w1, w2, u1, u2)
    s2, z1, z2 = q2 + h * w2, dq1 + h * k3a, dq2 + h * k3b
    k4a, k4b = acceleration_terms(a1, a2, a3, s2, z1, z2, u1, u2)
    return (
        q1 + h / 6.0 * (dq1 + 2.0 * v1 + 2.0 * w1 + z1),
        q2 + h / 6.0 * (dq2 + 2.0 * v2 + 2.0 * w2 + z2),
        dq1 + h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a),
        dq2 + h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b),
    )


@register_jitable
def reference_terms(t, amplitude, frequency):
    """Eq. 49 reference: theta_d = A sin(w t) and its first two time derivatives."""
    sin, cos = np.sin(frequency * t), np.cos(frequency * t)
    return amplitude * sin, amplitude * frequency * cos, -amplitude * frequency * frequency * sin


# The reference family (docs/model.md §2). A reference is a kind and a parameter row of
# TRAJECTORY_WIDTH numbers; joint j of it is evaluated by trajectory_terms(kind, t, row, j).
SINE_REFERENCE = 0
"""Kind of eq. 49, theta_d = A sin(w t); row ``[A1, A2, w, 0, ...]``."""
SINE_SUM_REFERENCE = 1
"""Kind of a sum of sinusoids per joint; row ``[c1, c2]`` then, per component k,
``[A1k, A2k, w1k, w2k, phi1k, phi2k]`` (see :func:`sine_sum_terms`)."""
MINIMUM_JERK_REFERENCE = 2
"""Kind of point-to-point minimum-jerk moves with rests; row ``[W, T_move, T_rest, q1_0, q2_0,
q1_1, q2_1, ...]`` (see :func:`minimum_jerk_terms`)."""
MAX_SINES = 3
"""Most sinusoidal components per joint of a sum-of-sines reference."""
MAX_WAYPOINTS = 6
"""Most waypoints of a point-to-point reference."""
TRAJECTORY_WIDTH = 2 + 6 * MAX_SINES
"""Length of a reference's parameter row (the widest kind, the sum of sines: 20)."""


@register_jitable
def sine_sum_terms(t, row, j):
    """theta_d_j = c_j + sum_k A_jk sin(w_jk t + phi_jk) and its first two time derivatives.

    A component with A_jk = 0 is skipped (it adds exactly 0).
    """
    qd, dqd, ddqd = row[j], 0.0, 0.0
    for k in range(MAX_SINES):
        base = 2 + 6 * k
        amplitude = row[base + j]
        if amplitude != 0.0:
            w = row[base + 2 + j]
            angle = w * t + row[base + 4 + j]
            sin, cos = np.sin(angle), np.cos(angle)
            qd += amplitude * sin
            dqd += amplitude * w * cos
            ddqd -= amplitude * w * w * sin
    return qd, dqd, ddqd


@register_jitable
def minimum_jerk_terms(t, row, j):
    """Point-to-point moves with rests, cyclic over W waypoints q_0 ... q_{W-1}.

    Each cycle of T_rest + T_move holds q_k for T_rest, then moves to q_{k+1} (q_0 after the
    last) along the quintic s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = (time in the move) /
    T_move: theta_d = (1 - s) q_k + s q_{k+1}. s', s'' vanish at tau = 0 and 1, so theta_d,
    its rate and its acceleration are continuous (the jerk is not). Returns theta_d_j and its
    first two time derivatives.
    """
    count, move, rest = row[0], row[1], row[2]
    cycle = rest + move
    n = np.floor(t / cycle)
    k = n - count * np.floor(n / count)  # n mod W
    nxt = k + 1.0 if k + 1.0 < count else 0.0
    start, end = row[3 + 2 * int(k) + j], row[3 + 2 * int(nxt) + j]
    tau = min(max((t - n * cycle - rest) / move, 0.0), 1.0)  # 0 while resting
    tau2 = tau * tau
    s = tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * tau2 * (1.0 - tau) * (1.0 - tau)  # ds / dtau
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)  # d2s / dtau2
    distance = end - start
    return (1.0 - s) * start + s * end, distance * ds / move, distance * dds / (move * move)


@register_jitable
def trajectory_terms(kind, t, row, j):
    """Joint j's (theta_d, dtheta_d, ddtheta_d) at time t of the reference (kind, row)."""
    if kind == SINE_SUM_REFERENCE:
        return sine_sum_terms(t, row, j)
    if kind == MINIMUM_JERK_REFERENCE:
        return minimum_jerk_terms(t, row, j)
    return reference_terms(t, row[j], row[2])  # eq. 49


@register_jitable
def trajectory_scale_terms(kind, row):
    """The reference's scale row (A1, A2, w) that controllers are given (``set_references``).

    Eq. 49: exactly (A1, A2, w). Otherwise A_j bounds |theta_d_j| over all t and w is a
    characteristic angular frequency: for a sum of sines A_j = |c_j| + sum_k |A_jk| and w the
    largest over the joints of the amplitude-weighted mean frequency sum_k |A_jk| w_jk /
    sum_k |A_jk| (1 rad/s if the reference is constant); for point-to-point moves
    A_j = max_k |q_jk| and w = pi / T_move, the frequency of a half-sine move as long.
    """
    if kind == SINE_SUM_REFERENCE:
        w, peak1, peak2 = 0.0, 0.0, 0.0
        for j in range(2):
            total = weighted = 0.0
            for k in range(MAX_SINES):
                amplitude = abs(row[2 + 6 * k + j])
                total += amplitude
                weighted += amplitude * row[4 + 6 * k + j]
            if total > 0.0:
                w = max(w, weighted / total)
            if j == 0:
                peak1 = abs(row[0]) + total
            else:
                peak2 = abs(row[1]) + total
        return peak1, peak2, w if w > 0.0 else 1.0
    if kind == MINIMUM_JERK_REFERENCE:
        peak1 = peak2 = 0.0
        for k in range(int(row[0])):
            peak1 = max(peak1, abs(row[3 + 2 * k]))
            peak2 = max(peak2, abs(row[4 + 2 * k]))
        return peak1, peak2, np.pi / row[1]
    return row[0], row[1], row[2]


@register_jitable
def disturbance_terms(t, a_l2, phase_l2, w_l2, decay, a_p, phase_p, w_p):
    """External torque d(t): a decaying (L2) sinusoid plus a persistent one [N m]."""
    return a_l2 * np.exp(-t / decay) * np.sin(w_l2 * t + phase_l2) + a_p * np.sin(w_p * t + phase_p)


NO_TRIG = np.zeros((0, 3))
"""An empty trig cache (see :func:`cached_trig_terms`): every lookup misses."""


@register_jitable
def cached_trig_terms(trig, i, q):
    """(cos q, sin q), from row i of ``trig`` (N, 3) ``[angle, cos, sin]`` if it holds q.

    Keyed by the value, so a hit is exactly what the C library would return; 0 always misses
    (+0 and -0 compare equal, their sines do not). ``trig`` may have no rows (:data:`NO_TRIG`).
    """
    if i < trig.shape[0] and trig[i, 0] == q and q != 0.0:
        return trig[i, 1], trig[i, 2]
    return np.cos(q), np.sin(q)


@register_jitable
def tip_terms(q1, q2, l1, l2):
    """Cartesian tip position (x, y) [m] of the planar arm."""
    return tip_trig_terms(np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2), l1, l2)


@register_jitable
def tip_trig_terms(cos1, sin1, cos2, sin2, l1, l2):
    """Tip (x, y) [m] from the joint angles' cosines and sines (angle-sum identities)."""
    cos12, sin12 = cos1 * cos2 - sin1 * sin2, sin1 * cos2 + cos1 * sin2
    return l1 * cos1 + l2 * cos12, l1 * sin1 + l2 * sin12


# --- public, broadcasting API ----------------------------------------------------------------


def _f64(x: ArrayLike) -> FloatArray:
    return np.asarray(x, dtype=np.float64)


def _beta(beta: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    b = _f64(beta)
    if b.shape[-1:] != (3,):
        raise ValueError(f"beta must have a last axis of 3 (a1, a2, a3), got shape {b.shape}")
    return b[..., 0], b[..., 1], b[..., 2]


def _pair(x: ArrayLike, name: str) -> FloatArray:
    a = _f64(x)
    if a.shape[-1:] != (2,):
        raise ValueError(f"{name} must have a last axis of 2 (one per joint), got shape {a.shape}")
    return a


def _state(x: ArrayLike) -> FloatArray:
    a = _f64(x)
    if a.shape[-1:] != (4,):
        raise ValueError(
            f"state must have a last axis of 4 (theta1, theta2, dtheta1, dtheta2), got {a.shape}"
        )
    return a


def _matrix(m11: FloatArray, m12: FloatArray, m21: FloatArray, m22: FloatArray) -> FloatArray:
    m11, m12, m21, m22 = np.broadcast_arrays(m11, m12, m21, m22)
    return np.stack([np.stack([m11, m12], -1), np.stack([m21, m22], -1)], -2)


def inertia(theta: ArrayLike, beta: ArrayLike) -> FloatArray:
    """Inertia matrix M(theta) [kg m^2], shape ``(..., 2, 2)``.

    Args:
        theta: Joint angles [rad], shape ``(..., 2)``.
        beta: Base parameters (a1, a2, a3) [kg m^2], shape ``(..., 3)``.
    """
    a1, a2, a3 = _beta(beta)
    m11, m12, m22 = inertia_terms(a1, a2, a3, np.cos(_pair(theta, "theta")[..., 1]))
    return _matrix(m11, m12, m12, m22)


def coriolis(theta: ArrayLike, dtheta: ArrayLike, beta: ArrayLike) -> FloatArray:
    """Centrifugal and Coriolis matrix C(theta, dtheta) [kg m^2/s], shape ``(..., 2, 2)``.

    Args:
        theta: Joint angles [rad], shape ``(..., 2)``.
        dtheta: Joint rates [rad/s], shape ``(..., 2)``.
        beta: Base parameters (a1, a2, a3) [kg m^2], shape ``(..., 3)``.
    """
    _, _, a3 = _beta(beta)
    dq = _pair(dtheta, "dtheta")
    sin2 = np.sin(_pair(theta, "theta")[..., 1])
    return _matrix(*coriolis_terms(a3, sin2, dq[..., 0], dq[..., 1]))


def regressor(theta: ArrayLike, dtheta: ArrayLike, xi: ArrayLike, dxi: ArrayLike) -> FloatArray:
    """Regressor Y(theta, dtheta, xi, dxi) with M dxi + C xi = Y beta (C-3), shape ``(..., 2, 3)``.

    Args:
        theta: Joint angles [rad], shape ``(..., 2)``.
        dtheta: Joint rates [rad/s], shape ``(..., 2)``.
        xi: Any joint-rate vector [rad/s], shape ``(..., 2)``.
        dxi: Any joint-acceleration vector [rad/s^2], shape ``(..., 2)``.
    """
    q, dq = _pair(theta, "theta"), _pair(dtheta, "dtheta")
    x, dx = _pair(xi, "xi"), _pair(dxi, "dxi")
    y11, y12, y13, y22, y23 = regressor_terms(
        np.cos(q[..., 1]),
        np.sin(q[..., 1]),
        dq[..., 0],
        dq[..., 1],
        x[..., 0],
        x[..., 1],
        dx[..., 0],
        dx[..., 1],
    )
    y11, y12, y13, y22, y23 = np.broadcast_arrays(y11, y12, y13, y22, y23)
    zero = np.zeros_like(y11)
    return np.stack([np.stack([y11, y12, y13], -1), np.stack([zero, y22, y23], -1)], -2)


def dead_zone(tau: ArrayLike, deadzone: ArrayLike | _Packable) -> FloatArray:
    """Actuator dead-zone of eq. 10, applied per joint: the torque that reaches the link [N m].

    Args:
        tau: Commanded torque [N m], shape ``(..., 2)``.
        deadzone: A :class:`dzarm.envs.params.DeadZoneParams`, or its packed array (rows b_r, b_l,
            mu_r, mu_l), shape ``(..., 4, 2)``.
    """
    packed = deadzone.as_array() if isinstance(deadzone, _Packable) else _f64(deadzone)
    if packed.shape[-2:] != (4, 2):
        raise ValueError(f"packed dead-zone must have shape (..., 4, 2), got {packed.shape}")
    t = _pair(tau, "tau")
    return np.asarray(
        dead_zone_terms(
            t, packed[..., 0, :], packed[..., 1, :], packed[..., 2, :], packed[..., 3, :]
        )
    )


def forward_dynamics(state: ArrayLike, torque: ArrayLike, beta: ArrayLike) -> FloatArray:
    """State derivative of M ddtheta + C dtheta = u, shape ``(..., 4)``.

    Args:
        state: ``[theta1, theta2, dtheta1, dtheta2]``, shape ``(..., 4)``.
        torque: Torque reaching the links, u = D(tau) + d [N m], shape ``(..., 2)``.
        beta: Base parameters (a1, a2, a3) [kg m^2], shape ``(..., 3)``.
    """
    x, u = _state(state), _pair(torque, "torque")
    a1, a2, a3 = _beta(beta)
    dd1, dd2 = acceleration_terms(a1, a2, a3, x[..., 1], x[..., 2], x[..., 3], u[..., 0], u[..., 1])
    return np.stack(np.broadcast_arrays(x[..., 2], x[..., 3], dd1, dd2), -1)


@kernel()
def _rk4_kernel(state, torque, beta, dt, substeps, out):
    h = dt / substeps
    for i in range(state.shape[0]):
        q1, q2, dq1, dq2 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
        for _ in range(substeps):
            q1, q2, dq1, dq2 = rk4_terms(
                q1, q2, dq1, dq2, torque[i, 0], torque[i, 1], beta[i, 0], beta[i, 1], beta[i, 2], h
            )
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = q1, q2, dq1, dq2


def rk4_step(
    state: ArrayLike, torque: ArrayLike, beta: ArrayLike, dt: float, substeps: int = 1
) -> FloatArray:
    """Advance the arm by ``dt`` with the torque held constant (zero-order hold), RK4.

    Args:
        state: ``[theta1, theta2, dtheta1, dtheta2]``, shape ``(..., 4)``.
        torque: Torque reaching the links, held over the step [N m], shape ``(..., 2)``.
        beta: Base parameters (a1, a2, a3) [kg m^2], shape ``(..., 3)``.
        dt: Step length [s], > 0.
        substeps: Number of RK4 steps of length ``dt / substeps``, >= 1.

    Returns:
        The state after ``dt``, with the broadcast batch shape.
    """
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    x, u, b = _state(state), _pair(torque, "torque"), _f64(beta)
    _beta(b)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], b.shape[:-1])
    flat = [
        np.ascontiguousarray(np.broadcast_to(a, (*batch, a.shape[-1])).reshape(-1, a.shape[-1]))
        for a in (x, u, b)
    ]
    out = np.empty_like(flat[0])
    _rk4_kernel(flat[0], flat[1], flat[2], float(dt), int(substeps), out)
    return out.reshape(*batch, 4)


@kernel()
def trajectory_start(kind, row):
    """``(theta_d1, theta_d2, dtheta_d1, dtheta_d2)`` at t = 0 of the reference (kind, row).

    Compiled as the env's start computes them; one call and no arrays, for a reset's budget.
    """
    q1, dq1, _ = trajectory_terms(kind, 0.0, row, 0)
    q2, dq2, _ = trajectory_terms(kind, 0.0, row, 1)
    return q1, q2, dq1, dq2


@kernel()
def _trajectory_kernel(kind, row, t, out):
    for n in range(t.shape[0]):
        for j in range(2):
            out[0, n, j], out[1, n, j], out[2, n, j] = trajectory_terms(kind, t[n], row, j)


def trajectory(
    kind: int, row: ArrayLike, t: float | ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A reference's (theta_d, dtheta_d, ddtheta_d) at time(s) ``t``, each ``t.shape + (2,)``.

    Compiled from :func:`trajectory_terms`, as the env's step evaluates it: the numbers are the
    env's, bit for bit.

    Args:
        kind: :data:`SINE_REFERENCE`, :data:`SINE_SUM_REFERENCE` or
            :data:`MINIMUM_JERK_REFERENCE`.
        row: The reference's parameters, shape ``(TRAJECTORY_WIDTH,)``.
        t: Time(s) [s].
    """
    if kind not in (SINE_REFERENCE, SINE_SUM_REFERENCE, MINIMUM_JERK_REFERENCE):
        raise ValueError(f"unknown reference kind {kind!r}")
    params = np.ascontiguousarray(row, dtype=np.float64)
    if params.shape != (TRAJECTORY_WIDTH,):
        raise ValueError(f"a reference row has shape ({TRAJECTORY_WIDTH},), got {params.shape}")
    times = _f64(t)
    out = np.empty((3, times.size, 2))
    _trajectory_kernel(float(kind), params, np.ascontiguousarray(times.reshape(-1)), out)
    shape = (*times.shape, 2)
    return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape)


def tip_position(theta: ArrayLike, lengths: ArrayLike = (0.2, 0.2)) -> FloatArray:
    """Cartesian tip position (x, y) [m], shape ``(..., 2)``.

    Args:
        theta: Joint angles [rad], shape ``(..., 2)``.
        lengths: Link lengths (l1, l2) [m], shape ``(..., 2)``.
    """
    q, ln = _pair(theta, "theta"), _pair(lengths, "lengths")
    x, y = tip_terms(q[..., 0], q[..., 1], ln[..., 0], ln[..., 1])
    return np.stack(np.broadcast_arrays(x, y), -1)


def kinetic_energy(state: ArrayLike, beta: ArrayLike) -> FloatArray:
    """Kinetic energy 0.5 dtheta^T M(theta) dtheta [J], shape ``(...)``."""
    x = _state(state)
    m = inertia(x[..., :2], beta)
    dq = x[..., 2:]
    return np.asarray(0.5 * np.einsum("...i,...ij,...j->...", dq, m, dq))
