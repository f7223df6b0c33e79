"""The actuator dead-zone of eq. 10, per joint.

``D(tau) = mu_r (tau - b_r)`` above b_r, 0 inside (b_l, b_r), ``mu_l (tau - b_l)`` below b_l
(docs/model.md §1). A scenario scales each break point by its own draw of
``deadzone_scale`` and both slopes of a joint by one draw of ``slope_scale`` (A2 keeps
mu_l = mu_r under a common scale).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba.extending import register_jitable

from dzarm.envs.elements.chain import Element
from dzarm.envs.schema import Draw, Param, Part


@register_jitable
def dead_zone_terms(tau, b_r, b_l, mu_r, mu_l):
    """Eq. 10: mu_r (tau - b_r) above b_r, 0 inside (b_l, b_r), mu_l (tau - b_l) below b_l."""
    return mu_r * np.maximum(tau - b_r, 0.0) + mu_l * np.minimum(tau - b_l, 0.0)


def _settings(scenario: Any) -> dict[str, Any]:
    dz = scenario.deadzone
    return {
        "b_r": dz.b_r,
        "b_l": dz.b_l,
        "mu_r": dz.mu_r,
        "mu_l": dz.left_slopes,
        "deadzone_scale": scenario.deadzone_scale,
        "slope_scale": scenario.slope_scale,
    }


def _truth(values: dict[str, tuple[float, ...]]) -> Any:
    from dzarm.envs.params import DeadZoneParams
    from dzarm.envs.ranges import trusted

    return trusted(
        DeadZoneParams,
        b_r=values["b_r"],
        b_l=values["b_l"],
        mu_r=values["mu_r"],
        mu_l=values["mu_l"],
    )


DEAD_ZONE = Element(
    Part(
        "deadzone",
        (
            Param("b_r", "N m", "right break point (eq. 10)", low=0.0, strict=True),
            Param("b_l", "N m", "left break point (eq. 10)", high=0.0, strict=True),
            Param("mu_r", "-", "right slope (eq. 10)", low=0.0, strict=True),
            Param("mu_l", "-", "left slope (eq. 10; = mu_r under A2)", low=0.0, strict=True),
        ),
        draws=(
            Draw("deadzone_scale", ("b_r", "b_l"), per="entry", low=0.0, strict=True),
            Draw("slope_scale", ("mu_r", "mu_l"), per="joint", low=0.0, strict=True),
        ),
        field="deadzone",
        shape=(4, 2),
        settings=_settings,
    ),
    dead_zone_terms,
    truth=_truth,
    truth_field="deadzone",
)
