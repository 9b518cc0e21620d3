"""``zform up``: start the world and N agents as separate OS processes on loopback, watch them,
kill or stop some on schedule, and assemble the run report.

Every process the launcher starts is tracked by PID, bounded in time, and terminated
(SIGTERM, then SIGKILL after a grace period; SIGCONT first for stopped ones) on every exit
path, so a run never leaves a process behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

from zform.errors import InvalidParameter
from zform.records import as_json, read_as
from zform.runtime import keys
from zform.runtime.faults import NO_FAULTS, FaultConfig
from zform.runtime.messages import (
    DropCounter,
    decode_counted,
    decode_plan,
    decode_world_status,
)
from zform.runtime.process_spec import AgentSpec, FlightSpec, RecorderSpec, WorldSpec
from zform.runtime.realtime import (
    MAX_PRIORITY,
    WORLD_PRIORITY_OFFSET,
    check_priority,
    planning_priority,
)
from zform.runtime.report import (
    ActionRecord,
    AgentReport,
    CpuTime,
    Failover,
    FailoverEvent,
    FaultsReport,
    LatencyMax,
    LauncherReport,
    MessageCounts,
    RecordingReport,
    RuntimeReport,
    SeparationCounters,
    TeamCounts,
    TeamScheduling,
    WorldReport,
    WorldRuntime,
    parse_world_report,
    read_agent_report,
)
from zform.runtime.roundtrip import cpu_seconds
from zform.runtime.security import MONITOR, load_credentials, load_team, transport_settings
from zform.runtime.settings import (
    DEFAULT_AGENT_SETTINGS,
    DEFAULT_WORLD_SETTINGS,
    AgentSettings,
    WorldSettings,
)
from zform.runtime.transport import (
    Inbox,
    PullInbox,
    Transport,
    TransportConfig,
    check_topology,
    free_tcp_ports,
)
from zform.scenario import Scenario

GRACE_S = 3.0
AGENT_EXIT_S = 3.0  # agents leave by themselves this long after the world
# One worker thread per Zenoh runtime pool: five or more processes share two cores here, and
# Zenoh's default (pools sized by the core count) mostly adds context switches (measured at
# N = 4: pose-to-command p99 3.3 -> 2.8 ms). A user's own ZENOH_RUNTIME wins.
PLAN_DECODE_PERIOD_S = 0.1  # the launcher reads robots' roles and slots at 10 Hz
MONITOR_CONNECT_RETRY_MS = (100, 500)  # the launcher's session retries its seed this often
ZENOH_RUNTIME_SMALL = (
    "(rx: (handover: app), acc: (handover: app), net: (handover: app), "
    "app: (worker_threads: 1), tx: (worker_threads: 1))"
)


def child_environment(parent: Mapping[str, str]) -> dict[str, str]:
    """The environment of the launcher's children: the parent's without any ``ZFORM_*``
    variable, with the small Zenoh runtime unless the user set one.

    The launcher alone decides its children's options, by argv: a ``ZFORM_LOSS`` or a
    ``ZFORM_PHYSICS`` in the user's shell would otherwise reach them as their options'
    defaults (the world, the referee, must never see injected faults), and credentials come
    per child, never from a file named in the shell.
    """
    env = {k: v for k, v in parent.items() if not k.startswith("ZFORM_")}
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_SMALL)
    return env


@dataclass(frozen=True)
class Action:
    """Kill (SIGKILL) or stop (SIGSTOP) robot ``robot_id`` (0 = whoever leads) at ``at_s``."""

    kind: str  # "kill" | "stop"
    robot_id: int
    at_s: float

    @classmethod
    def parse(cls, kind: str, text: str) -> Action:
        try:
            rid, at = text.split("@")
            return cls(kind, int(rid), float(at))
        except ValueError as exc:
            raise InvalidParameter(f"--{kind} expects ID@SECONDS, got {text!r}") from exc


@dataclass
class LiveState:
    time: float = 0.0
    alive: tuple[int, ...] = ()
    collisions: int = 0
    near_misses: int = 0
    done: bool = False
    roles: dict[int, str] = field(default_factory=dict)
    slots: dict[int, int] = field(default_factory=dict)
    hosts: set[int] = field(default_factory=set)
    missions: dict[int, int] = field(default_factory=dict)  # robot -> mission version held


class Launcher:
    """Owns the processes of one ``zform up`` run."""

    def __init__(
        self,
        scenario_arg: str,
        scenario: Scenario,
        *,
        agents: int,
        clock: str,
        actions: list[Action],
        workdir: Path | None = None,
        seed: int = 0,
        swarm: str | None = None,
        timeout_s: float | None = None,
        faults: FaultConfig = NO_FAULTS,
        credentials: Path | None = None,
        scoped: bool = False,
        rt_priority: int = 0,
        plan_priority: int | None = None,
        topology: str = "mesh",
        safety: bool | None = None,
        agent_settings: AgentSettings = DEFAULT_AGENT_SETTINGS,
        world_settings: WorldSettings = DEFAULT_WORLD_SETTINGS,
        mcap: Path | None = None,
        live_port: int | None = None,
    ) -> None:
        self.scenario_arg = scenario_arg
        # The flight's recording (zform.recording): a recorder process, a monitor of the team.
        self.mcap = mcap
        self.live_port = live_port
        # The children's behaviour switches, passed on as their options (zform.runtime.settings).
        self.agent_settings = agent_settings
        self.world_settings = world_settings
        self.safety = safety  # the agents' separation layer; None: the scenario's setting
        check_topology(topology)
        # Agents at rt_priority, the world one level above (zform.runtime.realtime); the
        # agents' replans at plan_priority (None: their default, one below rt_priority).
        self.rt_priority = check_priority(rt_priority)
        planning_priority(self.rt_priority, plan_priority)  # refused here, not by N agents
        self.plan_priority = plan_priority
        self.scoped = scoped  # neighbour-scoped plan traffic (zform.team.zones)
        # Injected on the agents' receive side only: the world observes plans as the referee
        # (swaps, slot conflicts) and must see them all. The seed here is the base; each
        # agent draws from seed + robot id (its CLI adds the id).
        self.faults = faults
        self.scenario = scenario
        self.agents = agents
        self.clock = clock
        self.actions = sorted(actions, key=lambda a: a.at_s)
        self.seed = seed
        # Secure profile: the team folder of `zform secure init` (its ACL names the swarm).
        self.team = load_team(credentials) if credentials is not None else None
        if self.team is not None and swarm is not None and swarm != self.team.swarm:
            raise InvalidParameter(f"swarm {swarm!r}: the credentials are for {self.team.swarm!r}")
        if self.team is not None and agents > self.team.agents:
            raise InvalidParameter(f"{agents} agents: the credentials hold {self.team.agents}")
        self.swarm = self.team.swarm if self.team else swarm or f"up-{uuid.uuid4().hex[:8]}"
        # The secure profile is always a star: its router verifies every user (its ACL).
        self.topology = "star" if self.team else topology
        # Without a folder of the caller's, logs and per-process files go to a temporary one,
        # which :meth:`discard_workdir` removes once the caller no longer needs it.
        self.temporary_workdir = workdir is None
        self.workdir = Path(workdir or tempfile.mkdtemp(prefix="zform-up-"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        # The world's port and every agent's listening port, distinct (zform.runtime.transport).
        self.port, *self._agent_ports = free_tcp_ports(1 + agents)
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        # Lockstep may run slower than real time under load: bound generously.
        self.timeout_s = timeout_s or (
            scenario.duration_s * (6.0 if clock == "lockstep" else 2.0) + 60.0
        )
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.live = LiveState()
        self.kills: list[ActionRecord] = []
        self._lock = threading.Lock()
        self.drops = DropCounter()
        self._plan_inboxes: list[PullInbox | Inbox] = []
        self.transport: Transport | None = None
        self.started_wall = time.time()
        self._flight_cpu_s: CpuTime | None = None  # this process's, world start-exit

    # ------------------------------------------------------------------ processes
    def _spawn(self, name: str, spec: FlightSpec | RecorderSpec) -> None:
        log = open(self.workdir / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        env = child_environment(os.environ)
        proc = subprocess.Popen(
            [sys.executable, "-m", "zform", *spec.argv()],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=env,
        )
        log.close()
        self.procs[name] = proc

    def world_spec(self) -> WorldSpec:
        """The world process of this run: the seed endpoint's listener, the router of a star
        (the secure profile's credentials make it one themselves), one priority level above
        the agents."""
        return WorldSpec(
            scenario=self.scenario_arg,
            clock=self.clock,
            endpoint=self.endpoint,
            report=self.workdir / "report.json",
            swarm=self.swarm,
            seed=self.seed,
            credentials=self._credentials("world"),
            mode="router" if self.topology == "star" and not self.team else "peer",
            rt_priority=self._priority(WORLD_PRIORITY_OFFSET),
            settings=self.world_settings,
            # A recording starts with the flight: the clock waits for the recorder too.
            await_recorder=self.recorder_spec() is not None,
        )

    def agent_spec(self, robot_id: int) -> AgentSpec:
        """Robot ``robot_id``'s process: it connects to the world's endpoint; in a star it is a
        client of the world's router and listens on nothing (the secure profile's credentials
        set its mode themselves), in a mesh a peer listening on a port of its own."""
        star = self.topology == "star"  # always, with a team
        port = self._agent_ports[robot_id - 1]
        return AgentSpec(
            scenario=self.scenario_arg,
            robot_id=robot_id,
            clock=self.clock,
            endpoint=self.endpoint,
            stats=self.workdir / f"agent{robot_id}.json",
            swarm=self.swarm,
            seed=self.seed,
            faults=self.faults,
            credentials=self._credentials(f"robot-{robot_id}"),
            scoped=self.scoped,
            safety=self.safety,
            rt_priority=self._priority(0),
            plan_priority=self.plan_priority,
            settings=self.agent_settings,
            mode="client" if star and not self.team else "peer",
            listen=() if star else (f"tcp/127.0.0.1:{port}",),
        )

    def recorder_spec(self) -> RecorderSpec | None:
        """The recorder of this run (None: not recording): a monitor of the team, joined as
        the launcher joins it (a client of the world's router in a star, a peer in a mesh,
        the monitor's credentials in the secure profile)."""
        if self.mcap is None and self.live_port is None:
            return None
        return RecorderSpec(
            scenario=self.scenario_arg,
            endpoint=self.endpoint,
            swarm=self.swarm,
            mode="client" if self.topology == "star" and not self.team else "peer",
            credentials=self._credentials(MONITOR),
            mcap=self.mcap,
            live_port=self.live_port,
            report=self.workdir / "recorder.json",
        )

    def start(self) -> None:
        self.started_wall = time.time()
        self._spawn("world", self.world_spec())
        recorder = self.recorder_spec()
        if recorder is not None:
            self._spawn("recorder", recorder)
        for i in range(1, self.agents + 1):
            self._spawn(f"agent{i}", self.agent_spec(i))
        cfg = TransportConfig(swarm=self.swarm, connect=(self.endpoint,), **self._monitor())
        # The launcher hears every plan too (roles and slots for the table and for
        # --kill-leader-at): the small Zenoh runtime of its children suits it as well (52 ->
        # 36 ms of CPU per second at N = 7). Read when this process's first session opens.
        os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_SMALL)
        self.transport = Transport(cfg)
        # The world may not listen yet: retry the session for a few seconds.
        deadline = time.monotonic() + 10.0
        while True:
            try:
                self.transport.start()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
                self.transport = Transport(cfg)
        t = self.transport
        t.subscribe(keys.world_status(self.swarm), self._on_status)
        # Plans wait in Zenoh's own rings until the loop reads them (no Python callback per
        # plan: transport.PullInbox); only each robot's latest counts, and the ring keeps the
        # newest, two reading periods of the whole team.
        capacity = 2 * self.agents * math.ceil(self.scenario.rates.plan_hz * PLAN_DECODE_PERIOD_S)
        self._plan_inboxes = [
            t.subscribe_pull(keys.plans_all(self.swarm), capacity + self.agents),
            t.subscribe_pull(keys.zone_plans_all(self.swarm), capacity + self.agents),
        ]
        t.watch_presence(keys.presence_all(self.swarm), self._on_presence)

    def _priority(self, offset: int) -> int:
        """The realtime priority of a child ``offset`` levels above the agents (0: none)."""
        return min(self.rt_priority + offset, MAX_PRIORITY) if self.rt_priority else 0

    def _credentials(self, principal: str) -> Path | None:
        return self.team.path_of(principal) if self.team else None

    def _monitor(self) -> dict[str, Any]:
        """The launcher's own session: the team's read-only monitor in the secure profile, a
        client of the world's router in a star (as every agent), a peer in a mesh.

        It opens right after spawning the world, usually before the world listens: as a
        peer it would then join on Zenoh's backoff, up to seconds into the flight, and see
        the clock (and act on --kill) that late. It retries every 0.1-0.5 s instead."""
        retry = {"connect_retry_ms": MONITOR_CONNECT_RETRY_MS}
        if self.team is None:
            return {"mode": "client", **retry} if self.topology == "star" else retry
        return transport_settings(load_credentials(self.team.path_of(MONITOR))) | retry

    def pids(self) -> dict[str, int]:
        return {name: p.pid for name, p in self.procs.items()}

    def stop_all(self) -> None:
        """SIGCONT, SIGTERM, wait, SIGKILL: every started process ends here."""
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + GRACE_S
        try:
            for p in self.procs.values():
                try:
                    p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    p.kill()
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        p.wait(5.0)
        finally:
            if self.transport is not None:
                self.transport.close()

    # ------------------------------------------------------------------ observation
    def _on_status(self, key: str, payload: bytes) -> None:
        st = decode_counted(decode_world_status, payload, None, self.drops)
        if st is None:
            return
        with self._lock:
            self.live.time = st.time
            self.live.alive = st.alive
            self.live.collisions = st.collisions
            self.live.near_misses = st.near_misses
            self.live.done = self.live.done or st.done

    def _decode_plans(self) -> None:
        """Roles and slots from each robot's latest plan received since the last call."""
        # Only the latest of each robot is decoded: the launcher needs roles and slots a few
        # times a second (the table, --kill-leader-at); decoding all N x 40 plans/s cost it a
        # tenth of a core at N = 4, taken from the team it watches.
        raw: dict[int, bytes] = {}
        for inbox in self._plan_inboxes:
            for key, payload in inbox.drain():  # oldest first: the latest wins
                try:
                    rid = keys.parse_robot_id(key)
                except Exception:
                    continue
                if rid > 0:
                    raw[rid] = payload
        for rid, payload in raw.items():
            m = decode_counted(decode_plan, payload, rid, self.drops)
            if m is not None:
                with self._lock:
                    self.live.roles[rid] = m.role
                    self.live.slots[rid] = m.slot
                    self.live.missions[rid] = m.mission

    def _on_presence(self, key: str, present: bool) -> None:
        try:
            role, rid = keys.parse_presence(key)
        except Exception:
            return
        if role == "leader-host":
            with self._lock:
                (self.live.hosts.add if present else self.live.hosts.discard)(rid)

    def leader_process(self) -> int | None:
        """Robot id of the process that holds the leader role now."""
        self._decode_plans()
        with self._lock:
            if self.scenario.leader == "robot":
                leaders = [
                    r
                    for r, role in self.live.roles.items()
                    if role == "leader" and r in self.live.alive
                ]
                return min(leaders) if leaders else None
            return min(self.live.hosts) if self.live.hosts else None

    # ------------------------------------------------------------------ run
    def run(self, on_tick: Any = None) -> dict[str, Any]:
        try:
            self.start()
            cpu_at_start = cpu_seconds()
            start = time.monotonic()
            pending = list(self.actions)
            world = self.procs["world"]
            next_decode = 0.0
            while world.poll() is None:
                if time.monotonic() - start > self.timeout_s:
                    raise TimeoutError(f"the run did not finish within {self.timeout_s:.0f} s")
                with self._lock:
                    now = self.live.time
                while pending and now >= pending[0].at_s:
                    self._act(pending.pop(0), now)
                if time.monotonic() >= next_decode:
                    self._decode_plans()
                    next_decode = time.monotonic() + PLAN_DECODE_PERIOD_S
                if on_tick is not None:
                    on_tick(self)
                time.sleep(0.005)
            self._flight_cpu_s = CpuTime.between(cpu_at_start, cpu_seconds())
            # Agents leave on the world's "done" and write their counters as they close.
            self._wait_agents(AGENT_EXIT_S)
        finally:
            self.stop_all()
        return self.report()

    def discard_workdir(self) -> bool:
        """Remove the work folder if this launcher made it (no ``workdir`` was given).

        Call it after :meth:`run` once the report and the recording have been read: the folder
        of a passing run is of no further use, and every run would otherwise leave one in the
        temporary directory. Keep it after a failed run (its logs say why). Returns True if the
        folder was removed; a folder the caller gave is never touched.
        """
        if not self.temporary_workdir:
            return False
        shutil.rmtree(self.workdir, ignore_errors=True)
        return not self.workdir.exists()

    def _wait_agents(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for name, p in self.procs.items():
            if name.startswith("agent") or name == "recorder":
                try:
                    p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    return

    def _act(self, action: Action, now: float) -> None:
        rid = action.robot_id if action.robot_id > 0 else self.leader_process()
        if rid is None:
            self.kills.append(
                ActionRecord(
                    action=action.kind,
                    robot_id=None,
                    pid=None,
                    at_s=now,
                    wall=None,
                    leader=True,
                    error="no leader found",
                )
            )
            return
        proc = self.procs.get(f"agent{rid}")
        if proc is None or proc.poll() is not None:
            return
        sig = signal.SIGKILL if action.kind == "kill" else signal.SIGSTOP
        wall = time.time()
        os.kill(proc.pid, sig)
        self.kills.append(
            ActionRecord(
                action=action.kind,
                robot_id=rid,
                pid=proc.pid,
                at_s=now,
                wall=wall,
                leader=action.robot_id == 0,
                error=None,
            )
        )

    def report(self) -> dict[str, Any]:
        """The team's report: the world's ``report.json`` (as far as it got, marked partial by
        the world if it was stopped) merged with what the launcher and the agents counted.

        Without a report of the world (it died before writing one) the document holds the
        launcher's counts alone (:class:`~zform.runtime.report.TeamCounts`): it is no run
        report (no trial, no summary), only what is known of the processes."""
        path = self.workdir / "report.json"
        doc: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
        world = parse_world_report(doc).runtime if doc else None
        agents = []
        for i in range(1, self.agents + 1):
            p = self.workdir / f"agent{i}.json"
            if not p.exists() or p.stat().st_mtime < self.started_wall:
                continue  # absent (killed) or left by an earlier run in this folder
            agents.append(read_agent_report(json.loads(p.read_text()), str(p)))
        team = self._team_counts(world, agents)
        if world is None:
            return {"runtime": as_json(team)}
        doc["summary"]["safety_interventions"] = team.separation.interventions
        doc["runtime"] = as_json(RuntimeReport.merge(world, team))
        return doc

    def _team_counts(self, world: WorldRuntime | None, agents: list[AgentReport]) -> TeamCounts:
        w = None if world is None else world.world
        messages = _message_counts([] if w is None else [w], agents)
        return TeamCounts(
            pids=self.pids(),
            topology=self.topology,
            messages=messages,
            deadline_misses=(0 if w is None else w.deadline_misses)
            + sum(a.deadline_misses for a in agents),
            plan_deadline_misses=sum(a.plan_deadline_misses for a in agents),
            commands=sum(a.commands for a in agents),
            agents=tuple(agents),
            separation=_separation_totals([a.separation for a in agents]),
            actions=tuple(self.kills),
            faults=self._faults_report(agents, messages.dropped),
            latency_us=LatencyMax(
                p50_max=max(a.latency_us.p50 for a in agents),
                p99_max=max(a.latency_us.p99 for a in agents),
            )
            if agents
            else None,
            scheduling=TeamScheduling(
                requested=self.rt_priority,
                world=None if w is None else w.scheduling,
                agents=tuple(a.scheduling for a in agents),
            ),
            failovers=self._failovers(() if world is None else world.failover_events),
            # This process's own share of the machine while the team flew (zform up, the
            # benches): it hears every plan, so it is part of the team's CPU budget.
            launcher=None if self._flight_cpu_s is None else LauncherReport(self._flight_cpu_s),
            recording=self._recording(),
        )

    def _recording(self) -> RecordingReport | None:
        """The recorder's report, if it wrote one in this run."""
        path = self.workdir / "recorder.json"
        if not path.exists() or path.stat().st_mtime < self.started_wall:
            return None
        result: RecordingReport = read_as(RecordingReport, json.loads(path.read_text()), str(path))
        return result

    def _faults_report(self, agents: list[AgentReport], dropped: dict[str, int]) -> FaultsReport:
        """What was injected: the configuration and the agents' counts (killed agents wrote
        no counters, so their share is missing)."""
        from zform.runtime.transport import INJECTED_LOSS

        return FaultsReport(
            **self.faults.settings(),
            active=self.faults.active,
            applied_to="agents (receive side)",
            seed_per_agent="seed + robot id",
            injected_loss=dropped.get(INJECTED_LOSS, 0),
            agents_reporting=len(agents),
            delayed=sum(a.faults.delayed for a in agents),
        )

    def _failovers(self, events: tuple[FailoverEvent, ...]) -> tuple[Failover, ...]:
        out = []
        for k in self.kills:
            if k.robot_id is None or k.wall is None:
                continue
            ev = next((e for e in events if e.dead_id == k.robot_id), None)
            if ev is None:
                out.append(Failover(k.action, k.robot_id, None, None, None, None))
                continue
            new_plan = ev.new_plan_wall
            out.append(
                Failover(
                    action=k.action,
                    dead_id=k.robot_id,
                    was_leader=ev.was_leader,
                    new_leader_id=ev.new_leader_id,
                    detected_after_ms=(ev.detected_wall - k.wall) * 1000.0,
                    new_plan_after_ms=(new_plan - k.wall) * 1000.0 if new_plan else None,
                )
            )
        return tuple(out)


def _message_counts(world: list[WorldReport], agents: list[AgentReport]) -> MessageCounts:
    """The messages of the world and the agents, summed by topic (and drops by reason)."""
    totals: dict[str, dict[str, int]] = {"sent": {}, "received": {}, "missed": {}, "dropped": {}}
    for proc in [*agents, *world]:
        for section, counts in totals.items():
            part = getattr(proc, section)
            for k, v in (part if isinstance(part, dict) else asdict(part)).items():
                counts[k] = counts.get(k, 0) + v
    return MessageCounts(**totals)


def _separation_totals(agents: list[SeparationCounters]) -> SeparationCounters:
    """The agents' separation-layer counters over the team: counts summed, maxima of max_*
    (all zero when no agent reported)."""
    kinds = get_type_hints(SeparationCounters)  # int or float, kept as such with no agent
    out: dict[str, Any] = {}
    for f in fields(SeparationCounters):
        values = [getattr(a, f.name) for a in agents]
        total = max([0.0, *values]) if f.name.startswith("max_") else sum(values)
        out[f.name] = kinds[f.name](total)
    return SeparationCounters(**out)
