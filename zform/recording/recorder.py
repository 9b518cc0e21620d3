"""The team recorder: what both adapters (simulator, recorder process) feed, in team time.

It keeps the latest pose and desired position of every robot, so that the team figures
(shape error, minimum separation) come from one instant's data at a fixed rate, derives the
events (:class:`~zform.recording.channels.EventTracker`) and hands everything to a sink
(:class:`~zform.recording.sink.FoxgloveSink`, or any object with the same methods).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.recording.channels import (
    ROLE_NAMES,
    Event,
    EventTracker,
    min_separation_m,
    plan_polyline,
    shape_error_m,
)

FloatArray = NDArray[np.float64]

TEAM_HZ = 50.0
"""Rate of /team/reference and /team/metrics, Hz."""
TF_HZ = 50.0
"""Rate of the robots' frames on /tf, Hz (the 3-D view; every pose is on /robot_<id>/pose)."""
PLAN_HZ = 20.0
"""Rate of each robot's plan polyline and desired position, Hz (every other plan at the
paper's 40 Hz)."""
STATE_PERIOD_S = 1.0
"""A robot's state is recorded on every change and at least this often, s."""
SAFETY_PERIOD_S = 1.0
"""Period of the d_r spheres (a late viewer gets them within this)."""


class Sink(Protocol):
    """What the recorder writes to (:class:`~zform.recording.sink.FoxgloveSink`)."""

    counts: Any

    def poses(
        self,
        t: float,
        robot_ids: Sequence[int],
        positions: FloatArray,
        attitudes_wxyz: FloatArray,
        *,
        transforms: bool = True,
    ) -> None: ...
    def desired(self, t: float, robot_id: int, position: ArrayLike, yaw: float) -> None: ...
    def plan(self, t: float, robot_id: int, polyline: FloatArray) -> None: ...
    def state(
        self, t: float, robot_id: int, *, slot: int, role: str, hold: int, trade_phase: int
    ) -> None: ...
    def neighbours(self, t: float, robot_id: int, heard: Sequence[int]) -> None: ...
    def team(
        self, t: float, reference: ArrayLike, shape_error_m: float, min_separation_m: float
    ) -> None: ...
    def safety_spheres(self, t: float) -> None: ...
    def event(self, e: Event) -> None: ...
    def close(self) -> None: ...


class TeamRecorder:
    """Feeds one team's flight to a sink.

    Parameters
    ----------
    sink : where the channels go
    robot_ids : the team
    horizon_s : the plans' horizon t_h, s (the length of each plan's polyline)
    transitions : the shape changes as ``(start_s, shape name)``, reported as events
    """

    def __init__(
        self,
        sink: Sink,
        robot_ids: Sequence[int],
        horizon_s: float,
        transitions: Sequence[tuple[float, str]] = (),
    ) -> None:
        self.sink = sink
        self.robot_ids = tuple(int(r) for r in robot_ids)
        self._index = {rid: i for i, rid in enumerate(self.robot_ids)}
        self.horizon_s = float(horizon_s)
        self.events = EventTracker(transitions=tuple(transitions))
        n = len(self.robot_ids)
        self._position = np.full((n, 3), np.nan)
        self._desired = np.full((n, 3), np.nan)
        self._reference: FloatArray | None = None
        self._next_team = 0.0
        self._next_tf = 0.0
        self._next_safety = 0.0
        self._next_plan = np.full(n, -np.inf)
        self._next_desired = np.full(n, -np.inf)
        self._next_state = np.full(n, -np.inf)
        self._state: dict[int, tuple[int, int, int, int]] = {}
        self.event_log: list[Event] = []

    # ------------------------------------------------------------------ feeds
    def poses(
        self, t: float, robot_ids: Sequence[int], positions: FloatArray, attitudes: FloatArray
    ) -> None:
        """Mocap poses at ``t`` (``(K, 3)`` m, ``(K, 4)`` [w, x, y, z])."""
        # Half a mocap period of slack: a frame is not skipped for rounding.
        frames = t >= self._next_tf - 1e-3
        if frames:
            self._next_tf = max(self._next_tf + 1.0 / TF_HZ, t)
        self.sink.poses(t, robot_ids, positions, attitudes, transforms=frames)
        if tuple(robot_ids) == self.robot_ids:  # a whole team's frame, in the team's order
            self._position[:] = positions
        else:
            self._position[[self._index[rid] for rid in robot_ids]] = positions
        self._emit(self.events.clock(t))
        if t >= self._next_safety:
            self._next_safety = t + SAFETY_PERIOD_S
            self.sink.safety_spheres(t)
        if t >= self._next_team and self._reference is not None:
            self._next_team = t + 1.0 / TEAM_HZ
            have = ~np.isnan(self._desired[:, 0]) & ~np.isnan(self._position[:, 0])
            self.sink.team(
                t,
                self._reference,
                shape_error_m(self._position[have], self._desired[have]),
                min_separation_m(self._position[~np.isnan(self._position[:, 0])]),
            )

    def reference(self, reference: ArrayLike) -> None:
        """The latest group reference g (x, y, z m, yaw rad)."""
        self._reference = np.asarray(reference, dtype=float)[:4].copy()

    def desired_due(self, t: float, robot_id: int) -> bool:
        """Whether :meth:`desired` at ``t`` would be recorded (an adapter that computes the
        desired position may skip it otherwise; the team figures use the latest)."""
        return bool(t >= self._next_desired[self._index[robot_id]] - 1e-3)

    def desired(self, t: float, robot_id: int, desired: ArrayLike) -> None:
        """Where robot ``robot_id``'s shape puts it at ``t``: g + q_i (x, y, z m, yaw rad)."""
        d = np.asarray(desired, dtype=float)
        i = self._index[robot_id]
        self._desired[i] = d[:3]  # the team figures use the latest
        if t >= self._next_desired[i] - 1e-3:
            self._next_desired[i] = max(self._next_desired[i] + 1.0 / PLAN_HZ, t)
            self.sink.desired(t, robot_id, d[:3], float(d[3]))

    def plan(
        self,
        t: float,
        robot_id: int,
        coefficients: FloatArray,
        *,
        slot: int,
        role: int,
        hold: int,
        trade_phase: int,
    ) -> None:
        """Robot ``robot_id``'s broadcast plan (stamped ``t``, its t0) and state.

        The polyline is kept at :data:`PLAN_HZ`; the state and its events at every plan."""
        i = self._index[robot_id]
        if t >= self._next_plan[i] - 1e-3:
            self._next_plan[i] = max(self._next_plan[i] + 1.0 / PLAN_HZ, t)
            self.sink.plan(t, robot_id, plan_polyline(coefficients, self.horizon_s))
        state = (slot, role, hold, trade_phase)
        if state != self._state.get(robot_id) or t >= self._next_state[i]:
            # On every change, and once a second for a plot or a viewer that joins late.
            self._state[robot_id] = state
            self._next_state[i] = t + STATE_PERIOD_S
            self.sink.state(
                t,
                robot_id,
                slot=slot,
                role=ROLE_NAMES.get(role, str(role)),
                hold=hold,
                trade_phase=trade_phase,
            )
        self._emit(self.events.robot(t, robot_id, slot, role, hold))

    def neighbours(self, t: float, robot_id: int, heard: Iterable[int]) -> None:
        """The senders robot ``robot_id`` reports having heard at ``t``."""
        self.sink.neighbours(t, robot_id, list(heard))

    def lost(self, t: float, robot_ids: Iterable[int], why: str) -> None:
        """Robots whose agents went away."""
        self._emit(self.events.lost(t, robot_ids, why))

    def event(self, e: Event) -> None:
        """An event the adapter observed itself (a failover of the reference host, ...)."""
        self._emit([e])

    def _emit(self, events: list[Event]) -> None:
        for e in events:
            self.event_log.append(e)
            self.sink.event(e)

    def close(self) -> None:
        self.sink.close()
