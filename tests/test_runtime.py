"""Integration tests of the multi-process runtime: real world + agent processes over Zenoh on
loopback, killed (SIGKILL) and stopped (SIGSTOP) mid-flight; assertions on the run report.

Every process is started by :class:`zform.runtime.launcher.Launcher`, bounded in time and
terminated on every exit path; each test checks that none is left behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from short_scenarios import short_study1
from testkit import assert_all_gone, children_of, fifo_granted, run_launcher, wait_for

from zform.records import Report, as_json
from zform.runtime.launcher import Action, Launcher
from zform.runtime.report import RuntimeReport, parse_team_report
from zform.scenario_file import load_scenario
from zform.sim.simulator import run_batch
from zform.vehicle import compiled

pytestmark = pytest.mark.slow

# The failover figures (a SIGKILL of the leader detected within 50 ms, the new leader's first
# plan within 100 ms) are measured over repeated runs by `zform bench failover` (BENCHMARKS.md).
# A single flight here, on a machine other work may saturate, is bounded by what tells the
# mechanism apart: a kill seen through the closed link, at a quarter of the 1 s lease at most
# (a lease expiry could not be that fast), and a new plan within a quarter lease of that.
DETECT_LIMIT_MS = 250.0
NEW_PLAN_LIMIT_MS = 500.0
LEASE_LIMIT_MS = 1000.0  # a stopped peer is declared dead within the lease (<= 1 s)
RECOVERY_LIMIT_S = 3.0  # back within 0.1 m of the shape within 3 s
LOCKSTEP_VS_SIM_M = 0.05

LEADER_SCENARIO = """
name = "leader-short"
robots = 4
duration_s = 9.0
leader = "robot"
initial_assignment = "ordered"
[trajectory]
kind = "waypoints"
mean_speed_mps = 0.3
order = 7
start_s = 0.5
waypoints = [[0.0, 0.0, 1.6, 0.0], [1.5, 0.5, 1.8, 0.0]]
[formation]
range_m = 3.0
[[formation.shapes]]
shape = "v_shape"
params = { spacing = 1.2, angle_rad = 1.4 }
"""

STUDY1_SHORT = short_study1("study1-short", duration_s=8.0)


def fly(
    tmp_path: Path,
    text: str,
    actions: list[Action],
    clock: str = "realtime",
    seed: int = 0,
    rt_priority: int = 0,
    plan_priority: int | None = None,
    topology: str = "mesh",
) -> Report[RuntimeReport]:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    sc = load_scenario(str(path))
    launcher = Launcher(
        str(path),
        sc,
        agents=sc.robots,
        clock=clock,
        actions=actions,
        seed=seed,
        workdir=tmp_path / "run",
        timeout_s=120.0,
        rt_priority=rt_priority,
        plan_priority=plan_priority,
        topology=topology,
    )
    doc, pids = run_launcher(launcher)
    assert doc.get("summary"), f"no report; logs in {tmp_path / 'run'}"
    assert len(set(pids)) == sc.robots + 1  # world + one process per robot, distinct PIDs
    # The whole report reads back through its schema, strictly (zform.runtime.report).
    report = parse_team_report(doc)
    assert report.runtime is not None
    return report


def _runtime(report: Report[RuntimeReport]) -> RuntimeReport:
    assert report.runtime is not None
    return report.runtime


# The star: the world routes, the agents are its clients (zform.runtime.transport.TOPOLOGIES).
@pytest.mark.parametrize("topology", ["mesh", "star"])
def test_sigkill_of_the_leader_fails_over(tmp_path: Path, topology: str) -> None:
    report = fly(tmp_path, LEADER_SCENARIO, [Action("kill", 0, 3.0)], topology=topology)
    rt = _runtime(report)
    assert rt.topology == topology
    assert rt.failovers, f"no failover; the launcher's actions: {rt.actions}"
    (fo,) = rt.failovers
    assert fo.dead_id == 1
    assert fo.new_leader_id == 2  # lowest-id live robot
    assert fo.detected_after_ms is not None and fo.detected_after_ms <= DETECT_LIMIT_MS
    assert fo.new_plan_after_ms is not None and fo.new_plan_after_ms <= NEW_PLAN_LIMIT_MS
    assert report.summary.collisions == 0
    (rec,) = rt.recovery
    assert rec.back_within_0_1m_after_s is not None
    assert rec.back_within_0_1m_after_s <= RECOVERY_LIMIT_S
    assert rt.slot_conflicts == 0


def test_sigkill_of_the_virtual_leader_host_rehosts(tmp_path: Path) -> None:
    report = fly(tmp_path, STUDY1_SHORT, [Action("kill", 0, 0.8)])
    rt = _runtime(report)
    # On time: the launcher joins the world at once, not on Zenoh's reconnect backoff, which
    # let it see the clock (and act) up to seconds late.
    (act,) = rt.actions
    assert act.robot_id == 1 and act.at_s <= 0.8 + 0.15
    (fo,) = rt.failovers
    assert fo.dead_id == 1  # the lowest id hosts the group reference first
    assert fo.new_leader_id == 2
    assert fo.new_plan_after_ms is not None and fo.new_plan_after_ms <= NEW_PLAN_LIMIT_MS
    assert report.summary.collisions == 0


def test_sigstop_peer_declared_dead_within_lease(tmp_path: Path) -> None:
    # Long enough for the failsafe: 0.25 s without commands, 1 s hover, descent at 0.5 m/s.
    report = fly(
        tmp_path,
        LEADER_SCENARIO.replace("duration_s = 9.0", "duration_s = 9.5"),
        [Action("stop", 3, 2.0)],
    )
    rt = _runtime(report)
    (fo,) = rt.failovers
    assert fo.action == "stop" and fo.dead_id == 3
    assert fo.detected_after_ms is not None
    assert fo.detected_after_ms <= LEASE_LIMIT_MS
    # The stopped robot's vehicle fails safe and lands; the others keep flying.
    assert 3 in rt.landed
    assert report.summary.collisions == 0
    # The world saw it go, in order: hover after the command timeout, descent, landing; and
    # no other vehicle's failsafe ever came on.
    events = [(e.robot_id, e.state) for e in rt.failsafe_events]
    assert events == [(3, "hover"), (3, "descend"), (3, "landed")], rt.failsafe_events
    hover = rt.failsafe_events[0]
    timeout = load_scenario(str(tmp_path / "scenario.toml")).control.command_timeout_s
    assert 2.0 + timeout - 0.05 <= hover.t <= 2.0 + timeout + 1.0, hover
    # Seen at the end of the frame in which it came on (frames are 1/150 s).
    assert timeout < hover.since_command_s <= timeout + 0.01, hover


def test_sigkill_of_a_follower_during_a_trade_keeps_a_permutation(tmp_path: Path) -> None:
    # Trades of Study 1 happen about 1-2.5 s into the transition; kill robot 3 in the middle.
    rt = _runtime(fly(tmp_path, STUDY1_SHORT, [Action("kill", 3, 2.2)], seed=3))
    assert rt.slot_conflicts == 0  # never two live robots owning one slot
    assert 3 not in rt.alive


def test_lockstep_matches_the_in_process_simulator(tmp_path: Path) -> None:
    report = fly(tmp_path, STUDY1_SHORT, [], clock="lockstep", seed=5)
    rt = _runtime(report)
    path = tmp_path / "scenario.toml"
    (ref,), _ = run_batch(load_scenario(str(path)), [5])
    s = report.summary
    assert s.collisions == 0 and ref.collisions == 0
    assert s.converged == 1 and ref.converged
    assert abs(s.max_final_shape_error_m - ref.final_shape_error_m) <= LOCKSTEP_VS_SIM_M
    # The report and the recording say what produced them: the same scenario, as flown here.
    from zform.records import scenario_hash

    origin = report.provenance
    assert origin is not None
    assert origin.scenario_sha256 == scenario_hash(load_scenario(str(path)))
    assert origin.seeds == (5,) and "world" in origin.command
    recorded = np.load(tmp_path / "run" / "report.npz")["provenance"]
    assert json.loads(str(recorded)) == as_json(origin)
    assert report.trials[0].seed == 5 and report.partial is False
    assert rt.world.lockstep_timeouts <= 5
    # No recorder listens: the world sends its poses per robot only, no team-wide frame.
    assert rt.world.sent.mocap > 0 and rt.world.sent.mocap_frames == 0
    # What ran where, as the processes report it: the world's compiled physics (numba) when
    # available, and the launcher's own CPU while the team flew (part of the team's budget).
    assert rt.world.physics == ("compiled" if compiled.AVAILABLE else "numpy")
    assert rt.launcher is not None
    assert rt.launcher.cpu_s.user + rt.launcher.cpu_s.system > 0.0
    # Peak memory as each process measured its own (MB; tests/test_roundtrip.py).
    agents_mb = [a.peak_memory_mb for a in rt.agents]
    assert len(agents_mb) == 4 and all(mb > 20.0 for mb in agents_mb)
    assert rt.world.peak_memory_mb > 20.0


def test_realtime_priority_runs_as_reported_and_replans_off_the_control_loop(
    tmp_path: Path,
) -> None:
    # Replans at control priority (--plan-priority 10; the default, one below, is set by the
    # same call: tests/test_realtime.py).
    report = fly(tmp_path, STUDY1_SHORT, [], rt_priority=10, plan_priority=10)
    rt = _runtime(report)
    sched = rt.scheduling
    assert sched.requested == 10
    granted = fifo_granted()
    # The world one level above the agents; each process says what the kernel gave it.
    assert sched.world is not None
    assert sched.world.policy == ("fifo" if granted else "other")
    assert sched.world.priority == (11 if granted else 0)
    assert len(sched.agents) == 4
    for a in rt.agents:
        assert a.scheduling.policy == ("fifo" if granted else "other")
        assert a.scheduling.priority == (10 if granted else 0)
        assert a.scheduling.replan_priority == (10 if granted else 0)
        # Every replan ran on the replan thread and was timed from its pose's arrival.
        assert a.plan_latency_us.samples == a.sent.plan > 0
        assert a.plan_latency_us.p50 > 0
        assert a.latency_us.samples == a.commands > 0
        # The flight's CPU by thread: both loops ran, and the parts add up to no more than
        # the process's own total (read a little later, at close).
        by_thread = a.cpu_s_by_thread
        assert by_thread["replan"] > 0 and by_thread["control"] > 0
        assert sum(by_thread.values()) <= a.cpu_s.user + a.cpu_s.system + 0.05
    assert report.summary.collisions == 0
    # The world timed the same loop from outside (zform.runtime.roundtrip): every command it
    # received answered a frame it published, and each robot's worst round trip contains that
    # agent's own worst pose-to-command time (one clock: CLOCK_MONOTONIC across processes).
    world = rt.world
    rtt = world.round_trip_us
    assert rtt.samples == world.received.command > 0 and rtt.unmatched == 0
    # Only the commands still in flight when the world stopped may be missing: a few per robot,
    # and as many more as its slowest round trip spans at the command rate.
    command_hz = load_scenario(str(tmp_path / "scenario.toml")).rates.command_hz
    assert rtt.max is not None
    in_flight = 4 + math.ceil(rtt.max / 1e6 * command_hz)
    assert rtt.samples >= sum(a.commands for a in rt.agents) - in_flight * len(rt.agents)
    for a in rt.agents:
        assert rtt.worst_per_robot_us[a.robot_id - 1] >= a.latency_us.max
    assert rtt.p50 is not None and rtt.p50 > 0


FLOWN_BEFORE_SIGNAL_S = 2.0


def _flown_s(report: Path) -> float:
    """Simulated time of the world's latest (partial) report, s; 0 before the first."""
    try:
        return float(json.loads(report.read_text())["runtime"]["simulated_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_zform_up_stops_its_whole_team(tmp_path: Path, signum: int) -> None:
    """`zform up` ended by SIGTERM or SIGINT (to it alone) leaves no process of its team."""
    path = tmp_path / "scenario.toml"
    path.write_text(short_study1("study1-long", duration_s=60.0))
    mcap = tmp_path / "flight.mcap"
    cmd = [sys.executable, "-m", "zform", "up", str(path), "--quiet", "--workdir", str(tmp_path)]
    up = subprocess.Popen(
        [*cmd, "--mcap", str(mcap)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    team: list[int] = []
    try:
        # The world, 4 agents and the recorder, flying for a while: the world's partial reports
        # (one a second, from t = 0) say how long, so the recorder has poses to write.
        assert wait_for(lambda: len(children_of(up.pid)) == 6, 60.0, poll_s=0.1)
        team = children_of(up.pid)
        report = tmp_path / "report.json"
        assert wait_for(lambda: _flown_s(report) >= FLOWN_BEFORE_SIGNAL_S, 60.0, poll_s=0.1)
        up.send_signal(signum)
        assert up.wait(30.0) == 128 + signum
        assert_all_gone(team)
        # The recorder finished its file on the way out: a reader finds its summary.
        from mcap.reader import make_reader

        with mcap.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count > 0
    finally:
        for pid in [*team, up.pid]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            up.wait(5.0)
