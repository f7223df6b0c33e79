"""Rerun sink: every evaluated episode as one ``.rrd`` recording, with a default blueprint.

Layout (``base = /<scenario>/<controller>``, plus ``/seed<k>`` when a run has several seeds):

- ``base/arm`` (LineStrips2D: base, elbow, tip; it ends at the tip) and ``base/trail``
  (LineStrips2D, the last second of the tip path, re-logged every 20 ms);
  ``/<scenario>/reference/tip`` (Points2D).
- Time series (Scalars): ``base/theta`` (two series, joints 1 and 2), ``base/error/joint{1,2}``,
  ``base/torque/joint{1,2}`` (two series: commanded, then applied after the dead-zone),
  ``base/estimates/<name>`` (one series per component), ``base/reward``;
  ``/<scenario>/reference/theta_d`` (two series).
- Static ``base/info`` (TextDocument, markdown): scenario parameters, true plant, the
  controller's gains and the episode's metrics.

One timeline, ``sim_time`` (duration; a control step is ``sim_time / dt``; a ``step`` timeline
made the files 15% larger). Everything is sent in bulk with
``send_columns``; no wall-clock time is logged and the recording id is derived from the run,
so the same run gives the same content. Nothing here simulates: it reads ``EpisodeResult``.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dzarm.envs import validation
from dzarm.eval.files import atomic_path
from dzarm.eval.harness import EpisodeResult, Evaluation
from dzarm.eval.palette import color_of

APPLICATION_ID = "dzarm"
TRAIL_SECONDS = 1.0  # length of the tip trail [s]
TRAIL_POINTS = 50  # points per trail
TRAIL_PERIOD = 0.02  # the trail is re-logged every 20 ms of simulated time [s]


def entity_base(episode: EpisodeResult, several_seeds: bool) -> str:
    """Entity path prefix of an episode: ``/<scenario>/<controller>[/seed<k>]``."""
    base = f"/{episode.scenario.name}/{episode.controller}"
    return f"{base}/seed{episode.seed}" if several_seeds else base


DISPLAY_PERIOD = 5e-3
"""By default the recording logs one sample per 5 ms of simulated time (200 Hz: far above the
reference's 0.64 Hz and a viewer's frame rate; a tenth of the 0.5 ms control steps). Measured
on the README's test-set run (175 episodes): 135 MB, against 154 MB at 4 ms [s]..."""
FULL_RATE_SECONDS = 0.5
"""...except in the first and last half second of each episode, where the errors and torques
(the start-up transient and the dead-zone chatter) are logged at every step [s]."""


def logged_steps(
    n: int, dt: float, decimate: int | None = None, full_rate: bool = False, edges: bool = True
) -> np.ndarray:
    """The control steps of an ``n``-step episode that the recording logs.

    ``full_rate``: every step; ``decimate``: every ``decimate``-th step; by default one per
    :data:`DISPLAY_PERIOD`, plus (with ``edges``, as for the errors and torques) every step in
    the first and last :data:`FULL_RATE_SECONDS`. The metrics always come from every step (the
    harness), whatever is logged.
    """
    if full_rate:
        return np.arange(n)
    if decimate is not None:
        return np.arange(0, n, decimate)
    every = np.arange(0, n, max(round(DISPLAY_PERIOD / dt), 1))
    if not edges:
        return every
    edge = min(round(FULL_RATE_SECONDS / dt), n)
    return np.unique(np.concatenate([np.arange(edge), every, np.arange(n - edge, n)]))


def sampling_note(dt: float, decimate: int | None, full_rate: bool) -> str:
    """How :func:`logged_steps` sampled, in words, for the recording's info document."""
    if full_rate or decimate == 1:
        return f"every control step ({dt:g} s)"
    if decimate is not None:
        return f"every {decimate}-th control step ({decimate * dt:g} s)"
    return (
        f"one sample per {DISPLAY_PERIOD:g} s; the errors and torques also at every control "
        f"step ({dt:g} s) in the first and last {FULL_RATE_SECONDS:g} s; the metrics use "
        "every step"
    )


CHUNK_ROWS = 512
"""Rows per sent chunk: moderate chunks keep the viewer and ``rerun rrd verify`` fast."""


def _send(
    rec: rr.RecordingStream,
    path: str,
    steps: np.ndarray,
    dt: float,
    columns: Callable[[slice], Any],
) -> None:
    """``send_columns`` in chunks of CHUNK_ROWS rows; ``columns(sl)`` builds one chunk's data."""
    for start in range(0, len(steps), CHUNK_ROWS):
        sl = slice(start, start + CHUNK_ROWS)
        index = [rr.TimeColumn("sim_time", duration=_nanoseconds(steps[sl], dt))]
        rec.send_columns(path, indexes=index, columns=columns(sl))


def _nanoseconds(steps: np.ndarray, dt: float) -> np.ndarray:
    """Simulated time of each step as exact integer nanoseconds (no float truncation)."""
    return np.round(steps * dt * 1e9).astype(np.int64).astype("timedelta64[ns]")


def _strips(strips: Sequence[np.ndarray] | np.ndarray) -> Any:
    return rr.LineStrips2D.columns(strips=strips).partition(np.ones(len(strips), dtype=np.int64))


def _scalars(
    rec: rr.RecordingStream,
    path: str,
    steps: np.ndarray,
    dt: float,
    values: np.ndarray,
    names: Sequence[str],
    colors: Sequence[tuple[int, int, int]] | None = None,
) -> None:
    """Send a (T,) or (T, k) array as k series; names and colours are logged statically."""
    _send(rec, path, steps, dt, lambda sl: rr.Scalars.columns(scalars=values[sl]))
    rec.log(path, rr.SeriesLines(names=list(names), colors=colors), static=True)


def _info_markdown(ep: EpisodeResult, sampling: str = "every control step") -> str:
    scenario = ep.scenario
    doc = {
        "scenario": {
            "name": scenario.name,
            "description": scenario.description,
            "episode_seconds": scenario.episode_seconds,
            "torque_limit": scenario.torque_limit,
            "control_period": ep.control_period,
        },
        "truth": {
            "arm": asdict(ep.truth.arm),
            "deadzone": asdict(ep.truth.deadzone),
            "payload": ep.truth.payload,
            "beta": ep.truth.beta.tolist(),
            "disturbance": asdict(ep.truth.disturbance),
        },
        "controller": ep.controller_info,
        "metrics": ep.metrics.to_dict(),
        "seed": ep.seed,
        "recording": {"logged": sampling},
    }
    title = f"# {ep.controller} on {scenario.name}, seed {ep.seed}"
    return f"{title}\n\n```json\n{json.dumps(doc, indent=2)}\n```\n"


def _trail(tip: np.ndarray, keep: np.ndarray, dt: float) -> list[np.ndarray]:
    """For each kept step, the tip path over the preceding TRAIL_SECONDS (TRAIL_POINTS points)."""
    span = max(round(TRAIL_SECONDS / dt), 1)
    stride = max(span // TRAIL_POINTS, 1)
    return [tip[max(k - span, 0) : k + 1 : stride].astype(np.float32) for k in keep]


def log_episode(
    rec: rr.RecordingStream,
    ep: EpisodeResult,
    base: str,
    color: tuple[int, int, int],
    keep: np.ndarray | None = None,
    sampling: str = "every control step",
    display: np.ndarray | None = None,
) -> None:
    """Send one episode's arrays under ``base``.

    The errors and torques are logged at the steps ``keep``, everything else at the steps
    ``display`` (both every step by default).
    """
    keep = np.arange(len(ep.t)) if keep is None else keep
    display = keep if display is None else display
    dt = ep.control_period
    theta, tip = ep.theta[display], ep.tip[display]
    l1 = ep.truth.arm.l1
    elbow = np.stack([l1 * np.cos(theta[:, 0]), l1 * np.sin(theta[:, 0])], -1)
    strips = np.stack([np.zeros_like(elbow), elbow, tip], 1).astype(np.float32)
    _send(rec, f"{base}/arm", display, dt, lambda sl: _strips(strips[sl]))
    rec.log(f"{base}/arm", rr.LineStrips2D.from_fields(colors=[color], radii=[0.004]), static=True)
    trail_steps = np.arange(0, len(ep.t), max(round(TRAIL_PERIOD / dt), 1))
    trail = _trail(ep.tip, trail_steps, dt)
    _send(rec, f"{base}/trail", trail_steps, dt, lambda sl: _strips(trail[sl]))
    rec.log(
        f"{base}/trail",
        rr.LineStrips2D.from_fields(colors=[(*color, 120)], radii=[0.0015]),
        static=True,
    )
    name = ep.controller
    darker = (int(0.55 * color[0]), int(0.55 * color[1]), int(0.55 * color[2]))
    for j in range(2):
        joint = f"joint{j + 1}"
        _scalars(
            rec, f"{base}/error/{joint}", keep, dt, ep.error[keep, j], [f"{name} e{j + 1}"], [color]
        )
        torques = np.stack([ep.torque[keep, j], ep.applied_torque[keep, j]], axis=1)
        labels = [f"{name} τ{j + 1} commanded", f"{name} τ{j + 1} applied"]
        _scalars(rec, f"{base}/torque/{joint}", keep, dt, torques, labels, [color, darker])
    _scalars(
        rec,
        f"{base}/theta",
        display,
        dt,
        ep.theta[display],
        [f"{name} θ1", f"{name} θ2"],
        [color, darker],
    )
    for key, values in ep.estimates.items():
        labels = [f"{name} {key}[{i + 1}]" for i in range(values.shape[1])]
        _scalars(rec, f"{base}/estimates/{key}", display, dt, values[display], labels)
    _scalars(rec, f"{base}/reward", display, dt, ep.reward[display], [f"{name} reward"], [color])
    rec.log(
        f"{base}/info",
        rr.TextDocument(_info_markdown(ep, sampling), media_type=rr.MediaType.MARKDOWN),
        static=True,
    )


def log_reference(rec: rr.RecordingStream, ep: EpisodeResult, keep: np.ndarray) -> None:
    """Send the scenario's reference (tip and joint angles) under ``/<scenario>/reference``."""
    root = f"/{ep.scenario.name}/reference"
    ref_tip = ep.reference_tip[keep]
    _send(
        rec,
        f"{root}/tip",
        keep,
        ep.control_period,
        lambda sl: rr.Points2D.columns(positions=ref_tip[sl]),
    )
    rec.log(f"{root}/tip", rr.Points2D.from_fields(colors=[(0, 0, 0)], radii=[0.008]), static=True)
    _scalars(
        rec,
        f"{root}/theta_d",
        keep,
        ep.control_period,
        ep.theta_d[keep],
        ["θd1", "θd2"],
        [(0, 0, 0), (90, 90, 90)],
    )


def blueprint(evaluation: Evaluation, several_seeds: bool) -> rrb.Blueprint:
    """One tab per scenario: the arm view beside errors, torques and estimates, overlaid."""
    tabs = []
    for scenario in evaluation.scenarios:
        bases = [entity_base(e, several_seeds) for e in evaluation.select(scenario=scenario)]

        def series(name: str, paths: list[str], origin: str = f"/{scenario}") -> rrb.TimeSeriesView:
            return rrb.TimeSeriesView(name=name, origin=origin, contents=paths)

        ref = f"/{scenario}/reference"
        arm = rrb.Spatial2DView(
            name=f"{scenario}: arm",
            origin=f"/{scenario}",
            contents=[f"{ref}/tip", *(f"{b}/{k}" for b in bases for k in ("arm", "trail"))],
            visual_bounds=rrb.VisualBounds2D(x_range=[-0.45, 0.45], y_range=[-0.45, 0.45]),
        )
        plots = rrb.Grid(
            series("error joint 1 [rad]", [f"{b}/error/joint1" for b in bases]),
            series("error joint 2 [rad]", [f"{b}/error/joint2" for b in bases]),
            series("θ, θd [rad]", [f"{ref}/theta_d", *(f"{b}/theta" for b in bases)]),
            series("torque joint 1 [N m]", [f"{b}/torque/joint1" for b in bases]),
            series("torque joint 2 [N m]", [f"{b}/torque/joint2" for b in bases]),
            series("estimates", [f"{b}/estimates/**" for b in bases]),
        )
        tabs.append(rrb.Horizontal(arm, plots, column_shares=[1, 2], name=scenario))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="sim_time"), collapse_panels=False)


def recording_id(evaluation: Evaluation) -> str:
    """A recording id derived from the run's configuration (same run, same id)."""
    key = json.dumps(evaluation.config, sort_keys=True, default=str)
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"dzarm:{key}"))


def write_recording(
    evaluation: Evaluation,
    path: str | Path,
    decimate: int | None = None,
    progress: Callable[[int], object] | None = None,
    full_rate: bool = False,
) -> Path:
    """Write every episode of ``evaluation`` to one ``.rrd`` file and return its path.

    Args:
        evaluation: Harness results.
        path: Output file; parent folders are created.
        decimate: Log every ``decimate``-th step (1 logs all); by default the display rate of
            :func:`logged_steps`.
        progress: Called with 1 after each episode is logged.
        full_rate: Log every control step (as ``decimate=1``).
    """
    if decimate is not None:  # an int64: np.arange takes a larger step as a float
        decimate = validation.integer("decimate", decimate)
    evaluation.require_traces("a recording")
    path = Path(path)
    several_seeds = len({e.seed for e in evaluation.episodes}) > 1
    # The file is renamed into place only after the `with rec:` block wrote its footer.
    with atomic_path(path) as temp:
        rec = rr.RecordingStream(
            APPLICATION_ID, recording_id=recording_id(evaluation), send_properties=False
        )
        rec.save(temp, default_blueprint=blueprint(evaluation, several_seeds))
        with rec:
            # A scenario's reference comes from its longest episode: one that diverged early
            # would cut it short for every controller.
            longest: dict[str, EpisodeResult] = {}
            for ep in evaluation.episodes:
                name = ep.scenario.name
                if name not in longest or len(ep.t) > len(longest[name].t):
                    longest[name] = ep
            for ep in longest.values():
                log_reference(
                    rec, ep, logged_steps(len(ep.t), ep.control_period, decimate, full_rate, False)
                )
            for i, controller in enumerate(evaluation.controllers):
                for ep in evaluation.select(controller=controller):
                    keep = logged_steps(len(ep.t), ep.control_period, decimate, full_rate)
                    display = logged_steps(
                        len(ep.t), ep.control_period, decimate, full_rate, edges=False
                    )
                    base = entity_base(ep, several_seeds)
                    note = sampling_note(ep.control_period, decimate, full_rate)
                    log_episode(rec, ep, base, color_of(controller, i), keep, note, display)
                    if progress is not None:
                        progress(1)
    return path


def describe_recording(path: str | Path) -> dict[str, Any]:
    """Entity paths and row counts of a recording (reads it back with ``rr.chunk.RrdReader``)."""
    reader = rr.chunk.RrdReader(str(path))
    rows: dict[str, int] = {}
    for chunk in reader.stream().to_chunks():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows
