"""``zform bench runtime``: latency and deadline misses of the multi-process team, and scale.

For N = 4 the Study-1 scenario runs in realtime on the default scheduler and under SCHED_FIFO
(zform.runtime.realtime), alternating; for the scale sweep a generated scenario (N robots on
a ring, hovering, one shape change) runs under SCHED_FIFO at N = 4, 5, 6, ... 10, 12, ...,
at each size once with the replans one priority level below control (the default) and once
at control priority (``--plan-priority``), in turn, until neither keeps the control
deadline-miss rate (as the agents or as the world see it) and the planning one under 1 %.
Each row is one real run of world + N agent processes.
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path
from typing import Any

from zform.errors import InvalidReport
from zform.records import Report
from zform.runtime.launcher import Launcher
from zform.runtime.realtime import PLANNING_PRIORITY_OFFSET, Scheduling
from zform.runtime.report import (
    AgentReport,
    CpuTime,
    RuntimeReport,
    TeamScheduling,
    parse_team_report,
)
from zform.runtime.roundtrip import usable_cpus
from zform.runtime.settings import (
    DEFAULT_AGENT_SETTINGS,
    DEFAULT_WORLD_SETTINGS,
    AgentSettings,
    MocapIntake,
    Physics,
    WorldSettings,
)
from zform.scenario_file import load_scenario
from zform.tooling.bench import BenchOptions
from zform.tooling.steal import stolen_ms_during

MISS_LIMIT = 0.01


def ring_scenario(n: int, duration_s: float = 12.0) -> str:
    """TOML text of an N-robot ring that grows and shrinks (slots stay >= Δ apart)."""
    radius = max(1.2, 1.1 * n / (2.0 * math.pi))
    return f"""
name = "ring-{n}"
description = "scale benchmark: {n} robots on a ring"
robots = {n}
duration_s = {duration_s}
leader = "virtual"
initial_assignment = "ordered"
[trajectory]
kind = "hover"
waypoints = [[0.0, 0.0, 2.0, 0.0]]
[formation]
range_m = 2.5
[[formation.shapes]]
shape = "polygon"
params = {{ radius = {radius:.3f} }}
[[formation.shapes]]
shape = "polygon"
params = {{ radius = {radius * 1.3:.3f} }}
start_s = 2.0
duration_s = 4.0
"""


RT_PRIORITY = 10
"""SCHED_FIFO priority of the agents in the realtime rows (the world runs one above)."""

SCALE_SIZES = (4, 5, 6, 7, 8, 9, 10, 12, 16, 20, 24)


PHYSICS_BASELINE_N = 6
"""Team size of the physics baseline pair (numpy against compiled world physics)."""


def _run(
    scenario_arg: str,
    n: int,
    rt_priority: int,
    plan_priority: int | None = None,
    *,
    agent_settings: AgentSettings = DEFAULT_AGENT_SETTINGS,
    world_settings: WorldSettings = DEFAULT_WORLD_SETTINGS,
) -> dict[str, Any]:
    sc = load_scenario(scenario_arg)
    launcher = Launcher(
        scenario_arg,
        sc,
        agents=n,
        clock="realtime",
        actions=[],
        rt_priority=rt_priority,
        plan_priority=plan_priority,
        agent_settings=agent_settings,
        world_settings=world_settings,
    )
    report, steal_ms = stolen_ms_during(lambda: _run_and_discard(launcher))
    rt = _runtime(report)
    agents = rt.agents
    # Control deadlines: each command sent within one mocap period of its pose's arrival
    # (agents), each mocap frame published on time (world).
    frames = sum(a.commands for a in agents) + rt.world.frames
    misses = rt.deadline_misses
    p50 = max((a.latency_us.p50 for a in agents), default=float("nan"))
    p99 = max((a.latency_us.p99 for a in agents), default=float("nan"))
    plan_p99 = max((a.plan_latency_us.p99 for a in agents), default=float("nan"))
    plans = sum(a.sent.plan for a in agents)
    superseded = sum(a.plans_superseded for a in agents)
    late_plans = rt.plan_deadline_misses
    world = rt.world
    # The whole loop on the world's clock: pose handed to Zenoh -> its command in the world's
    # inbox (zform.runtime.roundtrip); late = more than one mocap period.
    rtt = world.round_trip_us
    sim_s = max(rt.simulated_s, 1e-9)
    agent_cpu = [_cpu_s(a.cpu_s) for a in agents]
    world_cpu = _cpu_s(world.cpu_s)
    launcher_cpu = 0.0 if rt.launcher is None else _cpu_s(rt.launcher.cpu_s)
    s = report.summary
    return {
        "robots": n,
        "scheduling": _scheduling_label(rt.scheduling),
        # What the agents' replan threads ran at, as they report it (0: default scheduler).
        "replan_priority": _replan_priority_label(agents),
        "topology": rt.topology,
        "world_physics": world.physics,
        # Replans staggered by one mocap frame per robot, or all on the 40 Hz ticks.
        "replans": ("staggered" if any(a.replan_phase_s > 0.0 for a in agents) else "aligned"),
        # How the agents took their poses, as they report it (transport.WaitInbox or Inbox).
        "mocap_intake": "/".join(sorted({a.mocap_intake or "?" for a in agents})),
        # The separation check compiled ahead of time with zform, or by numba in each agent.
        "kernels": "/".join(sorted({a.kernels for a in agents})),
        "frames": frames,
        "deadline_misses": misses,
        "miss_rate": misses / max(frames, 1),
        "latency_p50_us": p50,
        "latency_p99_us": p99,
        "plans": plans,
        "plan_deadline_misses": late_plans,
        "plans_superseded": superseded,
        # A superseded replan never went out: it missed its deadline too.
        "plan_miss_rate": (late_plans + superseded) / max(plans + superseded, 1),
        "plan_latency_p99_us": plan_p99,
        "world_rtt_p50_us": rtt.p50,
        "world_rtt_p99_us": rtt.p99,
        "world_late_commands": rtt.late,
        "world_late_rate": rtt.late_rate,
        # CPU of the flight (user + system, all threads) per second of it, and the share of
        # the machine the team took: the budget the scale sweep runs into.
        "agent_cpu_ms_per_s": 1000.0 * sum(agent_cpu) / max(len(agent_cpu), 1) / sim_s,
        "world_cpu_ms_per_s": 1000.0 * world_cpu / sim_s,
        "launcher_cpu_ms_per_s": 1000.0 * launcher_cpu / sim_s,
        "cpu_share": (sum(agent_cpu) + world_cpu + launcher_cpu) / (usable_cpus() * sim_s),
        # Peak resident memory: the largest agent's and the world's, MB.
        "agent_peak_mb": max((a.peak_memory_mb for a in agents), default=None),
        "world_peak_mb": world.peak_memory_mb,
        # The machine's stolen time during the run (zform.tooling.steal): the host's share of
        # any stall the run had.
        "steal_ms": steal_ms,
        "world_stalls": world.stalls.count,
        "collisions": s.collisions,
        "converged": s.converged,
    }


def _runtime(report: Report[RuntimeReport]) -> RuntimeReport:
    """The runtime section of a ``zform up`` report (the launcher always writes one)."""
    if report.runtime is None:
        raise InvalidReport("report.runtime: missing from a zform up report")
    return report.runtime


def _run_and_discard(launcher: Launcher) -> Report[RuntimeReport]:
    """One run, read through its schema; its temporary folder is removed unless the world
    wrote no report (which raises InvalidReport: a run without a report has no figures)."""
    doc = launcher.run()
    _discard_unless(launcher, bool(doc.get("summary")))
    return parse_team_report(doc)


def _discard_unless(launcher: Launcher, fine: bool) -> None:
    """Remove the run's temporary folder if the run went as it should; else keep its logs and
    say where they are."""
    if fine:
        launcher.discard_workdir()
    else:
        print(f"zform bench: logs of that run kept in {launcher.workdir}", file=sys.stderr)


def _meets_failover_targets(r: dict[str, Any]) -> bool:
    """The issue's figures for one leader kill: detected <= 50 ms, new plan <= 100 ms, no
    collision, back within 0.1 m of the shape within 3 s."""
    return bool(
        r["detected_after_ms"] is not None
        and r["detected_after_ms"] <= 50.0
        and r["new_plan_after_ms"] is not None
        and r["new_plan_after_ms"] <= 100.0
        and r["collisions"] == 0
        and r["back_within_0_1m_after_s"] is not None
        and r["back_within_0_1m_after_s"] <= 3.0
    )


def _cpu_s(cpu: CpuTime) -> float:
    return cpu.user + cpu.system


def _realtime(row: dict[str, Any]) -> bool:
    """Both loops keep their deadlines: control (as the agents and as the world see it) and
    the 40 Hz replan, each with fewer than MISS_LIMIT late."""
    world_late = row["world_late_rate"]
    return bool(
        row["miss_rate"] < MISS_LIMIT
        and row["plan_miss_rate"] < MISS_LIMIT
        and world_late is not None
        and world_late < MISS_LIMIT
    )


def _scheduling_label(sched: TeamScheduling) -> str:
    """What the processes really ran under, from their reports (not what was asked for)."""
    procs: list[Scheduling] = [*([] if sched.world is None else [sched.world]), *sched.agents]
    fifo = [p for p in procs if p.policy == "fifo"]
    if not fifo:
        asked = sched.requested
        return "default" if asked == 0 else f"default (SCHED_FIFO {asked} refused)"
    if len(fifo) < len(procs):
        return f"SCHED_FIFO in {len(fifo)} of {len(procs)} processes"
    return f"SCHED_FIFO {min(p.priority for p in fifo)}"


def _replan_priority_label(agents: tuple[AgentReport, ...]) -> str:
    got = sorted({a.scheduling.replan_priority for a in agents})
    return "/".join(str(p) for p in got) if got else "none"


def bench_runtime(pairs: int = 2, sizes: tuple[int, ...] = SCALE_SIZES) -> dict[str, Any]:
    """N = 4 (Study 1) on the default scheduler against SCHED_FIFO, ``pairs`` alternating runs
    each (the baseline in the same run); then the scale sweep (ring scenario, SCHED_FIFO),
    replans below and at control priority in turn, until neither keeps every size so far
    under 1 % of control and planning deadline misses."""
    rows = []
    for _ in range(pairs):
        for prio in (0, RT_PRIORITY):
            rows.append(_run("square-to-line", 4, prio) | {"scenario": "square-to-line"})
    # Replans aligned on the 40 Hz ticks (as `zform sim` and lockstep) against staggered by one
    # mocap frame per robot (realtime's default), default scheduler, in turn.
    for _ in range(pairs):
        for aligned in (True, False):
            settings = AgentSettings(aligned_replans=aligned)
            row = _run("square-to-line", 4, 0, agent_settings=settings)
            rows.append(row | {"scenario": "square-to-line (replan baseline)"})
    # Poses through a Python callback and a condition variable (the earlier intake) against
    # waited for in Zenoh's own ring (transport.WaitInbox), SCHED_FIFO, in turn.
    for _ in range(pairs):
        for callback in (True, False):
            intake = MocapIntake.callback if callback else MocapIntake.ring
            row = _run(
                "square-to-line", 4, RT_PRIORITY, agent_settings=AgentSettings(mocap_intake=intake)
            )
            rows.append(row | {"scenario": "square-to-line (mocap baseline)"})
    largest_ok = 0
    with tempfile.TemporaryDirectory() as tmp:
        # The world's physics, numpy (one call per 1 kHz tick) against the compiled frame
        # kernel, in turn: what the kernel takes off the world's CPU (zform.vehicle.compiled).
        path = Path(tmp) / f"ring-{PHYSICS_BASELINE_N}.toml"
        path.write_text(ring_scenario(PHYSICS_BASELINE_N))
        for numpy_world in (True, False):
            physics = Physics.numpy if numpy_world else Physics.compiled
            row = _run(
                str(path),
                PHYSICS_BASELINE_N,
                RT_PRIORITY,
                world_settings=WorldSettings(physics=physics),
            )
            rows.append(row | {"scenario": f"ring-{PHYSICS_BASELINE_N} (physics baseline)"})
        # Replans one level below control (the default) and at control priority, in turn.
        plan_priorities = (RT_PRIORITY + PLANNING_PRIORITY_OFFSET, RT_PRIORITY)
        largest = dict.fromkeys(plan_priorities, 0)
        passing = set(plan_priorities)  # every size so far in realtime
        for n in sizes:
            path = Path(tmp) / f"ring-{n}.toml"
            path.write_text(ring_scenario(n))
            for plan_priority in plan_priorities:
                row = _run(str(path), n, RT_PRIORITY, plan_priority) | {"scenario": f"ring-{n}"}
                rows.append(row)
                if not _realtime(row):
                    passing.discard(plan_priority)
                elif plan_priority in passing:
                    largest[plan_priority] = n
            if not passing:
                break
        largest_ok = max(largest.values())
    return {
        "rows": rows,
        "largest_realtime_n_under_1pct_misses": largest_ok,
        "largest_n_replans_below_control": largest[plan_priorities[0]],
        "largest_n_replans_at_control": largest[plan_priorities[1]],
    }


def bench_runtime_cli(opts: BenchOptions) -> dict[str, Any]:
    """``zform bench runtime``."""
    return bench_runtime()


FAILOVER_KILL_TIMES_S = (6.0, 9.0)
"""When the bench kills the leader of ``leader-follow``, run after run: holding a shape (6 s),
and in the middle of its first shape change (8-12 s), where the robots next to the falling
vehicle must hold while the others move on."""


def bench_failover(
    runs: int = 20, kill_times_s: tuple[float, ...] = FAILOVER_KILL_TIMES_S
) -> dict[str, Any]:
    """SIGKILL of the leader robot in ``leader-follow``, ``runs`` times on the default scheduler
    and ``runs`` times under SCHED_FIFO (realtime clock), alternating: run i of both uses seed
    i and kills at ``kill_times_s[i % len(kill_times_s)]``, so the two columns fly the same
    missions."""
    from zform.runtime.launcher import Action

    sc = load_scenario("leader-follow")
    rows: list[dict[str, Any]] = []
    for i in range(runs):
        kill_at_s = kill_times_s[i % len(kill_times_s)]
        for prio in (0, RT_PRIORITY):
            launcher = Launcher(
                "leader-follow",
                sc,
                agents=sc.robots,
                clock="realtime",
                actions=[Action("kill", 0, kill_at_s)],
                seed=i,
                rt_priority=prio,
            )
            doc = launcher.run()
            if not doc.get("summary"):
                _discard_unless(launcher, False)  # no report: the logs say why
            report = parse_team_report(doc)
            rt = _runtime(report)
            fo = rt.failovers[0] if rt.failovers else None
            rec = rt.recovery[0] if rt.recovery else None
            rows.append(
                {
                    "run": i,
                    "kill_at_s": kill_at_s,
                    "scheduling": _scheduling_label(rt.scheduling),
                    "new_leader_id": None if fo is None else fo.new_leader_id,
                    "detected_after_ms": None if fo is None else fo.detected_after_ms,
                    "new_plan_after_ms": None if fo is None else fo.new_plan_after_ms,
                    "back_within_0_1m_after_s": (
                        None if rec is None else rec.back_within_0_1m_after_s
                    ),
                    "worst_error_after_kill_m": None if rec is None else rec.worst_error_m,
                    "collisions": report.summary.collisions,
                    "slot_conflicts": rt.slot_conflicts,
                }
            )
            rows[-1]["meets_all_targets"] = _meets_failover_targets(rows[-1])
            # A run that misses a target keeps its logs (the path goes to stderr).
            _discard_unless(launcher, rows[-1]["meets_all_targets"])

    out: dict[str, Any] = {"rows": rows, "runs_per_scheduling": runs}
    for label in dict.fromkeys(r["scheduling"] for r in rows):
        out[f"passed ({label})"] = sum(
            r["meets_all_targets"] for r in rows if r["scheduling"] == label
        )
    return out


def bench_failover_cli(opts: BenchOptions) -> dict[str, Any]:
    """``zform bench failover``: ``--runs`` repeated leader kills."""
    return bench_failover(runs=opts.runs)


SCOPED_SIZES = (4, 8, 16, 32)


def _traffic(path: str, n: int, scoped: bool, duration_s: float) -> dict[str, Any]:
    sc = load_scenario(path)
    # Lockstep with 33 processes on two cores runs well below real time: bound it generously.
    timeout = 120.0 + 20.0 * n * duration_s / 8.0
    report = _run_and_discard(
        Launcher(path, sc, agents=n, clock="lockstep", actions=[], scoped=scoped, timeout_s=timeout)
    )
    rt = _runtime(report)
    agents = rt.agents
    sim_s = rt.simulated_s or duration_s
    plans = [a.received.plan for a in agents]
    cpu = [_cpu_s(a.cpu_s) for a in agents]
    s = report.summary
    return {
        "robots": n,
        "design": "scoped" if scoped else "flat",
        "agents_reporting": len(agents),
        "plans_received_per_agent_per_s": sum(plans) / max(len(plans), 1) / sim_s,
        "max_plans_received_per_agent_per_s": max(plans, default=0) / sim_s,
        "cpu_ms_per_agent_per_simulated_s": 1000.0 * sum(cpu) / max(len(cpu), 1) / sim_s,
        "collisions": s.collisions,
        "converged": s.converged,
    }


def bench_scoped(opts: BenchOptions, duration_s: float = 8.0) -> dict[str, Any]:
    """``zform bench scoped``: flat against neighbour-scoped plan traffic, N = 4..32.

    One lockstep run per (N, design) of the ring scenario (the lockstep clock lets 32 agents
    fly on two cores: each frame waits for every answer, so the figures are per simulated
    second and no deadline pressure distorts them).
    """
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in SCOPED_SIZES:
            path = Path(tmp) / f"ring-{n}.toml"
            path.write_text(ring_scenario(n, duration_s=duration_s))
            flat = _traffic(str(path), n, False, duration_s)
            scoped = _traffic(str(path), n, True, duration_s)
            ratio_msgs = flat["plans_received_per_agent_per_s"] / max(
                scoped["plans_received_per_agent_per_s"], 1e-9
            )
            ratio_cpu = flat["cpu_ms_per_agent_per_simulated_s"] / max(
                scoped["cpu_ms_per_agent_per_simulated_s"], 1e-9
            )
            for r in (flat, scoped):
                r["flat_over_scoped_messages"] = ratio_msgs
                r["flat_over_scoped_cpu"] = ratio_cpu
            rows += [flat, scoped]
    return {"rows": rows}


FLOOR_SIZES = (4, 8, 12, 16)
FLOOR_TEAM_SIZES = (4, 8)


def bench_floor(opts: BenchOptions, duration_s: float = 8.0) -> dict[str, Any]:
    """``zform bench floor``: the team's message pattern with nothing computed, N = 4..16.

    Per N, in turn (zform.tooling.floor): poses only; poses and commands; poses, commands and
    plans as bytes, in a mesh and in a star; the same in a mesh with every message encoded and
    decoded. Baseline in the same run: the full team (world + agents, ring scenario, realtime,
    default scheduler, mesh) at N = 4 and 8, after the floor rows of that N; ``above_floor``
    is its share minus the mesh's bytes-only floor of the same N.
    """
    from zform.tooling.floor import FloorSpec, measure_floor

    del opts
    variants = (  # (commands, plans, codec, topology)
        (False, False, False, "mesh"),
        (True, False, False, "mesh"),
        (True, True, False, "mesh"),
        (True, True, False, "star"),
        (True, True, True, "mesh"),
    )
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in FLOOR_SIZES:
            bytes_only = None
            for commands, plans, codec, topology in variants:
                spec = FloorSpec(
                    n, duration_s, commands=commands, plans=plans, codec=codec, topology=topology
                )
                row = measure_floor(spec)
                row.pop("pids")
                rows.append(row)
                if plans and not codec and topology == "mesh":
                    bytes_only = row
            if n in FLOOR_TEAM_SIZES and bytes_only is not None:
                path = Path(tmp) / f"ring-{n}.toml"
                path.write_text(ring_scenario(n))
                team = _run(str(path), n, 0)
                rows.append(
                    {
                        "robots": n,
                        "pattern": "full team (ring, realtime)",
                        "codec": True,
                        "topology": team["topology"],
                        "world_cpu_ms_per_s": team["world_cpu_ms_per_s"],
                        "agent_cpu_ms_per_s": team["agent_cpu_ms_per_s"],
                        # The team's share includes the launcher's: the floor has none.
                        "cpu_share": team["cpu_share"],
                        "above_floor": team["cpu_share"] - bytes_only["cpu_share"],
                        "miss_rate": team["miss_rate"],
                        "plan_miss_rate": team["plan_miss_rate"],
                    }
                )
    largest = [
        r
        for r in rows
        if r["robots"] == FLOOR_SIZES[-1] and r["pattern"] == "poses + commands + plans"
    ]
    return {"rows": rows} | {
        f"floor_share_n{FLOOR_SIZES[-1]} ({r['topology']}, {'codec' if r['codec'] else 'bytes'})": (
            r["cpu_share"]
        )
        for r in largest
    }


BUDGET_SCENARIO = "square-to-line"
BUDGET_FLIGHT_S = 10.0


def bench_agent(opts: BenchOptions) -> dict[str, Any]:
    """``zform bench agent``: one agent's CPU by part (zform.tooling.agent_budget), beside
    what the message pattern costs an agent process with nothing computed (the floor, N = 4,
    bytes only, mesh) and what a real agent takes in flight (the full team, N = 4, realtime,
    default scheduler), measured one after the other in the same run."""
    from zform.tooling.agent_budget import measure_agent_budget
    from zform.tooling.floor import FloorSpec, measure_floor

    del opts
    budget = measure_agent_budget(BUDGET_SCENARIO, BUDGET_FLIGHT_S)
    robots = budget["robots"]
    floor = measure_floor(FloorSpec(robots, 8.0, commands=True, plans=True, codec=False))
    team = _run(BUDGET_SCENARIO, robots, 0)
    computed = budget["rows"][-1]["ms_per_s"]
    rows = [
        *budget["rows"],
        {
            "part": f"messaging floor (N = {robots}, bytes, mesh)",
            "ms_per_s": floor["agent_cpu_ms_per_s"],
        },
        {
            "part": f"agent in flight (N = {robots}, realtime)",
            "ms_per_s": team["agent_cpu_ms_per_s"],
        },
    ]
    return {
        "rows": rows,
        "scenario": BUDGET_SCENARIO,
        "robots": robots,
        "replan_us_p50": next(r["us_p50"] for r in rows if r["part"] == "replan"),
        "replan_us_p99": next(r["us_p99"] for r in rows if r["part"] == "replan"),
        "virtual_leader_host_us_p50": budget["virtual_leader_host_us_p50"],
        **{k: v for k, v in budget.items() if k.endswith("_loop_us") or k == "plan_bytes"},
        "in_flight_minus_floor_minus_parts_ms_per_s": (
            team["agent_cpu_ms_per_s"] - floor["agent_cpu_ms_per_s"] - computed
        ),
        "in_flight_collisions": team["collisions"],
    }
