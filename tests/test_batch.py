"""The batch simulator's fast paths: vector episode draws, seeded generators, mixed batches.

Each fast path is checked against the plain computation it replaces, bit for bit.
"""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import dzarm.envs  # noqa: F401  (registers the ids)
from dzarm.envs import SCENARIOS, Range, Scenario
from dzarm.envs import kernels as batch_module
from dzarm.envs.batch import ArmBatch, PlantBatch
from dzarm.envs.dynamics import tip_position
from dzarm.envs.episodes import EpisodeBook
from dzarm.envs.params import (
    DeadZoneParams,
    PointToPoint,
    SensorNoise,
    SineSum,
    TrackedReference,
    Truth,
)
from dzarm.envs.scenarios import EpisodeSpec, PointToPointDraw, ReferenceMix, SineSumDraw


def per_field_sample(sc: Scenario, rng: np.random.Generator) -> EpisodeSpec:
    """The episode draw as it was written before the vector draws: one call per field."""
    payload = float(sc.payload.sample(rng))
    arm = sc.arm.scaled(float(sc.mass_scale.sample(rng))).with_payload(payload)
    b_scale, mu_scale = sc.deadzone_scale.sample(rng, 4), sc.slope_scale.sample(rng, 2)
    dz = sc.deadzone
    deadzone = DeadZoneParams(
        b_r=tuple(np.asarray(dz.b_r) * b_scale[:2]),
        b_l=tuple(np.asarray(dz.b_l) * b_scale[2:]),
        mu_r=tuple(np.asarray(dz.mu_r) * mu_scale),
        mu_l=tuple(np.asarray(dz.mu_l) * mu_scale),
    )
    d = sc.disturbance
    k = float(sc.disturbance_scale.sample(rng))
    disturbance = replace(
        d,
        l2_amplitude=tuple(k * np.asarray(d.l2_amplitude)),
        persistent_amplitude=tuple(k * np.asarray(d.persistent_amplitude)),
    )
    if sc.random_phase and d.active:
        phases = rng.uniform(0.0, 2.0 * np.pi, 4)
        disturbance = replace(
            disturbance, l2_phase=tuple(phases[:2]), persistent_phase=tuple(phases[2:])
        )
    n = float(sc.noise_scale.sample(rng))
    noise = SensorNoise(sc.noise.theta_std * n, sc.noise.dtheta_std * n)
    theta_offset = sc.initial.theta_offset.sample(rng, 2)
    dtheta_offset = sc.initial.dtheta_offset.sample(rng, 2)
    reference = per_field_reference(sc.reference, rng)
    qd, dqd, _ = reference(0.0)
    dq0 = dqd if sc.initial.rule == "reference" else np.zeros(2)
    x0 = np.concatenate([qd + theta_offset, dq0 + dtheta_offset])
    return EpisodeSpec(
        truth=Truth(arm=arm, deadzone=deadzone, disturbance=disturbance, payload=payload),
        noise=noise,
        initial_state=(float(x0[0]), float(x0[1]), float(x0[2]), float(x0[3])),
        reference=reference,
    )


def _one(r: Range, rng: np.random.Generator) -> float:
    return float(r.sample(rng))


def per_field_reference(source: Any, rng: np.random.Generator) -> TrackedReference:
    """The reference draw field by field, after the plant's: a mix's choice, then every
    option's draw (each option draws, the choice picks one), fixed references drawing nothing."""
    if isinstance(source, ReferenceMix):
        choice = _one(Range(0.0, 1.0), rng) if len(source.options) > 1 else 0.0
        drawn = [per_field_reference(option, rng) for _, option in source.options]
        weights = np.array([w for w, _ in source.options])
        thresholds = np.cumsum(weights) / weights.sum()
        return drawn[min(int(np.sum(choice >= thresholds)), len(drawn) - 1)]
    if isinstance(source, SineSumDraw):
        offset = (_one(source.offset[0], rng), _one(source.offset[1], rng))
        parts = [
            [
                _one(r, rng)
                for r in (
                    *source.amplitude,
                    source.frequency,
                    source.frequency,
                    source.phase,
                    source.phase,
                )
            ]
            for _ in range(source.components)
        ]
        return SineSum(
            offset=offset,
            amplitude=tuple((p[0], p[1]) for p in parts),
            frequency=tuple((p[2], p[3]) for p in parts),
            phase=tuple((p[4], p[5]) for p in parts),
        )
    if isinstance(source, PointToPointDraw):
        move, rest = _one(source.move_seconds, rng), _one(source.rest_seconds, rng)
        waypoints = tuple(
            (_one(source.position[0], rng), _one(source.position[1], rng))
            for _ in range(source.waypoints)
        )
        return PointToPoint(waypoints=waypoints, move_seconds=move, rest_seconds=rest)
    return source


EXTRA = [
    replace(SCENARIOS["randomized"], name="mass-only", payload=Range.fixed(0.0)),
    replace(
        SCENARIOS["randomized"],
        name="fixed-payload",
        payload=Range.fixed(0.4),
        random_phase=False,
        initial=dataclasses.replace(SCENARIOS["paper-rest"].initial),
    ),
]


@pytest.mark.parametrize("scenario", [*SCENARIOS.values(), *EXTRA], ids=lambda s: s.name)
def test_vector_draws_are_the_per_field_draws(scenario: Scenario) -> None:
    """One rng.random(count) per episode gives every value (and type) the per-field calls
    gave, and leaves the generator where they left it."""
    for seed in range(60):
        old_rng, new_rng = np.random.default_rng(seed), np.random.default_rng(seed)
        old, new = per_field_sample(scenario, old_rng), scenario.sample(new_rng)
        assert new == old and repr(new) == repr(old) and hash(new) == hash(old)
        assert old_rng.random() == new_rng.random()


@pytest.mark.parametrize("name", ["paper", "randomized", "test-mixed", "test-sensor-noise",
                                  "test-reference", "test-point-to-point",
                                  "randomized-references"])  # fmt: skip
def test_reset_arm_writes_what_plant_set_wrote(name: str) -> None:
    """The compiled episode write gives the arrays PlantBatch.set and the old observation."""
    scenario = SCENARIOS[name]
    sim = ArmBatch(3, scenario)
    sim.restart(np.arange(3), [5, 6, 7])
    for i, episode in enumerate(sim.episodes):
        assert episode == scenario.sample(ArmBatch.seeded_rng(scenario, 5 + i))
        ref = PlantBatch.empty(1)
        noise = episode.noise
        ref.set(
            0,
            episode.truth,
            episode.reference,
            scenario.torque_limit,
            (noise.theta_std, noise.theta_std, noise.dtheta_std, noise.dtheta_std),
        )
        assert np.array_equal(sim.plant.packed[i], ref.packed[0])
        assert np.array_equal(sim.state[i], episode.initial_state)
        assert np.array_equal(sim.obs[i, 4:6], episode.reference(0.0)[0])
        assert (sim.obs[i, :4] != sim.state[i]).any() == noise.active


def test_seeded_rng_is_the_seed_sequence_stream() -> None:
    for name, seed in [("paper", 0), ("randomized", 7), ("test-mixed", 2**40)]:
        sc = SCENARIOS[name]
        plain = np.random.SeedSequence(seed, spawn_key=(sc.seed_salt,))
        rng = ArmBatch.seeded_rng(sc, seed)
        expected = np.random.Generator(np.random.PCG64(plain)).bit_generator.state
        assert rng.bit_generator.state == expected


def test_single_env_seeded_reset_repeats_and_records_the_seed() -> None:
    env = gym.make("dzarm/DeadZoneArm-randomized-v1")
    first, _ = env.reset(seed=3)
    follow, _ = env.reset()  # continues seed 3's stream
    again, info = env.reset(seed=3)
    assert np.array_equal(first, again) and not np.array_equal(first, follow)
    assert env.unwrapped.np_random_seed == 3
    scenario = SCENARIOS["randomized"]
    assert info["truth"] == scenario.sample(ArmBatch.seeded_rng(scenario, 3)).truth
    env.reset()
    assert np.array_equal(env.reset()[0], env.reset(seed=3)[0]) is False


def test_a_batch_of_scenarios_needs_one_timing() -> None:
    slow = replace(
        SCENARIOS["paper"], name="slow", time=replace(SCENARIOS["paper"].time, control_period=1e-3)
    )
    with pytest.raises(ValueError, match="share a control period"):
        ArmBatch(2, [SCENARIOS["paper"], slow])
    with pytest.raises(ValueError, match="2 scenarios"):
        ArmBatch(2, [SCENARIOS["paper"]])
    mixed = ArmBatch(2, [SCENARIOS["paper"], SCENARIOS["sensor-noise"]])
    mixed.restart(np.arange(2), [0, 0])
    alone = ArmBatch(1, SCENARIOS["sensor-noise"])
    alone.restart([0], [0])
    action = np.ones((2, 2))
    for _ in range(600):  # past two noise blocks
        mixed.step(action)
        alone.step(action[:1])
    assert np.array_equal(mixed.obs[1], alone.obs[0]) and mixed.t[0] == mixed.t[1] == alone.t[0]


@pytest.mark.parametrize("substeps", [1, 3])
def test_cached_trig_and_skipped_tips_leave_the_step_bit_identical(substeps: int) -> None:
    """The step reuses cos/sin(theta2) of the last tip; a cold cache or tips off change nothing."""
    scenario = SCENARIOS["randomized"]
    scenario = replace(scenario, time=replace(scenario.time, substeps=substeps))
    runs = {}
    for mode in ("cached", "cold", "no tips"):
        sim = ArmBatch(4, scenario)
        sim.restart(np.arange(4), [0, 1, 2, 3])
        sim.tips = mode != "no tips"
        rng = np.random.default_rng(5)
        rows = []
        for _ in range(200):
            if mode == "cold":
                sim._trig[:] = np.nan
            sim.step(rng.uniform(-3.0, 3.0, (4, 2)))
            rows.append(np.concatenate([sim.state, sim.obs, sim.reward[:, None]], axis=1))
        runs[mode] = np.array(rows)
        if sim.tips:
            np.testing.assert_allclose(
                sim.tip, tip_position(sim.state[:, :2], sim.plant.lengths), atol=1e-15
            )
    assert np.array_equal(runs["cached"], runs["cold"])
    assert np.array_equal(runs["cached"], runs["no tips"])


def test_stepping_an_index_list_freezes_the_others() -> None:
    sim = ArmBatch(3, SCENARIOS["sensor-noise"])
    sim.restart(np.arange(3), [0, 1, 2])
    frozen = sim.obs[1].copy(), sim._cursor[1]
    sim.step(np.zeros((3, 2)), arms=np.array([0, 2]))
    assert np.array_equal(sim.obs[1], frozen[0]) and sim._cursor[1] == frozen[1]
    assert sim.t.tolist() == [5e-4, 0.0, 5e-4]
    with pytest.raises(ValueError, match="not both"):
        sim.step(np.zeros((3, 2)), np.ones(3, dtype=bool), arms=np.array([0]))


def test_advance_arms_is_advance() -> None:
    rng = np.random.default_rng(0)
    a, b = EpisodeBook(6, [3, 5, 1, 4, 2, 6]), EpisodeBook(6, [3, 5, 1, 4, 2, 6])
    a.start(np.arange(6))
    b.start(np.arange(6))
    for _ in range(7):
        diverged = rng.random(6) < 0.15
        arms = np.flatnonzero(b.active)
        terminated, truncated = a.advance(diverged)
        b.advance_arms(arms, diverged)
        assert np.array_equal(a.active, b.active) and np.array_equal(a.steps, b.steps)
        assert np.array_equal(terminated[arms], b.terminated[arms])
        assert np.array_equal(truncated[arms], b.truncated[arms])


def test_advance_one_is_advance_then_standing() -> None:
    """The single env's scalar path: the same counts and flags as advance while active, and
    what stands (diverged, at its limit; no more steps counted) once stepped past the end."""
    rng = np.random.default_rng(1)
    for limit in (1, 2, 5):
        a, b = EpisodeBook(1, limit), EpisodeBook(1, limit)
        a.start(0)
        b.start(0)
        for _ in range(8):
            diverged = np.array([rng.random() < 0.2])
            if a.active[0]:
                terminated, truncated = a.advance(diverged)
            else:
                terminated, truncated = diverged.copy(), a.steps >= a.limit
            assert b.advance_one(0, bool(diverged[0])) == (bool(terminated[0]), bool(truncated[0]))
            assert np.array_equal(a.active, b.active) and np.array_equal(a.steps, b.steps)


def test_episodes_can_be_set_back(tmp_path: Any) -> None:
    """What a training snapshot does: read every episode, set the list back."""
    sim = ArmBatch(2, SCENARIOS["randomized"])
    sim.restart(np.arange(2), [0, 1])
    episodes = list(sim.episodes)
    sim.restart(np.arange(2), [2, 3])
    sim.episodes = episodes
    assert sim.episodes == episodes and sim.episode(1) is episodes[1]


def test_parallel_from_reads_a_count_of_arms_or_refuses_clearly() -> None:
    from dzarm.envs.batch import _parallel_from

    assert _parallel_from("0") is None and _parallel_from("1024") == 1024
    for bad in ("abc", "-1", "1.5", ""):
        with pytest.raises(ValueError, match="DZARM_PARALLEL_FROM must be an integer >= 0"):
            _parallel_from(bad)


def _twin_run(twins: Any) -> np.ndarray:
    """Rows of every output over 300 steps of a batch whose arms share, or not, their terms."""
    names = [
        "paper",
        "paper",
        "disturbance",
        "disturbance",
        "randomized",
        "test-reference",
        "test-reference",
        "paper",
    ]
    sim = ArmBatch(len(names), [SCENARIOS[n] for n in names])
    if twins is not None:
        sim.twins = twins
    sim.restart(np.arange(len(names)), [0, 0, 3, 3, 1, 2, 2, 5])
    rng = np.random.default_rng(9)
    rows = []
    for k in range(300):
        arms = np.arange(len(names)) if k % 7 else np.array([0, 2, 3, 5, 7])  # some frozen
        if k == 100:
            sim.restart([1], [None, 0] + [None] * 6)  # arm 0's episode again, 100 steps behind
        sim.step(rng.uniform(-3.0, 3.0, (len(names), 2)), arms=arms)
        rows.append(
            np.concatenate(
                [sim.state, sim.obs, sim.applied, sim.tip, sim.ref_tip, sim.reward[:, None]], axis=1
            )
        )
    return np.array(rows)


def test_twins_are_a_hint_that_never_changes_a_number() -> None:
    """Arms that reuse an earlier arm's d(t) and reference step bit for bit as if they did not.

    The batch mixes arms with equal episodes (paper twice, the same seeds), equal scenarios with
    other draws, arms frozen on some steps and one restarted behind its twin.
    """
    default = _twin_run(None)  # each arm's twin is the one before it
    assert np.array_equal(default, _twin_run(np.full(8, -1)))  # nothing shared
    assert np.array_equal(default, _twin_run([-1, 0, 0, 2, 0, 0, 5, 1]))  # other hints
    assert np.isfinite(default).all()


def _link_run(twins: list[int], forged: int | None = None) -> np.ndarray:
    """Two ``test-disturbance`` arms on one episode, then arm 0 (the twin) alone on another.

    Arm 0 restarts after one step and takes one step on its own, so both arms are again at
    t = dt, on different disturbances, and arm 1 has not restarted. ``forged``: arm 1's link
    flags are overwritten with it before each step.
    """
    sim = ArmBatch(2, SCENARIOS["test-disturbance"])
    sim.twins = twins
    sim.restart([0, 1], [3, 3])
    rows = []
    for k in range(40):
        if k == 1:
            sim.restart([0], [4, None])
        if forged is not None:
            sim._links[1, batch_module.LINK_FLAGS] = forged
        sim.step(np.full((2, 2), 2.0), arms=np.array([0]) if k == 1 else None)
        rows.append(np.concatenate([sim.state, sim.obs], axis=1))
    return np.array(rows)


def test_twin_links_are_found_once_per_pair_of_episodes() -> None:
    """The plant columns of arm and twin are compared once per pair of episodes, not per step.

    Equal episodes link on every shared term; when the twin starts another episode its
    follower compares again (same numbers as with no twin); and the stored flags are what
    the step uses: forged flags share the twin's d(t) and change the numbers.
    """
    sim = ArmBatch(2, SCENARIOS["test-disturbance"])
    sim.restart([0, 1], [3, 3])
    links = sim._links
    assert links[1, batch_module.LINK_FLAGS] == batch_module.UNKNOWN_LINK
    sim.step(np.zeros((2, 2)))
    every = batch_module.SAME_DISTURBANCE | batch_module.SAME_REFERENCE | batch_module.SAME_LENGTHS
    assert links[1, batch_module.LINK_FLAGS] == every
    assert links[1, batch_module.LINK_SEEN] == links[0, batch_module.LINK_EPISODE] == 1
    sim.twins = [-1, 0]  # a new hint forgets what was found
    assert links[1, batch_module.LINK_FLAGS] == batch_module.UNKNOWN_LINK

    alone = _link_run([-1, -1])
    linked = _link_run([-1, 0])
    assert np.array_equal(alone, linked) and np.isfinite(alone).all()
    assert not np.array_equal(alone[:, 0], alone[:, 1])  # the two disturbances differ
    assert not np.array_equal(_link_run([-1, 0], forged=every), alone)


def _restored_run(twins: list[int]) -> np.ndarray:
    sim = ArmBatch(2, SCENARIOS["test-disturbance"])
    sim.twins = twins
    sim.restart([0, 1], [3, 3])
    sim.step(np.full((2, 2), 2.0))  # linked on every term
    other = ArmBatch(2, SCENARIOS["test-disturbance"])
    other.restart([0, 1], [4, 3])
    sim.restore_plant({"disturbance": other.plant.disturbance})  # arm 0's changes
    rows = []
    for _ in range(20):
        sim.step(np.full((2, 2), 2.0))
        rows.append(np.concatenate([sim.state, sim.obs], axis=1))
    return np.array(rows)


def test_a_restored_plant_is_compared_again() -> None:
    """The one plant write besides a reset (a resumed training state) forgets the links."""
    assert np.array_equal(_restored_run([-1, 0]), _restored_run([-1, -1]))
    with pytest.raises(ValueError, match="no plant field 'mass'; the fields are beta, lengths"):
        ArmBatch(1, SCENARIOS["paper"]).restore_plant({"mass": np.ones(1)})


def test_the_plant_of_a_batch_is_written_by_resets_only() -> None:
    import copy

    sim = ArmBatch(2, SCENARIOS["paper"])
    sim.restart([0, 1], [0, 0])
    with pytest.raises(ValueError, match="read-only"):
        sim.plant.disturbance[1, 0, 0] = 1.0
    twin = copy.deepcopy(sim)
    with pytest.raises(ValueError, match="read-only"):
        twin.plant.beta[0] = 1.0


def test_twins_are_checked() -> None:
    sim = ArmBatch(3, SCENARIOS["paper"])
    assert sim.twins.tolist() == [-1, 0, 1]
    for bad, match in [
        ([0, 0, 1], r"twins\[0\]"),
        ([-1, 2, 1], r"twins\[1\]"),
        ([-1, 0, -2], r"twins\[2\]"),
        ([-1, 0], "3 integers"),
        ([-1.0, 0.0, 1.0], "3 integers"),
    ]:
        with pytest.raises(ValueError, match=match):
            sim.twins = bad
    assert sim.twins.tolist() == [-1, 0, 1]


class _CountingRng:
    """A generator that counts its noise-block draws (what ``ArmBatch._refill`` calls)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng, self.blocks = rng, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.rng, name)

    def standard_normal(self, *args: Any, **kwargs: Any) -> Any:
        self.blocks += 1
        return self.rng.standard_normal(*args, **kwargs)


def _noise_run(share: bool) -> tuple[np.ndarray, list[Any], int]:
    """700 steps (three noise blocks) of noisy arms, some with equal streams, and the draws."""
    names = ["test-sensor-noise"] * 4 + ["test-healthy-noisy", "paper"]
    sim = ArmBatch(len(names), [SCENARIOS[n] for n in names])
    sim.twins = [-1, 0, 1, 0, 3, 4]
    sim.share_noise = share
    sim.restart(np.arange(len(names)), [0, 0, 1, 0, 0, 0])
    rngs = [_CountingRng(r) for r in sim.rngs]  # type: ignore[arg-type]
    sim.rngs = rngs  # type: ignore[assignment]
    rng = np.random.default_rng(4)
    rows, draws = [], 0
    for k in range(700):
        if k == 300:  # arm 3 restarts on arm 0's stream, 300 steps (one block and a bit) behind
            draws += rngs[3].blocks
            sim.restart([3], [None, None, None, 0, None, None])
            sim.rngs[3] = rngs[3] = _CountingRng(sim.rngs[3])  # type: ignore[arg-type]
        sim.step(rng.uniform(-3.0, 3.0, (len(names), 2)))
        rows.append(np.concatenate([sim.state, sim.obs, sim.reward[:, None]], axis=1))
    states = [r.bit_generator.state for r in rngs]
    return np.array(rows), states, draws + sum(r.blocks for r in rngs)


def test_shared_noise_blocks_are_the_blocks_each_arm_would_draw() -> None:
    """Twins on one stream copy a block instead of drawing it: same numbers, same streams after."""
    alone, alone_states, alone_draws = _noise_run(share=False)
    shared, shared_states, shared_draws = _noise_run(share=True)
    assert np.array_equal(alone, shared) and np.isfinite(shared).all()
    assert alone_states == shared_states  # each generator ends where drawing would leave it
    # 10 refills: arms 0, 1, 2 and 4 at steps 256 and 512, arm 3 at 256 and (restarted) 556.
    # Arm 1 copies both of arm 0's, arm 3 the first (then it is behind); arm 2 (seed 1) and
    # arm 4 (another scenario: another salt) are on other streams.
    assert (alone_draws, shared_draws) == (10, 7)
    assert not np.array_equal(alone[:, 0, 4:8], alone[:, 2, 4:8])  # seed 1: other noise


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_batch_keeps_its_views_and_steps_as_the_original(how: str) -> None:
    """The batch's arrays are views of stacks, the plant's fields and bits views of its row
    array: a copy keeps those links, so its restarts and twin checks see its own numbers."""
    import copy
    import pickle

    names = ["paper", "paper", "randomized", "test-mixed", "test-mixed"]
    sim = ArmBatch(len(names), [SCENARIOS[n] for n in names])
    sim.restart(np.arange(5), [0, 0, 1, 2, 2])
    rng = np.random.default_rng(0)
    for _ in range(30):
        sim.step(rng.uniform(-3.0, 3.0, (5, 2)))
    twin = copy.deepcopy(sim) if how == "deepcopy" else pickle.loads(pickle.dumps(sim))
    assert np.shares_memory(twin.state, twin._stacks[0]) and np.shares_memory(
        twin.tip, twin._stacks[1]
    )
    assert np.shares_memory(twin.plant.bits, twin.plant.packed)
    assert np.shares_memory(twin.plant.beta, twin.plant.packed)
    assert not np.shares_memory(twin.state, sim.state)

    def run(batch: ArmBatch) -> np.ndarray:
        actions = np.random.default_rng(5)
        rows = []
        for k in range(400):
            if k == 50:  # new episodes: the plant rows change, and arm 1 stops twinning arm 0
                batch.restart([1, 4], [None, 7, None, None, 2])
            batch.step(actions.uniform(-3.0, 3.0, (5, 2)))
            rows.append(
                np.concatenate(
                    [batch.state, batch.obs, batch.tip, batch.ref_tip, batch.reward[:, None]],
                    axis=1,
                )
            )
        return np.array(rows)

    expected = run(sim)
    assert np.array_equal(run(twin), expected) and np.isfinite(expected).all()


def test_kernel_arguments_are_the_named_groups_in_order() -> None:
    """The step takes plain tuples; their order is the named tuples' fields."""
    from dzarm.envs.kernels import ArmState, StepOutputs, StepSetup, Twins

    sim = ArmBatch(2, SCENARIOS["test-sensor-noise"])
    sim.restart(np.arange(2), [0, 1])
    arm, plant, setup, out, twins = sim.kernel_arguments()
    a, o, s, w = ArmState(*arm), StepOutputs(*out), StepSetup(*setup), Twins(*twins)
    assert a.t is sim.t and a.trig is sim._trig and a.cursor is sim._cursor
    assert a.state is sim.state and a.noise is sim._noise and a.blocks is sim._blocks
    assert all(getattr(o, name) is getattr(sim, name) for name in StepOutputs._fields)
    assert (s.dt, s.substeps, s.tips) == (sim.dt, sim.time.substeps, True)
    assert w.twin is sim._twin and w.sweep is sim._sweep and plant is sim.plant.packed
    sim.tips = False
    assert StepSetup(*sim.kernel_arguments()[2]).tips is False


def test_replaced_noise_blocks_reach_the_kernel() -> None:
    """A restored state replaces the noise blocks (dzarm.train.state): the step reads them."""
    sim = ArmBatch(2, SCENARIOS["test-sensor-noise"])
    sim.restart(np.arange(2), [0, 1])
    assert sim._blocks is not None and sim.kernel_arguments()[0][5] is sim._blocks
    blocks = np.zeros_like(sim._blocks)
    sim._blocks = blocks
    assert sim.kernel_arguments()[0][5] is blocks
    sim.step(np.zeros((2, 2)))
    assert np.array_equal(sim.obs[:, :4], sim.state)  # zero normals: no noise
