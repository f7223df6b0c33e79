"""``dzarm speed``'s report: pass/fail against the targets, the markdown, the text and the plot."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from dzarm.eval.files import atomic_path
from dzarm.eval.speed_envs import format_single_env
from dzarm.eval.speed_settings import (
    ACROBOT_ID,
    ACTION_LIMIT,
    ARM_ID,
    MAX_KERNEL_STEPS,
    MAX_VECTOR_STEPS,
    MIN_KERNEL_STEPS,
    MIN_VECTOR_STEPS,
    SUITE_BASELINE_SECONDS,
    TARGET_N,
    TARGET_RESETS,
    TARGET_ROOFLINE_SHARE,
    TARGET_RUN_SECONDS,
    TARGET_SAMPLE_RATIO,
    TARGET_SUITE_SECONDS,
    TARGET_SUITE_SPEEDUP,
)

if TYPE_CHECKING:
    from dzarm.eval.speed_against import AgainstResult
    from dzarm.eval.speed_envs import MemoryResult, ResetResult, SingleEnvResult, SizeResult
    from dzarm.eval.speed_suite import SuiteResult, TrainingResult


@dataclass
class SpeedResult:
    """Everything ``dzarm speed`` measured, with how and where."""

    command: str
    date: str
    machine: dict[str, str]
    arm_steps: int
    repeats: int
    sizes: list[SizeResult] = field(default_factory=list)
    single: SingleEnvResult | None = None
    resets: ResetResult | None = None
    memory: list[MemoryResult] = field(default_factory=list)
    suite: SuiteResult | None = None
    training: TrainingResult | None = None
    seconds: float = 0.0
    """Wall time of the whole run."""
    cpu_seconds: float = 0.0
    """CPU time of this process over the run (all its threads)."""
    default_run: bool = False
    """Whether the run used the default settings (the wall-time target applies to those)."""
    against: AgainstResult | None = None
    """The side-by-side rates of this tree and another revision (``--against``)."""

    @property
    def roofline(self) -> float:
        """The per-core limit: the best plant-kernel arm-steps/s over N (0 if none)."""
        return max((s.kernel for s in self.sizes), default=0.0)

    @property
    def roofline_at(self) -> str:
        """`` at N = n`` for the size that set the roofline ('' if none)."""
        best = max(self.sizes, key=lambda s: s.kernel, default=None)
        return "" if best is None else f" at N = {best.num_envs}"

    def share(self, rate: float) -> float | None:
        """``rate`` [arm-steps/s] as a fraction of the roofline (None without a roofline)."""
        return rate / self.roofline if self.roofline > 0 else None


@dataclass(frozen=True)
class Target:
    """One speed target: what it asks, what was measured, and whether it is met."""

    name: str
    goal: str
    measured: str
    met: bool | None
    """None: not measured in this run."""


def _ratio(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f}x"


def targets(result: SpeedResult) -> list[Target]:
    """The targets' pass/fail lines for ``result`` (``met`` None where nothing was measured)."""
    out: list[Target] = []
    suite = result.suite
    if suite is None:
        out += [
            Target(
                "test suite, evaluate(traces=False)", f"<= {TARGET_SUITE_SECONDS:g} s", "—", None
            ),
            Target(
                f"test suite, speed-up over the {SUITE_BASELINE_SECONDS:g} s of the "
                "per-controller harness",
                f">= {TARGET_SUITE_SPEEDUP:g}x",
                "—",
                None,
            ),
        ]
    else:
        met = suite.seconds <= TARGET_SUITE_SECONDS
        out.append(
            Target(
                "test suite, evaluate(traces=False)",
                f"<= {TARGET_SUITE_SECONDS:g} s",
                f"{suite.seconds:.2f} s",
                met,
            )
        )
        speedup = SUITE_BASELINE_SECONDS / suite.seconds
        out.append(
            Target(
                f"test suite, speed-up over the {SUITE_BASELINE_SECONDS:g} s of the per-controller "
                "harness",
                f">= {TARGET_SUITE_SPEEDUP:g}x",
                _ratio(speedup),
                speedup >= TARGET_SUITE_SPEEDUP,
            )
        )
    single = result.single
    out.append(
        Target(
            f"single env under action_space.sample(), vs {ACROBOT_ID}",
            f">= {TARGET_SAMPLE_RATIO:g}x",
            _ratio(single.sample_ratio if single else None),
            None if single is None else single.sample_ratio >= TARGET_SAMPLE_RATIO,
        )
    )
    resets = result.resets
    out.append(
        Target(
            "single env resets/s (reset() without seed)",
            f">= {TARGET_RESETS:,.0f}/s",
            "—" if resets is None else f"{resets.arm:,.0f}/s",
            None if resets is None else resets.arm >= TARGET_RESETS,
        )
    )
    row = next((s for s in result.sizes if s.num_envs == TARGET_N), None)
    share = None if row is None else result.share(row.closed_loop)
    out.append(
        Target(
            f"vector env + hinf at N = {TARGET_N}, share of the roofline",
            f">= {TARGET_ROOFLINE_SHARE:.0%}",
            "—" if share is None else f"{share:.0%}",
            None if share is None else share >= TARGET_ROOFLINE_SHARE,
        )
    )
    out.append(
        Target(
            "whole dzarm speed run (default settings)",
            f"< {TARGET_RUN_SECONDS:g} s",
            f"{result.seconds:.0f} s ({result.cpu_seconds:.0f} s of CPU)"
            + ("" if result.default_run else ", not the defaults"),
            result.seconds < TARGET_RUN_SECONDS if result.default_run else None,
        )
    )
    return out


def plot_path(out: Path) -> Path:
    """Where the plot goes: beside the markdown, same name, ``.png``."""
    return out.with_suffix(".png")


def write_plot(result: SpeedResult, path: Path) -> Path:
    """Arm-steps/s against N, log-log, with the roofline as a horizontal line (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [s.num_envs for s in result.sizes]
    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    ax.plot(n, [s.kernel for s in result.sizes], "o-", color="0.45", label="plant kernel (1 core)")
    ax.plot(
        n,
        [s.random for s in result.sizes],
        "s-",
        color="tab:blue",
        label="vector env, random actions",
    )
    ax.plot(
        n,
        [s.closed_loop for s in result.sizes],
        "^-",
        color="tab:red",
        label="vector env + hinf (closed loop)",
    )
    if result.roofline > 0:
        ax.axhline(
            result.roofline,
            color="black",
            linestyle="--",
            linewidth=1.2,
            label=f"roofline {result.roofline / 1e6:.2f}M arm-steps/s",
        )
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(n, [str(x) for x in n])
    ax.minorticks_off()
    ax.set_xlabel("arms N")
    ax.set_ylabel("arm-steps/s")
    ax.set_title(f"dzarm speed, {result.date}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temp:
        fig.savefig(temp, dpi=110, format="png")
    plt.close(fig)
    return path


def _yes(met: bool | None) -> str:
    return "—" if met is None else ("yes" if met else "**no**")


def _pct(share: float | None) -> str:
    return "—" if share is None else f"{share:.1%}"


def _rate(x: float) -> str:
    return f"{x:,.0f}"


def format_markdown(result: SpeedResult, plot: str | None = None) -> str:
    """docs/speed.md: command, machine, the targets, then one table per measurement."""
    from dzarm.envs.batch import PARALLEL_FROM

    m = result.machine
    lines = [
        "# Simulator speed",
        "",
        f"Regenerate with `{result.command}` (the whole run took {result.seconds:.0f} s of wall "
        f"time and {result.cpu_seconds:.0f} s of this process's CPU time).",
        "",
        f"- Date: {result.date}",
        f"- Machine: {m['cpu']}, {m['cores']} cores (os.cpu_count()), {m['platform']}; load "
        f"averages (1, 5, 15 min) {m['load']} at the start, {m.get('load_end', 'unknown')} at "
        "the end. The machine may be shared: timings are noisy.",
        f"- Software: Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, "
        f"gymnasium {m['gymnasium']}, torch {m['torch']}, stable-baselines3 "
        f"{m['stable-baselines3']}",
        f"- Each rate is the best of {result.repeats} timed repeat(s) (time.perf_counter) after "
        "a warm-up; at each N the plant kernel and the two vector-env modes take turns, so "
        "that their bests come from the same stretch of this host's drifting speed. So is the "
        "test suite through evaluate(traces=False), after a 10-step run of every controller "
        "that loads its compiled kernels. Its traced and per-scenario paths and the training "
        "loop are timed once.",
        "- Roofline: the best arm-steps/s of the plant-only kernel (`dzarm.eval.roofline`: "
        "dead-zone, RK4 under zero-order hold and the reference in one compiled loop on one "
        f"core) over the sizes N: **{_rate(result.roofline)} arm-steps/s**"
        f'{result.roofline_at}. Each "share of roofline" is a rate over it.',
        "",
    ]
    if plot:
        lines += [f"![arm-steps/s against N, log-log, with the roofline]({plot})", ""]
    lines += ["## Targets", "", "| target | goal | measured | met |", "|---|---|---|---|"]
    lines += [f"| {t.name} | {t.goal} | {t.measured} | {_yes(t.met)} |" for t in targets(result)]
    lines += [
        "",
        "## Arm-steps/s against N",
        "",
        f'Vector env: `gym.make_vec("{ARM_ID}", num_envs=N, '
        'vectorization_mode="vector_entry_point")`, random actions pre-drawn in '
        f"[-{ACTION_LIMIT:g}, {ACTION_LIMIT:g}] N m, or closed loop obs -> hinf.act(obs) -> step. "
        f"Vector steps per measurement: {result.arm_steps} / N clamped to "
        f"[{MIN_VECTOR_STEPS}, {MAX_VECTOR_STEPS}]; kernel steps: {result.arm_steps} / N "
        f"clamped to [{MIN_KERNEL_STEPS}, {MAX_KERNEL_STEPS}]. "
        + (
            f"The vector env steps batches of {PARALLEL_FROM} arms or more on all cores "
            "(DZARM_PARALLEL_FROM); the plant kernel uses one."
            if PARALLEL_FROM
            else "The vector env and the plant kernel both run on one core (DZARM_PARALLEL_FROM "
            "unset)."
        ),
        "",
        "| N | plant kernel | vector env, random | share of roofline | vector env + hinf "
        "| share of roofline |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for s in result.sizes:
        lines.append(
            f"| {s.num_envs} | {_rate(s.kernel)} | {_rate(s.random)} "
            f"| {_pct(result.share(s.random))} | {_rate(s.closed_loop)} "
            f"| {_pct(result.share(s.closed_loop))} |"
        )
    single = result.single
    if single is not None:
        lines += [
            "",
            "## Single env",
            "",
            f"`gym.make` with default wrappers, {single.steps} pre-drawn actions per repeat; "
            "the env is reset (inside the timed loop) whenever an episode ends. Under "
            "`action_space.sample()` the arm's torques span +-1000 N m, so it diverges within a "
            f"few steps and resets often. {ACROBOT_ID}'s sampled actions are -1, 0 or 1 N m.",
            "",
            f"| env | actions | steps/s | vs {ACROBOT_ID} | share of roofline |",
            "|---|---|---:|---:|---:|",
            f"| {ARM_ID} | action_space.sample() | {_rate(single.arm_sample)} "
            f"| {single.sample_ratio:.2f}x | {_pct(result.share(single.arm_sample))} |",
            f"| {ARM_ID} | uniform [-{ACTION_LIMIT:g}, {ACTION_LIMIT:g}] N m "
            f"| {_rate(single.arm_small)} | {single.small_ratio:.2f}x "
            f"| {_pct(result.share(single.arm_small))} |",
            f"| {ACROBOT_ID} | action_space.sample() | {_rate(single.acrobot)} | 1.00x | |",
        ]
    resets = result.resets
    if resets is not None:
        lines += [
            "",
            "## Resets",
            "",
            f"`gym.make` with default wrappers, {resets.resets} resets per repeat; seeded: "
            '`reset(seed=k)` with a new k each time. "steps per reset" is how many '
            "roofline arm-steps one reset costs.",
            "",
            f"| env | seed | resets/s | vs {ACROBOT_ID} | steps per reset |",
            "|---|---|---:|---:|---:|",
        ]
        for env, seed, rate, ref in (
            (ARM_ID, "no", resets.arm, resets.acrobot),
            (ARM_ID, "yes", resets.arm_seeded, resets.acrobot_seeded),
            (ACROBOT_ID, "no", resets.acrobot, resets.acrobot),
            (ACROBOT_ID, "yes", resets.acrobot_seeded, resets.acrobot_seeded),
        ):
            cost = _rate(result.roofline / rate) if result.roofline > 0 else "—"
            lines.append(f"| {env} | {seed} | {_rate(rate)} | {rate / ref:.2f}x | {cost} |")
    if result.memory:
        lines += [
            "",
            "## Memory per arm",
            "",
            'The vector env: "arrays" sums the `nbytes` of its arrays with a leading N axis, '
            'over N; "allocated" is what tracemalloc sees for its construction, `reset(seed=0)` '
            "and one step (arrays, generators, episode objects), as the growth from N / 4 to N "
            "arms per extra arm (what does not grow with N left out).",
            "",
            "| scenario | N | arrays [B/arm] | allocated [B/arm] | largest arrays [B/arm] |",
            "|---|---:|---:|---:|---|",
        ]
        for mem in result.memory:
            top = ", ".join(f"`{name}` {size:,.0f}" for name, size in mem.largest())
            lines.append(
                f"| {mem.scenario} | {mem.num_arms} | {mem.array_bytes:,.0f} "
                f"| {mem.traced_per_arm:,.0f} | {top} |"
            )
    lines += ["", "## Test-suite evaluation", ""]
    suite = result.suite
    if suite is None:
        lines.append("Skipped (--skip-suite).")
    else:
        lines += [
            f"Scenarios: {', '.join(suite.scenarios)}; seeds: "
            f"{', '.join(map(str, suite.seeds))}; controllers: {', '.join(suite.controllers)} "
            f"({suite.episodes} episodes, {suite.arm_steps:,} arm-steps); no plots, no files.",
            "",
            "| path | wall time [s] | arm-steps/s | share of roofline |",
            "|---|---:|---:|---:|",
        ]
        if suite.per_scenario_seconds is not None:
            rate = suite.arm_steps / suite.per_scenario_seconds
            lines.append(
                f"| one batch per scenario (`run_batch` in a loop) "
                f"| {suite.per_scenario_seconds:.3g} | {_rate(rate)} "
                f"| {_pct(result.share(rate))} |"
            )
        if suite.traced_seconds is not None:
            rate = suite.arm_steps / suite.traced_seconds
            lines.append(
                f"| `evaluate(controllers, scenarios, seeds)`, every per-step array "
                f"kept | {suite.traced_seconds:.3g} | {_rate(rate)} "
                f"| {_pct(result.share(rate))} |"
            )
        rate = suite.arm_steps / suite.seconds
        lines.append(
            f"| `evaluate(controllers, scenarios, seeds, traces=False)`: the metrics "
            f"(the target) | {suite.seconds:.3g} | {_rate(rate)} "
            f"| {_pct(result.share(rate))} |"
        )
    lines += ["", "## Residual training loop", ""]
    tr = result.training
    if tr is None:
        lines.append("Skipped (--skip-train).")
    else:
        lines += [
            f"PPO with `dzarm train`'s settings: {tr.num_envs} arms, rollouts of "
            f"{tr.rollout_steps} agent steps per arm, one agent step = {tr.hold} control steps. "
            f"{tr.rollouts} timed iteration(s) (rollout + `train()`) after one warm-up: "
            f"{tr.agent_steps} agent steps in {tr.seconds:.2f} s = "
            f"**{tr.agent_steps_per_second:,.0f} agent steps/s** "
            f"({_rate(tr.arm_steps / tr.seconds)} arm-steps/s, "
            f"{_pct(result.share(tr.arm_steps / tr.seconds))} of the roofline). "
            f"Bottleneck: {tr.bottleneck}.",
            "",
            "| part | time [s] | share | agent steps/s if only this |",
            "|---|---:|---:|---:|",
        ]
        for name, seconds in tr.parts():
            alone = _rate(tr.agent_steps / seconds) if seconds > 0 else "—"
            lines.append(f"| {name} | {seconds:.2f} | {seconds / tr.seconds:.0%} | {alone} |")
    lines += against_lines(result.against, markdown=True)
    return "\n".join(lines) + "\n"


def against_lines(against: AgainstResult | None, markdown: bool = False) -> list[str]:
    """The side-by-side rates of ``--against``: a markdown section, or console lines."""
    if against is None:
        return []
    rows = [
        (
            f"closed loop, vector env + hinf at N = {against.num_envs} ({against.steps} steps)",
            against.closed_loop,
        )
    ]
    if against.suite is not None:
        rows.append(("test suite, evaluate(traces=False)", against.suite))
    name = f"{against.revision} ({against.commit})"
    if not markdown:
        lines = [f"side by side with {name}, in turns, best of {against.repeats}:"]
        for what, r in rows:
            lines.append(
                f"  {what}: this tree {_rate(r.new)} arm-steps/s, {against.revision} "
                f"{_rate(r.old)}, ratio {r.ratio:.2f}x"
            )
        return lines
    lines = [
        "",
        f"## Side by side with {name}",
        "",
        f"This tree and {name} in two processes (`dzarm speed --against`), taking turns repeat "
        f"by repeat in alternating order; each rate is the best of {against.repeats}.",
        "",
        f"| measurement | this tree [arm-steps/s] | {against.revision} [arm-steps/s] | ratio |",
        "|---|---:|---:|---:|",
    ]
    for what, r in rows:
        lines.append(f"| {what} | {_rate(r.new)} | {_rate(r.old)} | {r.ratio:.2f}x |")
    return lines


def format_text(result: SpeedResult) -> str:
    """The console summary: the targets and the main rates."""
    lines = [
        f"roofline (plant kernel, 1 core): {_rate(result.roofline)} arm-steps/s",
        f"  {'N':>6} {'kernel':>12} {'random':>12} {'hinf':>12} {'hinf/roof':>9}",
    ]
    for s in result.sizes:
        lines.append(
            f"  {s.num_envs:>6} {s.kernel:>12,.0f} {s.random:>12,.0f} "
            f"{s.closed_loop:>12,.0f} {_pct(result.share(s.closed_loop)):>9}"
        )
    if result.single is not None:
        lines += [
            "single env:",
            *("  " + line for line in format_single_env(result.single).splitlines()),
        ]
    if result.resets is not None:
        r = result.resets
        lines.append(
            f"resets/s: {ARM_ID} {r.arm:,.0f} (seeded {r.arm_seeded:,.0f}), "
            f"{ACROBOT_ID} {r.acrobot:,.0f} (seeded {r.acrobot_seeded:,.0f})"
        )
    for mem in result.memory:
        lines.append(
            f"memory per arm ({mem.scenario}): {mem.array_bytes:,.0f} B of arrays, "
            f"{mem.traced_per_arm:,.0f} B allocated"
        )
    suite = result.suite
    if suite is None:
        lines.append("test suite: skipped")
    else:
        old = (
            ""
            if suite.per_scenario_seconds is None
            else f", one batch per scenario {suite.per_scenario_seconds:.2f} s"
        )
        kept = (
            ""
            if suite.traced_seconds is None
            else f", with every array {suite.traced_seconds:.2f} s"
        )
        lines.append(
            f"test suite: {len(suite.scenarios)} scenarios x {len(suite.seeds)} seeds x "
            f"{len(suite.controllers)} controllers = {suite.episodes} episodes: "
            f"evaluate(traces=False) {suite.seconds:.2f} s{kept}{old}"
        )
    tr = result.training
    if tr is None:
        lines.append("training loop: skipped")
    else:
        split = ", ".join(f"{name.split(' (')[0]} {s / tr.seconds:.0%}" for name, s in tr.parts())
        lines.append(f"training loop: {tr.agent_steps_per_second:,.0f} agent steps/s ({split})")
    lines.append("targets:")
    for t in targets(result):
        lines.append(f"  {_yes(t.met).strip('*'):>4}  {t.name}: {t.measured} (goal {t.goal})")
    lines += against_lines(result.against)
    return "\n".join(lines)
