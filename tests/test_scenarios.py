"""The scenario registry: names, what each scenario draws, determinism, the reference page."""

from __future__ import annotations

import re
import zlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dzarm.envs import (
    NOMINAL_ARM,
    PAPER_DEADZONE,
    SCENARIOS,
    TEST_SET,
    Disturbance,
    Range,
    Reference,
    Scenario,
    SensorNoise,
    get_scenario,
)
from dzarm.envs.scenarios import EpisodeSpec

ISSUE_NAMES = [
    "paper",
    "paper-rest",
    "payload",
    "weak-actuator",
    "wide-deadzone",
    "disturbance",
    "sensor-noise",
    "long",
    "randomized",
]
RANGE_FIELDS = [
    "payload",
    "mass_scale",
    "deadzone_scale",
    "slope_scale",
    "disturbance_scale",
    "noise_scale",
]
SCENARIO_PAGE = Path(__file__).resolve().parent.parent / "docs" / "reference" / "scenarios.md"


def _x0_reference() -> np.ndarray:
    qd, dqd, _ = Reference()(0.0)
    return np.concatenate([qd, dqd])


# --- the registry ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ISSUE_NAMES)
def test_issue_scenarios_exist(name: str) -> None:
    assert name in SCENARIOS
    assert get_scenario(name) is SCENARIOS[name]


def test_test_set_is_held_out() -> None:
    assert len(TEST_SET) > 0
    assert set(TEST_SET).isdisjoint(ISSUE_NAMES)
    assert set(TEST_SET) <= set(SCENARIOS)
    assert all(name.startswith("test-") for name in TEST_SET)
    assert len(set(TEST_SET)) == len(TEST_SET)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_registry_entries_are_consistent(name: str) -> None:
    scenario = SCENARIOS[name]
    assert scenario.name == name
    assert scenario.description.strip()
    assert scenario.max_episode_steps == round(
        scenario.episode_seconds / scenario.time.control_period
    )
    spec = scenario.sample(np.random.default_rng(0))
    assert isinstance(spec, EpisodeSpec)
    assert len(spec.initial_state) == 4 and np.isfinite(spec.initial_state).all()


def test_get_scenario_rejects_unknown_names_listing_valid_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown scenario 'nope'") as excinfo:
        get_scenario("nope")
    message = str(excinfo.value)
    for name in SCENARIOS:
        assert name in message
    with pytest.raises(ValueError, match=r"unknown scenario"):
        get_scenario(["paper"])  # type: ignore[arg-type]


def test_get_scenario_passes_a_scenario_through() -> None:
    custom = replace(SCENARIOS["paper"], name="custom")
    assert get_scenario(custom) is custom


# --- what each scenario is -------------------------------------------------------------------


def test_paper_is_the_nominal_plant_on_the_reference() -> None:
    paper = SCENARIOS["paper"]
    for seed in range(3):
        spec = paper.sample(np.random.default_rng(seed))
        assert spec.truth.arm == NOMINAL_ARM
        np.testing.assert_array_equal(spec.truth.beta, NOMINAL_ARM.beta)
        assert spec.truth.deadzone == PAPER_DEADZONE
        assert spec.truth.payload == 0.0
        assert not spec.truth.disturbance.active
        assert not spec.noise.active
        np.testing.assert_array_equal(spec.initial_state, _x0_reference())
    assert paper.episode_seconds == 10.0
    assert paper.time.control_period == 5e-4
    assert paper.max_episode_steps == 20_000


def test_paper_rest_starts_with_zero_velocity() -> None:
    spec = SCENARIOS["paper-rest"].sample(np.random.default_rng(0))
    qd, _, _ = Reference()(0.0)
    np.testing.assert_array_equal(spec.initial_state[:2], qd)
    assert spec.initial_state[2:] == (0.0, 0.0)
    assert spec.truth.arm == NOMINAL_ARM and spec.truth.deadzone == PAPER_DEADZONE
    assert SCENARIOS["paper-rest"].torque_limit == (50.0, 50.0)


def test_long_lasts_60_seconds() -> None:
    long = SCENARIOS["long"]
    assert long.episode_seconds == 60.0
    assert long.max_episode_steps == 120_000
    assert long.sample(np.random.default_rng(0)) == SCENARIOS["paper"].sample(
        np.random.default_rng(0)
    )


def test_payload_scenario() -> None:
    spec = SCENARIOS["payload"].sample(np.random.default_rng(0))
    assert spec.truth.payload == 1.0
    assert spec.truth.arm == NOMINAL_ARM.with_payload(1.0)
    assert np.all(spec.truth.beta > NOMINAL_ARM.beta)


def test_weak_actuator_and_wide_deadzone() -> None:
    weak = SCENARIOS["weak-actuator"].sample(np.random.default_rng(0)).truth.deadzone
    np.testing.assert_allclose(weak.mu_r, [0.7, 0.7])
    np.testing.assert_allclose(weak.mu_l, [0.7, 0.7])
    assert weak.b_r == PAPER_DEADZONE.b_r and weak.b_l == PAPER_DEADZONE.b_l
    wide = SCENARIOS["wide-deadzone"].sample(np.random.default_rng(0)).truth.deadzone
    np.testing.assert_allclose(wide.b_r, 1.5 * np.array(PAPER_DEADZONE.b_r))
    np.testing.assert_allclose(wide.b_l, 1.5 * np.array(PAPER_DEADZONE.b_l))
    assert wide.mu_r == PAPER_DEADZONE.mu_r


def test_disturbance_and_sensor_noise_scenarios() -> None:
    d = SCENARIOS["disturbance"].sample(np.random.default_rng(0))
    assert d.truth.disturbance.active and not d.noise.active
    assert d.truth.arm == NOMINAL_ARM
    n = SCENARIOS["sensor-noise"].sample(np.random.default_rng(0))
    assert n.noise.active and not n.truth.disturbance.active
    assert n.noise == SCENARIOS["sensor-noise"].noise


SINGLE_FACTOR = {
    "paper-rest": ("initial", "torque_limit"),
    "payload": ("payload",),
    "weak-actuator": ("slope_scale",),
    "wide-deadzone": ("deadzone_scale",),
    "disturbance": ("disturbance",),
    "sensor-noise": ("noise",),
    "long": ("episode_seconds",),
}


@pytest.mark.parametrize(("name", "changed"), SINGLE_FACTOR.items())
def test_single_factor_scenarios_change_one_thing(name: str, changed: tuple[str, ...]) -> None:
    """Each named variant is `paper` with only its own factor changed."""
    paper, scenario = SCENARIOS["paper"], SCENARIOS[name]
    for f in changed:
        assert getattr(scenario, f) != getattr(paper, f), f
    restored = replace(
        scenario,
        name=paper.name,
        description=paper.description,
        **{f: getattr(paper, f) for f in changed},
    )
    assert restored == paper
    assert SCENARIOS["disturbance"].noise == SensorNoise()
    assert SCENARIOS["sensor-noise"].disturbance == Disturbance()


def test_randomized_draws_within_its_ranges() -> None:
    scenario = SCENARIOS["randomized"]
    specs = [scenario.sample(np.random.default_rng(seed)) for seed in range(200)]
    payloads = np.array([s.truth.payload for s in specs])
    assert payloads.min() >= 0.0 and payloads.max() <= 1.0
    assert payloads.std() > 0.1
    b_r = np.array([s.truth.deadzone.b_r for s in specs]) / PAPER_DEADZONE.b_r
    b_l = np.array([s.truth.deadzone.b_l for s in specs]) / PAPER_DEADZONE.b_l
    mu = np.array([s.truth.deadzone.mu_r for s in specs])
    for ratio in (b_r, b_l):
        assert ratio.min() >= 0.8 - 1e-12 and ratio.max() <= 1.5 + 1e-12
    assert mu.min() >= 0.7 - 1e-12 and mu.max() <= 1.0 + 1e-12
    # A2 holds in every draw: equal slopes on both sides.
    assert all(s.truth.deadzone.mu_l == s.truth.deadzone.mu_r for s in specs)
    offsets = np.array([s.initial_state for s in specs]) - _x0_reference()
    assert np.abs(offsets[:, :2]).max() <= 0.02 and np.abs(offsets[:, 2:]).max() <= 0.1
    assert len({s.truth for s in specs}) == len(specs)


@pytest.mark.parametrize("name", TEST_SET)
def test_held_out_ranges_differ_from_randomized(name: str) -> None:
    randomized, held_out = SCENARIOS["randomized"], SCENARIOS[name]
    random_fields = [
        f for f in RANGE_FIELDS if getattr(held_out, f).low != getattr(held_out, f).high
    ]
    draws_reference = held_out.sampler.reference_drawn  # tests/test_references.py: its ranges
    assert random_fields or draws_reference, f"{name} randomises nothing"
    for f in random_fields:
        assert getattr(held_out, f) != getattr(randomized, f), (name, f)
    assert not draws_reference or held_out.reference != randomized.reference
    assert held_out.seed_salt != randomized.seed_salt


@pytest.mark.parametrize("name", ["randomized", *TEST_SET])
def test_sampling_is_deterministic_given_a_generator_seed(name: str) -> None:
    scenario = SCENARIOS[name]
    a = scenario.sample(np.random.default_rng(42))
    b = scenario.sample(np.random.default_rng(42))
    assert a == b
    c = scenario.sample(np.random.default_rng(43))
    assert c != a


def test_fixed_scenarios_draw_nothing_from_the_generator() -> None:
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    for name in ("paper", "paper-rest", "payload", "weak-actuator", "wide-deadzone", "long"):
        SCENARIOS[name].sample(rng)
    assert rng.bit_generator.state == state


def test_seed_salt_is_stable_and_distinct() -> None:
    salts = {name: s.seed_salt for name, s in SCENARIOS.items()}
    assert len(set(salts.values())) == len(salts)
    for name, salt in salts.items():
        assert salt == zlib.crc32(name.encode())


def test_custom_scenario_is_a_frozen_dataclass() -> None:
    custom = Scenario(name="x", description="a custom one", payload=Range(0.5, 0.5))
    with pytest.raises(AttributeError):
        custom.name = "y"  # type: ignore[misc]
    assert custom.sample(np.random.default_rng(0)).truth.payload == 0.5


# --- the scenario reference page ---------------------------------------------------------------

START, END = "<!-- scenario-table:start -->", "<!-- scenario-table:end -->"


def _table_scenario_names(text: str) -> list[str]:
    """The backticked first-column names of the table between the scenario-table markers."""
    if START not in text or END not in text:
        raise AssertionError(f"no {START} ... {END} block")
    block = text.split(START, 1)[1].split(END, 1)[0]
    rows = [line.strip() for line in block.splitlines() if line.strip().startswith("|")]
    names = []
    for line in rows[2:]:  # after the header row and the separator
        first = line.strip("|").split("|")[0].strip()
        match = re.fullmatch(r"`([^`]+)`", first)
        assert match, f"first column of a scenario row is not a `name`: {line!r}"
        names.append(match.group(1))
    return names


def test_the_scenario_page_lists_every_registered_scenario() -> None:
    names = _table_scenario_names(SCENARIO_PAGE.read_text(encoding="utf-8"))
    assert len(names) == len(set(names)), f"duplicate rows in the scenario table: {names}"
    expected = set(SCENARIOS) | {"test"}
    assert set(names) == expected, (
        f"{SCENARIO_PAGE.name} is out of sync: missing {sorted(expected - set(names))}, "
        f"extra {sorted(set(names) - expected)}"
    )


def test_the_table_parser() -> None:
    """The parser itself, on a small example (so the page test fails for the right reason)."""
    text = (
        f"# Scenarios\n\nSome text.\n\n{START}\n"
        "| name | what |\n| --- | --- |\n| `paper` | a |\n| `test` | b |\n"
        f"{END}\n| `not-this` | c |\n"
    )
    assert _table_scenario_names(text) == ["paper", "test"]
    with pytest.raises(AssertionError, match="scenario-table"):
        _table_scenario_names("# Nothing here\n")
    with pytest.raises(AssertionError, match="not a `name`"):
        _table_scenario_names(f"{START}\n| h |\n|---|\n| paper |\n{END}")


def test_register_scenario_adds_a_user_scenario_by_name() -> None:
    from dzarm.envs import SCENARIOS, get_scenario, register_scenario

    mine = replace(SCENARIOS["paper"], name="my-test-scenario")
    try:
        assert register_scenario(mine) is mine and get_scenario("my-test-scenario") is mine
        register_scenario(mine)  # the same scenario again is fine
        with pytest.raises(ValueError, match="registered already"):
            register_scenario(replace(mine, episode_seconds=5.0))
        with pytest.raises(ValueError, match="takes a Scenario"):
            register_scenario("paper")  # type: ignore[arg-type]
    finally:
        SCENARIOS.pop("my-test-scenario", None)
