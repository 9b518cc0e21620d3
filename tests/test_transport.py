"""Integration tests of the Zenoh transport on loopback (no multicast, real processes)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from testkit import wait_for

from zform.errors import InvalidParameter, TransportError
from zform.runtime import keys
from zform.runtime.transport import (
    CALLBACK_ERROR,
    RING_OVERFLOW,
    WAIT_TICK_S,
    FaultConfig,
    Inbox,
    Transport,
    TransportConfig,
    WaitInbox,
    build_config,
    free_tcp_port,
)

SWARM = "test-transport"
LEASE_MS = 500
"""Lease used by every session in these tests, ms."""
DETECTION_MARGIN_S = 0.7
"""Allowed detection latency beyond one lease (timer granularity, scheduling)."""
CONNECT_TIMEOUT_S = 5.0
"""Time allowed for two sessions to find each other on loopback."""
CLEAN_CLOSE_S = 1.0
"""A token must vanish this soon after its session closes."""
EXIT_TIMEOUT_S = 3.0
"""A process using Transport must exit this soon after SIGTERM."""
CHILD_READY_TIMEOUT_S = 15.0
"""Time for a child process to import zenoh and connect."""

REPO = Path(__file__).resolve().parents[1]


def _cfg(port: int, connect: int | None = None, swarm: str = SWARM) -> TransportConfig:
    return TransportConfig(
        swarm=swarm,
        listen=(f"tcp/127.0.0.1:{port}",),
        connect=() if connect is None else (f"tcp/127.0.0.1:{connect}",),
        multicast_scouting=False,
        lease_ms=LEASE_MS,
    )


@pytest.fixture
def pair() -> Iterator[tuple[Transport, Transport]]:
    """Two sessions: ``a`` listens, ``b`` connects to it."""
    port_a = free_tcp_port()
    a = Transport(_cfg(port_a)).start()
    b = Transport(_cfg(free_tcp_port(), connect=port_a)).start()
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def _publish_until_received(
    sender: Transport, key: str, received: Callable[[], bool], timeout_s: float = CONNECT_TIMEOUT_S
) -> None:
    """Put probes until the receiver sees one (the link and routes take a moment)."""
    deadline = time.monotonic() + timeout_s
    while not received():
        assert time.monotonic() < deadline, f"no sample on {key} within {timeout_s} s"
        sender.put(key, b"probe")
        time.sleep(0.02)


# ------------------------------------------------------------------------- config


def test_build_config_sets_lease_scouting_and_endpoints() -> None:
    cfg = TransportConfig(
        swarm="s1",
        listen=("tcp/127.0.0.1:7447",),
        connect=("tcp/127.0.0.1:7448",),
        lease_ms=400,
    )
    config = build_config(cfg)
    assert json.loads(config.get_json("transport/link/tx/lease")) == 400
    assert json.loads(config.get_json("transport/link/tx/keep_alive")) == 4
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7448"]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"swarm": "bad swarm"},
        {"swarm": ""},
        {"swarm": "ok", "mode": "broker"},
        {"swarm": "ok", "lease_ms": 1001},
        {"swarm": "ok", "lease_ms": 10},
        {"swarm": "ok", "lease_ms": True},
        {"swarm": "ok", "listen": ("127.0.0.1:7447",)},
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(InvalidParameter):
        TransportConfig(**kwargs)  # type: ignore[arg-type]


def test_credentials_on_a_listening_peer_are_refused() -> None:
    # A logged-in session must be a client that listens on nothing (zform.runtime.security).
    with pytest.raises(InvalidParameter):
        TransportConfig(swarm="s", user="u", password="p")


def test_put_before_start_raises_and_after_close_is_dropped() -> None:
    t = Transport(_cfg(free_tcp_port()))
    with pytest.raises(TransportError):
        t.put(keys.plan(SWARM, 0), b"x")
    t.start()
    t.close()
    t.close()  # idempotent
    assert t.put(keys.plan(SWARM, 0), b"x") is False
    with pytest.raises(TransportError):
        t.start()


def test_free_tcp_port_is_bindable() -> None:
    import socket

    port = free_tcp_port()
    assert 1024 <= port <= 65535
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


# ------------------------------------------------------------------------- data


def test_two_sessions_exchange_messages_in_order(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    got: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_plan(key: str, payload: bytes) -> None:
        with lock:
            got.append((key, payload))

    a.subscribe(keys.plans_all(SWARM), on_plan)
    _publish_until_received(b, keys.plan(SWARM, 7), lambda: bool(got))
    with lock:
        got.clear()
    payloads = [i.to_bytes(2, "big") for i in range(200)]
    for payload in payloads:
        assert b.put(keys.plan(SWARM, 7), payload)
    assert wait_for(lambda: len(got) >= len(payloads), 2.0)
    with lock:
        tail = [p for k, p in got if p != b"probe"]
        assert {k for k, _ in got} == {keys.plan(SWARM, 7)}
    assert tail == payloads  # reliable and in order on one link

    # And the other direction, on an express (mocap) topic.
    back: list[bytes] = []
    b.subscribe(keys.mocap(SWARM, 7), lambda k, p: back.append(p))
    _publish_until_received(a, keys.mocap(SWARM, 7), lambda: bool(back))


def test_swarms_do_not_mix() -> None:
    port = free_tcp_port()
    with (
        Transport(_cfg(port, swarm="red")) as red,
        Transport(_cfg(free_tcp_port(), connect=port, swarm="blue")) as blue,
        Transport(_cfg(free_tcp_port(), connect=port, swarm="red")) as red2,
    ):
        red_got: list[str] = []
        blue_got: list[str] = []
        red.subscribe(keys.plans_all("red"), lambda k, p: red_got.append(k))
        blue.subscribe(keys.plans_all("blue"), lambda k, p: blue_got.append(k))
        _publish_until_received(red2, keys.plan("red", 1), lambda: bool(red_got))
        blue.put(keys.plan("blue", 2), b"b")
        time.sleep(0.2)
    assert set(red_got) == {keys.plan("red", 1)}
    assert set(blue_got) <= {keys.plan("blue", 2)}


def test_callback_exception_is_counted_and_thread_survives(
    pair: tuple[Transport, Transport],
) -> None:
    a, b = pair
    good: list[bytes] = []

    def flaky(key: str, payload: bytes) -> None:
        if payload == b"boom":
            raise RuntimeError("callback bug")
        good.append(payload)

    a.subscribe(keys.trades_all(SWARM), flaky)
    _publish_until_received(b, keys.trade(SWARM, 1), lambda: bool(good))
    for _ in range(3):
        b.put(keys.trade(SWARM, 1), b"boom")
    b.put(keys.trade(SWARM, 1), b"after")
    assert wait_for(lambda: b"after" in good, 2.0)
    assert a.drops.get(CALLBACK_ERROR) == 3


def test_ring_inbox_drops_oldest_when_full(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    capacity = 5
    # The trade topic blocks under congestion (mocap would drop): all of the burst arrives.
    inbox = a.subscribe_ring(keys.trades_all(SWARM), capacity)
    _publish_until_received(b, keys.trade(SWARM, 3), lambda: inbox.try_recv() is not None)
    while inbox.recv(0.2) is not None:  # drain the probes
        pass
    overflow_before = a.drops.get(RING_OVERFLOW)
    count = 50
    for i in range(count):
        b.put(keys.trade(SWARM, 3), i.to_bytes(1, "big"))
    last = (count - 1).to_bytes(1, "big")
    # Nobody reads while the burst arrives: wait until every sample past the ring's capacity
    # has pushed out an older one (a fixed sleep was too short on a slow machine).
    assert wait_for(
        lambda: a.drops.get(RING_OVERFLOW) - overflow_before == count - capacity, 10.0
    ), f"overflow drops {a.drops.get(RING_OVERFLOW) - overflow_before}, want {count - capacity}"
    received: list[bytes] = []
    while (item := inbox.try_recv()) is not None:
        assert item[0] == keys.trade(SWARM, 3)
        received.append(item[1])
    assert len(received) == capacity
    assert received[-1] == last
    values = [int.from_bytes(r, "big") for r in received]
    assert values == sorted(values)  # oldest dropped, order kept
    assert values == list(range(count - len(values), count))
    assert inbox.recv(0.05) is None
    with pytest.raises(InvalidParameter):
        a.subscribe_ring(keys.mocap_all(SWARM), 0)


def test_pull_inbox_hands_over_what_zenoh_queued_newest_kept(
    pair: tuple[Transport, Transport],
) -> None:
    a, b = pair
    capacity = 5
    inbox = a.subscribe_pull(keys.trades_all(SWARM), capacity)  # trades block: all arrive
    _publish_until_received(b, keys.trade(SWARM, 3), lambda: bool(inbox.drain()))
    time.sleep(0.2)
    inbox.drain()  # the probes still on their way
    count = 50
    for i in range(count):
        b.put(keys.trade(SWARM, 3), i.to_bytes(1, "big"))
    drains: list[list[int]] = []
    deadline = time.monotonic() + 10.0
    while not drains or drains[-1][-1:] != [count - 1]:
        assert time.monotonic() < deadline, f"the burst's last sample never came: {drains}"
        time.sleep(0.1)
        got = inbox.drain()
        assert all(k == keys.trade(SWARM, 3) for k, _ in got)
        if got:
            drains.append([int.from_bytes(p, "big") for _, p in got])
    # Never more than the ring holds; in order; what is dropped is the oldest.
    assert all(len(d) <= capacity for d in drains)
    values = [v for d in drains for v in d]
    assert values == sorted(set(values))
    assert inbox.drain() == []
    inbox.close()
    inbox.close()  # idempotent
    b.put(keys.trade(SWARM, 3), b"late")
    assert inbox.drain() == []  # closed: nothing more, and no error
    with pytest.raises(InvalidParameter):
        a.subscribe_pull(keys.trades_all(SWARM), 0)


def test_pull_inbox_remote_only_skips_own_puts(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    inbox = a.subscribe_pull(keys.trades_all(SWARM), 16, remote_only=True)
    _publish_until_received(b, keys.trade(SWARM, 2), lambda: bool(inbox.drain()))
    a.put(keys.trade(SWARM, 1), b"own")
    b.put(keys.trade(SWARM, 2), b"remote")
    got: list[bytes] = []
    assert wait_for(lambda: got.extend(p for _, p in inbox.drain()) or b"remote" in got, 5.0)
    assert b"own" not in got


def test_wait_inbox_wakes_on_arrival_and_times_out(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    key = keys.mocap(SWARM, 2)
    inbox = a.subscribe_wait(key, 8)
    assert isinstance(inbox, WaitInbox)
    got: list[tuple[str, bytes, float] | None] = []
    _publish_until_received(
        b, key, lambda: got.append(inbox.recv_stamped(0.0)) or got[-1] is not None
    )
    time.sleep(0.2)
    while inbox.recv_stamped(0.0) is not None:
        pass  # the probes still on their way

    # Silence: the wait ends after about its timeout, not at once and not never.
    began = time.perf_counter()
    assert inbox.recv_stamped(0.2) is None
    waited = time.perf_counter() - began
    assert 0.19 <= waited <= 0.2 + 4 * WAIT_TICK_S, waited

    # A waiting consumer is woken by the sample itself and stamps it as it arrives.
    sent: list[float] = []
    threading.Timer(0.1, lambda: sent.append(time.perf_counter()) or b.put(key, b"pose")).start()
    item = inbox.recv_stamped(2.0)
    assert item is not None and item[:2] == (key, b"pose")
    assert sent and 0.0 <= item[2] - sent[0] < 0.1

    # A sample that came while the consumer was busy is stamped when taken, and counted.
    before = inbox.found_waiting  # the probes taken above were waiting too
    b.put(key, b"queued")
    time.sleep(0.3)  # the consumer comes back late
    taken = time.perf_counter()
    item = inbox.recv_stamped(1.0)
    assert item is not None and item[1] == b"queued"
    assert item[2] >= taken and inbox.found_waiting == before + 1


def test_wait_inbox_ignores_foreign_deletes_and_ends_on_close(
    pair: tuple[Transport, Transport],
) -> None:
    a, b = pair
    key = keys.mocap(SWARM, 3)
    inbox = a.subscribe_wait(key, 8)
    _publish_until_received(b, key, lambda: inbox.recv_stamped(0.0) is not None)
    time.sleep(0.2)
    while inbox.recv_stamped(0.0) is not None:
        pass
    # A DELETE from another session (no data, not our watchdog's token) neither ends the wait
    # nor comes out as a sample.
    threading.Timer(0.05, lambda: b._require().delete(key, attachment=b"x" * 16)).start()
    threading.Timer(0.3, lambda: b.put(key, b"after")).start()
    item = inbox.recv_stamped(5.0)
    assert item is not None and item[1] == b"after"

    # Closing ends a running wait at once, and later calls return None without waiting.
    results: list[object] = []
    consumer = threading.Thread(target=lambda: results.append(inbox.recv_stamped(30.0)))
    consumer.start()
    time.sleep(0.1)
    closed_at = time.monotonic()
    inbox.close()
    consumer.join(timeout=5.0)
    assert not consumer.is_alive() and results == [None]
    assert time.monotonic() - closed_at < 1.0
    assert inbox.recv_stamped(30.0) is None
    inbox.close()  # idempotent


def test_wait_inbox_on_a_faulted_topic_is_a_callback_ring() -> None:
    port = free_tcp_port()
    cfg = _cfg(port)
    faulted = TransportConfig(
        swarm=cfg.swarm,
        listen=cfg.listen,
        multicast_scouting=False,
        lease_ms=LEASE_MS,
        faults=FaultConfig(loss=0.5, topics=("mocap",)),
    )
    with Transport(faulted) as t:
        assert isinstance(t.subscribe_wait(keys.mocap(SWARM, 1), 8), Inbox)
        assert isinstance(t.subscribe_wait(keys.command(SWARM, 1), 8), WaitInbox)


def test_transport_close_ends_a_wait_in_another_thread() -> None:
    t = Transport(_cfg(free_tcp_port())).start()
    inbox = t.subscribe_wait(keys.mocap(SWARM, 1), 8)
    results: list[object] = []
    consumer = threading.Thread(target=lambda: results.append(inbox.recv_stamped(30.0)))
    consumer.start()
    time.sleep(0.1)
    t.close()
    consumer.join(timeout=5.0)
    assert not consumer.is_alive() and results == [None]


# ------------------------------------------------------------------------- presence


def test_presence_appears_and_vanishes_on_close(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    key = keys.presence(SWARM, "agent", 4)
    events: list[tuple[float, str, bool]] = []
    a.declare_presence(keys.presence(SWARM, "world", 0))
    a.watch_presence(
        keys.presence_all(SWARM), lambda k, alive: events.append((time.monotonic(), k, alive))
    )
    # history=True: a's own token, declared before the watch, is reported.
    assert wait_for(
        lambda: (keys.presence(SWARM, "world", 0), True) in [(k, v) for _, k, v in events], 2.0
    )
    b.declare_presence(key)
    assert wait_for(lambda: any(k == key and v for _, k, v in events), CONNECT_TIMEOUT_S)
    assert wait_for(lambda: key in a.get_presence(keys.presence_all(SWARM)), CONNECT_TIMEOUT_S)
    assert keys.parse_presence(key) == ("agent", 4)

    closed_at = time.monotonic()
    b.close()
    assert wait_for(lambda: any(k == key and not v for _, k, v in events), CLEAN_CLOSE_S)
    gone_at = next(t for t, k, v in events if k == key and not v)
    print(f"token removed {1e3 * (gone_at - closed_at):.1f} ms after close")
    assert key not in a.get_presence(keys.presence_all(SWARM))


def test_undeclared_token_is_reported_dead(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    key = keys.presence(SWARM, "leader-host", 9)
    events: list[tuple[str, bool]] = []
    a.watch_presence(keys.presence_all(SWARM), lambda k, alive: events.append((k, alive)))
    token = b.declare_presence(key)
    assert wait_for(lambda: (key, True) in events, CONNECT_TIMEOUT_S)
    token.close()
    assert wait_for(lambda: (key, False) in events, CLEAN_CLOSE_S)


# ------------------------------------------------------------------------- processes

_CHILD = textwrap.dedent(
    """
    import sys, time
    from zform.runtime import keys
    from zform.runtime.transport import Transport, TransportConfig, exit_on_signals

    swarm, port, connect, lease_ms, mode = sys.argv[1:6]
    exit_on_signals()
    cfg = TransportConfig(
        swarm=swarm,
        listen=(f"tcp/127.0.0.1:{port}",),
        connect=(f"tcp/127.0.0.1:{connect}",),
        lease_ms=int(lease_ms),
    )
    t = Transport(cfg).start()
    t.subscribe(keys.plans_all(swarm), lambda k, p: None)
    t.watch_presence(keys.presence_all(swarm), lambda k, a: None)
    t.declare_presence(keys.presence(swarm, "agent", 42))
    print("ready", flush=True)
    if mode == "return":
        # Leave main without closing: the exit hook must close the session.
        time.sleep(0.3)
        sys.exit(0)
    if mode == "wait":
        # Blocked in Zenoh's ring on a stream nobody publishes (the world stopped): only the
        # watchdog's wake-ups bring the main thread back to Python to see the signal.
        poses = t.subscribe_wait(keys.mocap(swarm, 42), 8)
        while True:
            poses.recv_stamped(0.2)
    while True:
        t.put(keys.plan(swarm, 42), b"alive")
        time.sleep(0.02)
    """
)


def _spawn_child(port: int, connect: int, mode: str) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen(
        [sys.executable, "-c", _CHILD, SWARM, str(port), str(connect), str(LEASE_MS), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _kill(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=5)


def _wait_ready(proc: subprocess.Popen[str]) -> None:
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(proc.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    reader.start()
    reader.join(CHILD_READY_TIMEOUT_S)
    assert result and result[0].strip() == "ready", f"child not ready: {result!r}"


@pytest.fixture
def watcher() -> Iterator[tuple[Transport, int, list[tuple[float, str, bool]]]]:
    """A listening session that records presence events with monotonic times."""
    port = free_tcp_port()
    events: list[tuple[float, str, bool]] = []
    t = Transport(_cfg(port)).start()
    t.watch_presence(
        keys.presence_all(SWARM), lambda k, alive: events.append((time.monotonic(), k, alive))
    )
    try:
        yield t, port, events
    finally:
        t.close()


CHILD_KEY = keys.presence(SWARM, "agent", 42)


def test_sigkilled_peer_is_declared_dead_within_lease(
    watcher: tuple[Transport, int, list[tuple[float, str, bool]]],
) -> None:
    _, port, events = watcher
    proc = _spawn_child(free_tcp_port(), port, "loop")
    try:
        _wait_ready(proc)
        assert wait_for(lambda: any(k == CHILD_KEY and v for _, k, v in events), 5.0)
        time.sleep(0.2)  # let keep-alives settle
        killed_at = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        bound = LEASE_MS / 1e3 + DETECTION_MARGIN_S
        assert wait_for(lambda: any(k == CHILD_KEY and not v for _, k, v in events), 3.0)
        dead_at = next(t for t, k, v in events if k == CHILD_KEY and not v)
        latency = dead_at - killed_at
        print(f"SIGKILL detection latency: {1e3 * latency:.0f} ms (lease {LEASE_MS} ms)")
        assert latency <= bound
    finally:
        _kill(proc)


def test_frozen_peer_is_declared_dead_by_lease_expiry(
    watcher: tuple[Transport, int, list[tuple[float, str, bool]]],
) -> None:
    """SIGSTOP keeps the socket open but silences the peer: only the lease can detect it.

    (With SIGKILL on loopback the kernel closes the socket and detection is
    almost immediate; this test exercises the lease itself.)
    """
    _, port, events = watcher
    proc = _spawn_child(free_tcp_port(), port, "loop")
    try:
        _wait_ready(proc)
        assert wait_for(lambda: any(k == CHILD_KEY and v for _, k, v in events), 5.0)
        time.sleep(0.2)
        stopped_at = time.monotonic()
        os.kill(proc.pid, signal.SIGSTOP)
        bound = LEASE_MS / 1e3 + DETECTION_MARGIN_S
        assert wait_for(lambda: any(k == CHILD_KEY and not v for _, k, v in events), 3.0)
        dead_at = next(t for t, k, v in events if k == CHILD_KEY and not v)
        latency = dead_at - stopped_at
        print(f"silent-peer (SIGSTOP) detection latency: {1e3 * latency:.0f} ms")
        # Faster than ~half a lease would mean something other than the lease fired.
        assert 0.5 * LEASE_MS / 1e3 <= latency <= bound
    finally:
        _kill(proc)


@pytest.mark.parametrize("mode", ["loop", "wait"])
def test_sigterm_exits_cleanly_and_promptly(
    watcher: tuple[Transport, int, list[tuple[float, str, bool]]], mode: str
) -> None:
    _, port, events = watcher
    proc = _spawn_child(free_tcp_port(), port, mode)
    try:
        _wait_ready(proc)
        assert wait_for(lambda: any(k == CHILD_KEY and v for _, k, v in events), 5.0)
        sent_at = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=EXIT_TIMEOUT_S)
        elapsed = time.monotonic() - sent_at
        stderr = proc.stderr.read() if proc.stderr else ""
        print(f"exit {1e3 * elapsed:.0f} ms after SIGTERM")
        assert rc == 128 + signal.SIGTERM, stderr
        assert "Traceback" not in stderr
        # A clean close removes the token at once, not after the lease expires.
        assert wait_for(lambda: any(k == CHILD_KEY and not v for _, k, v in events), 1.0)
    finally:
        _kill(proc)


def test_leaving_main_without_close_does_not_hang(
    watcher: tuple[Transport, int, list[tuple[float, str, bool]]],
) -> None:
    _, port, _ = watcher
    proc = _spawn_child(free_tcp_port(), port, "return")
    try:
        _wait_ready(proc)
        rc = proc.wait(timeout=EXIT_TIMEOUT_S)
        assert rc == 0
    finally:
        _kill(proc)


def test_free_ports_are_distinct_bindable_and_outside_the_ephemeral_range() -> None:
    """The launcher's ports for the world and each agent: no two alike, each free to listen on,
    none where an outgoing connection could take it first (below the ephemeral range)."""
    import socket

    from zform.runtime.transport import free_tcp_ports

    ports = free_tcp_ports(64)
    assert len(set(ports)) == 64
    with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
        ephemeral_lo = int(f.read().split()[0])
    assert all(1024 <= p < ephemeral_lo for p in ports)
    socks = []
    try:
        for p in ports:
            s = socket.socket()
            socks.append(s)
            s.bind(("127.0.0.1", p))  # released on return: each one can be listened on
            s.listen()
    finally:
        for s in socks:
            s.close()
    with pytest.raises(InvalidParameter):
        free_tcp_ports(-1)
    assert free_tcp_ports(0) == []
