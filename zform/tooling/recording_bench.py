"""``zform bench recording``: what a recording costs, in CPU and in bytes.

CPU: ``zform up`` of an 8-robot ring (150 Hz mocap) in lockstep, with and without the
recorder, in turn; the CPU of every process of the run (world, agents, launcher, recorder)
per simulated second. Lockstep makes each run the same work whatever the machine does
meanwhile; the pairs alternate so that a slow minute falls on both sides.

Bytes: the in-process simulator records a 16-robot ring flown for 2 minutes (the same
channels as a ``zform up`` recording); the file's size per robot-minute. The ``zform up``
runs' files give the same figure for their team.
"""

from __future__ import annotations

import statistics
import tempfile
from pathlib import Path
from typing import Any

from zform.recording.spec import RecordingSpec
from zform.runtime.launcher import Launcher
from zform.scenario_file import load_scenario
from zform.sim.simulator import run_batch
from zform.tooling.bench import BenchOptions
from zform.tooling.runtime_bench import _cpu_s, _run_and_discard, _runtime, ring_scenario

CPU_ROBOTS = 8
CPU_DURATION_S = 12.0
SIZE_ROBOTS = 16
SIZE_DURATION_S = 120.0
MAX_PAIRS = 5
"""Most off/on pairs one bench runs (each pair is two 12 s flights in lockstep)."""
CPU_TARGET = 0.10  # at most 10 % more CPU with the recorder
SIZE_TARGET_MB = 1.5  # per robot-minute


def _up(scenario: str, n: int, mcap: Path | None) -> dict[str, Any]:
    sc = load_scenario(scenario)
    launcher = Launcher(
        scenario, sc, agents=n, clock="lockstep", actions=[], mcap=mcap, timeout_s=600.0
    )
    report = _run_and_discard(launcher)
    rt = _runtime(report)
    sim_s = max(rt.simulated_s, 1e-9)
    agents = sum(_cpu_s(a.cpu_s) for a in rt.agents)
    world = _cpu_s(rt.world.cpu_s)
    launcher_cpu = 0.0 if rt.launcher is None else _cpu_s(rt.launcher.cpu_s)
    rec = rt.recording
    recorder = 0.0 if rec is None or rec.cpu_s is None else _cpu_s(rec.cpu_s)
    total = agents + world + launcher_cpu + recorder
    row: dict[str, Any] = {
        "recording": "on" if mcap is not None else "off",
        "robots": n,
        "clock": "lockstep",
        "simulated_s": round(sim_s, 3),
        "cpu_ms_per_s_total": 1000.0 * total / sim_s,
        "cpu_ms_per_s_agents": 1000.0 * agents / sim_s,
        "cpu_ms_per_s_world": 1000.0 * world / sim_s,
        "cpu_ms_per_s_launcher": 1000.0 * launcher_cpu / sim_s,
        "cpu_ms_per_s_recorder": 1000.0 * recorder / sim_s,
        "collisions": report.summary.collisions,
    }
    if rec is not None and mcap is not None:
        size = mcap.stat().st_size
        row["poses_heard_pct"] = 100.0 * rec.heard.mocap / max(rt.world.sent.mocap, 1)
        row["mb_per_robot_minute"] = size / 1e6 / (n * sim_s / 60.0)
    return row


def bench_recording(opts: BenchOptions) -> dict[str, Any]:
    """CPU with and without the recorder (``opts.runs`` pairs, at most :data:`MAX_PAIRS`) and
    the size of a 16-robot, 2-minute recording."""
    pairs = max(1, min(opts.runs, MAX_PAIRS))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cpu_path = folder / f"ring-{CPU_ROBOTS}.toml"
        cpu_path.write_text(ring_scenario(CPU_ROBOTS, duration_s=CPU_DURATION_S))
        for k in range(pairs):
            rows.append(_up(str(cpu_path), CPU_ROBOTS, None))
            rows.append(_up(str(cpu_path), CPU_ROBOTS, folder / f"up-{k}.mcap"))
        size_path = folder / f"ring-{SIZE_ROBOTS}.toml"
        size_path.write_text(ring_scenario(SIZE_ROBOTS, duration_s=SIZE_DURATION_S))
        sc = load_scenario(str(size_path))
        mcap = folder / "sim-16.mcap"
        run_batch(sc, [0], mcap=RecordingSpec(mcap_path=mcap))
        size = mcap.stat().st_size
    off = statistics.median(r["cpu_ms_per_s_total"] for r in rows if r["recording"] == "off")
    on = statistics.median(r["cpu_ms_per_s_total"] for r in rows if r["recording"] == "on")
    per_robot_minute = size / 1e6 / (SIZE_ROBOTS * SIZE_DURATION_S / 60.0)
    extra = on / off - 1.0
    totals = [r["cpu_ms_per_s_total"] for r in rows]
    per_pair = [100.0 * (b / a - 1.0) for a, b in zip(totals[0::2], totals[1::2], strict=True)]
    return {
        "rows": rows,
        "cpu_extra_with_recording_pct": 100.0 * extra,
        "cpu_extra_per_pair_pct": [round(x, 1) for x in per_pair],
        "cpu_target_pct": 100.0 * CPU_TARGET,
        "cpu_within_target": extra <= CPU_TARGET,
        "size_16_robots_2_min_mb": size / 1e6,
        "size_mb_per_robot_minute": per_robot_minute,
        "size_target_mb_per_robot_minute": SIZE_TARGET_MB,
        "size_within_target": per_robot_minute <= SIZE_TARGET_MB,
    }
