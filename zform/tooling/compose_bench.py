"""``zform bench compose``: the team across Docker containers, one process per container.

Per team size: the ring scenario of ``zform bench scoped`` flown by a world and N agents,
each in its own container on a private Docker network (``docker/make-compose.py N``: the
world is the Zenoh router and the agents are its clients), with neighbour-scoped plans and
the lockstep clock. The lockstep clock lets 32 containers fly on two cores, and it makes
every figure a figure per simulated second, whatever the machine's load. From the world's
report come collisions and convergence; from each agent's counters (``--stats``, written
beside the report) the plans it received and its CPU.

It needs the image (``docker/build-offline.sh``) and a checkout, because the Compose
generator lives in ``docker/``. Each run has its own Compose project and Zenoh swarm, and
always ends with ``down --volumes``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import zform
from zform.errors import ZformError
from zform.runtime.report import parse_world_report, read_agent_report
from zform.tooling.bench import BenchOptions
from zform.tooling.runtime_bench import _cpu_s, ring_scenario

SIZES = (8, 16, 32)
DURATION_S = 8.0
IMAGE = "zform:latest"
DOCKER_TIMEOUT_S = 60.0
DOWN_TIMEOUT_S = 180.0


class ComposeUnavailable(ZformError):
    """Docker, Compose, the image or the checkout's generator is missing."""


def compose_command() -> list[str]:
    """The Compose invocation: ``docker compose`` (v2) if it answers, else ``docker-compose``.

    Raises
    ------
    ComposeUnavailable
        If neither is installed.
    """
    try:
        probe = subprocess.run(
            ["docker", "compose", "version"],
            capture_output=True,
            timeout=DOCKER_TIMEOUT_S,
            check=False,
        )
        if probe.returncode == 0:
            return ["docker", "compose"]
    except (FileNotFoundError, subprocess.TimeoutExpired):
        pass
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise ComposeUnavailable("neither `docker compose` (v2) nor `docker-compose` is installed")


def generator() -> Path:
    """``docker/make-compose.py`` of the checkout zform runs from.

    Raises
    ------
    ComposeUnavailable
        If zform does not run from a checkout (an installed wheel has no ``docker/``).
    """
    path = Path(zform.__file__).resolve().parents[1] / "docker" / "make-compose.py"
    if not path.is_file():
        raise ComposeUnavailable(f"{path}: not found (run from a checkout of zform)")
    return path


def _fly(compose: list[str], n: int, folder: Path) -> dict[str, Any]:
    scenarios = folder / f"scenarios-{n}"
    out = folder / f"out-{n}"
    scenarios.mkdir()
    out.mkdir()
    out.chmod(0o777)  # the containers write as the image's user
    (scenarios / "ring.toml").write_text(ring_scenario(n, duration_s=DURATION_S))
    compose_file = folder / f"compose-{n}.yaml"
    made = subprocess.run(
        [sys.executable, str(generator()), str(n)],
        capture_output=True,
        text=True,
        timeout=DOCKER_TIMEOUT_S,
        check=True,
    )
    compose_file.write_text(made.stdout)
    token = uuid.uuid4().hex[:8]
    name = f"zform-bench-{token}"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ZFORM_", "COMPOSE_"))}
    env.update(
        ZFORM_IMAGE=IMAGE,
        ZFORM_SCENARIO="/scenarios/ring.toml",
        ZFORM_SCENARIOS=str(scenarios),
        ZFORM_SWARM=name,
        ZFORM_CLOCK="lockstep",
        ZFORM_SCOPED="1",
        ZFORM_OUT=str(out),
    )
    base = [*compose, "-p", name, "-f", str(compose_file)]
    # Lockstep with N + 1 containers on two cores runs well below real time: bound it
    # generously (32 agents: about 12 s of wall clock per simulated second here).
    timeout = 300.0 + 30.0 * n * DURATION_S / 8.0
    started = time.monotonic()
    try:
        up = subprocess.run(
            [*base, "up", "--no-build", "--exit-code-from", "world"],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
            check=False,
        )
        wall_s = time.monotonic() - started
    finally:
        subprocess.run(
            [*base, "down", "--volumes", "--remove-orphans", "--timeout", "10"],
            capture_output=True,
            timeout=DOWN_TIMEOUT_S,
            env=env,
            check=False,
        )
    report_path = out / "report.json"
    if not report_path.exists():
        tail = (up.stdout + up.stderr)[-3000:]
        raise ComposeUnavailable(
            f"N = {n}: the world wrote no report (compose exit {up.returncode}):\n{tail}"
        )
    report = parse_world_report(json.loads(report_path.read_text()))
    rt = report.runtime
    assert rt is not None
    sim_s = rt.simulated_s or DURATION_S
    stats = sorted(out.glob("agent*.json"))
    agents = [read_agent_report(json.loads(p.read_text()), p.name) for p in stats]
    plans = [a.received.plan for a in agents]
    cpu = [_cpu_s(a.cpu_s) for a in agents]
    s = report.summary
    return {
        "robots": n,
        "containers": n + 1,
        "clock": "lockstep",
        "keys": "scoped",
        "exit_code": up.returncode,
        "agents_reporting": len(agents),
        "simulated_s": round(sim_s, 3),
        "wall_s": round(wall_s, 1),
        "plans_received_per_agent_per_s": sum(plans) / max(len(plans), 1) / sim_s,
        "max_plans_received_per_agent_per_s": max(plans, default=0) / sim_s,
        "cpu_ms_per_agent_per_simulated_s": 1000.0 * sum(cpu) / max(len(cpu), 1) / sim_s,
        "world_cpu_ms_per_simulated_s": 1000.0 * _cpu_s(rt.world.cpu_s) / sim_s,
        "collisions": s.collisions,
        "converged": s.converged,
    }


def bench_compose(opts: BenchOptions) -> dict[str, Any]:
    """``zform bench compose``: N = 8, 16, 32 agents in containers, one flight each."""
    compose = compose_command()
    generator()
    probe = subprocess.run(
        ["docker", "image", "inspect", IMAGE],
        capture_output=True,
        timeout=DOCKER_TIMEOUT_S,
        check=False,
    )
    if probe.returncode != 0:
        raise ComposeUnavailable(f"no image {IMAGE}: build it with docker/build-offline.sh")
    with tempfile.TemporaryDirectory() as tmp:
        rows = [_fly(compose, n, Path(tmp)) for n in SIZES]
    first, last = rows[0], rows[-1]
    growth = last["plans_received_per_agent_per_s"] / max(
        first["plans_received_per_agent_per_s"], 1e-9
    )
    return {
        "rows": rows,
        "plans_per_agent_growth_n8_to_n32": growth,
        "team_growth_n8_to_n32": last["robots"] / first["robots"],
        "collisions": sum(r["collisions"] for r in rows),
        "all_converged": all(r["converged"] == 1 for r in rows),
    }
