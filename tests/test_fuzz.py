"""Property-based fuzzing of every input boundary: nothing unexpected gets through or blows up.

Hypothesis throws actions (NaN, inf, huge, wrong shapes and dtypes, non-arrays), seeds of every
type, constructor kwargs and reset options at the env, the vector env and the residual envs,
and observations of every shape and dtype (with NaN and inf) at the controllers. Each case must
either work or fail with a documented error: ``ValueError`` or ``TypeError`` with a one-line
message, or ``RuntimeError`` telling the caller to ``reset()``. Any other exception type fails
the test. A rejected call must leave the env or controller as it was.

Every case is counted in :data:`CASES` by category; ``test_fuzz_case_count`` (marked to run
after the others) prints the counts and asserts at least :data:`MIN_CASES` in all. The whole
file runs in well under a minute (``max_examples`` per test, ``deadline=None``: the first calls
compile numba kernels).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dzarm.controllers import make_controller
from dzarm.envs import ENV_ID, SCENARIOS, DeadZoneArmEnv, DeadZoneArmVectorEnv, RewardParams
from dzarm.train.residual_env import ResidualEnv, ResidualVectorEnv

CASES: Counter[str] = Counter()
"""Generated cases per category (a case is one call at a boundary)."""
MIN_CASES = 1000
EXAMPLES = 100
"""``max_examples`` of each test; the cases per example vary (several calls per example)."""

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def call(category: str, fn: Callable[[], Any]) -> tuple[Any, BaseException | None]:
    """Count one case and run it: ``(result, None)``, or ``(None, error)`` for a documented error.

    Any exception other than ValueError / TypeError (one-line message) or a RuntimeError that
    asks for ``reset()`` propagates and fails the test.
    """
    CASES[category] += 1
    try:
        return fn(), None
    except (ValueError, TypeError) as exc:
        message = str(exc)
        assert message and "\n" not in message, f"{type(exc).__name__} message: {message!r}"
        return None, exc
    except RuntimeError as exc:
        assert "reset" in str(exc), str(exc)
        return None, exc


# --- strategies ------------------------------------------------------------------------------

FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
"""Any float64: NaN, inf, subnormal, huge."""
DTYPES = st.sampled_from(
    [np.float64, np.float32, np.float16, np.int64, np.int8, np.uint8, np.bool_, np.complex128]
)


def arrays(shapes: st.SearchStrategy[tuple[int, ...]]) -> st.SearchStrategy[np.ndarray]:
    """Arrays of any listed dtype and the given shapes, elements anywhere in the dtype."""
    return DTYPES.flatmap(lambda dtype: hnp.arrays(dtype, shapes))


JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**65), 2**65),
    FLOATS,
    st.text(max_size=4),
    st.binary(max_size=3),
    st.lists(st.one_of(FLOATS, st.none(), st.text(max_size=2)), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.just(object()),
)
"""Values of the wrong kind anywhere."""


def actions(shape: tuple[int, ...]) -> st.SearchStrategy[Any]:
    """Actions for a space of ``shape``: mostly that shape (any dtype, NaN, inf, huge), plus
    wrong shapes, nested lists, strings and junk."""
    right = arrays(st.just(shape))
    wrong = arrays(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4))
    as_list = hnp.arrays(np.float64, shape, elements=FLOATS).map(lambda a: a.tolist())
    strings = st.lists(st.text(max_size=3), min_size=1, max_size=3)
    return st.one_of(right, right, as_list, wrong, strings, JUNK)


def np_integers() -> st.SearchStrategy[Any]:
    dtype = st.sampled_from([np.int8, np.int32, np.int64, np.uint8, np.uint64])
    return dtype.flatmap(lambda d: hnp.from_dtype(np.dtype(d)).map(d))


SEED_ENTRY = st.one_of(
    st.none(), st.integers(-5, 2**70), np_integers(), st.booleans(), FLOATS, st.text(max_size=2)
)
SEEDS = st.one_of(
    SEED_ENTRY,
    st.lists(SEED_ENTRY, max_size=4),
    st.lists(SEED_ENTRY, max_size=4).map(tuple),
    hnp.arrays(st.sampled_from([np.int64, np.uint8, np.float64]), st.integers(0, 4)),
    JUNK,
)


def valid_seed(seed: Any) -> bool:
    """The documented rule: None or an integer >= 0, numpy integers included, bools not."""
    if seed is None:
        return True
    is_int = isinstance(seed, int | np.integer) and not isinstance(seed, bool | np.bool_)
    return is_int and int(seed) >= 0


def valid_vector_seed(seed: Any, n: int) -> bool:
    if valid_seed(seed):
        return True
    if isinstance(seed, np.ndarray):
        return (
            seed.ndim == 1
            and seed.dtype.kind in "iu"
            and len(seed) == n
            and all(valid_seed(s) for s in seed)
        )
    return isinstance(seed, list | tuple) and len(seed) == n and all(valid_seed(s) for s in seed)


def env_snapshot(sim: Any) -> tuple[np.ndarray, ...]:
    return sim.state.copy(), sim.t.copy(), sim.obs.copy()


def same(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))


# --- the single env --------------------------------------------------------------------------

SINGLE = DeadZoneArmEnv("randomized")


@FUZZ
@given(st.lists(actions((2,)), min_size=1, max_size=8))
def test_fuzz_env_actions(batch: list[Any]) -> None:
    env = SINGLE
    env.reset(seed=0)
    for action in batch:
        before = env_snapshot(env._sim)
        out, error = call("env.step(action)", lambda a=action: env.step(a))
        if error is not None:
            assert isinstance(error, ValueError), error
            assert same(before, env_snapshot(env._sim))  # nothing applied
            continue
        obs, reward, terminated, truncated, info = out
        assert obs.shape == (10,) and obs.dtype == np.float64
        assert isinstance(reward, float) and math.isfinite(reward)
        assert isinstance(terminated, bool) and isinstance(truncated, bool)
        assert np.all(np.abs(info["commanded_torque"]) <= env.action_space.high)
        if terminated or truncated:
            env.reset()


@FUZZ
@given(st.lists(SEEDS, min_size=1, max_size=4))
def test_fuzz_env_seeds(seeds: list[Any]) -> None:
    env = SINGLE
    env.reset(seed=1)
    env.step(np.ones(2))
    for seed in seeds:
        before = env_snapshot(env._sim)
        out, error = call("env.reset(seed)", lambda s=seed: env.reset(seed=s))
        assert (error is None) == valid_seed(seed), (seed, error)
        if error is not None:
            assert isinstance(error, ValueError)
            assert same(before, env_snapshot(env._sim))
        else:
            obs, _ = out
            assert obs.shape == (10,) and np.isfinite(obs).all()


SCENARIO_VALUES = st.one_of(
    st.sampled_from(list(SCENARIOS)),
    st.sampled_from([SCENARIOS["payload"], replace(SCENARIOS["paper"], name="mine")]),
    JUNK,
)
INITIAL_STATES = st.one_of(
    hnp.arrays(np.float64, 4, elements=st.floats(-3.0, 3.0)),
    arrays(hnp.array_shapes(min_dims=0, max_dims=2, max_side=5)),
    st.lists(FLOATS, max_size=5),
    JUNK,
)
OPTIONS = st.one_of(
    st.none(),
    st.fixed_dictionaries(
        {}, optional={"scenario": SCENARIO_VALUES, "initial_state": INITIAL_STATES}
    ),
    st.dictionaries(st.sampled_from(["scenario", "initial_state", "reset_mask", "bogus"]), JUNK),
    JUNK,
)


@FUZZ
@given(st.lists(st.tuples(SEEDS, OPTIONS), min_size=1, max_size=3))
def test_fuzz_env_reset_options(resets: list[tuple[Any, Any]]) -> None:
    env = DeadZoneArmEnv("paper")
    env.reset(seed=0)
    for seed, options in resets:
        before, name = env_snapshot(env._sim), env.scenario.name
        out, error = call(
            "env.reset(options)", lambda s=seed, o=options: env.reset(seed=s, options=o)
        )
        if error is not None:
            assert isinstance(error, ValueError), error
            assert env.scenario.name == name and same(before, env_snapshot(env._sim))
        else:
            obs, _info = out
            assert obs.shape == (10,)
        _, error = call("env.step after reset", lambda: env.step(np.zeros(2)))
        assert error is None, error  # a failed reset leaves a live episode


def mostly(good: st.SearchStrategy[Any], *bad: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``good`` values about half the time, else the ``bad`` ones or junk."""
    return st.one_of(good, good, good, *bad, JUNK)


KWARG_VALUES: dict[str, st.SearchStrategy[Any]] = {
    "scenario": mostly(st.sampled_from(list(SCENARIOS)), SCENARIO_VALUES),
    "control_period": mostly(
        st.one_of(st.floats(1e-5, 1e-2), st.just(np.float32(1e-3)), st.integers(1, 5)),
        st.integers(-2, 0),
        st.sampled_from(["0.001", 1e-300, 1e9, np.array([1e-3])]),
    ),
    "substeps": mostly(
        st.one_of(st.integers(1, 4), st.just(np.int64(2))), st.sampled_from([0, -1, 2.0, 10**6])
    ),
    "reward": mostly(st.just(RewardParams(torque_weight=0.0)), st.just({"error_scales": (1.0,)})),
    "render_mode": mostly(st.sampled_from([None, "rgb_array"]), st.sampled_from(["human", ""])),
    "num_envs": mostly(
        st.one_of(st.integers(1, 5), st.just(np.int64(3))), st.sampled_from([0, -1, 2.0])
    ),
    "max_episode_steps": mostly(
        st.one_of(st.integers(1, 30), st.just(np.int16(4))), st.sampled_from([0, 2**64, 3.0])
    ),
    "bogus": JUNK,
}
"""Constructor kwargs: sensible values, edge values and junk for each name, plus an unknown one."""


def kwargs_for(names: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    """Any subset of ``names`` with fuzzed values; the unknown ``bogus`` in a quarter of them."""
    known = st.fixed_dictionaries({}, optional={k: KWARG_VALUES[k] for k in names if k != "bogus"})
    return st.one_of(known, known, known, kwargs_for_all(names))


def kwargs_for_all(names: list[str]) -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries({}, optional={k: KWARG_VALUES[k] for k in names})


ENV_KWARGS = ["scenario", "control_period", "substeps", "reward", "render_mode", "bogus"]


@FUZZ
@given(kwargs_for(ENV_KWARGS))
def test_fuzz_env_kwargs(kwargs: dict[str, Any]) -> None:
    env, error = call("DeadZoneArmEnv(**kwargs)", lambda: DeadZoneArmEnv(**kwargs))
    if error is None:  # what was accepted must run
        _, reset_error = call("env built from fuzzed kwargs", lambda: env.reset(seed=0))
        assert reset_error is None
        obs, reward, *_ = env.step(np.zeros(2))
        assert obs.shape == (10,) and math.isfinite(reward)
        assert env.max_episode_steps >= 1
    if not {"render_mode", "bogus"} & set(kwargs):  # gym.make: the same verdict
        made, make_error = call("gym.make(**kwargs)", lambda: gym.make(ENV_ID, **kwargs))
        assert (make_error is None) == (error is None), (error, make_error)
        if made is not None:
            assert made.spec is not None and made.spec.max_episode_steps == env.max_episode_steps


# --- the vector env --------------------------------------------------------------------------

N = 3
VECTOR = DeadZoneArmVectorEnv(N, "randomized", max_episode_steps=50)
MASKS = st.one_of(
    hnp.arrays(np.bool_, N),
    arrays(hnp.array_shapes(min_dims=0, max_dims=2, max_side=4)),
    st.lists(st.booleans(), min_size=N, max_size=N),
    st.lists(st.integers(0, 2), min_size=N, max_size=N),
    JUNK,
)
VECTOR_OPTIONS = st.one_of(
    st.none(),
    st.fixed_dictionaries({}, optional={"reset_mask": MASKS}),
    st.dictionaries(st.sampled_from(["reset_mask", "scenario", "bogus"]), JUNK, max_size=2),
    JUNK,
)


@FUZZ
@given(st.lists(actions((N, 2)), min_size=1, max_size=6))
def test_fuzz_vector_env_actions(batch: list[Any]) -> None:
    env = VECTOR
    env.reset(seed=0)
    for action in batch:
        before = env_snapshot(env._sim)
        out, error = call("vector.step(actions)", lambda a=action: env.step(a))
        if error is not None:
            assert isinstance(error, ValueError), error
            assert same(before, env_snapshot(env._sim))
            continue
        obs, reward, terminated, truncated, _ = out
        assert obs.shape == (N, 10) and reward.shape == (N,) and np.isfinite(reward).all()
        assert terminated.dtype == truncated.dtype == np.bool_


@FUZZ
@given(st.lists(st.tuples(SEEDS, VECTOR_OPTIONS), min_size=1, max_size=3))
def test_fuzz_vector_env_reset(resets: list[tuple[Any, Any]]) -> None:
    env = VECTOR
    env.reset(seed=0)
    env.step(np.ones((N, 2)))
    for seed, options in resets:
        before = env_snapshot(env._sim)
        _, error = call(
            "vector.reset(seed, options)", lambda s=seed, o=options: env.reset(seed=s, options=o)
        )
        if error is not None:
            assert isinstance(error, ValueError), error
            assert same(before, env_snapshot(env._sim))  # validated before any arm restarted
        elif options is None:
            assert valid_vector_seed(seed, N), seed
        if options is None and error is not None:
            assert not valid_vector_seed(seed, N), (seed, error)


VECTOR_KWARGS = [
    "num_envs",
    "scenario",
    "control_period",
    "substeps",
    "reward",
    "max_episode_steps",
    "render_mode",
    "bogus",
]


@FUZZ
@given(kwargs_for(VECTOR_KWARGS))
def test_fuzz_vector_env_kwargs(kwargs: dict[str, Any]) -> None:
    env, error = call("DeadZoneArmVectorEnv(**kwargs)", lambda: DeadZoneArmVectorEnv(**kwargs))
    if error is None:
        CASES["vector env built from fuzzed kwargs"] += 1
        env.reset(seed=0)
        obs, reward, *_ = env.step(np.zeros((env.num_envs, 2)))
        assert obs.shape == (env.num_envs, 10) and np.isfinite(reward).all()


def test_fuzz_vector_env_step_before_reset() -> None:
    for _ in range(5):
        _, error = call(
            "vector.step before reset", lambda: DeadZoneArmVectorEnv(2).step(np.zeros((2, 2)))
        )
        assert isinstance(error, RuntimeError)
        _, error = call("env.step before reset", lambda: DeadZoneArmEnv().step(np.zeros(2)))
        assert isinstance(error, RuntimeError)


# --- the residual envs -----------------------------------------------------------------------

RESIDUAL = ResidualEnv("randomized")
RESIDUAL_VECTOR = ResidualVectorEnv(2, "randomized", max_episode_steps=5)


@FUZZ
@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@given(st.lists(actions((2,)), min_size=1, max_size=4))
def test_fuzz_residual_env_actions(batch: list[Any]) -> None:
    env = RESIDUAL
    env.reset(seed=0)
    for action in batch:
        out, error = call("residual.step(action)", lambda a=action: env.step(a))
        if error is None:
            obs, reward, terminated, truncated, _ = out
            assert obs.shape == (14,) and math.isfinite(reward)
            if terminated or truncated:
                env.reset()


@FUZZ
@given(st.lists(st.tuples(SEEDS, st.one_of(st.none(), OPTIONS)), min_size=1, max_size=3))
def test_fuzz_residual_env_reset(resets: list[tuple[Any, Any]]) -> None:
    env = RESIDUAL
    env.reset(seed=0)
    for seed, options in resets:
        before = env_snapshot(env.batch.sim)
        _, error = call(
            "residual.reset(seed, options)", lambda s=seed, o=options: env.reset(seed=s, options=o)
        )
        if error is not None:
            assert isinstance(error, ValueError), error
            assert same(before, env_snapshot(env.batch.sim))
        elif options is None:
            assert valid_seed(seed)
        if options is None and error is not None:
            assert not valid_seed(seed), (seed, error)
        _, error = call("residual.step after reset", lambda: env.step(np.zeros(2)))
        if error is not None:  # only a finished episode may refuse, asking for reset()
            assert isinstance(error, RuntimeError)
            env.reset()


RESIDUAL_CALLS = st.one_of(
    st.tuples(st.just("step"), actions((2, 2)), st.none()),
    st.tuples(st.just("reset"), SEEDS, VECTOR_OPTIONS),
)


@FUZZ
@pytest.mark.filterwarnings("ignore::numpy.exceptions.ComplexWarning")
@given(st.lists(RESIDUAL_CALLS, min_size=1, max_size=4))
def test_fuzz_residual_vector_env(calls: list[tuple[str, Any, Any]]) -> None:
    env = RESIDUAL_VECTOR
    env.reset(seed=0)
    for kind, first, second in calls:
        before = env_snapshot(env.batch.sim)
        if kind == "reset":
            _, error = call(
                "residual_vector.reset(seed, options)",
                lambda s=first, o=second: env.reset(seed=s, options=o),
            )
            if error is not None:
                assert isinstance(error, ValueError), error
                assert same(before, env_snapshot(env.batch.sim))
            elif second is None:
                assert valid_vector_seed(first, 2), first
        else:
            out, error = call("residual_vector.step(actions)", lambda a=first: env.step(a))
            if error is None:
                assert out[0].shape == (2, 14) and np.isfinite(out[1]).all()


# --- the controllers -------------------------------------------------------------------------

CONTROLLERS = {
    name: make_controller(name) for name in ["hinf", "hinf-proj", "case1", "case1+v", "hinf+dzi"]
}
OBS_ELEMENTS = st.one_of(st.floats(-30.0, 30.0), FLOATS)
OBSERVATIONS = st.one_of(
    hnp.arrays(np.float64, st.sampled_from([(10,), (1, 10), (4, 10)]), elements=st.floats(-3, 3)),
    hnp.arrays(np.float64, st.sampled_from([(10,), (4, 10)]), elements=OBS_ELEMENTS),
    arrays(st.sampled_from([(10,), (4, 10), (0, 10), (9,), (4, 11), (), (2, 4, 10), (1,)])),
    st.lists(OBS_ELEMENTS, min_size=9, max_size=11),
    JUNK,
)
STARTS = st.one_of(st.none(), hnp.arrays(np.bool_, st.sampled_from([(1,), (4,), (3,), ()])),
                   st.lists(st.integers(-1, 2), max_size=4), JUNK)  # fmt: skip


@FUZZ
@given(
    st.sampled_from(list(CONTROLLERS)),
    st.lists(st.tuples(OBSERVATIONS, STARTS, st.booleans()), min_size=1, max_size=6),
)
def test_fuzz_controller_inputs(name: str, calls: list[tuple[Any, Any, bool]]) -> None:
    c = CONTROLLERS[name]
    c.reset(4)
    for obs, start, use_predict in calls:
        before = {k: v.copy() for k, v in c.estimates().items()}
        n_before = c.num_arms
        if use_predict:
            out, error = call(
                "controller.predict(obs, episode_start)",
                lambda o=obs, s=start: c.predict(o, None, s),
            )
        else:
            out, error = call("controller.act(obs)", lambda o=obs: c.act(o))
        if error is not None:
            assert isinstance(error, ValueError), error
            if c.num_arms == n_before:  # nothing moved (a new batch size resets first)
                for key, value in c.estimates().items():
                    np.testing.assert_array_equal(value, before[key])
            continue
        tau = out[0] if use_predict else out
        x = np.asarray(obs)
        assert x.dtype.kind in "iuf" and np.isfinite(x).all()  # only valid input got through
        assert tau.shape == (*x.shape[:-1], 2) and tau.dtype == np.float64


# --- gym.make of every id, with its kwargs at their limits' edges ---------------------------

MAKE_CASES = 1200
"""Examples of :func:`test_gym_make_with_fuzzed_kwargs_never_ends_in_a_traceback`."""
RESIDUAL_ID = "dzarm/ResidualDeadZoneArm-v1"
EDGE_NUMBERS = st.sampled_from([0, -1, 1, 2.0, True, None, "12", 1e308, float("nan"), 2**63,
                                np.int64(3), np.float32(2.0), 20_000, 20_001])  # fmt: skip
ALPHAS = st.one_of(
    st.sampled_from([(4.0, 1.0), "12", {1: 2, 3: 4}, (1e308, 1e308), None, (1.0,), [2000, 1],
                     (2000.5, 1.0), np.array([1.0, 2.0]), np.array(["a", "b"]), {1.0, 2.0}]),
    st.tuples(FLOATS, FLOATS),
)  # fmt: skip
MAKE_KWARGS: dict[str, st.SearchStrategy[Any]] = {
    "render_mode": mostly(
        st.sampled_from([None, "rgb_array", "rgb_array_list"]),
        st.sampled_from([3, 1.5, b"x", "nope", ["rgb_array"]]),
    ),
    "scenario": KWARG_VALUES["scenario"],
    "hold": mostly(st.integers(1, 40), EDGE_NUMBERS),
    "alpha": mostly(st.just((4.0, 1.0)), ALPHAS),
    "base": mostly(
        st.sampled_from(["hinf-proj", "hinf", "case1"]),
        st.sampled_from(["oracle", 3, "", "nope", None, "hinf:3"]),
    ),
    "error_scale": mostly(st.floats(1e-4, 1e-2), EDGE_NUMBERS),
    "control_period": KWARG_VALUES["control_period"],
    "max_episode_steps": mostly(st.integers(1, 3), st.sampled_from([0, -1, 2.0])),
}
"""The kwargs of ``gym.make``; each id takes some of them and must refuse the others."""
MAKE_IDS = {ENV_ID: ["render_mode", "scenario", "control_period", "max_episode_steps"],
            "dzarm/DeadZoneArmTrack-v0": ["render_mode", "scenario", "hold", "max_episode_steps",
                                          "base"],
            RESIDUAL_ID: list(MAKE_KWARGS)}  # fmt: skip
"""Per id, the kwargs drawn ("base" for the track env: an unknown kwarg it must refuse)."""


@st.composite
def make_calls(draw: st.DrawFn) -> tuple[str, dict[str, Any], Any]:
    env_id = draw(st.sampled_from(sorted(MAKE_IDS)))
    names = MAKE_IDS[env_id]
    kwargs = draw(st.fixed_dictionaries({}, optional={k: MAKE_KWARGS[k] for k in names}))
    return env_id, kwargs, draw(actions((2,)))


@pytest.mark.usefixtures("every_dzarm_module")
def test_gym_make_with_fuzzed_kwargs_never_ends_in_a_traceback() -> None:
    """MAKE_CASES ``gym.make`` calls (derandomized): each is refused in one line, or makes an
    env whose reset and two steps (fuzzed action, then zeros) work or refuse in one line."""
    import time

    import dzarm.train  # noqa: F401  (registers RESIDUAL_ID)

    outcomes: Counter[str] = Counter()

    @settings(
        max_examples=MAKE_CASES,
        derandomize=True,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(make_calls())
    def case(made: tuple[str, dict[str, Any], Any]) -> None:
        env_id, kwargs, action = made
        name = env_id.split("/")[1]
        env, error = call(f"gym.make({name})", lambda: gym.make(env_id, **kwargs))
        outcomes[f"{name} {'refused' if error else 'made'}"] += 1
        if env is None:
            return
        _, error = call(f"{name}.reset", lambda: env.reset(seed=0))
        assert error is None, error
        call(f"{name}.step(fuzzed)", lambda: env.step(action))
        _, error = call(f"{name}.step(zeros)", lambda: env.step(np.zeros(2)))
        assert error is None or isinstance(error, RuntimeError), error  # a finished episode

    began = time.perf_counter()
    case()
    seconds = time.perf_counter() - began
    total = sum(outcomes.values())
    print(f"\ngym.make fuzz: {total} cases in {seconds:.1f} s: {dict(sorted(outcomes.items()))}")
    assert total >= 1000
    for env_id in MAKE_IDS:
        name = env_id.split("/")[1]
        assert outcomes[f"{name} made"] > 50 and outcomes[f"{name} refused"] > 50, outcomes


@pytest.mark.after_module  # the counts of the fuzz tests above, in any test order
def test_fuzz_case_count() -> None:
    """Report the cases of this module's fuzz tests; at least MIN_CASES in all."""
    if not CASES:
        pytest.skip("run with the fuzz tests above")
    total = sum(CASES.values())
    print(f"\nfuzz cases: {total}")
    for category, count in sorted(CASES.items()):
        print(f"  {category}: {count}")
    assert total >= MIN_CASES, CASES
