"""One robot as an OS process: the core's AgentBatch (batch of one) wired to Zenoh.

The agent is driven by its own mocap stream: each pose carries the world's (synchronised,
A2) time, so the same loop runs in ``realtime`` (the world paces poses by the wall clock) and
in ``lockstep`` (the world waits for every live agent's answer before the next frame). Per
pose: estimate; at 50 Hz send a command; at 40 Hz ask for a replan; in lockstep, acknowledge
the frame.

In realtime the replan runs on its own thread (:mod:`zform.runtime.worker`), below the
control loop's priority under SCHED_FIFO (:mod:`zform.runtime.realtime`), so a pose never
waits for a replan; in lockstep it runs inline, before the frame is acknowledged. Latencies
count from a pose's arrival in this process.

Neighbours' plans queue raw in Zenoh's own ring (:class:`zform.runtime.transport.PullInbox`)
and are decoded at each replan; they are validated (``messages``), ordered by their stamps
(``messages.PlanFilter``: future, stale, replayed and impossible plans are refused), counted
when dropped or missing, and the latest per sender is kept under a lock.
Range gating (A3) happens in the core, from the sender's broadcast state and this robot's own.

Plan traffic is flat (every plan on ``plan/<id>``, every agent hears all N) or, with
``scoped=True``, neighbour-scoped (:mod:`zform.team.zones`): the plan goes out under the
robot's zone and the agent subscribes only to the zones within h + margin, updated at each
replan as it moves; the virtual leader stays on ``plan/0``.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zform import kernels
from zform.errors import TransportError
from zform.runtime import keys
from zform.runtime.health import Heartbeat
from zform.runtime.messages import (
    OWN_KEY,
    AckMessage,
    CommandMessage,
    PlanBounds,
    PlanFilter,
    PlanMessage,
    SequenceFilter,
    TelemetryMessage,
    decode_counted,
    decode_mocap,
    decode_plan,
    decode_world_status,
    encode,
)
from zform.runtime.mission_link import MissionLink
from zform.runtime.realtime import (
    GIL_SWITCH_INTERVAL_S,
    Scheduling,
    apply_realtime_priority,
    check_priority,
    planning_priority,
    set_this_thread_priority,
)
from zform.runtime.report import (
    Activity,
    AgentFaults,
    AgentMissed,
    AgentReceived,
    AgentReplayed,
    AgentReport,
    AgentScheduling,
    AgentSent,
    CpuTime,
    Percentiles,
    SeparationCounters,
)
from zform.runtime.roundtrip import (
    cpu_by_role,
    cpu_seconds,
    peak_memory_mb,
    thread_cpu_seconds,
)
from zform.runtime.settings import DEFAULT_AGENT_SETTINGS, AgentSettings, MocapIntake
from zform.runtime.transport import (
    Handle,
    Inbox,
    PullInbox,
    Transport,
    TransportConfig,
    WaitInbox,
)
from zform.runtime.wire import build_view, plan_message, virtual_leader_message
from zform.runtime.worker import LatestRequestWorker
from zform.scenario import Scenario
from zform.team.agent_core import MAX_HOLD_HOPS, AgentBatch, virtual_leader_reference, yaw_of
from zform.team.broadcast import NeighbourView, heard_senders
from zform.team.hazard import unpiloted_obstacles
from zform.team.mission import MissionState, limits_of
from zform.team.schedule import ShapeSchedule, build_group_trajectory
from zform.team.setup import agent_config, initial_slots
from zform.team.zones import Zone, ZoneGrid, update_zones
from zform.vehicle.params_file import load_vehicle

EPS_S = 1e-6
SCOPED_FORGET_S = 1.5  # a live robot unheard this long has left our zones (lease: 0.5 s)
# A plan may be stamped this far ahead of our clock (the latest pose's time), s: a starved
# agent's clock lags the team's by its stall, and a real plan must not be refused for it.
PLAN_STAMP_AHEAD_S = 0.25
PLAN_STAMP_PAST_S = 2.0  # ... and at most this far behind it (a plan is 1 s long)
SLOW_COMMAND_S = 0.002  # commands later than the p99 budget are listed in the report ...
SLOW_COMMANDS_KEPT = 100  # ... the first this many, with their simulated time: when they happen
SLOW_FRAME_S = 0.1  # a frame this slow is logged: it starves the vehicle of commands
PLAN_RING_PER_PEER = 8  # queued plans per possible sender between two replans (1 expected)
# Virtual-leader sequence numbers count simulated milliseconds (frames are 6.7 ms apart).
VL_SEQ_PER_S = 1000
TELEMETRY_EVERY = 4  # replans per telemetry report: 10 Hz at the paper's 40 Hz


@dataclass
class AgentStats:
    """Counters an agent reports at exit (merged into the run report by ``zform up``)."""

    robot_id: int
    pid: int
    frames: int = 0
    plans_sent: int = 0
    commands_sent: int = 0
    plans_received: int = 0
    deadline_misses: int = 0  # commands sent later than one mocap period after their pose
    plan_deadline_misses: int = 0  # replans out later than one plan period after their pose
    plans_superseded: int = 0  # replans never run: a newer one was asked for first (overload)
    plan_duplicates: int = 0  # second copies of an accepted plan (not drops: SequenceFilter)
    plans_missed: int = 0  # gaps in the sequences of robots heard (never reached us)
    poses_missed: int = 0  # gaps in our mocap frames (lost, or pushed out of the ring)
    # Poses already queued when the loop came for them (it fell behind): their wait in
    # Zenoh's ring is not in latencies_us (transport.WaitInbox); the world's round trip has it.
    poses_found_waiting: int = 0
    # Replays dropped, by key topic.
    replayed_by_stream: AgentReplayed = field(default_factory=lambda: AgentReplayed(0, 0))
    plan_us: list[float] = field(default_factory=list)  # pose arrival to replan published
    latencies_us: list[float] = field(default_factory=list)
    slow: list[tuple[float, float]] = field(default_factory=list)  # (t s, latency ms)
    leader_since_wall: float | None = None
    host_since_wall: float | None = None
    zone_subscribes: int = 0  # zone subscriptions declared (neighbour-scoped traffic)
    replan_phase_s: float = 0.0  # offset of this robot's 40 Hz replans from the ticks, s
    mocap_intake: str = ""  # "zenoh ring" (transport.WaitInbox) or "callback" (Inbox)
    # CPU time at the start of the flight loop: the report counts the flight, not the imports.
    cpu_at_run: dict[str, float] = field(default_factory=lambda: {"user": 0.0, "system": 0.0})
    # Each thread's CPU at the start of the flight loop, and which thread does what.
    threads_at_run: dict[int, tuple[str, float]] = field(default_factory=dict)
    threads_at_end: dict[int, tuple[str, float]] | None = None
    thread_roles: dict[int, str] = field(default_factory=dict)
    scheduling: Scheduling = field(default_factory=lambda: Scheduling(0, "other", 0))
    replan_priority: int = 0  # SCHED_FIFO priority the replan thread ran at (0: default)

    def report(
        self,
        drops: dict[str, int],
        faults: AgentFaults,
        separation: SeparationCounters,
        activity: Activity,
    ) -> AgentReport:
        """The agent's section of the run report, with the CPU and memory used so far."""
        return AgentReport(
            robot_id=self.robot_id,
            pid=self.pid,
            frames=self.frames,
            sent=AgentSent(plan=self.plans_sent, command=self.commands_sent),
            received=AgentReceived(
                plan=self.plans_received, mocap=self.frames, plan_duplicates=self.plan_duplicates
            ),
            missed=AgentMissed(plan=self.plans_missed, mocap=self.poses_missed),
            dropped=drops,
            replayed_by_stream=self.replayed_by_stream,
            deadline_misses=self.deadline_misses,
            plan_deadline_misses=self.plan_deadline_misses,
            plans_superseded=self.plans_superseded,
            plan_latency_us=_percentiles(self.plan_us),
            commands=self.commands_sent,
            latency_us=_percentiles(self.latencies_us),
            leader_since_wall=self.leader_since_wall,
            host_since_wall=self.host_since_wall,
            zone_subscribes=self.zone_subscribes,
            replan_phase_s=self.replan_phase_s,
            mocap_intake=self.mocap_intake,
            poses_found_waiting=self.poses_found_waiting,
            kernels=kernels.backend(),
            scheduling=AgentScheduling(
                **vars(self.scheduling), replan_priority=self.replan_priority
            ),
            slow_commands=tuple(self.slow),
            cpu_s=CpuTime.between(self.cpu_at_run, cpu_seconds()),
            # The same flight's CPU by thread: the control loop, the replans, Zenoh's own.
            cpu_s_by_thread=cpu_by_role(
                self.threads_at_run,
                thread_cpu_seconds() if self.threads_at_end is None else self.threads_at_end,
                self.thread_roles,
            ),
            peak_memory_mb=peak_memory_mb(),
            faults=faults,
            separation=separation,
            activity=activity,
        )


def frame_phase_s(robot_id: int, rate_hz: float, mocap_hz: float) -> float:
    """Robot ``robot_id``'s offset from the ticks of a ``rate_hz`` loop driven by mocap frames:
    ``(robot_id - 1) mod k`` frames, ``k`` the whole frames in one period (3 for 50 Hz and
    for 40 Hz at 150 Hz), so that the team's work spreads over the frames of a period."""
    frames_per_period = max(1, math.floor(mocap_hz / rate_hz + 1e-9))
    return ((robot_id - 1) % frames_per_period) / mocap_hz


def next_tick_s(t: float, rate_hz: float, phase_s: float) -> float:
    """The first tick ``k / rate_hz + phase_s`` after the one due at time ``t`` (s)."""
    ticks = math.floor((t - phase_s) * rate_hz + 1e-6) + 1
    return ticks / rate_hz + phase_s


def _percentiles(samples: list[float]) -> Percentiles:
    lat = np.asarray(samples) if samples else np.zeros(1)
    return Percentiles(
        p50=float(np.percentile(lat, 50)),
        p99=float(np.percentile(lat, 99)),
        max=float(np.max(lat)),
        samples=len(samples),
    )


def _log_event(text: str) -> None:
    """One line on stderr with the wall clock (container logs and `zform up` logs keep it)."""
    print(f"{text} (wall {time.time():.3f})", file=sys.stderr, flush=True)


class AgentProcess:
    """Robot ``robot_id`` of a team (see module docstring). Use as a context manager."""

    def __init__(
        self,
        scenario: Scenario,
        robot_id: int,
        transport: TransportConfig,
        *,
        seed: int = 0,
        lockstep: bool = False,
        stats_path: Path | None = None,
        scoped: bool = False,
        rt_priority: int = 0,
        plan_priority: int | None = None,
        settings: AgentSettings = DEFAULT_AGENT_SETTINGS,
    ) -> None:
        if not 1 <= robot_id <= scenario.robots:
            from zform.errors import InvalidParameter

            raise InvalidParameter(f"--id must be in 1..{scenario.robots}, got {robot_id}")
        self.scenario = scenario
        self.robot_id = robot_id
        self.rt_priority = check_priority(rt_priority)
        # The replan thread's SCHED_FIFO priority: one below control unless asked (realtime).
        self.plan_priority = planning_priority(self.rt_priority, plan_priority)
        self.swarm = transport.swarm
        self.transport = Transport(transport)
        self.lockstep = lockstep
        self.stats_path = stats_path
        self.stats = AgentStats(robot_id=robot_id, pid=os.getpid())
        self.drops = self.transport.drops
        self.mocap_filter = SequenceFilter(self.drops)
        vehicle = load_vehicle(scenario.vehicle_file)
        self.config = agent_config(scenario, vehicle)
        period = self.config.plan_period_s
        self.plan_filter = PlanFilter(
            PlanBounds(
                future_s=scenario.safety.clock_offset_s + PLAN_STAMP_AHEAD_S,
                past_s=PLAN_STAMP_PAST_S,
                period_s=period,
            ),
            self.drops,
        )
        self.schedule = ShapeSchedule.from_scenario(scenario)
        self.trajectory = build_group_trajectory(scenario)
        slot = int(initial_slots(scenario, seed)[robot_id - 1])
        g0 = self.trajectory.evaluate(0.0)
        pos = g0[:3] + self.schedule.to_world(self.schedule.offsets[0, slot, :3], 0.0)
        self.core = AgentBatch(
            self.config,
            self.schedule,
            self.trajectory,
            np.array([robot_id]),
            pos[None, :],
            np.array([slot]),
            scenario.robots + 1,
        )
        self.senders = scenario.robots + 1
        self._own_id = np.array([robot_id])
        self._team = set(range(1, scenario.robots + 1))
        self._lock = threading.Lock()
        self._latest: dict[int, PlanMessage] = {}
        self._sim_time = 0.0  # time of the latest pose, s (the team's clock)
        self._alive: set[int] = set()
        self._landed: set[int] = set()
        self._unpiloted: dict[int, np.ndarray] = {}  # id -> position the world last reported
        self._done = threading.Event()
        self._host_token: Handle | None = None
        # Declared once this agent has seen every agent of the team present: the world starts
        # the clock on these tokens, so that no agent plans its first frame without knowing
        # its peers (and two robots never both host the virtual leader at t = 0).
        self._ready_token: Handle | None = None
        self._team_seen = threading.Event()
        self._plans_made = 0
        self._telemetry_seq = 0
        self._cmd_seq = 0
        self._replan_now = False
        self._hold_logged = 0  # the safety hold level last logged
        self._planner: LatestRequestWorker[tuple[float, float]] | None = None
        self._cede_cpu = False  # replans at control priority yield around the solve (_plan)
        # Robots send their 50 Hz commands on different mocap frames (robot i on frames
        # i - 1 mod 3): the team's command work is spread over the frames instead of all of
        # it landing on every third one, where it queued on the two cores.
        rates = scenario.rates
        self._command_phase_s = frame_phase_s(robot_id, rates.command_hz, rates.mocap_hz)
        self._next_command = self._command_phase_s
        # Replans likewise, in realtime: with every robot's 40 Hz tick on the same mocap
        # frame, the team's replans queue together on the cores and delay the control loops
        # behind them (`zform bench runtime` measures both). Robot i replans on frames
        # i - 1 mod 3 past each tick, 0-13 ms after it; its plan says when it was made (t0),
        # and every robot evaluates a neighbour's plan at its own time (docs/model.md §5).
        # Lockstep keeps the ticks aligned, as `zform sim` does, so that the two give the
        # same flight; settings.aligned_replans aligns them in realtime too.
        self.settings = settings
        aligned = lockstep or settings.aligned_replans
        self._plan_phase_s = (
            0.0 if aligned else frame_phase_s(robot_id, rates.plan_hz, rates.mocap_hz)
        )
        self._next_plan = self._plan_phase_s
        self.stats.replan_phase_s = self._plan_phase_s
        self.scoped = scoped
        # Listen as far as the planner (h) and the safety holds (hazard radius) look.
        hear = max(scenario.formation.range_m, self.config.hazard_radius_m)
        self.zone_grid = ZoneGrid(size_m=hear, range_m=hear)
        self._zone_subs: dict[Zone, Handle] = {}
        # Where the plans wait for the replan: zone subscriptions feed one ring (scoped), or
        # Zenoh queues them (transport.PullInbox). Set in start().
        self._plans: Inbox | PullInbox
        self._mocap: WaitInbox | Inbox
        self._zone_inbox: Inbox
        self._heartbeat = Heartbeat(settings.health_file)
        self._clock_mismatch_said = False
        self._world_seen = False  # the world's presence token reaches us: the router routes
        self._known = range(0, self.senders)  # plan senders of this team (0: virtual leader)
        # Operator commands (docs/runtime.md §10): the changes held, the mission in force.
        self.mission = MissionState(self.schedule, self.trajectory)
        self._mission_link: MissionLink | None = None

    # ------------------------------------------------------------------ lifetime
    def __enter__(self) -> AgentProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, *, connect_timeout_s: float = 30.0) -> None:
        # The replan thread or a Zenoh thread holding the GIL would otherwise delay a mocap
        # frame by up to 5 ms (zform.runtime.realtime).
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        # Before the session: Zenoh's threads inherit the policy (zform.runtime.realtime).
        self.stats.scheduling = apply_realtime_priority(self.rt_priority)
        # A client needs its router up (the world, in containers); it may still be starting.
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                t = self.transport.start()
                break
            except TransportError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
                retry = Transport(self.transport.cfg)
                retry.drops = self.drops  # one counter for the process's whole life
                self.transport = retry
        if self.lockstep:
            t.fault_clock(lambda: self._sim_time)
        s = self.swarm
        # The pose stream this loop waits for: Zenoh's receive thread wakes it directly
        # (transport.WaitInbox); poses it pushes out show as gaps in the frame sequence.
        mocap_key = keys.mocap(s, self.robot_id)
        if self.settings.mocap_intake is MocapIntake.callback:
            self._mocap = t.subscribe_ring(mocap_key, capacity=8)
        else:
            self._mocap = t.subscribe_wait(mocap_key, capacity=8)
        self.stats.mocap_intake = "zenoh ring" if isinstance(self._mocap, WaitInbox) else "callback"
        # Plans queue as raw bytes and are decoded at each replan: Zenoh's threads never
        # compete with the control loop for the GIL for long. Unscoped, they wait in Zenoh's
        # own ring (no Python callback per plan: transport.PullInbox); plans it pushes out
        # show as gaps in their senders' sequences (plans_missed).
        if self.scoped:
            self._zone_inbox = t.ring(PLAN_RING_PER_PEER * self.senders)
            self._plans = self._zone_inbox
            t.subscribe_into(keys.plan(s, 0), self._zone_inbox, remote_only=True)
            self._update_zones()
        else:
            self._plans = t.subscribe_pull(
                keys.plans_all(s), capacity=PLAN_RING_PER_PEER * self.senders, remote_only=True
            )
        t.subscribe(keys.world_status(s), self._on_status)
        t.watch_presence(keys.presence_all(s), self._on_presence)
        t.declare_presence(keys.presence(s, "agent", self.robot_id))
        t.prepare_publisher(keys.plan(s, self.robot_id))
        self._mission_link = MissionLink(
            t, s, self.robot_id, self.mission, limits_of(self.scenario), self.scenario.robots,
            self.drops, clock=lambda: self._sim_time,
        )  # fmt: skip
        self._mission_link.start()
        if self.scenario.leader == "virtual":
            # Any agent may have to host the group reference at a moment's notice (failover).
            t.prepare_publisher(keys.plan(s, 0))
        if not self.lockstep:
            # Realtime: replans run on their own thread, below the control loop (worker.py).
            # Lockstep answers a frame only once its replan is out, so it replans inline.
            self._planner = LatestRequestWorker(
                self._timed_plan,
                name=f"replan-{self.robot_id}",
                on_start=self._set_replan_thread_priority,
            )

    def _set_replan_thread_priority(self) -> None:
        # On the replan thread, before its first replan.
        self.stats.thread_roles[threading.get_native_id()] = "replan"
        sched = self.stats.scheduling
        self.stats.replan_priority = set_this_thread_priority(sched, self.plan_priority)
        self._cede_cpu = sched.policy == "fifo" and self.stats.replan_priority >= sched.priority

    def close(self) -> None:
        self._heartbeat.clear()
        if self._planner is not None:
            self._planner.close()
            self.stats.plans_superseded = self._planner.superseded
        poses = getattr(self, "_mocap", None)  # absent if start() failed before it
        if isinstance(poses, WaitInbox):
            self.stats.poses_found_waiting = poses.found_waiting
        if self._mission_link is not None:
            self._mission_link.close()
        # Transport first: samples still held by the fault injector are counted as it closes,
        # so the counters written next are the final ones.
        self.transport.close()
        if self.stats_path is not None:
            from zform.records import as_json, write_json_atomic

            # Best effort at exit: a full disk must not turn a clean stop into a crash.
            with contextlib.suppress(OSError):
                write_json_atomic(self.stats_path, as_json(self.report()))

    def report(self) -> AgentReport:
        """What this agent counted so far: its section of the run report."""
        self.stats.plan_duplicates = self.plan_filter.duplicates
        self.stats.replayed_by_stream = AgentReplayed(
            plan=self.plan_filter.replayed, mocap=self.mocap_filter.replayed
        )
        act = self.core.activity.arrays()
        separation: dict[str, Any] = self.core.safety.row(0)
        return self.stats.report(
            self.drops.snapshot(),
            self.transport.fault_stats(),
            SeparationCounters(**separation),
            Activity(  # what the layer and the holds did over time (plots)
                period_s=self.core.activity.period_s,
                t=tuple(round(float(v), 4) for v in act["activity_time"]),
                layer_shift_m=tuple(round(float(v), 4) for v in act["layer_shift_m"][:, 0]),
                hold=tuple(int(v) for v in act["hold"][:, 0]),
            ),
        )

    # ------------------------------------------------------------------ callbacks (zenoh threads)
    def _on_plan(self, key: str, payload: bytes, now: float) -> None:
        try:
            sender = keys.parse_robot_id(key)
        except Exception:
            self.drops.count("bad_key")
            return
        if sender == self.robot_id:
            # Our own puts never come back (remote-only subscriptions): this is a forgery.
            self.drops.count(OWN_KEY)
            return
        msg = decode_counted(decode_plan, payload, sender, self.drops, known=self._known)
        if msg is None:
            return
        skipped = self.plan_filter.accept(sender, msg, now, payload)
        if skipped is None:
            return
        with self._lock:
            # A robot numbers its plans 1, 2, 3...: a gap is plans that never reached this
            # planner (lost on the way, pushed out of the receive ring, or injected losses).
            # Only for a robot still heard: its last plan held, its presence unbroken (a
            # restart resets the filter); the virtual leader counts simulated milliseconds.
            if sender != 0 and sender in self._latest:
                self.stats.plans_missed += skipped
            self._latest[sender] = msg
            self.stats.plans_received += 1

    def _on_status(self, key: str, payload: bytes) -> None:
        st = decode_counted(decode_world_status, payload, None, self.drops)
        if st is None:
            return
        with self._lock:
            self._landed = set(st.landed)
            self._unpiloted = dict(zip(st.unpiloted, st.unpiloted_positions, strict=True))
        mine = "lockstep" if self.lockstep else "realtime"
        if st.clock != mine and not self._clock_mismatch_said:
            # A lockstep world waits for answers a realtime agent never sends: every frame
            # then ends at the world's timeout. Said once, where the operator looks.
            self._clock_mismatch_said = True
            _log_event(
                f"agent {self.robot_id}: the world runs the {st.clock} clock and this agent "
                f"the {mine} one; give every process the same --clock (ZFORM_CLOCK)"
            )
        if st.done:
            self._done.set()

    def _on_presence(self, key: str, present: bool) -> None:
        try:
            role, rid = keys.parse_presence(key)
        except Exception:
            self.drops.count("bad_key")
            return
        if role == "world":
            self._world_seen = present
            return
        if role != "agent":
            return
        with self._lock:
            if present:
                self._alive.add(rid)
                if self._team <= self._alive | {self.robot_id}:
                    self._team_seen.set()
            elif rid == self.robot_id:
                # Our own token, withdrawn as this process leaves: no peer has gone.
                self._alive.discard(rid)
            else:
                self._alive.discard(rid)
                # A restarted peer starts its plans again.
                self.plan_filter.reset(rid)
                # Failover within one replan: replan at the next pose instead of the next 40 Hz
                # tick, so a new leader (or virtual-leader host) speaks up to δ sooner.
                self._replan_now = True
                _log_event(f"agent {self.robot_id}: peer {rid} gone")

    # ------------------------------------------------------------------ main loop
    def run(self, *, max_wall_s: float | None = None) -> None:
        """Serve mocap frames until the world says the run is done (or SIGTERM)."""
        start = time.monotonic()
        self.stats.cpu_at_run = cpu_seconds()
        self.stats.thread_roles[threading.get_native_id()] = "control"
        self.stats.threads_at_run = thread_cpu_seconds()
        # Everything allocated so far (modules, the core, the solver) lives for the whole
        # run: out of the collector's full passes, which otherwise paused the loop for ms.
        gc.freeze()
        try:
            while not self._done.is_set():
                if max_wall_s is not None and time.monotonic() - start > max_wall_s:
                    break
                self._heartbeat.beat(self._world_seen)
                if self._ready_token is None and self._team_seen.is_set():
                    self._ready_token = self.transport.declare_presence(
                        keys.presence(self.swarm, "ready", self.robot_id)
                    )
                # Until ready, wake often: the world waits for this token before its first frame.
                started = self._ready_token is not None or self.stats.frames > 0
                item = self._mocap.recv_stamped(0.2 if started else 0.005)
                if item is None:
                    continue
                # Latency counts from the pose's arrival in this process: time spent behind a
                # replan or a preempted loop is in it, but not the wait of a pose that came while
                # this loop was still busy with the one before (counted: poses_found_waiting).
                _, payload, received = item
                pose = decode_counted(decode_mocap, payload, self.robot_id, self.drops)
                if pose is None:
                    continue
                skipped = self.mocap_filter.accept_counting_gap(self.robot_id, pose.seq)
                if skipped is None:
                    continue
                self.stats.poses_missed += skipped
                self._on_pose(pose.time, pose.position, pose.attitude, pose.frame, received)
        finally:
            # The flight's end, before close() ends the replan thread and the watchdog.
            self.stats.threads_at_end = thread_cpu_seconds()

    def _on_pose(self, t: float, position: Any, attitude: Any, frame: int, received: float) -> None:
        core = self.core
        rates = self.scenario.rates
        self.stats.frames += 1
        core.on_pose(t, np.asarray(position)[None, :], np.asarray(attitude)[None, :])
        self._sim_time = t
        if t + EPS_S >= self._next_command:
            cmd = core.command(t)
            self._cmd_seq += 1
            msg = CommandMessage(
                robot_id=self.robot_id,
                seq=self._cmd_seq,
                time=t,
                thrust_n=float(cmd.thrust_n[0]),
                attitude=cmd.attitude[0],
                angular_velocity=cmd.angular_velocity[0],
                frame=frame,
            )
            self.transport.put(keys.command(self.swarm, self.robot_id), encode(msg))
            self.stats.commands_sent += 1
            latency = time.perf_counter() - received
            self.stats.latencies_us.append(latency * 1e6)
            if latency > SLOW_COMMAND_S and len(self.stats.slow) < SLOW_COMMANDS_KEPT:
                self.stats.slow.append((round(t, 3), round(latency * 1e3, 2)))
            # Control deadline: the command answering a pose leaves before the next pose.
            if latency > 1.0 / rates.mocap_hz:
                self.stats.deadline_misses += 1
            self._next_command = next_tick_s(t, rates.command_hz, self._command_phase_s)
        # The replan comes after the command: the command is the latency-critical output, the
        # new plan is used from the next command on.
        if t + EPS_S >= self._next_plan or self._replan_now:
            self._replan_now = False
            if self._planner is None:
                self._timed_plan((t, received))
            else:
                self._planner.request((t, received))
            self._next_plan = next_tick_s(t, rates.plan_hz, self._plan_phase_s)
        if self._planner is not None:
            self._planner.check()  # a replan that raised stops the agent, as inline
        if self.lockstep:
            self.transport.put(
                keys.ack(self.swarm, self.robot_id), encode(AckMessage(self.robot_id, frame))
            )
        took = time.perf_counter() - received
        if took > SLOW_FRAME_S:
            print(
                f"agent {self.robot_id}: frame {frame} took {took * 1000:.0f} ms",
                file=sys.stderr,
                flush=True,
            )

    def _timed_plan(self, request: tuple[float, float]) -> None:
        """Replan for time t; ``received`` is when the pose that asked for it arrived."""
        t, received = request
        self._plan(t)
        took = time.perf_counter() - received
        self.stats.plan_us.append(took * 1e6)
        # Planning deadline: the replan is out within its period δ of its pose (A2).
        if took > 1.0 / self.scenario.rates.plan_hz:
            self.stats.plan_deadline_misses += 1

    def _update_zones(self) -> None:
        """Listen to the zones around this robot's estimate; forget robots out of them."""
        x, y = (float(v) for v in self.core.estimate_position[0, :2])
        change = update_zones(self.zone_grid, set(self._zone_subs), x, y)
        for zone in change.add:
            self._zone_subs[zone] = self.transport.subscribe_into(
                keys.zone_plans(self.swarm, zone), self._zone_inbox, remote_only=True
            )
            self.stats.zone_subscribes += 1
        for zone in change.remove:
            self._zone_subs.pop(zone).close()
        if change.remove:
            with self._lock:
                for k, m in list(self._latest.items()):
                    p = m.position
                    heard = self.zone_grid.zone_of(p[0], p[1]) in self._zone_subs
                    if k != 0 and k in self._alive and not heard:
                        # Out of hearing: its stale plan must not look like a silent hazard.
                        # A dead robot's last plan stays: its vehicle may still be in the air.
                        del self._latest[k]

    def _host_group_reference(self, t: float, alive: set[int]) -> None:
        """Virtual leader hosting: the lowest-id live agent publishes the group reference.

        Before this robot's own replan, so that a new host's first reference leaves as soon as
        it knows it hosts, and its own plan uses the fresh reference.
        """
        host = min(alive)
        if host != self.robot_id and self._host_token is not None:
            # A lower id is back: it hosts now; withdraw our claim so nobody sees two.
            self._host_token.close()
            self._host_token = None
        if host == self.robot_id:
            if self._host_token is None:
                if self.stats.host_since_wall is None:
                    self.stats.host_since_wall = time.time()
                _log_event(f"agent {self.robot_id}: hosting the group reference at t={t:.3f} s")
                self._host_token = self.transport.declare_presence(
                    keys.presence(self.swarm, "leader-host", self.robot_id)
                )
            # Sequence numbers of the virtual leader must grow across hosts, and an early
            # replan after a failover falls between plan ticks: count simulated time in ms.
            vl_msg = virtual_leader_message(
                *virtual_leader_reference(self.trajectory, self.core.solver, t),
                t, round(t * VL_SEQ_PER_S), self.config.horizon_s,
            )  # fmt: skip
            # Our own puts do not come back: move the filter on ourselves, or a replayed old
            # group reference would pass it and replace ours.
            payload = encode(vl_msg)
            self.plan_filter.accept(0, vl_msg, t, payload)
            self.transport.put(keys.plan(self.swarm, 0), payload)
            with self._lock:
                self._latest[0] = vl_msg

    def _report_telemetry(self, t: float, view: NeighbourView) -> None:
        """What this robot heard, for monitors and recordings (zform.recording)."""
        heard = heard_senders(view, t, self.config.stale_s)[0]
        ids = tuple(int(k) for k in np.nonzero(heard)[0] if k != self.robot_id)
        self._telemetry_seq += 1
        msg = TelemetryMessage(robot_id=self.robot_id, seq=self._telemetry_seq, time=t, heard=ids)
        self.transport.put(keys.telemetry(self.swarm, self.robot_id), encode(msg))

    def _step_mission(self, t: float, alive: set[int]) -> None:
        """Operator commands (docs/runtime.md §10): the lowest-id live agent hosts them in
        every scenario (the virtual leader's host, or the robot leader); every agent takes the
        changes received and flies each from its t_s on."""
        link = self._mission_link
        if link is None:
            return
        with self._lock:
            peers = max((m.mission for k, m in self._latest.items() if k in alive), default=0)
        if link.step(t, min(alive) == self.robot_id, peers):
            schedule, trajectory = self.mission.flying
            self.schedule = self.core.schedule = schedule
            self.trajectory = self.core.trajectory = trajectory
            change = self.mission.changes[self.mission.applied]
            _log_event(
                f"agent {self.robot_id}: mission version {change.version} ({change.label}) "
                f"in force at t={t:.3f} s (t_s = {change.start_s:.3f} s)"
            )

    def _plan(self, t: float) -> None:
        if self.scoped:
            self._update_zones()
        if self.lockstep:
            # Injected delays count in simulated time under lockstep (FaultInjector.use_clock).
            self.transport.release_faults(t)
        for key, payload in self._plans.drain():
            self._on_plan(key, payload, t)
        with self._lock:
            alive = set(self._alive) | {self.robot_id}
        self._step_mission(t, alive)
        if self.scenario.leader == "virtual":
            self._host_group_reference(t, alive)
        with self._lock:
            if self.scoped:
                # Out of hearing, a live robot goes silent: its last plan, kept, would look like
                # a stopped robot once we come near where it was. A stopped robot is declared
                # dead within the lease, long before this, and a dead robot's plan is kept.
                for k in [k for k, m in self._latest.items() if k != 0 and k in alive]:
                    if t - self._latest[k].t0 > SCOPED_FORGET_S:
                        del self._latest[k]
            latest = dict(self._latest)
            landed = set(self._landed)
            unpiloted = dict(self._unpiloted)
        view = build_view(
            latest,
            alive,
            self.senders,
            self.config.order,
            now=t,
            stale_s=self.config.stale_s,
        )
        # Robots whose vehicles fly with no agent piloting them are obstacles
        # (zform.team.hazard), where the world last saw them (its 10 Hz status lags a fresh
        # death: until it says, their last broadcast).
        senders = [k for k in unpiloted if 0 < k < self.senders]
        is_unpiloted = np.zeros((1, self.senders), dtype=bool)
        is_unpiloted[0, senders] = True
        unpiloted_at = np.full((1, self.senders, 3), np.nan)
        for k in senders:
            unpiloted_at[0, k] = unpiloted[k]
        is_landed = np.zeros((1, self.senders), dtype=bool)
        is_landed[0, [k for k in landed if 0 < k < self.senders]] = True
        obstacles = unpiloted_obstacles(view, self._own_id, is_unpiloted, unpiloted_at, is_landed)
        flying_dead = obstacles.flying_dead
        # At control priority under SCHED_FIFO, a running replan is never preempted by the
        # control loops (its own process's and other robots') that wake meanwhile: it lets
        # them run before and after its longest piece, the solve (`zform bench runtime`
        # compares replans at and below control priority).
        if self._cede_cpu:
            os.sched_yield()
        out = self.core.plan(t, view, flying_dead, obstacles.position)
        if self._cede_cpu:
            os.sched_yield()
        self._plans_made += 1
        if self._plans_made % TELEMETRY_EVERY == 1:
            self._report_telemetry(t, view)
        yaw = float(yaw_of(self.core.attitude)[0])
        msg = plan_message(out, 0, self.config.horizon_s, yaw, mission=self.mission.known)
        if self.scoped:
            zone = self.zone_grid.zone_of(float(msg.position[0]), float(msg.position[1]))
            key = keys.zone_plan(self.swarm, zone, self.robot_id)
        else:
            key = keys.plan(self.swarm, self.robot_id)
        self.transport.put(key, encode(msg))
        self.stats.plans_sent += 1
        hazard_hold = msg.hold if msg.hold <= MAX_HOLD_HOPS else 0  # not a wait for a trade
        if hazard_hold != self._hold_logged:
            self._hold_logged = hazard_hold
            near = sorted(int(k) for k in np.nonzero(flying_dead[0])[0])
            _log_event(
                f"agent {self.robot_id}: safety hold level {hazard_hold} at t={t:.3f} s "
                f"(flying dead: {near or 'none'})"
            )
        if self.core.role[0] == 1 and self.stats.leader_since_wall is None:
            self.stats.leader_since_wall = time.time()
