"""Saturation: the commanded torque clipped to the actuator's limit, per joint.

``sat(tau) = min(max(tau, -limit), limit)``; its output is the commanded torque that the
torque metrics and the reward read (docs/model.md §7).
"""

from __future__ import annotations

from typing import Any

from numba.extending import register_jitable

from dzarm.envs.elements.chain import Element
from dzarm.envs.schema import Param, Part


@register_jitable
def saturation_terms(tau, limit):
    """``tau`` clipped to ``[-limit, limit]`` [N m]."""
    return min(max(tau, -limit), limit)


def _settings(scenario: Any) -> dict[str, Any]:
    return {"torque_limit": scenario.torque_limit}


SATURATION = Element(
    Part(
        "saturation",
        (Param("torque_limit", "N m", "actuator limit per joint", low=0.0, strict=True),),
        field="torque_limit",
        shape=(2,),
        settings=_settings,
    ),
    saturation_terms,
    commanded=True,
    in_truth=False,
)
