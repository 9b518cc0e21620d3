"""Compiled kernels of the numerical core: the arithmetic of a replan as loops over scalars.

Each kernel is written once, in Python that numba compiles (zform/kernels/separation.py and
schedule.py; the layout of their packed arguments in layout.py, importable without numba), and
is built ahead of time into the extension module ``zform.kernels._compiled`` when zform is
installed (setup.py, zform/kernels/build.py). The agent and the simulator call the same
compiled code, for one robot or for thousands; neither imports numba for it.

A source tree that was never built (no ``_compiled`` next to this file), or whose kernels'
source changed since it was built (an editable install after an edit), compiles the same
functions with numba on first use instead, and says so on stderr: the same results as a fresh
build, at the cost of numba's import and compile time in that process. :func:`backend` says
which one runs; processes report it.
"""

from __future__ import annotations

import hashlib
import sys
from functools import cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

Backend = Literal["aot", "jit"]

__all__ = ["SOURCES", "Backend", "backend", "kernels", "source_digest"]

SOURCES = (
    "confidence.py",
    "layout.py",
    "schedule.py",
    "separation.py",
    "target.py",
    "trade.py",
)
"""The files the compiled kernels are built from, in this folder."""


def source_digest() -> int:
    """A 63-bit digest of :data:`SOURCES`, built into the compiled module: a build older than
    its source is told apart from a current one."""
    h = hashlib.sha256()
    for name in SOURCES:
        h.update((Path(__file__).parent / name).read_bytes())
    return int.from_bytes(h.digest()[:8], "little") >> 1


@cache
def _load() -> tuple[Backend, Any]:
    try:
        from zform.kernels import _compiled  # type: ignore[attr-defined]
    except ImportError:
        return "jit", _jit()
    if _compiled.source_digest() != source_digest():
        print(
            "zform.kernels: the compiled kernels are older than their source "
            "(reinstall zform: pip install -e .); compiling the source with numba meanwhile",
            file=sys.stderr,
        )
        return "jit", _jit()
    return "aot", _compiled


def _jit() -> Any:
    import numba

    from zform.kernels import confidence, schedule, separation, target, trade

    def jit(function: Any) -> Any:
        # Typed on first call rather than by the build's signatures: numba's explicit
        # signatures take writable arrays only, and the wrappers pass read-only views too
        # (np.broadcast_to), which the compiled module's exports accept.
        return numba.njit(cache=True)(function)

    return SimpleNamespace(
        separation_check=jit(separation.check),
        separation_positions=jit(separation.positions),
        separation_monitor=jit(separation.monitor),
        schedule_advance=jit(schedule.advance),
        schedule_profiles=jit(schedule.profiles),
        schedule_neighbourhood=jit(schedule.neighbourhood),
        trade_step=jit(trade.step),
        trade_exchange=jit(trade.exchange),
        confidence_gate=jit(confidence.gate),
        target=jit(target.target),
        schedule_projected_profiles=jit(schedule.projected_profiles),
    )


def kernels() -> Any:
    """The kernels: ``separation_check``, ``separation_positions``, ``separation_monitor``
    (:func:`~zform.kernels.separation.check`, :func:`~zform.kernels.separation.positions`,
    :func:`~zform.kernels.separation.monitor`), ``schedule_advance``, ``schedule_profiles``
    (:func:`~zform.kernels.schedule.advance`, :func:`~zform.kernels.schedule.profiles`),
    ``schedule_projected_profiles`` (:func:`~zform.kernels.schedule.projected_profiles`) and
    ``schedule_neighbourhood`` (:func:`~zform.kernels.schedule.neighbourhood`) and
    ``trade_step`` and ``trade_exchange`` (:func:`~zform.kernels.trade.step`,
    :func:`~zform.kernels.trade.exchange`), ``confidence_gate``
    (:func:`~zform.kernels.confidence.gate`) and ``target``
    (:func:`~zform.kernels.target.target`)."""
    return _load()[1]


def backend() -> Backend:
    """``"aot"`` when the ahead-of-time build is installed, ``"jit"`` when numba compiles the
    kernels in this process."""
    return _load()[0]
