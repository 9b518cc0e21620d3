"""The secure profile: per-principal credentials and the team's Zenoh access-control list.

An authenticated team is a star: the world is the Zenoh router and the only process that
holds the user/password dictionary and enforces the ACL; every agent (and the launcher's
read-only monitor) is a Zenoh client that holds only its own user name and password.

Why user/password in a star, and not in a peer mesh
---------------------------------------------------
Zenoh's ``usrpwd`` authentication is a shared-secret check made by the side that *accepts* a
connection, against the plain ``user:password`` lines of its ``dictionary_file``. In a peer
mesh every peer accepts connections, so every peer would need every password, and robot 2
could log in as robot 3. In the star only the world accepts connections, so a robot
cannot impersonate another one, and an agent that listens on nothing cannot be reached
directly by an unauthenticated session. The ACL is keyed on the authenticated user name,
which only the router knows, so it is enforced there.

Files written by :func:`init_team` (one folder per team)
--------------------------------------------------------
``team.json`` (0644, not secret)
    ``{"format": "zform-team/1", "swarm": S, "agents": N, "principals": [...]}``
``<principal>.json`` (0600): one per principal, ``world``, ``robot-1`` .. ``robot-N``, ``monitor``
    ``{"format": "zform-credentials/1", "swarm": S, "principal": P, "role": R, "robot_id": I,
    "user": P, "password": "..."}``; the world's file also names ``"dictionary_file"`` and
    ``"acl_file"`` (paths relative to the file's own folder).
``users.txt`` (0600): the dictionary, one ``user:password`` line per principal (world only)
``acl.json`` (0600): the value of Zenoh's ``access_control`` section (world only)

Limitations (documented, not hidden): TCP traffic is authenticated at session open but not
encrypted; clients do not authenticate the router; plan key ``plan/0`` (the virtual leader's
plan) may be published by any robot, because whichever robot hosts the virtual leader
publishes it.

This module builds and checks plain data and files; it imports no Zenoh.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from zform.errors import InvalidParameter
from zform.runtime import keys

CREDENTIALS_FORMAT: Final = "zform-credentials/1"
TEAM_FORMAT: Final = "zform-team/1"
TEAM_FILE: Final = "team.json"
DICTIONARY_FILE: Final = "users.txt"
ACL_FILE: Final = "acl.json"
WORLD: Final = "world"
MONITOR: Final = "monitor"
OPERATOR: Final = "operator"
ROBOT_PREFIX: Final = "robot-"
ROLES: Final = ("world", "agent", "monitor", "operator")
"""Roles of a principal: the world (router, verifier), a robot's agent, a read-only monitor,
the operator (the only one who may command the team, docs/runtime.md §10)."""

MAX_AGENTS: Final = 1000
PASSWORD_BYTES: Final = 24
"""Random bytes per password (``secrets.token_urlsafe``: 32 characters of ``[A-Za-z0-9_-]``)."""

SECRET_MODE: Final = 0o600
PUBLIC_MODE: Final = 0o644


def robot_principal(robot_id: int) -> str:
    """Principal (and Zenoh user name) of robot ``robot_id``: ``robot-<id>``."""
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or robot_id < 1:
        raise InvalidParameter(f"robot_id must be a positive int, got {robot_id!r}")
    return f"{ROBOT_PREFIX}{robot_id}"


@dataclass(frozen=True)
class Credentials:
    """One principal's credentials, loaded from its ``<principal>.json``.

    Attributes
    ----------
    swarm : the swarm the team's ACL is written for
    principal : ``world``, ``robot-<id>`` or ``monitor``; also the Zenoh user name
    role : one of :data:`ROLES`
    robot_id : the robot's id for an agent, 0 for the world and the monitor
    password : the principal's password
    dictionary_file, acl_file : absolute paths, set for the world only
    path : the file these credentials were read from
    """

    swarm: str
    principal: str
    role: str
    robot_id: int
    password: str = field(repr=False)  # kept out of logs and tracebacks
    dictionary_file: Path | None = None
    acl_file: Path | None = None
    path: Path | None = None

    @property
    def user(self) -> str:
        """Zenoh user name (the principal)."""
        return self.principal


def _expected_principal(role: str, robot_id: int) -> str:
    if role == "world":
        return WORLD
    if role == "monitor":
        return MONITOR
    if role == "operator":
        return OPERATOR
    return robot_principal(robot_id)


def load_credentials(path: str | Path) -> Credentials:
    """Read and validate one principal's credentials file.

    Raises
    ------
    InvalidParameter
        If the file is missing, not a zform credentials file, readable by others than its
        owner, or inconsistent (names the field).
    """
    p = Path(path)
    try:
        text = p.read_text()
        mode = p.stat().st_mode & 0o777
    except OSError as exc:
        raise InvalidParameter(f"credentials {p}: {exc.strerror}") from exc
    if mode & 0o077:
        # WHY: like ssh, refuse a secret others can read rather than silently use it.
        raise InvalidParameter(f"credentials {p}: mode {mode:o}, expected 600 (chmod 600 {p})")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidParameter(f"credentials {p}: not JSON ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != CREDENTIALS_FORMAT:
        raise InvalidParameter(f"credentials {p}: field 'format': expected {CREDENTIALS_FORMAT!r}")

    def field(name: str, kind: type) -> Any:
        value = doc.get(name)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise InvalidParameter(f"credentials {p}: field {name!r}: expected {kind.__name__}")
        return value

    swarm = keys.validate_swarm(field("swarm", str))
    role = field("role", str)
    if role not in ROLES:
        raise InvalidParameter(f"credentials {p}: field 'role': expected one of {ROLES}")
    robot_id = field("robot_id", int)
    principal = field("principal", str)
    if principal != _expected_principal(role, robot_id) or field("user", str) != principal:
        raise InvalidParameter(
            f"credentials {p}: fields 'principal'/'user' {principal!r} do not match "
            f"role {role!r} and robot_id {robot_id}"
        )
    password = field("password", str)
    if not password or ":" in password or "\n" in password:
        raise InvalidParameter(f"credentials {p}: field 'password': empty or contains ':'")
    dictionary = acl = None
    if role == "world":
        dictionary = (p.parent / field("dictionary_file", str)).resolve()
        acl = (p.parent / field("acl_file", str)).resolve()
        for f in (dictionary, acl):
            if not f.is_file():
                raise InvalidParameter(f"credentials {p}: {f} does not exist")
    return Credentials(swarm, principal, role, robot_id, password, dictionary, acl, p.resolve())


@dataclass(frozen=True)
class Team:
    """The public manifest ``team.json`` of a credentials folder."""

    folder: Path
    swarm: str
    agents: int

    def path_of(self, principal: str) -> Path:
        """Credentials file of ``principal`` in this folder."""
        return self.folder / f"{principal}.json"

    def robot(self, robot_id: int) -> Path:
        """Credentials file of robot ``robot_id``."""
        if not 1 <= robot_id <= self.agents:
            raise InvalidParameter(f"robot_id must be in [1, {self.agents}], got {robot_id}")
        return self.path_of(robot_principal(robot_id))


def load_team(folder: str | Path) -> Team:
    """Read ``team.json`` of a credentials folder written by :func:`init_team`."""
    d = Path(folder)
    try:
        doc = json.loads((d / TEAM_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InvalidParameter(f"{d / TEAM_FILE}: not a zform team manifest ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != TEAM_FORMAT:
        raise InvalidParameter(f"{d / TEAM_FILE}: field 'format': expected {TEAM_FORMAT!r}")
    agents = doc.get("agents")
    if isinstance(agents, bool) or not isinstance(agents, int) or not 1 <= agents <= MAX_AGENTS:
        raise InvalidParameter(f"{d / TEAM_FILE}: field 'agents': expected 1..{MAX_AGENTS}")
    return Team(d.resolve(), keys.validate_swarm(str(doc.get("swarm"))), agents)


# ---------------------------------------------------------------------------- the ACL


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def _access(prefix: str, writes: list[str], reads: list[str], tokens: list[str]) -> list[Any]:
    """Rules for one principal, as seen by the router (``ingress`` = from the principal).

    A write is an ingress ``put`` on the principal's own keys, plus an egress
    ``declare_subscriber`` on the whole topic (``<topic>/*``): a declared Zenoh publisher
    sends only while it knows a matching subscriber, and the subscriptions it must hear of
    are the readers' wildcards (measured with eclipse-zenoh 1.10: without that grant only
    the first sample of a publisher arrives). It reveals who subscribes, never grants data.
    A read is an ingress ``declare_subscriber`` and an egress ``put``: a subscription wider
    than the grant (``mocap/*`` for robot 2) is refused whole at the router, and the egress
    check keeps other keys off the principal's link whatever it declared. Presence: the
    principal may declare liveliness tokens only on ``tokens``, and watch and query every
    presence token of the swarm (egress ``liveliness_token`` serves both the liveliness
    subscriber and the liveliness query; no ``reply`` grant is needed).
    """
    topics = sorted({key.rsplit("/", 1)[0] + "/*" for key in writes})
    presence = f"{prefix}/presence/*/*"
    rules = [
        _rule("write", "ingress", ["put"], writes),
        _rule("write-interest", "egress", ["declare_subscriber"], topics),
        _rule("read", "ingress", ["declare_subscriber"], reads),
        _rule("read-data", "egress", ["put"], reads),
        _rule(
            "watch-presence",
            "ingress",
            ["declare_liveliness_subscriber", "liveliness_query"],
            [presence],
        ),
        _rule("see-presence", "egress", ["liveliness_token"], [presence]),
    ]
    if tokens:
        rules.append(_rule("own-presence", "ingress", ["liveliness_token"], tokens))
    return [r for r in rules if r["key_exprs"]]


def team_acl(swarm: str, agents: int) -> dict[str, Any]:
    """The ``access_control`` section of the world's Zenoh config for a team.

    Default deny. Robot ``i`` may publish only its own command, lockstep ack, trade and plan
    keys (and ``plan/0``, the virtual leader's plan, which whichever robot hosts the virtual
    leader publishes), may hold only its own presence tokens (``agent/i``,
    ``leader-host/i``, ``ready/i``), and reads its own mocap, every plan and trade, and the
    world status, and publishes its telemetry. The world publishes mocap, the team-wide mocap
    frame and the status and reads commands, acks and plans; the monitor (the launcher, a
    recorder) only reads plans, mocap, the mocap frame, telemetry, the status and presence.
    """
    keys.validate_swarm(swarm)
    if isinstance(agents, bool) or not isinstance(agents, int) or not 1 <= agents <= MAX_AGENTS:
        raise InvalidParameter(f"agents must be in [1, {MAX_AGENTS}], got {agents!r}")
    prefix = f"{keys.PREFIX}/{swarm}"
    grants: dict[str, list[Any]] = {
        WORLD: _access(
            prefix,
            writes=[keys.mocap_all(swarm), keys.mocap_frame(swarm), keys.world_status(swarm)],
            reads=[keys.commands_all(swarm), keys.acks_all(swarm), keys.plans_all(swarm)],
            tokens=[keys.presence(swarm, "world", 0)],
        ),
        MONITOR: _access(
            prefix,
            writes=[],
            reads=[
                keys.plans_all(swarm),
                keys.world_status(swarm),
                keys.mocap_all(swarm),
                keys.mocap_frame(swarm),
                keys.telemetry_all(swarm),
            ],
            tokens=[],
        ),
    }
    for i in range(1, agents + 1):
        grants[robot_principal(i)] = _access(
            prefix,
            writes=[
                keys.command(swarm, i),
                keys.ack(swarm, i),
                keys.trade(swarm, i),
                keys.plan(swarm, i),
                keys.plan(swarm, 0),
                keys.telemetry(swarm, i),
            ],
            reads=[
                keys.mocap(swarm, i),
                keys.plans_all(swarm),
                keys.trades_all(swarm),
                keys.world_status(swarm),
            ],
            tokens=[
                keys.presence(swarm, "agent", i),
                keys.presence(swarm, "leader-host", i),
                keys.presence(swarm, "ready", i),
            ],
        )
    _add_command_grants(grants, swarm, agents)
    rules: list[Any] = []
    subjects: list[Any] = []
    policies: list[Any] = []
    for principal, principal_rules in grants.items():
        ids = []
        for r in principal_rules:
            r = {**r, "id": f"{principal}/{r['id']}"}
            ids.append(r["id"])
            rules.append(r)
        subjects.append({"id": principal, "usernames": [principal]})
        policies.append({"id": principal, "rules": ids, "subjects": [principal]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _queries(rule_id: str, key_exprs: list[str]) -> list[Any]:
    """Rules for asking queryables on ``key_exprs``: the query goes in, replies come back, and
    the principal hears of the queryables it may ask (a querier routes only to those)."""
    return [
        _rule(f"{rule_id}-query", "ingress", ["query"], key_exprs),
        _rule(f"{rule_id}-reply", "egress", ["reply"], key_exprs),
        _rule(f"{rule_id}-interest", "egress", ["declare_queryable"], key_exprs),
    ]


def _answers(rule_id: str, key_exprs: list[str], asked_on: list[str]) -> list[Any]:
    """Rules for answering queries on ``key_exprs`` (its own queryables), asked on
    ``asked_on`` (the key expressions the queriers use)."""
    return [
        _rule(f"{rule_id}-queryable", "ingress", ["declare_queryable"], key_exprs),
        _rule(f"{rule_id}-asked", "egress", ["query"], asked_on),
        _rule(f"{rule_id}-answer", "ingress", ["reply"], key_exprs),
    ]


def _add_command_grants(grants: dict[str, list[Any]], swarm: str, agents: int) -> None:
    """Operator commands (docs/runtime.md §10). Only the operator may query ``operator``;
    any robot may answer it (any may host the commands) and publishes and answers fetches on
    its own ``mission/<i>``; robots and the world read and fetch every robot's changes. The
    operator also reads the plans and the status, to watch the team it commands."""
    op = keys.operator(swarm)
    missions = keys.missions_all(swarm)
    prefix = f"{keys.PREFIX}/{swarm}"
    grants[OPERATOR] = [
        *_access(prefix, writes=[], reads=[keys.plans_all(swarm), keys.world_status(swarm)],
                 tokens=[]),
        *_queries("command", [op]),
    ]  # fmt: skip
    grants[WORLD] += [
        _rule("mission-read", "ingress", ["declare_subscriber"], [missions]),
        _rule("mission-read-data", "egress", ["put"], [missions]),
        *_queries("fetch", [missions]),
    ]
    for i in range(1, agents + 1):
        own = keys.mission(swarm, i)
        grants[robot_principal(i)] += [
            _rule("mission-write", "ingress", ["put"], [own]),
            _rule("mission-interest", "egress", ["declare_subscriber"], [missions]),
            _rule("mission-read", "ingress", ["declare_subscriber"], [missions]),
            _rule("mission-read-data", "egress", ["put"], [missions]),
            *_answers("host", [op], [op]),
            *_answers("changes", [own], [missions, own]),
            *_queries("fetch", [missions]),
        ]


# ---------------------------------------------------------------------------- writing


def _write(path: Path, text: str, mode: int) -> None:
    # Create with the final mode so a secret is never readable by others, even briefly.
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "w") as f:
            f.write(text)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def init_team(folder: str | Path, *, swarm: str, agents: int, force: bool = False) -> Team:
    """Write the credentials folder of a team (see the module docstring for the files).

    Every password is fresh randomness from :mod:`secrets`; secret files are created 0600.

    Raises
    ------
    InvalidParameter
        If the swarm name or team size is invalid, or a file exists and ``force`` is False.
    """
    acl = team_acl(swarm, agents)
    d = Path(folder)
    principals = [WORLD, *(robot_principal(i) for i in range(1, agents + 1)), MONITOR, OPERATOR]
    names = [f"{p}.json" for p in principals] + [DICTIONARY_FILE, ACL_FILE, TEAM_FILE]
    clash = [n for n in names if (d / n).exists()]
    if clash and not force:
        # Checked before writing anything, so a refused run leaves the folder as it was.
        raise InvalidParameter(f"{d}: {', '.join(clash)} exist; pass --force to overwrite")
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    passwords = {p: secrets.token_urlsafe(PASSWORD_BYTES) for p in principals}
    for principal in principals:
        role = principal if principal in (WORLD, MONITOR, OPERATOR) else "agent"
        doc: dict[str, Any] = {
            "format": CREDENTIALS_FORMAT,
            "swarm": swarm,
            "principal": principal,
            "role": role,
            "robot_id": int(principal[len(ROBOT_PREFIX) :]) if role == "agent" else 0,
            "user": principal,
            "password": passwords[principal],
        }
        if role == "world":
            doc["dictionary_file"] = DICTIONARY_FILE
            doc["acl_file"] = ACL_FILE
        _write(d / f"{principal}.json", json.dumps(doc, indent=2) + "\n", SECRET_MODE)
    dictionary = "".join(f"{p}:{passwords[p]}\n" for p in principals)
    _write(d / DICTIONARY_FILE, dictionary, SECRET_MODE)
    _write(d / ACL_FILE, json.dumps(acl, indent=2) + "\n", SECRET_MODE)
    manifest = {"format": TEAM_FORMAT, "swarm": swarm, "agents": agents, "principals": principals}
    _write(d / TEAM_FILE, json.dumps(manifest, indent=2) + "\n", PUBLIC_MODE)
    return load_team(d)


def transport_settings(creds: Credentials) -> dict[str, Any]:
    """Keyword arguments of :class:`~zform.runtime.transport.TransportConfig` for ``creds``.

    The world becomes the router and verifier (user, password, dictionary, ACL); an agent or
    the monitor becomes a client with its own user and password only. The caller adds the
    swarm and the endpoints (the world listens, the others connect, and a client listens on
    nothing).
    """
    settings: dict[str, Any] = {
        "user": creds.user,
        "password": creds.password,
        "mode": "router" if creds.role == "world" else "client",
    }
    if creds.role == "world":
        settings["dictionary_file"] = str(creds.dictionary_file)
        settings["acl_file"] = str(creds.acl_file)
    return settings
