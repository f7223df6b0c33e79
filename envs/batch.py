"""The batched simulator shared by the single env, the vector env and the harness.

:class:`ArmBatch` owns N episodes (state, random generators, noise) and steps them with the
compiled step of :mod:`dzarm.envs.kernels`; :class:`PlantBatch` holds the per-arm episode
constants, one row per arm, laid out by the declared schema (:mod:`dzarm.envs.parts`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dzarm.envs.arrays import FloatArray
from dzarm.envs.kernels import DTHETA_BOUND as DTHETA_BOUND
from dzarm.envs.kernels import (
    LINK_FLAGS,
    LINK_STAMP,
    LINK_WIDTH,
    NOISE_BLOCK,
    SHARED_WIDTH,
    UNKNOWN_LINK,
    noise_block_spent,
    start_kernel,
    step_kernels,
)
from dzarm.envs.kernels import THETA_BOUND as THETA_BOUND
from dzarm.envs.kernels import chain_kernel as chain_kernel
from dzarm.envs.observation import OBS_DIM, THETA_D
from dzarm.envs.plant import PlantBatch as PlantBatch
from dzarm.envs.reward import LOST_TRACKING, RewardParams, lost_tracking_reward
from dzarm.envs.sampling import EpisodeSampler
from dzarm.envs.scenarios import EpisodeSpec, Scenario
from dzarm.envs.validation import brief, integer, seed_list

MAX_ARMS = 2**18
"""Most arms of one batch (``num_envs``): 262,144. Peak memory per arm, measured at N = 65,536
after a reset and a step: 3.4 kB for ``DeadZoneArm-v1``'s vector env, 14 kB for the Track
task's (3.7 GB at this limit)."""


def __getattr__(name: str) -> Any:
    """``step_kernel`` and ``step_kernel_parallel``, the step of the actuator chain.

    Built at the first use (:func:`dzarm.envs.kernels.step_kernels`; that freezes the chain).
    """
    if name == "step_kernel":
        return step_kernels()[0]
    if name == "step_kernel_parallel":
        return step_kernels()[1]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
arms; unset or 0: never). Off by default: on the 2-vCPU machine of docs/speed.md the parallel
kernel was slower than the serial one at every N tried from 1,024 to 16,384 (README,
"Benchmarks")."""


def expand_seeds(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-arm seeds from a vector env's ``reset(seed=...)``: s gives arm i the seed s + i.

    Every seed is checked here, before any arm restarts (:func:`dzarm.envs.validation.seed_list`:
    integers >= 0 or None; floats, bools and strings are refused), so a bad list changes nothing.
    """
    return seed_list(seed, n)


STEP_OUTPUTS = ("obs", "commanded", "applied", "tip", "ref_tip", "reward", "diverged")
"""The :class:`ArmBatch` arrays a step overwrites row by row (``t`` and ``state`` it advances)."""


class ArmBatch:
    """N independent episodes, stepped together by the step kernel (:mod:`dzarm.envs.kernels`).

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
        self.control_period = self.time.control_period
        """The control period [s] every arm steps at."""
        self.plant = PlantBatch.empty(n)
        self.plant.lock()  # rows change only at resets, which the twin links count
        self._stacks = (np.zeros((2, n, 4)), np.zeros((4, n, 2)))
        """(state, noise) and (commanded, applied, tip, ref_tip): arrays of one shape stacked
        (each a C-contiguous view), which :func:`start_kernel` takes as one argument each."""
        self.t = np.zeros(n)
        self.reward = np.zeros(n)
        self.obs = np.zeros((n, OBS_DIM))
        self._tips = True
        self._trig = np.full((n, 3), np.nan)  # see step_kernel: no entry is valid yet
        self.diverged = np.zeros(n, dtype=np.bool_)
        self._episodes: list[EpisodeSpec | None] = [None] * n
        self._drawn: list[tuple[EpisodeSampler, FloatArray, Any, Any] | None] = [None] * n
        self._x0 = np.zeros(4)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self._noise_blocks: FloatArray | None = None  # (n, NOISE_BLOCK, 4) standard normals
        self._no_blocks = np.zeros((1, 1, 4))  # what the kernel reads when no arm is noisy
        self._cursor = np.zeros(n, dtype=np.int64)
        self._rows = np.arange(n)
        self._twin = np.arange(-1, n - 1, dtype=np.int64)  # each arm's twin: the one before it
        self._no_twins = np.full(n, -1, dtype=np.int64)  # for the parallel kernel
        self._links = np.zeros((n, LINK_WIDTH), dtype=np.int64)
        self._links[:, LINK_STAMP], self._links[:, LINK_FLAGS] = -1, UNKNOWN_LINK
        self._sweep = np.zeros(1, dtype=np.int64)  # calls of the step kernel (Twins.sweep)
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
    _VIEWS = (*_QUADS, *_PAIRS, "_groups")

    def _bind(self) -> None:
        """Set the views of :attr:`_stacks` and the kernels' grouped arguments.

        Again whenever an array is replaced (:meth:`detach_outputs`, a copy, the first noise
        block).
        """
        quads, pairs = self._stacks
        for names, stack in ((self._QUADS, quads), (self._PAIRS, pairs)):
            for name, view in zip(names, stack, strict=True):
                setattr(self, name, view)
        blocks = self._no_blocks if self._blocks is None else self._blocks
        r, steps = self.reward_params, int(self.time.substeps)
        weights = (self._inverse_squares, float(r.torque_scale), float(r.torque_weight))
        outputs = (self.commanded, self.applied, self.obs, self.tip, self.ref_tip, self.reward)
        # Plain tuples in the fields' order (tests/test_batch.py checks it): numba types a
        # named tuple in Python on every call, 2 us more each; and a vector env rebinds per step.
        self._groups = (
            (self.state, self.t, self._trig, self._noise, self._cursor, blocks),
            (float(self.control_period), steps, bool(self._tips), *weights),
            (*outputs, self.diverged),
            (self._twin, self._links, self._shared, self.plant.bits, self._sweep),
        )
        """:class:`~dzarm.envs.kernels.ArmState`, ``StepSetup``, ``StepOutputs`` and ``Twins``
        of :meth:`kernel_arguments`, as tuples."""

    @property
    def _blocks(self) -> FloatArray | None:
        """The arms' standard normals (N, NOISE_BLOCK, 4), None until an arm is noisy.

        Replacing it (the first noisy reset, a restored state) rebinds the kernels' arguments.
        """
        return self._noise_blocks

    @_blocks.setter
    def _blocks(self, blocks: FloatArray | None) -> None:
        self._noise_blocks = blocks
        if "_groups" in self.__dict__:
            self._bind()

    @property
    def tips(self) -> bool:
        """Compute :attr:`tip` and :attr:`ref_tip` on every step.

        A caller that derives them from the states afterwards, like the harness's traced runs,
        turns it off: a quarter of the step's transcendental calls (the trig cache of theta2 is
        then not filled).
        """
        return self._tips

    @tips.setter
    def tips(self, value: bool) -> None:
        self._tips = bool(value)
        if "_groups" in self.__dict__:
            self._bind()

    @property
    def dt(self) -> float:
        """:attr:`control_period` under its Gymnasium name (``env.dt``) [s]."""
        return self.control_period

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
        only when they are bit for bit what arm i would compute
        (:func:`dzarm.envs.kernels.twin_link`), so the results never depend on it. By default
        each arm's twin is the arm before it.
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
            raise ValueError(
                f"ArmBatch.twins[{i}] must be -1 or an earlier arm in [0, {i}), "
                f"got {int(values[i])}"
            )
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

        ``Generator(PCG64(SeedSequence(seed, spawn_key=(salt,))))``, about 20 us. (A cache of
        the seed words saved nothing measurable: ``reset(seed=k)`` with new k runs at 31k/s
        without it, 29.5k/s with it; the test suite's 300 seeded resets are 0.4% of its time.)
        """
        sequence = np.random.SeedSequence(seed, spawn_key=(scenario.seed_salt,))
        return np.random.Generator(np.random.PCG64(sequence))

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
        noisy = sampler.noisy and v[sampler.noise_slot] > 0.0
        if noisy:
            if self._blocks is None:
                self._blocks = np.zeros((self.num_arms, NOISE_BLOCK, 4))
            self._blocks[i] = rng.standard_normal((NOISE_BLOCK, 4))
        override = initial_state is not None
        if override:
            self._x0[:] = initial_state
        arm_state, _, outputs, twins = self._groups
        beta = sampler.beta if arm is None else arm.beta
        episode = (i, v, beta, sampler.start_plan, self._x0, override, noisy)
        start_kernel(*episode, arm_state, self.plant.packed, outputs, twins[1])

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
        """What :func:`step_kernel` takes after ``arms`` and ``action``, in order.

        ``(arm, plant, setup, out, twins)``: the plant rows (:attr:`PlantBatch.packed`) and
        plain tuples in the order of :class:`~dzarm.envs.kernels.ArmState`,
        :class:`~dzarm.envs.kernels.StepSetup`, :class:`~dzarm.envs.kernels.StepOutputs` and
        :class:`~dzarm.envs.kernels.Twins` (``ArmState(*arm).state`` names them in Python; a
        kernel unpacks them). The batch's own arrays, so a compiled caller that steps them
        leaves the batch as :meth:`step` would (the step counts its calls in ``twins``' sweep).
        Valid until the next reset (a reset may allocate the noise blocks). ``parallel``: for
        :data:`step_kernel_parallel`, whose threads must not read another arm's terms (no
        twins).
        """
        arm, setup, out, twins = self._groups
        if parallel:
            twins = (self._no_twins, *twins[1:])
        return arm, self.plant.packed, setup, out, twins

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
        step_kernels()[parallel](arms, action, *self.kernel_arguments(parallel))
