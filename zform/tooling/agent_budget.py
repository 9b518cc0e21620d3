"""One agent's CPU by part of its work, on the product's own code (``zform bench agent``).

A team of real :class:`~zform.runtime.agent_process.AgentProcess` objects flies in one process
without Zenoh (zform.tooling.offline), on one thread, at the paper's rates: each mocap frame
every robot gets the pose its plan puts it at (no physics: the parts below are what an agent
computes, whatever its vehicle does), encoded as the world encodes it; every plan a robot
publishes reaches the others' inboxes before their next replan. The agents' own entry points
run (``_on_pose``, which commands and replans as in lockstep), and each part they call is
timed on its own, its callees' time taken out:

- pose decode (``messages.decode_mocap``), estimator (``AgentBatch.on_pose``),
- control law (``AgentBatch.command``), every encode (commands, plans, telemetry),
- plan intake (``AgentProcess._on_plan``: decode, stamp and jump checks),
- view (``wire.build_view``), obstacles (``hazard.unpiloted_obstacles``),
- replan (``AgentBatch.plan``, a batch of one), plan message (``wire.plan_message``),
- virtual-leader host (``_host_group_reference``: the group reference, projected and sent),
- the rest of ``_on_pose`` and ``_plan`` (bookkeeping, telemetry, mission steps).

Per part: calls per second of flight per robot, µs per call (median and p99) and ms per
second, over all robots (the virtual-leader host's calls apart too: only the lowest id hosts;
``encode`` and ``plan message`` count the group reference it sends).

Timed with ``time.perf_counter_ns`` on one thread in a process that does nothing else: the
parts' cost without the machine's other load, the GIL or Zenoh, which the floor
(zform.tooling.floor) and the full team (``zform bench runtime``) measure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from zform.runtime import agent_process, keys
from zform.runtime.agent_process import AgentProcess
from zform.runtime.messages import decode_mocap, decode_plan, encode, encode_mocap
from zform.scenario_file import load_scenario
from zform.team.agent_core import AgentBatch

__all__ = ["PARTS", "measure_agent_budget"]

SWARM = "budget"

PARTS = (
    "pose decode",
    "estimator",
    "control law",
    "encode",
    "plan intake",
    "view",
    "obstacles",
    "replan",
    "plan message",
    "virtual-leader host",
    "rest of the loop",
)
"""The parts of an agent's work, in the order of the budget's rows."""


@dataclass
class _Clock:
    """Exclusive time per part and robot: a part's callees (also timed) are taken out of it.
    ``robot`` is the robot whose work runs now (set by the flight loop)."""

    samples: dict[str, list[tuple[int, int]]] = field(
        default_factory=lambda: {p: [] for p in PARTS}
    )  # (robot, ns) per call
    robot: int = 0
    _stack: list[list[int]] = field(default_factory=list)  # [start, children] per open part

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        frame = [time.perf_counter_ns(), 0]
        self._stack.append(frame)
        try:
            yield
        finally:
            self._stack.pop()
            took = time.perf_counter_ns() - frame[0]
            self.samples[name].append((self.robot, took - frame[1]))
            if self._stack:
                self._stack[-1][1] += took


def _timed(clock: _Clock, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    def run(*args: Any, **kwargs: Any) -> Any:
        with clock.part(name):
            return fn(*args, **kwargs)

    return run


@contextmanager
def _instrumented(clock: _Clock) -> Iterator[None]:
    """Time the parts where the agent calls them (module attributes and methods), and put
    everything back afterwards."""
    patches: list[tuple[Any, str, Any]] = [
        (agent_process, "encode", "encode"),
        (agent_process, "build_view", "view"),
        (agent_process, "unpiloted_obstacles", "obstacles"),
        (agent_process, "plan_message", "plan message"),
        (AgentBatch, "on_pose", "estimator"),
        (AgentBatch, "command", "control law"),
        (AgentBatch, "plan", "replan"),
        (AgentProcess, "_on_plan", "plan intake"),
        (AgentProcess, "_host_group_reference", "virtual-leader host"),
        (AgentProcess, "_on_pose", "rest of the loop"),
    ]
    saved = [(owner, attr, owner.__dict__[attr]) for owner, attr, _ in patches]
    try:
        for owner, attr, name in patches:
            setattr(owner, attr, _timed(clock, name, owner.__dict__[attr]))
        yield
    finally:
        for owner, attr, original in saved:
            setattr(owner, attr, original)


def _pose(agent: AgentProcess, t: float) -> tuple[list[float], list[float]]:
    """Where the robot's current plan puts it at t, level, facing its plan's yaw."""
    coefficients, t0 = agent.core.plan_coefficients[0], float(agent.core.plan_t0[0])
    u = t - t0
    at = coefficients @ (u ** np.arange(coefficients.shape[1]))
    half = 0.5 * float(at[3])
    return at[:3].tolist(), [float(np.cos(half)), 0.0, 0.0, float(np.sin(half))]


def measure_agent_budget(scenario: str = "square-to-line", seconds: float = 10.0) -> dict[str, Any]:
    """Fly ``scenario``'s team for ``seconds`` in one process and return the budget: ``rows``
    (one per part, then the total) and the flight's figures."""
    from zform.tooling.offline import offline_agent

    sc = load_scenario(scenario)
    n = sc.robots
    # Realtime agents (their replans staggered by frame, no lockstep acks), replanning inline:
    # an offline agent has no replan thread.
    team = [offline_agent(r, swarm=SWARM, scenario=sc) for r in range(1, n + 1)]
    plan_keys = {keys.plan(SWARM, r) for r in range(n + 1)}
    for agent, _ in team:
        for other in range(1, n + 1):
            if other != agent.robot_id:
                agent._on_presence(keys.presence(SWARM, "agent", other), True)
    clock = _Clock()
    robot_two_plans = keys.plan(SWARM, 2)  # a plan payload kept for the codecs' timings
    plan_payload = b""
    rates = sc.rates
    frames = int(seconds * rates.mocap_hz)
    with _instrumented(clock):
        for frame in range(frames):
            t = frame / rates.mocap_hz
            for agent, _ in team:
                clock.robot = agent.robot_id
                position, attitude = _pose(agent, t)
                payload = encode_mocap(agent.robot_id, frame, t, position, attitude, frame)
                with clock.part("pose decode"):
                    pose = decode_mocap(payload, agent.robot_id)
                agent._on_pose(t, pose.position, pose.attitude, frame, time.perf_counter())
            for agent, out in team:
                for key, body in out.puts:
                    if key == robot_two_plans:
                        plan_payload = body
                    if key in plan_keys:  # commands and telemetry go to the world: dropped
                        for receiver, inbox in team:
                            if receiver is not agent:
                                inbox.plans.items.append((key, body))
                out.puts.clear()
    robot_seconds = seconds * n
    rows = []
    total = 0.0
    for name in PARTS:
        us = np.array([ns for _, ns in clock.samples[name]], dtype=np.float64) / 1e3
        ms_per_s = float(us.sum()) / 1e3 / robot_seconds
        total += ms_per_s
        rows.append(
            {
                "part": name,
                "calls_per_s": len(us) / robot_seconds,
                "us_p50": float(np.median(us)) if us.size else 0.0,
                "us_p99": float(np.percentile(us, 99)) if us.size else 0.0,
                "ms_per_s": ms_per_s,
            }
        )
    rows.append({"part": "total", "ms_per_s": total})
    stats = [a.stats for a, _ in team]
    codecs = _codec_timings(team[1][0], plan_payload) if plan_payload else {}
    # The host of the group reference is the lowest id: its own calls are the host's extra.
    hosting = [ns / 1e3 for r, ns in clock.samples["virtual-leader host"] if r == 1]
    return {
        "rows": rows,
        "scenario": scenario,
        "robots": n,
        "seconds": seconds,
        "virtual_leader_host_us_p50": float(np.median(hosting)) if hosting else None,
        "virtual_leader_host_us_p99": float(np.percentile(hosting, 99)) if hosting else None,
        "plans_sent": sum(s.plans_sent for s in stats),
        "plans_received": sum(s.plans_received for s in stats),
        "drops": sum(sum(out.drops.snapshot().values()) for _, out in team),
        **codecs,
    }


CODEC_CALLS = 2000  # calls per timing of a codec in a loop
CODEC_REPEATS = 5  # timings; the fastest is kept


def _loop_us(fn: Callable[[], object]) -> float:
    """µs per call of ``fn`` in a hot loop (the fastest of a few timings)."""
    best = math.inf
    for _ in range(CODEC_REPEATS):
        start = time.perf_counter_ns()
        for _ in range(CODEC_CALLS):
            fn()
        best = min(best, (time.perf_counter_ns() - start) / CODEC_CALLS / 1e3)
    return best


def _codec_timings(agent: AgentProcess, plan: bytes) -> dict[str, float]:
    """The codecs on a plan the flight sent and on a pose, each in a hot loop: their floor
    (the budget's rows time them where the agent calls them, caches shared with the rest)."""
    message = decode_plan(plan, agent.robot_id)
    position, attitude = _pose(agent, 1.0)
    pose = encode_mocap(agent.robot_id, 1, 1.0, position, attitude, 1)
    # The same-run baseline: msgpack's own unpack and pack of that plan, to a dict and back,
    # with no check and no array: what any msgpack codec in Python costs at least.
    body = msgpack.unpackb(plan)
    return {
        "plan_bytes": len(plan),
        "plan_decode_loop_us": _loop_us(lambda: decode_plan(plan, agent.robot_id)),
        "plan_encode_loop_us": _loop_us(lambda: encode(message)),
        "plan_msgpack_unpack_loop_us": _loop_us(lambda: msgpack.unpackb(plan)),
        "plan_msgpack_pack_loop_us": _loop_us(lambda: msgpack.packb(body)),
        "pose_decode_loop_us": _loop_us(lambda: decode_mocap(pose, agent.robot_id)),
    }
