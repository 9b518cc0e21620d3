"""The ``runtime`` section of a run report: what the world, the agents and ``zform up`` measured.

One schema, written and read by the same code. The world builds a :class:`WorldRuntime`
(its ``report.json``), each agent an :class:`AgentReport` (its ``agent<i>.json``), and the
launcher merges them with its own counts into a :class:`RuntimeReport`; all of them are
written by :func:`zform.records.as_json` and read back strictly by
:func:`zform.records.read_as` (an unknown or missing field, or a value of the wrong kind,
raises :class:`~zform.errors.InvalidReport` naming its path).

A part that may not exist is an optional field written as ``null``, never left out: the
``launcher``'s CPU when the run did not reach its end, ``latency_us`` when no agent
reported, the world's ``start`` before the clock started. Agents killed before they could
write their counters are not in ``agents`` (``faults.agents_reporting`` says how many are).

Units are in the field names: ``_s`` seconds, ``_ms`` milliseconds, ``_us`` microseconds,
``_m`` metres, ``_mps2`` m/s², ``_mb`` megabytes, ``_wall`` Unix time (s).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from zform.records import Report, parse_report, read_as
from zform.runtime.realtime import Scheduling


@dataclass(frozen=True)
class CpuTime:
    """CPU time a process used over the flight (all its threads), s."""

    user: float
    system: float

    @classmethod
    def between(cls, before: Mapping[str, float], after: Mapping[str, float]) -> CpuTime:
        """The CPU used between two :func:`zform.runtime.roundtrip.cpu_seconds` readings."""
        return cls(user=after["user"] - before["user"], system=after["system"] - before["system"])


@dataclass(frozen=True)
class Percentiles:
    """An agent's latencies, µs (all 0.0 when there was no sample)."""

    p50: float
    p99: float
    max: float
    samples: int


@dataclass(frozen=True)
class RoundTrips:
    """Pose handed to Zenoh -> the command answering it in the world's inbox, µs
    (:class:`zform.runtime.roundtrip.RoundTripMeter`). Percentiles and ``late_rate`` are
    None without a sample; ``late``: longer than one mocap period; ``unmatched``: commands
    answering a frame too old, never published, or answered twice."""

    samples: int
    p50: float | None
    p99: float | None
    max: float | None
    late: int
    late_rate: float | None
    unmatched: int
    worst_per_robot_us: tuple[float, ...]


@dataclass(frozen=True)
class Stall:
    """A run of consecutive late frames: when it began (simulated s), how many frames, and
    the furthest behind its deadline one was published, ms."""

    t: float
    frames_late: int
    behind_ms: float


@dataclass(frozen=True)
class Stalls:
    """The world's stalls: how many, and the first ones in full
    (:class:`zform.runtime.roundtrip.StallLog`)."""

    count: int
    listed: tuple[Stall, ...]


@dataclass(frozen=True)
class WorldStart:
    """How the world's clock started: after ``waited_s`` s, on every agent's ready token
    (``ready``: the robots heard) or on the timeout."""

    waited_s: float
    timed_out: bool
    ready: tuple[int, ...]


@dataclass(frozen=True)
class WorldSent:
    mocap: int  # poses, one per robot per frame
    mocap_frames: int = 0  # team-wide frames, sent while a monitor listens (a recorder)


@dataclass(frozen=True)
class WorldReceived:
    command: int
    plan: int
    plan_duplicates: int  # second copies of an accepted plan (not drops)


@dataclass(frozen=True)
class WorldMissed:
    plan: int  # gaps in the robots' plan sequences: sent, never reached the world


@dataclass(frozen=True)
class WorldReplayed:
    """Replayed samples dropped by the world, by key topic."""

    cmd: int
    plan: int
    ack: int


@dataclass(frozen=True)
class WorldReport:
    """The world process's own figures (``runtime.world``).

    ``physics``: the 1 kHz tick, ``"compiled"`` (zform.vehicle.compiled) or ``"numpy"``;
    ``dropped``: messages dropped by reason (zform.runtime.messages.DropCounter).
    """

    frames: int
    deadline_misses: int
    lockstep_timeouts: int
    partial_reports_skipped: int
    scheduling: Scheduling
    round_trip_us: RoundTrips
    stalls: Stalls
    cpu_s: CpuTime
    peak_memory_mb: float
    physics: str
    start: WorldStart | None
    sent: WorldSent
    received: WorldReceived
    missed: WorldMissed
    dropped: dict[str, int]
    replayed_by_stream: WorldReplayed


@dataclass(frozen=True)
class FailoverEvent:
    """A robot (or leader host) the world saw disappear, and who took the lead after it."""

    dead_id: int
    last_heard_wall: float
    detected_wall: float
    was_leader: bool
    new_leader_id: int | None
    new_plan_wall: float | None


@dataclass(frozen=True)
class FailsafeEvent:
    """A vehicle's onboard failsafe changed state, as the world flew it.

    ``state``: ``"hover"`` (its commands stopped for the command timeout), ``"descend"``,
    ``"landed"``, or ``"off"`` (a command came back during the hover); ``t``: the frame's
    simulated time, s; ``since_command_s``: simulated time since the vehicle's last command.
    """

    robot_id: int
    t: float
    state: str
    since_command_s: float


@dataclass(frozen=True)
class Recovery:
    """After a robot loss: how long until the live robots' shape error stayed under 0.1 m
    (None: never), and the worst error after the loss (NaN: no sample)."""

    dead_id: int
    back_within_0_1m_after_s: float | None
    worst_error_m: float


@dataclass(frozen=True)
class WorldRuntime:
    """The ``runtime`` section the world writes in its own ``report.json``.

    ``landed`` / ``failsafe`` / ``alive``: robot ids whose vehicle landed, whose vehicle
    failed safe, whose agent is present at the end; ``failsafe_events``: how each vehicle's
    failsafe got there, in order.
    """

    clock: str
    partial: bool
    simulated_s: float
    world_pid: int
    world: WorldReport
    failover_events: tuple[FailoverEvent, ...]
    failsafe_events: tuple[FailsafeEvent, ...]
    slot_conflicts: int
    recovery: tuple[Recovery, ...]
    landed: tuple[int, ...]
    failsafe: tuple[int, ...]
    alive: tuple[int, ...]


@dataclass(frozen=True)
class AgentSent:
    plan: int
    command: int


@dataclass(frozen=True)
class AgentReceived:
    plan: int
    mocap: int
    plan_duplicates: int


@dataclass(frozen=True)
class AgentMissed:
    plan: int  # gaps in the sequences of robots heard
    mocap: int  # gaps in the agent's mocap frames (lost, or pushed out of the ring)


@dataclass(frozen=True)
class AgentReplayed:
    """Replayed samples dropped by an agent, by key topic."""

    plan: int
    mocap: int


@dataclass(frozen=True)
class AgentScheduling(Scheduling):
    """An agent's :class:`~zform.runtime.realtime.Scheduling` and the SCHED_FIFO priority its
    replan thread ran at (0: the default scheduler)."""

    replan_priority: int = 0


@dataclass(frozen=True)
class FaultSettings:
    """Injected faults as configured (zform.runtime.transport.FaultConfig)."""

    loss: float
    delay_ms: float
    jitter_ms: float
    burst_messages: float
    seed: int
    topics: tuple[str, ...]


@dataclass(frozen=True)
class AgentFaults(FaultSettings):
    """An agent's fault injector: its configuration and what it did (samples)."""

    injected_loss: int
    delayed: int
    delivered_delayed: int
    undelayed: int
    pending: int


@dataclass(frozen=True)
class SeparationCounters:
    """The separation layer's counters (zform.team.separation): counts, seconds flown on
    changed plans, and maxima."""

    interventions: int
    filtered_s: float
    max_change_mps2: float
    max_shift_m: float
    stale: int
    mispredicted: int
    max_prediction_error_m: float
    off_plan: int
    max_off_plan_m: float
    future_stamps: int


@dataclass(frozen=True)
class Activity:
    """What the separation layer and the holds did over time, every ``period_s`` s: the
    layer's shift of the plan, m, and the hold state (for plots)."""

    period_s: float
    t: tuple[float, ...]
    layer_shift_m: tuple[float, ...]
    hold: tuple[int, ...]


@dataclass(frozen=True)
class AgentReport:
    """What one agent counted (its ``agent<i>.json``, then ``runtime.agents[i]``).

    ``deadline_misses``: commands sent later than one mocap period after their pose;
    ``plan_deadline_misses``: replans out later than one plan period after their pose;
    ``plans_superseded``: replans never run (a newer one was asked for first);
    ``latency_us``: pose arrival -> command sent; ``plan_latency_us``: pose arrival -> replan
    published; ``slow_commands``: (simulated s, latency ms) of the slow ones;
    ``mocap_intake``: ``"zenoh ring"`` or ``"callback"``; ``poses_found_waiting``: poses
    already queued when the loop came for them; ``kernels``: ``"aot"`` (the compiled kernels
    installed with zform) or ``"jit"`` (compiled by numba in the process, zform.kernels);
    ``cpu_s_by_thread``: CPU s by thread role.
    """

    robot_id: int
    pid: int
    frames: int
    sent: AgentSent
    received: AgentReceived
    missed: AgentMissed
    dropped: dict[str, int]
    replayed_by_stream: AgentReplayed
    deadline_misses: int
    plan_deadline_misses: int
    plans_superseded: int
    plan_latency_us: Percentiles
    commands: int
    latency_us: Percentiles
    leader_since_wall: float | None
    host_since_wall: float | None
    zone_subscribes: int
    replan_phase_s: float
    mocap_intake: str
    poses_found_waiting: int
    kernels: str
    scheduling: AgentScheduling
    slow_commands: tuple[tuple[float, float], ...]
    cpu_s: CpuTime
    cpu_s_by_thread: dict[str, float]
    peak_memory_mb: float
    faults: AgentFaults
    separation: SeparationCounters
    activity: Activity


@dataclass(frozen=True)
class MessageCounts:
    """The team's messages by topic, the world's and the reporting agents' summed; ``dropped``
    by reason."""

    sent: dict[str, int]
    received: dict[str, int]
    missed: dict[str, int]
    dropped: dict[str, int]


@dataclass(frozen=True)
class ActionRecord:
    """A kill (SIGKILL) or stop (SIGSTOP) the launcher did, at simulated ``at_s`` and wall
    time ``wall``; ``leader``: it was aimed at whoever led. When no leader was found,
    ``robot_id``, ``pid`` and ``wall`` are None and ``error`` says why."""

    action: str
    robot_id: int | None
    pid: int | None
    at_s: float
    wall: float | None
    leader: bool
    error: str | None


@dataclass(frozen=True)
class FaultsReport(FaultSettings):
    """What was injected over the team: the configuration and the reporting agents' counts
    (killed agents wrote no counters, so their share is missing)."""

    active: bool
    applied_to: str
    seed_per_agent: str
    injected_loss: int
    agents_reporting: int
    delayed: int


@dataclass(frozen=True)
class LatencyMax:
    """The worst agent's pose-to-command latency percentiles, µs."""

    p50_max: float
    p99_max: float


@dataclass(frozen=True)
class TeamScheduling:
    """The priority asked for, and what the world and each reporting agent got."""

    requested: int
    world: Scheduling | None
    agents: tuple[AgentScheduling, ...]


@dataclass(frozen=True)
class Failover:
    """A kill or stop and the failover it caused, ms after the signal. Without a loss the
    world saw, ``was_leader`` and the figures are None."""

    action: str
    dead_id: int
    was_leader: bool | None
    new_leader_id: int | None
    detected_after_ms: float | None
    new_plan_after_ms: float | None


@dataclass(frozen=True)
class LauncherReport:
    """The launcher's own CPU while the team flew: it hears every plan, so it is part of
    the team's budget."""

    cpu_s: CpuTime


@dataclass(frozen=True)
class RecordingHeard:
    """Messages the recorder heard and recorded, by topic (``mocap``: poses, which arrive as
    team-wide frames, ``mocap_frames`` of them; ``plans_skipped``: plans it left undecoded,
    every other one of each robot; docs/recording.md)."""

    mocap: int
    plans: int
    plans_skipped: int
    telemetry: int
    statuses: int
    mocap_frames: int = 0


@dataclass(frozen=True)
class RecordingReport:
    """The flight's recording (``zform record``, spawned by ``zform up``).

    ``path`` is the MCAP file (None: served live only), ``written`` the messages it holds by
    kind (``pose``, ``tf``, ``plan``, ``desired``, ``state``, ``neighbours``, ``team``,
    ``safety``, ``event.<kind>``), ``events`` the events by kind, ``complete`` whether the
    recorder saw the world end the run."""

    path: str | None
    live_port: int | None
    heard: RecordingHeard
    written: dict[str, int]
    events: dict[str, int]
    drops: dict[str, int]
    last_time_s: float
    complete: bool
    cpu_s: CpuTime | None


@dataclass(frozen=True)
class TeamCounts:
    """What the launcher of ``zform up`` adds to the world's section: the processes, the
    agents' reports and the team's totals (``deadline_misses``: the world's and the agents')."""

    pids: dict[str, int]
    topology: str
    messages: MessageCounts
    deadline_misses: int
    plan_deadline_misses: int
    commands: int
    agents: tuple[AgentReport, ...]
    separation: SeparationCounters
    actions: tuple[ActionRecord, ...]
    faults: FaultsReport
    latency_us: LatencyMax | None
    scheduling: TeamScheduling
    failovers: tuple[Failover, ...]
    launcher: LauncherReport | None
    recording: RecordingReport | None


@dataclass(frozen=True)
class RuntimeReport(TeamCounts, WorldRuntime):
    """The ``runtime`` section of a ``zform up`` report: the world's fields, then the
    launcher's (:class:`WorldRuntime`, :class:`TeamCounts`), in one object."""

    @classmethod
    def merge(cls, world: WorldRuntime, team: TeamCounts) -> RuntimeReport:
        return cls(**_shallow(world), **_shallow(team))


def _shallow(obj: Any) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def parse_world_report(doc: Any) -> Report[WorldRuntime]:
    """A world's ``report.json``, read strictly (:func:`zform.records.parse_report`)."""
    return parse_report(doc, WorldRuntime)


def parse_team_report(doc: Any) -> Report[RuntimeReport]:
    """A ``zform up`` report, read strictly (:func:`zform.records.parse_report`)."""
    return parse_report(doc, RuntimeReport)


def read_agent_report(raw: Any, where: str = "agent") -> AgentReport:
    """An agent's ``agent<i>.json``, read strictly."""
    result: AgentReport = read_as(AgentReport, raw, where)
    return result
