"""The world as an OS process: physics for the whole team, mocap at 150 Hz, safety, the report.

Clocks
------
``realtime``: simulated time follows the wall clock (the paper's synchronised clocks, A2);
a frame that cannot be computed in time is a counted deadline miss and the world catches up.
``lockstep``: simulated time advances one mocap frame when every live agent has answered the
current frame, or after ``lockstep_timeout_s`` (a dead or stopped agent cannot stall the world
for longer than that, and only until its presence lapses).

The world starts the clock when all N agents are present and each has seen all the others
(their ``ready`` tokens; or after ``startup_timeout_s``)
and writes its report atomically: a partial report every second while running (marked
``"partial": true``) and the final one at the end, so a run cut short still leaves a
readable report.
"""

from __future__ import annotations

import gc
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zform.assignment import COMMITTED
from zform.records import provenance
from zform.runtime import keys
from zform.runtime.health import Heartbeat
from zform.runtime.messages import (
    CommandMessage,
    PlanMessage,
    SequenceFilter,
    WorldStatus,
    decode_ack,
    decode_command,
    decode_counted,
    decode_plan,
    encode,
    encode_mocap,
    encode_mocap_frame,
)
from zform.runtime.mission_link import MissionLink
from zform.runtime.realtime import (
    GIL_SWITCH_INTERVAL_S,
    Scheduling,
    apply_realtime_priority,
    check_priority,
)
from zform.runtime.report import (
    CpuTime,
    FailoverEvent,
    FailsafeEvent,
    Recovery,
    WorldMissed,
    WorldReceived,
    WorldReplayed,
    WorldReport,
    WorldRuntime,
    WorldSent,
    WorldStart,
)
from zform.runtime.roundtrip import (
    RoundTripMeter,
    StallLog,
    cpu_seconds,
    peak_memory_mb,
)
from zform.runtime.settings import DEFAULT_WORLD_SETTINGS, Physics, WorldSettings
from zform.runtime.transport import Transport, TransportConfig
from zform.scenario import Scenario
from zform.team.agent_core import MAX_HOLD_HOPS
from zform.team.mission import MissionState, limits_of, rescheduled
from zform.team.outcome import RunSummary, TrialResult
from zform.team.progress import ShapeProgress
from zform.team.schedule import ShapeSchedule, build_group_trajectory
from zform.team.setup import initial_slots
from zform.team.world_core import FAILSAFE_STATES, FailsafeConfig, WorldBatch
from zform.vehicle.params_file import load_vehicle
from zform.vehicle.quadrotor import AttitudeCommand
from zform.vehicle.safety import SafetyMonitor

STATUS_HZ = 10.0
METRICS_HZ = 40.0
RECORD_HZ = 20.0
PLAN_RING_PER_ROBOT = 16  # plans held per sender between two frames (one expected)
WRITER_JOIN_S = 10.0  # longest wait for a partial report being written before the final one
RECOVERED_M = 0.1  # shape error under which the team counts as back in formation


@dataclass
class FailoverWatch:
    """A robot (or leader host) that disappeared, filled in as the world hears who took the
    lead after it (wall times); reported as a :class:`~zform.runtime.report.FailoverEvent`."""

    dead_id: int
    last_heard_wall: float
    detected_wall: float
    was_leader: bool
    new_leader_id: int | None = None
    new_plan_wall: float | None = None

    def report(self) -> FailoverEvent:
        return FailoverEvent(**vars(self))


@dataclass
class WorldStats:
    frames: int = 0
    deadline_misses: int = 0
    lockstep_timeouts: int = 0
    commands_received: int = 0
    plans_received: int = 0
    plans_missed: int = 0  # gaps in the robots' plan sequences: sent, never reached us
    mocap_sent: int = 0
    mocap_frames_sent: int = 0
    slot_conflicts: int = 0
    partial_reports_skipped: int = 0  # a partial report still being written a second later
    failovers: list[FailoverWatch] = field(default_factory=list)
    failsafes: list[FailsafeEvent] = field(default_factory=list)
    start: WorldStart | None = None  # how the clock started (wait_for_agents)


class WorldProcess:
    """The world of one team (see module docstring). Use as a context manager."""

    def __init__(
        self,
        scenario: Scenario,
        transport: TransportConfig,
        *,
        clock: str = "realtime",
        seed: int = 0,
        report_path: Path | None = None,
        startup_timeout_s: float = 30.0,
        await_recorder: bool = False,
        lockstep_timeout_s: float = 0.25,
        rt_priority: int = 0,
        settings: WorldSettings = DEFAULT_WORLD_SETTINGS,
    ) -> None:
        self.scenario = scenario
        self.settings = settings
        # What produced this run's report and recording (zform.records.Provenance).
        self._origin = provenance(scenario, [seed])
        self.rt_priority = check_priority(rt_priority)
        self.scheduling = Scheduling(0, "other", 0)
        self.swarm = transport.swarm
        self.transport = Transport(transport)
        self.drops = self.transport.drops
        self.clock = clock
        self.seed = seed
        self.report_path = report_path
        self.startup_timeout_s = startup_timeout_s
        self.await_recorder = await_recorder
        self.lockstep_timeout_s = lockstep_timeout_s
        self.n = scenario.robots
        self.vehicle = load_vehicle(scenario.vehicle_file)
        self.schedule = ShapeSchedule.from_scenario(scenario)
        self.trajectory = build_group_trajectory(scenario)
        slots = initial_slots(scenario, seed)
        g0 = self.trajectory.evaluate(0.0)
        positions = g0[None, :3] + self.schedule.to_world(self.schedule.offsets[0, slots, :3], 0.0)
        self.world = WorldBatch(
            self.vehicle,
            positions,
            np.full(self.n, g0[3]),
            dt=1.0 / scenario.rates.physics_hz,
            failsafe=FailsafeConfig(command_timeout_s=scenario.control.command_timeout_s),
            use_compiled=settings.physics is Physics.compiled,
        )
        self.safety = SafetyMonitor(
            1,
            self.n,
            physical_diameter_m=self.vehicle.physical_diameter_m,
            effective_diameter_m=scenario.formation.effective_diameter_m,
            downwash_radius_m=self.vehicle.downwash_radius_m,
            downwash_half_height_m=self.vehicle.downwash_half_height_m,
        )
        self.stats = WorldStats()
        self._failsafe_seen = self.world.failsafe.copy()
        self._lock = threading.Lock()
        # Signalled (under _lock) when an ack arrives or an agent leaves: what a lockstep
        # frame waits for (_wait_acks), without polling.
        self._acks_changed = threading.Condition(self._lock)
        self._commands: dict[int, CommandMessage] = {}
        self._applied_seq: dict[int, int] = {}
        self._plans: dict[int, PlanMessage] = {}
        self._plan_wall: dict[int, float] = {}
        self._acks: dict[int, int] = {}
        self._alive: set[int] = set()
        self._ready: set[int] = set()  # agents that have seen the whole team present
        self._heartbeat = Heartbeat(settings.health_file)
        self._ever_alive: set[int] = set()
        self._hosts: set[int] = set()
        self._swaps = 0
        # Each robot's shape point as the schedule would have it, and when: a holding robot
        # broadcasts a frozen point (agent_core), and the shape error must not follow it.
        self._unheld: dict[int, tuple[np.ndarray, float]] = {}
        self._cmd_filter = SequenceFilter(self.drops)
        self._plan_filter = SequenceFilter(self.drops)
        self._ack_filter = SequenceFilter(self.drops)  # a replayed or old ack is counted
        self._sq_err = np.zeros(3)
        self._err_samples = 0
        self.progress = ShapeProgress(self.schedule, self.trajectory, scenario.duration_s, 1)
        self._err_series: list[tuple[float, float, float]] = []  # (sim t, wall, max error m)
        self._rec_t: list[float] = []
        self._rec_pos: list[np.ndarray] = []
        self._rec_des: list[np.ndarray] = []
        self._rec_ref: list[np.ndarray] = []
        self._frame_seq = 0
        self._frame_key = keys.mocap_frame(self.swarm)
        self._robot_ids = list(range(1, self.n + 1))
        # The whole pose-to-command loop on the world's clock (zform.runtime.roundtrip).
        self.round_trips = RoundTripMeter(self.n, 1.0 / scenario.rates.mocap_hz)
        self._stalls = StallLog()  # started again with the flight (run)
        self._cpu_at_run = cpu_seconds()
        # Operator commands (docs/runtime.md §10): the world follows the changed mission, so
        # that its desired positions, shape errors and convergence are the flown mission's.
        self.mission = MissionState(self.schedule, self.trajectory)
        self._mission_link: MissionLink | None = None
        self._writer: threading.Thread | None = None
        self.started_wall: float | None = None

    # ------------------------------------------------------------------ lifetime
    def __enter__(self) -> WorldProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)  # as the agents (agent_process)
        # Before the session: Zenoh's threads inherit the policy (zform.runtime.realtime).
        self.scheduling = apply_realtime_priority(self.rt_priority)
        t = self.transport.start()
        s = self.swarm
        # Commands queue as raw bytes, decoded by the physics loop before each frame.
        n1 = self.n + 1  # robots and the virtual leader
        self._command_inbox = t.subscribe_ring(keys.commands_all(s), capacity=8 * self.n)
        # Plans wait raw in Zenoh's own rings (no Python callback per plan: PullInbox); the
        # frame loop decodes them. On Zenoh's callback threads, every plan would hand the
        # interpreter back and forth with the frame loop (BENCHMARKS.md, "Notes on the
        # runtime measurements"). Plans the rings push out show as gaps in their senders'
        # sequences (plans_missed).
        capacity = PLAN_RING_PER_ROBOT * n1
        self._plan_inboxes = (
            t.subscribe_pull(keys.plans_all(s), capacity),
            t.subscribe_pull(keys.zone_plans_all(s), capacity),  # neighbour-scoped agents
        )
        t.subscribe(keys.acks_all(s), self._on_ack)
        t.watch_presence(keys.presence_all(s), self._on_presence)
        t.declare_presence(keys.presence(s, "world", 0))
        self._mission_link = MissionLink(
            t, s, 0, self.mission, limits_of(self.scenario), self.n, self.drops
        )
        self._mission_link.start()

    def close(self) -> None:
        self._heartbeat.clear()
        if self._mission_link is not None:
            self._mission_link.close()
        self.transport.close()

    def _step_mission(self, t: float) -> None:
        """Take the mission changes received; those due at ``t`` replace the schedule and g."""
        link = self._mission_link
        if link is None:
            return
        with self._lock:
            peers = max((m.mission for m in self._plans.values()), default=0)
        if link.step(t, hosting=False, peers_version=peers):
            schedule, trajectory = self.mission.flying
            self.progress = rescheduled(self.progress, schedule, trajectory)
            self.schedule, self.trajectory = schedule, trajectory

    # ------------------------------------------------------------------ callbacks
    def _key_id(self, key: str) -> int | None:
        try:
            return keys.parse_robot_id(key)
        except Exception:
            self.drops.count("bad_key")
            return None

    def _on_command(self, key: str, payload: bytes, arrived: float) -> None:
        """One command, which reached this process at ``arrived`` (``time.perf_counter()``)."""
        rid = self._key_id(key)
        if rid is None:
            return
        if not 1 <= rid <= self.n:
            self.drops.count("unknown_robot")
            return
        msg = decode_counted(decode_command, payload, rid, self.drops)
        if msg is None or not self._cmd_filter.accept(rid, msg.seq):
            return
        self.round_trips.answered(rid, msg.frame, arrived)
        with self._lock:
            self._commands[rid] = msg
            self.stats.commands_received += 1

    def _drain_plans(self) -> None:
        """Decode the plans received since the last frame. Each is timed when taken, within
        a frame (1/150 s) of its arrival: the failover times are upper bounds by that much."""
        wall = time.time()
        for inbox in self._plan_inboxes:
            for key, payload in inbox.drain():
                self._on_plan(key, payload, wall)

    def _on_plan(self, key: str, payload: bytes, now: float) -> None:
        """One plan, received at wall time ``now``."""
        rid = self._key_id(key)
        if rid is None:
            return
        msg = decode_counted(decode_plan, payload, rid, self.drops, known=range(0, self.n + 1))
        if msg is None:
            return
        skipped = self._plan_filter.accept_counting_gap(rid, msg.seq, payload)
        if skipped is None:
            return
        with self._lock:
            if rid != 0:  # robots number plans one by one; the virtual leader in sim. ms
                self.stats.plans_missed += skipped
            prev = self._plans.get(rid)
            if prev is not None and msg.trade_phase == COMMITTED and prev.trade_phase != COMMITTED:
                self._swaps += 1  # a proposer's commit (zform.assignment): one per trade
            self._plans[rid] = msg
            self._plan_wall[rid] = now
            self.stats.plans_received += 1
            for ev in self.stats.failovers:
                if (
                    ev.new_plan_wall is None
                    and ev.was_leader
                    and self._is_new_leader_plan(rid, msg, ev)
                ):
                    ev.new_leader_id = rid if rid != 0 else self._new_host(ev)
                    ev.new_plan_wall = now

    def _is_new_leader_plan(self, rid: int, msg: PlanMessage, ev: FailoverWatch) -> bool:
        if self.scenario.leader == "robot":
            return msg.role == "leader" and rid != ev.dead_id
        # Virtual leader: the first group-reference plan after the dead host's presence went.
        # The dead process cannot speak after its link closed and the new host's presence
        # token may arrive after its first plan (separate Zenoh declarations), so the plan
        # counts on its own; the new host's id is filled in when its token arrives.
        return rid == 0 and ev.dead_id not in self._hosts

    def _new_host(self, ev: FailoverWatch) -> int | None:
        hosts = [h for h in self._hosts if h != ev.dead_id]
        return min(hosts) if hosts else None

    def _on_ack(self, key: str, payload: bytes) -> None:
        rid = self._key_id(key)
        if rid is None:
            return
        msg = decode_counted(decode_ack, payload, rid, self.drops, known=range(1, self.n + 1))
        if msg is not None and self._ack_filter.accept(rid, msg.frame):
            with self._lock:
                self._acks[rid] = max(self._acks.get(rid, -1), msg.frame)
                self._acks_changed.notify_all()

    def _on_presence(self, key: str, present: bool) -> None:
        try:
            role, rid = keys.parse_presence(key)
        except Exception:
            self.drops.count("bad_key")
            return
        now = time.time()
        with self._lock:
            if role == "leader-host":
                if present:
                    self._hosts.add(rid)
                    for ev in self.stats.failovers:
                        if ev.new_plan_wall is not None and ev.new_leader_id is None:
                            ev.new_leader_id = self._new_host(ev)
                else:
                    self._hosts.discard(rid)
                return
            if role == "ready":
                if 1 <= rid <= self.n:
                    (self._ready.add if present else self._ready.discard)(rid)
                return
            if role != "agent":
                return
            if present:
                self._alive.add(rid)
                self._ever_alive.add(rid)
                self._cmd_filter.reset(rid)
                self._plan_filter.reset(rid)
                self._ack_filter.reset(rid)
                return
            # Who led is decided among the live robots, the dying one included.
            was_leader = self._leader_id() == rid or (
                self.scenario.leader == "virtual" and rid in self._hosts_before()
            )
            self._alive.discard(rid)
            self._acks_changed.notify_all()  # a frame no longer waits for it
            self.stats.failovers.append(
                FailoverWatch(
                    dead_id=rid,
                    last_heard_wall=self._plan_wall.get(rid, now),
                    detected_wall=now,
                    was_leader=was_leader,
                )
            )

    def _hosts_before(self) -> set[int]:
        return set(self._hosts) | {min(self._ever_alive, default=-1)}

    def _leader_id(self) -> int | None:
        leaders = [r for r, m in self._plans.items() if m.role == "leader" and r in self._alive]
        return min(leaders) if leaders else None

    # ------------------------------------------------------------------ main loop
    def wait_for_agents(self) -> None:
        began = time.monotonic()
        deadline = began + self.startup_timeout_s
        while time.monotonic() < deadline:
            self._heartbeat.beat()
            self._drain_plans()
            with self._lock:
                # Every agent must have seen every other one, not only the world them all:
                # an agent that had not yet heard robot 1 at t = 0 would host the virtual
                # leader alongside it (two group references with the same sequence numbers).
                team_ready = len(self._ready & self._alive) >= self.n
            # A recorder of this run hears the first frame too: its subscription has reached
            # us (the frame is sent only while one matches).
            if team_ready and (not self.await_recorder or self._recorder_listens()):
                with self._lock:
                    self._record_start(began, timed_out=False)
                return
            self._publish_status(0.0, done=False)
            time.sleep(0.05)
        with self._lock:
            absent = sorted(set(range(1, self.n + 1)) - self._alive)
            unready = sorted(self._alive - self._ready)
            self._record_start(began, timed_out=True)
        recorder = self.await_recorder and not self._recorder_listens()
        print(
            f"world: starting after {self.startup_timeout_s:g} s without all agents"
            f"{' and the recorder' if recorder else ''} (absent: {absent or 'none'}; not yet "
            f"seeing the whole team: {unready or 'none'}"
            f"{'; the recorder has not subscribed' if recorder else ''})",
            file=sys.stderr,
            flush=True,
        )

    def _recorder_listens(self) -> bool:
        return self.transport.matched(self._frame_key)

    def _record_start(self, began: float, *, timed_out: bool) -> None:
        """How the clock started, for the report (call with the lock held)."""
        self.stats.start = WorldStart(
            waited_s=time.monotonic() - began, timed_out=timed_out, ready=tuple(sorted(self._ready))
        )

    def run(self) -> dict[str, Any]:
        """Fly the scenario; returns the final report document."""
        self.wait_for_agents()
        gc.freeze()  # as in the agents: long-lived objects out of the collector's full passes
        sc = self.scenario
        rates = sc.rates
        dt = 1.0 / rates.physics_hz
        frame_dt = 1.0 / rates.mocap_hz
        duration = sc.duration_s
        self.started_wall = time.time()
        self._cpu_at_run = cpu_seconds()
        self._stalls = StallLog()
        start = time.monotonic()
        step = 0
        frame = 0
        next_status = next_metrics = next_record = next_partial = 0.0
        while True:
            t_frame = frame * frame_dt
            if t_frame > duration + 1e-9:
                break
            target_step = round(t_frame / dt)
            self._drain_plans()
            self._step_mission(t_frame)
            self._apply_commands()
            if step < target_step:
                # A vehicle stays in collision checks until it has landed. Every physics step
                # is checked; the frame's steps in one call (SafetyMonitor.update_many).
                positions, flying = self.world.advance(target_step - step)
                step = target_step
                self.safety.update_many(positions[:, None], flying[:, None])
            t = step * dt
            if not np.array_equal(self.world.failsafe, self._failsafe_seen):
                self._note_failsafes(t)
            self._publish_mocap(t, frame)
            self._heartbeat.beat()
            if t >= next_metrics:
                self._metrics(t)
                next_metrics += 1.0 / METRICS_HZ
            if t >= next_record:
                self._record(t)
                next_record += 1.0 / RECORD_HZ
            if t >= next_status:
                self._publish_status(t, done=False)
                next_status += 1.0 / STATUS_HZ
            report_due = t >= next_partial
            if report_due:
                next_partial += 1.0
            self.stats.frames += 1
            if self.clock == "realtime":
                next_frame = start + (frame + 1) * frame_dt
                if report_due:
                    # The partial report (1-2 ms of this loop) waits for the middle of the
                    # frame: built right after the poses, it would keep a core from the
                    # agents answering them (BENCHMARKS.md, "Notes on the runtime
                    # measurements").
                    time.sleep(max(0.0, next_frame - frame_dt / 2 - time.monotonic()))
                    self._write_report(t, partial=True, background=True)
                wait = next_frame - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                if wait < -frame_dt:
                    self.stats.deadline_misses += 1
                    self._stalls.late(t, -wait)
                else:
                    self._stalls.on_time()
            else:
                if report_due:
                    self._write_report(t, partial=True, background=True)
                self._wait_acks(frame)
            frame += 1
        t = step * dt
        self._drain_plans()  # plans of the last frame count in the report
        doc = self._write_report(t, partial=False)
        for _ in range(5):  # tell agents a few times: status is best-effort (DROP)
            self._publish_status(t, done=True)
            time.sleep(0.02)
        return doc

    def _note_failsafes(self, t: float) -> None:
        """Log and keep each vehicle's failsafe change: on a healthy team it never happens, so
        the log says which robot stopped being piloted, when, and after how long without a
        command."""
        now = self.world.failsafe
        for i in np.nonzero(now != self._failsafe_seen)[0]:
            event = FailsafeEvent(
                robot_id=int(i) + 1,
                t=round(t, 6),
                state=FAILSAFE_STATES[int(now[i])],
                since_command_s=round(t - float(self.world.last_command_time[i]), 6),
            )
            self.stats.failsafes.append(event)
            print(
                f"world: robot {event.robot_id} failsafe {event.state} at t={t:.3f} s "
                f"({event.since_command_s * 1000:.0f} ms since its last command)",
                file=sys.stderr,
                flush=True,
            )
        self._failsafe_seen = now.copy()

    def _wait_acks(self, frame: int) -> None:
        """Until every live agent has answered ``frame``, or the lockstep timeout."""
        deadline = time.monotonic() + self.lockstep_timeout_s
        with self._acks_changed:
            while not all(self._acks.get(r, -1) >= frame for r in self._alive):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self.stats.lockstep_timeouts += 1
                    return
                self._acks_changed.wait(remaining)

    def _apply_commands(self) -> None:
        for key, payload, arrived in self._command_inbox.drain_stamped():
            self._on_command(key, payload, arrived)
        with self._lock:
            cmds = {r: c for r, c in self._commands.items() if self._applied_seq.get(r) != c.seq}
        if not cmds:
            return
        n = self.n
        mask = np.zeros(n, dtype=bool)
        thrust = np.zeros(n)
        att = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
        rate = np.zeros((n, 3))
        for r, c in cmds.items():
            i = r - 1
            mask[i] = True
            thrust[i] = c.thrust_n
            att[i] = c.attitude
            rate[i] = c.angular_velocity
            self._applied_seq[r] = c.seq
        self.world.apply(
            AttitudeCommand(thrust_n=thrust, attitude=att, angular_velocity=rate), mask
        )

    def _publish_mocap(self, t: float, frame: int) -> None:
        st = self.world.state
        self._frame_seq += 1
        positions, attitudes = st.position.tolist(), st.attitude.tolist()
        for i in range(self.n):
            payload = encode_mocap(i + 1, self._frame_seq, t, positions[i], attitudes[i], frame)
            self.round_trips.published(i + 1, frame, time.perf_counter())
            self.transport.put(keys.mocap(self.swarm, i + 1), payload)
            self.stats.mocap_sent += 1
        # A recorder hears the whole team in one message per frame instead of one per robot
        # (docs/recording.md), sent only while one listens.
        if self.transport.matched(self._frame_key):
            frame_payload = encode_mocap_frame(
                self._frame_seq, t, frame, self._robot_ids, st.position, st.attitude
            )
            self.transport.put(self._frame_key, frame_payload)
            self.stats.mocap_frames_sent += 1

    def _publish_status(self, t: float, *, done: bool) -> None:
        with self._lock:
            alive = sorted(self._alive)
        summ = self.safety.summary()
        # In the air without their agent: the failsafe flies them (or, for up to the command
        # timeout, their last command does). Obstacles the agents must know where they are.
        gone = np.array([(r + 1) not in alive for r in range(self.n)])
        unpiloted = np.nonzero(~self.world.landed & (gone | (self.world.failsafe != 0)))[0]
        msg = WorldStatus(
            time=t,
            frame=self.stats.frames,
            clock=self.clock,
            alive=tuple(alive),
            landed=tuple(int(i) + 1 for i in np.nonzero(self.world.landed)[0]),
            collisions=int(summ.collisions[0]),
            near_misses=int(summ.near_misses[0]),
            done=done,
            unpiloted=tuple(int(i) + 1 for i in unpiloted),
            unpiloted_positions=self.world.state.position[unpiloted],
        )
        self.transport.put(keys.world_status(self.swarm), encode(msg))

    def _desired(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired positions g(t) + q_i from the robots' latest plans, and who is flying.

        Outside shape changes the desired point is the robot's slot in the scheduled shape,
        not the shape point it broadcasts: a robot holding its shape near a dead one
        (agent_core) is off its shape, and the shape error must say so. During a shape change
        it is the broadcast point moved on by eq. (8), except for a holding robot: its
        broadcast point is frozen, so the world moves on the robot's last unheld point toward
        its slot's goal instead, as the robot would have without the hold.
        """
        g = self.trajectory.evaluate(t)
        des = np.full((self.n, 3), np.nan)
        with self._lock:
            plans = dict(self._plans)
            alive = set(self._alive)
        changing = bool(self.schedule.in_transition(t))
        active = int(self.schedule.active(t))
        offsets = self.schedule.offsets
        moving: list[int] = []  # robots whose desired point eq. (8) moves on to t
        start, goal, since = [], [], []
        in_shape: np.ndarray | None = None  # the slots of the shape in force, world offsets
        for r, m in plans.items():
            if not 1 <= r <= self.n:
                continue
            if not (changing or m.slot < 0):
                if in_shape is None:
                    # All slots at once: in the heading frame each call evaluates ψ(t).
                    in_shape = g[None, :3] + self.schedule.to_world(offsets[active, :, :3], t)
                des[r - 1] = in_shape[m.slot]
                self._unheld[r] = (offsets[active, m.slot], t)
                continue
            moving.append(r)
            # A robot holding near a dead one is off its shape; one waiting for a trade of
            # its own (hold above MAX_HOLD_HOPS) is where Algorithm 2 under delay puts it.
            if 0 < m.hold <= MAX_HOLD_HOPS and m.slot >= 0 and r in self._unheld:
                q_prev, t_prev = self._unheld[r]
                start.append(q_prev)
                goal.append(offsets[active, m.slot])
                since.append(min(t_prev, t))
            else:
                start.append(np.asarray(m.shape_point))
                goal.append(np.asarray(m.goal_point))
                since.append(m.t0)
        if moving:
            q = self.schedule.advance(np.stack(start), np.stack(goal), np.array(since), t)
            des[[r - 1 for r in moving]] = g[None, :3] + self.schedule.to_world(q[:, :3], t)
            for r, q_r in zip(moving, q, strict=True):
                self._unheld[r] = (q_r, t)
        # In formation: alive on Zenoh and flying on its agent's commands (not in failsafe).
        flying = np.array([(r + 1) in alive for r in range(self.n)]) & (self.world.failsafe == 0)
        flying &= np.all(np.isfinite(des), axis=1)
        return des, flying

    def _metrics(self, t: float) -> None:
        des, flying = self._desired(t)
        # Each robot's slot in the numbering of the shape in force now: a plan sent before a
        # change's start numbers the slots of the shape before it.
        raw = np.full(self.n, -1, dtype=np.int64)
        sent = np.zeros(self.n)
        with self._lock:
            for r, m in self._plans.items():
                if 1 <= r <= self.n and r in self._alive:
                    raw[r - 1] = m.slot
                    sent[r - 1] = m.t0
        now = np.full(self.n, self.schedule.active(t), dtype=np.int64)
        slots = self.schedule.relabel(raw, self.schedule.active(sent), now)
        # The assignment must stay a permutation at every instant (docs/model.md §8).
        owned = slots[slots >= 0]
        if owned.size != np.unique(owned).size:
            self.stats.slot_conflicts += 1
        g = self.trajectory.evaluate(t)[:3]
        self.progress.update(
            t,
            self.world.state.position[None],
            slots[None],
            flying[None],
            np.where(np.isfinite(des), des - g[None, :], 0.0)[None],
        )
        if np.count_nonzero(flying) < 2:
            return
        x = self.world.state.position[flying]
        d = des[flying]
        e = (x - x.mean(axis=0)) - (d - d.mean(axis=0))
        self._sq_err += np.mean(e**2, axis=0)
        self._err_samples += 1
        self._err_series.append((t, time.time(), float(np.max(np.linalg.norm(e, axis=1)))))

    def _record(self, t: float) -> None:
        des, _ = self._desired(t)
        self._rec_t.append(t)
        self._rec_pos.append(self.world.state.position.copy())
        self._rec_des.append(np.concatenate([des, np.zeros((self.n, 1))], axis=1))
        self._rec_ref.append(self.trajectory.evaluate(t).copy())

    # ------------------------------------------------------------------ report
    def _recovery(self) -> tuple[Recovery, ...]:
        """After each robot loss: how long until the live robots' shape error stays < 0.1 m."""
        out = []
        for ev in self.stats.failovers:
            after = [(w, e) for (_, w, e) in self._err_series if w >= ev.detected_wall]
            back = None
            for i, (w, _) in enumerate(after):
                if all(e < RECOVERED_M for _, e in after[i:]):
                    back = w - ev.detected_wall
                    break
            worst = max((e for _, e in after), default=float("nan"))
            out.append(
                Recovery(dead_id=ev.dead_id, back_within_0_1m_after_s=back, worst_error_m=worst)
            )
        return tuple(out)

    def _write_in_background(self, doc: dict[str, Any]) -> None:
        """Write a per-second partial report off the frame loop.

        Why: serialising and fsync-ing the report took the frame loop milliseconds once a
        second (counted deadline misses in realtime). If the previous write has not finished
        (a slow disk), this one is skipped rather than queued: the next second's supersedes it.
        """
        from zform.records import write_json_atomic

        if self._writer is not None and self._writer.is_alive():
            self.stats.partial_reports_skipped += 1
            return
        assert self.report_path is not None
        self._writer = threading.Thread(
            target=write_json_atomic, args=(self.report_path, doc), name="report", daemon=True
        )
        self._writer.start()

    def _join_writer(self) -> None:
        if self._writer is not None:
            self._writer.join(WRITER_JOIN_S)

    def write_partial_report(self) -> dict[str, Any]:
        """The run was cut short (SIGTERM/SIGINT): report and recordings so far, marked partial."""
        self._drain_plans()
        return self._write_report(self.world.time, partial=True, recordings=True)

    def _write_report(
        self,
        t: float,
        *,
        partial: bool,
        recordings: bool | None = None,
        background: bool = False,
    ) -> dict[str, Any]:
        """Write the report (and, if ``recordings``, default: the final report, the ``.npz``
        recordings), each atomically. The per-second partial reports skip the recordings (they
        grow with the run); a world stopped by SIGTERM/SIGINT writes both, marked partial."""
        from zform.records import (
            as_json,
            json_text,
            report_document,
            write_json_atomic,
            write_npz_atomic,
        )

        summ = self.safety.summary()
        des, flying = self._desired(t)
        with self._lock:
            plans = dict(self._plans)
            alive = set(self._alive)
            swaps = self._swaps
        final = self.schedule.offsets[-1]
        g = self.trajectory.evaluate(t)
        goal = des.copy()
        slots = []
        for r, m in plans.items():
            if 1 <= r <= self.n and (r in alive) and m.slot >= 0 and flying[r - 1]:
                goal[r - 1] = g[:3] + self.schedule.to_world(final[m.slot, :3], t)
                slots.append(m.slot)
        ok = flying & np.all(np.isfinite(goal), axis=1)
        if np.count_nonzero(ok) >= 2:
            x = self.world.state.position[ok]
            gg = goal[ok]
            e = (x - x.mean(axis=0)) - (gg - gg.mean(axis=0))
            final_err = float(np.max(np.linalg.norm(e, axis=1)))
        elif np.count_nonzero(ok) == 1:
            final_err = 0.0  # one robot left in formation: its (centroid-relative) shape is exact
        else:
            final_err = float("nan")
        unique = len(slots) == len(set(slots))
        rms_axis = np.sqrt(self._sq_err / max(self._err_samples, 1))
        rms = float(np.sqrt(np.sum(self._sq_err) / max(self._err_samples, 1)))
        trial = TrialResult(
            seed=self.seed,
            collisions=int(summ.collisions[0]),
            near_misses=int(summ.near_misses[0]),
            min_separation_m=float(summ.min_separation_m[0]),
            final_shape_error_m=final_err,
            rms_shape_error_m=rms,
            rms_shape_error_axis_m=[float(v) for v in rms_axis],
            swaps=swaps,
            converged=bool(np.isfinite(final_err) and unique and self.progress.converged()[0]),
            time_to_shape_s=[
                float(v) if np.isfinite(v) else None for v in self.progress.time_to_shape_s()[0]
            ],
            max_tracking_error_m=float(self.progress.max_tracking_m[0]),
            rms_tracking_error_m=float(self.progress.rms_tracking_m[0]),
        )
        wall = time.time() - (self.started_wall or time.time())
        summary = RunSummary(
            trials=1,
            collisions=trial.collisions,
            near_misses=trial.near_misses,
            min_separation_m=trial.min_separation_m,
            max_final_shape_error_m=final_err,
            rms_shape_error_m=rms,
            max_swaps=swaps,
            converged=int(trial.converged),
            wall_s=wall,
            median_time_to_shape_s=trial.time_to_shape_s,
            max_tracking_error_m=trial.max_tracking_error_m,
        )
        runtime = WorldRuntime(
            clock=self.clock,
            partial=partial,
            simulated_s=t,
            world_pid=os.getpid(),
            world=WorldReport(
                frames=self.stats.frames,
                deadline_misses=self.stats.deadline_misses,
                lockstep_timeouts=self.stats.lockstep_timeouts,
                partial_reports_skipped=self.stats.partial_reports_skipped,
                scheduling=self.scheduling,
                # Pose handed to Zenoh -> the command answering it in the world's inbox.
                round_trip_us=self.round_trips.report(),
                # Runs of late frames (zform.runtime.roundtrip.StallLog).
                stalls=self._stalls.report(),
                cpu_s=CpuTime.between(self._cpu_at_run, cpu_seconds()),
                peak_memory_mb=peak_memory_mb(),
                # The 1 kHz tick: compiled (zform.vehicle.compiled) or numpy (settings.physics).
                physics="compiled" if self.world.compiled else "numpy",
                # How the clock started: on every agent's ready token, or on the timeout.
                start=self.stats.start,
                sent=WorldSent(
                    mocap=self.stats.mocap_sent, mocap_frames=self.stats.mocap_frames_sent
                ),
                received=WorldReceived(
                    command=self.stats.commands_received,
                    plan=self.stats.plans_received,
                    plan_duplicates=self._plan_filter.duplicates,
                ),
                missed=WorldMissed(plan=self.stats.plans_missed),
                dropped=self.drops.snapshot(),
                # Which stream the "replayed" drops came on (key topics).
                replayed_by_stream=WorldReplayed(
                    cmd=self._cmd_filter.replayed,
                    plan=self._plan_filter.replayed,
                    ack=self._ack_filter.replayed,
                ),
            ),
            failover_events=tuple(e.report() for e in self.stats.failovers),
            failsafe_events=tuple(self.stats.failsafes),
            slot_conflicts=self.stats.slot_conflicts,
            recovery=self._recovery(),
            landed=tuple(int(i) + 1 for i in np.nonzero(self.world.landed)[0]),
            failsafe=tuple(int(i) + 1 for i in np.nonzero(self.world.failsafe != 0)[0]),
            alive=tuple(sorted(alive)),
        )
        doc = report_document(
            self.scenario.name,
            [trial],
            summary,
            {"partial": partial, "runtime": as_json(runtime)},
            origin=self._origin,
        )
        if self.report_path is not None and background:
            self._write_in_background(doc)
        elif self.report_path is not None:
            self._join_writer()  # the final (or SIGTERM) report is the last one written
            write_json_atomic(self.report_path, doc)
            if (not partial if recordings is None else recordings) and self._rec_t:
                write_npz_atomic(
                    self.report_path.with_suffix(".npz"),
                    {
                        "time": np.asarray(self._rec_t),
                        "positions": np.asarray(self._rec_pos)[:, None],
                        "desired": np.asarray(self._rec_des)[:, None],
                        "reference": np.asarray(self._rec_ref),
                        "partial": np.asarray(partial),
                        "provenance": np.asarray(json_text(self._origin.to_json())),
                    },
                )
        return doc
