"""An agent's intake of its neighbours' plans and of its own poses, without a network: what
it counts when they go missing.

Unscoped agents and the world take their plans from Zenoh's own rings (transport.PullInbox),
which drop their oldest samples without telling. Nothing is lost silently all the same: each
robot numbers its plans 1, 2, 3..., and a receiver counts the gaps (``plans_missed``, the
report's ``messages.missed.plan``). Poses likewise wait in Zenoh's ring (transport.WaitInbox)
and the world numbers its frames: gaps are ``messages.missed.mocap``.
"""

from __future__ import annotations

import time

from testkit import RecordingTransport, offline_agent

from zform.runtime import keys
from zform.runtime.agent_process import AgentProcess
from zform.runtime.messages import encode_mocap
from zform.runtime.report import AgentMissed

SWARM = "intake-test"
NOW_S = 1.2  # the receiver's clock: just after the plans below (stamped 1.0 s on)


def _agent(robot_id: int) -> tuple[AgentProcess, RecordingTransport]:
    return offline_agent(robot_id, swarm=SWARM, lockstep=True)  # virtual leader, 4 robots


def _plans_of(robot_id: int, count: int) -> list[tuple[str, bytes]]:
    """``count`` successive plans of robot ``robot_id`` (sequence numbers 1..count)."""
    sender, out = _agent(robot_id)
    for k in range(count):
        sender._plan(1.0 + k / 40)
    plans = [(key, p) for key, p in out.puts if key == keys.plan(SWARM, robot_id)]
    assert len(plans) == count
    return plans


def test_gaps_in_a_neighbours_plan_sequence_are_counted_as_missed() -> None:
    agent, _ = _agent(2)
    plans = _plans_of(3, 6)
    for i in (0, 1, 4):  # plans 3 and 4 never arrive
        agent._on_plan(*plans[i], NOW_S)
    assert agent.stats.plans_missed == 2
    agent._on_plan(*plans[5], NOW_S)
    assert agent.stats.plans_missed == 2  # 5 -> 6: no gap
    assert agent.stats.plans_received == 4
    # A replay is a drop, not a gap, and moves nothing.
    agent._on_plan(*plans[2], NOW_S)
    assert agent.stats.plans_missed == 2
    assert agent.report().missed == AgentMissed(plan=2, mocap=0)


def test_a_restarted_or_first_heard_robot_is_no_gap() -> None:
    agent, _ = _agent(2)
    first = _plans_of(3, 5)
    agent._on_plan(*first[3], NOW_S)  # first plan heard from robot 3 is its 4th: nothing to compare
    assert agent.stats.plans_missed == 0
    agent._on_presence(keys.presence(SWARM, "agent", 3), True)
    agent._on_presence(keys.presence(SWARM, "agent", 3), False)  # it died...
    again = _plans_of(3, 1)  # ... and restarted: its numbers begin again
    agent._on_plan(*again[0], NOW_S)
    assert agent.stats.plans_missed == 0
    assert agent.stats.plans_received == 2


def test_the_virtual_leaders_time_stamped_sequence_is_no_gap() -> None:
    """The group reference is numbered in simulated milliseconds, not one by one."""
    host, host_out = _agent(1)
    agent, _ = _agent(2)
    for k in range(3):
        host._host_group_reference(1.0 + k / 40, {1, 2, 3, 4})
    refs = [(key, p) for key, p in host_out.puts if key == keys.plan(SWARM, 0)]
    assert len(refs) == 3
    for ref in refs:
        agent._on_plan(*ref, NOW_S)
    assert agent.stats.plans_received == 3
    assert agent.stats.plans_missed == 0


def test_the_agents_replan_decodes_what_its_inbox_holds() -> None:
    agent, rec = _agent(2)
    plans = _plans_of(4, 3)
    rec.plans.items.extend([plans[0], plans[2]])
    agent._plan(1.1)
    assert 4 in agent._latest and agent._latest[4].seq == 3
    assert agent.stats.plans_missed == 1


def test_the_world_counts_the_plans_it_missed_too() -> None:
    import time

    from zform.runtime.transport import TransportConfig
    from zform.runtime.world_process import WorldProcess
    from zform.scenario_file import load_scenario

    world = WorldProcess(load_scenario("square-to-line"), TransportConfig(swarm=SWARM))
    plans = _plans_of(3, 4)
    host, host_out = _agent(1)
    for k in range(2):
        host._host_group_reference(1.0 + k / 40, {1, 2, 3, 4})
    for key, payload in [plans[0], plans[3], *host_out.puts]:
        world._on_plan(key, payload, time.time())
    assert world.stats.plans_received == 4
    assert world.stats.plans_missed == 2  # robot 3's plans 2 and 3; none of the reference's


class _Poses:
    """Stands in for the agent's pose inbox: hands out the given payloads, then says the world
    is done."""

    def __init__(self, agent: AgentProcess, payloads: list[bytes]) -> None:
        self.agent = agent
        self.payloads = payloads

    def recv_stamped(self, timeout_s: float) -> tuple[str, bytes, float] | None:
        if not self.payloads:
            self.agent._done.set()
            return None
        return keys.mocap(SWARM, 2), self.payloads.pop(0), time.perf_counter()


def test_gaps_in_the_pose_sequence_are_counted_as_missed() -> None:
    agent, _ = _agent(2)
    agent._ready_token = object()  # type: ignore[assignment]  # as if the team were ready
    start = agent.core.estimate_position[0].tolist()
    quat = [1.0, 0.0, 0.0, 0.0]
    frames = [1, 2, 5, 6, 6, 9]  # 3-4 and 7-8 never arrive; the second 6 is a replay
    agent._mocap = _Poses(  # type: ignore[assignment]
        agent, [encode_mocap(2, f, f / 150, start, quat, f) for f in frames]
    )
    agent.run(max_wall_s=10.0)
    assert agent.stats.frames == 5
    assert agent.stats.poses_missed == 4
    assert agent.report().missed.mocap == 4
    assert agent.mocap_filter.replayed == 1


def test_forged_plans_are_rejected_and_cannot_silence_their_sender() -> None:
    """Outside the secure profile anyone can publish under robot 3's key; what its stamp or
    its motion betrays is dropped and counted, and a huge sequence number silences nobody."""
    import dataclasses

    import numpy as np

    from zform.runtime import messages as m

    agent, _ = _agent(2)
    plans = _plans_of(3, 8)  # stamped 1.0, 1.025, ... 1.175 s
    real = [m.decode_plan(p, 3) for _, p in plans]
    key = plans[0][0]

    def forged(**fields: object) -> bytes:
        return m.encode(dataclasses.replace(real[1], **fields))  # type: ignore[arg-type]

    agent._on_plan(*plans[0], 1.0)
    agent._on_plan(key, forged(t0=5.0, seq=2), 1.03)  # stamped in the future
    agent._on_plan(key, forged(t0=1.02, seq=10**9), 3.5)  # far in the past
    far = real[1].position + np.array([5.0, 0.0, 0.0])
    agent._on_plan(key, forged(t0=1.025, seq=2, position=far), 1.03)  # a 5 m jump in 25 ms
    assert agent.drops.get(m.FUTURE_STAMP) == 1
    assert agent.drops.get(m.STALE_STAMP) == 1
    assert agent.drops.get(m.IMPOSSIBLE_JUMP) == 1
    # A forged plan that passes every check, with a huge sequence number ...
    agent._on_plan(key, forged(t0=1.03, seq=10**9), 1.04)
    assert agent._latest[3].seq == 10**9
    # ... does not make the real plans that follow look replayed.
    for k in range(2, 8):
        agent._on_plan(*plans[k], 1.2)
    assert agent._latest[3].t0 == real[7].t0 and agent._latest[3].seq == real[7].seq
    assert agent.drops.get(m.REPLAYED) == 0
    assert agent.stats.plans_missed == 0  # the forged number is no gap either
    # A replay of an old real plan is still a replay.
    agent._on_plan(*plans[1], 1.2)
    assert agent.drops.get(m.REPLAYED) == 1
