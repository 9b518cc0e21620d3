"""The machine's stolen time: CPU time the hypervisor gave to other guests while this virtual
machine wanted it (``steal`` in ``/proc/stat``).

A benchmark reads it around each run (``zform bench runtime``'s ``steal_ms``): now and then
every process of a team stalls at once for tens of milliseconds, and a run whose stalls
coincide with stolen time measured the host, not zform.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


class StolenTime:
    """The stolen time of all CPUs together, read from an open ``/proc/stat``.

    :meth:`seconds` is None where the kernel does not say (no ``/proc/stat``, or no steal
    column).
    """

    def __init__(self) -> None:
        self._fd: int | None = None
        try:
            self._fd = os.open("/proc/stat", os.O_RDONLY)
        except OSError:
            return
        self._ticks_per_s = float(os.sysconf("SC_CLK_TCK"))

    def seconds(self) -> float | None:
        """Stolen time since the machine booted, s (10 ms steps on most kernels)."""
        if self._fd is None:
            return None
        try:
            head = os.pread(self._fd, 256, 0).split(b"\n", 1)[0].split()
            return int(head[8]) / self._ticks_per_s  # cpu user nice system idle ... steal
        except (OSError, ValueError, IndexError):
            return None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def stolen_ms_during(run: Callable[[], T]) -> tuple[T, float | None]:
    """``run()``'s result and the machine's stolen time while it ran, ms (None: unknown)."""
    stolen = StolenTime()
    try:
        before = stolen.seconds()
        out = run()
        after = stolen.seconds()
    finally:
        stolen.close()
    if before is None or after is None:
        return out, None
    return out, (after - before) * 1e3
