"""The Zenoh adapter: the only module of zform that imports ``zenoh``.

A :class:`Transport` owns one Zenoh session (eclipse-zenoh 1.x) and everything
declared on it: cached publishers, subscribers, liveliness tokens and
liveliness subscribers. It moves ``bytes`` only; encoding and validation live in
:mod:`zform.runtime.messages`, key expressions in :mod:`zform.runtime.keys`.

Failure detection
-----------------
Presence is a Zenoh liveliness token. When a peer process dies without closing
its session (SIGKILL, power loss), the token disappears when the transport
lease expires. :class:`TransportConfig` sets ``transport/link/tx/lease`` to
``lease_ms`` (default 500 ms) and ``transport/link/tx/keep_alive`` to
:data:`KEEP_ALIVES_PER_LEASE` (a keep-alive every ``lease_ms / 4``), so a silent
peer is declared dead within about one lease.

Injected faults
---------------
A :class:`FaultConfig` in :class:`TransportConfig` makes the transport drop or delay received
samples, the runtime counterpart of the in-process simulator's bus faults
(``zform sim --loss/--delay/--jitter``). It acts on receive, in this process only, on the
topics it names (default: plans, which also carry the trade handshake). A dropped sample is
counted under ``"injected_loss"`` in :attr:`Transport.drops`; a delayed one is handed on by
one scheduler thread (:class:`FaultInjector`), which closes with the transport.

Interpreter exit
----------------
Zenoh serves callbacks from non-daemon threads that end only when the session
closes, and :mod:`atexit` hooks run *after* the interpreter joins non-daemon
threads, so an open session would hang the interpreter at exit. Every started
Transport is therefore closed from a pre-join hook
(``threading._register_atexit``, the hook :mod:`concurrent.futures` uses; plain
:mod:`atexit` as a fallback) as well as by :meth:`Transport.close`.
"""

from __future__ import annotations

import atexit
import contextlib
import heapq
import itertools
import json
import logging
import math
import os
import random
import signal
import socket
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Final

import zenoh

from zform.errors import InvalidMessage, InvalidParameter, TransportError
from zform.network import burst_loss_rates
from zform.runtime import keys
from zform.runtime.faults import NO_FAULTS, FaultConfig
from zform.runtime.messages import DropCounter
from zform.runtime.report import AgentFaults

_log = logging.getLogger(__name__)

MODES: Final = ("peer", "client", "router")
"""Zenoh session modes a Transport may use."""

TOPOLOGIES: Final = ("mesh", "star")
"""How a team's processes link up: ``mesh``, every process a peer linked to every other (gossip
completes the mesh from one seed; the default, the user's peer-to-peer); ``star``, the world
a router and every agent its client, so a message crosses one link to the router, which fans it
out (the secure profile's layout; ``zform bench floor`` measures what each costs)."""


def check_topology(topology: str) -> str:
    """Return ``topology`` if it is one of :data:`TOPOLOGIES`, else raise InvalidParameter."""
    if topology not in TOPOLOGIES:
        raise InvalidParameter(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    return topology


MIN_LEASE_MS: Final = 100
MAX_LEASE_MS: Final = 1000
"""Allowed transport lease, ms: at most 1 s so a silent peer is declared dead within a second."""

KEEP_ALIVES_PER_LEASE: Final = 4
"""Zenoh 1.x ``keep_alive``: number of keep-alive messages sent per lease period."""

CALLBACK_ERROR: Final = "callback_error"
"""Drop-counter reason for an exception raised by a user callback."""

RING_OVERFLOW: Final = "ring_overflow"
"""Drop-counter reason for a sample pushed out of a full ring inbox by a newer one."""

DEFAULT_GET_TIMEOUT_S: Final = 1.0
"""Default time to wait for liveliness replies, s."""

INJECTED_LOSS: Final = "injected_loss"
"""Drop-counter reason for a sample dropped on purpose by :class:`FaultConfig` ``loss``."""

INJECTED_PENDING_AT_CLOSE: Final = "injected_pending_at_close"
"""Drop-counter reason for a delayed sample still waiting when the transport closed."""

WAIT_TICK_S: Final = 0.05
"""How often a :class:`WaitInbox`'s watchdog looks for a wait past its timeout, s."""

SCHEDULER_JOIN_S: Final = 1.0
"""How long :meth:`FaultInjector.close` waits for the scheduler thread, s."""


@dataclass(frozen=True)
class TransportConfig:
    """How to join the Zenoh network.

    Attributes
    ----------
    swarm : swarm name (``[A-Za-z0-9_-]+``); scopes every key
    mode : ``"peer"`` (default, peer-to-peer), ``"client"`` (through a router) or ``"router"``
        (routes for the peers and clients connected to it: a star that survives a cut peer)
    listen : endpoints to listen on, e.g. ``("tcp/127.0.0.1:7447",)``; empty keeps
        Zenoh's default for the mode
    connect : endpoints of seed peers or of a router
    multicast_scouting : discover peers by UDP multicast (unreliable in containers)
    gossip : let peers tell each other about peers over existing links (TCP only;
        needed for a full mesh when peers only know one seed)
    lease_ms : transport lease, ms, in [100, 1000]
    user, password : Zenoh user/password authentication (``transport/auth/usrpwd``): the
        name and password this session presents; both or neither
    dictionary_file : path of the ``user:password`` dictionary this session verifies
        openers against (the world's router in the secure profile)
    acl_file : path of a JSON file holding Zenoh's ``access_control`` section (default deny,
        rules by user name); needs ``dictionary_file``, since the ACL keys on verified names
    faults : faults injected on receive (:class:`FaultConfig`); none by default
    direct_callbacks : run data callbacks on Zenoh's receive threads instead of zenoh-python's
        callback threads (see :func:`_data_handler`)
    connect_retry_ms : first and longest wait, ms, between attempts to reach an endpoint
        that does not answer yet (Zenoh's ``connect/retry``); None keeps Zenoh's backoff
        (1 s, doubling to 4 s), under which a peer that starts before its seed joins it up
        to seconds late
    """

    swarm: str
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    lease_ms: int = 500
    user: str | None = None
    password: str | None = field(default=None, repr=False)  # kept out of logs and tracebacks
    dictionary_file: str | None = None
    acl_file: str | None = None
    faults: FaultConfig = field(default=NO_FAULTS)
    direct_callbacks: bool = False
    connect_retry_ms: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        keys.validate_swarm(self.swarm)
        _check_auth(self)
        if not isinstance(self.faults, FaultConfig):
            raise InvalidParameter(f"faults must be a FaultConfig, got {self.faults!r}")
        if self.mode not in MODES:
            raise InvalidParameter(f"mode must be one of {MODES}, got {self.mode!r}")
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        for endpoint in (*self.listen, *self.connect):
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise InvalidParameter(f"endpoint must look like 'tcp/host:port', got {endpoint!r}")
        if isinstance(self.lease_ms, bool) or not isinstance(self.lease_ms, int):
            raise InvalidParameter(f"lease_ms must be an int, got {self.lease_ms!r}")
        if not MIN_LEASE_MS <= self.lease_ms <= MAX_LEASE_MS:
            raise InvalidParameter(
                f"lease_ms must be in [{MIN_LEASE_MS}, {MAX_LEASE_MS}], got {self.lease_ms}"
            )


def _check_auth(cfg: TransportConfig) -> None:
    """Reject authentication settings that would leave a hole (see :mod:`zform.runtime.security`).

    A verifier (``dictionary_file``) must be the router: only the side that accepts a
    connection checks credentials, so the star keeps every password but the router's own out
    of the robots' hands. A session that authenticates but verifies nobody must be a client
    that listens on nothing: a listening peer without the dictionary would accept
    unauthenticated sessions and route their data to the team.
    """
    for name in ("user", "password", "dictionary_file", "acl_file"):
        value = getattr(cfg, name)
        if value is not None and (not isinstance(value, str) or not value):
            raise InvalidParameter(f"{name} must be a non-empty str or None, got {value!r}")
    if (cfg.user is None) != (cfg.password is None):
        raise InvalidParameter("user and password must be given together")
    if cfg.password is not None and (":" in cfg.password or "\n" in cfg.password):
        raise InvalidParameter("password must not contain ':' or a newline (dictionary format)")
    if cfg.acl_file is not None and cfg.dictionary_file is None:
        raise InvalidParameter("acl_file needs dictionary_file: the ACL keys on verified users")
    if cfg.dictionary_file is not None:
        if cfg.user is None:
            raise InvalidParameter("dictionary_file needs user/password (the router's own)")
        if cfg.mode != "router":
            raise InvalidParameter(f"a verifier (dictionary_file) must be a router, not {cfg.mode}")
    elif cfg.user is not None and (cfg.mode != "client" or cfg.listen):
        raise InvalidParameter(
            "an authenticated session without the dictionary must be a client that listens "
            f"on nothing (got mode {cfg.mode!r}, listen {tuple(cfg.listen)!r})"
        )


def _insert_auth(config: zenoh.Config, cfg: TransportConfig) -> None:
    if cfg.user is None:
        return
    usrpwd: dict[str, str] = {"user": cfg.user, "password": cfg.password or ""}
    if cfg.dictionary_file is not None:
        usrpwd["dictionary_file"] = cfg.dictionary_file
    try:
        config.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    except zenoh.ZError as exc:
        # WHY: never echo the password into a log or a traceback.
        raise TransportError(f"zenoh config transport/auth/usrpwd for {cfg.user!r}") from exc
    if cfg.acl_file is None:
        return
    try:
        with open(cfg.acl_file) as f:
            acl = json.load(f)
    except (OSError, json.JSONDecodeError) as exc:
        raise TransportError(f"access control file {cfg.acl_file}: {exc}") from exc
    if not isinstance(acl, dict) or acl.get("enabled") is not True:
        raise TransportError(f"access control file {cfg.acl_file}: 'enabled' must be true")
    try:
        config.insert_json5("access_control", json.dumps(acl))
    except zenoh.ZError as exc:
        raise TransportError(f"zenoh config access_control from {cfg.acl_file}: {exc}") from exc


def build_config(cfg: TransportConfig) -> zenoh.Config:
    """The one place a Zenoh config is built from a :class:`TransportConfig`.

    With ``user``/``password`` the session authenticates (``transport/auth/usrpwd``); with
    ``dictionary_file`` it also verifies the sessions that connect to it, and ``acl_file``
    turns on Zenoh's access control.

    Raises
    ------
    TransportError
        If the ACL file cannot be read or Zenoh rejects a value (the dictionary file is read
        by Zenoh when the session opens).
    """
    config = zenoh.Config()
    entries: list[tuple[str, Any]] = [
        ("mode", cfg.mode),
        ("connect/endpoints", list(cfg.connect)),
        ("scouting/multicast/enabled", cfg.multicast_scouting),
        ("scouting/gossip/enabled", cfg.gossip),
        ("transport/link/tx/lease", cfg.lease_ms),
        ("transport/link/tx/keep_alive", KEEP_ALIVES_PER_LEASE),
    ]
    if cfg.listen:
        entries.append(("listen/endpoints", list(cfg.listen)))
    if cfg.connect_retry_ms is not None:
        first, longest = cfg.connect_retry_ms
        entries.append(
            (
                "connect/retry",
                {"period_init_ms": first, "period_max_ms": longest, "period_increase_factor": 2},
            )
        )
    for key, value in entries:
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh config {key} = {value!r}: {exc}") from exc
    _insert_auth(config, cfg)
    return config


# Ports handed out for listening: below the kernel's ephemeral range, so that no outgoing
# connection (the team's sessions connecting to each other while a process is still starting)
# can take one before its process binds it.
_LISTEN_PORTS: Final = (20000, 32768)
_EPHEMERAL_RANGE_FILE: Final = "/proc/sys/net/ipv4/ip_local_port_range"


def _listen_port_range() -> tuple[int, int]:
    """``[lo, hi)`` to pick listening ports from: under the ephemeral range where it has room."""
    lo, hi = _LISTEN_PORTS
    try:
        with open(_EPHEMERAL_RANGE_FILE, encoding="ascii") as f:
            first = int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return lo, hi
    if first - 1024 >= 2000:
        return max(1024, min(lo, first - 2000)), first
    return lo, hi  # an unusual range: take ours and let the bind check decide


def free_tcp_ports(count: int) -> list[int]:
    """``count`` distinct TCP ports on 127.0.0.1, each free a moment ago.

    Each candidate is bound (no SO_REUSEADDR) and held until all are found, so that the
    ports differ from each other; they are released on return, for the processes that will
    listen on them. Candidates are drawn at random below the kernel's ephemeral range: a port
    bind(0) returns comes from that range, where an outgoing connection may take it again
    before its process binds it (seen in `zform bench failover`: 1 world of 40 could not
    listen).
    """
    if count < 0:
        raise InvalidParameter(f"count must be >= 0, got {count!r}")
    lo, hi = _listen_port_range()
    rng = random.SystemRandom()
    held: list[socket.socket] = []
    attempts = 100 * count + 100
    try:
        while len(held) < count:
            if attempts == 0:
                raise TransportError(f"no {count} free TCP ports in [{lo}, {hi}) on 127.0.0.1")
            attempts -= 1
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                sock.bind(("127.0.0.1", rng.randrange(lo, hi)))
            except OSError:
                sock.close()
                continue
            held.append(sock)
        return [int(s.getsockname()[1]) for s in held]
    finally:
        for sock in held:
            sock.close()


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (see :func:`free_tcp_ports`)."""
    return free_tcp_ports(1)[0]


@dataclass(frozen=True)
class _Qos:
    congestion: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool


# WHY: mocap (150 Hz) and commands (50 Hz) are stale after one period: drop
# rather than queue, and skip batching (express). Plans and status are
# high-rate too: drop under congestion so a slow consumer never stalls the
# link. Trades and lockstep acks are rare and losing one stalls a handshake or
# the clock, so they block briefly instead.
_QOS_BY_TOPIC: Final = {
    "mocap": _Qos(zenoh.CongestionControl.DROP, zenoh.Priority.REAL_TIME, True),
    "cmd": _Qos(zenoh.CongestionControl.DROP, zenoh.Priority.REAL_TIME, True),
    "plan": _Qos(zenoh.CongestionControl.DROP, zenoh.Priority.INTERACTIVE_HIGH, False),
    "world": _Qos(zenoh.CongestionControl.DROP, zenoh.Priority.DATA_HIGH, False),
    "trade": _Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.INTERACTIVE_HIGH, False),
    "ack": _Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.REAL_TIME, True),
    # An operator's mission change is rare and every robot must get it (docs/runtime.md §10).
    "mission": _Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.INTERACTIVE_HIGH, False),
}
_DEFAULT_QOS: Final = _Qos(zenoh.CongestionControl.DROP, zenoh.Priority.DATA, False)


def _qos_for(key: str) -> _Qos:
    try:
        return _QOS_BY_TOPIC.get(keys.topic_of(key), _DEFAULT_QOS)
    except InvalidMessage:
        return _DEFAULT_QOS


class Inbox:
    """Samples of one subscription in a bounded ring, oldest dropped (and counted) when full.

    The Zenoh callback only appends the raw bytes (no decoding on Zenoh's threads, so they
    hold the GIL for microseconds); the consumer blocks on a condition variable, not a
    polling loop, and decodes in its own thread. A slow consumer loses the oldest samples,
    never stalls the link.
    """

    def __init__(self, capacity: int, drops: DropCounter, reason: str) -> None:
        # (key, payload, time.perf_counter() when the sample reached this process)
        self._items: deque[tuple[str, bytes, float]] = deque(maxlen=capacity)
        self._ready = threading.Condition()
        self._drops = drops
        self._reason = reason
        self._subscriber: Any = None
        self._closed = False

    def _push(self, key: str, payload: bytes) -> None:
        with self._ready:
            if len(self._items) == self._items.maxlen:
                self._drops.count(self._reason)
            self._items.append((key, payload, time.perf_counter()))
            self._ready.notify()

    def try_recv(self) -> tuple[str, bytes] | None:
        """The oldest queued ``(key, payload)``, or None if empty (never blocks)."""
        with self._ready:
            return self._items.popleft()[:2] if self._items else None

    def drain(self) -> list[tuple[str, bytes]]:
        """Everything queued, oldest first (never blocks)."""
        return [(k, p) for k, p, _ in self.drain_stamped()]

    def drain_stamped(self) -> list[tuple[str, bytes, float]]:
        """:meth:`drain` with each sample's arrival time (``time.perf_counter()``)."""
        with self._ready:
            items = list(self._items)
            self._items.clear()
            return items

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        """Wait up to ``timeout_s`` s for a sample; None on timeout or after close."""
        item = self.recv_stamped(timeout_s)
        return None if item is None else item[:2]

    def recv_stamped(self, timeout_s: float) -> tuple[str, bytes, float] | None:
        """:meth:`recv`, with the ``time.perf_counter()`` at which the sample reached this
        process (its arrival in the inbox): latencies measured from there include the time
        the sample waited for the consumer."""
        with self._ready:
            if not self._items and not self._closed:
                self._ready.wait(timeout_s)
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Undeclare the subscription and wake a waiting consumer (idempotent)."""
        _undeclare(self._subscriber)
        with self._ready:
            self._closed = True
            self._ready.notify_all()


class PullInbox:
    """Samples of one subscription queued by Zenoh itself, in a native ring, and taken by the
    consumer when it is ready (:meth:`drain`): no Python callback runs per sample.

    Why: every sample an :class:`Inbox` queues costs a Python callback on a Zenoh thread, a
    thread switch and a GIL hand-over. An agent hears every other robot's plan at 40 Hz
    (N - 1 of them), and at N = 8 those hand-overs cost the agents about a tenth of their CPU
    (BENCHMARKS.md, "Notes on the runtime measurements"). The price: no wake-up on arrival
    (no blocking receive, so only for a consumer that reads at its own pace, like the 40 Hz
    replan) and Zenoh's ring
    drops its oldest samples when full without telling. A consumer that must account for
    every message counts the gaps in its senders' sequence numbers instead
    (``plans_missed`` of the agents and the world).

    Injected faults (:class:`FaultConfig`) act on a sample's arrival, which only a callback
    sees: :meth:`Transport.subscribe_pull` gives an :class:`Inbox` for a topic they affect.
    """

    def __init__(self, subscriber: Any) -> None:
        self._subscriber = subscriber

    def drain(self) -> list[tuple[str, bytes]]:
        """Everything received since the last drain, oldest first (never blocks); after
        :meth:`close` (or the session's), nothing more arrives."""
        out = []
        try:
            while (sample := self._subscriber.try_recv()) is not None:
                if sample.kind == zenoh.SampleKind.PUT:
                    out.append((str(sample.key_expr), sample.payload.to_bytes()))
        except zenoh.ZError:
            pass  # undeclared: the subscription and its queue are gone
        return out

    def close(self) -> None:
        """Undeclare the subscription (idempotent)."""
        _undeclare(self._subscriber)


class WaitInbox:
    """Samples of one subscription queued by Zenoh in a native ring, for one consumer that
    blocks for each of them (:meth:`recv_stamped`) with the GIL released.

    Why: an :class:`Inbox` hands every sample from a Python callback thread to the consumer
    through a condition variable: two thread switches and two GIL hand-overs per sample. An
    agent's 150 Hz mocap stream is the one it waits for; here Zenoh's receive thread wakes the
    consumer directly.

    Timeouts: Zenoh's native ring has no timed receive, so one watchdog thread of this inbox
    ends a wait that outlasts its timeout by sending this session a wake-up (a DELETE on the
    same key that never leaves the session, carrying a token only this inbox knows). The
    watchdog looks every :data:`WAIT_TICK_S`: a timeout ends up to that much late, which
    only matters when the stream is silent.

    Arrival stamps: a sample the consumer waited for is stamped when Zenoh hands it over. A
    sample that was already queued when the consumer asked (it fell behind) is stamped when
    taken, so its wait in the ring is not in latencies counted from the stamp: such samples
    are counted instead (:attr:`found_waiting`). In neither case does the stamp include the
    wait for the GIL after the wake-up (an :class:`Inbox` callback also stamps after taking
    the GIL). Why not an earlier stamp for a queued sample, such as the last time the ring
    was found empty: that may precede the sample's publication, and a latency longer than
    the loop its publisher times (the world's round trip) would be no measurement at all.
    """

    def __init__(self, subscriber: Any, wake: Callable[[bytes], None]) -> None:
        self._subscriber = subscriber
        # Waits go to the handler, a separate object: a blocked recv() on the subscriber
        # itself would keep it borrowed, and undeclaring it from another thread would fail.
        self._ring = subscriber.handler
        self._wake = wake
        self._token = os.urandom(16)
        self._closed = threading.Event()
        self._deadline = math.inf  # perf_counter() at which the running wait must end
        self.found_waiting = 0  # samples already queued when the consumer asked for one
        self._watchdog = threading.Thread(target=self._watch, name="wait-inbox", daemon=True)
        self._watchdog.start()

    def _watch(self) -> None:
        while not self._closed.wait(WAIT_TICK_S):
            if time.perf_counter() > self._deadline:
                self._deadline = math.inf
                try:
                    self._wake(self._token)
                except zenoh.ZError as exc:
                    # The session is closing: the wait ends with it.
                    _log.debug("wake-up: %s", exc)

    def recv_stamped(self, timeout_s: float) -> tuple[str, bytes, float] | None:
        """The next ``(key, payload, arrival)`` (``time.perf_counter()``, see the class
        docstring), waiting up to about ``timeout_s`` s; None on timeout or after close."""
        item = self._take(blocking=False)
        if item is not None:
            self.found_waiting += 1
            return item
        if self._closed.is_set():
            return None
        if timeout_s < WAIT_TICK_S:
            # Shorter than the watchdog can time: poll once after a sleep.
            time.sleep(timeout_s)
            return self._take(blocking=False)
        self._deadline = time.perf_counter() + timeout_s
        try:
            return self._take(blocking=True)
        finally:
            self._deadline = math.inf

    def _take(self, *, blocking: bool) -> tuple[str, bytes, float] | None:
        try:
            while True:
                sample = self._ring.recv() if blocking else self._ring.try_recv()
                if sample is None:
                    return None
                if sample.kind == zenoh.SampleKind.PUT:
                    return str(sample.key_expr), sample.payload.to_bytes(), time.perf_counter()
                attachment = sample.attachment
                if attachment is not None and attachment.to_bytes() == self._token:
                    return None  # our watchdog: the wait timed out
                # Any other DELETE carries no data (the Inbox callbacks skip them too).
        except zenoh.ZError:
            return None  # undeclared: the subscription and its queue are gone

    def close(self) -> None:
        """Undeclare the subscription and end a running wait (idempotent)."""
        self._closed.set()
        _undeclare(self._subscriber)
        if self._watchdog is not threading.current_thread():
            self._watchdog.join(timeout=2 * WAIT_TICK_S)


def _check_capacity(capacity: int) -> None:
    if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
        raise InvalidParameter(f"capacity must be a positive int, got {capacity!r}")


def _data_handler(on_sample: Callable[[zenoh.Sample], None], direct: bool) -> Any:
    """Zenoh handler of a data subscription.

    zenoh-python runs a Python callback on a Python thread of its own by default (one thread
    per subscription, a thread switch and a GIL hand-over per sample). Our data callbacks only
    append bytes to a ring or set a flag and never call Zenoh, so they may instead run on
    Zenoh's receive thread (``indirect=False``): one hand-over fewer per sample, but Zenoh's
    receive thread then waits for the GIL, and in a router (the world of a compose team) those
    threads also forward every other process's traffic. Off by default
    (``TransportConfig.direct_callbacks``): ``zform bench runtime`` has shown no difference
    beyond its run-to-run noise.
    """
    if direct:
        return zenoh.handlers.Callback(on_sample, indirect=False)
    return on_sample


def _origin(remote_only: bool) -> zenoh.Locality:
    return zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY


class Handle:
    """Something declared on the session (subscriber, token); :meth:`close` undeclares it."""

    def __init__(self, entity: Any) -> None:
        self._entity = entity

    def close(self) -> None:
        """Undeclare (idempotent)."""
        _undeclare(self._entity)


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except zenoh.ZError as exc:
        # Undeclaring twice or after the session closed: nothing left to release.
        _log.debug("undeclare: %s", exc)


Deliver = Callable[[str, bytes], None]


class FaultInjector:
    """Drops or delays samples as a :class:`FaultConfig` says; one per :class:`Transport`.

    :meth:`submit` runs on Zenoh's threads: it draws from the seeded stream, counts a loss,
    hands an undelayed sample on at once, or queues a delayed one in a heap ordered by due
    time (ties by arrival, so a fixed delay keeps the order). One scheduler thread, started
    on the first delayed sample, sleeps on a condition until the earliest due time and
    delivers. It is a daemon thread and :meth:`close` stops it, so neither a forgotten close
    nor a pending sample can hold the interpreter at exit; samples still queued at close are
    counted under ``"injected_pending_at_close"``.

    On a simulated clock (:meth:`use_clock`, the lockstep runs) a delay is simulated time: a
    sample is due at the simulated time of its arrival plus its delay, and the owner's loop
    hands due samples on with :meth:`release` as its time advances (no scheduler thread), so
    a run means the same on a fast machine and a slow one.
    """

    def __init__(self, faults: FaultConfig, drops: DropCounter) -> None:
        self.faults = faults
        self.drops = drops  # Transport.drops re-points it when the counter is swapped
        self._topics = frozenset(faults.topics)
        self._rng = random.Random(faults.seed)
        self._burst = burst_loss_rates(faults.loss, faults.burst_messages)
        self._bad: dict[str, bool] = {}  # Gilbert-Elliott state per sender key
        self._cv = threading.Condition()
        self._heap: list[tuple[float, int, str, bytes, Deliver]] = []
        self._order = itertools.count()
        self._thread: threading.Thread | None = None
        self._clock: Callable[[], float] | None = None
        self._closed = False
        self.lost = 0
        self.delayed = 0
        self.delivered_delayed = 0
        self.passed = 0

    def affects(self, key: str) -> bool:
        """Whether samples on ``key`` are subject to the faults."""
        if not self.faults.active:
            return False
        try:
            topic = keys.topic_of(key)
        except InvalidMessage:
            return False
        # A neighbour-scoped plan (zone/<ix>/<iy>/<id>) is a plan like any other.
        return (keys.PLAN_TOPIC if topic == keys.ZONE_TOPIC else topic) in self._topics

    def submit(self, key: str, payload: bytes, deliver: Deliver) -> None:
        """Drop, delay or deliver one received sample (call for affected keys only)."""
        f = self.faults
        with self._cv:
            if self._closed:
                return
            # Two draws per sample whatever the outcome, so the loss pattern does not depend
            # on the delay settings.
            u = self._rng.random()
            if self._burst is None:
                lose = u < f.loss
            else:
                enter, leave = self._burst
                lose = u >= leave if self._bad.get(key, False) else u < enter
                self._bad[key] = lose
            wait_ms = max(0.0, f.delay_ms + f.jitter_ms * (2.0 * self._rng.random() - 1.0))
            if lose:
                self.lost += 1
            elif wait_ms <= 0.0:
                self.passed += 1
            else:
                self.delayed += 1
                now = time.monotonic() if self._clock is None else self._clock()
                due = now + wait_ms / 1000.0
                heapq.heappush(self._heap, (due, next(self._order), key, payload, deliver))
                if self._clock is not None:
                    return
                if self._thread is None:
                    self._thread = threading.Thread(
                        target=self._serve, name="zform-fault-scheduler", daemon=True
                    )
                    self._thread.start()
                self._cv.notify()
                return
        if lose:
            self.drops.count(INJECTED_LOSS)
        else:
            deliver(key, payload)

    def use_clock(self, now: Callable[[], float]) -> None:
        """Count delays on ``now`` (simulated time, s) from here on; see the class docstring."""
        with self._cv:
            self._clock = now

    def release(self, now: float) -> int:
        """Hand on the delayed samples due at simulated time ``now``; how many."""
        due: list[tuple[str, bytes, Deliver]] = []
        with self._cv:
            while self._heap and self._heap[0][0] <= now and not self._closed:
                _, _, key, payload, deliver = heapq.heappop(self._heap)
                due.append((key, payload, deliver))
            self.delivered_delayed += len(due)
        for key, payload, deliver in due:
            deliver(key, payload)
        return len(due)

    def _serve(self) -> None:
        while True:
            with self._cv:
                while not self._closed:
                    if self._heap:
                        wait = self._heap[0][0] - time.monotonic()
                        if wait <= 0.0:
                            break
                        self._cv.wait(wait)
                    else:
                        self._cv.wait()
                if self._closed:
                    return
                _, _, key, payload, deliver = heapq.heappop(self._heap)
                self.delivered_delayed += 1
            # Outside the lock: a slow consumer never blocks new submissions.
            deliver(key, payload)

    @property
    def pending(self) -> int:
        """Delayed samples not yet delivered."""
        with self._cv:
            return len(self._heap)

    def stats(self) -> AgentFaults:
        """The configuration and what was done, for run reports."""
        with self._cv:
            return AgentFaults(
                **self.faults.settings(),
                injected_loss=self.lost,
                delayed=self.delayed,
                delivered_delayed=self.delivered_delayed,
                undelayed=self.passed,
                pending=len(self._heap),
            )

    def close(self) -> None:
        """Stop the scheduler, discard (and count) what is still queued (idempotent).

        Returns within :data:`SCHEDULER_JOIN_S` even if a delivery callback is stuck.
        """
        with self._cv:
            if self._closed:
                return
            self._closed = True
            pending = len(self._heap)
            self._heap.clear()
            self._cv.notify_all()
            thread = self._thread
        for _ in range(pending):
            self.drops.count(INJECTED_PENDING_AT_CLOSE)
        if thread is not None and thread is not threading.current_thread():
            thread.join(SCHEDULER_JOIN_S)


# Started transports, closed before the interpreter joins Zenoh's threads.
_OPEN: weakref.WeakSet[Transport] = weakref.WeakSet()
_HOOK_LOCK = threading.Lock()
_hook_installed = False


def _close_all_open() -> None:
    for transport in list(_OPEN):
        transport.close()


def _install_exit_hook() -> None:
    global _hook_installed
    with _HOOK_LOCK:
        if _hook_installed:
            return
        register = getattr(threading, "_register_atexit", None)
        try:
            if register is not None:
                register(_close_all_open)
            else:  # pragma: no cover - CPython < 3.9 or another interpreter
                atexit.register(_close_all_open)
        except RuntimeError:
            # Interpreter already shutting down; close() must be called explicitly.
            atexit.register(_close_all_open)
        _hook_installed = True


def exit_on_signals(signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)) -> None:
    """Make ``signals`` raise ``SystemExit(128 + signum)`` in the main thread.

    The interpreter then unwinds normally: ``with Transport(...)`` blocks and
    ``finally`` clauses run, and any Transport still open is closed by the exit
    hook before Zenoh's threads are joined. Call from the main thread.
    """

    def handler(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    for signum in signals:
        signal.signal(signum, handler)


class Transport:
    """A Zenoh session with cached publishers, subscriptions and presence.

    Use as ``with Transport(cfg) as t: ...`` or call :meth:`start` and
    :meth:`close`. Callbacks run on Zenoh threads; an exception raised by a
    callback is logged and counted under ``"callback_error"`` in
    :attr:`drops`, and never kills the thread.

    Do not call :meth:`close` from inside a subscription callback.
    """

    def __init__(self, cfg: TransportConfig) -> None:
        self.cfg = cfg
        self.faults = FaultInjector(cfg.faults, DropCounter())
        self.drops = self.faults.drops
        self._session: zenoh.Session | None = None
        self._publishers: dict[tuple[str, bool], zenoh.Publisher] = {}
        self._entities: list[Any] = []
        self._wait_inboxes: list[WaitInbox] = []
        self._lock = threading.RLock()
        self._closed = False

    @property
    def drops(self) -> DropCounter:
        """Counts of dropped samples by reason (injected losses included)."""
        return self._drops

    @drops.setter
    def drops(self, counter: DropCounter) -> None:
        # A process that retries with a fresh Transport hands its counter over: the fault
        # injector must count into that one too.
        self._drops = counter
        self.faults.drops = counter

    # ------------------------------------------------------------------ lifetime

    def start(self) -> Transport:
        """Open the session (idempotent while open).

        Raises
        ------
        TransportError
            If the session cannot be opened or the transport was closed.
        """
        with self._lock:
            if self._closed:
                raise TransportError("transport already closed")
            if self._session is not None:
                return self
            config = build_config(self.cfg)
            try:
                self._session = zenoh.open(config)
            except zenoh.ZError as exc:
                raise TransportError(f"cannot open zenoh session: {exc}") from exc
            _install_exit_hook()
            _OPEN.add(self)
        return self

    def __enter__(self) -> Transport:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        """True between :meth:`start` and :meth:`close`."""
        return self._session is not None and not self._closed

    @property
    def zid(self) -> str:
        """Zenoh id of this session."""
        return str(self._require().zid())

    def close(self) -> None:
        """Undeclare everything and close the session.

        Idempotent; safe to call again from a signal handler running while the
        main thread is inside ``close`` (the lock is re-entrant and the second
        call returns at once).
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            session = self._session
            self._session = None
            entities = [*self._entities, *self._publishers.values()]
            self._entities.clear()
            self._publishers.clear()
            waiting, self._wait_inboxes = self._wait_inboxes, []
        for inbox in waiting:
            inbox.close()  # its subscriber and its watchdog
        for entity in reversed(entities):
            _undeclare(entity)
        # After the subscribers are gone nothing new is submitted; queued samples are counted.
        self.faults.close()
        if session is not None:
            try:
                session.close()
            except zenoh.ZError as exc:
                _log.warning("closing zenoh session: %s", exc)
        _OPEN.discard(self)

    def _require(self) -> zenoh.Session:
        session = self._session
        if session is None or self._closed:
            raise TransportError("transport is not open")
        return session

    # ------------------------------------------------------------------ data

    def put(self, key: str, payload: bytes, *, block: bool = False) -> bool:
        """Publish ``payload`` on ``key`` with the QoS of its topic.

        ``block=True`` waits for room in a congested link instead of dropping (for a sender
        that must account for every message it sends, such as the fuzz harness).
        Publishers are declared on first use and cached. Returns False (and
        sends nothing) once the transport is closed, so a loop racing with a
        signal-handler ``close`` does not crash.

        Raises
        ------
        TransportError
            If the transport was never started, or Zenoh fails.
        """
        publisher = self._publisher(key, block=block)
        if publisher is None:
            return False
        try:
            publisher.put(payload)
        except zenoh.ZError as exc:
            if self._closed:
                return False
            raise TransportError(f"put {key!r}: {exc}") from exc
        return True

    def matched(self, key: str) -> bool:
        """Whether any subscriber (in this session or a peer's) matches ``key`` now.

        For a stream only monitors read: its sender skips the encoding while nobody listens.
        False once the transport is closed.
        """
        publisher = self._publisher(key)
        if publisher is None:
            return False
        try:
            return bool(publisher.matching_status.matching)
        except zenoh.ZError as exc:
            if self._closed:
                return False
            raise TransportError(f"matching status {key!r}: {exc}") from exc

    def prepare_publisher(self, key: str) -> None:
        """Declare (and cache) the publisher of ``key`` now rather than on its first put.

        For keys a process may start publishing on in a hurry (a new virtual-leader host): the
        declaration and its propagation then happen before the first sample matters.
        """
        self._publisher(key)

    def _publisher(self, key: str, *, block: bool = False) -> Any:
        with self._lock:
            if self._closed:
                return None
            session = self._require()
            publisher = self._publishers.get((key, block))
            if publisher is None:
                qos = _qos_for(key)
                try:
                    publisher = session.declare_publisher(
                        key,
                        congestion_control=zenoh.CongestionControl.BLOCK
                        if block
                        else qos.congestion,
                        priority=qos.priority,
                        express=qos.express,
                    )
                except zenoh.ZError as exc:
                    raise TransportError(f"declare publisher {key!r}: {exc}") from exc
                self._publishers[(key, block)] = publisher
            return publisher

    def _handler(self, on_sample: Callable[[zenoh.Sample], None]) -> Any:
        return _data_handler(on_sample, self.cfg.direct_callbacks)

    def _guard(self, callback: Callable[..., None], *args: Any) -> None:
        try:
            callback(*args)
        except Exception:
            # WHY: an exception escaping into Zenoh's callback thread would be
            # lost or kill the thread; count it and keep receiving.
            self.drops.count(CALLBACK_ERROR)
            _log.exception("transport callback failed")

    def _receive(self, key: str, payload: bytes, deliver: Deliver) -> None:
        # Every data sample passes here, so injected faults hit callbacks and rings alike.
        if self.faults.affects(key):
            self.faults.submit(key, payload, deliver)
        else:
            deliver(key, payload)

    def fault_clock(self, now: Callable[[], float]) -> None:
        """Injected delays count on ``now`` (simulated time) and are handed on by
        :meth:`release_faults` (FaultInjector.use_clock)."""
        self.faults.use_clock(now)

    def release_faults(self, now: float) -> int:
        """Deliver the injected-delay samples due at simulated time ``now``."""
        return self.faults.release(now)

    def fault_stats(self) -> AgentFaults:
        """Injected faults of this transport: the configuration and the counts so far."""
        return self.faults.stats()

    def _declare(self, make: Callable[[zenoh.Session], Any], what: str) -> Any:
        with self._lock:
            session = self._require()
            try:
                entity = make(session)
            except zenoh.ZError as exc:
                raise TransportError(f"{what}: {exc}") from exc
            self._entities.append(entity)
            return entity

    def subscribe(self, key_expr: str, callback: Callable[[str, bytes], None]) -> Handle:
        """Call ``callback(key, payload)`` for every sample on ``key_expr`` (on a Zenoh thread)."""

        def deliver(key: str, payload: bytes) -> None:
            self._guard(callback, key, payload)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._receive(str(sample.key_expr), sample.payload.to_bytes(), deliver)

        entity = self._declare(
            lambda s: s.declare_subscriber(key_expr, self._handler(on_sample)),
            f"subscribe {key_expr!r}",
        )
        return Handle(entity)

    def subscribe_ring(self, key_expr: str, capacity: int, *, remote_only: bool = False) -> Inbox:
        """Queue samples on ``key_expr`` in a ring of ``capacity``; the oldest drop when full
        (counted under ``ring_overflow``). ``remote_only``: not this session's own puts."""
        _check_capacity(capacity)
        inbox = Inbox(capacity, self.drops, RING_OVERFLOW)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._receive(str(sample.key_expr), sample.payload.to_bytes(), inbox._push)

        inbox._subscriber = self._declare(
            lambda s: s.declare_subscriber(
                key_expr, self._handler(on_sample), allowed_origin=_origin(remote_only)
            ),
            f"subscribe_ring {key_expr!r}",
        )
        return inbox

    def subscribe_pull(
        self, key_expr: str, capacity: int, *, remote_only: bool = False
    ) -> PullInbox | Inbox:
        """Queue samples on ``key_expr`` in Zenoh's own ring of ``capacity`` (oldest dropped
        when full, uncounted: see :class:`PullInbox`), taken with ``drain()``.
        ``remote_only``: not this session's own puts.

        On a topic with injected faults, a :class:`subscribe_ring` inbox instead: a delay
        counts from the sample's arrival there, as on every other subscription (from the
        drain, it would add up to a consumer's period to every delay asked for).
        """
        _check_capacity(capacity)
        if self.faults.affects(key_expr):
            return self.subscribe_ring(key_expr, capacity, remote_only=remote_only)
        subscriber = self._declare(
            lambda s: s.declare_subscriber(
                key_expr,
                zenoh.handlers.RingChannel(capacity),
                allowed_origin=_origin(remote_only),
            ),
            f"subscribe_pull {key_expr!r}",
        )
        return PullInbox(subscriber)

    def subscribe_wait(self, key_expr: str, capacity: int) -> WaitInbox | Inbox:
        """Queue samples on ``key_expr`` in Zenoh's own ring of ``capacity`` (oldest dropped
        when full, uncounted: the consumer counts gaps in the sequence numbers), for one
        consumer that waits for each sample (:class:`WaitInbox`).

        On a topic with injected faults, a :class:`subscribe_ring` inbox instead (faults act on
        a sample's arrival, which only a callback sees).
        """
        _check_capacity(capacity)
        if self.faults.affects(key_expr):
            return self.subscribe_ring(key_expr, capacity)
        session = self._require()

        def wake(token: bytes) -> None:
            session.delete(
                key_expr, attachment=token, allowed_destination=zenoh.Locality.SESSION_LOCAL
            )

        subscriber = self._declare(
            lambda s: s.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity)),
            f"subscribe_wait {key_expr!r}",
        )
        inbox = WaitInbox(subscriber, wake)
        with self._lock:
            self._wait_inboxes.append(inbox)
        return inbox

    def ring(self, capacity: int) -> Inbox:
        """An empty ring inbox fed by :meth:`subscribe_into` (several key expressions, one
        consumer: the zones of neighbour-scoped plans)."""
        _check_capacity(capacity)
        return Inbox(capacity, self.drops, RING_OVERFLOW)

    def subscribe_into(self, key_expr: str, inbox: Inbox, *, remote_only: bool = False) -> Handle:
        """Queue samples on ``key_expr`` into ``inbox``; close the handle to unsubscribe.
        ``remote_only``: not this session's own puts."""

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._receive(str(sample.key_expr), sample.payload.to_bytes(), inbox._push)

        entity = self._declare(
            lambda s: s.declare_subscriber(
                key_expr, self._handler(on_sample), allowed_origin=_origin(remote_only)
            ),
            f"subscribe_into {key_expr!r}",
        )
        return Handle(entity)

    # ------------------------------------------------------------------ presence

    def declare_presence(self, key: str) -> Handle:
        """Declare a liveliness token on ``key`` (removed on close or when this process dies)."""
        entity = self._declare(lambda s: s.liveliness().declare_token(key), f"token {key!r}")
        return Handle(entity)

    def watch_presence(self, key_expr: str, on_change: Callable[[str, bool], None]) -> Handle:
        """Call ``on_change(key, alive)`` as tokens on ``key_expr`` appear and vanish.

        Tokens that exist already are reported at once (``history=True``).
        ``alive`` is True on PUT (token declared) and False on DELETE (token
        undeclared, session closed, or lease expired).
        """

        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self._guard(on_change, str(sample.key_expr), alive)

        entity = self._declare(
            lambda s: s.liveliness().declare_subscriber(key_expr, on_sample, history=True),
            f"watch_presence {key_expr!r}",
        )
        return Handle(entity)

    def get_presence(self, key_expr: str, timeout_s: float = DEFAULT_GET_TIMEOUT_S) -> list[str]:
        """Keys of the liveliness tokens alive on ``key_expr`` now (sorted)."""
        session = self._require()
        try:
            replies = session.liveliness().get(key_expr, timeout=timeout_s)
            found = set()
            for reply in replies:
                sample = reply.ok
                if sample is not None:
                    found.add(str(sample.key_expr))
        except zenoh.ZError as exc:
            raise TransportError(f"liveliness get {key_expr!r}: {exc}") from exc
        return sorted(found)

    # ------------------------------------------------------------------ queries

    def serve(self, key_expr: str, on_request: Callable[[Request], None]) -> Handle:
        """Answer queries on ``key_expr``: ``on_request(request)`` runs on a Zenoh thread; the
        request may be answered there or later from any thread (:class:`Request`); the
        querier's answer ends when the request is closed (or its timeout passes)."""

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._guard(on_request, Request(query, str(query.key_expr), payload))

        entity = self._declare(
            lambda s: s.declare_queryable(key_expr, on_query), f"queryable {key_expr!r}"
        )
        return Handle(entity)

    def query(
        self, key_expr: str, payload: bytes | None = None, timeout_s: float = DEFAULT_GET_TIMEOUT_S
    ) -> list[tuple[str, bytes]]:
        """Ask every queryable matching ``key_expr``; their answers ``(key, payload)`` as they
        came within ``timeout_s`` (error replies are left out). Blocks until every queryable
        has answered or the timeout has passed."""
        session = self._require()
        out: list[tuple[str, bytes]] = []
        try:
            replies = session.get(key_expr, payload=payload, timeout=timeout_s)
            for reply in replies:
                sample = reply.ok
                if sample is not None:
                    out.append((str(sample.key_expr), sample.payload.to_bytes()))
        except zenoh.ZError as exc:
            raise TransportError(f"get {key_expr!r}: {exc}") from exc
        return out


class Request:
    """A query received by :meth:`Transport.serve`: its key, its payload, and the means to
    answer it once (:meth:`answer`) and to end it (:meth:`close`, idempotent)."""

    def __init__(self, query: Any, key: str, payload: bytes) -> None:
        self._query: Any = query
        self.key = key
        self.payload = payload
        self._lock = threading.Lock()

    def answer(self, key: str, payload: bytes) -> bool:
        """Send one reply on ``key`` (within the query's key expression); False once closed."""
        with self._lock:
            if self._query is None:
                return False
            try:
                self._query.reply(key, payload)
            except zenoh.ZError as exc:
                _log.warning("reply on %s: %s", key, exc)
                return False
            return True

    def close(self) -> None:
        """End the query: the querier stops waiting for this answerer."""
        with self._lock:
            query, self._query = self._query, None
        if query is not None:
            with contextlib.suppress(zenoh.ZError):
                query.drop()
