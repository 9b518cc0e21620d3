"""Compiled kernels of the numerical core: the arithmetic of a replan as loops over scalars.

Each kernel is written once, in Python that numba compiles (zform/kernels/separation.py), and
is built ahead of time into the extension module ``zform.kernels._compiled`` when zform is
installed (setup.py, zform/kernels/build.py). The agent and the simulator call the same
compiled code, for one robot or for thousands; neither imports numba for it.

A source tree that was never built (no ``_compiled`` next to this file) compiles the same
functions with numba on first use instead: the same results, at the cost of numba's import and
compile time in that process. :func:`backend` says which one runs; processes report it.
"""

from __future__ import annotations

from functools import cache
from types import SimpleNamespace
from typing import Any, Literal

Backend = Literal["aot", "jit"]

__all__ = ["Backend", "backend", "kernels"]


@cache
def _load() -> tuple[Backend, Any]:
    try:
        from zform.kernels import _compiled  # type: ignore[attr-defined]
    except ImportError:
        import numba

        from zform.kernels import separation

        jit = numba.njit(separation.CHECK_SIGNATURE, cache=True)
        return "jit", SimpleNamespace(separation_check=jit(separation.check))
    return "aot", _compiled


def kernels() -> Any:
    """The kernels' module: ``separation_check`` (:func:`zform.kernels.separation.check`)."""
    return _load()[1]


def backend() -> Backend:
    """``"aot"`` when the ahead-of-time build is installed, ``"jit"`` when numba compiles the
    kernels in this process."""
    return _load()[0]
