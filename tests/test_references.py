"""The reference family (docs/model.md §2): eq. 49, sums of sinusoids, minimum-jerk moves.

The formulas (derivatives, continuity, rests), eq. 49 bit for bit, the per-episode draws and
their ranges, the env's start on the drawn reference, and what the held-out scenarios ask of a
controller: demands within eq. 49's, the slow reference inside the dead band, and ``hinf-proj``
tracking every one of them.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numba
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dzarm.envs  # noqa: F401  (registers the ids)
from dzarm.envs import SCENARIOS, TEST_SET, DeadZoneArmEnv, Range, Reference, Scenario
from dzarm.envs.batch import ArmBatch
from dzarm.envs.dynamics import (
    MINIMUM_JERK_REFERENCE,
    SINE_REFERENCE,
    SINE_SUM_REFERENCE,
    TRAJECTORY_WIDTH,
    coriolis,
    inertia,
    trajectory,
)
from dzarm.envs.params import PointToPoint, SineSum
from dzarm.envs.scenarios import (
    HELD_OUT_MOVES,
    HELD_OUT_SINES,
    HELD_OUT_SLOW,
    TRAINING_REFERENCES,
    PointToPointDraw,
    ReferenceMix,
    SineSumDraw,
    reference_options,
)
from dzarm.eval.harness import EpisodeResult, run_batch

NEW = ["test-reference", "test-point-to-point", "test-slow"]
DRAWN = [*NEW, "randomized-references"]
CHECKER_WARNINGS = [
    r".*symmetric and normalized",
    r".*minimum value is -infinity",
    r".*maximum value is infinity",
    r".*action space has dtype float64",
]
"""The checker's design-choice warnings that tests/test_env.py allows (unbounded Box, float64)."""
EQ49_PEAKS = np.array([[0.9, 1.8], [3.6, 7.2], [14.4, 28.8]])
"""Eq. 49's peak |theta_d|, |dtheta_d|, |ddtheta_d| per joint [rad, rad/s, rad/s^2]."""
TRAINING_DRAWS = [r for _, r in TRAINING_REFERENCES.options if not isinstance(r, Reference)]


def _references(name: str, seeds: range = range(100)) -> list[Any]:
    sampler = SCENARIOS[name].sampler
    return [sampler.reference(sampler.draw(np.random.default_rng(s))) for s in seeds]


def _examples() -> list[Any]:
    """Fixed references of every kind: eq. 49, the issue's draws, and corner cases."""
    three = SineSum(
        offset=(0.2, -0.1),
        amplitude=((0.1, 0.2), (0.0, 0.3), (0.25, 0.0)),
        frequency=((3.0, 1.0), (2.0, 3.5), (0.5, 0.7)),
        phase=((0.0, 1.0), (2.0, -3.0), (6.0, 0.5)),
    )
    no_rest = PointToPoint(
        waypoints=((0.1, -0.4), (-0.3, 0.9), (0.4, 0.0)), move_seconds=0.7, rest_seconds=0.0
    )
    return [
        Reference(),
        Reference(amplitude=(0.5, -1.0), frequency=2.0),
        SineSum(),
        three,
        PointToPoint(),
        no_rest,
        *_references("test-reference", range(3)),
        *_references("test-point-to-point", range(3)),
        *_references("randomized-references", range(8)),
    ]


# --- the formulas ------------------------------------------------------------------------------


@pytest.mark.parametrize("reference", _examples(), ids=lambda r: type(r).__name__)
def test_rates_are_the_derivatives_of_the_angles(reference: Any) -> None:
    """Central differences (h = 1 us) of theta_d give dtheta_d, of dtheta_d give ddtheta_d.

    A move's jerk jumps at its ends, which bounds the second difference's error near them by
    h jerk ~ 1e-4 rad/s^2; a wrong factor would be off by the size of the signal (~1-30)."""
    t = np.random.default_rng(0).uniform(1e-3, 12.0, 3000)
    h = 1e-6
    _, dqd, ddqd = reference(t)
    plus, minus = reference(t + h), reference(t - h)
    np.testing.assert_allclose((plus[0] - minus[0]) / (2 * h), dqd, rtol=0, atol=1e-7)
    np.testing.assert_allclose((plus[1] - minus[1]) / (2 * h), ddqd, rtol=0, atol=1e-3)
    assert np.abs(dqd).max() > 0.05 and np.abs(ddqd).max() > 0.01  # the reference moves


def _moves(reference: PointToPoint) -> tuple[list[float], list[float]]:
    """The times each move starts and ends, over two cycles (the wrap to waypoint 0 included)."""
    cycle = reference.rest_seconds + reference.move_seconds
    segments = range(2 * len(reference.waypoints))
    starts = [n * cycle + reference.rest_seconds for n in segments]
    return starts, [n * cycle + cycle for n in segments]


MOVES = [PointToPoint(), *_references("test-point-to-point", range(5))]


@pytest.mark.parametrize("reference", MOVES)
def test_minimum_jerk_is_continuous_at_the_ends_of_every_move(reference: PointToPoint) -> None:
    """theta_d, dtheta_d and ddtheta_d agree 1 ns either side of every move's start and end
    (a cubic would jump by 6 D / T^2 ~ 10 rad/s^2 in acceleration), and rates and
    accelerations vanish there."""
    starts, ends = _moves(reference)
    edges = np.array(starts + ends)
    eps = 1e-9
    before, after, at = reference(edges - eps), reference(edges + eps), reference(edges)
    for k, tol in enumerate((1e-7, 1e-7, 1e-5)):  # angle, rate, acceleration
        np.testing.assert_allclose(before[k], after[k], rtol=0, atol=tol)
    np.testing.assert_allclose(at[1], 0.0, atol=1e-7)
    np.testing.assert_allclose(at[2], 0.0, atol=1e-5)


@pytest.mark.parametrize("reference", MOVES)
def test_rests_are_at_rest_on_their_waypoint(reference: PointToPoint) -> None:
    """Through each rest, over two cycles: theta_d is the waypoint exactly, rates and
    accelerations are exactly 0; each move ends exactly on the next waypoint, the last on the
    first."""
    cycle, rest = reference.rest_seconds + reference.move_seconds, reference.rest_seconds
    waypoints = np.array(reference.waypoints)
    for n in range(2 * len(waypoints)):
        t = n * cycle + np.linspace(1e-9, rest - 1e-9, 50)
        qd, dqd, ddqd = reference(t)
        assert np.array_equal(qd, np.tile(waypoints[n % len(waypoints)], (50, 1)))
        assert np.all(dqd == 0.0) and np.all(ddqd == 0.0)
    # mid-move the arm is between its waypoints, and moving
    qd, dqd, _ = reference(rest + reference.move_seconds / 2)
    np.testing.assert_allclose(qd, waypoints[:2].mean(axis=0), atol=1e-12)  # s(1/2) = 1/2
    assert np.abs(dqd).max() > 0.0


def test_a_move_follows_the_quintic_and_peaks_as_its_bounds_say() -> None:
    reference = PointToPoint(
        waypoints=((0.0, 0.0), (1.0, -2.0)), move_seconds=0.5, rest_seconds=0.25
    )
    tau = np.linspace(0.0, 1.0, 2001)
    qd, dqd, ddqd = reference(0.25 + 0.5 * tau)
    np.testing.assert_allclose(qd[:, 0], 10 * tau**3 - 15 * tau**4 + 6 * tau**5, atol=1e-12)
    np.testing.assert_allclose(qd[:, 1], -2 * qd[:, 0], atol=1e-12)
    assert np.abs(dqd[:, 0]).max() == pytest.approx(1.875 / 0.5, rel=1e-6)
    assert np.abs(ddqd[:, 0]).max() == pytest.approx(10 / math.sqrt(3) / 0.25, rel=1e-5)


@pytest.mark.parametrize("reference", [Reference(), Reference((0.7, -1.3), 3.3)], ids=str)
def test_eq_49_is_bit_for_bit_the_formula_it_always_was(reference: Reference) -> None:
    """The env's theta_d, dtheta_d, ddtheta_d are eq. 49's products as they were written
    before the reference family (compiled here, so with the same sin and cos), at every
    step's time; ``trajectory`` (the compiled evaluator of the family) gives them too. (At
    w = 4 a reordered product rounds the same, as x 4 is exact; hence w = 3.3 too.)"""

    @numba.njit
    def eq49(a1: float, a2: float, w: float, t: np.ndarray, out: np.ndarray) -> None:
        for n in range(t.shape[0]):
            sin, cos = np.sin(w * t[n]), np.cos(w * t[n])
            out[n, 0], out[n, 2], out[n, 4] = a1 * sin, a1 * w * cos, -a1 * w * w * sin
            out[n, 1], out[n, 3], out[n, 5] = a2 * sin, a2 * w * cos, -a2 * w * w * sin

    env = DeadZoneArmEnv(replace(SCENARIOS["paper"], reference=reference))
    obs, info = env.reset(seed=0)
    times, observed = [info["time"]], [obs[4:10]]
    for _ in range(4000):
        obs, *_, info = env.step(np.array([3.0, -0.5]))
        times.append(info["time"])
        observed.append(obs[4:10])
    t = np.array(times)
    expected = np.empty((len(t), 6))
    eq49(*reference.amplitude, reference.frequency, t, expected)
    assert np.array_equal(np.array(observed), expected)
    qd, dqd, ddqd = trajectory(SINE_REFERENCE, reference.as_row(), t)
    assert np.array_equal(np.concatenate([qd, dqd, ddqd], axis=1), expected)


def test_an_eq_49_arm_is_unchanged_beside_arms_of_other_kinds() -> None:
    mixed = ArmBatch(4, [SCENARIOS[n] for n in ("paper", *NEW)])
    mixed.restart(np.arange(4), [0, 0, 0, 0])
    alone = ArmBatch(1, SCENARIOS["paper"])
    alone.restart([0], [0])
    kinds = [SINE_REFERENCE, SINE_SUM_REFERENCE, MINIMUM_JERK_REFERENCE, SINE_SUM_REFERENCE]
    assert mixed.plant.reference_kind.tolist() == kinds
    for _ in range(500):
        mixed.step(np.tile([2.5, 0.6], (4, 1)))
        alone.step(np.array([[2.5, 0.6]]))
    assert np.array_equal(mixed.obs[0], alone.obs[0])
    assert np.array_equal(mixed.state[0], alone.state[0])


def test_the_scale_rows() -> None:
    """Eq. 49's is exactly [A1, A2, w]; the others bound |theta_d_j| (a point-to-point
    reference attains it at a waypoint) with a frequency > 0."""
    assert Reference().scale.tolist() == [0.9, -1.8, 4.0]
    t = np.linspace(0.0, 60.0, 120_001)
    for reference in [r for r in _examples() if not isinstance(r, Reference)]:
        scale = reference.scale
        assert scale.shape == (3,) and np.all(scale > 0.0)
        peak = np.abs(reference(t)[0]).max(axis=0)
        assert np.all(peak <= scale[:2] * (1 + 1e-12))
        if isinstance(reference, PointToPoint):
            np.testing.assert_array_equal(peak, scale[:2])
            assert scale[2] == math.pi / reference.move_seconds
    sines = SineSum(
        offset=(0.1, 0.0),
        amplitude=((0.2, 0.0), (0.3, 0.5)),
        frequency=((1.0, 9.0), (2.0, 3.0)),
        phase=((0.0, 0.0), (0.0, 0.0)),
    )
    # A = |c| + sum |A_k|; w = the larger of (0.2 * 1 + 0.3 * 2) / 0.5 and (0.5 * 3) / 0.5
    np.testing.assert_allclose(sines.scale, [0.6, 0.5, 3.0])


def test_every_kind_round_trips_through_its_row() -> None:
    for reference in _examples():
        row = reference.as_row()
        assert row.shape == (TRAJECTORY_WIDTH,)
        if isinstance(reference, SineSum):
            assert SineSum.from_row(row, reference.components) == reference
        elif isinstance(reference, PointToPoint):
            assert PointToPoint.from_row(row) == reference


# --- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: SineSum(amplitude=()), r"SineSum\.amplitude must have 1 to 3 pairs"),
        (
            lambda: SineSum(
                amplitude=((0.1, 0.1),) * 4, frequency=((1.0, 1.0),) * 4, phase=((0.0, 0.0),) * 4
            ),
            r"SineSum\.amplitude must have 1 to 3",
        ),
        (lambda: SineSum(frequency=((1.0, 0.0),)), r"SineSum\.frequency\[0\]\[1\] must be > 0"),
        (lambda: SineSum(amplitude=((math.nan, 0.1),)), r"SineSum\.amplitude\[0\]\[0\] must be"),
        (lambda: SineSum(amplitude=((0.1,),)), r"SineSum\.amplitude\[0\] must have one value"),
        (lambda: SineSum(phase=((0.0, 0.0), (0.0, 0.0))), r"one pair per component each"),
        (lambda: SineSum(offset=(0.0, math.inf)), r"SineSum\.offset\[1\] must be finite"),
        (lambda: SineSum(amplitude=0.3), r"SineSum\.amplitude must be a tuple of pairs"),
        (lambda: PointToPoint(waypoints=((0.0, 0.0),)), r"waypoints must have 2 to 6 pairs"),
        (lambda: PointToPoint(waypoints=((0.0, 0.0),) * 7), r"waypoints must have 2 to 6"),
        (lambda: PointToPoint(move_seconds=0.0), r"PointToPoint\.move_seconds must be > 0"),
        (lambda: PointToPoint(rest_seconds=-0.1), r"PointToPoint\.rest_seconds must be >= 0"),
        (
            lambda: PointToPoint(waypoints=((0.0, math.nan), (1.0, 1.0))),
            r"PointToPoint\.waypoints\[0\]\[1\] must be finite",
        ),
        (lambda: SineSumDraw(components=0), r"SineSumDraw\.components must be an integer >= 1"),
        (lambda: SineSumDraw(components=4), r"SineSumDraw\.components must be .*<= 3"),
        (lambda: SineSumDraw(frequency=Range(0.0, 1.0)), r"SineSumDraw\.frequency must be > 0"),
        (
            lambda: SineSumDraw(amplitude=(Range(-0.1, 0.1), Range(0.0, 0.1))),
            r"SineSumDraw\.amplitude\[0\] must be >= 0",
        ),
        (lambda: SineSumDraw(offset=Range(0.0, 0.1)), r"SineSumDraw\.offset must be a pair"),
        (lambda: PointToPointDraw(waypoints=1), r"PointToPointDraw\.waypoints must be"),
        (
            lambda: PointToPointDraw(move_seconds=Range(0.0, 1.0)),
            r"PointToPointDraw\.move_seconds must be > 0",
        ),
        (
            lambda: PointToPointDraw(rest_seconds=Range(-1.0, 1.0)),
            r"PointToPointDraw\.rest_seconds must be >= 0",
        ),
        (lambda: ReferenceMix(options=()), r"ReferenceMix\.options must be a tuple of 1 to 4"),
        (lambda: ReferenceMix(options=((1.0, Reference()),) * 5), r"1 to 4"),
        (lambda: ReferenceMix(options=((0.0, Reference()),)), r"weight must be > 0"),
        (
            lambda: ReferenceMix(options=((1.0, TRAINING_REFERENCES),)),
            r"must hold a fixed reference or a draw",
        ),
        (lambda: ReferenceMix(options=((1.0,),)), r"must be a \(weight, reference\) pair"),
        (
            lambda: Scenario(name="x", description="x", reference="eq. 49"),  # type: ignore[arg-type]
            r"Scenario\.reference must be a Reference, SineSum",
        ),
    ],
)
def test_invalid_references_are_refused_by_name(build: Any, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        build()


def test_the_compiled_evaluator_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="unknown reference kind 7"):
        trajectory(7, np.zeros(TRAJECTORY_WIDTH), 0.0)
    with pytest.raises(ValueError, match=r"shape \(20,\)"):
        trajectory(SINE_REFERENCE, np.zeros(3), 0.0)


# --- the draws ---------------------------------------------------------------------------------


def _within(value: float, r: Range) -> bool:
    return r.low <= value <= r.high


def _check_draw(reference: Any, draw: Any) -> None:
    if isinstance(draw, SineSumDraw):
        assert isinstance(reference, SineSum) and reference.components == draw.components
        for j in range(2):
            assert _within(reference.offset[j], draw.offset[j])
            for k in range(draw.components):
                assert _within(reference.amplitude[k][j], draw.amplitude[j])
                assert _within(reference.frequency[k][j], draw.frequency)
                assert _within(reference.phase[k][j], draw.phase)
    else:
        assert isinstance(reference, PointToPoint) and len(reference.waypoints) == draw.waypoints
        assert _within(reference.move_seconds, draw.move_seconds)
        assert _within(reference.rest_seconds, draw.rest_seconds)
        for q in reference.waypoints:
            assert _within(q[0], draw.position[0]) and _within(q[1], draw.position[1])


@pytest.mark.parametrize("name", NEW)
def test_held_out_draws_are_within_their_ranges_and_fill_them(name: str) -> None:
    ((_, draw),) = reference_options(SCENARIOS[name].reference)
    references = _references(name, range(300))
    for reference in references:
        _check_draw(reference, draw)
    # uniform draws reach near both ends of each range (here: every amplitude of joint 1)
    if isinstance(draw, SineSumDraw):
        values = np.array([[a[0] for a in r.amplitude] for r in references]).ravel()
        span = draw.amplitude[0].high - draw.amplitude[0].low
    else:
        values = np.array([r.move_seconds for r in references])
        span = draw.move_seconds.high - draw.move_seconds.low
    assert np.ptp(values) > 0.95 * span


def test_the_training_mix_draws_each_option_about_a_quarter_of_the_time() -> None:
    sampler = SCENARIOS["randomized-references"].sampler
    counts = np.zeros(4)
    for seed in range(800):
        v = sampler.draw(np.random.default_rng(seed))
        option = sampler.option(v)
        counts[option] += 1
        reference = sampler.reference(v)
        _, source = TRAINING_REFERENCES.options[option]
        if isinstance(source, Reference):
            assert reference == Reference()
        else:
            _check_draw(reference, source)
    assert np.all(np.abs(counts - 200) < 4 * math.sqrt(800 * 0.25 * 0.75)), counts


@pytest.mark.parametrize("name", DRAWN)
def test_the_reference_depends_only_on_the_seed(name: str) -> None:
    """One seed, one reference: again, in a single env, and in a batch beside other arms (of
    other scenarios); another seed, another reference."""
    scenario = SCENARIOS[name]
    env = DeadZoneArmEnv(name)
    env.reset(seed=7)
    first, reference = env._sim.episode(0), env.reference
    env.reset(seed=8)
    other = env.reference
    env.reset(seed=7)
    assert first is not None and env.reference == reference != other
    assert first.reference is reference
    batch = ArmBatch(3, [SCENARIOS["test-mixed"], scenario, SCENARIOS["paper"]])
    batch.restart(np.arange(3), [1, 7, 2])
    assert batch.episode(1) == first
    assert first == scenario.sample(ArmBatch.seeded_rng(scenario, 7))


def test_held_out_ranges_do_not_overlap_the_training_ranges() -> None:
    """Every amplitude and frequency range of a held-out sum of sines is disjoint from every
    training one (eq. 49's 0.9 / 1.8 rad and 4 rad/s included); the held-out moves differ in
    number and their durations and rests are disjoint from the training moves'."""

    def apart(a: Range, b: Range) -> bool:
        return a.high < b.low or b.high < a.low

    eq49 = [Range.fixed(4.0)], [Range.fixed(0.9), Range.fixed(1.8)]
    train_sines = [d for d in TRAINING_DRAWS if isinstance(d, SineSumDraw)]
    train_moves = [d for d in TRAINING_DRAWS if isinstance(d, PointToPointDraw)]
    assert len(train_sines) == 2 and len(train_moves) == 1
    for held in (HELD_OUT_SINES, HELD_OUT_SLOW):
        for f in [d.frequency for d in train_sines] + eq49[0]:
            assert apart(held.frequency, f), (held, f)
        for j in range(2):
            for a in [d.amplitude[j] for d in train_sines] + [eq49[1][j]]:
                assert apart(held.amplitude[j], a), (held, j, a)
    for moves in train_moves:
        assert HELD_OUT_MOVES.waypoints != moves.waypoints
        assert apart(HELD_OUT_MOVES.move_seconds, moves.move_seconds)
        assert apart(HELD_OUT_MOVES.rest_seconds, moves.rest_seconds)


def test_randomized_references_is_randomized_with_the_training_references() -> None:
    """The one-line change to train on them, and ``randomized`` itself untouched (eq. 49)."""
    randomized = SCENARIOS["randomized"]
    assert randomized.reference == Reference()
    assert SCENARIOS["randomized-references"] == replace(
        randomized,
        name="randomized-references",
        description=SCENARIOS["randomized-references"].description,
        reference=TRAINING_REFERENCES,
    )
    assert set(NEW) <= set(TEST_SET) and "randomized-references" not in TEST_SET


DRAW_SOURCES = [("test-reference", 0), ("test-point-to-point", 0), ("test-slow", 0),
                *[("randomized-references", o) for o in (1, 2, 3)]]  # fmt: skip


@pytest.mark.parametrize(("name", "option"), DRAW_SOURCES)
def test_demands_stay_within_eq_49s_and_the_divergence_limits(name: str, option: int) -> None:
    """The draw's worst case (every phase lined up, the fastest widest move) is within eq.
    49's per-joint peak rate and acceleration, and its angles within 1.8 rad (the divergence
    limits are 2 pi rad and 50 rad/s); the drawn references stay within that worst case."""
    sampler = SCENARIOS[name].sampler
    draw = sampler.options[option][1]
    assert isinstance(draw, SineSumDraw | PointToPointDraw)
    bounds = draw.peak_bounds()
    assert np.all(bounds[0] <= 1.8) and np.all(bounds[1:] <= EQ49_PEAKS[1:])
    t = np.linspace(0.0, 10.0, 20_001)
    checked = 0
    for seed in range(200):
        v = sampler.draw(np.random.default_rng(seed))
        if sampler.option(v) != option:
            continue  # another option of the training mix
        peaks = np.array([np.abs(x).max(axis=0) for x in sampler.reference(v)(t)])
        assert np.all(peaks <= bounds * (1 + 1e-9)), (seed, peaks, bounds)
        checked += 1
        if checked == 25:
            break
    assert checked == 25


# --- the env on a drawn reference -----------------------------------------------------------


@pytest.mark.parametrize("name", DRAWN)
def test_the_env_starts_on_the_drawn_reference(name: str) -> None:
    """theta(0) = theta_d(0) and dtheta(0) = dtheta_d(0) of the episode's own reference (plus
    the scenario's offsets), observed as such; the controllers' scale row is the reference's."""
    env = DeadZoneArmEnv(name)
    starts = set()
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        episode = env._sim.episode(0)
        assert episode is not None and episode.reference is env.reference
        qd, dqd, ddqd = env.reference(0.0)
        np.testing.assert_array_equal(obs[4:10], np.concatenate([qd, dqd, ddqd]))
        offsets = env.state - np.concatenate([qd, dqd])
        initial = SCENARIOS[name].initial
        assert np.all(
            np.abs(offsets[:2])
            <= max(abs(initial.theta_offset.low), abs(initial.theta_offset.high))
        )
        if name in NEW:  # no offsets: exactly on the reference
            np.testing.assert_array_equal(env.state, np.concatenate([qd, dqd]))
            np.testing.assert_array_equal(obs[:4], env.state)
        np.testing.assert_array_equal(np.asarray(episode.initial_state), env.state)
        np.testing.assert_array_equal(env._sim.plant.reference[0], episode.reference.scale)
        starts.add(tuple(env.state))
    assert len(starts) == 10  # each episode starts somewhere else


def test_a_point_to_point_episode_starts_at_rest_and_later_moves() -> None:
    env = DeadZoneArmEnv("test-point-to-point")
    obs, _ = env.reset(seed=0)
    assert np.all(obs[2:4] == 0.0) and np.all(obs[6:10] == 0.0)
    reference = env.reference
    assert isinstance(reference, PointToPoint)
    steps = round((reference.rest_seconds + 0.5 * reference.move_seconds) / env.dt)
    for _ in range(steps):
        obs, *_ = env.step(np.zeros(2))
    assert np.abs(obs[6:8]).max() > 0.1


def test_gymnasium_checker_passes_on_the_point_to_point_env() -> None:
    """Gymnasium's checker (seeded resets repeat, spaces, step API) on the made env; the only
    warnings allowed are those of tests/test_env.py (unbounded Box, float64 action)."""
    env = gym.make("dzarm/DeadZoneArm-v1", scenario="test-point-to-point")
    assert env.unwrapped.scenario.name == "test-point-to-point"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for message in CHECKER_WARNINGS:
            warnings.filterwarnings("ignore", message=message)
        check_env(env.unwrapped)
    env.close()


# --- what the held-out references ask of a controller -------------------------------------------


@pytest.fixture(scope="module")
def hinf_proj() -> dict[str, list[EpisodeResult]]:
    """Full 10 s episodes of ``hinf-proj``, seeds 0-4, on the new scenarios and ``paper``."""
    return {name: run_batch(["hinf-proj"], name, range(5)) for name in ["paper", *NEW]}


def _inverse_dynamics(ep: EpisodeResult) -> np.ndarray:
    """The torque the reference needs on the true plant, M(theta_d) ddtheta_d + C dtheta_d."""
    assert ep.truth is not None
    env = DeadZoneArmEnv(ep.scenario)
    env.reset(seed=ep.seed)
    qd, dqd, ddqd = env.reference(ep.t)
    np.testing.assert_array_equal(qd, ep.theta_d)  # the trace's reference is this one
    beta = ep.truth.beta
    return np.asarray(
        np.einsum("tij,tj->ti", inertia(qd, beta), ddqd)
        + np.einsum("tij,tj->ti", coriolis(qd, dqd, beta), dqd)
    )


def _band_share(torque: np.ndarray, ep: EpisodeResult, widen: float = 1.0) -> np.ndarray:
    dz = ep.truth.deadzone
    inside = (torque > widen * np.array(dz.b_l)) & (torque < widen * np.array(dz.b_r))
    return np.asarray(inside.mean(axis=0))


def test_hinf_proj_tracks_every_new_scenario(hinf_proj: dict[str, list[EpisodeResult]]) -> None:
    """Seeds 0-4, full episodes: no divergence, no lost tracking, steady-state RMS errors of a
    few mrad (measured, link 1 / link 2: test-reference 1.2-2.2 / 0.5-1.0, test-point-to-point
    1.9-2.9 / 0.4-0.7, test-slow 4.1-4.2 / 0.9), peak torques like eq. 49's (5.2 / 1.0 N m on
    paper; measured at most 6.2 / 1.45)."""
    for name in NEW:
        for ep in hinf_proj[name]:
            m = ep.metrics
            assert not m.diverged and not m.lost_tracking, (name, ep.seed)
            assert len(ep.t) == SCENARIOS[name].max_episode_steps  # full episodes
            assert max(m.rms_error) < 6e-3, (name, ep.seed, m.rms_error)
            assert m.max_torque[0] < 8.0 and m.max_torque[1] < 2.0, (name, ep.seed, m.max_torque)


def test_the_slow_reference_dwells_inside_the_dead_band(
    hinf_proj: dict[str, list[EpisodeResult]],
) -> None:
    """On ``test-slow`` the torque the reference needs is inside the dead band [b_l, b_r] the
    whole episode on both links (measured: 100 %, peak 0.023 / 0.007 N m; on ``paper`` 43 % /
    94 %), so what reaches the links is about 0.01 N m RMS and ``hinf-proj`` has to hold its
    command at a break point: in steady state its |tau| is within 5 % of the band all the time
    (measured 100 %; ``paper`` 8 % / 9 %), strictly inside it 11-19 % / 6-49 % of the time
    (``paper`` 7 % / 6 %); its RMS error is the largest of the set (4.2 mrad on link 1)."""
    for ep in hinf_proj["test-slow"]:
        assert np.all(_band_share(_inverse_dynamics(ep), ep) == 1.0), ep.seed
        steady = ep.t >= 2.0
        near = _band_share(ep.torque[steady], ep, widen=1.05)
        assert np.all(near >= 0.99), (ep.seed, near)
        assert np.sqrt(np.mean(ep.applied_torque[steady] ** 2, axis=0)).max() < 0.03
    paper = hinf_proj["paper"][0]
    needed = _band_share(_inverse_dynamics(paper), paper)
    assert needed[0] < 0.5 and needed[1] < 0.99
    assert np.all(_band_share(paper.torque[paper.t >= 2.0], paper, widen=1.05) < 0.15)
    slow_errors = [max(ep.metrics.rms_error) for ep in hinf_proj["test-slow"]]
    others = [max(ep.metrics.rms_error) for n in ("paper", "test-reference") for ep in hinf_proj[n]]
    assert min(slow_errors) > max(others)


def test_controllers_are_given_each_episodes_scale_row() -> None:
    """``set_references`` gets the drawn references' scale rows (what train/residual.py
    scales its features by)."""

    from dzarm.controllers import make_controller

    controller = make_controller("hinf-proj", 5e-4)
    seen: list[np.ndarray] = []
    original = controller.set_references
    controller.set_references = lambda rows: (seen.append(np.array(rows)), original(rows))[1]  # type: ignore[method-assign]
    results = run_batch([controller], "test-point-to-point", [0, 1, 2], seconds=0.01)
    assert len(seen) == 1 and seen[0].shape == (3, 3)
    for row, ep in zip(seen[0], results, strict=True):
        env = DeadZoneArmEnv("test-point-to-point")
        env.reset(seed=ep.seed)
        np.testing.assert_array_equal(row, env.reference.scale)


@pytest.mark.parametrize("name", ["paper", *DRAWN])
def test_a_training_snapshot_keeps_the_episodes_reference(name: str) -> None:
    """dzarm train's checkpoints store each arm's episode as JSON; the reference comes back."""
    import json

    from dzarm.train import state

    episode = SCENARIOS[name].sample(np.random.default_rng(3))
    restored = state._from_json_dataclass(json.loads(state._episode_json(episode)))
    assert restored == episode and type(restored.reference) is type(episode.reference)
