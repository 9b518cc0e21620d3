"""Realtime scheduling (zform.runtime.realtime) and the replanning worker (zform.runtime.worker).

The scheduling tests that change a policy run in a child process, so the test process itself
never runs under SCHED_FIFO. Whether this machine grants SCHED_FIFO is found out by trying it
(a child process); the code under test must then report exactly what the kernel did.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from testkit import fifo_granted, offline_agent

from zform.errors import InvalidParameter
from zform.runtime import realtime
from zform.runtime.messages import DropCounter
from zform.runtime.realtime import Scheduling, apply_realtime_priority, check_priority
from zform.runtime.transport import Inbox
from zform.runtime.worker import LatestRequestWorker

CHILD = """
import json, os, threading
from zform.records import as_json
from zform.runtime.realtime import (
    apply_realtime_priority, planning_priority, set_this_thread_priority,
)
got = apply_realtime_priority({prio})
seen = {{}}
def worker(name, priority):
    seen[name + "_policy_before"] = os.sched_getscheduler(0)
    seen[name + "_set_to"] = set_this_thread_priority(got, priority)
    seen[name + "_priority_after"] = os.sched_getparam(0).sched_priority
for name, priority in (("below", planning_priority({prio})), ("equal", {prio})):
    th = threading.Thread(target=worker, args=(name, priority)); th.start(); th.join()
print(json.dumps({{
    "scheduling": as_json(got),
    "main_policy": os.sched_getscheduler(0),
    "main_priority": os.sched_getparam(0).sched_priority,
    "fifo": os.SCHED_FIFO,
    **seen,
}}))
"""


def _child(prio: int) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", CHILD.format(prio=prio)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    result["stderr"] = out.stderr
    return result


@pytest.mark.parametrize("bad", [-1, 99, 1000, 2.5, True, "10", None])
def test_priority_must_be_an_int_in_range(bad: object) -> None:
    with pytest.raises(InvalidParameter):
        check_priority(bad)  # type: ignore[arg-type]


def test_priority_zero_leaves_the_scheduler_alone() -> None:
    before = os.sched_getscheduler(0)
    got = apply_realtime_priority(0)
    assert os.sched_getscheduler(0) == before
    assert got.requested == 0 and got.error is None


def test_a_refused_priority_is_reported_not_raised(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    got = apply_realtime_priority(10)
    assert got == Scheduling(10, "other", 0, got.error)
    assert got.error is not None and "CAP_SYS_NICE" in got.error
    assert "not set" in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="needs Linux scheduling")
def test_the_report_matches_what_the_kernel_granted() -> None:
    child = _child(10)
    sched = child["scheduling"]
    assert isinstance(sched, dict)
    if fifo_granted():
        assert sched == {"requested": 10, "policy": "fifo", "priority": 10, "error": None}
        assert child["main_policy"] == child["fifo"] and child["main_priority"] == 10
        # Threads started afterwards inherit the policy (Zenoh's, the replan thread) ...
        assert child["below_policy_before"] == child["fifo"]
        # ... and the replan thread runs one level below control by default, or at it.
        assert child["below_set_to"] == 9 and child["below_priority_after"] == 9
        assert child["equal_set_to"] == 10 and child["equal_priority_after"] == 10
        assert child["main_priority"] == 10  # the control thread keeps its own
    else:
        assert sched["policy"] == "other" and sched["error"]
        assert child["main_policy"] != child["fifo"]
        assert child["below_set_to"] == 0 and child["equal_set_to"] == 0
        assert "not set" in str(child["stderr"])


@pytest.mark.parametrize(
    ("control", "requested", "expected"),
    [(10, None, 9), (1, None, 1), (10, 10, 10), (10, 1, 1), (0, None, 0), (98, None, 97)],
)
def test_replans_run_one_below_control_unless_asked(
    control: int, requested: int | None, expected: int
) -> None:
    assert realtime.planning_priority(control, requested) == expected


@pytest.mark.parametrize(
    ("control", "requested"),
    [(10, 11), (10, 0), (10, -1), (0, 5), (10, 2.5), (10, True), (99, None)],
)
def test_a_replan_priority_above_control_or_without_it_is_refused(
    control: int, requested: object
) -> None:
    with pytest.raises(InvalidParameter):
        realtime.planning_priority(control, requested)  # type: ignore[arg-type]


def test_the_launcher_runs_the_world_one_level_above_the_agents(tmp_path: Path) -> None:
    from zform.runtime.launcher import Launcher
    from zform.scenario_file import load_scenario

    sc = load_scenario("square-to-line")

    def launcher(name: str, **kw: int) -> Launcher:
        return Launcher(
            "square-to-line",
            sc,
            agents=4,
            clock="realtime",
            actions=[],
            workdir=tmp_path / name,
            **kw,
        )

    def option(argv: list[str], name: str) -> list[str]:
        return argv[argv.index(name) : argv.index(name) + 2] if name in argv else []

    lch = launcher("a", rt_priority=10)
    assert option(lch.world_spec().argv(), "--rt-priority") == ["--rt-priority", "11"]
    assert option(lch.agent_spec(1).argv(), "--rt-priority") == ["--rt-priority", "10"]
    # The agents' own default: one below.
    assert option(lch.agent_spec(1).argv(), "--plan-priority") == []
    assert option(
        launcher("e", rt_priority=10, plan_priority=10).agent_spec(1).argv(), "--plan-priority"
    ) == ["--plan-priority", "10"]
    with pytest.raises(InvalidParameter):  # refused before any process starts
        launcher("f", rt_priority=10, plan_priority=11)
    top = launcher("b", rt_priority=98)
    assert option(top.world_spec().argv(), "--rt-priority") == ["--rt-priority", "98"]
    off = launcher("c")
    assert option(off.world_spec().argv(), "--rt-priority") == []
    with pytest.raises(InvalidParameter):
        launcher("d", rt_priority=-3)


# ----------------------------------------------------------------------------- the worker


def test_worker_runs_the_newest_request_and_counts_the_superseded() -> None:
    seen: list[int] = []
    gate = threading.Event()
    started = threading.Event()

    def work(v: int) -> None:
        started.set()
        gate.wait(5.0)
        seen.append(v)

    w: LatestRequestWorker[int] = LatestRequestWorker(work, name="test")
    try:
        w.request(1)
        assert started.wait(5.0)  # 1 runs (blocked on the gate)
        w.request(2)  # waits ...
        w.request(3)  # ... and is replaced by 3
        assert w.busy
        gate.set()
        assert w.wait_idle(5.0)
        assert seen == [1, 3]
        assert (w.completed, w.superseded) == (2, 1)
        assert not w.busy
    finally:
        w.close()


def test_worker_error_reaches_the_requesting_thread() -> None:
    def work(v: int) -> None:
        raise ValueError(f"bad {v}")

    w: LatestRequestWorker[int] = LatestRequestWorker(work, name="test")
    w.request(7)
    assert w.wait_idle(5.0)  # the failed request is over ...
    with pytest.raises(ValueError, match="bad 7"):  # ... and its error is the caller's
        w.check()
    with pytest.raises(ValueError):
        w.request(8)
    w.close()


def test_worker_close_does_not_hang_and_refuses_new_work() -> None:
    ran = threading.Event()
    w: LatestRequestWorker[int] = LatestRequestWorker(lambda v: ran.set(), name="test")
    w.request(1)
    assert ran.wait(5.0)
    t0 = time.monotonic()
    w.close()
    assert time.monotonic() - t0 < 2.0
    assert not w._thread.is_alive()
    with pytest.raises(RuntimeError):
        w.request(2)


def test_worker_runs_on_start_on_its_own_thread() -> None:
    where: list[str] = []
    w: LatestRequestWorker[int] = LatestRequestWorker(
        lambda v: None, name="named", on_start=lambda: where.append(threading.current_thread().name)
    )
    w.request(1)
    assert w.wait_idle(5.0)
    w.close()
    assert where == ["named"]


# ----------------------------------------------------------------------------- arrival stamps


def test_inbox_stamps_each_sample_on_arrival() -> None:
    box = Inbox(4, DropCounter(), "ring_overflow")
    before = time.perf_counter()
    box._push("k", b"a")
    after = time.perf_counter()
    time.sleep(0.02)  # waiting in the inbox must count: the stamp is the arrival, not the read
    item = box.recv_stamped(1.0)
    assert item is not None
    key, payload, stamp = item
    assert (key, payload) == ("k", b"a")
    assert before <= stamp <= after
    box._push("k", b"b")
    assert box.recv(1.0) == ("k", b"b")
    assert box.recv_stamped(0.01) is None


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs util-linux setpriv")
def test_a_kernel_refusal_is_reported_as_the_default_scheduler() -> None:
    # Without CAP_SYS_NICE (dropped from the bounding set) and no RLIMIT_RTPRIO, the kernel
    # refuses SCHED_FIFO, root or not.
    out = subprocess.run(
        [
            "setpriv",
            "--bounding-set=-sys_nice",
            "--inh-caps=-sys_nice",
            sys.executable,
            "-c",
            CHILD.format(prio=10),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0)),
    )
    # setpriv itself needs CAP_SETPCAP to change the bounding set; where even that is
    # refused (an unprivileged container), the refusal path cannot be staged here.
    if "setpriv:" in out.stderr and out.returncode != 0:
        pytest.skip(f"setpriv cannot drop capabilities here: {out.stderr.strip()}")
    assert out.returncode == 0, out.stderr
    child = json.loads(out.stdout.strip().splitlines()[-1])
    assert child["scheduling"]["policy"] == "other"
    assert "CAP_SYS_NICE" in child["scheduling"]["error"]
    assert child["main_policy"] != child["fifo"]
    assert "not set" in out.stderr


def test_an_agent_checks_its_replan_priority_and_reports_the_one_it_got() -> None:
    from zform.runtime.agent_process import AgentProcess
    from zform.runtime.transport import TransportConfig
    from zform.scenario_file import load_scenario

    sc = load_scenario("square-to-line")
    cfg = TransportConfig(swarm="rt-test", connect=("tcp/127.0.0.1:9",))
    assert AgentProcess(sc, 1, cfg, rt_priority=10).plan_priority == 9
    assert AgentProcess(sc, 1, cfg, rt_priority=10, plan_priority=10).plan_priority == 10
    with pytest.raises(InvalidParameter):
        AgentProcess(sc, 1, cfg, rt_priority=10, plan_priority=11)
    with pytest.raises(InvalidParameter):
        AgentProcess(sc, 1, cfg, plan_priority=9)  # no realtime control to be below
    agent = AgentProcess(sc, 2, cfg)
    agent._set_replan_thread_priority()  # default scheduler: nothing to set, and it says so
    scheduling = agent.report().scheduling
    assert scheduling.policy == "other" and scheduling.replan_priority == 0


def test_replans_at_control_priority_yield_around_the_solve(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Under SCHED_FIFO a replan at control priority lets waiting control loops run before and
    after the solve; below control priority (the default) it has nobody to yield to."""
    from zform.runtime import agent_process

    yields: list[str] = []
    solving: list[bool] = []
    monkeypatch.setattr(agent_process.os, "sched_yield", lambda: yields.append("yield"))
    monkeypatch.setattr(agent_process, "set_this_thread_priority", lambda sched, priority: priority)

    for plan_priority, expected in ((10, ["yield", "solve", "yield"]), (9, ["solve"])):
        agent, _ = offline_agent(2, rt_priority=10, plan_priority=plan_priority)
        agent.stats.scheduling = Scheduling(10, "fifo", 10)
        agent._set_replan_thread_priority()
        solve = agent.core.plan

        def traced(*args: Any, solve: Any = solve, **kw: Any) -> Any:
            yields.append("solve")
            return solve(*args, **kw)

        agent.core.plan = traced  # type: ignore[method-assign]
        yields.clear()
        agent._plan(0.5)
        assert yields == expected, plan_priority
        assert agent.stats.replan_priority == plan_priority
        solving.append(agent._cede_cpu)
    assert solving == [True, False]
    # The default scheduler never yields, whatever was asked.
    agent, _ = offline_agent(3)
    agent._set_replan_thread_priority()
    assert not agent._cede_cpu
