"""What starts a zform process: one typed spec of a world or an agent, and its command line.

A :class:`WorldSpec` or an :class:`AgentSpec` holds everything its process is told: the
scenario, the swarm, its Zenoh links, its output file, the clock, its settings
(:mod:`zform.runtime.settings`), injected faults, credentials and realtime priority.
:meth:`FlightSpec.argv` is the one place that turns it into the arguments of ``zform world``
or ``zform agent``, whose options parse them back into an equal spec (:mod:`zform.cli.main`).
The launcher (``zform up``) spawns ``python -m zform`` with them, and the Compose generator
(``docker/make-compose.py``) writes them as each service's ``command:``.

An option is written only where its field differs from the field's default, and every
default is the option's own: the process sees the same value as long as its environment sets
none of the options' variables. The launcher starts its children without any ``ZFORM_*``
variable; a Compose service sets some on purpose (the swarm and the links, see
docker/README.md). Its ``command:`` puts Compose placeholders (``${ZFORM_CLOCK:-realtime}``)
in the scenario, clock and endpoint fields, which the spec passes on as they are: Compose
substitutes them and the process checks the values.

:class:`ProcessSpec`, the fields every process of a team has (its swarm and its Zenoh links),
also describes the programs that stand in for a world or an agent (``zform bench floor``),
which take their spec as JSON (:meth:`ProcessSpec.to_json`).

This module imports the standard library alone (and zform modules that do the same), so that
the Compose generator runs where zform's dependencies are not installed.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, replace
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Self

from zform.errors import InvalidParameter
from zform.runtime.faults import NO_FAULTS, FaultConfig
from zform.runtime.realtime import check_priority, planning_priority
from zform.runtime.settings import (
    DEFAULT_AGENT_SETTINGS,
    DEFAULT_WORLD_SETTINGS,
    AgentSettings,
    WorldSettings,
)

if TYPE_CHECKING:
    from zform.runtime.transport import TransportConfig

__all__ = ["AgentSpec", "FlightSpec", "ProcessSpec", "RecorderSpec", "WorldSpec"]

WORLD_MODES = ("peer", "router")
"""Zenoh modes a world takes (``zform world --router``): a peer, or the router of a star."""

# The injected faults' options (zform.runtime.faults.FaultConfig), field by field; their seed
# is no option: each process draws from its spec's seed + its robot id.
_FAULT_OPTIONS = (
    ("loss", "--loss"),
    ("delay_ms", "--delay"),
    ("jitter_ms", "--jitter"),
    ("burst_messages", "--burst"),
    ("topics", "--fault-topics"),
)


# The options of ProcessSpec's links, in the order argv() writes them.
_LINK_OPTIONS = (
    ("endpoint", "--endpoint"),
    ("listen", "--listen"),
    ("connect", "--connect"),
    ("multicast", "--multicast"),
    ("gossip", "--gossip"),
    ("swarm", "--swarm"),
)


@dataclass(frozen=True, kw_only=True)
class ProcessSpec:
    """The swarm and the Zenoh links of one process of a team.

    Attributes
    ----------
    role : ``"world"`` or ``"agent"``, the subcommand (a class constant)
    swarm : swarm name: scopes every key
    mode : Zenoh session mode: ``"peer"``, ``"client"`` (through a router) or ``"router"``
    endpoint : the team's seed endpoint: the world listens on it, agents connect to it
    listen, connect : further endpoints to listen on and to connect to
    multicast : also discover peers by UDP multicast
    gossip : learn other peers through the seed and link to them (a mesh from one seed)
    """

    role: ClassVar[str]
    swarm: str = "zform"
    mode: str = "peer"
    endpoint: str | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = False
    gossip: bool = True

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                raise InvalidParameter(f"{name} must be a sequence of endpoints, got {value!r}")
            object.__setattr__(self, name, tuple(value))

    def transport_config(self) -> TransportConfig:
        """The Zenoh session of this process (without faults or credentials)."""
        from zform.runtime.transport import TransportConfig

        seed = (self.endpoint,) if self.endpoint else ()
        world = self.role == "world"
        return TransportConfig(
            swarm=self.swarm,
            mode=self.mode,
            listen=self.listen + (seed if world else ()),
            connect=self.connect + (() if world else seed),
            multicast_scouting=self.multicast,
            gossip=self.gossip,
        )

    def to_json(self) -> str:
        """This spec as JSON, field by field (read back by :meth:`from_json`)."""
        return json.dumps(_plain(self))

    @classmethod
    def from_json(cls, text: str) -> Self:
        """The spec of this class that :meth:`to_json` wrote."""
        spec: Self = _build(cls, json.loads(text))
        return spec


@dataclass(frozen=True, kw_only=True)
class FlightSpec(ProcessSpec):
    """A world or an agent flying a scenario: what the two have in common.

    Attributes
    ----------
    scenario : built-in scenario name or path to a TOML file
    clock : ``"realtime"`` or ``"lockstep"`` (zform.runtime.messages.CLOCKS)
    seed : seed of the initial assignment, and of the injected faults
    range_m : the communication range h, m; None: the scenario's
    credentials : this process's credentials file of ``zform secure init`` (secure profile)
    faults : injected on receive (:class:`~zform.runtime.faults.FaultConfig`); its seed is
        always this process's own stream, ``seed`` + robot id (the world's id is 0), whatever
        the given one. An agent whose faults lose and delay nothing (loss, delay, jitter and
        burst all 0) flies the scenario's ``[network]`` section on their topics.
    rt_priority : SCHED_FIFO priority of the process, 0 for the default scheduler
    """

    # Options written by argv() for the fields of every flight, in this order.
    _OPTIONS: ClassVar[tuple[tuple[str, str], ...]] = (
        ("clock", "--clock"),
        *_LINK_OPTIONS,
        ("seed", "--seed"),
        ("range_m", "--h"),
        ("credentials", "--credentials"),
        ("rt_priority", "--rt-priority"),
    )
    _HEAD: ClassVar[tuple[tuple[str, str], ...]] = ()  # a role's options before the others
    _TAIL: ClassVar[tuple[tuple[str, str], ...]] = ()  # and after them

    scenario: str
    clock: str = "realtime"
    seed: int = 0
    range_m: float | None = None
    credentials: Path | None = None
    faults: FaultConfig = NO_FAULTS
    rt_priority: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        check_priority(self.rt_priority)
        own = self.seed + self._robot_id()
        object.__setattr__(self, "faults", replace(self.faults, seed=own))

    def _robot_id(self) -> int:
        return 0

    def argv(self) -> list[str]:
        """The arguments of ``zform ROLE`` (``python -m zform ROLE ...``) that start this
        process: the role, the scenario, then an option for each field off its default."""
        out = [self.role, self.scenario]
        for name, flag in (*self._HEAD, *self._OPTIONS, *self._TAIL):
            value = getattr(self, name)
            if value != _default(self, name):
                out += _option(flag, value)
        for name, flag in _FAULT_OPTIONS:
            value = getattr(self.faults, name)
            if value != getattr(NO_FAULTS, name):
                out += _option(flag, value)
        return out + self._more_argv()

    def _more_argv(self) -> list[str]:
        return []


@dataclass(frozen=True, kw_only=True)
class WorldSpec(FlightSpec):
    """The world process (``zform world``): physics, mocap, safety, the report.

    Attributes
    ----------
    mode : ``"peer"``, or ``"router"`` when it routes for its agents (a star)
    report : where it writes the report JSON (and the recording beside it), or None
    startup_timeout_s : how long it waits for every agent, s
    await_recorder : also wait, within the same timeout, for a recorder's subscription to
        the team-wide mocap frame, so a recording starts with the flight
    settings : its behaviour switches (:class:`~zform.runtime.settings.WorldSettings`)
    """

    role: ClassVar[str] = "world"
    _TAIL: ClassVar[tuple[tuple[str, str], ...]] = (
        ("report", "--report"),
        ("startup_timeout_s", "--startup-timeout"),
        ("await_recorder", "--await-recorder"),
    )

    report: Path | None = None
    startup_timeout_s: float = 30.0
    await_recorder: bool = False
    settings: WorldSettings = DEFAULT_WORLD_SETTINGS

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in WORLD_MODES:
            raise InvalidParameter(
                f"a world's mode must be one of {WORLD_MODES}, got {self.mode!r}"
            )

    def _more_argv(self) -> list[str]:
        out = ["--router"] if self.mode == "router" else []
        return out + (self.settings.argv() if self.settings != DEFAULT_WORLD_SETTINGS else [])


@dataclass(frozen=True, kw_only=True)
class AgentSpec(FlightSpec):
    """One robot's process (``zform agent``): estimation, planning, control.

    Attributes
    ----------
    robot_id : the robot, 1..N
    stats : where it writes its counters at exit, or None
    scoped : neighbour-scoped plans (zform.team.zones)
    plan_priority : SCHED_FIFO priority of its replans, 1..rt_priority; None: one below
        rt_priority (zform.runtime.realtime.planning_priority)
    safety : its separation layer on or off; None: the scenario's ``[safety]``
    settings : its behaviour switches (:class:`~zform.runtime.settings.AgentSettings`)
    """

    role: ClassVar[str] = "agent"
    _HEAD: ClassVar[tuple[tuple[str, str], ...]] = (("robot_id", "--id"),)
    _TAIL: ClassVar[tuple[tuple[str, str], ...]] = (
        ("mode", "--mode"),
        ("stats", "--stats"),
        ("scoped", "--scoped"),
        ("plan_priority", "--plan-priority"),
        ("safety", "--safety"),
    )

    robot_id: int
    stats: Path | None = None
    scoped: bool = False
    plan_priority: int | None = None
    safety: bool | None = None
    settings: AgentSettings = DEFAULT_AGENT_SETTINGS

    def __post_init__(self) -> None:
        if isinstance(self.robot_id, bool) or not isinstance(self.robot_id, int):
            raise InvalidParameter(f"robot id must be an int, got {self.robot_id!r}")
        if self.robot_id < 1:
            raise InvalidParameter(f"robot id must be >= 1, got {self.robot_id}")
        super().__post_init__()
        planning_priority(self.rt_priority, self.plan_priority)

    def _robot_id(self) -> int:
        return self.robot_id

    def _more_argv(self) -> list[str]:
        return self.settings.argv() if self.settings != DEFAULT_AGENT_SETTINGS else []


@dataclass(frozen=True, kw_only=True)
class RecorderSpec(ProcessSpec):
    """The recorder (``zform record``): a monitor of the team that writes its flight to MCAP
    and/or serves it live to Foxglove (zform.recording).

    Attributes
    ----------
    scenario : the team's scenario (built-in name or TOML path)
    mcap : the MCAP file to write, or None
    live_port : port of the live Foxglove server on 127.0.0.1, or None
    report : where it writes its report (:class:`~zform.runtime.report.RecordingReport`)
    credentials : the monitor's credentials file (secure profile)
    """

    role: ClassVar[str] = "record"
    _OPTIONS: ClassVar[tuple[tuple[str, str], ...]] = (
        *_LINK_OPTIONS,
        ("mode", "--mode"),
        ("credentials", "--credentials"),
        ("mcap", "--mcap"),
        ("live_port", "--foxglove-port"),
        ("report", "--report"),
    )

    scenario: str
    mcap: Path | None = None
    live_port: int | None = None
    report: Path | None = None
    credentials: Path | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mcap is None and self.live_port is None:
            raise InvalidParameter("a recorder needs an MCAP path or a live port")

    def argv(self) -> list[str]:
        """The arguments of ``zform record`` that start this recorder."""
        out = [self.role, self.scenario]
        for name, flag in self._OPTIONS:
            value = getattr(self, name)
            if value != _default(self, name):
                out += _option(flag, value)
        return out + (["--foxglove"] if self.live_port is not None else [])


def _default(spec: ProcessSpec, name: str) -> object:
    """The default of field ``name`` (``MISSING`` for a required one: always written)."""
    return spec.__dataclass_fields__[name].default


def _option(flag: str, value: object) -> list[str]:
    """One option as argv: a switch on or off (``--x``, ``--no-x``), a comma-separated list,
    or a value."""
    if isinstance(value, bool):
        return [flag if value else "--no-" + flag.removeprefix("--")]
    if isinstance(value, tuple):
        return [flag, ",".join(value)]
    return [flag, str(value)]


# ------------------------------------------------------------------------------- JSON


def _plain(value: Any) -> Any:
    """A spec (or a field of one) as JSON values: dataclasses as objects of their fields,
    tuples as lists, paths as strings (enums are strings already)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _build(kind: Any, data: Any) -> Any:
    """The value of type ``kind`` that :func:`_plain` wrote as ``data``."""
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        if data is None:
            return None
        (arm,) = (a for a in typing.get_args(kind) if a is not type(None))
        return _build(arm, data)
    if origin is tuple:
        item = typing.get_args(kind)[0]  # tuple[X, ...]
        return tuple(_build(item, v) for v in data)
    if not isinstance(kind, type):
        return data
    if dataclasses.is_dataclass(kind):
        hints = typing.get_type_hints(kind)
        fields = dataclasses.fields(kind)
        return kind(**{f.name: _build(hints[f.name], data[f.name]) for f in fields})
    if kind is float:
        return float(data)
    return kind(data) if issubclass(kind, Path | Enum) else data
