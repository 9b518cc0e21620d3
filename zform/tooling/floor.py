"""The transport floor: what the team's message pattern costs when nobody computes anything.

A world and N agents run as separate processes on loopback, peered as ``zform up`` peers them:
the world listens, each agent listens on its own port and connects to the world, gossip
completes the mesh, and the children get the launcher's small Zenoh runtime. They exchange the
team's messages at the paper's rates (Sect. V): a pose per robot at 150 Hz, a command per
robot at 50 Hz, a plan per robot at 40 Hz to every agent and to the world. Each process uses
the intake the real one uses: poses wait in Zenoh's ring (``transport.WaitInbox``), plans are
drained from it (``PullInbox``), the world's commands come through a callback ring.

Nothing else runs: no estimator, no controller, no planner, no physics. With ``codec=False``
the payloads are real messages encoded once, sent as bytes and never decoded; with
``codec=True`` every message is encoded and decoded with :mod:`zform.runtime.messages`, as the
real processes do.

What it answers: the share of the machine that the architecture (one Python process per robot
over Zenoh, at the paper's rates) takes before a robot computes anything. ``zform bench
floor`` runs it beside the full team; the difference is what zform's own code costs.

The children are ``python -m zform.tooling.floor world|agent JSON``, the JSON of a
:class:`FloorWorld` or a :class:`FloorAgent`: process specs of the runtime's own kind
(:class:`zform.runtime.process_spec.ProcessSpec`, the swarm and the Zenoh links, as the
launcher of ``zform up`` sets them) with the run's :class:`FloorSpec` and an output file. The
parent (:func:`measure_floor`) bounds them in time and kills the ones left, by PID.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from zform.errors import InvalidParameter, TransportError
from zform.runtime import keys
from zform.runtime.messages import (
    CommandMessage,
    PlanMessage,
    decode_command,
    decode_mocap,
    decode_plan,
    encode,
    encode_mocap,
)
from zform.runtime.process_spec import ProcessSpec
from zform.runtime.roundtrip import cpu_seconds, usable_cpus
from zform.runtime.transport import Transport, TransportConfig, check_topology, free_tcp_ports
from zform.scenario import RatesSpec

PLAN_ORDER = 10  # the paper's order-10 polynomials: plans carry 4 x 11 coefficients
JOIN_TIMEOUT_S = 20.0  # every agent present at the world within this, or the run fails
SETTLE_S = 0.5  # after the last agent shows up, for gossip to complete the mesh
POSE_SILENCE_S = 0.3  # an agent whose poses stop this long after they started ends
EXIT_MARGIN_S = 30.0  # beyond duration + join: a child still running then is killed
MAX_ROBOTS = 64


@dataclass(frozen=True)
class FloorSpec:
    """One floor run.

    Attributes
    ----------
    robots : agents (each its own process), 1..64
    duration_s : measured flight, s (after every agent joined)
    commands : agents send commands at ``command_hz``
    plans : agents publish plans at ``plan_hz`` and drain everyone's at each of theirs
    codec : encode and decode every message with the real codecs (else bytes only)
    mocap_hz, command_hz, plan_hz : rates, Hz (the paper's by default)
    topology : ``"mesh"``: peers, each agent listening and gossip completing the mesh (as
        ``zform up``); ``"star"``: the world a Zenoh router, the agents its clients (as
        ``zform up --topology star`` and the secure profile), so each message crosses one
        link to the router and is fanned out there
    swarm : Zenoh key scope of the run; None: :func:`measure_floor` draws a fresh one, so
        that two runs on one network never mix
    """

    robots: int
    duration_s: float = 8.0
    commands: bool = True
    plans: bool = True
    codec: bool = False
    mocap_hz: float = RatesSpec.mocap_hz
    command_hz: float = RatesSpec.command_hz
    plan_hz: float = RatesSpec.plan_hz
    topology: str = "mesh"
    swarm: str | None = None

    def __post_init__(self) -> None:
        check_topology(self.topology)
        if isinstance(self.robots, bool) or not isinstance(self.robots, int):
            raise InvalidParameter(f"robots must be an int, got {self.robots!r}")
        if not 1 <= self.robots <= MAX_ROBOTS:
            raise InvalidParameter(f"robots must be in [1, {MAX_ROBOTS}], got {self.robots}")
        for name in ("duration_s", "mocap_hz", "command_hz", "plan_hz"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise InvalidParameter(f"{name} must be a finite number > 0, got {value!r}")
        if self.command_hz > self.mocap_hz or self.plan_hz > self.mocap_hz:
            raise InvalidParameter("command_hz and plan_hz must not exceed mocap_hz")
        if self.swarm is not None:
            keys.validate_swarm(self.swarm)

    @property
    def pattern(self) -> str:
        """Which messages flow, as a label."""
        parts = (
            ["poses"] + (["commands"] if self.commands else []) + (["plans"] if self.plans else [])
        )
        return " + ".join(parts)


def _cpu_s() -> float:
    """User + system CPU of this process so far (all threads), s."""
    return sum(cpu_seconds().values())


def _ticks(k: int, rate_hz: float, base_hz: float) -> bool:
    """Whether the k-th pose (from 1) starts a new period of ``rate_hz`` (poses at base_hz)."""
    return math.floor(k * rate_hz / base_hz) != math.floor((k - 1) * rate_hz / base_hz)


def _plan(robot_id: int, seq: int, t: float) -> PlanMessage:
    """A plan with the size and fields of a real one (order 10, a follower's)."""
    coefficients = np.zeros((4, PLAN_ORDER + 1))
    coefficients[:, 0] = (float(robot_id), 0.0, 2.0, 0.0)
    coefficients[:, 1:] = 1e-3 * np.arange(1, PLAN_ORDER + 1)
    return PlanMessage(
        robot_id=robot_id,
        seq=seq,
        t0=t,
        horizon=1.0,
        coefficients=coefficients,
        position=np.array([float(robot_id), 0.0, 2.0]),
        velocity=np.zeros(3),
        yaw=0.0,
        slot=robot_id - 1,
        shape_point=np.array([float(robot_id), 0.0, 0.0, 0.0]),
        goal_point=np.array([float(robot_id), 0.0, 0.0, 0.0]),
        role="follower",
        trade_phase=0,
        trade_partner=-1,
        trade_epoch=0,
        trade_give=-1,
        trade_take=-1,
    )


def _command(robot_id: int, seq: int, t: float, frame: int) -> CommandMessage:
    return CommandMessage(
        robot_id=robot_id,
        seq=seq,
        time=t,
        thrust_n=5.0,
        attitude=np.array([1.0, 0.0, 0.0, 0.0]),
        angular_velocity=np.zeros(3),
        frame=frame,
    )


def _pose(robot_id: int, seq: int, t: float, frame: int) -> bytes:
    return encode_mocap(robot_id, seq, t, [float(robot_id), 0.0, 2.0], [1.0, 0.0, 0.0, 0.0], frame)


# ----------------------------------------------------------------------------- the children


@dataclass(frozen=True, kw_only=True)
class FloorWorld(ProcessSpec):
    """The floor's world: it listens on ``endpoint`` and writes its counts to ``report``."""

    role: ClassVar[str] = "world"
    floor: FloorSpec
    report: Path


@dataclass(frozen=True, kw_only=True)
class FloorAgent(ProcessSpec):
    """Robot ``robot_id`` of the floor: it connects to ``endpoint`` and writes its counts to
    ``stats``."""

    role: ClassVar[str] = "agent"
    floor: FloorSpec
    robot_id: int
    stats: Path


def run_world(world: FloorWorld) -> None:
    """Publish every robot's pose at mocap rate for ``duration_s``; take commands and plans."""
    spec, swarm = world.floor, world.swarm
    n = spec.robots
    t = Transport(world.transport_config()).start()
    try:
        commands = t.subscribe_ring(keys.commands_all(swarm), capacity=8 * n)
        plans = t.subscribe_pull(keys.plans_all(swarm), capacity=8 * (n + 1))
        present: set[int] = set()

        def on_presence(key: str, here: bool) -> None:
            role, rid = keys.parse_presence(key)
            if role == "agent":
                (present.add if here else present.discard)(rid)

        t.watch_presence(keys.presence_all(swarm), on_presence)
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        while len(present) < n:
            if time.monotonic() > deadline:
                raise TransportError(f"floor world: {len(present)} of {n} agents joined")
            time.sleep(0.05)
        time.sleep(SETTLE_S)
        mocap_keys = [keys.mocap(swarm, i) for i in range(1, n + 1)]
        fixed = [_pose(i, 0, 0.0, 0) for i in range(1, n + 1)]
        frame_dt = 1.0 / spec.mocap_hz
        frames = round(spec.duration_s * spec.mocap_hz)
        got_commands = got_plans = late = 0
        cpu0, start = _cpu_s(), time.monotonic()
        for frame in range(frames):
            for key, payload in commands.drain():
                got_commands += 1
                if spec.codec:
                    decode_command(payload, keys.parse_robot_id(key))
            for key, payload in plans.drain():
                got_plans += 1
                if spec.codec:
                    decode_plan(payload, keys.parse_robot_id(key))
            for i, key in enumerate(mocap_keys):
                payload = (
                    _pose(i + 1, frame + 1, frame * frame_dt, frame) if spec.codec else fixed[i]
                )
                t.put(key, payload)
            wait = start + (frame + 1) * frame_dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -frame_dt:
                late += 1  # more than a whole frame behind: the world's deadline miss
        elapsed = time.monotonic() - start
        cpu = _cpu_s() - cpu0
    finally:
        t.close()
    world.report.write_text(
        json.dumps(
            {
                "cpu_ms_per_s": 1000.0 * cpu / elapsed,
                "frames": frames,
                "late_frames": late,
                "commands_per_s": got_commands / elapsed,
                "plans_per_s": got_plans / elapsed,
                "elapsed_s": elapsed,
            }
        )
    )


def _start_when_listening(cfg: TransportConfig) -> Transport:
    """A client cannot open its session before the router listens: retry until the join bound."""
    deadline = time.monotonic() + JOIN_TIMEOUT_S
    while True:
        try:
            return Transport(cfg).start()
        except TransportError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def run_agent(agent: FloorAgent) -> None:
    """Answer poses with commands and plans at their rates until the poses stop."""
    spec, s, robot_id = agent.floor, agent.swarm, agent.robot_id
    t = _start_when_listening(agent.transport_config())
    try:
        mocap = t.subscribe_wait(keys.mocap(s, robot_id), capacity=8)
        plans = t.subscribe_pull(
            keys.plans_all(s), capacity=8 * (spec.robots + 1), remote_only=True
        )
        command_key, plan_key = keys.command(s, robot_id), keys.plan(s, robot_id)
        t.prepare_publisher(plan_key)
        t.declare_presence(keys.presence(s, "agent", robot_id))
        fixed_command = encode(_command(robot_id, 1, 0.0, 0))
        fixed_plan = encode(_plan(robot_id, 1, 0.0))
        poses = sent_commands = sent_plans = heard = 0
        cpu0 = first = last = 0.0
        deadline = time.monotonic() + JOIN_TIMEOUT_S + spec.duration_s + EXIT_MARGIN_S / 2
        while time.monotonic() < deadline:
            item = mocap.recv_stamped(POSE_SILENCE_S)
            if item is None:
                if poses:
                    break
                continue
            _, payload, _ = item
            if not poses:
                cpu0, first = _cpu_s(), time.monotonic()
            poses += 1
            if spec.codec:
                pose = decode_mocap(payload, robot_id)
                t_pose, frame = pose.time, pose.frame
            else:
                t_pose, frame = 0.0, 0
            if spec.commands and _ticks(poses, spec.command_hz, spec.mocap_hz):
                sent_commands += 1
                cmd = (
                    encode(_command(robot_id, sent_commands, t_pose, frame)) if spec.codec else None
                )
                t.put(command_key, cmd or fixed_command)
            if spec.plans and _ticks(poses, spec.plan_hz, spec.mocap_hz):
                for key, plan_payload in plans.drain():
                    heard += 1
                    if spec.codec:
                        decode_plan(plan_payload, keys.parse_robot_id(key))
                sent_plans += 1
                plan = encode(_plan(robot_id, sent_plans, t_pose)) if spec.codec else None
                t.put(plan_key, plan or fixed_plan)
            last = time.monotonic()
        cpu = _cpu_s() - cpu0
    finally:
        t.close()
    elapsed = max(last - first, 1e-9)
    agent.stats.write_text(
        json.dumps(
            {
                "cpu_ms_per_s": 1000.0 * cpu / elapsed if poses else 0.0,
                "poses": poses,
                "commands": sent_commands,
                "plans_sent": sent_plans,
                "plans_heard_per_s": heard / elapsed,
                "elapsed_s": elapsed,
            }
        )
    )


# ----------------------------------------------------------------------------- the parent


def measure_floor(spec: FloorSpec) -> dict[str, Any]:
    """Run the world and ``spec.robots`` agents as processes; their CPU and message counts.

    Raises
    ------
    TransportError
        If a process fails or outlives its bound (it is killed, by PID, first).
    """
    from zform.runtime.launcher import ZENOH_RUNTIME_SMALL

    swarm = spec.swarm or f"floor-{uuid.uuid4().hex[:8]}"
    star = spec.topology == "star"
    port, *agent_ports = free_tcp_ports(1 + spec.robots)
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ)
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME_SMALL)
    with tempfile.TemporaryDirectory(prefix="zform-floor-") as tmp:
        folder = Path(tmp)

        def spawn(name: str, child: ProcessSpec) -> tuple[str, subprocess.Popen[bytes]]:
            # stderr to a file: a pipe nobody reads while the parent waits on another child
            # would block a chatty child once full.
            with open(folder / f"{name}.log", "wb") as log:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "zform.tooling.floor", child.role, child.to_json()],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=log,
                    start_new_session=True,
                    env=env,
                )
            return name, proc

        # Linked as `zform up` links its team: the world listens on the seed endpoint (a
        # router in a star), each agent connects to it (a client in a star; in a mesh a peer
        # listening on a port of its own).
        world_spec = FloorWorld(
            floor=spec,
            swarm=swarm,
            mode="router" if star else "peer",
            endpoint=endpoint,
            report=folder / "world.json",
        )
        named = [spawn("world", world_spec)]
        for i, listen in enumerate(agent_ports, start=1):
            agent_spec = FloorAgent(
                floor=spec,
                swarm=swarm,
                robot_id=i,
                mode="client" if star else "peer",
                endpoint=endpoint,
                listen=() if star else (f"tcp/127.0.0.1:{listen}",),
                stats=folder / f"a{i}.json",
            )
            named.append(spawn(f"agent{i}", agent_spec))
        bound_s = JOIN_TIMEOUT_S + spec.duration_s + EXIT_MARGIN_S
        deadline = time.monotonic() + bound_s
        try:
            for name, p in named:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
                if p.returncode != 0:
                    err = (folder / f"{name}.log").read_text(errors="replace")[-400:]
                    raise TransportError(f"floor {name} exited {p.returncode}: {err}")
        except subprocess.TimeoutExpired as exc:
            raise TransportError(f"floor run outlived its {bound_s:.0f} s bound") from exc
        finally:
            for _, p in named:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        world = json.loads((folder / "world.json").read_text())
        agents = [
            json.loads((folder / f"a{i}.json").read_text()) for i in range(1, spec.robots + 1)
        ]
    agent_cpu = [a["cpu_ms_per_s"] for a in agents]
    return {
        "robots": spec.robots,
        "pattern": spec.pattern,
        "codec": spec.codec,
        "topology": spec.topology,
        "world_cpu_ms_per_s": world["cpu_ms_per_s"],
        "agent_cpu_ms_per_s": sum(agent_cpu) / len(agent_cpu),
        "agent_cpu_max_ms_per_s": max(agent_cpu),
        "cpu_share": (sum(agent_cpu) + world["cpu_ms_per_s"]) / (1000.0 * usable_cpus()),
        "world_frames": world["frames"],
        "world_late_frames": world["late_frames"],
        "world_commands_per_s": world["commands_per_s"],
        "world_plans_per_s": world["plans_per_s"],
        "agent_plans_heard_per_s": sum(a["plans_heard_per_s"] for a in agents) / len(agents),
        "agent_poses_min": min(a["poses"] for a in agents),
        "pids": [p.pid for _, p in named],
    }


def main(argv: list[str]) -> int:
    """Entry of a child process: ``world JSON`` (a FloorWorld) or ``agent JSON`` (a
    FloorAgent)."""
    role, text = argv
    if role == "world":
        run_world(FloorWorld.from_json(text))
    elif role == "agent":
        run_agent(FloorAgent.from_json(text))
    else:
        raise InvalidParameter(f"unknown floor role {role!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
