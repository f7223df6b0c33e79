"""The actuator elements, applied per joint in this order (see :mod:`.chain`).

Adding an element: a module like :mod:`.deadzone` (its parameters, its function, its
:class:`~dzarm.envs.elements.chain.Element`) and one line: an entry of the list below, or a
:func:`register_element` call where it is defined (a user's module, imported before the first
step). A scenario sets its parameters and draw ranges by name, with no change to
:class:`~dzarm.envs.scenarios.Scenario`: ``Scenario(..., elements={"gain": {"gain": (2, 1)}})``.
"""

from __future__ import annotations

from dzarm.envs.elements.chain import Element, chain, chain_key, register_element
from dzarm.envs.elements.deadzone import DEAD_ZONE, dead_zone_terms
from dzarm.envs.elements.saturation import SATURATION, saturation_terms

for _element in [
    SATURATION,
    DEAD_ZONE,
]:
    register_element(_element)

__all__ = [
    "DEAD_ZONE",
    "SATURATION",
    "Element",
    "chain",
    "chain_key",
    "dead_zone_terms",
    "register_element",
    "saturation_terms",
]
