"""When the processes' views of who is present disagree.

At the start, the world seeing all N agents is not enough: an agent that had not yet heard
robot 1 when the first frame came would plan without it, and in a virtual-leader team host the
group reference alongside robot 1. Each agent declares ``presence/ready/<id>`` once it has seen
every agent present, and the world starts the clock on those. Real Zenoh sessions on loopback,
real world and agent objects; the peers are plain transports declaring tokens.

In mid-run a view can still disagree for a moment (a lease that lapsed under load): two hosts
then send the same group reference for the same frame, which receivers take once and count
as a duplicate, not as a replayed (hostile) message.
"""

from __future__ import annotations

import threading

import pytest
from testkit import RecordingTransport, offline_agent, wait_for

from zform.runtime import keys
from zform.runtime import messages as m
from zform.runtime.agent_process import AgentProcess
from zform.runtime.transport import Transport, TransportConfig, free_tcp_port
from zform.runtime.world_process import WorldProcess
from zform.scenario_file import load_scenario

SWARM = "startup-test"
ARRIVE_S = 10.0  # a token reaching another session on loopback (generous: noisy CI)
QUIET_S = 1.0  # long enough for a token that should not count to have counted


@pytest.fixture
def port() -> int:
    return free_tcp_port()


def _peer(port: int) -> Transport:
    """A session that stands in for the other processes of the team."""
    return Transport(TransportConfig(swarm=SWARM, connect=(f"tcp/127.0.0.1:{port}",))).start()


def test_the_world_waits_for_every_agent_to_be_ready(port: int) -> None:
    scenario = load_scenario("square-to-line")  # 4 robots
    world = WorldProcess(
        scenario,
        TransportConfig(swarm=SWARM, listen=(f"tcp/127.0.0.1:{port}",)),
        startup_timeout_s=60.0,
    )
    world.start()
    started = threading.Event()
    waiter = threading.Thread(target=lambda: (world.wait_for_agents(), started.set()))
    peer = _peer(port)
    try:
        waiter.start()
        for rid in range(1, 5):
            peer.declare_presence(keys.presence(SWARM, "agent", rid))
        assert wait_for(lambda: len(world._alive) == 4, ARRIVE_S)
        # All present, none ready: no clock yet.
        assert not started.wait(QUIET_S)
        for rid in (1, 2, 3):
            peer.declare_presence(keys.presence(SWARM, "ready", rid))
        peer.declare_presence(keys.presence(SWARM, "ready", 9))  # not a robot of this team
        assert wait_for(lambda: len(world._ready) == 3, ARRIVE_S)
        assert not started.wait(QUIET_S)
        peer.declare_presence(keys.presence(SWARM, "ready", 4))
        assert started.wait(ARRIVE_S)
        start = world.stats.start
        assert start is not None and start.timed_out is False
        assert start.ready == (1, 2, 3, 4)
        assert start.waited_s > 2 * QUIET_S
    finally:
        peer.close()
        world._heartbeat.clear()
        world.startup_timeout_s = 0.0  # a failed assertion must not leave the waiter running
        waiter.join(5.0)
        world.close()


def test_an_agent_is_ready_once_it_has_seen_every_agent(port: int) -> None:
    scenario = load_scenario("square-to-line")
    listener = Transport(
        TransportConfig(swarm=SWARM, listen=(f"tcp/127.0.0.1:{port}",))
    ).start()  # the world's place: the session the agent connects to
    ready: list[str] = []
    listener.watch_presence(
        keys.presence(SWARM, "ready", 2), lambda k, present: ready.append(f"{k}={present}")
    )
    agent = AgentProcess(
        scenario, 2, TransportConfig(swarm=SWARM, connect=(f"tcp/127.0.0.1:{port}",))
    )
    agent.start(connect_timeout_s=ARRIVE_S)
    peer = _peer(port)
    runner = threading.Thread(target=agent.run, kwargs={"max_wall_s": 60.0})
    try:
        runner.start()
        peer.declare_presence(keys.presence(SWARM, "agent", 1))
        peer.declare_presence(keys.presence(SWARM, "agent", 3))
        assert wait_for(lambda: agent._alive >= {1, 3}, ARRIVE_S)
        assert not wait_for(lambda: bool(ready), QUIET_S)  # robot 4 not seen yet
        peer.declare_presence(keys.presence(SWARM, "agent", 4))
        assert wait_for(lambda: ready == [f"{keys.presence(SWARM, 'ready', 2)}=True"], ARRIVE_S)
    finally:
        agent._done.set()
        runner.join(5.0)
        agent.close()
        peer.close()
        listener.close()
    assert not runner.is_alive()


def _offline_agent(robot_id: int) -> tuple[AgentProcess, RecordingTransport]:
    return offline_agent(robot_id, swarm=SWARM, lockstep=True)  # virtual leader, 4 robots


def test_two_hosts_of_one_frame_send_one_group_reference_taken_once() -> None:
    """Robot 2 believes robot 1 gone; both host the virtual leader at the same lockstep frame."""
    one, one_out = _offline_agent(1)
    two, two_out = _offline_agent(2)
    three, _ = _offline_agent(3)
    t = 2.0 + 4 / 150  # a frame time, as every agent gets it from the same mocap message
    one._host_group_reference(t, {1, 2, 3, 4})
    two._host_group_reference(t, {2, 3, 4})
    [(key1, ref1)], [(key2, ref2)] = one_out.puts, two_out.puts
    assert key1 == key2 == keys.plan(SWARM, 0)
    assert ref1 == ref2  # the same bytes: the group reference depends on t only
    # A third robot takes the first copy and counts the second as a duplicate, not a replay.
    three._on_plan(key1, ref1, t)
    three._on_plan(key2, ref2, t)
    assert three._latest[0].t0 == pytest.approx(t)
    assert (three.plan_filter.duplicates, three.drops.get(m.REPLAYED)) == (1, 0)
    # Each host hears the other's copy of what it sent itself.
    one._on_plan(key2, ref2, t)
    assert (one.plan_filter.duplicates, one.drops.get(m.REPLAYED)) == (1, 0)
    # A copy of an older reference is still a replay.
    two._host_group_reference(t + 1 / 40, {2, 3, 4})
    three._on_plan(key2, two_out.puts[-1][1], t + 1 / 40)
    three._on_plan(key1, ref1, t + 1 / 40)
    assert (three.plan_filter.duplicates, three.drops.get(m.REPLAYED)) == (1, 1)
