"""How every numba kernel of dzarm is compiled: lazily, once, into numba's on-disk cache.

Each kernel compiles at its first call (no signatures given, so importing a module compiles
nothing) for the one set of argument types the code passes it, and keeps the machine code in
numba's cache: ``__pycache__`` beside the installed source, or, where that folder is not
writable (a read-only install), the user's cache (``~/.cache/numba``), or ``NUMBA_CACHE_DIR``
when it is set. A fresh install compiles kernels for about 20 s of CPU on its first runs;
``python -m dzarm.eval.warmup`` (run by ``make install``) compiles them ahead. Where no cache
folder is writable at all, the kernels still work, compiled anew in each process, with one
warning.
"""

from __future__ import annotations

import types
import warnings
from collections.abc import Callable
from typing import Any

import numba
from numba.extending import register_jitable

_UNCACHEABLE = "cannot cache function"  # numba's RuntimeError when no cache folder is writable
_warned: list[bool] = []  # the one warning is given


def kernel(
    variant: str = "", namespace: dict[str, Any] | None = None, **options: Any
) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(cache=True, **options)``, without the cache where no folder is writable.

    Numba names a function's cache entry by its name and line, not by its options nor by the
    functions it calls: a second compilation of one function with other options
    (``parallel=True``) or other callees must be a ``variant``, compiled from a copy of the
    function named ``<name>_<variant>``, or it would load the first one's machine code from the
    cache. ``namespace`` replaces globals in the copy (the actuator chain of the step).
    """

    def compile_lazily(function: Callable[..., Any]) -> Any:
        if variant:
            function = _renamed(function, f"{function.__name__}_{variant}", namespace)
        try:
            return numba.njit(cache=True, **options)(function)
        except RuntimeError as error:
            if _UNCACHEABLE not in str(error):
                raise
        if not _warned:
            _warned.append(True)
            warnings.warn(
                f"numba finds no writable cache folder (beside {function.__module__}'s source, "
                "nor the user's cache): dzarm's kernels compile again in every process; set "
                "NUMBA_CACHE_DIR to a writable folder",
                RuntimeWarning,
                stacklevel=2,
            )
        return numba.njit(**options)(function)

    return compile_lazily


@register_jitable
def copy_rows(source, target, start):  # pragma: no cover
    """``target[start : start + len(source)] = source``, element by element.

    The slice assignment compiles numba's broadcasting and its shape error message: 3 s of
    CPU here, for the first kernel that has one. The copy is the same bits.
    """
    for i in range(source.shape[0]):
        for j in range(source.shape[1]):
            target[start + i, j] = source[i, j]


def _renamed(
    function: Any, name: str, namespace: dict[str, Any] | None = None
) -> types.FunctionType:
    """A copy of the module-level ``function`` (same code and source) named ``name``.

    Its globals are the function's, or a copy of them updated with ``namespace``.
    """
    scope = function.__globals__ if namespace is None else {**function.__globals__, **namespace}
    copy = types.FunctionType(
        function.__code__, scope, name, function.__defaults__, function.__closure__
    )
    copy.__qualname__, copy.__doc__ = name, function.__doc__
    return copy
