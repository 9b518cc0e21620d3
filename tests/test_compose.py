"""Compose integration test: a world and 4 agents in containers, faults injected by Docker.

The image comes from ``docker/build-offline.sh`` (no registry needed). Each test run uses its
own Compose project name and Zenoh swarm, so it can run beside a user's swarm, and always tears
down with ``down -v --remove-orphans`` and then checks that nothing labelled with its project
is left behind.

The test is skipped, loudly, only when no Docker engine answers ``docker info``. A failing
image build or a missing Compose binary is a failure, not a skip.

The generator tests at the bottom need neither Docker nor a running process.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from zform.runtime.report import parse_world_report
from zform.tooling.compose_bench import ComposeUnavailable, compose_command

REPO_ROOT = Path(__file__).resolve().parents[1]
DOCKER_DIR = REPO_ROOT / "docker"
COMPOSE_FILE = DOCKER_DIR / "compose.yaml"
BUILD_SCRIPT = DOCKER_DIR / "build-offline.sh"
MAKE_COMPOSE = DOCKER_DIR / "make-compose.py"
IMAGE = "zform:latest"
SCENARIO = "square-to-line"
N_AGENTS = 4
AGENT_SERVICES = tuple(f"agent{k}" for k in range(1, N_AGENTS + 1))
SERVICES = ("world", *AGENT_SERVICES)
# Roles of the fault injection. ASSUMPTION for the lead: agent1 (lowest robot id) is the initial
# leader; replace LEADER_SERVICE by a lookup if the runtime elects otherwise.
LEADER_SERVICE = "agent1"
PAUSED_SERVICE = "agent2"
DISCONNECTED_SERVICE = "agent3"
COMPOSE_LABEL = "com.docker.compose.project"

# Time bounds, s. The cold build (debootstrap + wheel download) took ~3 min on the dev machine;
# a warm one takes seconds.
DOCKER_INFO_TIMEOUT_S = 20.0
BUILD_TIMEOUT_S = 1800.0
COMPOSE_TIMEOUT_S = 180.0
DOCKER_TIMEOUT_S = 60.0
RUNNING_TIMEOUT_S = 60.0
LIVE_TIMEOUT_S = 60.0
PROBE_TIMEOUT_S = 20.0
WORLD_TIMEOUT_S = 600.0
REPORT_TIMEOUT_S = 10.0
POLL_S = 0.5
# Fault schedule, s after every process's liveliness token is up, and how long the pause and
# the disconnection last. square-to-line flies ~14 s (measured): every fault must land inside.
KILL_LEADER_AT_S = 3.0
PAUSE_AT_S = 4.5
PAUSE_FOR_S = 2.0  # past the lease (declared dead) and the failsafe hover: it descends
DISCONNECT_AT_S = 6.0
# The 50 ms / 100 ms failover targets are the runtime's on loopback (tests/test_runtime.py,
# `zform bench failover`); here the measured times are printed and reported, and bounded so
# that the test fails unless the kill was seen through the closed link (well inside the
# 500 ms lease) and the new host spoke within a lease too. Measured on a 2-core host: detection
# 4-31 ms, new plan 22-67 ms (BENCHMARKS.md keeps the runtime figures).
FAILOVER_DETECT_MS = 250.0
FAILOVER_PLAN_MS = 500.0
LEASE_MS = 1000.0
# Verdict expected from the world: exit status 0 = formation task met every check.
WORLD_PASS_EXIT = 0
MIN_FAILOVERS = 1


def run(
    cmd: Sequence[str],
    *,
    timeout: float,
    env: dict[str, str] | None = None,
    check: bool = True,
) -> subprocess.CompletedProcess[str]:
    """Run ``cmd`` with a hard timeout; on ``check`` raise with its output if it fails."""
    proc = subprocess.run(
        list(cmd), capture_output=True, text=True, timeout=timeout, env=env, check=False
    )
    if check and proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd)} exited {proc.returncode}\nstdout:\n{proc.stdout}\n"
            f"stderr:\n{proc.stderr}"
        )
    return proc


PAUSE_ATTEMPTS = 5
"""Tries at freezing a container: the cgroup freezer can give up on a loaded host ("unable to
freeze") and succeed a moment later."""


def pause(container_id: str) -> float:
    """``docker pause`` the container; the wall time of the attempt that froze it."""
    for attempt in range(PAUSE_ATTEMPTS):
        began = time.time()
        proc = run(["docker", "pause", container_id], timeout=DOCKER_TIMEOUT_S, check=False)
        if proc.returncode == 0:
            return began
        if "unable to freeze" not in proc.stderr or attempt == PAUSE_ATTEMPTS - 1:
            raise RuntimeError(
                f"docker pause {container_id} exited {proc.returncode}\n{proc.stderr}"
            )
        time.sleep(0.1)
    raise AssertionError("unreachable")


def wait_until(predicate: Callable[[], bool], *, timeout: float, what: str) -> None:
    """Poll ``predicate`` every POLL_S until it is true; raise TimeoutError naming ``what``."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(POLL_S)


def wait_for_file(path: Path, *, timeout: float) -> Path:
    """Wait until ``path`` exists and is non-empty; return it, or raise TimeoutError."""
    wait_until(
        lambda: path.is_file() and path.stat().st_size > 0, timeout=timeout, what=f"file {path}"
    )
    return path


def inspect_container(container_id: str) -> dict[str, Any]:
    """Return ``docker inspect`` of one container."""
    out = run(["docker", "inspect", container_id], timeout=DOCKER_TIMEOUT_S).stdout
    info: dict[str, Any] = json.loads(out)[0]
    return info


def leftovers(project: str) -> dict[str, list[str]]:
    """Containers, networks and volumes still labelled with Compose project ``project``."""
    label = f"label={COMPOSE_LABEL}={project}"
    queries = {
        "containers": ["docker", "ps", "--all", "--quiet", "--filter", label],
        "networks": ["docker", "network", "ls", "--quiet", "--filter", label],
        "volumes": ["docker", "volume", "ls", "--quiet", "--filter", label],
    }
    return {
        kind: run(cmd, timeout=DOCKER_TIMEOUT_S).stdout.split() for kind, cmd in queries.items()
    }


@dataclass
class ComposeProject:
    """One isolated swarm: a unique Compose project name, Zenoh swarm and output directory."""

    compose: list[str]
    name: str
    swarm: str
    out_dir: Path
    compose_file: Path = COMPOSE_FILE
    extra_env: dict[str, str] = field(default_factory=dict)

    @property
    def env(self) -> dict[str, str]:
        """Environment for Compose: the host's minus any ZFORM_*/COMPOSE_* it carries, plus ours."""
        env = {k: v for k, v in os.environ.items() if not k.startswith(("ZFORM_", "COMPOSE_"))}
        env.update(
            ZFORM_IMAGE=IMAGE,
            ZFORM_SCENARIO=SCENARIO,
            ZFORM_SWARM=self.swarm,
            ZFORM_CLOCK="realtime",
            ZFORM_OUT=str(self.out_dir),
        )
        env.update(self.extra_env)
        return env

    def run_compose(
        self, *args: str, timeout: float = COMPOSE_TIMEOUT_S, check: bool = True
    ) -> subprocess.CompletedProcess[str]:
        """Run ``<compose> -p NAME -f FILE ARGS...``."""
        cmd = [*self.compose, "-p", self.name, "-f", str(self.compose_file), *args]
        return run(cmd, timeout=timeout, env=self.env, check=check)

    def up(self, services: Sequence[str] = SERVICES) -> None:
        """Start ``services`` detached, never building or pulling (the image is local)."""
        self.run_compose("up", "--detach", "--no-build", *services)

    def down(self) -> None:
        """Remove everything of this project: containers, network, volumes, orphans."""
        # A paused container cannot be stopped gracefully; thaw first.
        for container_id in self.container_ids():
            if inspect_container(container_id)["State"].get("Paused"):
                run(["docker", "unpause", container_id], timeout=DOCKER_TIMEOUT_S, check=False)
        self.run_compose("down", "--volumes", "--remove-orphans", "--timeout", "5")

    def logs(self) -> str:
        """Logs of every service, for failure reports."""
        proc = self.run_compose("logs", "--no-color", "--timestamps", check=False)
        return proc.stdout + proc.stderr

    def container_ids(self) -> list[str]:
        """Ids of all containers of this project, running or not."""
        cmd = ["docker", "ps", "--all", "--quiet", "--filter", f"label={COMPOSE_LABEL}={self.name}"]
        return run(cmd, timeout=DOCKER_TIMEOUT_S).stdout.split()

    def container_id(self, service: str) -> str:
        """Id of the single container of ``service``; raise LookupError if not exactly one."""
        cmd = [
            "docker", "ps", "--all", "--quiet",
            "--filter", f"label={COMPOSE_LABEL}={self.name}",
            "--filter", f"label=com.docker.compose.service={service}",
        ]  # fmt: skip
        ids = run(cmd, timeout=DOCKER_TIMEOUT_S).stdout.split()
        if len(ids) != 1:
            raise LookupError(f"service {service!r} of {self.name}: containers {ids}")
        return ids[0]

    def network_id(self) -> str:
        """Id of the project's private network (the compose file declares exactly one)."""
        label = f"label={COMPOSE_LABEL}={self.name}"
        cmd = ["docker", "network", "ls", "--quiet", "--filter", label]
        ids = run(cmd, timeout=DOCKER_TIMEOUT_S).stdout.split()
        if len(ids) != 1:
            raise LookupError(f"networks of {self.name}: {ids}")
        return ids[0]

    def state(self, service: str) -> dict[str, Any]:
        """``State`` block of ``docker inspect`` for ``service``."""
        state: dict[str, Any] = inspect_container(self.container_id(service))["State"]
        return state

    def is_live(self, service: str) -> bool:
        """Run the image's health probe in ``service`` now (Docker's own runs only every 10 s)."""
        cmd = ["docker", "exec", self.container_id(service), "/opt/zform/bin/zform-healthcheck"]
        try:
            return run(cmd, timeout=PROBE_TIMEOUT_S, check=False).returncode == 0
        except subprocess.TimeoutExpired:
            return False

    def wait_all(self, services: Sequence[str], *, status: str, timeout: float) -> None:
        """Wait until every service is ``"running"``, ``"live"`` (probe) or ``"healthy"``.

        Fails at once, with the logs, if a container exits meanwhile.
        """

        def ready() -> bool:
            states = {s: self.state(s) for s in services}
            dead = {s: st["ExitCode"] for s, st in states.items() if st["Status"] == "exited"}
            if dead:
                raise AssertionError(f"containers exited early {dead}:\n{self.logs()}")
            if status == "running":
                return all(st["Running"] for st in states.values())
            if status == "live":
                return all(self.is_live(s) for s in services)
            return all(st.get("Health", {}).get("Status") == status for st in states.values())

        wait_until(ready, timeout=timeout, what=f"{list(services)} {status}")

    def wait_exit(self, service: str, *, timeout: float) -> int:
        """Block until ``service``'s container exits; return its exit status."""
        out = run(["docker", "wait", self.container_id(service)], timeout=timeout).stdout
        return int(out.strip())


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def docker_engine() -> None:
    """Skip, loudly, if and only if no Docker engine answers ``docker info``."""
    reason = None
    if shutil.which("docker") is None:
        reason = "the `docker` client is not installed"
    else:
        try:
            proc = run(["docker", "info"], timeout=DOCKER_INFO_TIMEOUT_S, check=False)
            if proc.returncode != 0:
                reason = f"`docker info` exited {proc.returncode}: {proc.stderr.strip()[-300:]}"
        except subprocess.TimeoutExpired:
            reason = f"`docker info` did not answer within {DOCKER_INFO_TIMEOUT_S:.0f} s"
    if reason is not None:
        message = f"NO DOCKER ENGINE -- COMPOSE INTEGRATION TEST NOT RUN: {reason}"
        warnings.warn(message, UserWarning, stacklevel=1)
        print(f"\n*** {message} ***", file=sys.stderr)
        pytest.skip(message)


@pytest.fixture(scope="session")
def zform_image(docker_engine: None) -> str:
    """Build ``zform:latest`` with docker/build-offline.sh (cached; seconds when warm)."""
    env = {**os.environ, "ZFORM_IMAGE": IMAGE}
    try:
        proc = run([str(BUILD_SCRIPT)], timeout=BUILD_TIMEOUT_S, env=env, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail(f"docker/build-offline.sh took more than {BUILD_TIMEOUT_S:.0f} s")
    if proc.returncode != 0:
        pytest.fail(f"docker/build-offline.sh failed ({proc.returncode}):\n{proc.stderr[-4000:]}")
    return IMAGE


@pytest.fixture
def compose_project(zform_image: str, tmp_path: Path) -> Iterator[ComposeProject]:
    """A fresh project; always torn down, then checked to leave nothing behind."""
    try:
        compose = compose_command()
    except ComposeUnavailable as exc:
        pytest.fail(str(exc))
    token = uuid.uuid4().hex[:10]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    # The container runs as uid 10001; let it write the report into this host directory.
    out_dir.chmod(0o777)
    project = ComposeProject(
        compose=compose, name=f"zform-test-{token}", swarm=f"zform-test-{token}", out_dir=out_dir
    )
    try:
        yield project
    finally:
        try:
            project.down()
        finally:
            left = leftovers(project.name)
            assert not any(left.values()), f"project {project.name} left behind {left}"


# ----------------------------------------------------------------------------- tests


@pytest.mark.docker
@pytest.mark.slow
def test_swarm_survives_kill_pause_disconnect(compose_project: ComposeProject) -> None:
    """World + 4 agents; kill the leader, pause a follower, cut one off; no collision."""
    project = compose_project
    project.up(SERVICES)
    project.wait_all(SERVICES, status="running", timeout=RUNNING_TIMEOUT_S)
    project.wait_all(SERVICES, status="live", timeout=LIVE_TIMEOUT_S)
    t0 = time.monotonic()

    def at(offset_s: float) -> None:
        time.sleep(max(0.0, t0 + offset_s - time.monotonic()))

    at(KILL_LEADER_AT_S)
    leader = project.container_id(LEADER_SERVICE)
    run(["docker", "kill", leader], timeout=DOCKER_TIMEOUT_S)
    # The moment the container died, by the engine's clock (the host's): the docker CLI's
    # own latency is not the runtime's.
    kill_wall = _epoch(inspect_container(leader)["State"]["FinishedAt"])

    at(PAUSE_AT_S)
    paused = project.container_id(PAUSED_SERVICE)
    pause_wall = pause(paused)
    at(PAUSE_AT_S + PAUSE_FOR_S)
    run(["docker", "unpause", paused], timeout=DOCKER_TIMEOUT_S)

    at(DISCONNECT_AT_S)
    network = project.network_id()
    cut = project.container_id(DISCONNECTED_SERVICE)
    run(["docker", "network", "disconnect", network, cut], timeout=DOCKER_TIMEOUT_S)
    # Not reconnected: the cut-off robot must fail safe (hover, descend, land) on its own.

    verdict = project.wait_exit("world", timeout=WORLD_TIMEOUT_S)
    report_path = wait_for_file(project.out_dir / "report.json", timeout=REPORT_TIMEOUT_S)
    doc = json.loads(report_path.read_text())
    logs = project.logs()
    (project.out_dir / "compose.log").write_text(logs)
    report = parse_world_report(doc)  # strictly, through the world's schema
    runtime = report.runtime
    assert runtime is not None
    events = {e.dead_id: e for e in runtime.failover_events}
    print(
        "compose report:",
        json.dumps(
            {"summary": doc["summary"], "events": doc["runtime"]["failover_events"],
             "failsafe": doc["runtime"]["failsafe_events"], "landed": runtime.landed},
            indent=1,
        ),
    )  # fmt: skip
    # What the processes said (failsafe changes, peers lost, slow frames): the story of a
    # failure, in the test's output rather than in a temporary directory.
    print("process logs:", *_log_lines(logs), sep="\n  ")
    assert report.summary.collisions == 0, logs
    assert report.partial is False
    # docker kill of the leader (the host of the virtual leader): detected and re-hosted.
    lead = events[1]
    assert lead.was_leader and lead.new_leader_id == 2, events
    assert lead.new_plan_wall is not None, events
    detected_ms = (lead.detected_wall - kill_wall) * 1000.0
    new_plan_ms = (lead.new_plan_wall - kill_wall) * 1000.0
    print(f"leader kill: detected after {detected_ms:.0f} ms, new plan after {new_plan_ms:.0f} ms")
    assert detected_ms <= FAILOVER_DETECT_MS and new_plan_ms <= FAILOVER_PLAN_MS, events
    # docker pause of a follower: declared dead within the lease.
    paused_ev = events[2]
    assert (paused_ev.detected_wall - pause_wall) * 1000.0 <= LEASE_MS, events
    # docker network disconnect: the robot fails safe and lands; the others keep flying.
    assert 3 in events, events
    # Robots 2 (paused past its failsafe hover) and 3 (cut off) are in their failsafe
    # (hover, descent or landed); robot 4 was never touched and still flies on commands.
    assert {2, 3} <= set(runtime.failsafe), runtime
    assert 4 in runtime.alive and 4 not in runtime.failsafe, runtime
    assert all(e.robot_id != 4 for e in runtime.failsafe_events), runtime.failsafe_events
    assert project.state(LEADER_SERVICE)["ExitCode"] == 137  # SIGKILL: the fault really happened
    assert runtime.slot_conflicts == 0
    # The exit status is the report's verdict. Robots near the failing ones hold until those
    # have landed, so the last shape may not be reached within this short mission.
    s = report.summary
    expected = WORLD_PASS_EXIT if s.converged == s.trials else 1
    assert verdict == expected, logs


@pytest.mark.docker
@pytest.mark.slow
def test_secure_profile_flies_in_compose(compose_project: ComposeProject, tmp_path: Path) -> None:
    """The compose team in the secure profile (user/password + ACL, world as the verifying
    router): every process authenticates with its own file and the team flies its scenario."""
    project = compose_project
    team = tmp_path / "team"
    run(
        [sys.executable, "-m", "zform", "secure", "init", str(team), "--swarm", project.swarm,
         "--agents", str(N_AGENTS)],
        timeout=DOCKER_TIMEOUT_S,
    )  # fmt: skip
    # The credentials are 0600 and ours: the containers run as us (the generator's ZFORM_RUN_AS).
    project.extra_env["ZFORM_RUN_AS"] = f"{os.getuid()}:{os.getgid()}"
    compose_file = tmp_path / "compose.secure.yaml"
    compose_file.write_text(_make_compose(str(N_AGENTS), "--credentials", str(team)))
    project.compose_file = compose_file
    project.up(SERVICES)
    verdict = project.wait_exit("world", timeout=WORLD_TIMEOUT_S)
    report_path = wait_for_file(project.out_dir / "report.json", timeout=REPORT_TIMEOUT_S)
    report = parse_world_report(json.loads(report_path.read_text()))
    logs = project.logs()
    assert report.partial is False and report.runtime is not None, logs
    assert report.summary.collisions == 0, logs
    assert sorted(report.runtime.alive) == [1, 2, 3, 4], logs  # all four logged in
    start = report.runtime.world.start  # on the ready tokens the ACL lets through
    assert start is not None and start.timed_out is False and start.ready == (1, 2, 3, 4), logs
    s = report.summary
    assert verdict == (WORLD_PASS_EXIT if s.converged == s.trials else 1), logs


def _log_lines(logs: str) -> list[str]:
    """The processes' own lines of a compose log in time order, without the world's final
    report."""
    kept = []
    for line in logs.splitlines():
        service, sep, rest = line.partition("|")
        stamp, _, text = rest.strip().partition(" ")  # the engine's RFC 3339 timestamp first
        if sep and text.startswith(("world:", "agent ")):
            kept.append((stamp, f"{service.strip()} {text}"))
    return [text for _, text in sorted(kept)]


def _epoch(rfc3339: str) -> float:
    """Docker's RFC 3339 timestamp (nanoseconds, 'Z') as seconds since the epoch."""
    from datetime import datetime

    head, _, frac = rfc3339.rstrip("Z").partition(".")
    return datetime.fromisoformat(head + "+00:00").timestamp() + float("0." + (frac or "0"))


def _make_compose(*args: str) -> str:
    return run([sys.executable, str(MAKE_COMPOSE), *args], timeout=DOCKER_TIMEOUT_S).stdout


def test_compose_file_is_generator_output() -> None:
    """docker/compose.yaml is exactly ``make-compose.py 4`` (edit the generator, not the file)."""
    assert COMPOSE_FILE.read_text() == _make_compose(str(N_AGENTS))


def test_the_generator_needs_the_standard_library_alone() -> None:
    """Without site-packages (``-S``) or PYTHON* variables (``-I``): zform need not be
    installed where the Compose file is written, only checked out."""
    out = run(
        [sys.executable, "-I", "-S", str(MAKE_COMPOSE), str(N_AGENTS)], timeout=DOCKER_TIMEOUT_S
    )
    assert out.stdout == COMPOSE_FILE.read_text()


def _generator() -> ModuleType:
    """docker/make-compose.py as a module."""
    spec = importlib.util.spec_from_file_location("make_compose", MAKE_COMPOSE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _commands(text: str) -> dict[str, list[str]]:
    """Each service's ``command:`` of a generated Compose file (a JSON list, as written)."""
    out, service = {}, ""
    for line in text.splitlines():
        if line.startswith("  ") and not line.startswith("   ") and line.endswith(":"):
            service = line.strip().rstrip(":")
        elif line.startswith("    command: "):
            out[service] = json.loads(line.removeprefix("    command: "))
    return out


def test_each_command_parses_back_into_its_services_process_spec(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Interpolated as Compose does in an empty environment (``${VAR:-default}`` is the
    default), each command is what ``zform world``/``zform agent`` read as that service's
    spec; the rest of its settings come from the service's environment."""
    from testkit import cli_spec

    from zform.runtime.process_spec import AgentSpec, WorldSpec

    commands = _commands(_make_compose("3", "--first-id", "5"))
    assert commands.pop("router") == []  # the seed router runs its own script

    def interpolated(argv: list[str]) -> list[str]:
        return [re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", a) for a in argv]

    specs = {name: cli_spec(monkeypatch, interpolated(c)) for name, c in commands.items()}
    assert specs == {
        "world": WorldSpec(
            scenario=SCENARIO,
            clock="realtime",
            endpoint="tcp/0.0.0.0:7447",
            report=Path("/out/report.json"),
        ),
        **{
            f"agent{k}": AgentSpec(
                scenario=SCENARIO, robot_id=4 + k, stats=Path(f"/out/agent{4 + k}.json")
            )
            for k in range(1, 4)
        },
    }


def test_every_agent_runs_the_worlds_clock() -> None:
    """A lockstep world waits for every agent's answer: the agents must read the same
    ZFORM_CLOCK setting the world's --clock does."""
    text = _make_compose("3")
    assert "${ZFORM_CLOCK:-realtime}" in _commands(text)["world"]
    services = text.split("\n  agent")[1:]
    assert len(services) == 3
    assert all('ZFORM_CLOCK: "${ZFORM_CLOCK:-realtime}"' in s for s in services)


def test_the_commands_are_the_process_specs_argv(monkeypatch: pytest.MonkeyPatch) -> None:
    """The generator writes no option of its own: what a spec writes, the file says."""
    from zform.runtime.process_spec import FlightSpec

    written = FlightSpec.argv
    monkeypatch.setattr(FlightSpec, "argv", lambda self: [*written(self), "--from-the-spec"])
    commands = _commands(_generator().render(2))
    assert [c[-1] for name, c in commands.items() if name != "router"] == ["--from-the-spec"] * 3


@pytest.mark.parametrize("n_robots", [1, 8, 16])
def test_generated_compose_is_valid(n_robots: int, tmp_path: Path) -> None:
    """Compose itself accepts the generated file and sees world + N agents (+ router profile)."""
    path = tmp_path / f"compose.{n_robots}.yaml"
    path.write_text(_make_compose(str(n_robots)))
    try:
        compose = compose_command()
    except ComposeUnavailable:
        pytest.skip("NO COMPOSE BINARY -- generated file not validated by Compose")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ZFORM_", "COMPOSE_"))}
    cmd = [*compose, "-p", "zform-config-check", "-f", str(path), "--profile", "router", "config"]
    services = run([*cmd, "--services"], timeout=DOCKER_TIMEOUT_S, env=env).stdout.split()
    expected = {"world", "router", *(f"agent{k}" for k in range(1, n_robots + 1))}
    assert set(services) == expected
    rendered = run(cmd, timeout=DOCKER_TIMEOUT_S, env=env).stdout
    # Defaults interpolated by Compose: agents seed on the world, which listens on all interfaces.
    assert "tcp/world:7447" in rendered
    assert "tcp/0.0.0.0:7447" in rendered
