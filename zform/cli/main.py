"""The ``zform`` command line: a thin typer layer over keyword-only functions.

Exit codes: 0 success, 1 the run's verdict failed (collisions or no convergence), 2 bad
input (options: one ``error:`` line on stderr, or click's usage error; a scenario or vehicle
file: one ``error:`` line a mistake; before anything runs), 128 + N stopped by signal N
(130: Ctrl-C).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from typer.core import TyperCommand

from zform.errors import InvalidParameter, InvalidScenario, ZformError
from zform.recording import DEFAULT_LIVE_PORT
from zform.runtime.health import HEALTH_FILE_ENV
from zform.runtime.settings import (
    AgentSettings,
    MocapIntake,
    Physics,
    WorldSettings,
)

if TYPE_CHECKING:
    from rich.console import RenderableType

    from zform.runtime.faults import FaultConfig
    from zform.runtime.launcher import Action, Launcher
    from zform.runtime.process_spec import AgentSpec, ProcessSpec, WorldSpec
    from zform.runtime.transport import TransportConfig
    from zform.scenario import Scenario

HELP_OPTIONS = {"help_option_names": ["-h", "--help"]}

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    context_settings=HELP_OPTIONS,
    # Plain click help and errors: typer's rich mode boxes a usage error over several lines.
    rich_markup_mode=None,
    help="Decentralized formation control with variable shapes for quadrotor teams.",
)
console = Console(stderr=True)


class Command(TyperCommand):
    """A command whose help names each argument by its metavar alone (``SCENARIO``).

    typer appends the Python type to an argument's name in the help (``SCENARIO <str>``),
    whatever its metavar; options already show their metavar instead (``--json PATH``).
    """

    def format_options(self, ctx: Any, formatter: Any) -> None:
        args, opts = [], []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                args.append((record[0].split(" ", 1)[0], record[1]))
            elif param.param_type_name == "option":
                opts.append(record)
        if args:
            with formatter.section("Arguments"):
                formatter.write_dl(args)
        if opts:
            with formatter.section("Options"):
                formatter.write_dl(opts)


def _command(short_help: str) -> Any:
    """``@app.command()`` with the :class:`Command` help; ``short_help`` is the line of
    ``zform -h`` (click cuts a longer first sentence of the docstring with "...")."""
    return app.command(cls=Command, short_help=short_help)


# ---------------------------------------------------------------------------- choices
# Each a str-valued Enum: the help lists the values, click refuses any other (exit 2).


class Clock(StrEnum):
    """``--clock`` (zform.runtime.messages.CLOCKS)."""

    realtime = "realtime"
    lockstep = "lockstep"


class Assignment(StrEnum):
    """``zform sim --assignment`` (the scenario's ``formation.assignment``)."""

    local = "local"
    live = "live"
    optimal = "optimal"


class Topology(StrEnum):
    """``zform up --topology`` (zform.runtime.transport.TOPOLOGIES)."""

    mesh = "mesh"
    star = "star"


class Mode(StrEnum):
    """``zform agent --mode``: the Zenoh session mode (zform.runtime.transport.MODES)."""

    peer = "peer"
    client = "client"
    router = "router"


class Role(StrEnum):
    """``zform health --role``: a presence role (zform.runtime.keys.ROLES)."""

    agent = "agent"
    world = "world"
    leader_host = "leader-host"
    ready = "ready"


class Benchmark(StrEnum):
    """``zform bench NAME``: the keys of zform.tooling.bench.RUNNERS (a test keeps them equal;
    listed here so that ``zform -h`` does not import the benchmarks and numpy)."""

    planner = "planner"
    physics = "physics"
    sim = "sim"
    study1_settings = "study1-settings"
    study2 = "study2"
    runtime = "runtime"
    failover = "failover"
    scoped = "scoped"
    floor = "floor"
    agent = "agent"
    rotorpy = "rotorpy"
    vehicles = "vehicles"
    faults = "faults"
    faults_scenarios = "faults-scenarios"
    fuzz = "fuzz"
    recording = "recording"
    command = "command"
    compose = "compose"


class FileFormat(StrEnum):
    """``zform schema FORMAT``: the TOML files zform reads."""

    scenario = "scenario"
    vehicle = "vehicle"


def _choices(kind: type[StrEnum]) -> str:
    """The metavar of a choice: ``[realtime|lockstep]``."""
    return "[" + "|".join(m.value for m in kind) + "]"


# ---------------------------------------------------------------------------- errors


def _error(message: object) -> None:
    """Print one ``error:`` line on stderr; the message is user data (file names, values) and
    is printed verbatim, never read as rich markup, and never wrapped."""
    text = " ".join(line.strip() for line in str(message).splitlines())
    console.print("[bold red]error:[/]", escape(text), soft_wrap=True, highlight=False)


def _fail(message: BaseException | str) -> NoReturn:
    """A user mistake: one ``error:`` line (what was wrong, what is accepted) and exit 2;
    for a broken file, one line a mistake in it."""
    for line in message.errors if isinstance(message, InvalidScenario) else (message,):
        _error(line)
    raise typer.Exit(2)


@contextlib.contextmanager
def _bad_input() -> Iterator[None]:
    """A bad parameter inside the block is one error line and exit code 2, not a traceback."""
    from zform.errors import InvalidParameter

    try:
        yield
    except InvalidParameter as exc:
        _fail(exc)


def _check_output(option: str, path: Path | None, *, folder: bool = False) -> None:
    """Exit 2 unless ``path`` (a file, or with ``folder`` a directory) can be written later.

    Missing folders are fine (they are created when written); the nearest existing one must be
    a directory this process can create files in, which is tried (a temporary file, removed
    at once) since ``os.access`` answers yes to root even on a read-only or virtual file
    system. Checked before the run starts, not when its report is due.
    """
    if path is None:
        return
    if folder and path.exists() and not path.is_dir():
        _fail(f"{option} {path}: not a directory; expected a folder (new or existing)")
    if not folder and path.is_dir():
        _fail(f"{option} {path}: is a directory; expected a file path")
    base = (path if folder else path.parent).absolute()
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        _fail(f"{option} {path}: {base} is not a directory; expected a path in a writable folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".zform-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        _fail(
            f"{option} {path}: cannot create files in {base} ({exc.strerror}); "
            "expected a path in a writable folder"
        )


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("zform")
    except PackageNotFoundError:  # run from a source tree that is not installed
        from zform import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"zform {_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    pass


def _passed(summary: dict[str, Any]) -> bool:
    """A run summary with no collision and every trial converged (a missing one fails)."""
    s = summary
    return bool(s) and s.get("collisions", 1) == 0 and s.get("converged", 0) >= s.get("trials", 1)


def _load(scenario: str, **overrides: Any) -> Scenario:
    from zform.scenario_file import load_scenario

    try:
        return load_scenario(scenario).with_overrides(**overrides)
    except InvalidScenario as exc:
        _fail(exc)


def _with_vehicle(scenario: Scenario, vehicle: str | None) -> Scenario:
    """``scenario`` flown by ``vehicle`` (a shipped vehicle's name or a vehicle file), checked
    now; ``None``: the scenario's own."""
    if vehicle is None:
        return scenario
    from dataclasses import replace

    from zform.vehicle.params_file import builtin_vehicle_names, load_vehicle, vehicle_file

    if not Path(vehicle_file(vehicle)).is_file():
        names = ", ".join(builtin_vehicle_names())
        _fail(f"--vehicle {vehicle}: no such file; expected a vehicle TOML file or one of {names}")
    try:
        load_vehicle(vehicle)
    except InvalidScenario as exc:
        _fail(exc)
    return replace(scenario, vehicle_file=vehicle)


ScenarioArg = Annotated[
    str, typer.Argument(metavar="SCENARIO", help="built-in scenario name or path to a TOML file")
]
FoxglovePortOpt = Annotated[
    int,
    typer.Option(
        min=0, max=65535, metavar="PORT", help="port of the live Foxglove WebSocket server"
    ),
]
VehicleOpt = Annotated[
    str | None,
    typer.Option(
        metavar="NAME|PATH",
        help="the vehicle flown: a shipped one (hummingbird, hummingbird-real-thrust, "
        "crazyflie) or a vehicle TOML file (default: the scenario's [vehicle])",
    ),
]
JsonOpt = Annotated[
    Path | None, typer.Option("--json", metavar="PATH", help="write the JSON report here")
]


@_command("Fly a scenario in the in-process simulator (Monte Carlo).")
def sim(
    scenario: ScenarioArg,
    trials: Annotated[
        int, typer.Option(min=1, max=100000, metavar="N", help="number of trials")
    ] = 1,
    seed: Annotated[
        int, typer.Option(metavar="N", help="seed of the first trial (trial k uses seed + k)")
    ] = 0,
    h: Annotated[
        float | None, typer.Option("--h", metavar="M", help="communication range h, m")
    ] = None,
    speed: Annotated[
        float | None, typer.Option(metavar="FACTOR", help="group trajectory speed factor")
    ] = None,
    assignment: Annotated[
        Assignment | None,
        typer.Option(
            metavar=_choices(Assignment),
            help="local (Algorithm 2, trades the shapes decide made at each change's start), "
            "live (Algorithm 2, every trade by messages) or optimal (Hungarian)",
        ),
    ] = None,
    loss: Annotated[
        float | None, typer.Option(metavar="P", help="plan message loss probability")
    ] = None,
    delay: Annotated[
        float | None, typer.Option(metavar="MS", help="plan message delay, ms")
    ] = None,
    jitter: Annotated[
        float | None,
        typer.Option(metavar="MS", help="plan message delay jitter: delay ± jitter, ms"),
    ] = None,
    burst: Annotated[
        float | None,
        typer.Option(
            metavar="N",
            help="mean run of consecutive losses, messages (Gilbert-Elliott; 0: none)",
        ),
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
    vehicle: VehicleOpt = None,
    workers: Annotated[int, typer.Option(min=1, max=64, metavar="N", help="worker processes")] = 2,
    json_path: JsonOpt = None,
    plots: Annotated[
        Path | None,
        typer.Option(metavar="DIR", help="write Fig. 5 / Fig. 6 PNGs into this folder"),
    ] = None,
    mcap: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="record the first trial to this MCAP file (Foxglove channels, docs/recording.md)",
        ),
    ] = None,
    record_trials: Annotated[
        int,
        typer.Option(
            min=1, metavar="N", help="with --mcap: record the first N trials (PATH-trial<k>.mcap)"
        ),
    ] = 1,
    foxglove: Annotated[
        bool,
        typer.Option(
            "--foxglove", help="serve one trial live to Foxglove, paced to real time (--trials 1)"
        ),
    ] = False,
    foxglove_port: FoxglovePortOpt = DEFAULT_LIVE_PORT,
) -> None:
    """Run the in-process team simulator (world + agents through an in-memory bus)."""
    from rich.progress import Progress

    from zform.cli.report import print_summary
    from zform.records import provenance, report_document, write_json_atomic
    from zform.sim.simulator import run_trials
    from zform.team.outcome import summarise

    sc = _load(
        scenario,
        range_m=h,
        speed_factor=speed,
        assignment=None if assignment is None else assignment.value,
        loss=loss,
        delay_ms=delay,
        jitter_ms=jitter,
        burst_messages=burst,
        safety=safety,
        allow_range_below_delta=allow_range_below_delta or None,
    )
    sc = _with_vehicle(sc, vehicle)
    _check_output("--json", json_path)
    _check_output("--plots", plots, folder=True)
    _check_output("--mcap", mcap)
    if foxglove and trials != 1:
        _fail(InvalidParameter("--foxglove serves one trial in real time: use --trials 1"))
    tape = None
    if mcap is not None or foxglove:
        from zform.recording.spec import RecordingSpec

        tape = RecordingSpec(
            mcap_path=mcap,
            trials=record_trials,
            live_port=foxglove_port if foxglove else None,
            realtime=foxglove,
        )
        if foxglove:
            console.print(
                f"Foxglove: open ws://127.0.0.1:{foxglove_port} (docs/recording.md); "
                "the trial runs in real time"
            )
    from zform.runtime.transport import exit_on_signals

    exit_on_signals()  # SIGTERM unwinds like Ctrl-C: the worker processes are stopped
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
                mcap=tape,
            )
    except ZformError as exc:
        _fail(exc)
    if tape is not None:
        for p in tape.paths(trials):
            console.print(f"recording written: {p}", soft_wrap=True)
    summary = summarise(results, wall)
    name = sc.name
    if json_path is not None:
        origin = provenance(sc, range(seed, seed + trials))
        write_json_atomic(json_path, report_document(name, results, summary, origin=origin))
    if plots is not None:
        from zform.cli.plots import plot_run

        diameter = sc.formation.effective_diameter_m
        for p in plot_run(plots, name, rec.arrays(), rec.transitions, diameter):
            console.print(f"plot written: {p}")
    print_summary(name, summary, Console())
    if summary.collisions > 0 or summary.converged < summary.trials:
        raise typer.Exit(1)


@_command("Measure the planner, physics, simulator or runtime.")
def bench(
    what: Annotated[
        Benchmark,
        typer.Argument(
            metavar="NAME", help=f"the benchmark, one of {', '.join(b.value for b in Benchmark)}"
        ),
    ],
    json_path: Annotated[
        Path | None, typer.Option("--json", metavar="PATH", help="write the results as JSON")
    ] = None,
    trials: Annotated[
        int, typer.Option(min=1, metavar="N", help="Monte Carlo trials (sim, study1-settings, ...)")
    ] = 1000,
    runs: Annotated[
        int, typer.Option(min=1, metavar="N", help="repeated runs for 'failover'")
    ] = 20,
    markdown: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="also write the results as this benchmark's section of the markdown file PATH "
            "(BENCHMARKS.md: its other sections are kept); without it no file is written",
        ),
    ] = None,
) -> None:
    """Measure the planner, the physics, the simulator or the runtime; print the table."""

    from zform.records import write_json_atomic
    from zform.runtime.transport import exit_on_signals
    from zform.tooling import bench as b

    _check_output("--json", json_path)
    _check_output("--markdown", markdown)
    # The runtime benchmarks start teams of processes: SIGTERM must unwind to their cleanup.
    exit_on_signals()
    result = b.RUNNERS[what.value](b.BenchOptions(trials=trials, runs=runs))
    typer.echo(b.markdown_table(result))
    if json_path is not None:
        write_json_atomic(json_path, result)
    if markdown is not None:
        b.update_benchmarks_file(markdown, what.value, b.markdown_section(what.value, result))
        console.print(f"{markdown}: section 'zform bench {what.value}' written")


SwarmOpt = Annotated[
    str, typer.Option(envvar="ZFORM_SWARM", metavar="NAME", help="swarm name: scopes every key")
]
EndpointOpt = Annotated[
    str | None,
    typer.Option(
        envvar="ZFORM_ENDPOINT",
        metavar="ENDPOINT",
        help="seed peer endpoint: the world listens on it, agents connect to it",
    ),
]
ListenOpt = Annotated[
    str | None,
    typer.Option(
        envvar="ZFORM_LISTEN",
        metavar="ENDPOINTS",
        help="extra endpoints to listen on (comma-separated)",
    ),
]
ConnectOpt = Annotated[
    str | None,
    typer.Option(
        envvar="ZFORM_CONNECT",
        metavar="ENDPOINTS",
        help="extra endpoints to connect to (comma-separated)",
    ),
]
ScoutOpt = Annotated[
    bool, typer.Option(envvar="ZFORM_MULTICAST", help="also discover peers by UDP multicast")
]
GossipOpt = Annotated[
    bool,
    typer.Option(envvar="ZFORM_GOSSIP", help="learn other peers through the seed and link to them"),
]
ClockOpt = Annotated[
    Clock,
    typer.Option(
        envvar="ZFORM_CLOCK",
        metavar=_choices(Clock),
        help="realtime (wall clock) or lockstep (a frame advances when every live agent has "
        "answered it)",
    ),
]
SeedOpt = Annotated[
    int, typer.Option(envvar="ZFORM_SEED", metavar="N", help="seed of the initial assignment")
]
ScopedOpt = Annotated[
    bool,
    typer.Option(
        envvar="ZFORM_SCOPED",
        help="neighbour-scoped plans: publish under the robot's zone, hear only zones within h",
    ),
]
RangeOpt = Annotated[
    float | None,
    typer.Option("--h", envvar="ZFORM_H", metavar="M", help="override the range h, m"),
]
ScenarioEnvArg = Annotated[
    str,
    typer.Argument(envvar="ZFORM_SCENARIO", metavar="SCENARIO", help="built-in name or TOML path"),
]


def _split(value: str | None) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip()) if value else ()


# Injected faults (zform.runtime.faults.FaultConfig): the runtime twins of `zform sim`'s
# --loss/--delay/--jitter, applied on receive to the --fault-topics (default: plans).
LossOpt = Annotated[
    float,
    typer.Option(
        envvar="ZFORM_LOSS",
        metavar="P",
        help="injected loss probability of received plans, [0, 1); with no fault option "
        "given, the agents take the scenario's [network] section",
    ),
]
DelayOpt = Annotated[
    float,
    typer.Option(
        envvar="ZFORM_DELAY_MS", metavar="MS", help="injected delay of received plans, ms"
    ),
]
JitterOpt = Annotated[
    float,
    typer.Option(
        envvar="ZFORM_JITTER_MS", metavar="MS", help="injected delay jitter: delay ± jitter, ms"
    ),
]
BurstOpt = Annotated[
    float,
    typer.Option(
        envvar="ZFORM_BURST",
        metavar="N",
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
        metavar="TOPICS",
        help="topics the faults hit (comma-separated: plan, cmd, mocap, ack, world, trade)",
    ),
]


def _faults(
    loss: float, delay: float, jitter: float, burst: float, topics: str, *, seed: int = 0
) -> FaultConfig:
    """A validated FaultConfig (exit 2 on a bad value)."""
    from zform.runtime.faults import FaultConfig

    with _bad_input():
        return FaultConfig(
            loss=loss,
            delay_ms=delay,
            jitter_ms=jitter,
            seed=seed,
            topics=_split(topics),
            burst_messages=burst,
        )


def _network(
    sc: Scenario, loss: float, delay: float, jitter: float, burst: float
) -> tuple[float, float, float, float]:
    """The agents' injected faults: the options when any is given, else the scenario's
    ``[network]`` section (as ``zform sim`` flies it)."""
    if loss or delay or jitter or burst:
        return loss, delay, jitter, burst
    net = sc.network
    return net.loss, net.delay_ms, net.jitter_ms, net.burst_messages


def _session(spec: ProcessSpec) -> TransportConfig:
    """The Zenoh session of the process of ``spec`` (exit 2 on a bad value)."""
    with _bad_input():
        return spec.transport_config()


# Realtime scheduling (zform.runtime.realtime): SCHED_FIFO at this priority, 0 = default.
RtPriorityOpt = Annotated[
    int,
    typer.Option(
        "--rt-priority",
        envvar="ZFORM_RT_PRIORITY",
        metavar="PRIORITY",
        help="run at this SCHED_FIFO realtime priority, 1..98 (0: default scheduler); needs "
        "CAP_SYS_NICE or ulimit -r, else a warning and the default scheduler",
    ),
]


# Behaviour switches of the processes (zform.runtime.settings).
HealthFileOpt = Annotated[
    Path | None,
    typer.Option(
        "--health-file",
        envvar=HEALTH_FILE_ENV,
        metavar="PATH",
        help="touch this file about once a second while the process is healthy on Zenoh "
        "(a container's HEALTHCHECK reads its age)",
    ),
]
PhysicsOpt = Annotated[
    Physics,
    typer.Option(
        envvar="ZFORM_PHYSICS",
        metavar=_choices(Physics),
        help="the world's 1 kHz tick: the compiled kernel (numba) or numpy calls (the "
        "reference it is tested against)",
    ),
]
AlignedReplansOpt = Annotated[
    bool,
    typer.Option(
        envvar="ZFORM_ALIGNED_REPLANS",
        help="realtime: replan on the 40 Hz ticks themselves, not on each robot's staggered "
        "frame (lockstep always aligns them, as zform sim does)",
    ),
]
MocapIntakeOpt = Annotated[
    MocapIntake,
    typer.Option(
        envvar="ZFORM_MOCAP_INTAKE",
        metavar=_choices(MocapIntake),
        help="how the control loop receives its poses: Zenoh's own ring wakes it, or a "
        "Python callback per pose hands them on",
    ),
]


# The agents' replan threads (zform.runtime.realtime.planning_priority): default one below.
PlanPriorityOpt = Annotated[
    int | None,
    typer.Option(
        "--plan-priority",
        envvar="ZFORM_PLAN_PRIORITY",
        metavar="PRIORITY",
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
        metavar="PATH",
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
        if role not in ("probe", "operator") and (
            creds.role != role or creds.robot_id != robot_id
        ):
            raise InvalidParameter(
                f"credentials {credentials} belong to {creds.principal!r}, not to this {role}"
                + (f" (id {robot_id})" if role == "agent" else "")
            )
        settings = security.transport_settings(creds)
        if role == "operator" and creds.role != "operator":
            raise InvalidParameter(
                f"credentials {credentials} belong to {creds.principal!r}; only the operator "
                "may command the team"
            )
        if role in ("probe", "operator"):
            settings = {"user": creds.user, "password": creds.password, "mode": "client"}
        if settings["mode"] == "client" and cfg.listen:
            raise InvalidParameter(
                f"a secure {role} is a client and listens on nothing; drop --listen "
                f"{','.join(cfg.listen)} (or unset ZFORM_LISTEN)"
            )
        return replace(cfg, **settings)


@_command("The world process: physics, mocap, safety, the report.")
def world(
    scenario: ScenarioEnvArg,
    clock: ClockOpt = Clock.realtime,
    endpoint: EndpointOpt = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    multicast: ScoutOpt = False,
    gossip: GossipOpt = True,
    report: Annotated[
        Path | None,
        typer.Option(envvar="ZFORM_REPORT", metavar="PATH", help="write the report JSON here"),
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
    startup_timeout: Annotated[
        float, typer.Option(metavar="SECONDS", help="wait this long for all agents, s")
    ] = 30.0,
    await_recorder: Annotated[
        bool,
        typer.Option(
            "--await-recorder",
            help="also wait (within --startup-timeout) for a recorder to subscribe, so the "
            "recording starts with the flight",
        ),
    ] = False,
    credentials: CredentialsOpt = None,
    loss: LossOpt = 0.0,
    delay: DelayOpt = 0.0,
    jitter: JitterOpt = 0.0,
    burst: BurstOpt = 0.0,
    fault_topics: FaultTopicsOpt = "plan",
    rt_priority: RtPriorityOpt = 0,
    physics: PhysicsOpt = Physics.compiled,
    health_file: HealthFileOpt = None,
) -> None:
    """The world process: physics of every vehicle, mocap at 150 Hz, safety, the report."""
    from zform.runtime.process_spec import WorldSpec

    with _bad_input():
        spec = WorldSpec(
            scenario=scenario,
            clock=clock.value,
            endpoint=endpoint,
            listen=_split(listen),
            connect=_split(connect),
            multicast=multicast,
            gossip=gossip,
            mode="router" if router else "peer",
            report=report,
            swarm=swarm,
            seed=seed,
            range_m=h,
            startup_timeout_s=startup_timeout,
            await_recorder=await_recorder,
            credentials=credentials,
            faults=_faults(loss, delay, jitter, burst, fault_topics),
            rt_priority=rt_priority,
            settings=WorldSettings(physics=physics, health_file=health_file),
        )
    _run_world(spec)


def _run_world(spec: WorldSpec) -> None:
    """Fly the world process of ``spec``; exit 1 unless its verdict passes."""
    from zform.records import json_text
    from zform.runtime.transport import exit_on_signals
    from zform.runtime.world_process import WorldProcess

    sc = _load(spec.scenario, range_m=spec.range_m)
    _check_output("--report", spec.report)
    cfg = _secure(_session(spec), spec.credentials, role="world")
    # Faulting the world's plan view only blinds the referee (swap and slot-conflict
    # counts), so `zform up` never passes faults to it.
    cfg = replace(cfg, faults=spec.faults)
    exit_on_signals()
    with _bad_input():
        wp = WorldProcess(
            sc,
            cfg,
            clock=spec.clock,
            seed=spec.seed,
            report_path=spec.report,
            startup_timeout_s=spec.startup_timeout_s,
            await_recorder=spec.await_recorder,
            rt_priority=spec.rt_priority,
            settings=spec.settings,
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


@_command("One robot's process: estimation, planning, control.")
def agent(
    scenario: ScenarioEnvArg,
    robot_id: Annotated[
        int, typer.Option("--id", envvar="ZFORM_ID", metavar="ID", help="robot id, 1..N")
    ],
    endpoint: EndpointOpt = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    multicast: ScoutOpt = False,
    clock: ClockOpt = Clock.realtime,
    swarm: SwarmOpt = "zform",
    seed: SeedOpt = 0,
    h: RangeOpt = None,
    gossip: GossipOpt = True,
    mode: Annotated[
        Mode,
        typer.Option(
            envvar="ZFORM_MODE",
            metavar=_choices(Mode),
            help="peer (peer-to-peer), client (through a router) or router",
        ),
    ] = Mode.peer,
    stats: Annotated[
        Path | None,
        typer.Option(
            envvar="ZFORM_STATS", metavar="PATH", help="write agent counters here at exit"
        ),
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
    aligned_replans: AlignedReplansOpt = False,
    mocap_intake: MocapIntakeOpt = MocapIntake.ring,
    health_file: HealthFileOpt = None,
) -> None:
    """One robot: estimation, planning at 40 Hz, trades, SE(3) control, over Zenoh."""
    from zform.runtime.process_spec import AgentSpec

    with _bad_input():
        spec = AgentSpec(
            scenario=scenario,
            robot_id=robot_id,
            endpoint=endpoint,
            listen=_split(listen),
            connect=_split(connect),
            multicast=multicast,
            clock=clock.value,
            swarm=swarm,
            seed=seed,
            range_m=h,
            gossip=gossip,
            mode=mode.value,
            stats=stats,
            credentials=credentials,
            faults=_faults(loss, delay, jitter, burst, fault_topics),
            scoped=scoped,
            rt_priority=rt_priority,
            plan_priority=plan_priority,
            safety=safety,
            settings=AgentSettings(
                aligned_replans=aligned_replans, mocap_intake=mocap_intake, health_file=health_file
            ),
        )
    _run_agent(spec)


def _run_agent(spec: AgentSpec) -> None:
    """Fly the agent process of ``spec`` until the world is done."""
    from zform.runtime.agent_process import AgentProcess
    from zform.runtime.transport import exit_on_signals

    sc = _load(spec.scenario, range_m=spec.range_m, safety=spec.safety)
    _check_output("--stats", spec.stats)
    cfg = _secure(_session(spec), spec.credentials, role="agent", robot_id=spec.robot_id)
    f = spec.faults  # with no loss, delay, jitter or burst: the scenario's [network] section
    loss, delay, jitter, burst = _network(sc, f.loss, f.delay_ms, f.jitter_ms, f.burst_messages)
    with _bad_input():
        faults = replace(f, loss=loss, delay_ms=delay, jitter_ms=jitter, burst_messages=burst)
    cfg = replace(cfg, faults=faults)
    exit_on_signals()
    with _bad_input():
        ap = AgentProcess(
            sc,
            spec.robot_id,
            cfg,
            seed=spec.seed,
            lockstep=spec.clock == "lockstep",
            stats_path=spec.stats,
            scoped=spec.scoped,
            rt_priority=spec.rt_priority,
            plan_priority=spec.plan_priority,
            settings=spec.settings,
        )
    with ap:
        ap.run()


@_command("Record a flying team to MCAP and/or serve it live to Foxglove.")
def record(
    scenario: ScenarioEnvArg,
    endpoint: EndpointOpt = None,
    listen: ListenOpt = None,
    connect: ConnectOpt = None,
    multicast: ScoutOpt = False,
    swarm: SwarmOpt = "zform",
    gossip: GossipOpt = True,
    mode: Annotated[
        Mode,
        typer.Option(
            envvar="ZFORM_MODE", metavar=_choices(Mode), help="peer or client (through a router)"
        ),
    ] = Mode.peer,
    credentials: CredentialsOpt = None,
    mcap: Annotated[
        Path | None, typer.Option(metavar="PATH", help="write the flight to this MCAP file")
    ] = None,
    foxglove: Annotated[
        bool, typer.Option("--foxglove", help="serve the flight live (Foxglove WebSocket)")
    ] = False,
    foxglove_port: FoxglovePortOpt = DEFAULT_LIVE_PORT,
    report: Annotated[
        Path | None, typer.Option(metavar="PATH", help="write what was recorded here (JSON)")
    ] = None,
    max_wall: Annotated[
        float | None,
        typer.Option(min=0.0, metavar="SECONDS", help="stop after this long even if still flying"),
    ] = None,
) -> None:
    """Hear a team as a monitor and record its flight until the world ends the run."""
    from zform.recording.recorder import TeamRecorder
    from zform.recording.sink import FoxgloveSink, RecordingError
    from zform.records import as_json, write_json_atomic
    from zform.runtime.process_spec import RecorderSpec
    from zform.runtime.recorder_process import RecorderProcess
    from zform.runtime.transport import exit_on_signals

    if mcap is None and not foxglove:
        _fail("nothing to do: pass --mcap PATH, --foxglove, or both")
    _check_output("--mcap", mcap)
    _check_output("--report", report)
    with _bad_input():
        spec = RecorderSpec(
            scenario=scenario,
            endpoint=endpoint,
            listen=_split(listen),
            connect=_split(connect),
            multicast=multicast,
            swarm=swarm,
            gossip=gossip,
            mode=mode.value,
            credentials=credentials,
            mcap=mcap,
            live_port=foxglove_port if foxglove else None,
            report=report,
        )
    sc = _load(spec.scenario)
    cfg = _secure(_session(spec), spec.credentials, role="probe")
    exit_on_signals()
    ids = list(range(1, sc.robots + 1))
    try:
        sink = FoxgloveSink(
            ids,
            sc.formation.effective_diameter_m,
            mcap_path=spec.mcap,
            live_port=spec.live_port,
            metadata={"source": "zform record", "scenario": sc.name, "swarm": spec.swarm},
        )
    except RecordingError as exc:
        _fail(exc)
    transitions = [(s.start_s, s.shape) for s in sc.transitions]
    recorder = TeamRecorder(sink, ids, sc.planner.horizon_s, transitions)
    proc = RecorderProcess(sc, cfg, recorder, path=spec.mcap, live_port=sink.live_port)
    try:
        with proc:
            result = proc.run(max_wall_s=max_wall)
    finally:
        if spec.report is not None:
            write_json_atomic(spec.report, as_json(proc.report()))
    console.print(
        f"recorded {result.heard.mocap} poses, {result.heard.plans} plans"
        + (f" to {spec.mcap}" if spec.mcap else "")
    )


@_command("Write the Foxglove layout of zform's channels.")
def layout(
    robots: Annotated[
        int, typer.Option(min=1, max=1024, metavar="N", help="robots the layout names (ids 1..N)")
    ] = 16,
    output: Annotated[
        Path | None, typer.Option(metavar="PATH", help="write it here instead of stdout")
    ] = None,
) -> None:
    """Write a Foxglove layout (3-D team view, shape error, separation, events) as JSON."""
    from zform.recording.layout import layout_json

    text = layout_json(robots)
    if output is None:
        sys.stdout.write(text)
        return
    _check_output("--output", output)
    output.write_text(text)
    console.print(f"layout written: {output}", soft_wrap=True)


# ---------------------------------------------------------------------------- zform up


def _actions(kind: str, texts: list[str] | None, robots: int) -> list[Action]:
    """``--kill``/``--stop`` ID@SECONDS, checked against the team (exit 2 naming the ids)."""
    from zform.runtime.launcher import Action

    out = []
    for text in texts or []:
        with _bad_input():
            action = Action.parse(kind, text)
        if not 0 <= action.robot_id <= robots:
            _fail(
                f"--{kind} {text}: no robot {action.robot_id}; robot ids are 1..{robots} "
                "(0: whoever leads at that time)"
            )
        if not (math.isfinite(action.at_s) and action.at_s >= 0.0):
            _fail(f"--{kind} {text}: SECONDS must be a time >= 0 from the start of the run")
        out.append(action)
    return out


class _Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached ``zform up``: unwind (stopping the team) and report."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _interruptible() -> Iterator[None]:
    """Ctrl-C (or SIGTERM) says so at once and raises :class:`_Interrupted`; the launcher's
    ``finally`` then stops every process it started. A second signal while the team stops is
    ignored, so that nothing cuts the cleanup short (it is bounded: SIGTERM, then SIGKILL)."""
    signums = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.getsignal(s) for s in signums}

    def handler(signum: int, frame: object) -> None:
        for s in signums:
            signal.signal(s, signal.SIG_IGN)
        console.print("interrupted: stopping the team", soft_wrap=True, highlight=False)
        raise _Interrupted(signum)

    for s in signums:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class UpView:
    """What ``zform up`` shows live: a start-up line until the world reports a robot alive,
    then the status table (robots, processes, roles, slots)."""

    def __init__(self, launcher: Launcher) -> None:
        self.launcher = launcher
        self.started = time.monotonic()
        self.flying = False

    def __call__(self) -> RenderableType:
        from rich.spinner import Spinner

        from zform.runtime.status import status_table

        live = self.launcher.live
        self.flying = self.flying or bool(live.alive)
        if self.flying:
            return status_table(self.launcher)
        exited = [
            f"{name} exited {p.returncode}"
            for name, p in self.launcher.procs.items()
            if p.poll() is not None
        ]
        text = (
            f"starting: waiting for the world and {self.launcher.agents} agents "
            f"({time.monotonic() - self.started:.0f} s)"
        )
        return Spinner("dots", text + ("; " + ", ".join(exited) if exited else ""))


def _fly(launcher: Launcher, *, quiet: bool) -> dict[str, Any]:
    """Run the launcher, with the live view on a terminal; returns the report."""
    if quiet or not console.is_terminal:
        return launcher.run()
    from rich.live import Live

    view = UpView(launcher)
    with Live(view(), console=console, refresh_per_second=4, transient=False) as live:
        return launcher.run(on_tick=lambda _: live.update(view()))


@_command("Fly the world and N agents as processes on loopback.")
def up(
    scenario: Annotated[
        str, typer.Argument(metavar="SCENARIO", help="built-in name or TOML path")
    ] = "square-to-line",
    agents: Annotated[
        int | None,
        typer.Option(min=1, metavar="N", help="number of agents (default: the scenario's robots)"),
    ] = None,
    clock: ClockOpt = Clock.realtime,
    kill_leader_at: Annotated[
        float | None,
        typer.Option(min=0.0, metavar="SECONDS", help="SIGKILL whoever leads at this time, s"),
    ] = None,
    kill: Annotated[
        list[str] | None,
        typer.Option(
            metavar="ID@SECONDS", help="SIGKILL robot ID (1..N, 0: the leader) at SECONDS"
        ),
    ] = None,
    stop: Annotated[
        list[str] | None,
        typer.Option(
            metavar="ID@SECONDS", help="SIGSTOP robot ID (1..N, 0: the leader) at SECONDS"
        ),
    ] = None,
    seed: Annotated[int, typer.Option(metavar="N", help="seed of the initial assignment")] = 0,
    json_path: JsonOpt = None,
    plots: Annotated[
        Path | None, typer.Option(metavar="DIR", help="write plots into this folder")
    ] = None,
    workdir: Annotated[
        Path | None, typer.Option(metavar="DIR", help="logs and per-process files")
    ] = None,
    quiet: Annotated[bool, typer.Option(help="no live status table")] = False,
    credentials: Annotated[
        Path | None,
        typer.Option(
            metavar="DIR",
            help="secure profile: the team folder from `zform secure init`; each process gets "
            "its own credentials file (world = router + ACL, agents = clients)",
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
        Topology,
        typer.Option(
            envvar="ZFORM_TOPOLOGY",
            metavar=_choices(Topology),
            help="mesh (every process a peer of every other) or star (the world routes, the "
            "agents are its clients; the secure profile is always a star)",
        ),
    ] = Topology.mesh,
    physics: PhysicsOpt = Physics.compiled,
    aligned_replans: AlignedReplansOpt = False,
    mocap_intake: MocapIntakeOpt = MocapIntake.ring,
    record: Annotated[
        bool,
        typer.Option(
            "--record/--no-record",
            help="record the flight to MCAP (a recorder process; docs/recording.md)",
        ),
    ] = True,
    mcap: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="the recording's file, never overwritten (default: beside --json, replaced with "
            "the report; else <scenario>-<time>.mcap here)",
        ),
    ] = None,
    foxglove: Annotated[
        bool, typer.Option("--foxglove", help="serve the flight live to Foxglove (WebSocket)")
    ] = False,
    foxglove_port: FoxglovePortOpt = DEFAULT_LIVE_PORT,
) -> None:
    """Start the world and N agents as separate processes on loopback and fly the scenario.

    With --rt-priority P the agents run at SCHED_FIFO priority P and the world one above;
    the agents' replans run at --plan-priority (default P - 1). Ctrl-C stops the team and
    still writes the (partial) report; the exit code is then 130.
    """
    from zform.cli.report import print_up_summary
    from zform.errors import InvalidParameter
    from zform.records import write_json_atomic
    from zform.runtime.launcher import Action, Launcher
    from zform.runtime.report import parse_team_report

    sc = _load(scenario, safety=safety)
    n = agents or sc.robots
    if n != sc.robots:
        _fail(
            f"--agents {n}: {sc.name} flies {sc.robots} robots; omit --agents or pass {sc.robots}"
        )
    actions = _actions("kill", kill, n) + _actions("stop", stop, n)
    if kill_leader_at is not None:
        actions.append(Action("kill", 0, kill_leader_at))
    _check_output("--json", json_path)
    _check_output("--plots", plots, folder=True)
    _check_output("--workdir", workdir, folder=True)
    if mcap is not None and not record:
        _fail("--mcap with --no-record: choose one")
    if record and mcap is None and json_path is not None:
        # Beside the report, and replaced with it: the two describe the same run.
        mcap = json_path.with_suffix(".mcap")
        if mcap.is_file():
            mcap.unlink()
    elif record and mcap is None:
        mcap = Path(f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    _check_output("--mcap", mcap)
    if mcap is not None and mcap.exists():
        _fail(f"--mcap {mcap}: the file exists (a recording is never overwritten)")
    if credentials is not None:
        from zform.runtime.security import load_team

        with _bad_input():
            team = load_team(credentials)
            if team.agents < n:
                raise InvalidParameter(f"{credentials} holds credentials for {team.agents} robots")
    loss, delay, jitter, burst = _network(sc, loss, delay, jitter, burst)
    with _bad_input():
        launcher = Launcher(
            scenario,
            sc,
            agents=n,
            clock=clock.value,
            actions=actions,
            seed=seed,
            workdir=workdir,
            faults=_faults(loss, delay, jitter, burst, fault_topics, seed=seed),
            credentials=credentials,
            scoped=scoped,
            rt_priority=rt_priority,
            plan_priority=plan_priority,
            topology=topology.value,
            safety=safety,
            agent_settings=AgentSettings(
                aligned_replans=aligned_replans, mocap_intake=mocap_intake
            ),
            world_settings=WorldSettings(physics=physics),
            mcap=mcap,
            live_port=foxglove_port if foxglove else None,
        )
    if foxglove:
        console.print(f"Foxglove: open ws://127.0.0.1:{foxglove_port} (docs/recording.md)")
    console.print(
        f"zform up: world + {n} agents, swarm {launcher.swarm}, seed peer {launcher.endpoint}, "
        f"logs in {launcher.workdir}"
        + (" (kept only if the run fails)" if workdir is None else ""),
        soft_wrap=True,
    )
    # Ctrl-C or SIGTERM unwinds through the launcher, which stops every process it started
    # (the default action would end this process and leave the team flying), then reports.
    interrupted: int | None = None
    with _interruptible():
        try:
            doc = _fly(launcher, quiet=quiet)
        except _Interrupted as exc:
            interrupted = exc.signum
            # Again, in case the signal came while the launcher was already stopping the
            # team at the end of the run (idempotent: stopped processes are skipped).
            launcher.stop_all()
            # The world wrote its report so far (marked partial) on its SIGTERM.
            doc = launcher.report()
            doc.setdefault("partial", True)
    if json_path is not None:
        write_json_atomic(json_path, doc)
    if plots is not None:
        from zform.cli.plots import plot_recording

        for p in plot_recording(
            plots, doc.get("scenario", scenario), launcher.workdir / "report.npz", sc
        ):
            console.print(f"plot written: {p}")
    # A document without a summary is no report: the world died before writing one.
    print_up_summary(parse_team_report(doc) if doc.get("summary") else None, Console())
    rec = doc.get("runtime", {}).get("recording")
    if rec and rec.get("path"):
        console.print(f"recording written: {rec['path']}", soft_wrap=True)
    if interrupted is not None:
        if launcher.temporary_workdir:
            console.print(f"logs kept in {launcher.workdir}", soft_wrap=True)
        raise typer.Exit(128 + interrupted)
    s = doc.get("summary", {})
    if not _passed(s):
        if launcher.temporary_workdir:
            console.print(f"logs kept in {launcher.workdir}", soft_wrap=True)
        raise typer.Exit(1)
    launcher.discard_workdir()  # the report and the plots are written


@_command("Exit 0 if ROLE/ID of the swarm is alive (HEALTHCHECK).")
def health(
    swarm: SwarmOpt = "zform",
    role: Annotated[
        Role,
        typer.Option(
            envvar="ZFORM_ROLE",
            metavar=_choices(Role),
            help="the presence to look for (a world, an agent, ...)",
        ),
    ] = Role.agent,
    robot_id: Annotated[
        int,
        typer.Option("--id", envvar="ZFORM_ID", metavar="ID", help="robot id (0 for the world)"),
    ] = 0,
    endpoint: EndpointOpt = None,
    connect: ConnectOpt = None,
    timeout: Annotated[
        float, typer.Option(metavar="SECONDS", help="seconds to wait for the answer")
    ] = 2.0,
    credentials: CredentialsOpt = None,
) -> None:
    """Exit 0 if the process ROLE/ID of the swarm is alive on Zenoh (for HEALTHCHECK)."""
    from zform.runtime import keys
    from zform.runtime.transport import Transport, TransportConfig

    con = _split(connect) + ((endpoint,) if endpoint else ())
    with _bad_input():
        probe = TransportConfig(swarm=swarm, connect=con)
    cfg = _secure(probe, credentials, role="probe")
    with _bad_input():
        key = keys.presence(swarm, role.value, robot_id)
    with Transport(cfg) as t:
        found = t.get_presence(key, timeout_s=timeout)
    if not found:
        raise typer.Exit(1)


secure_app = typer.Typer(
    no_args_is_help=True,
    context_settings=HELP_OPTIONS,
    rich_markup_mode=None,
    help="Secure profile: Zenoh user/password authentication and access control for a team.",
)
app.add_typer(
    secure_app, name="secure", short_help="Secure profile: authentication and access control."
)


@secure_app.command(
    "init", cls=Command, short_help="Write a team's credentials, dictionary and ACL."
)
def secure_init(
    folder: Annotated[
        Path, typer.Argument(metavar="FOLDER", help="folder to write the team's files into")
    ],
    swarm: Annotated[
        str, typer.Option(metavar="NAME", help="swarm name the ACL is written for")
    ] = "zform",
    agents: Annotated[
        int, typer.Option(min=1, max=1000, metavar="N", help="number of robots, ids 1..N")
    ] = 4,
    force: Annotated[bool, typer.Option(help="overwrite existing files")] = False,
) -> None:
    """Write a team's credentials: one file per principal, the dictionary and the ACL.

    \b
    Files in FOLDER (secrets mode 0600, passwords from Python's `secrets`):
      world.json, robot-1.json .. robot-N.json, monitor.json, operator.json
          one per principal: {"format": "zform-credentials/1", "swarm",
          "principal", "role" (world|agent|monitor|operator), "robot_id", "user",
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
    presence tokens, and receives only its own mocap. Only the operator
    may command the team: zform cmd ... --credentials FOLDER/operator.json.
    """
    from zform.runtime.security import init_team

    _check_output("FOLDER", folder, folder=True)
    with _bad_input():
        team = init_team(folder, swarm=swarm, agents=agents, force=force)
    typer.echo(f"team {team.swarm!r}: world + {team.agents} robots + monitor in {team.folder}")


@_command("Fly a scenario under malformed messages (lockstep).")
def fuzz(
    scenario: ScenarioArg,
    messages: Annotated[
        int, typer.Option(min=1, max=10_000_000, metavar="N", help="malformed messages to send")
    ] = 100_000,
    seed: Annotated[
        int, typer.Option(metavar="N", help="seed of the fuzzer and of the initial assignment")
    ] = 0,
    json_path: Annotated[
        Path | None, typer.Option("--json", metavar="PATH", help="write the JSON result here")
    ] = None,
    workdir: Annotated[
        Path | None, typer.Option(metavar="DIR", help="logs and per-process files")
    ] = None,
) -> None:
    """Fly the scenario (world + agents as processes, lockstep) under malformed messages;
    exit 0 only with no crash, every message counted by reason, and no collision."""
    from rich.table import Table

    from zform.records import write_json_atomic
    from zform.tooling.fuzz import run_fuzz

    sc = _load(scenario)
    _check_output("--json", json_path)
    _check_output("--workdir", workdir, folder=True)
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
        _error(f"fuzzer: {result['fuzzer_error']}")
    if not result["ok"]:
        raise typer.Exit(1)


@_command("List the built-in scenarios.")
def scenarios() -> None:
    """List the built-in scenarios."""
    from zform.scenario import builtin_names
    from zform.scenario_file import load_scenario

    for name in builtin_names():
        sc = load_scenario(name)
        typer.echo(f"{name:18s} {sc.robots:3d} robots  {sc.description}")


@_command("Print the JSON Schema of the scenario or vehicle file format.")
def schema(
    what: Annotated[
        FileFormat,
        typer.Argument(metavar="FORMAT", help="the file format: scenario or vehicle"),
    ],
    output: Annotated[
        Path | None,
        typer.Option("--output", metavar="PATH", help="write the schema here, not to stdout"),
    ] = None,
) -> None:
    """Print the JSON Schema of a scenario or vehicle file (docs/contributing.md §4).

    An editor that reads JSON Schema completes and checks the TOML with it: each field with
    its description and units, range or choices, and default.
    """
    from zform.records import json_text, write_text_atomic

    _check_output("--output", output)
    if what is FileFormat.scenario:
        from zform.scenario_file import json_schema
    else:
        from zform.vehicle.params_file import json_schema
    text = json_text(json_schema()) + "\n"
    if output is None:
        typer.echo(text, nl=False)
    else:
        write_text_atomic(output, text)
        console.print(f"{output}: JSON Schema of the {what.value} file written", soft_wrap=True)

# ============================================================================ operator commands
# `zform cmd ...`: send one command to a flying team's command host (docs/runtime.md §10),
# print its reply; exit 0 accepted, 1 refused, 3 no reply in time, 2 bad input.

cmd_app = typer.Typer(
    no_args_is_help=True,
    context_settings=HELP_OPTIONS,
    rich_markup_mode=None,
    help="Command a flying team: a new shape, goto, hold or land (exit 1 refused, 3 no reply).",
)
app.add_typer(cmd_app, name="cmd", short_help="Command a flying team: shape, goto, hold, land.")

#: `zform cmd` exit code when no host answered within --timeout.
NO_REPLY_EXIT = 3


@dataclass(frozen=True)
class _Operator:
    """The connection options of `zform cmd`, for its subcommands."""

    swarm: str
    endpoint: str | None
    connect: str | None
    credentials: Path | None
    timeout: float
    issuer: str


@cmd_app.callback()
def _cmd_options(
    ctx: typer.Context,
    swarm: SwarmOpt = "zform",
    endpoint: EndpointOpt = None,
    connect: ConnectOpt = None,
    credentials: CredentialsOpt = None,
    timeout: Annotated[
        float,
        typer.Option(min=0.1, metavar="SECONDS", help="seconds to wait for the host's reply"),
    ] = 3.0,
    issuer: Annotated[
        str, typer.Option(metavar="NAME", help="who sends the command (in the host's log)")
    ] = "operator",
) -> None:
    """Send one command to the team of --swarm (the seed endpoint `zform up` prints)."""
    ctx.obj = _Operator(swarm, endpoint, connect, credentials, timeout, issuer)


def _send(ctx: typer.Context, kind: str, **fields: Any) -> None:
    from zform.runtime.operator import operator_command, send_command
    from zform.runtime.transport import Transport, TransportConfig

    op: _Operator = ctx.obj
    con = _split(op.connect) + ((op.endpoint,) if op.endpoint else ())
    with _bad_input():
        cfg = TransportConfig(swarm=op.swarm, connect=con, mode="client")
        command = operator_command(kind, issuer=op.issuer, **fields)
    cfg = _secure(cfg, op.credentials, role="operator")
    from zform.errors import TransportError

    try:
        with Transport(cfg) as t:
            reply = send_command(t, op.swarm, command, timeout_s=op.timeout)
    except TransportError as exc:
        _error(f"cannot reach the team of swarm {op.swarm!r}: {exc}")
        raise typer.Exit(NO_REPLY_EXIT) from None
    if reply is None:
        _error(f"no reply from the team of swarm {op.swarm!r} within {op.timeout:g} s")
        raise typer.Exit(NO_REPLY_EXIT)
    if not reply.accepted:
        _error(f"refused ({reply.reason}) by robot {reply.host}: {reply.detail}")
        raise typer.Exit(1)
    typer.echo(f"accepted by robot {reply.host}: {reply.detail}")


def _shape_params(texts: list[str] | None) -> dict[str, float]:
    out: dict[str, float] = {}
    for text in texts or []:
        name, sep, value = text.partition("=")
        try:
            if not sep or not name:
                raise ValueError
            out[name] = float(value)
        except ValueError:
            _fail(f"shape parameter {text!r}: expected NAME=VALUE (spacing=1.0)")
    return out


@cmd_app.command("shape", cls=Command, short_help="Change to a library shape.")
def cmd_shape(
    ctx: typer.Context,
    name: Annotated[str, typer.Argument(metavar="NAME", help="library shape (line, polygon...)")],
    params: Annotated[
        list[str] | None,
        typer.Argument(metavar="PARAMS", help="the shape's parameters, NAME=VALUE each"),
    ] = None,
    duration: Annotated[
        float, typer.Option(min=0.0, metavar="SECONDS", help="length of the shape change")
    ] = 5.0,
) -> None:
    """Change the formation to shape NAME over --duration seconds."""
    _send(ctx, "shape", shape=name, params=_shape_params(params), duration_s=duration)


@cmd_app.command("goto", cls=Command, short_help="Move the group reference to a point.")
def cmd_goto(
    ctx: typer.Context,
    x: Annotated[float, typer.Argument(metavar="X", help="m")],
    y: Annotated[float, typer.Argument(metavar="Y", help="m")],
    z: Annotated[float, typer.Argument(metavar="Z", help="m")],
    yaw: Annotated[
        float | None, typer.Argument(metavar="YAW", help="rad (default: keep the yaw)")
    ] = None,
    speed: Annotated[
        float, typer.Option(min=0.0, metavar="M/S", help="peak speed of the group reference")
    ] = 0.5,
) -> None:
    """Move the group reference to X Y Z (and YAW), arriving at rest."""
    _send(
        ctx,
        "goto",
        target=(x, y, z, yaw if yaw is not None else 0.0),
        keep_yaw=yaw is None,
        speed_mps=speed,
    )


@cmd_app.command("hold", cls=Command, short_help="Bring the group reference to a stop.")
def cmd_hold(ctx: typer.Context) -> None:
    """Bring the group reference to a smooth stop ahead of where it is."""
    _send(ctx, "hold")


@cmd_app.command("land", cls=Command, short_help="Descend to the floor of the flight box.")
def cmd_land(ctx: typer.Context) -> None:
    """Descend the formation to just above the floor of the flight box, where it holds."""
    _send(ctx, "land")



def main() -> None:  # pragma: no cover - console entry point
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
