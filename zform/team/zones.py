"""Neighbour-scoped traffic: which part of space a robot publishes to and listens to.

A robot only uses plans from neighbours within the range h (Sect. II-C), yet a flat plan topic
makes every agent receive, decode and discard the plans of all N robots: its cost grows with N.
Here the horizontal plane is cut into square columns ("zones") of side ``size``; a robot
publishes its plan under the zone it is in, and listens to every zone that meets the square of
half-side ``h + margin`` around itself. A neighbour within h is always in a listened zone
(distance <= h implies |dx|, |dy| <= h), so nothing the planner needs is lost; the margin
covers the time a new subscription takes to reach the publishers and the neighbours' motion
between broadcasts. Zones are columns (z is ignored): formations are flat, and a column
still holds every neighbour of a 3-D shape.

Hysteresis keeps a zone subscribed until the robot is ``hysteresis`` beyond the listening
square, so a robot flying along a zone boundary does not subscribe and undeclare at 40 Hz.

Pure: no Zenoh, no clock; :mod:`zform.runtime.agent_process` turns the zone sets into
subscriptions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from zform.errors import InvalidParameter

Zone = tuple[int, int]
"""Integer column index (ix, iy): the points with ix * size <= x < (ix + 1) * size, same in y."""


@dataclass(frozen=True)
class ZoneGrid:
    """How space is cut into zones and how far a robot listens.

    Attributes
    ----------
    size_m : side of a zone, m (default: the range h)
    range_m : communication range h, m
    margin_m : listening beyond h, m (subscription propagation and motion between plans)
    hysteresis_m : how far past the listening square a zone stays subscribed, m
    """

    size_m: float
    range_m: float
    margin_m: float = 0.25
    hysteresis_m: float = 0.25

    def __post_init__(self) -> None:
        for name in ("size_m", "range_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidParameter(f"ZoneGrid.{name} must be finite and > 0, got {v!r}")
        for name in ("margin_m", "hysteresis_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise InvalidParameter(f"ZoneGrid.{name} must be finite and >= 0, got {v!r}")

    def zone_of(self, x: float, y: float) -> Zone:
        """The zone holding the point (x, y)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InvalidParameter(f"zone of a non-finite position ({x}, {y})")
        return (math.floor(x / self.size_m), math.floor(y / self.size_m))

    def zones_within(self, x: float, y: float, half_side_m: float) -> set[Zone]:
        """Every zone meeting the square of half-side ``half_side_m`` centred on (x, y)."""
        lo = self.zone_of(x - half_side_m, y - half_side_m)
        hi = self.zone_of(x + half_side_m, y + half_side_m)
        return {(i, j) for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1)}

    def listen(self, x: float, y: float) -> set[Zone]:
        """Zones a robot at (x, y) must listen to: every neighbour within h is in one."""
        return self.zones_within(x, y, self.range_m + self.margin_m)

    def keep(self, x: float, y: float) -> set[Zone]:
        """Zones a robot at (x, y) may stay subscribed to (the listening set plus hysteresis)."""
        return self.zones_within(x, y, self.range_m + self.margin_m + self.hysteresis_m)


@dataclass(frozen=True)
class ZoneChange:
    """Subscriptions to declare and to undeclare after a move."""

    add: frozenset[Zone]
    remove: frozenset[Zone]


def update_zones(grid: ZoneGrid, current: set[Zone], x: float, y: float) -> ZoneChange:
    """What to subscribe and unsubscribe for a robot now at (x, y) listening to ``current``.

    Every zone of :meth:`ZoneGrid.listen` is added; a zone is removed only once it is outside
    :meth:`ZoneGrid.keep` (hysteresis).
    """
    need = grid.listen(x, y)
    keep = grid.keep(x, y)
    return ZoneChange(add=frozenset(need - current), remove=frozenset(current - keep))
