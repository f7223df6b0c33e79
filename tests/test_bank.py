"""LawBank: the paper's law configurations fused into one compiled call, bit for bit the same."""

from __future__ import annotations

import numpy as np
import pytest

from dzarm.controllers import (
    AdaptiveLaw,
    DeadZoneBounds,
    HInfGains,
    make_controller,
)
from dzarm.controllers.bank import LawBank, fusable, fuse
from dzarm.controllers.deadzone_inverse import DeadZoneInverse
from dzarm.eval import harness

FUSABLE = ["hinf", "hinf-proj", "case1", "case1+v", "hinf+dzi"]


def _mixed() -> list:
    """Every registered fusable law, plus ones with other gains, bounds and a hard inverse."""
    gains = HInfGains(
        lam=5.0,
        B=(20.0, 25.0),
        gamma_beta=(1.0, 2.0, 3.0),
        gamma_a=(50.0, 90.0),
        R=(0.1, 0.2),
        kbar=(1.3, 0.8),
    )
    bounds = DeadZoneBounds(mu_min=(0.8, 0.9), mu_max=(1.1, 1.3))
    return [make_controller(n) for n in FUSABLE] + [
        AdaptiveLaw(gains, bounds=bounds, name="custom-proj"),
        DeadZoneInverse(AdaptiveLaw(gains), smoothing=0.0, name="custom+hard-dzi"),
    ]


def _observations(rng: np.random.Generator, n: int, t: float) -> np.ndarray:
    qd = np.array([0.9, 1.8]) * np.sin(4 * t)
    dqd = np.array([3.6, 7.2]) * np.cos(4 * t)
    noise = rng.normal(scale=[0.05, 0.05, 0.5, 0.5], size=(n, 4))
    ref = np.broadcast_to(np.concatenate([qd, dqd, -16 * qd]), (n, 6))
    return np.concatenate([ref[:, :2] + noise[:, :2], ref[:, 2:4] + noise[:, 2:], ref], axis=1)


def test_a_bank_steps_each_arm_exactly_as_its_own_controller() -> None:
    """Torques and estimates of every arm, bit for bit, over 400 steps of noisy observations
    (projection active, inverse on both sides of 0), arm counts differing per member."""
    sizes = [3, 1, 2, 4, 2, 3, 2]
    fused, alone = _mixed(), _mixed()
    for c, d, n in zip(fused, alone, sizes, strict=True):
        c.reset(n)
        d.reset(n)
    bank = fuse(fused)
    assert isinstance(bank, LawBank) and bank.num_arms == sum(sizes)
    edges = np.cumsum([0, *sizes])
    rng = np.random.default_rng(0)
    for k in range(400):
        obs = _observations(rng, bank.num_arms, k * 5e-4)
        tau = bank.act(obs)
        for j, ctrl in enumerate(alone):
            rows = slice(edges[j], edges[j + 1])
            np.testing.assert_array_equal(tau[rows], ctrl.act(obs[rows]), err_msg=ctrl.name)
    clipped = 0
    for j, (member, ctrl) in enumerate(zip(fused, alone, strict=True)):
        rows = slice(edges[j], edges[j + 1])
        mine, theirs = member.estimates(), ctrl.estimates()
        assert mine.keys() == theirs.keys()  # case1 still reports no beta_a
        for name, value in theirs.items():  # the member reads its final state from the bank
            np.testing.assert_array_equal(mine[name], value, err_msg=f"{ctrl.name} {name}")
            np.testing.assert_array_equal(bank.estimates()[name][rows], value)
        law = ctrl.base if isinstance(ctrl, DeadZoneInverse) else ctrl
        if law.bounds is not None:
            lo, hi = law.bounds.beta_a_interval(law.gains.kbar)
            clipped += int(np.isclose(law.beta_a, lo).sum() + np.isclose(law.beta_a, hi).sum())
        if not law.adapt_input_gain:
            assert not bank.beta_a[rows].any()  # kept at 0 for the laws without beta_a
    assert clipped > 0  # the projection was exercised


def test_bank_resets_zero_the_members_state() -> None:
    members = [make_controller("hinf"), make_controller("hinf+dzi")]
    for m in members:
        m.reset(2)
    bank = fuse(members)
    assert bank is not None
    rng = np.random.default_rng(1)
    for k in range(20):
        bank.act(_observations(rng, 4, k * 5e-4))
    bank.reset_arms(np.array([False, True, True, False]))
    assert members[0].e_beta[1].sum() == 0 and members[1].base.e_beta[0].sum() == 0
    assert np.abs(members[0].e_beta[0]).sum() > 0 and np.abs(members[1].base.e_beta[1]).sum() > 0
    bank.reset(4)
    assert not bank.e_beta.any() and not members[0].e_beta.any()
    with pytest.raises(ValueError, match="4 arms"):
        bank.reset(3)


def test_only_exact_paper_laws_of_one_period_are_fused() -> None:
    class Tweaked(AdaptiveLaw):
        pass

    oracle, tweaked = make_controller("oracle"), Tweaked()
    hinf, slow = make_controller("hinf"), make_controller("hinf", control_period=1e-3)
    assert all(fusable(make_controller(n)) for n in FUSABLE)
    assert not fusable(oracle) and not fusable(tweaked) and not fusable("hinf")
    assert not fusable(DeadZoneInverse(Tweaked()))
    for c in (oracle, tweaked, hinf, slow):
        c.reset(1)
    assert fuse([hinf, tweaked]) is None and fuse([hinf, slow]) is None and fuse([]) is None
    with pytest.raises(ValueError, match="reset"):
        LawBank([hinf, make_controller("case1")])
    with pytest.raises(ValueError, match="cannot be fused"):
        LawBank([hinf, oracle])


def test_the_harness_fuses_adjacent_paper_laws(monkeypatch: pytest.MonkeyPatch) -> None:
    """hinf, hinf-proj | oracle | case1, hinf+dzi: two banks around the oracle, which is not
    fused; each controller's results still carry its own estimate names."""
    names = ["hinf", "hinf-proj", "oracle", "case1", "hinf+dzi"]
    seen: list[list[str]] = []
    original = harness._runners

    def spy(groups, trace):
        runners = original(groups, trace)
        seen.append([type(r.policy).__name__ for r in runners])
        return runners

    monkeypatch.setattr(harness, "_runners", spy)
    episodes = harness.run_batch(names, "paper", [0, 1], seconds=0.05)
    assert seen == [["LawBank", "Oracle", "LawBank"]]
    by_name = {e.controller: set(e.estimates) for e in episodes}
    assert by_name["case1"] == {"e_beta"} and by_name["hinf+dzi"] == {"e_beta", "beta_a"}
    for e in episodes:
        assert all(len(v) == len(e.t) for v in e.estimates.values())
