"""A user's controller by import path: the spec ``MODULE:FACTORY``, with no packaging step.

``dzarm eval --controllers my_ctrl:PD`` (or ``evaluate(["my_ctrl:PD", ...])``) imports the
module ``my_ctrl`` and builds its attribute ``PD``:

- ``MODULE`` is a dotted module name (``my_ctrl``, ``lab.controllers``). The current folder is
  searched first while it is imported, as ``python -m`` does, so a ``my_ctrl.py`` in the
  folder where ``dzarm eval`` runs is found.
- ``FACTORY`` is a :class:`~dzarm.controllers.Controller` subclass or any callable returning a
  Controller (a dotted attribute path such as ``Gains.pd`` works too). It is called as
  ``FACTORY(control_period=h)``, the keyword being the run's control period [s], and the
  controller it returns must have ``control_period == h``.
- The controller is named by the spec (``my_ctrl:PD``) in tables, figures and results.json,
  as a saved policy is named by ``residual:PATH``.

Registered names win: a spec whose part before ``:`` is a registered controller (``residual``,
``track``) is that controller's ``NAME:ARGUMENT``. Every failure (module not found, attribute
missing, not callable, no ``control_period`` keyword, a result that is not a Controller) is a
one-line ``ValueError``.
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import sys
from collections.abc import Callable
from typing import Any

from dzarm.controllers.base import Controller

_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")

UserFactory = Callable[..., Any]


def _bad(spec: str, reason: str) -> ValueError:
    return ValueError(f"controller {spec!r} (MODULE:FACTORY): {reason}")


def _import(spec: str, module: str) -> Any:
    """Import ``module`` with the current folder first on ``sys.path`` (as ``python -m``)."""
    cwd = os.getcwd()
    added = cwd not in sys.path and "" not in sys.path
    if added:
        sys.path.insert(0, cwd)
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        name = exc.name or ""
        if name and (module == name or module.startswith(name + ".")):  # the module itself
            raise _bad(
                spec, f"no module named {name!r} in the current folder ({cwd}) or on sys.path"
            ) from None
        raise _bad(spec, f"importing {module!r} failed: ModuleNotFoundError: {exc}") from None
    except Exception as exc:
        raise _bad(spec, f"importing {module!r} failed: {type(exc).__name__}: {exc}") from None
    finally:
        if added:
            sys.path.remove(cwd)


def load_factory(spec: str) -> UserFactory:
    """The callable named by ``spec`` (``MODULE:FACTORY``), imported but not called.

    Raises:
        ValueError: One line: a malformed spec, a module that is not found or fails to import,
            a missing attribute, or one that is not callable.
    """
    module, sep, attribute = spec.partition(":")
    if not sep or not _DOTTED.fullmatch(module) or not _DOTTED.fullmatch(attribute):
        raise _bad(spec, "both parts must be dotted Python names, e.g. my_ctrl:PD")
    target: Any = _import(spec, module)
    for part in attribute.split("."):
        if not hasattr(target, part):
            where = getattr(target, "__file__", None) or getattr(target, "__name__", module)
            raise _bad(spec, f"{module!r} ({where}) has no attribute {attribute!r}")
        target = getattr(target, part)
    if not callable(target):
        raise _bad(
            spec, f"{attribute} is a {type(target).__name__}, not a Controller class or callable"
        )
    return target


def _check_signature(spec: str, factory: UserFactory, control_period: float) -> None:
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # a builtin without a signature: the call will tell
        return
    try:
        signature.bind(control_period=control_period)
    except TypeError as exc:
        raise _bad(
            spec,
            f"it is called as {spec.partition(':')[2]}(control_period=h), h the run's control "
            f"period [s], but its signature {signature} does not take that: {exc}",
        ) from None


def build(spec: str, control_period: float) -> Controller:
    """Build the controller of ``spec`` at ``control_period`` [s] and name it ``spec``.

    Raises:
        ValueError: One line (see :func:`load_factory`), or the factory's own error, a
            result that is not a Controller, or one of another control period.
    """
    factory = load_factory(spec)
    _check_signature(spec, factory, control_period)
    try:
        controller = factory(control_period=control_period)
    except Exception as exc:
        raise _bad(
            spec,
            f"{spec.partition(':')[2]}(control_period={control_period:g}) raised "
            f"{type(exc).__name__}: {exc}",
        ) from None
    if not isinstance(controller, Controller):
        raise _bad(
            spec,
            f"it returned a {type(controller).__name__}, not a dzarm.controllers.Controller",
        )
    period = getattr(controller, "control_period", None)
    if period != control_period:
        raise _bad(
            spec,
            f"it returned a controller of control_period={period} s but the run steps at "
            f"{control_period:g} s; pass control_period on to Controller.__init__",
        )
    controller.name = spec
    return controller
