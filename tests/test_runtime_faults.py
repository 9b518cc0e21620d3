"""The team over Zenoh on a slow, lossy network: world and agents as processes on loopback,
faults injected on every agent's receive side, delays in simulated time (lockstep).

Each run is compared with the fault-free run of the same scenario and seed: the separation
layer keeps the robots apart, the team still reaches every shape, and a lost leader is
replaced while the messages are late.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from testkit import run_launcher, team_runtime

from zform.runtime.launcher import Action, Launcher
from zform.runtime.transport import NO_FAULTS, FaultConfig
from zform.scenario_file import load_scenario

pytestmark = pytest.mark.slow

SEPARATION_AIM_M = 0.6  # no robot closer than this (contact is at 0.54 m)
RMS_FACTOR_300MS = 2.0  # the figure issue 15 sets
RMS_FACTOR_200MS_KILL = 2.0  # measured 1.1x (0.020 m) with the leader killed at 200 ms


def _fly(
    tmp_path: Path, scenario: str, faults: FaultConfig, actions: list[Action], tag: str
) -> dict[str, Any]:
    sc = load_scenario(scenario)
    launcher = Launcher(
        scenario,
        sc,
        agents=sc.robots,
        clock="lockstep",
        actions=actions,
        workdir=tmp_path / tag,
        timeout_s=240.0,
        faults=faults,
    )
    doc, _ = run_launcher(launcher)
    assert doc.get("summary"), f"no report; logs in {tmp_path / tag}"
    return doc


def test_study1_at_300_ms_and_10_percent_loss_keeps_apart_and_converges(tmp_path: Path) -> None:
    faults = FaultConfig(loss=0.1, delay_ms=300.0, topics=("plan", "trade"), seed=3)
    doc = _fly(tmp_path, "square-to-line", faults, [], "faulty")
    clean = _fly(tmp_path, "square-to-line", NO_FAULTS, [], "clean")
    s, rt = doc["summary"], team_runtime(doc)
    assert rt.faults.delayed > 1000 and rt.faults.injected_loss > 100
    assert s["collisions"] == 0
    assert s["min_separation_m"] > SEPARATION_AIM_M
    assert s["converged"] == 1  # every shape reached before the next change starts
    # The slot maps resolve the trades at each change's start: none waits for a message.
    assert s["max_swaps"] == 0
    assert s["rms_shape_error_m"] <= RMS_FACTOR_300MS * clean["summary"]["rms_shape_error_m"]
    assert rt.slot_conflicts == 0
    assert clean["summary"]["converged"] == 1 and clean["summary"]["collisions"] == 0


def test_a_lost_leader_is_replaced_while_plans_are_200_ms_late(tmp_path: Path) -> None:
    faults = FaultConfig(delay_ms=200.0, seed=4)
    doc = _fly(tmp_path, "leader-follow", faults, [Action("kill", 0, 6.0)], "faulty")
    clean = _fly(tmp_path, "leader-follow", NO_FAULTS, [Action("kill", 0, 6.0)], "clean")
    s, rt = doc["summary"], team_runtime(doc)
    (fo,) = rt.failovers
    assert fo.was_leader and fo.dead_id == 1 and fo.new_leader_id == 2
    assert s["collisions"] == 0
    assert s["converged"] == 1
    assert s["rms_shape_error_m"] <= RMS_FACTOR_200MS_KILL * clean["summary"]["rms_shape_error_m"]
    assert rt.slot_conflicts == 0
