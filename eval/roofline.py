"""The plant-only kernel of ``dzarm speed``: the per-core limit of the simulation.

:func:`plant_kernel` advances N arms by ``steps`` control periods in one compiled loop on one
core: the dead-zone (eq. 10) on a given torque, RK4 under zero-order hold and the reference
(eq. 49), with the tracking error summed so that the reference is not optimised away. Nothing
else: no saturation, disturbance, noise, observation, reward, divergence test or Python. It
calls the same ``*_terms`` functions as :func:`dzarm.envs.batch.step_kernel`, so it computes the
same physics (``tests/test_bench.py`` checks it against :class:`dzarm.envs.batch.ArmBatch`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import ArmBatch
from dzarm.envs.compiled import kernel
from dzarm.envs.dynamics import dead_zone_terms, reference_terms, rk4_terms

TORQUE_PERIOD = 256
"""The timed kernel cycles through this many pre-drawn torques (one table for every arm)."""
EPISODE_STEPS = 20_000
"""One ``paper`` episode (10 s at 0.5 ms): the timed kernel restarts its arms this often."""


@kernel()
def plant_kernel(state, t, torque, beta, deadzone, reference, dt, substeps, steps, sq_error):
    """Advance every arm ``steps`` control periods; ``state`` (N, 4) and ``t`` (N,) in place.

    ``torque`` is (N, T, 2) or (1, T, 2) (shared by all arms): arm i holds ``torque[i, k % T]``
    over step k. ``beta`` (N, 3), ``deadzone`` (N, 4, 2) and ``reference`` (N, 3) are
    :class:`dzarm.envs.batch.PlantBatch`'s arrays. ``sq_error`` (N,) gets the sum over the steps
    of the squared position and rate tracking errors.
    """
    h = dt / substeps
    period = torque.shape[1]
    shared = torque.shape[0] == 1
    for i in range(state.shape[0]):
        row = 0 if shared else i
        q1, q2, dq1, dq2 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
        a1, a2, a3 = beta[i, 0], beta[i, 1], beta[i, 2]
        dz = deadzone[i]
        amp1, amp2, w = reference[i, 0], reference[i, 1], reference[i, 2]
        ti, acc = t[i], 0.0
        for k in range(steps):
            tau = torque[row, k % period]
            u1 = dead_zone_terms(tau[0], dz[0, 0], dz[1, 0], dz[2, 0], dz[3, 0])
            u2 = dead_zone_terms(tau[1], dz[0, 1], dz[1, 1], dz[2, 1], dz[3, 1])
            for _ in range(substeps):
                q1, q2, dq1, dq2 = rk4_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, h)
            ti += dt
            qd1, dqd1, _ = reference_terms(ti, amp1, w)
            qd2, dqd2, _ = reference_terms(ti, amp2, w)
            e1, e2, de1, de2 = q1 - qd1, q2 - qd2, dq1 - dqd1, dq2 - dqd2
            acc += e1 * e1 + e2 * e2 + de1 * de1 + de2 * de2
        state[i, 0], state[i, 1], state[i, 2], state[i, 3] = q1, q2, dq1, dq2
        t[i] = ti
        sq_error[i] = acc


@dataclass
class PlantArrays:
    """The arrays :func:`plant_kernel` reads and writes, for N arms of one scenario."""

    state: FloatArray
    t: FloatArray
    beta: FloatArray
    deadzone: FloatArray
    reference: FloatArray
    dt: float
    substeps: int

    @classmethod
    def from_batch(cls, sim: ArmBatch) -> PlantArrays:
        """Copies of a (reset) :class:`ArmBatch`'s state, time and plant constants."""
        p = sim.plant
        return cls(
            state=sim.state.copy(),
            t=sim.t.copy(),
            beta=p.beta.copy(),
            deadzone=p.deadzone.copy(),
            reference=p.reference.copy(),
            dt=float(sim.control_period),
            substeps=int(sim.scenario.time.substeps),
        )

    @classmethod
    def seeded(cls, num_arms: int, scenario: str = "paper", seed: int = 0) -> PlantArrays:
        """N arms of ``scenario``, arm i drawn with seed ``seed + i`` as the vector env does."""
        from dzarm.envs import get_scenario

        sim = ArmBatch(num_arms, get_scenario(scenario))
        sim.restart(range(num_arms), [seed + i for i in range(num_arms)])
        return cls.from_batch(sim)

    @property
    def num_arms(self) -> int:
        """N."""
        return int(self.state.shape[0])

    def run(self, torque: FloatArray, steps: int) -> FloatArray:
        """Run :func:`plant_kernel` for ``steps`` steps; returns the summed squared errors (N,)."""
        if torque.ndim != 3 or torque.shape[0] not in (1, self.num_arms) or torque.shape[2] != 2:
            raise ValueError(
                f"torque must have shape (1 or {self.num_arms}, T, 2), got {torque.shape}"
            )
        sq_error = np.zeros(self.num_arms)
        plant_kernel(
            self.state,
            self.t,
            np.ascontiguousarray(torque, dtype=np.float64),
            self.beta,
            self.deadzone,
            self.reference,
            self.dt,
            self.substeps,
            int(steps),
            sq_error,
        )
        return sq_error


def torque_table(limit: float, period: int = TORQUE_PERIOD, seed: int = 0) -> FloatArray:
    """A shared (1, period, 2) table of torques uniform in [-limit, limit] N m."""
    return np.random.default_rng(seed).uniform(-limit, limit, (1, period, 2))


def kernel_run(num_arms: int, steps: int, limit: float = 1.0) -> Callable[[], None]:
    """One timed run of :func:`plant_kernel`: ``steps`` steps of ``num_arms`` arms, ready to go.

    The arms are scenario ``paper``'s, seeded 0..N-1, driven by :func:`torque_table`. Every
    :data:`EPISODE_STEPS` steps (and at each run) they restart from their initial state, as the
    env's episodes do: free-spinning arms would reach angles the env never sees.
    """
    initial = PlantArrays.seeded(num_arms)
    arrays = PlantArrays.seeded(num_arms)
    torque = torque_table(limit)
    arrays.run(torque, 1)  # compile or load from numba's cache before timing
    chunks = [EPISODE_STEPS] * (steps // EPISODE_STEPS) + [steps % EPISODE_STEPS]
    chunks = [c for c in chunks if c > 0]

    def run() -> None:
        for chunk in chunks:
            arrays.state[:], arrays.t[:] = initial.state, initial.t
            arrays.run(torque, chunk)

    return run
