"""Pose-to-command round trips timed by the world, its stalls, and the CPU time of a process.

Why: an agent times its own pose-to-command latency from the moment the pose reaches its inbox
to the moment its command has been handed to Zenoh. That leaves out the pose's way through
Zenoh and the kernel into the agent (its receive thread may itself wait for a core), the
command's way back, and any time the agent's clock-reading thread was preempted before it
stamped the arrival. The world sees the whole loop on one clock: when it handed robot i's
pose of frame f to Zenoh, and when robot i's command answering frame f reached its inbox.
:class:`RoundTripMeter` keeps the first and matches the second (commands carry the frame
they answer), so the agents' figure has an independent check, and a command that reaches the
world later than one mocap period after its pose is counted as late by the world itself.
"""

from __future__ import annotations

import math
import os
import resource
from array import array
from typing import Any, Final

import numpy as np

from zform.errors import InvalidParameter
from zform.runtime.report import RoundTrips, Stall, Stalls

FRAMES_KEPT: Final = 64
"""Publish times kept per robot: a command answering an older frame (more than 0.4 s at
150 Hz) is not matched and is counted as unmatched."""


class RoundTripMeter:
    """Matches each robot's commands to the mocap frames they answer (world clock).

    Parameters
    ----------
    robots : N, robot ids 1..N
    period_s : one mocap period, s: a round trip longer than this is late
    """

    def __init__(self, robots: int, period_s: float) -> None:
        if robots < 1:
            raise InvalidParameter(f"robots must be >= 1, got {robots}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise InvalidParameter(f"period_s must be finite and > 0, got {period_s}")
        self.period_s = period_s
        # Frame number and publish time per robot, in a ring indexed by frame mod FRAMES_KEPT.
        self._frame = np.full((robots, FRAMES_KEPT), -1, dtype=np.int64)
        self._sent = np.zeros((robots, FRAMES_KEPT))
        # 8 bytes a sample (50 Hz per robot: 23 MB for 16 robots over an hour, not 90 as floats).
        self._samples_us = array("d")
        self._worst_us = np.zeros(robots)
        self.late = 0
        self.unmatched = 0  # a frame too old, never published, or answered twice

    def published(self, robot_id: int, frame: int, at: float) -> None:
        """Robot ``robot_id``'s pose of ``frame`` was handed to the transport at ``at`` s."""
        slot = frame % FRAMES_KEPT
        self._frame[robot_id - 1, slot] = frame
        self._sent[robot_id - 1, slot] = at

    def answered(self, robot_id: int, frame: int, at: float) -> float | None:
        """A command of ``robot_id`` answering ``frame`` arrived at ``at`` s (same clock).

        Returns the round trip in s, or None if the frame is not (or no longer) known. Each
        frame is matched once: a second command for it is unmatched (the agent sends one).
        """
        slot = frame % FRAMES_KEPT
        if frame < 0 or self._frame[robot_id - 1, slot] != frame:
            self.unmatched += 1
            return None
        self._frame[robot_id - 1, slot] = -1
        rtt = at - float(self._sent[robot_id - 1, slot])
        us = rtt * 1e6
        self._samples_us.append(us)
        if us > self._worst_us[robot_id - 1]:
            self._worst_us[robot_id - 1] = us
        if rtt > self.period_s:
            self.late += 1
        return rtt

    def report(self) -> RoundTrips:
        """Percentiles of the round trips (µs), the late and unmatched counts."""
        s = np.frombuffer(self._samples_us, dtype=np.float64) if self._samples_us else None
        pct = (lambda q: float(np.percentile(s, q))) if s is not None else (lambda q: None)
        return RoundTrips(
            samples=len(self._samples_us),
            p50=pct(50),
            p99=pct(99),
            max=float(s.max()) if s is not None else None,
            late=self.late,
            late_rate=self.late / len(self._samples_us) if self._samples_us else None,
            unmatched=self.unmatched,
            worst_per_robot_us=tuple(float(v) for v in self._worst_us),
        )


def cpu_seconds() -> dict[str, float]:
    """User and system CPU time of this process so far (all its threads), s."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {"user": ru.ru_utime, "system": ru.ru_stime}


ZENOH_THREAD_PREFIXES: Final = ("app-", "tx-", "rx-", "net-", "acc-")
"""Names Zenoh gives the threads of its runtimes (``ZENOH_RUNTIME``)."""


def thread_cpu_seconds() -> dict[int, tuple[str, float]]:
    """Each thread of this process: native id -> (its OS name, user + system CPU so far, s).

    From ``/proc/self/task``; empty where there is none. A thread that ends between the
    listing and its read is left out.
    """
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return {}
    ticks_per_s = float(os.sysconf("SC_CLK_TCK"))
    out: dict[int, tuple[str, float]] = {}
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/stat", encoding="ascii", errors="replace") as f:
                text = f.read()
            name = text[text.index("(") + 1 : text.rindex(")")]
            fields = text[text.rindex(")") + 2 :].split()
            # Fields 14 and 15 of proc(5) (utime, stime), counted after the name.
            out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / ticks_per_s)
        except (OSError, ValueError, IndexError):
            continue
    return out


def cpu_by_role(
    before: dict[int, tuple[str, float]],
    after: dict[int, tuple[str, float]],
    roles: dict[int, str],
) -> dict[str, float]:
    """CPU time each role of thread used between two :func:`thread_cpu_seconds`, s.

    ``roles`` names some threads by native id (e.g. the control loop, the replan thread);
    Zenoh's are recognised by name (:data:`ZENOH_THREAD_PREFIXES`); every other thread counts
    as ``"other"`` (Python callback threads, watchdogs).
    """
    out = dict.fromkeys([*dict.fromkeys(roles.values()), "zenoh", "other"], 0.0)
    for tid, (name, cpu) in after.items():
        role = roles.get(tid)
        if role is None:
            role = "zenoh" if name.startswith(ZENOH_THREAD_PREFIXES) else "other"
        out[role] += cpu - before.get(tid, (name, 0.0))[1]
    return {k: round(v, 4) for k, v in out.items()}


STALLS_KEPT: Final = 100
"""Stalls listed in a report (the count goes on)."""


class StallLog:
    """The world's runs of late frames (stalls): when each began, how many frames it held and
    how far behind its deadline the world fell, s.

    The world calls :meth:`late` for a frame that missed its deadline and :meth:`on_time` for
    one that did not; consecutive late frames are one stall.
    """

    def __init__(self) -> None:
        self._open: dict[str, Any] | None = None  # the stall going on
        self.stalls: list[dict[str, Any]] = []
        self.count = 0

    def late(self, t: float, behind_s: float) -> None:
        """Frame at simulated time ``t`` published ``behind_s`` s after its deadline."""
        if self._open is None:
            self.count += 1
            self._open = {"t": round(t, 3), "frames_late": 0, "behind_ms": 0.0}
            if len(self.stalls) < STALLS_KEPT:
                self.stalls.append(self._open)
        stall = self._open
        stall["frames_late"] += 1
        stall["behind_ms"] = round(max(stall["behind_ms"], behind_s * 1e3), 2)

    def on_time(self) -> None:
        self._open = None

    def report(self) -> Stalls:
        # Copies: a partial report is serialised on another thread while stalls go on.
        return Stalls(count=self.count, listed=tuple(Stall(**stall) for stall in self.stalls))


def usable_cpus() -> int:
    """CPUs this process (and the processes it starts) may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def peak_memory_mb() -> float:
    """Peak resident memory of this process so far, MB.

    ``VmHWM`` from ``/proc/self/status``: Linux keeps ``getrusage``'s ``ru_maxrss`` across
    ``exec``, so a process spawned by a larger one (the agents by ``zform up``) would report its
    parent's peak. ``ru_maxrss`` only where there is no ``/proc``.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
