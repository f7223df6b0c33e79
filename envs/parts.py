"""The plant's parts besides the actuator elements, and the layouts of the current chain.

The arm (eq. 5's base parameters, the link lengths), the disturbance, the sensor noise, the
initial offsets and the reference's columns, declared as :class:`~dzarm.envs.schema.Part`
entries, each with how it reads a :class:`~dzarm.envs.scenarios.Scenario`. The plant row is
``arm, disturbance, noise, reference, elements...``: the columns the step kernel reads by
constant come first, so an added element shifts nothing before it. The draw vector is
``arm, elements..., disturbance, noise, initial`` (then the reference block): the order of
the draws of every existing scenario (a scenario that draws none of an element's parameters
draws nothing for it).
"""

from __future__ import annotations

from typing import Any

from dzarm.envs.dynamics import TRAJECTORY_WIDTH
from dzarm.envs.elements import chain, chain_key
from dzarm.envs.elements.chain import Element
from dzarm.envs.ranges import PHASE
from dzarm.envs.schema import Draw, Layout, Param, Part, Slot, draw_slots, parameter_table


def _arm(sc: Any) -> dict[str, Any]:
    arm = sc.arm.scaled(sc.mass_scale.low).with_payload(sc.payload.low)
    return {
        "beta": arm.beta,
        "lengths": sc.arm.lengths,
        "payload": sc.payload,
        "mass_scale": sc.mass_scale,
    }


def _disturbance(sc: Any) -> dict[str, Any]:
    d = sc.disturbance
    random = sc.random_phase and d.active
    return {
        "l2_amplitude": d.l2_amplitude,
        "l2_frequency": (d.l2_frequency,),
        "l2_phase": d.l2_phase,
        "l2_decay": (d.l2_decay,),
        "persistent_amplitude": d.persistent_amplitude,
        "persistent_frequency": (d.persistent_frequency,),
        "persistent_phase": d.persistent_phase,
        "spare": (0.0,),
        "disturbance_scale": sc.disturbance_scale,
        "phase": PHASE if random else None,
    }


def _noise(sc: Any) -> dict[str, Any]:
    n = sc.noise
    return {
        "noise_std": (n.theta_std, n.theta_std, n.dtheta_std, n.dtheta_std),
        "noise_scale": sc.noise_scale,
    }


def _initial(sc: Any) -> dict[str, Any]:
    return {"theta_offset": sc.initial.theta_offset, "dtheta_offset": sc.initial.dtheta_offset}


ARM = Part(
    "arm",
    (
        Param(
            "beta",
            "kg m^2",
            "true base parameters a1, a2, a3 (§1), payload and mass applied",
            size=3,
        ),
        Param("lengths", "m", "link lengths l1, l2", low=0.0, strict=True),
    ),
    draws=(
        Draw("payload", size=1, low=0.0, doc="tip payload mass [kg] (§1, parallel-axis rule)"),
        Draw(
            "mass_scale",
            size=1,
            low=0.0,
            strict=True,
            doc="factor on both links' masses and inertias",
        ),
    ),
    settings=_arm,
)
DISTURBANCE = Part(
    "disturbance",
    (
        Param("l2_amplitude", "N m", "amplitude of the decaying term"),
        Param("l2_frequency", "rad/s", "its angular frequency", size=1),
        Param("l2_phase", "rad", "its phase"),
        Param("l2_decay", "s", "its time constant", size=1, low=0.0, strict=True),
        Param("persistent_amplitude", "N m", "amplitude of the persistent term"),
        Param("persistent_frequency", "rad/s", "its angular frequency", size=1),
        Param("persistent_phase", "rad", "its phase"),
        Param("spare", "-", "unused (the packed block is 4 x 3)", size=1),
    ),
    draws=(
        Draw("disturbance_scale", ("l2_amplitude", "persistent_amplitude"), per="all", low=0.0),
        Draw("phase", ("l2_phase", "persistent_phase"), how="value", per="entry"),
    ),
    field="disturbance",
    shape=(4, 3),
    settings=_disturbance,
)
NOISE = Part(
    "noise",
    (
        Param(
            "noise_std",
            "rad, rad/s",
            "sensor noise std of theta1, theta2, dtheta1, dtheta2",
            size=4,
            low=0.0,
        ),
    ),
    draws=(Draw("noise_scale", ("noise_std",), per="all", low=0.0),),
    settings=_noise,
)
REFERENCE = Part(
    "reference",
    (
        Param("reference", "rad, rad/s", "scale row [A1, A2, w] given to controllers", size=3),
        Param("reference_kind", "-", "the reference's kind (docs/model.md §2)", size=1),
        Param("trajectory", "-", "the reference's parameter row", size=TRAJECTORY_WIDTH),
    ),
)
INITIAL = Part(
    "initial",
    (),
    draws=(
        Draw("theta_offset", size=2, how="value", doc="offset on each joint angle [rad]"),
        Draw("dtheta_offset", size=2, how="value", doc="offset on each joint rate [rad/s]"),
    ),
    settings=_initial,
)


def element_settings(element: Element, sc: Any) -> dict[str, Any]:
    """An element's settings in scenario ``sc``.

    Its declared defaults and draws (fixed at 1 for a scale), then the scenario's named fields
    (the part's ``settings``), then ``sc.elements[name]``.
    """
    from dzarm.envs.ranges import ONE

    values: dict[str, Any] = {p.name: p.default for p in element.part.params}
    values |= {d.setting: ONE if d.how == "scale" else None for d in element.part.draws}
    if element.part.settings is not None:
        values |= element.part.settings(sc)
    return values | sc.element_settings(element.name)


def plant_parts() -> tuple[Part, ...]:
    """The parts in plant-row order (for the current chain)."""
    return (ARM, DISTURBANCE, NOISE, REFERENCE, *(e.part for e in chain()))


def draw_parts() -> tuple[Part, ...]:
    """The parts in draw-vector order (for the current chain)."""
    return (ARM, *(e.part for e in chain()), DISTURBANCE, NOISE, INITIAL)


_LAYOUTS: dict[str, tuple[Layout, list[Slot]]] = {}


def layouts() -> tuple[Layout, list[Slot]]:
    """The plant row layout and the draw slots of the current chain (built once per chain)."""
    key = chain_key()
    if key not in _LAYOUTS:
        layout = Layout(plant_parts())
        _LAYOUTS[key] = (layout, draw_slots(draw_parts(), layout))
    return _LAYOUTS[key]


def plant_layout() -> Layout:
    """The plant row layout of the current chain."""
    return layouts()[0]


def model_table() -> str:
    """The parameter table of docs/model.md ("Parameters of the plant"), for the chain."""
    parts = (ARM, *(e.part for e in chain()), DISTURBANCE, NOISE, INITIAL, REFERENCE)
    return parameter_table(parts)


def _offset(key: str) -> int:
    return Layout((ARM, DISTURBANCE, NOISE, REFERENCE)).offsets[key]


# Columns the step kernel reads as constants: those of the parts before the elements.
BETA = _offset("arm.beta")
LENGTHS = _offset("arm.lengths")
DISTURBANCE_COLUMNS = _offset("disturbance.l2_amplitude")
A_L2, W_L2 = DISTURBANCE_COLUMNS, _offset("disturbance.l2_frequency")
PHASE_L2, DECAY = _offset("disturbance.l2_phase"), _offset("disturbance.l2_decay")
A_P, W_P = _offset("disturbance.persistent_amplitude"), _offset("disturbance.persistent_frequency")
PHASE_P = _offset("disturbance.persistent_phase")
NOISE_STD = _offset("noise.noise_std")
REFERENCE_SCALE = _offset("reference.reference")
REFERENCE_KIND = _offset("reference.reference_kind")
TRAJECTORY = _offset("reference.trajectory")
