"""``zform bench agent``'s budget (zform.tooling.agent_budget): a team of real agent processes'
code flown offline, each part of their work timed once, at the rates the scenario gives."""

from __future__ import annotations

import time

import pytest

from zform.runtime.agent_process import AgentProcess
from zform.team.agent_core import AgentBatch
from zform.tooling.agent_budget import PARTS, measure_agent_budget

SECONDS = 2.0


@pytest.fixture(scope="module")
def budget() -> tuple[dict, float]:  # type: ignore[type-arg]
    start = time.perf_counter()
    result = measure_agent_budget("square-to-line", SECONDS)
    return result, time.perf_counter() - start


def test_every_part_is_timed_at_the_agents_rates(budget: tuple[dict, float]) -> None:  # type: ignore[type-arg]
    result, _ = budget
    rows = {r["part"]: r for r in result["rows"]}
    assert list(rows) == [*PARTS, "total"]
    # square-to-line: 150 Hz poses, 50 Hz commands, 40 Hz replans (RatesSpec)
    assert rows["pose decode"]["calls_per_s"] == pytest.approx(150.0)
    assert rows["estimator"]["calls_per_s"] == pytest.approx(150.0)
    assert rows["control law"]["calls_per_s"] == pytest.approx(50.0, rel=0.02)
    assert rows["replan"]["calls_per_s"] == pytest.approx(40.0, rel=0.03)
    assert rows["view"]["calls_per_s"] == rows["replan"]["calls_per_s"]
    # Each robot hears the other three before each replan but its first, and robots 2-4 the
    # group reference that robot 1 hosts: (3 * 4 + 3) plans per 40 Hz tick for 4 robots.
    assert rows["plan intake"]["calls_per_s"] == pytest.approx(15 / 4 * 40.0, rel=0.03)
    assert all(r["ms_per_s"] > 0.0 for r in result["rows"])
    assert result["drops"] == 0
    assert result["plans_received"] >= 3.9 * result["plans_sent"] * 0.95
    assert result["plan_bytes"] > 500  # a real order-10 plan of the flight
    codecs = ("plan_decode_loop_us", "plan_encode_loop_us", "pose_decode_loop_us")
    for codec in (*codecs, "plan_msgpack_unpack_loop_us", "plan_msgpack_pack_loop_us"):
        assert 0.0 < result[codec] < rows["replan"]["us_p50"]
    # Only robot 1 hosts the group reference: its own calls are timed apart.
    assert result["virtual_leader_host_us_p50"] > rows["virtual-leader host"]["us_p50"]


def test_parts_are_exclusive_and_the_agents_are_left_as_they_were(
    budget: tuple[dict, float],  # type: ignore[type-arg]
) -> None:
    result, elapsed = budget
    robot_seconds = result["robots"] * SECONDS
    timed_s = result["rows"][-1]["ms_per_s"] * robot_seconds / 1e3
    # A callee counted in its caller too would add up to more than the time that passed.
    assert 0.3 * elapsed < timed_s < elapsed
    assert AgentBatch.plan.__qualname__ == "AgentBatch.plan"
    assert AgentProcess._on_pose.__qualname__ == "AgentProcess._on_pose"
