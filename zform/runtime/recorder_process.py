"""The recorder process (``zform record``): a team's flight, heard over Zenoh, to MCAP/live.

It joins the team as a monitor: it reads the world's team-wide mocap frames and status, every
plan (flat and neighbour-scoped keys), every agent's telemetry and the presence tokens, and
publishes nothing. Everything it records is what the team said: a robot's desired position
is the group reference its plan names (the virtual leader's plan, or the scenario's g(t) in
a robot-led team) plus the shape point it broadcast, and the neighbours it heard are the
ones its telemetry reports.

Messages wait in Zenoh's own rings and are read in batches at :data:`DRAIN_HZ`, so the
recorder costs the team no Python callback per message; it ends when the world reports the
run done (or on SIGTERM), finishing the file either way.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from zform.recording.channels import Event, Level
from zform.recording.recorder import TeamRecorder
from zform.runtime import keys
from zform.runtime.messages import (
    UNKNOWN_ROBOT,
    DropCounter,
    PlanMessage,
    decode_counted,
    decode_mocap_frame,
    decode_plan,
    decode_telemetry,
    decode_world_status,
)
from zform.runtime.report import CpuTime, RecordingHeard, RecordingReport
from zform.runtime.roundtrip import cpu_seconds
from zform.runtime.transport import Transport, TransportConfig
from zform.runtime.wire import ROLE_CODES
from zform.scenario import Scenario
from zform.team.schedule import ShapeSchedule, build_group_trajectory
from zform.trajectory import Trajectory

RECORDER_NICE = 10
"""Niceness the recorder adds to its own (the default scheduler's lowest share but one)."""
DRAIN_HZ = 50.0
"""How often the recorder reads its rings, Hz."""
RING_S = 1.0
"""Each ring holds this long of its topic's traffic (a slow drain loses none)."""
WORLD_GONE_S = 5.0
"""The recorder ends when the world's presence has been gone this long (a world killed
before it said done: nothing more will come)."""
LOSS_GRACE_S = 0.5
"""An agent's presence ending is reported this long after, unless the run ended meanwhile
(agents leave when the world says done, and the status may arrive after their tokens end)."""
PLAN_EVERY = 2
"""The recorder decodes every PLAN_EVERY-th plan of each robot."""
REFERENCE_FRESH_S = 0.5
"""The virtual leader's plan names the reference while it is younger than this, s."""


@dataclass
class _Counts:
    mocap: int = 0
    frames: int = 0
    plans: int = 0
    plans_skipped: int = 0
    telemetry: int = 0
    statuses: int = 0
    last_time_s: float = 0.0


class RecorderProcess:
    """Records one team's flight.

    Parameters
    ----------
    scenario : the team's scenario (its robots, d_r, horizon, shape schedule, g(t))
    cfg : the Zenoh session (the team's swarm; a monitor's credentials in the secure profile)
    recorder : where the channels go
    path, live_port : the recorder's file and live port, for the report
    """

    def __init__(
        self,
        scenario: Scenario,
        cfg: TransportConfig,
        recorder: TeamRecorder,
        *,
        path: Path | None = None,
        live_port: int | None = None,
    ) -> None:
        self.scenario = scenario
        self.path = path
        self.live_port = live_port
        self.recorder = recorder
        self.swarm = cfg.swarm
        self.drops = DropCounter()
        self.transport = Transport(cfg)
        self.transport.drops = self.drops
        self.stats = _Counts()
        self._cpu_at_start = cpu_seconds()
        self.n = scenario.robots
        self.trajectory: Trajectory = build_group_trajectory(scenario)
        self.schedule = ShapeSchedule.from_scenario(scenario)
        self._vl: PlanMessage | None = None
        self._lock = threading.Lock()
        self._presence: list[tuple[str, int, bool]] = []
        self._host: int | None = None
        self._time = 0.0
        self._done = threading.Event()
        self._inboxes: dict[str, Any] = {}
        self._world_gone_at: float | None = None
        self._pending_loss: list[tuple[float, float, int]] = []  # (wall due, team time, id)
        self._flown: set[int] = set()  # robots whose plans were heard
        self._plan_count: defaultdict[int, int] = defaultdict(int)

    def __enter__(self) -> RecorderProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        # A monitor yields the CPU to the flight: on a saturated machine the agents' control
        # deadlines come first, and the recorder's rings hold a second of traffic meanwhile.
        with contextlib.suppress(OSError):
            os.nice(RECORDER_NICE)
        t = self.transport
        t.start()
        rate = self.scenario.rates
        n = self.n
        mocap_ring = max(64, int(2 * rate.mocap_hz * RING_S))
        plan_ring = max(64, int(2 * (n + 1) * rate.plan_hz * RING_S))
        self._inboxes = {
            # One message per frame with every pose (the world sends it while a monitor
            # listens): an eighth of the messages of the per-robot poses at N = 8.
            "mocap": t.subscribe_pull(keys.mocap_frame(self.swarm), mocap_ring),
            "plan": t.subscribe_pull(keys.plans_all(self.swarm), plan_ring),
            "zone": t.subscribe_pull(keys.zone_plans_all(self.swarm), plan_ring),
            "telemetry": t.subscribe_pull(keys.telemetry_all(self.swarm), max(64, 4 * n * 10)),
        }
        t.subscribe(keys.world_status(self.swarm), self._on_status)
        t.watch_presence(keys.presence_all(self.swarm), self._on_presence)

    def close(self) -> None:
        self.recorder.close()
        self.transport.close()

    # ------------------------------------------------------------------ zenoh threads
    def _on_status(self, key: str, payload: bytes) -> None:
        st = decode_counted(decode_world_status, payload, None, self.drops)
        if st is None:
            return
        with self._lock:
            self.stats.statuses += 1
            self._time = max(self._time, st.time)
            self._presence.extend(("unpiloted", rid, True) for rid in st.unpiloted)
        if st.done:
            self._done.set()

    def _on_presence(self, key: str, present: bool) -> None:
        try:
            role, rid = keys.parse_presence(key)
        except Exception:
            self.drops.count("bad_key")
            return
        with self._lock:
            self._presence.append((role, rid, present))
            if role == "world":
                self._world_gone_at = None if present else time.monotonic()

    # ------------------------------------------------------------------ main loop
    def run(self, *, max_wall_s: float | None = None) -> RecordingReport:
        """Record until the world says the run is done, its presence has been gone for
        :data:`WORLD_GONE_S`, or ``max_wall_s`` passes."""
        start = time.monotonic()
        period = 1.0 / DRAIN_HZ
        while not self._done.is_set():
            if max_wall_s is not None and time.monotonic() - start > max_wall_s:
                break
            with self._lock:
                gone = self._world_gone_at
            if gone is not None and time.monotonic() - gone > WORLD_GONE_S:
                break
            began = time.monotonic()
            self.drain()
            time.sleep(max(0.0, period - (time.monotonic() - began)))
        self.drain()
        return self.report()

    def drain(self) -> None:
        """Read every ring once and record what it held."""
        self._mocap(self._inboxes["mocap"].drain())
        self._plans(self._inboxes["plan"].drain() + self._inboxes["zone"].drain())
        self._telemetry(self._inboxes["telemetry"].drain())
        with self._lock:
            presence, self._presence = self._presence, []
            now = self._time
        self._presence_events(now, presence)

    def _mocap(self, batch: list[tuple[str, bytes]]) -> None:
        frames = []
        for _, payload in batch:
            m = decode_counted(decode_mocap_frame, payload, None, self.drops)
            if m is None:
                continue
            if m.robot_ids and not 1 <= m.robot_ids[-1] <= self.n:  # ids ascend from 1
                self.drops.count(UNKNOWN_ROBOT)
                continue
            frames.append(m)
        frames.sort(key=lambda m: m.frame)
        for m in frames:
            self.recorder.poses(m.time, m.robot_ids, m.positions, m.attitudes)
            self.stats.mocap += len(m.robot_ids)
            self.stats.frames += 1
            self.stats.last_time_s = max(self.stats.last_time_s, m.time)
        if frames:
            with self._lock:
                self._time = max(self._time, frames[-1].time)

    def _plans(self, batch: list[tuple[str, bytes]]) -> None:
        decoded = []
        newest_vl: bytes | None = None
        for key, payload in batch:
            rid = _robot_id(key)
            if rid is None or not 0 <= rid <= self.n:
                self.drops.count("bad_key")
                continue
            if rid == 0:
                newest_vl = payload  # the reference: only the newest one counts
                continue
            # Every PLAN_EVERY-th plan of each robot (20 Hz at the paper's 40 Hz): the rate its
            # channels are recorded at. Slots, roles and holds last many plans, so their
            # changes (the events) are seen all the same, at most one plan period later.
            self._plan_count[rid] += 1
            if self._plan_count[rid] % PLAN_EVERY:
                self.stats.plans_skipped += 1
                continue
            m = decode_counted(decode_plan, payload, rid, self.drops)
            if m is not None:
                decoded.append(m)
        if newest_vl is not None:
            m = decode_counted(decode_plan, newest_vl, 0, self.drops)
            if m is not None:
                decoded.append(m)
        decoded.sort(key=lambda m: m.t0)
        for m in decoded:
            self.stats.plans += 1
            if m.robot_id == 0:
                if self._vl is None or m.t0 >= self._vl.t0:
                    self._vl = m
                continue
            self._flown.add(m.robot_id)
            if self.recorder.desired_due(m.t0, m.robot_id):
                g = self._reference(m.t0)
                self.recorder.reference(g)
                # A shape point is in the formation's frame (docs/model.md §13).
                offset = self.schedule.to_world(np.asarray(m.shape_point), m.t0)
                self.recorder.desired(m.t0, m.robot_id, g + offset)
            self.recorder.plan(
                m.t0,
                m.robot_id,
                m.coefficients,
                slot=m.slot,
                role=ROLE_CODES[m.role],
                hold=m.hold,
                trade_phase=m.trade_phase,
            )

    def _reference(self, t: float) -> np.ndarray:
        """g(t): the virtual leader's broadcast plan while fresh, else the scenario's g(t)."""
        vl = self._vl
        if vl is not None and -1e-9 <= t - vl.t0 <= REFERENCE_FRESH_S:
            tau = t - vl.t0
            powers = tau ** np.arange(vl.coefficients.shape[1])
            return np.asarray(vl.coefficients @ powers, dtype=float)
        return np.asarray(self.trajectory.evaluate(t), dtype=float)

    def _telemetry(self, batch: list[tuple[str, bytes]]) -> None:
        for key, payload in batch:
            rid = _robot_id(key)
            if rid is None or not 1 <= rid <= self.n:
                self.drops.count("bad_key")
                continue
            m = decode_counted(decode_telemetry, payload, rid, self.drops)
            if m is not None:
                self.stats.telemetry += 1
                self.recorder.neighbours(m.time, m.robot_id, m.heard)

    def _presence_events(self, now: float, presence: list[tuple[str, int, bool]]) -> None:
        for role, rid, present in presence:
            if role == "agent" and not present:
                self._pending_loss.append((time.monotonic() + LOSS_GRACE_S, now, rid))
            elif role == "unpiloted" and rid in self._flown:
                # Before its agent's first plan a vehicle waits unpiloted on the ground.
                self.recorder.lost(now, [rid], "the world reports its vehicle unpiloted")
            elif role == "leader-host" and present and rid != self._host:
                if self._host is not None:
                    self.recorder.event(
                        Event(
                            now,
                            Level.WARNING,
                            "failover",
                            f"robot {rid} hosts the group reference (was robot {self._host})",
                            rid,
                        )
                    )
                self._host = rid
        due = [p for p in self._pending_loss if p[0] <= time.monotonic()]
        self._pending_loss = [p for p in self._pending_loss if p not in due]
        if not self._done.is_set():
            for _, at, rid in due:
                self.recorder.lost(at, [rid], "its agent's presence ended")

    def report(self) -> RecordingReport:
        """What was heard and written so far."""
        events: dict[str, int] = {}
        for e in self.recorder.event_log:
            events[e.kind] = events.get(e.kind, 0) + 1
        c = self.stats
        return RecordingReport(
            path=None if self.path is None else str(self.path),
            live_port=self.live_port,
            heard=RecordingHeard(
                mocap=c.mocap,
                mocap_frames=c.frames,
                plans=c.plans,
                plans_skipped=c.plans_skipped,
                telemetry=c.telemetry,
                statuses=c.statuses,
            ),
            written=dict(self.recorder.sink.counts),
            events=events,
            drops={k: v for k, v in self.drops.snapshot().items() if v},
            last_time_s=c.last_time_s,
            complete=self._done.is_set(),
            cpu_s=CpuTime.between(self._cpu_at_start, cpu_seconds()),
        )


def _robot_id(key: str) -> int | None:
    try:
        return keys.parse_robot_id(key)
    except Exception:
        return None
