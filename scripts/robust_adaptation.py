"""The measurements of docs/robust-adaptation.md: hinf-proj before and after the fast-mode limit.

``python scripts/robust_adaptation.py cost`` prints the before/after table on ``paper`` and every
``test-*`` scenario (seeds 0-4); ``python scripts/robust_adaptation.py survival`` counts diverged
episodes on healthy noisy actuators (seeds 0-19). "Before" is the A4 interval alone, the
registered ``hinf-proj`` until the limit (bit for bit, ``tests/test_robust_adaptation.py``).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from dzarm.controllers import (
    DEFAULT_BOUNDS,
    AdaptiveLaw,
    Controller,
    FastModeLimit,
    make_controller,
)
from dzarm.controllers.deadzone_inverse import DeadZoneInverse
from dzarm.envs import TEST_SET, Range, Scenario, get_scenario
from dzarm.eval.harness import EpisodeResult, run_batch


def _before(name: str) -> AdaptiveLaw:
    return AdaptiveLaw(bounds=DEFAULT_BOUNDS, name=name)


def cost_controllers() -> list[Controller]:
    """hinf-proj and hinf+dzi before and after, and case1 for reference."""
    return [
        _before("hinf-proj (before)"),
        make_controller("hinf-proj"),
        DeadZoneInverse(_before("hinf-proj"), name="hinf+dzi (before)"),
        make_controller("hinf+dzi"),
        make_controller("case1"),
    ]


def survival_controllers() -> list[Controller]:
    """Before, after, and the limit for slopes up to 1 only (the cheaper, narrower variant)."""
    narrow = FastModeLimit(slope_max=(1.0, 1.0))
    return [
        _before("hinf-proj (before)"),
        make_controller("hinf-proj"),
        AdaptiveLaw(bounds=DEFAULT_BOUNDS, fast_mode=narrow, name="slope_max 1"),
    ]


def healthy_scenarios() -> list[tuple[str, Scenario]]:
    """(label, scenario): test-healthy-noisy, scaled dead-zones (their names, so their seed
    streams, kept) and two margin cases of test-healthy-noisy."""
    hn = get_scenario("test-healthy-noisy")
    out = [(hn.name, hn)]
    for name, scale in [
        ("sensor-noise", 1e-6),
        ("test-sensor-noise", 0.01),
        ("test-sensor-noise", 0.05),
        ("test-sensor-noise", 0.1),
    ]:
        sc = dataclasses.replace(get_scenario(name), deadzone_scale=Range.fixed(scale))
        out.append((f"{name}, dead-zone x{scale:g}", sc))
    for label, change in [
        ("mass x0.9", {"mass_scale": Range.fixed(0.9)}),
        ("slopes 1.2", {"slope_scale": Range.fixed(1.2)}),
    ]:
        out.append((f"{hn.name}, {label}", dataclasses.replace(hn, **change)))  # type: ignore[arg-type]
    return out


def _row(scenario: str, name: str, runs: list[EpisodeResult]) -> str:
    ok = [r for r in runs if not r.metrics.diverged]
    if ok:
        e = np.mean([r.metrics.rms_error for r in ok], axis=0) * 1e3
        tau = np.mean([r.metrics.rms_torque for r in ok], axis=0)
        cells = f"{e[0]:.3f} | {e[1]:.3f} | {tau[0]:.3f} | {tau[1]:.3f}"
    else:
        cells = "— | — | — | —"
    return f"| {scenario} | {name} | {cells} | {len(runs) - len(ok)}/{len(runs)} |"


def _by_controller(results: list[EpisodeResult]) -> dict[str, list[EpisodeResult]]:
    out: dict[str, list[EpisodeResult]] = {}
    for r in results:
        out.setdefault(r.controller, []).append(r)
    return out


def cost(seeds: list[int]) -> None:
    """Print the before/after table on paper and the test set."""
    print(f"Seeds {seeds[0]}-{seeds[-1]}; steady-state (t >= 2 s) RMS error, RMS torque over the")
    print("episode, means over the seeds that did not diverge.\n")
    print(
        "| scenario | controller | RMS e1 [mrad] | RMS e2 [mrad] | RMS τ1 [N m] | RMS τ2 [N m] "
        "| diverged |"
    )
    print("|---|---|---|---|---|---|---|")
    for sc in ["paper", *TEST_SET]:
        for name, runs in _by_controller(run_batch(cost_controllers(), sc, seeds)).items():
            print(_row(sc, name, runs), flush=True)


def survival(seeds: list[int]) -> None:
    """Print diverged counts (and errors of the rest) on healthy noisy actuators."""
    print(f"Seeds {seeds[0]}-{seeds[-1]}.\n")
    print(
        "| scenario | controller | RMS e1 [mrad] | RMS e2 [mrad] | RMS τ1 [N m] | RMS τ2 [N m] "
        "| diverged |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, sc in healthy_scenarios():
        for name, runs in _by_controller(run_batch(survival_controllers(), sc, seeds)).items():
            print(_row(label, name, runs), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("table", choices=["cost", "survival"])
    parser.add_argument("--seeds", type=int, help="seeds 0..N-1 (default 5 cost, 20 survival)")
    args = parser.parse_args()
    n = args.seeds or (5 if args.table == "cost" else 20)
    (cost if args.table == "cost" else survival)(list(range(n)))


if __name__ == "__main__":
    main()
