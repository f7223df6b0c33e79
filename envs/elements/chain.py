"""Actuator elements and their chain: commanded torque -> element -> ... -> applied torque.

An element is one module of this package: a :class:`~dzarm.envs.schema.Part` declaring its
per-joint parameters and their draws, a numba ``register_jitable`` function
``f(tau, p1, p2, ...) -> tau`` of one joint's torque and that joint's parameter values (one
source for numpy and numba), and its registration (:func:`register_element`, or a line of
the chain list in ``__init__.py``). Per joint, the step applies the elements in chain order;
the output of the element marked ``commanded`` (the saturation) is the commanded torque the
metrics read, the last output is the applied torque, to which the disturbance is added.

Numba caches the step kernel by its name and source line, not by the functions it calls, so
the kernel of a chain is compiled under a name keyed by :func:`chain_key` (see
:func:`dzarm.envs.batch.chain_kernel`). The chain is frozen when the first kernel is built.
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from numba.extending import register_jitable

from dzarm.envs.schema import Layout, Part


@dataclass(frozen=True)
class Element:
    """One actuator element of the chain.

    Attributes:
        part: Its declared parameters (each per joint: ``size`` 2) and draws.
        function: ``f(tau, *params) -> tau`` for one joint, ``register_jitable``; it gets the
            joint's value of each parameter, in the part's order.
        commanded: Its output is the commanded torque (the saturation's).
        truth: Builds the :class:`~dzarm.envs.params.Truth` field ``truth_field`` from the
            episode's values (parameter -> tuple); None with a ``truth_field`` of None keeps
            the element out of the truth, None alone records it in ``Truth.elements``.
        truth_field: The Truth field it fills, or None.
        in_truth: Record its values in the truth (``Truth.elements`` unless ``truth_field``);
            the saturation's limit is the scenario's, not the episode's, so it is not.
    """

    part: Part
    function: Callable[..., Any]
    commanded: bool = False
    truth: Callable[[dict[str, tuple[float, ...]]], Any] | None = None
    truth_field: str | None = None
    in_truth: bool = True

    @property
    def name(self) -> str:
        """The element's registry name (its part's)."""
        return self.part.name


_CHAIN: list[Element] = []
_FROZEN: list[str] = []  # the chain key once a kernel has been built
_KEY: list[str] = []  # the current chain's key, computed once per change


def register_element(element: Element) -> None:
    """Append ``element`` to the chain (after the dead-zone), before any kernel is built.

    Raises:
        ValueError: A name already registered, or a parameter that is not per joint.
        RuntimeError: The chain is frozen (a step kernel has been built in this process).
    """
    if _FROZEN:
        raise RuntimeError(
            f"register actuator element {element.name!r} before the first step kernel is "
            "built (before this process steps any env, batch or evaluation)"
        )
    if any(e.name == element.name for e in _CHAIN):
        raise ValueError(f"actuator element {element.name!r} is registered already")
    if any(p.size != 2 for p in element.part.params):
        raise ValueError(f"actuator element {element.name!r}: every parameter is per joint")
    _CHAIN.append(element)
    _KEY.clear()


def chain() -> tuple[Element, ...]:
    """The registered elements, in the order the step applies them."""
    return tuple(_CHAIN)


def chain_key() -> str:
    """A short hash of the chain: element names, parameters and function sources."""
    if _KEY:
        return _KEY[0]
    digest = hashlib.sha1()
    for e in _CHAIN:
        digest.update(repr((e.name, [p.name for p in e.part.params], e.commanded)).encode())
        digest.update(inspect.getsource(e.function).encode())
    _KEY.append(digest.hexdigest()[:10])
    return _KEY[0]


def freeze() -> str:
    """Freeze the chain (a kernel is being built for it) and return its key."""
    if not _FROZEN:
        _FROZEN.append(chain_key())
    return _FROZEN[0]


def actuate_function(layout: Layout) -> Callable[..., Any]:
    """``actuate(tau, i, j, plant) -> (commanded, applied)`` of the chain, jitable.

    Generated source: one call per element with the joint's plant columns (offsets from
    ``layout``), so the compiled step reads each parameter straight from the plant row.
    """
    lines = ["def actuate(tau, i, j, plant):", "    commanded = tau"]
    namespace: dict[str, Any] = {}
    for k, e in enumerate(_CHAIN):
        namespace[f"element_{k}"] = e.function
        args = ", ".join(
            f"plant[i, {layout.offsets[f'{e.name}.{p.name}']} + j]" for p in e.part.params
        )
        lines.append(f"    tau = element_{k}(tau, {args})")
        if e.commanded:
            lines.append("    commanded = tau")
    lines.append("    return commanded, tau")
    exec(compile("\n".join(lines), f"<dzarm actuator chain {chain_key()}>", "exec"), namespace)
    return register_jitable(inline="always")(namespace["actuate"])
