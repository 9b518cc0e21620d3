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
import json
import logging
import signal
import socket
import threading
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Final

import zenoh

from zform.errors import InvalidMessage, InvalidParameter, TransportError
from zform.runtime import keys
from zform.runtime.messages import DropCounter

_log = logging.getLogger(__name__)

MODES: Final = ("peer", "client", "router")
"""Zenoh session modes a Transport may use."""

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
    user, password : reserved for authentication; not implemented yet, must be None
    """

    swarm: str
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip: bool = True
    lease_ms: int = 500
    user: str | None = None
    password: str | None = None

    def __post_init__(self) -> None:
        keys.validate_swarm(self.swarm)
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


def build_config(cfg: TransportConfig) -> zenoh.Config:
    """The one place a Zenoh config is built from a :class:`TransportConfig`.

    Raises
    ------
    TransportError
        If authentication is requested (not implemented yet) or Zenoh rejects a value.
    """
    if cfg.user is not None or cfg.password is not None:
        raise TransportError("user/password authentication is not implemented yet")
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
    for key, value in entries:
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise TransportError(f"zenoh config {key} = {value!r}: {exc}") from exc
    return config


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0 and release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port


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
        self._items: deque[tuple[str, bytes]] = deque(maxlen=capacity)
        self._ready = threading.Condition()
        self._drops = drops
        self._reason = reason
        self._subscriber: Any = None
        self._closed = False

    def _push(self, key: str, payload: bytes) -> None:
        with self._ready:
            if len(self._items) == self._items.maxlen:
                self._drops.count(self._reason)
            self._items.append((key, payload))
            self._ready.notify()

    def try_recv(self) -> tuple[str, bytes] | None:
        """The oldest queued ``(key, payload)``, or None if empty (never blocks)."""
        with self._ready:
            return self._items.popleft() if self._items else None

    def drain(self) -> list[tuple[str, bytes]]:
        """Everything queued, oldest first (never blocks)."""
        with self._ready:
            items = list(self._items)
            self._items.clear()
            return items

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        """Wait up to ``timeout_s`` s for a sample; None on timeout or after close."""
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
        self.drops = DropCounter()
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._entities: list[Any] = []
        self._lock = threading.RLock()
        self._closed = False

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
        for entity in reversed(entities):
            _undeclare(entity)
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

    def put(self, key: str, payload: bytes) -> bool:
        """Publish ``payload`` on ``key`` with the QoS of its topic.

        Publishers are declared on first use and cached. Returns False (and
        sends nothing) once the transport is closed, so a loop racing with a
        signal-handler ``close`` does not crash.

        Raises
        ------
        TransportError
            If the transport was never started, or Zenoh fails.
        """
        with self._lock:
            if self._closed:
                return False
            session = self._require()
            publisher = self._publishers.get(key)
            if publisher is None:
                qos = _qos_for(key)
                try:
                    publisher = session.declare_publisher(
                        key,
                        congestion_control=qos.congestion,
                        priority=qos.priority,
                        express=qos.express,
                    )
                except zenoh.ZError as exc:
                    raise TransportError(f"declare publisher {key!r}: {exc}") from exc
                self._publishers[key] = publisher
        try:
            publisher.put(payload)
        except zenoh.ZError as exc:
            if self._closed:
                return False
            raise TransportError(f"put {key!r}: {exc}") from exc
        return True

    def _guard(self, callback: Callable[..., None], *args: Any) -> None:
        try:
            callback(*args)
        except Exception:
            # WHY: an exception escaping into Zenoh's callback thread would be
            # lost or kill the thread; count it and keep receiving.
            self.drops.count(CALLBACK_ERROR)
            _log.exception("transport callback failed")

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

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._guard(callback, str(sample.key_expr), sample.payload.to_bytes())

        entity = self._declare(
            lambda s: s.declare_subscriber(key_expr, on_sample), f"subscribe {key_expr!r}"
        )
        return Handle(entity)

    def subscribe_ring(self, key_expr: str, capacity: int) -> Inbox:
        """Queue samples on ``key_expr`` in a ring of ``capacity``; the oldest drop when full
        (counted under ``ring_overflow``)."""
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise InvalidParameter(f"capacity must be a positive int, got {capacity!r}")
        inbox = Inbox(capacity, self.drops, RING_OVERFLOW)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                inbox._push(str(sample.key_expr), sample.payload.to_bytes())

        inbox._subscriber = self._declare(
            lambda s: s.declare_subscriber(key_expr, on_sample), f"subscribe_ring {key_expr!r}"
        )
        return inbox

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
