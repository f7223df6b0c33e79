"""The controllers of a harness run: each drives a contiguous slice of the batch's arms.

Registered names are built with :func:`dzarm.controllers.make_controller` at the run's control
period; objects are used as given. A run of adjacent paper laws is fused into one
:class:`~dzarm.controllers.bank.LawBank` (one call per step instead of one per controller,
the same numbers). :class:`Runners` is the loop's actor over all of them
(:func:`dzarm.envs.loop.closed_loop`): it records each controller's estimates before it asks
for the step's torques, so that estimate k is what computed torque k.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from dzarm.controllers import Controller, make_controller
from dzarm.controllers.bank import fusable, fuse
from dzarm.envs import Truth
from dzarm.envs.arrays import FloatArray
from dzarm.envs.batch import ArmBatch
from dzarm.envs.compiled import kernel
from dzarm.eval.recorders import Recorder, Trace


class Policy(Protocol):
    """Anything with SB3's ``predict`` signature."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Any, Any]:
        """Return ``(action, state)`` for ``observation``."""
        ...


ControllerSpec = str | Controller | Policy


def controller_name(spec: ControllerSpec) -> str:
    """Display name of a controller spec."""
    if isinstance(spec, str):
        return spec
    return str(getattr(spec, "name", type(spec).__name__))


def _build(spec: ControllerSpec, dt: float) -> Policy:
    if isinstance(spec, str):
        return make_controller(spec, dt)
    if isinstance(spec, Controller) and abs(spec.control_period - dt) > 1e-15:
        raise ValueError(
            f"controller {spec.name!r} integrates at control_period={spec.control_period} s "
            f"but the env steps at {dt} s"
        )
    if not callable(getattr(spec, "predict", None)):
        raise TypeError(f"a controller needs a predict() method, got {type(spec).__name__}")
    return spec


@dataclass
class Group:
    """One controller of a batch: its policy and the contiguous arms it drives."""

    name: str
    policy: Policy
    arms: slice
    starts: NDArray[np.bool_]
    """``episode_start`` for SB3-style policies: True until their first step."""
    direct: bool
    """A :class:`Controller` with the base ``predict``: called through ``act`` (the same
    numbers: its ``episode_start`` would be all False), which checks less per step."""
    estimates: dict[str, FloatArray] = field(default_factory=dict)
    """Per name, the estimates of every arm, rows laid out like the trace (arm a's sample k
    in row ``offset[a] + k``), (rows, k)."""
    shapes: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per name, the shape of one arm's estimate."""
    offset: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Where each of its arms' rows start in ``estimates``."""
    limit: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Each of its arms' episode length [control steps]."""
    names: tuple[str, ...] = ()
    outs: tuple[FloatArray, ...] = ()
    """The arrays of ``estimates``, in the order of ``names``."""
    plain: bool = False
    """Its estimates come as (arms, width) C-contiguous float64 arrays (recorded as they are)."""

    def read_estimates(self) -> dict[str, FloatArray]:
        """The policy's estimates now (none if it has no ``estimates``)."""
        getter = getattr(self.policy, "estimates", None)
        return getter() if callable(getter) else {}

    def describe(self) -> dict[str, Any]:
        """The policy's ``describe()`` (empty if it has none)."""
        describe = getattr(self.policy, "describe", None)
        return describe() if callable(describe) else {}

    def act(self, obs: FloatArray) -> FloatArray:
        """The policy's torques (arms, 2) for its arms' observations."""
        if self.direct:  # the harness's observations are finite float64 rows
            return self.policy._act_checked(obs)  # type: ignore[attr-defined]
        out, _ = self.policy.predict(obs, None, self.starts, True)
        self.starts[:] = False
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)


@kernel()
def _record_rows(k, offset, limit, values, outs):  # pragma: no cover
    """Write sample k of one controller's estimates, one (arms, width) array per name.

    Row k of arm a's block of ``outs[n]`` (its rows start at ``offset[a]``) is
    ``values[n][a]``. Returns False, writing nothing more, at a value whose shape does not fit
    its array.
    """
    for n in range(len(values)):
        value, out = values[n], outs[n]
        if value.shape[0] != offset.shape[0] or value.shape[1] != out.shape[1]:
            return False
        for a in range(offset.shape[0]):
            if k < limit[a]:
                r = offset[a] + k
                for j in range(value.shape[1]):
                    out[r, j] = value[a, j]
    return True


def _build_groups(
    controllers: Sequence[ControllerSpec], sim: ArmBatch, per_controller: int
) -> list[Group]:
    """Build (names) and reset every controller for its ``per_controller`` contiguous arms.

    A controller object is reset once for all its arms, whatever their scenarios, and told
    their references (``set_references``). A controller marked ``privileged`` (the ``oracle``
    anchor) is also told its arms' true plants (``set_truths``); no other controller is.
    """
    groups = []
    for j, spec in enumerate(controllers):
        policy = _build(spec, sim.control_period)
        arms = slice(j * per_controller, (j + 1) * per_controller)
        # A Controller is reset before the loop so that estimates[k] is what computes torque[k];
        # other policies learn of the new episode through episode_start, as in SB3.
        is_controller = isinstance(policy, Controller)
        if isinstance(policy, Controller):
            policy.reset(per_controller)
            policy.set_references(sim.plant.reference[arms])
            if policy.privileged:  # the truth goes to the declared upper anchors only
                policy.set_truths([_truth(sim, i) for i in range(arms.start, arms.stop)])
        direct = is_controller and type(policy).predict is Controller.predict
        starts = np.full(per_controller, not is_controller)
        groups.append(Group(controller_name(spec), policy, arms, starts, direct))
    return groups


def _runners(groups: Sequence[Group], trace: Recorder) -> list[Group]:
    """The groups the loop calls, each with its estimate buffers (a trace's only).

    A run of adjacent groups whose controllers :func:`fusable` accepts becomes one group of a
    :class:`~dzarm.controllers.bank.LawBank`: one call per step instead of one per controller,
    with the same numbers. The others are called as they are.
    """
    runners: list[Group] = []
    run: list[Group] = []

    def close() -> None:
        bank = fuse([g.policy for g in run]) if len(run) >= 2 else None  # type: ignore[misc]
        if bank is None:
            runners.extend(run)
        else:
            arms = slice(run[0].arms.start, run[-1].arms.stop)
            runners.append(
                Group(
                    "+".join(g.name for g in run),
                    bank,
                    arms,
                    np.zeros(bank.num_arms, dtype=bool),
                    direct=True,
                )
            )
        run.clear()

    for group in groups:
        if group.direct and fusable(group.policy):
            run.append(group)
        else:
            close()
            runners.append(group)
    close()
    if not isinstance(trace, Trace):
        return runners
    for group in runners:
        limit = trace.limit[group.arms].copy()
        offset = trace.offset[group.arms] - trace.offset[group.arms.start]
        rows = int(limit.sum())
        first = group.read_estimates()
        for name, value in first.items():
            v = np.asarray(value, dtype=np.float64)
            group.shapes[name] = v.shape[1:]
            group.estimates[name] = np.zeros((rows, int(np.prod(v.shape[1:], dtype=np.int64))))
        group.plain = all(
            isinstance(v, np.ndarray)
            and v.dtype == np.float64
            and v.ndim == 2
            and v.flags.c_contiguous
            for v in first.values()
        )
        group.offset, group.limit = offset, limit
        group.names, group.outs = tuple(group.estimates), tuple(group.estimates.values())
    return runners


def _share_estimates(groups: Sequence[Group], runners: Sequence[Group], trace: Trace) -> None:
    """Give each fused group its rows of its runner's estimate buffers (views).

    Under the names its own controller reports: ``case1`` has no ``beta_a``.
    """
    for runner in runners:
        for group in groups:
            if group is runner or not (runner.arms.start <= group.arms.start < runner.arms.stop):
                continue
            first = int(trace.offset[group.arms.start] - trace.offset[runner.arms.start])
            rows = slice(first, first + int(trace.limit[group.arms].sum()))
            for name in group.read_estimates():
                group.estimates[name] = runner.estimates[name][rows]
                group.shapes[name] = runner.shapes[name]


def _truth(sim: ArmBatch, i: int) -> Truth:
    episode = sim.episode(i)
    assert episode is not None  # every arm was reset before the controllers are built
    return episode.truth


def _record_estimates(group: Group, k: int) -> None:
    """Write the estimates that control step k of ``group`` uses (sample k)."""
    values = group.read_estimates()
    if group.plain and tuple(values) == group.names:  # (arms, width) float64, as at the start
        arrays = tuple(values.values())
    else:
        try:
            arrays = tuple(
                np.ascontiguousarray(values[name], dtype=np.float64).reshape(len(group.limit), -1)
                for name in group.names
            )
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{group.name}: estimates() changed names or shapes: {exc}") from None
    if not _record_rows(k, group.offset, group.limit, arrays, group.outs):
        raise ValueError(f"{group.name}: estimates() changed shape during the episode")


def _check_distinct(controllers: Sequence[ControllerSpec]) -> None:
    """One object per entry, and one name per controller (results are selected by name)."""
    seen: set[int] = set()
    for spec in controllers:
        if isinstance(spec, Controller):
            if id(spec) in seen:
                raise ValueError(
                    f"controller object {controller_name(spec)!r} is given twice; a controller "
                    "holds the state of its own arms, so pass one object per entry"
                )
            seen.add(id(spec))
    names = [controller_name(spec) for spec in controllers]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(
            f"two controllers are named {twice[0]!r}: tables and figures tell them apart by "
            "name, so give each its own (set its name attribute)"
        )


class Runners:
    """The loop's actor over every runner group: estimates recorded, then each group's torques.

    A group whose arms have all ended is no longer called (:meth:`finished`); the others are
    told which of their arms still run (``Controller.set_active``).
    """

    def __init__(self, groups: Sequence[Group], num_arms: int) -> None:
        self.live = list(groups)
        self.action = np.zeros((num_arms, 2))
        self.k = 0

    def act(self, obs: FloatArray) -> FloatArray:
        """Record the estimates of step k, then return every live group's torques."""
        action, k = self.action, self.k
        for group in self.live:
            if group.outs:
                _record_estimates(group, k)
            action[group.arms] = group.act(obs[group.arms])
        self.k = k + 1
        return action

    def finished(self, active: NDArray[np.bool_]) -> None:
        """Drop the groups whose arms all ended; tell the others which of theirs still run."""
        self.live = [g for g in self.live if active[g.arms].any()]
        for group in self.live:  # finished arms of a running controller: skip their work
            if isinstance(group.policy, Controller):
                group.policy.set_active(active[group.arms])
