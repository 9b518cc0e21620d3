"""The ``zform`` command line: a thin typer layer over keyword-only functions.

Exit codes: 0 success, 1 the run's verdict failed (collisions or no convergence), 2 bad
input (scenario file, options).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

from zform.errors import InvalidScenario, ZformError

if TYPE_CHECKING:
    from zform.runtime.transport import FaultConfig, TransportConfig
    from zform.scenario import Scenario

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Decentralized formation control with variable shapes for quadrotor teams.",
)
console = Console(stderr=True)


def _error(exc: BaseException | str) -> None:
    """Print one error line; the message is user data (file names, values) and is printed
    verbatim, never read as rich markup."""
    console.print("[bold red]error:[/]", escape(str(exc)))


@contextlib.contextmanager
def _bad_input() -> Iterator[None]:
    """A bad parameter inside the block is one error line and exit code 2, not a traceback."""
    from zform.errors import InvalidParameter

    try:
        yield
    except InvalidParameter as exc:
        _error(exc)
        raise typer.Exit(2) from exc


def _passed(summary: dict[str, Any]) -> bool:
    """A run summary with no collision and every trial converged (a missing one fails)."""
    s = summary
    return bool(s) and s.get("collisions", 1) == 0 and s.get("converged", 0) >= s.get("trials", 1)


def _load(scenario: str, **overrides: Any) -> Scenario:
    from zform.scenario import load_scenario

    try:
        return load_scenario(scenario).with_overrides(**overrides)
    except InvalidScenario as exc:
        _error(exc)
        raise typer.Exit(2) from exc


@app.command()
def sim(
    scenario: Annotated[str, typer.Argument(help="built-in scenario name or path to a TOML file")],
    trials: Annotated[int, typer.Option(min=1, max=100000, help="number of trials")] = 1,
    seed: Annotated[int, typer.Option(help="seed of the first trial (trial k uses seed + k)")] = 0,
    h: Annotated[float | None, typer.Option("--h", help="communication range h, m")] = None,
    speed: Annotated[float | None, typer.Option(help="group trajectory speed factor")] = None,
    assignment: Annotated[
        str | None, typer.Option(help="local (Algorithm 2) | optimal (Hungarian)")
    ] = None,
    loss: Annotated[float | None, typer.Option(help="plan message loss probability")] = None,
    delay: Annotated[float | None, typer.Option(help="plan message delay, ms")] = None,
    jitter: Annotated[
        float | None, typer.Option(help="plan message delay jitter: delay ± jitter, ms")
    ] = None,
    burst: Annotated[
        float | None,
        typer.Option(help="mean run of consecutive losses, messages (Gilbert-Elliott; 0: none)"),
    ] = None,
    safety: Annotated[
        bool | None,
        typer.Option(
            "--safety/--no-safety", help="the separation layer (default: the scenario's [safety])"
        ),
    ] = None,
    allow_range_below_delta: Annotated[
        bool, typer.Option(help="fly with h below Δ (the paper requires h >= Δ); reported")
    ] = False,
    workers: Annotated[int, typer.Option(min=1, max=64, help="worker processes")] = 2,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write the JSON report here")
    ] = None,
    plots: Annotated[
        Path | None, typer.Option(help="write Fig. 5 / Fig. 6 PNGs into this folder")
    ] = None,
) -> None:
    """Run the in-process team simulator (world + agents through an in-memory bus)."""
    from rich.progress import Progress

    from zform.cli.report import print_summary, report_document, write_json_atomic
    from zform.sim.simulator import run_trials, summarise

    if assignment is not None and assignment not in ("local", "optimal"):
        console.print("[bold red]error:[/] --assignment: expected 'local' or 'optimal'")
        raise typer.Exit(2)
    sc = _load(
        scenario,
        range_m=h,
        speed_factor=speed,
        assignment=assignment,
        loss=loss,
        delay_ms=delay,
        jitter_ms=jitter,
        burst_messages=burst,
        safety=safety,
        allow_range_below_delta=allow_range_below_delta or None,
    )
    try:
        with Progress(console=console, transient=True, disable=trials < 2) as bar:
            task = bar.add_task(f"{sc.name}: {trials} trials", total=trials)
            results, rec, wall = run_trials(
                sc,
                trials,
                seed,
                workers=workers,
                record=min(10, trials),
                on_progress=lambda done, total: bar.update(task, completed=done),
            )
    except ZformError as exc:
        _error(exc)
        raise typer.Exit(2) from exc
    summary = summarise(results, wall)
    name = sc.name
    if json_path is not None:
        write_json_atomic(json_path, report_document(name, results, summary))
    if plots is not None:
        from zform.cli.plots import plot_run

        for p in plot_run(plots, name, rec.arrays(), rec.transitions):
            console.print(f"plot written: {p}")
    print_summary(name, summary, Console())
    if summary.collisions > 0 or summary.converged < summary.trials:
        raise typer.Exit(1)


@app.command()
def bench(
    what: Annotated[
        str, typer.Argument(help="benchmark name (see zform.cli.bench.RUNNERS): planner, sim, ...")
    ],
    json_path: Annotated[Path | None, typer.Option("--json", help="write results as JSON")] = None,
    trials: Annotated[int, typer.Option(help="Monte Carlo trials for 'sim'")] = 1000,
    runs: Annotated[int, typer.Option(help="repeated runs for 'failover'")] = 20,
    markdown: Annotated[Path, typer.Option(help="benchmarks file to update")] = Path(
        "BENCHMARKS.md"
    ),
) -> None:
    """Measure the planner, the physics, the simulator or the runtime; update BENCHMARKS.md."""

    from zform.cli import bench as b
    from zform.cli.report import json_text, write_json_atomic
    from zform.runtime.transport import exit_on_signals

    if what not in b.RUNNERS:
        console.print(
            f"[bold red]error:[/] unknown benchmark {what!r}: "
            f"expected one of {', '.join(b.RUNNERS)}"
        )
        raise typer.Exit(2)
    # The runtime benchmarks start teams of processes: SIGTERM must unwind to their cleanup.
    exit_on_signals()
    result = b.RUNNERS[what](b.BenchOptions(trials=trials, runs=runs))
    typer.echo(json_text(result))
    if json_path is not None:
        write_json_atomic(json_path, result)
    b.update_benchmarks_file(markdown, what, b.markdown_section(what, result))


SwarmOpt = Annotated[str, typer.Option(envvar="ZFORM_SWARM", help="swarm name: scopes every key")]
EndpointOpt = Annotated[
    str | None,
    typer.Option(
        envvar="ZFORM_ENDPOINT",
        help="seed peer endpoint: the world listens on it, agents connect to it",
    ),
]
ListenOpt = Annotated[
    str | None,
    typer.Option(envvar="ZFORM_LISTEN", help="extra endpoints to listen on (comma-separated)"),
]
ConnectOpt = Annotated[
    str | None,
    typer.Option(envvar="ZFORM_CONNECT", help="extra endpoints to connect to (comma-separated)"),
]
ScoutOpt = Annotated[
    bool, typer.Option(envvar="ZFORM_MULTICAST", help="also discover peers by UDP multicast")
]
GossipOpt = Annotated[
    bool,
    typer.Option(envvar="ZFORM_GOSSIP", help="learn other peers through the seed and link to them"),
]
ClockOpt = Annotated[str, typer.Option(envvar="ZFORM_CLOCK", help="realtime | lockstep")]
SeedOpt = Annotated[int, typer.Option(envvar="ZFORM_SEED", help="seed of the initial assignment")]
ScopedOpt = Annotated[
    bool,
    typer.Option(
        envvar="ZFORM_SCOPED",
        help="neighbour-scoped plans: publish under the robot's zone, hear only zones within h",
    ),
]
RangeOpt = Annotated[
    float | None, typer.Option("--h", envvar="ZFORM_H", help="override the range h, m")
]


def _split(value: str | None) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip()) if value else ()


# Injected faults (zform.runtime.transport.FaultConfig): the runtime twins of `zform sim`'s
# --loss/--delay/--jitter, applied on receive to the --fault-topics (default: plans).
LossOpt = Annotated[
    float,
    typer.Option(envvar="ZFORM_LOSS", help="injected loss probability of received plans, [0, 1)"),
]
DelayOpt = Annotated[
    float, typer.Option(envvar="ZFORM_DELAY_MS", help="injected delay of received plans, ms")
]
JitterOpt = Annotated[
    float,
    typer.Option(envvar="ZFORM_JITTER_MS", help="injected delay jitter: delay ± jitter, ms"),
]
BurstOpt = Annotated[
    float,
    typer.Option(
        envvar="ZFORM_BURST",
        help="mean run of consecutive injected losses, messages (Gilbert-Elliott; 0: none)",
    ),
]
SafetyOpt = Annotated[
    bool | None,
    typer.Option(
        "--safety/--no-safety",
        envvar="ZFORM_SAFETY",
        help="the agents' separation layer (default: the scenario's [safety] enabled)",
    ),
]
FaultTopicsOpt = Annotated[
    str,
    typer.Option(
        envvar="ZFORM_FAULT_TOPICS",
        help="topics the faults hit (comma-separated: plan, cmd, mocap, ack, world, trade)",
    ),
]


def _faults(
    loss: float, delay: float, jitter: float, topics: str, seed: int, burst: float = 0.0
) -> FaultConfig:
    """A validated FaultConfig (exit 2 on a bad value)."""
    from zform.runtime.transport import FaultConfig

    with _bad_input():
        return FaultConfig(
            loss=loss,
            delay_ms=delay,
            jitter_ms=jitter,
            seed=seed,
            topics=_split(topics),
            burst_messages=burst,
        )


def _transport(
    swarm: str,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    multicast: bool,
    *,
    mode: str = "peer",
    gossip: bool = True,
) -> TransportConfig:
    from zform.runtime.transport import TransportConfig

    with _bad_input():
        return TransportConfig(
            swarm=swarm,
            listen=listen,
            connect=connect,
            multicast_scouting=multicast,
            mode=mode,
            gossip=gossip,
        )


# Realtime scheduling (zform.runtime.realtime): SCHED_FIFO at this priority, 0 = default.
RtPriorityOpt = Annotated[
    int,
    typer.Option(
        "--rt-priority",
        envvar="ZFORM_RT_PRIORITY",
        help="run at this SCHED_FIFO realtime priority, 1..98 (0: default scheduler); needs "
        "CAP_SYS_NICE or ulimit -r, else a warning and the default scheduler",
    ),
]


# The agents' replan threads (zform.runtime.realtime.planning_priority): default one below.
PlanPriorityOpt = Annotated[
    int | None,
    typer.Option(
        "--plan-priority",
        envvar="ZFORM_PLAN_PRIORITY",
        help="SCHED_FIFO priority of the agents' replan threads, 1..--rt-priority (default: "
        "one below it); equal to it suits large teams (zform bench runtime)",
    ),
]


# Secure profile (zform.runtime.security): one principal's credentials file, written by
# `zform secure init`. It puts the process in the authenticated star: the world becomes the
# router that verifies every user and enforces the team's ACL, every other process a client.
CredentialsOpt = Annotated[
    Path | None,
    typer.Option(
        envvar="ZFORM_CREDENTIALS",
        help="this process's credentials file from `zform secure init` (secure profile)",
    ),
]


def _secure(
    cfg: TransportConfig, credentials: Path | None, *, role: str, robot_id: int = 0
) -> TransportConfig:
    """``cfg`` joined to the authenticated team of ``credentials`` (exit 2 on a mismatch).

    ``role`` is the process's own: ``world``, ``agent`` (with ``robot_id``) or ``probe`` (the
    health check, which logs in as whichever principal's file it is given, as a client).
    """
    if credentials is None:
        return cfg
    from zform.errors import InvalidParameter
    from zform.runtime import security

    with _bad_input():
        creds = security.load_credentials(credentials)
        if creds.swarm != cfg.swarm:
            raise InvalidParameter(
                f"credentials {credentials} are for swarm {creds.swarm!r}, not {cfg.swarm!r} "
                f"(pass --swarm {creds.swarm})"
            )
        if role != "probe" and (creds.role != role or creds.robot_id != robot_id):
            raise InvalidParameter(
                f"credentials {credentials} belong to {creds.principal!r}, not to this {role}"
                + (f" (id {robot_id})" if role == "agent" else "")
            )
        settings = security.transport_settings(creds)
        if role == "probe":
            settings = {"user": creds.user, "password": creds.password, "mode": "client"}
        if settings["mode"] == "client" and cfg.listen:
            raise InvalidParameter(
                f"a secure {role} is a client and listens on nothing; drop --listen "
                f"{','.join(cfg.listen)} (or unset ZFORM_LISTEN)"
            )
        return replace(cfg, **settings)


def _check_clock(clock: str) -> None:
    if clock not in ("realtime", "lockstep"):
        console.print(
            f"[bold red]error:[/] --clock: expected 'realtime' or 'lockstep', got {clock!r}"
        )
        raise typer.Exit(2)


@app.command()
def world(
    scenario: Annotated[
        str, typer.Argument(envvar="ZFORM_SCENARIO", help="built-in name or TOML path")
    ],
    clock: ClockOpt = "realtime",
    endpoint: EndpointOpt = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    multicast: ScoutOpt = False,
    report: Annotated[
        Path | None, typer.Option(envvar="ZFORM_REPORT", help="write the report JSON here")
    ] = None,
    swarm: SwarmOpt = "zform",
    seed: SeedOpt = 0,
    h: RangeOpt = None,
    router: Annotated[
        bool,
        typer.Option(
            envvar="ZFORM_WORLD_ROUTER", help="the world also routes for the agents (star)"
        ),
    ] = False,
    startup_timeout: Annotated[float, typer.Option(help="wait this long for all agents, s")] = 30.0,
    credentials: CredentialsOpt = None,
    loss: LossOpt = 0.0,
    delay: DelayOpt = 0.0,
    jitter: JitterOpt = 0.0,
    fault_topics: FaultTopicsOpt = "plan",
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """The world process: physics of every vehicle, mocap at 150 Hz, safety, the report."""
    from zform.cli.report import json_text
    from zform.runtime.transport import exit_on_signals
    from zform.runtime.world_process import WorldProcess

    _check_clock(clock)
    sc = _load(scenario, range_m=h)
    lst = _split(listen) + ((endpoint,) if endpoint else ())
    cfg = _transport(swarm, lst, _split(connect), multicast, mode="router" if router else "peer")
    cfg = _secure(cfg, credentials, role="world")
    # The world is robot id 0 for the fault seed; faulting its plan view only blinds the
    # referee (swap and slot-conflict counts), so `zform up` never passes faults to it.
    cfg = replace(cfg, faults=_faults(loss, delay, jitter, fault_topics, seed))
    exit_on_signals()
    with _bad_input():
        wp = WorldProcess(
            sc,
            cfg,
            clock=clock,
            seed=seed,
            report_path=report,
            startup_timeout_s=startup_timeout,
            rt_priority=rt_priority,
        )
    with wp:
        try:
            doc = wp.run()
        except SystemExit:
            wp.write_partial_report()
            raise
    s = doc["summary"]
    typer.echo(json_text({"summary": s}))
    if not _passed(s):
        raise typer.Exit(1)


@app.command()
def agent(
    scenario: Annotated[
        str, typer.Argument(envvar="ZFORM_SCENARIO", help="built-in name or TOML path")
    ],
    robot_id: Annotated[int, typer.Option("--id", envvar="ZFORM_ID", help="robot id, 1..N")],
    endpoint: EndpointOpt = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    multicast: ScoutOpt = False,
    clock: ClockOpt = "realtime",
    swarm: SwarmOpt = "zform",
    seed: SeedOpt = 0,
    h: RangeOpt = None,
    gossip: GossipOpt = True,
    mode: Annotated[
        str,
        typer.Option(envvar="ZFORM_MODE", help="peer (peer-to-peer) | client (through a router)"),
    ] = "peer",
    stats: Annotated[
        Path | None, typer.Option(envvar="ZFORM_STATS", help="write agent counters here at exit")
    ] = None,
    credentials: CredentialsOpt = None,
    loss: LossOpt = 0.0,
    delay: DelayOpt = 0.0,
    jitter: JitterOpt = 0.0,
    burst: BurstOpt = 0.0,
    fault_topics: FaultTopicsOpt = "plan",
    scoped: ScopedOpt = False,
    rt_priority: RtPriorityOpt = 0,
    plan_priority: PlanPriorityOpt = None,
    safety: SafetyOpt = None,
) -> None:
    """One robot: estimation, planning at 40 Hz, trades, SE(3) control, over Zenoh."""
    from zform.runtime.agent_process import AgentProcess
    from zform.runtime.transport import exit_on_signals

    _check_clock(clock)
    sc = _load(scenario, range_m=h, safety=safety)
    con = _split(connect) + ((endpoint,) if endpoint else ())
    cfg = _transport(swarm, _split(listen), con, multicast, gossip=gossip, mode=mode)
    cfg = _secure(cfg, credentials, role="agent", robot_id=robot_id)
    # Each robot its own fault stream: seed + robot id.
    cfg = replace(cfg, faults=_faults(loss, delay, jitter, fault_topics, seed + robot_id, burst))
    exit_on_signals()
    with _bad_input():
        ap = AgentProcess(
            sc,
            robot_id,
            cfg,
            seed=seed,
            lockstep=clock == "lockstep",
            stats_path=stats,
            scoped=scoped,
            rt_priority=rt_priority,
            plan_priority=plan_priority,
        )
    with ap:
        ap.run()


@app.command()
def up(
    scenario: Annotated[str, typer.Argument(help="built-in name or TOML path")] = "square-to-line",
    agents: Annotated[
        int | None, typer.Option(help="number of agents (default: the scenario's robots)")
    ] = None,
    clock: ClockOpt = "realtime",
    kill_leader_at: Annotated[
        float | None, typer.Option(help="SIGKILL whoever leads at this time, s")
    ] = None,
    kill: Annotated[
        list[str] | None, typer.Option(help="SIGKILL robot ID at SECONDS: ID@SECONDS")
    ] = None,
    stop: Annotated[
        list[str] | None, typer.Option(help="SIGSTOP robot ID at SECONDS: ID@SECONDS")
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the initial assignment")] = 0,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write the JSON report here")
    ] = None,
    plots: Annotated[Path | None, typer.Option(help="write plots into this folder")] = None,
    workdir: Annotated[Path | None, typer.Option(help="logs and per-process files")] = None,
    quiet: Annotated[bool, typer.Option(help="no live status table")] = False,
    credentials: Annotated[
        Path | None,
        typer.Option(
            help="secure profile: the team folder from `zform secure init`; each process gets "
            "its own credentials file (world = router + ACL, agents = clients)"
        ),
    ] = None,
    loss: LossOpt = 0.0,
    delay: DelayOpt = 0.0,
    jitter: JitterOpt = 0.0,
    burst: BurstOpt = 0.0,
    fault_topics: FaultTopicsOpt = "plan",
    scoped: ScopedOpt = False,
    rt_priority: RtPriorityOpt = 0,
    plan_priority: PlanPriorityOpt = None,
    safety: SafetyOpt = None,
    topology: Annotated[
        str,
        typer.Option(
            envvar="ZFORM_TOPOLOGY",
            help="mesh (every process a peer of every other) | star (the world routes, the "
            "agents are its clients; the secure profile is always a star)",
        ),
    ] = "mesh",
) -> None:
    """Start the world and N agents as separate processes on loopback and fly the scenario.

    With ``--rt-priority P`` the agents run at SCHED_FIFO priority P and the world one above;
    the agents' replans run at ``--plan-priority`` (default P - 1).
    """
    from zform.cli.report import write_json_atomic
    from zform.errors import InvalidParameter
    from zform.runtime.launcher import Action, Launcher
    from zform.runtime.status import live_table
    from zform.runtime.transport import exit_on_signals

    _check_clock(clock)
    # SIGTERM, like Ctrl-C, unwinds through the launcher, which stops every process it
    # started (the default action would end this process and leave the team flying).
    exit_on_signals()
    sc = _load(scenario, safety=safety)
    n = agents or sc.robots
    if n != sc.robots:
        console.print(f"[bold red]error:[/] --agents {n}: this scenario flies {sc.robots} robots")
        raise typer.Exit(2)
    with _bad_input():
        actions = [Action.parse("kill", k) for k in kill or []] + [
            Action.parse("stop", s) for s in stop or []
        ]
    if kill_leader_at is not None:
        actions.append(Action("kill", 0, kill_leader_at))
    if credentials is not None:
        from zform.runtime.security import load_team

        with _bad_input():
            team = load_team(credentials)
            if team.agents < n:
                raise InvalidParameter(f"{credentials} holds credentials for {team.agents} robots")
    with _bad_input():
        launcher = Launcher(
            scenario,
            sc,
            agents=n,
            clock=clock,
            actions=actions,
            seed=seed,
            workdir=workdir,
            faults=_faults(loss, delay, jitter, fault_topics, seed, burst),
            credentials=credentials,
            scoped=scoped,
            rt_priority=rt_priority,
            plan_priority=plan_priority,
            topology=topology,
            safety=safety,
        )
    console.print(
        f"zform up: world + {n} agents, swarm {launcher.swarm}, seed peer {launcher.endpoint}, "
        f"logs in {launcher.workdir}" + (" (kept only if the run fails)" if workdir is None else "")
    )
    doc = live_table(launcher, quiet=quiet, console=console)
    from zform.cli.report import print_up_summary

    if json_path is not None:
        write_json_atomic(json_path, doc)
    if plots is not None:
        from zform.cli.plots import plot_recording

        for p in plot_recording(
            plots, doc.get("scenario", scenario), launcher.workdir / "report.npz", sc
        ):
            console.print(f"plot written: {p}")
    print_up_summary(doc, Console())
    s = doc.get("summary", {})
    if not _passed(s):
        if launcher.temporary_workdir:
            console.print(f"logs kept in {launcher.workdir}")
        raise typer.Exit(1)
    launcher.discard_workdir()  # the report and the plots are written


@app.command()
def health(
    swarm: SwarmOpt = "zform",
    role: Annotated[str, typer.Option(envvar="ZFORM_ROLE", help="agent | world")] = "agent",
    robot_id: Annotated[
        int, typer.Option("--id", envvar="ZFORM_ID", help="robot id (0 for the world)")
    ] = 0,
    endpoint: EndpointOpt = None,
    connect: ConnectOpt = None,
    timeout: Annotated[float, typer.Option(help="seconds to wait for the answer")] = 2.0,
    credentials: CredentialsOpt = None,
) -> None:
    """Exit 0 if the process ROLE/ID of the swarm is alive on Zenoh (for HEALTHCHECK)."""
    from zform.runtime import keys
    from zform.runtime.transport import Transport

    con = _split(connect) + ((endpoint,) if endpoint else ())
    cfg = _secure(_transport(swarm, (), con, False), credentials, role="probe")
    with Transport(cfg) as t:
        found = t.get_presence(keys.presence(swarm, role, robot_id), timeout_s=timeout)
    if not found:
        raise typer.Exit(1)


secure_app = typer.Typer(
    no_args_is_help=True,
    help="Secure profile: Zenoh user/password authentication and access control for a team.",
)
app.add_typer(secure_app, name="secure")


@secure_app.command("init")
def secure_init(
    folder: Annotated[Path, typer.Argument(help="folder to write the team's files into")],
    swarm: Annotated[str, typer.Option(help="swarm name the ACL is written for")] = "zform",
    agents: Annotated[int, typer.Option(min=1, max=1000, help="number of robots, ids 1..N")] = 4,
    force: Annotated[bool, typer.Option(help="overwrite existing files")] = False,
) -> None:
    """Write a team's credentials: one file per principal, the dictionary and the ACL.

    \b
    Files in FOLDER (secrets mode 0600, passwords from Python's `secrets`):
      world.json, robot-1.json .. robot-N.json, monitor.json
          one per principal: {"format": "zform-credentials/1", "swarm",
          "principal", "role" (world|agent|monitor), "robot_id", "user",
          "password"}; world.json also names "dictionary_file" and
          "acl_file" (paths relative to its folder)
      users.txt  the user/password dictionary, "user:password" lines
      acl.json   Zenoh's access_control section, default deny
      team.json  public manifest {"format": "zform-team/1", "swarm",
                 "agents", "principals"}

    \b
    Give each process only its own file:
      zform world ... --credentials FOLDER/world.json
      zform agent ... --id I --credentials FOLDER/robot-I.json
    (or ZFORM_CREDENTIALS), or let `zform up --credentials FOLDER` do it.
    The world becomes the Zenoh router that verifies every user and
    enforces the ACL (only it needs users.txt and acl.json); the agents
    are clients. Robot I may publish only its own command, ack, trade and
    plan keys (and plan/0, the virtual leader's), may hold only its own
    presence tokens, and receives only its own mocap.
    """
    from zform.runtime.security import init_team

    with _bad_input():
        team = init_team(folder, swarm=swarm, agents=agents, force=force)
    typer.echo(f"team {team.swarm!r}: world + {team.agents} robots + monitor in {team.folder}")


@app.command()
def fuzz(
    scenario: Annotated[str, typer.Argument(help="built-in name or TOML path")],
    messages: Annotated[
        int, typer.Option(min=1, max=10_000_000, help="malformed messages to send")
    ] = 100_000,
    seed: Annotated[int, typer.Option(help="seed of the fuzzer and of the initial assignment")] = 0,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="write the JSON result here")
    ] = None,
    workdir: Annotated[Path | None, typer.Option(help="logs and per-process files")] = None,
) -> None:
    """Fly the scenario (world + agents as processes, lockstep) under malformed messages;
    exit 0 only with no crash, every message counted by reason, and no collision."""
    from rich.table import Table

    from zform.cli.report import write_json_atomic
    from zform.runtime.fuzz import run_fuzz

    sc = _load(scenario)
    console.print(f"zform fuzz: {sc.name}, {messages} malformed messages, lockstep clock")
    result = run_fuzz(scenario, messages=messages, seed=seed, workdir=workdir)
    if json_path is not None:
        write_json_atomic(json_path, result)
    table = Table(title=f"zform fuzz — {result['messages_sent']} messages sent")
    for col in ("receiver", "exit", "fuzz received", "drops counted", "match", "by reason"):
        table.add_column(col)
    for r in result["rows"]:
        table.add_row(
            r["receiver"],
            str(r["exit_code"]),
            str(r["fuzz_received"]),
            str(r["drops_counted"]),
            "yes" if r["match"] else "NO",
            ", ".join(f"{k} {v}" for k, v in r["counted_by_reason"].items()),
        )
    out = Console()
    out.print(table)
    out.print(
        f"crashes {result['crashes']}  collisions {result['collisions']}  "
        f"converged {result['converged']}  lockstep timeouts {result['lockstep_timeouts']}  "
        f"wall {result['wall_s']:.1f} s  verdict {'PASS' if result['ok'] else 'FAIL'}"
    )
    if result["fuzzer_error"]:
        console.print("[bold red]fuzzer error:[/]", escape(str(result["fuzzer_error"])))
    if not result["ok"]:
        raise typer.Exit(1)


@app.command()
def scenarios() -> None:
    """List the built-in scenarios."""
    from zform.scenario import builtin_names, load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        typer.echo(f"{name:18s} {sc.robots:3d} robots  {sc.description}")


def main() -> None:  # pragma: no cover - console entry point
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
