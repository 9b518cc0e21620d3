"""Realtime scheduling of a process: Linux ``SCHED_FIFO`` for the world and the agents.

Why: a robot's control loop must answer a pose within one mocap period (6.7 ms). Under the
default time-sharing scheduler a woken agent may wait behind other runnable tasks of the
same machine for milliseconds (on two shared cores, 5 or more busy Python processes); with a
fixed realtime priority it runs as soon as its pose arrives. This is how control loops run
on Linux robots (PREEMPT_RT guidance, ROS 2 realtime executors); the kernel's RT throttling
(``/proc/sys/kernel/sched_rt_runtime_us``) still leaves the rest of the machine a share.

The policy is set for the calling thread **before** the Zenoh session starts, so every thread
the process creates afterwards (Zenoh's receive and transmit threads, zenoh-python's callback
threads) inherits it: the pose's whole path runs at that priority.

Setting a realtime policy needs ``CAP_SYS_NICE`` (root, or a container with
``cap_add: [SYS_NICE]``) or an ``RLIMIT_RTPRIO`` of at least the priority. Without it the
process keeps the default scheduler, warns once on stderr, and says so in its report
(:class:`Scheduling`): a run never claims a priority it did not get.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Final

from zform.errors import InvalidParameter

MAX_PRIORITY: Final = 98
"""Highest priority accepted (99 is left to the kernel's own watchdog threads)."""

PLANNING_PRIORITY_OFFSET: Final = -1
"""By default an agent replans one level below its control priority (rate-monotonic order:
the 150 Hz pose-to-command path above the 40 Hz replan). Under SCHED_FIFO a task of equal
priority is never preempted, so a replan (about a millisecond) at control priority holds back
the command of any robot whose pose arrives meanwhile on that core; the sweep of
``zform bench runtime`` compares the two at every size (BENCHMARKS.md). See
:func:`planning_priority`."""

GIL_SWITCH_INTERVAL_S: Final = 0.0001
"""``sys.setswitchinterval`` of the world and the agents: a thread waiting for the interpreter
(the control loop, while the replan thread or a Zenoh callback holds it) gets it within 0.1 ms
instead of CPython's 5 ms. Measured with ``zform bench runtime`` (N = 4, SCHED_FIFO): 0.5 ms
left the pose-to-command p99 at 2.5 ms, 0.1 ms brought it under 2 ms."""

WORLD_PRIORITY_OFFSET: Final = 1
"""``zform up`` runs the world one level above the agents: it stands in for the physics and
the motion-capture system, which wait for no robot; starving it would stall every robot."""


@dataclass(frozen=True)
class Scheduling:
    """The scheduling a process asked for and the one it got.

    Attributes
    ----------
    requested : realtime priority asked for, 0 = none (default scheduler)
    policy : ``"fifo"`` (SCHED_FIFO) or ``"other"`` (the default time-sharing scheduler)
    priority : the realtime priority in effect, 0 under ``"other"``
    error : why the requested priority could not be set, or None
    """

    requested: int
    policy: str
    priority: int
    error: str | None = None


def check_priority(priority: int) -> int:
    """``priority`` if it is an int in [0, MAX_PRIORITY]; raises InvalidParameter otherwise."""
    if isinstance(priority, bool) or not isinstance(priority, int):
        raise InvalidParameter(f"realtime priority must be an int, got {priority!r}")
    if not 0 <= priority <= MAX_PRIORITY:
        raise InvalidParameter(
            f"realtime priority must be in [0, {MAX_PRIORITY}] (0: default scheduler), "
            f"got {priority}"
        )
    return priority


def current() -> Scheduling:
    """The calling thread's scheduling as it is now (nothing requested)."""
    if not hasattr(os, "sched_getscheduler"):
        return Scheduling(0, "other", 0)
    policy = os.sched_getscheduler(0)
    if policy == os.SCHED_FIFO:
        return Scheduling(0, "fifo", os.sched_getparam(0).sched_priority)
    return Scheduling(0, "other", 0)


def apply_realtime_priority(priority: int) -> Scheduling:
    """Run the calling thread (and the threads it starts from now on) at ``priority``.

    ``priority`` 0 leaves the scheduler alone. A refused request is not an error: the process
    runs on the default scheduler and the returned :class:`Scheduling` carries the reason
    (also printed once on stderr).

    Raises
    ------
    InvalidParameter
        If ``priority`` is not an int in [0, MAX_PRIORITY].
    """
    check_priority(priority)
    if priority == 0:
        now = current()
        return Scheduling(0, now.policy, now.priority)
    if not hasattr(os, "sched_setscheduler"):
        return _refused(priority, "this platform has no SCHED_FIFO")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        return _refused(
            priority,
            f"{exc.strerror or exc}: needs CAP_SYS_NICE (root, or docker cap_add SYS_NICE) "
            "or an RLIMIT_RTPRIO (ulimit -r) of at least the priority",
        )
    except OSError as exc:
        return _refused(priority, str(exc))
    return Scheduling(priority, "fifo", priority)


def planning_priority(control: int, requested: int | None = None) -> int:
    """The SCHED_FIFO priority of an agent's replan thread, 0 when control runs unprioritised.

    ``requested`` None: one level below ``control`` (PLANNING_PRIORITY_OFFSET, at least 1).
    Otherwise 1 <= ``requested`` <= ``control``: never above the pose-to-command path.

    Why replans may run at control priority: below it, a team's replans wait for every
    robot's control and Zenoh threads, and a replan thread preempted while it holds the
    interpreter lock also holds back its own control loop (priority inversion on the GIL).
    For large teams on few cores that can cost more than it saves (BENCHMARKS.md). At control
    priority the replan yields the CPU
    around its solve (``AgentProcess._plan``), so that the control loops that woke meanwhile
    do not wait for the whole replan. `zform bench runtime` measures both at every team size
    (BENCHMARKS.md).

    Raises
    ------
    InvalidParameter
        If ``requested`` is not an int in [1, control], or is given without a control priority.
    """
    check_priority(control)
    if requested is None:
        return max(1, control + PLANNING_PRIORITY_OFFSET) if control else 0
    check_priority(requested)
    if control == 0:
        raise InvalidParameter(
            f"replan priority {requested} needs a realtime control priority (--rt-priority)"
        )
    if not 1 <= requested <= control:
        raise InvalidParameter(
            f"replan priority must be in [1, {control}] (at most the control priority), "
            f"got {requested}"
        )
    return requested


def set_this_thread_priority(scheduling: Scheduling, priority: int) -> int:
    """Run the calling thread at SCHED_FIFO ``priority`` from now on (an agent's replan thread).

    Does nothing unless the process runs under SCHED_FIFO (``scheduling.policy``); lowering a
    thread's own priority, or keeping it, needs no privilege. Returns the priority the thread
    runs at (0: the default scheduler).
    """
    if scheduling.policy != "fifo":
        return 0
    try:
        os.sched_setparam(0, os.sched_param(priority))
    except OSError:
        return scheduling.priority
    return priority


def _refused(priority: int, why: str) -> Scheduling:
    print(
        f"zform: realtime priority {priority} not set ({why}); running on the default scheduler",
        file=sys.stderr,
        flush=True,
    )
    return Scheduling(priority, "other", 0, why)
