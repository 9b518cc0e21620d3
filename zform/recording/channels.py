"""What a recording holds, computed from what the team broadcasts: pure numpy, no I/O.

:func:`plan_polyline` samples a broadcast plan, :func:`shape_error_m` and
:func:`min_separation_m` are the team-wide figures, and :class:`EventTracker` turns the
stream of robots' states into the events an operator looks for (a trade, a failover, a
safety hold, a robot lost, a shape change starting).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

POLYLINE_POINTS = 11
"""Points of a plan's polyline: one every 0.1 s of a 1 s horizon."""

ROLE_NAMES = {0: "virtual-leader", 1: "leader", 2: "follower"}
"""Role codes of zform.team.broadcast (ROLE_VIRTUAL, ROLE_LEADER, ROLE_FOLLOWER)."""


class Level(IntEnum):
    """Severity of an event, as foxglove.Log numbers them."""

    INFO = 2
    WARNING = 3
    ERROR = 4


@dataclass(frozen=True)
class Event:
    """Something that happened at ``time_s`` (team clock, s)."""

    time_s: float
    level: Level
    kind: str  # "shape", "trade", "failover", "lost", "hold", "command"
    text: str
    robot_id: int | None = None


def plan_polyline(
    coefficients: FloatArray, horizon_s: float, points: int = POLYLINE_POINTS
) -> FloatArray:
    """Positions of a plan over its horizon: ``(points, 3)`` m.

    ``coefficients`` is the plan's ``(4, p+1)`` monomial matrix in local time, lowest power
    first (x, y, z, yaw); the polyline starts at the plan's own time origin t0.
    """
    return _polyline_powers(float(horizon_s), coefficients.shape[1], points) @ coefficients[:3].T


@functools.lru_cache(maxsize=16)
def _polyline_powers(horizon_s: float, columns: int, points: int) -> FloatArray:
    """``(points, columns)`` powers of the polyline's times: one per horizon and order, as a
    recorder meets the same few for every plan of a flight."""
    tau = np.linspace(0.0, horizon_s, points)
    powers = tau[:, None] ** np.arange(columns)[None, :]
    powers.setflags(write=False)
    return powers


def shape_error_m(actual: FloatArray, desired: FloatArray) -> float:
    """RMS over robots of the centroid-relative position error, m.

    ``actual`` and ``desired`` are ``(N, 3)``: the formation's shape is compared wherever
    the group is, as the simulator and the world measure it.
    """
    if len(actual) == 0:
        return 0.0
    e = (actual - actual.mean(axis=0)) - (desired - desired.mean(axis=0))
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def min_separation_m(positions: FloatArray) -> float:
    """Smallest distance between two of the ``(N, 3)`` positions, m (inf below two)."""
    n = len(positions)
    if n < 2:
        return float("inf")
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    return float(d[np.triu_indices(n, 1)].min())


@dataclass
class _Seen:
    slot: int
    role: int
    hold: int


@dataclass
class EventTracker:
    """Events from successive robot states and the shape schedule.

    ``transitions`` are the scenario's shape changes as ``(start_s, name)``; a change is
    reported once the team clock reaches its start. Feed :meth:`robot` every broadcast
    state and :meth:`lost` every robot whose agent went away; each returns the new events.
    """

    transitions: Sequence[tuple[float, str]] = ()
    _seen: dict[int, _Seen] = field(default_factory=dict)
    _next_transition: int = 0
    _leader: int | None = None
    _lost: set[int] = field(default_factory=set)

    def clock(self, t: float) -> list[Event]:
        """Shape changes whose start ``t`` has reached."""
        out = []
        while (
            self._next_transition < len(self.transitions)
            and self.transitions[self._next_transition][0] <= t
        ):
            start, name = self.transitions[self._next_transition]
            out.append(Event(start, Level.INFO, "shape", f"shape change to {name} starts"))
            self._next_transition += 1
        return out

    def robot(self, t: float, robot_id: int, slot: int, role: int, hold: int) -> list[Event]:
        """Events in robot ``robot_id``'s broadcast state at ``t``."""
        out = self.clock(t)
        prev = self._seen.get(robot_id)
        self._seen[robot_id] = _Seen(slot, role, hold)
        if role == 1 and self._leader != robot_id:
            if self._leader is not None:
                out.append(
                    Event(
                        t,
                        Level.WARNING,
                        "failover",
                        f"robot {robot_id} leads (was robot {self._leader})",
                        robot_id,
                    )
                )
            self._leader = robot_id
        if prev is None:
            return out
        if slot != prev.slot and slot >= 0 and prev.slot >= 0:
            out.append(
                Event(
                    t,
                    Level.INFO,
                    "trade",
                    f"robot {robot_id}: slot {prev.slot} -> {slot}",
                    robot_id,
                )
            )
        if hold != prev.hold:
            level = Level.WARNING if hold else Level.INFO
            text = (
                f"robot {robot_id}: safety hold level {hold}"
                if hold
                else (f"robot {robot_id}: safety hold released")
            )
            out.append(Event(t, level, "hold", text, robot_id))
        return out

    def lost(self, t: float, robot_ids: Iterable[int], why: str) -> list[Event]:
        """Robots whose agents went away (their presence ended, or the world lost them)."""
        out = []
        for rid in sorted(set(robot_ids) - self._lost):
            self._lost.add(rid)
            out.append(Event(t, Level.ERROR, "lost", f"robot {rid} lost: {why}", rid))
        return out
