"""The transport floor harness (zform.tooling.floor): real processes, real Zenoh, counted.

The figures of ``zform bench floor`` are only as good as the traffic behind them: these tests
check that the children exchange the pattern they claim (every frame published and answered at
the configured rates, every plan heard by every other agent), that what is switched off does
not flow, and that no process outlives the run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from zform.errors import InvalidParameter
from zform.tooling.floor import FloorAgent, FloorSpec, FloorWorld, _ticks, measure_floor

DURATION_S = 2.0


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize(("codec", "topology"), [(False, "mesh"), (True, "mesh"), (False, "star")])
def test_full_pattern_flows_at_its_rates(codec: bool, topology: str) -> None:
    n = 3
    r = measure_floor(FloorSpec(robots=n, duration_s=DURATION_S, codec=codec, topology=topology))
    assert r["pattern"] == "poses + commands + plans" and r["codec"] is codec
    assert r["topology"] == topology
    assert r["world_frames"] == round(150 * DURATION_S)
    # Every agent answered (nearly) every frame of the run; lost poses would show here.
    assert r["agent_poses_min"] >= 0.95 * r["world_frames"]
    # 50 Hz commands from each of 3 agents, 40 Hz plans from each, as the world counts them.
    assert r["world_commands_per_s"] == pytest.approx(50 * n, rel=0.1)
    assert r["world_plans_per_s"] == pytest.approx(40 * n, rel=0.1)
    # Each agent hears the other two (its own plans are not delivered back to it).
    assert r["agent_plans_heard_per_s"] == pytest.approx(40 * (n - 1), rel=0.15)
    assert 0 < r["agent_cpu_ms_per_s"] <= r["agent_cpu_max_ms_per_s"]
    assert r["world_cpu_ms_per_s"] > 0 and 0 < r["cpu_share"] < 1
    assert all(_gone(pid) for pid in r["pids"])


def test_switched_off_messages_do_not_flow() -> None:
    r = measure_floor(FloorSpec(robots=2, duration_s=1.0, commands=False, plans=False))
    assert r["pattern"] == "poses"
    assert r["world_commands_per_s"] == 0 and r["world_plans_per_s"] == 0
    assert r["agent_plans_heard_per_s"] == 0
    assert r["agent_poses_min"] >= 0.95 * r["world_frames"]


def test_ticks_split_the_pose_stream_into_the_slower_rates() -> None:
    # 150 poses in a second: 50 command ticks and 40 plan ticks, evenly spread.
    assert sum(_ticks(k, 50.0, 150.0) for k in range(1, 151)) == 50
    assert sum(_ticks(k, 40.0, 150.0) for k in range(1, 151)) == 40
    assert [k for k in range(1, 10) if _ticks(k, 50.0, 150.0)] == [3, 6, 9]


@pytest.mark.parametrize(
    "kw",
    [
        {"robots": 0},
        {"robots": 65},
        {"robots": True},
        {"robots": 2, "duration_s": 0.0},
        {"robots": 2, "duration_s": float("nan")},
        {"robots": 2, "plan_hz": 200.0},
        {"robots": 2, "swarm": "no spaces"},
        {"robots": 2, "topology": "ring"},
    ],
)
def test_bad_specs_are_refused(kw: dict[str, object]) -> None:
    with pytest.raises(InvalidParameter):
        FloorSpec(**kw)  # type: ignore[arg-type]


def test_the_children_are_process_specs_sent_as_json() -> None:
    floor = FloorSpec(robots=2, codec=True, topology="star", plan_hz=20.0)
    seed = "tcp/127.0.0.1:7000"
    world = FloorWorld(floor=floor, swarm="s", mode="router", endpoint=seed, report=Path("w"))
    agent = FloorAgent(
        floor=floor, swarm="s", mode="client", endpoint=seed, robot_id=2, stats=Path("a2")
    )
    assert FloorWorld.from_json(world.to_json()) == world
    assert FloorAgent.from_json(agent.to_json()) == agent
    # Linked as the runtime's processes: the world listens on the seed, the agents connect.
    w, a = world.transport_config(), agent.transport_config()
    assert (w.mode, w.listen, w.connect) == ("router", (seed,), ())
    assert (a.mode, a.listen, a.connect) == ("client", (), (seed,))
    # What the child reads is checked as the parent's own spec is.
    doc = json.loads(agent.to_json())
    doc["floor"]["robots"] = 0
    with pytest.raises(InvalidParameter):
        FloorAgent.from_json(json.dumps(doc))
