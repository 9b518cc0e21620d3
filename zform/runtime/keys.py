"""Every Zenoh key expression zform uses, scoped by a swarm name.

Layout (``<swarm>`` matches ``[A-Za-z0-9_-]+``, ``<id>`` is a canonical
non-negative decimal integer)::

    zform/<swarm>/mocap/<id>              world -> agent, pose at 150 Hz
    zform/<swarm>/cmd/<id>                agent -> world, attitude/thrust command
    zform/<swarm>/plan/<id>               agent -> agents, broadcast plan (40 Hz)
    zform/<swarm>/zone/<ix>/<iy>/<id>     agent -> agents, the same plan, neighbour-scoped
    zform/<swarm>/trade/<id>              reserved (unused: the trade handshake rides in plans)
    zform/<swarm>/presence/<role>/<id>    liveliness token of a process
    zform/<swarm>/world/status            world -> all, simulation status
    zform/<swarm>/world/mocap             world -> monitors, every robot's pose of a frame
    zform/<swarm>/ack/<id>                agent -> world, lockstep clock answer
    zform/<swarm>/telemetry/<id>          agent -> monitors, what it heard (10 Hz)
    zform/<swarm>/mission/<id>            agent -> agents, world: an operator's mission change
                                          (also each agent's queryable of the changes it holds)
    zform/<swarm>/operator                the group-reference host's queryable: operator commands

Neighbour-scoped plans (:mod:`zform.team.zones`) carry the sender's zone, a column of
space with signed integer indices ``ix``, ``iy``: an agent subscribes to the zones around it
instead of to every plan. The virtual leader's plan stays on ``plan/0``: every robot needs it.

Two teams on one network with different swarm names never see each other's
traffic, because every key starts with ``zform/<swarm>/``. This module is pure:
it builds and parses strings and imports no Zenoh.
"""

from __future__ import annotations

import re

from zform.errors import InvalidMessage, InvalidParameter

PREFIX = "zform"
"""First chunk of every key."""

ROLES = ("agent", "world", "leader-host", "ready")
"""Roles a process may announce with a presence token. ``ready/<id>``: agent ``id`` has seen
every agent of the team present (the world starts the clock on these, not on ``agent``)."""

MAX_ROBOT_ID = 2**31 - 1
"""Largest robot id a key may carry (fits an int32 on every platform)."""

_SWARM_RE = re.compile(r"[A-Za-z0-9_-]+")
_ID_RE = re.compile(r"0|[1-9][0-9]*")

# Chunk names of the per-robot topics; parse_robot_id accepts exactly these.
_MOCAP = "mocap"
_COMMAND = "cmd"
_PLAN = "plan"
_TRADE = "trade"
_ACK = "ack"
_PRESENCE = "presence"
_ZONE = "zone"
_TELEMETRY = "telemetry"
PLAN_TOPIC = _PLAN
"""Topic chunk of the flat plan keys."""
ZONE_TOPIC = _ZONE
"""Topic chunk of the neighbour-scoped plan keys."""
_MISSION = "mission"
ROBOT_TOPICS = (_MOCAP, _COMMAND, _PLAN, _TRADE, _ACK, _TELEMETRY, _MISSION)
"""Third key chunk of the topics that end in a robot id."""


def validate_swarm(swarm: str) -> str:
    """Return ``swarm`` if it is a valid swarm name, else raise.

    Raises
    ------
    InvalidParameter
        If ``swarm`` is not a non-empty string of ``[A-Za-z0-9_-]``.
    """
    if not isinstance(swarm, str) or _SWARM_RE.fullmatch(swarm) is None:
        raise InvalidParameter(f"swarm name must match [A-Za-z0-9_-]+, got {swarm!r}")
    return swarm


def _validate_id(robot_id: int) -> int:
    # bool is an int subclass; True as a robot id is always a bug.
    if isinstance(robot_id, bool) or not isinstance(robot_id, int):
        raise InvalidParameter(f"robot_id must be an int, got {robot_id!r}")
    if not 0 <= robot_id <= MAX_ROBOT_ID:
        raise InvalidParameter(f"robot_id must be in [0, {MAX_ROBOT_ID}], got {robot_id}")
    return robot_id


def _robot_key(swarm: str, topic: str, robot_id: int) -> str:
    return f"{PREFIX}/{validate_swarm(swarm)}/{topic}/{_validate_id(robot_id)}"


def _all_key(swarm: str, topic: str) -> str:
    return f"{PREFIX}/{validate_swarm(swarm)}/{topic}/*"


def swarm_all(swarm: str) -> str:
    """Key expression matching every key of ``swarm``."""
    return f"{PREFIX}/{validate_swarm(swarm)}/**"


def mocap(swarm: str, robot_id: int) -> str:
    """Key of the motion-capture pose of one robot (published by the world)."""
    return _robot_key(swarm, _MOCAP, robot_id)


def mocap_all(swarm: str) -> str:
    """Key expression matching the mocap poses of every robot."""
    return _all_key(swarm, _MOCAP)


def command(swarm: str, robot_id: int) -> str:
    """Key of the thrust/attitude command of one robot (published by its agent)."""
    return _robot_key(swarm, _COMMAND, robot_id)


def commands_all(swarm: str) -> str:
    """Key expression matching the commands of every robot."""
    return _all_key(swarm, _COMMAND)


def plan(swarm: str, robot_id: int) -> str:
    """Key of the broadcast plan of one robot."""
    return _robot_key(swarm, _PLAN, robot_id)


def plans_all(swarm: str) -> str:
    """Key expression matching the plans of every robot."""
    return _all_key(swarm, _PLAN)


MAX_ZONE_INDEX = 2**31 - 1
"""Largest magnitude of a zone index a key may carry."""

_ZONE_RE = re.compile(r"0|-?[1-9][0-9]*")


def _validate_zone(zone: tuple[int, int]) -> tuple[int, int]:
    if not (isinstance(zone, tuple) and len(zone) == 2):
        raise InvalidParameter(f"zone must be a pair of ints, got {zone!r}")
    for v in zone:
        if isinstance(v, bool) or not isinstance(v, int) or abs(v) > MAX_ZONE_INDEX:
            raise InvalidParameter(f"zone index must be an int within ±{MAX_ZONE_INDEX}, got {v!r}")
    return zone


def zone_plan(swarm: str, zone: tuple[int, int], robot_id: int) -> str:
    """Key of the plan of one robot currently in ``zone`` (neighbour-scoped traffic)."""
    ix, iy = _validate_zone(zone)
    return f"{PREFIX}/{validate_swarm(swarm)}/{_ZONE}/{ix}/{iy}/{_validate_id(robot_id)}"


def zone_plans(swarm: str, zone: tuple[int, int]) -> str:
    """Key expression matching the plans of every robot in ``zone``."""
    ix, iy = _validate_zone(zone)
    return f"{PREFIX}/{validate_swarm(swarm)}/{_ZONE}/{ix}/{iy}/*"


def zone_plans_all(swarm: str) -> str:
    """Key expression matching the neighbour-scoped plans of every zone."""
    return f"{PREFIX}/{validate_swarm(swarm)}/{_ZONE}/*/*/*"


def trade(swarm: str, robot_id: int) -> str:
    """Key reserved for goal-trade messages of one robot. Nothing publishes on it: the
    handshake's fields travel inside every plan (docs/runtime.md §2)."""
    return _robot_key(swarm, _TRADE, robot_id)


def trades_all(swarm: str) -> str:
    """Key expression matching the trade messages of every robot."""
    return _all_key(swarm, _TRADE)


def ack(swarm: str, robot_id: int) -> str:
    """Key of one robot's lockstep clock answers."""
    return _robot_key(swarm, _ACK, robot_id)


def acks_all(swarm: str) -> str:
    """Key expression matching the lockstep answers of every robot."""
    return _all_key(swarm, _ACK)


def telemetry(swarm: str, robot_id: int) -> str:
    """Key of one agent's telemetry (what it heard; for monitors and recordings)."""
    return _robot_key(swarm, _TELEMETRY, robot_id)


def telemetry_all(swarm: str) -> str:
    """Key expression matching every agent's telemetry."""
    return _all_key(swarm, _TELEMETRY)


def world_status(swarm: str) -> str:
    """Key of the world's status message."""
    return f"{PREFIX}/{validate_swarm(swarm)}/world/status"


def mocap_frame(swarm: str) -> str:
    """Key of the world's team-wide mocap frame (every robot's pose at once, for monitors)."""
    return f"{PREFIX}/{validate_swarm(swarm)}/world/mocap"


def presence(swarm: str, role: str, robot_id: int) -> str:
    """Key of a liveliness token announcing a process.

    Parameters
    ----------
    swarm : swarm name
    role : one of :data:`ROLES`
    robot_id : robot id (the world and a leader host use any fixed id, e.g. 0)
    """
    if role not in ROLES:
        raise InvalidParameter(f"role must be one of {ROLES}, got {role!r}")
    return f"{PREFIX}/{validate_swarm(swarm)}/{_PRESENCE}/{role}/{_validate_id(robot_id)}"


def presence_all(swarm: str) -> str:
    """Key expression matching every presence token of ``swarm``."""
    return f"{PREFIX}/{validate_swarm(swarm)}/{_PRESENCE}/*/*"


def _parse_id(chunk: str, key: str) -> int:
    if _ID_RE.fullmatch(chunk) is None:
        raise InvalidMessage("bad_key", f"robot id chunk {chunk!r} in {key!r}")
    value = int(chunk)
    if value > MAX_ROBOT_ID:
        raise InvalidMessage("bad_key", f"robot id {value} out of range in {key!r}")
    return value


def _split(key: str) -> list[str]:
    if not isinstance(key, str):
        raise InvalidMessage("bad_key", f"key must be a str, got {type(key).__name__}")
    chunks = key.split("/")
    if len(chunks) < 2 or chunks[0] != PREFIX or _SWARM_RE.fullmatch(chunks[1]) is None:
        raise InvalidMessage("bad_key", f"not a zform key: {key!r}")
    return chunks


def parse_swarm(key: str) -> str:
    """Swarm name of a zform key; raises ``InvalidMessage("bad_key")``."""
    return _split(key)[1]


def parse_robot_id(key: str) -> int:
    """Robot id at the end of a per-robot key (mocap, cmd, plan, trade, ack).

    Raises
    ------
    InvalidMessage
        With reason ``"bad_key"`` if the key is not ``zform/<swarm>/<topic>/<id>``.
    """
    chunks = _split(key)
    if len(chunks) == 6 and chunks[2] == _ZONE:
        parse_zone(key)
        return _parse_id(chunks[5], key)
    if len(chunks) != 4 or chunks[2] not in ROBOT_TOPICS:
        raise InvalidMessage("bad_key", f"not a per-robot key: {key!r}")
    return _parse_id(chunks[3], key)


def parse_zone(key: str) -> tuple[int, int]:
    """Zone ``(ix, iy)`` of a neighbour-scoped plan key; raises ``InvalidMessage("bad_key")``."""
    chunks = _split(key)
    if len(chunks) != 6 or chunks[2] != _ZONE:
        raise InvalidMessage("bad_key", f"not a zone plan key: {key!r}")
    zone = []
    for chunk in chunks[3:5]:
        if _ZONE_RE.fullmatch(chunk) is None or abs(int(chunk)) > MAX_ZONE_INDEX:
            raise InvalidMessage("bad_key", f"zone index chunk {chunk!r} in {key!r}")
        zone.append(int(chunk))
    return zone[0], zone[1]


def parse_presence(key: str) -> tuple[str, int]:
    """``(role, robot_id)`` of a presence key.

    Raises
    ------
    InvalidMessage
        With reason ``"bad_key"`` if the key is not a presence key or the role is unknown.
    """
    chunks = _split(key)
    if len(chunks) != 5 or chunks[2] != _PRESENCE or chunks[3] not in ROLES:
        raise InvalidMessage("bad_key", f"not a presence key: {key!r}")
    return chunks[3], _parse_id(chunks[4], key)


def topic_of(key: str) -> str:
    """Third chunk of a zform key (``"mocap"``, ``"cmd"``, ``"plan"``, ``"world"``, ...)."""
    chunks = _split(key)
    if len(chunks) < 3:
        raise InvalidMessage("bad_key", f"no topic in {key!r}")
    return chunks[2]


# ----------------------------------------------------------------------------- operator commands


def mission(swarm: str, robot_id: int) -> str:
    """Key of the mission changes robot ``robot_id`` publishes (as the host, or passing one
    on), and of its queryable answering with every change it holds."""
    return _robot_key(swarm, _MISSION, robot_id)


def missions_all(swarm: str) -> str:
    """Key expression matching every robot's mission changes (and queryables)."""
    return _all_key(swarm, _MISSION)


def operator(swarm: str) -> str:
    """Key of the operator commands: a query answered by the group-reference host."""
    return f"{PREFIX}/{validate_swarm(swarm)}/operator"
