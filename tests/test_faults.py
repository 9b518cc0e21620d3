"""Injected faults: the transport's loss/delay injector, the CLI and launcher plumbing, the
simulator's handshake monitor, and one real multi-process ``zform up`` run under faults.

References are independent of the code under test: binomial bounds for the loss rate, the
wall clock for delays, :func:`zform.assignment.slot_tokens` for the batched token view, and
the physics (the world's collision count) for the closed loop.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from short_scenarios import short_study1
from testkit import assert_all_gone, wait_for
from typer.testing import CliRunner

from zform.assignment import ACCEPTING, COMMITTED, IDLE, PROPOSING, TradeState
from zform.assignment import slot_tokens as reference_slot_tokens
from zform.cli.main import app
from zform.errors import InvalidParameter
from zform.runtime import keys
from zform.runtime.launcher import Launcher, child_environment
from zform.runtime.messages import DropCounter
from zform.runtime.report import parse_team_report
from zform.runtime.transport import (
    INJECTED_LOSS,
    INJECTED_PENDING_AT_CLOSE,
    NO_FAULTS,
    FaultConfig,
    FaultInjector,
    Inbox,
    PullInbox,
    Transport,
    TransportConfig,
    free_tcp_port,
)
from zform.scenario_file import load_scenario
from zform.sim.handshake import HandshakeMonitor, is_permutation, owner_conflict, slot_tokens
from zform.sim.simulator import run_batch

SWARM = "test-faults"
PLAN_KEY = keys.plan(SWARM, 3)
SIGMAS = 5.0  # loss-rate bound: |observed - p| <= SIGMAS binomial standard deviations
SCHEDULING_SLACK_S = 0.1  # a delayed sample may arrive this much after its due time (2 busy cores)
PROMPT_CLOSE_S = 0.5  # close() with samples pending returns this soon
EXIT_TIMEOUT_S = 5.0  # a process leaving main with delayed samples pending exits this soon
CONNECT_TIMEOUT_S = 5.0
REPO = Path(__file__).resolve().parents[1]


class Sink:
    """Thread-safe record of delivered samples with their arrival time."""

    def __init__(self) -> None:
        self.items: list[tuple[float, str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.items.append((time.monotonic(), key, payload))

    def __len__(self) -> int:
        with self._lock:
            return len(self.items)

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, _, p in self.items]


def _payload(i: int) -> bytes:
    return i.to_bytes(4, "big")


# ------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs",
    [
        {"loss": 1.0},
        {"loss": -0.01},
        {"loss": math.nan},
        {"loss": True},
        {"loss": "0.1"},
        {"delay_ms": -1.0},
        {"jitter_ms": -0.5},
        {"delay_ms": math.inf},
        {"delay_ms": 9000.0, "jitter_ms": 2000.0},
        {"seed": 1.5},
        {"topics": ()},
        {"topics": ("plans",)},
        {"topics": "plan"},
    ],
)
def test_fault_config_rejects_bad_values(kwargs: dict[str, Any]) -> None:
    with pytest.raises(InvalidParameter):
        FaultConfig(**kwargs)


def test_fault_config_defaults_and_normalisation() -> None:
    assert not NO_FAULTS.active
    assert NO_FAULTS.topics == ("plan",)
    f = FaultConfig(loss=0, delay_ms=50, topics=["plan", "cmd", "plan"])  # type: ignore[arg-type]
    assert f.active and isinstance(f.loss, float) and f.topics == ("plan", "cmd")
    assert TransportConfig(swarm="s").faults is NO_FAULTS
    with pytest.raises(InvalidParameter):
        TransportConfig(swarm="s", faults="loss=0.1")  # type: ignore[arg-type]


def test_only_the_named_topics_are_affected() -> None:
    inj = FaultInjector(FaultConfig(loss=0.5), DropCounter())
    assert inj.affects(keys.plan(SWARM, 0)) and inj.affects(PLAN_KEY)
    assert not inj.affects(keys.mocap(SWARM, 3))
    assert not inj.affects(keys.command(SWARM, 3))
    assert not inj.affects(keys.world_status(SWARM))
    assert not inj.affects("not/a/zform/key")
    assert not FaultInjector(NO_FAULTS, DropCounter()).affects(PLAN_KEY)
    cmd = FaultInjector(FaultConfig(loss=0.5, topics=("cmd",)), DropCounter())
    assert cmd.affects(keys.command(SWARM, 1)) and not cmd.affects(PLAN_KEY)


# ------------------------------------------------------------------------- injector


def test_loss_rate_matches_the_probability_and_every_loss_is_counted() -> None:
    n, p = 20_000, 0.3
    drops = DropCounter()
    inj = FaultInjector(FaultConfig(loss=p, seed=11), drops)
    sink = Sink()
    for i in range(n):
        inj.submit(PLAN_KEY, _payload(i), sink)
    lost = drops.get(INJECTED_LOSS)
    assert lost == inj.lost
    assert lost + len(sink) == n  # nothing silently lost
    assert abs(lost / n - p) <= SIGMAS * math.sqrt(p * (1 - p) / n)
    # Survivors keep their order; a loss pattern is a function of the seed.
    got = [int.from_bytes(b, "big") for b in sink.payloads()]
    assert got == sorted(got)
    again = Sink()
    twin = FaultInjector(FaultConfig(loss=p, seed=11), DropCounter())
    other = Sink()
    stranger = FaultInjector(FaultConfig(loss=p, seed=12), DropCounter())
    for i in range(n):
        twin.submit(PLAN_KEY, _payload(i), again)
        stranger.submit(PLAN_KEY, _payload(i), other)
    assert again.payloads() == sink.payloads()
    assert other.payloads() != sink.payloads()


def test_delay_lies_within_delay_minus_and_plus_jitter() -> None:
    delay_ms, jitter_ms, n = 40.0, 30.0, 60
    inj = FaultInjector(FaultConfig(delay_ms=delay_ms, jitter_ms=jitter_ms, seed=5), DropCounter())
    sink = Sink()
    sent: dict[bytes, float] = {}
    try:
        for i in range(n):
            sent[_payload(i)] = time.monotonic()
            inj.submit(PLAN_KEY, _payload(i), sink)
            time.sleep(0.002)
        assert wait_for(lambda: len(sink) == n, 5.0)
    finally:
        inj.close()
    waits = np.array([t - sent[p] for t, _, p in sink.items])
    assert np.all(waits >= (delay_ms - jitter_ms) / 1000.0)
    assert np.all(waits <= (delay_ms + jitter_ms) / 1000.0 + SCHEDULING_SLACK_S)
    # The jitter is really drawn on both sides of the delay, as in the simulator's bus.
    assert np.any(waits < (delay_ms - 10.0) / 1000.0)
    assert np.any(waits > (delay_ms + 10.0) / 1000.0)
    assert inj.stats().delayed == n and inj.stats().delivered_delayed == n


def test_on_a_simulated_clock_a_delay_is_simulated_time() -> None:
    inj = FaultInjector(FaultConfig(delay_ms=300.0, jitter_ms=0.0), DropCounter())
    sim_now = [1.0]
    inj.use_clock(lambda: sim_now[0])
    sink = Sink()
    try:
        inj.submit(PLAN_KEY, _payload(1), sink)
        sim_now[0] = 1.1
        inj.submit(PLAN_KEY, _payload(2), sink)
        time.sleep(0.4)  # wall time passes: nothing is due on the simulated clock
        assert len(sink) == 0
        assert inj.release(1.29) == 0
        assert inj.release(1.31) == 1 and [p for _, _, p in sink.items] == [_payload(1)]
        assert inj.release(1.41) == 1 and len(sink) == 2
    finally:
        inj.close()
    assert inj.stats().delivered_delayed == 2


def test_burst_losses_come_in_runs_of_the_asked_mean() -> None:
    loss, burst, n = 0.3, 5.0, 20000
    drops = DropCounter()
    inj = FaultInjector(FaultConfig(loss=loss, burst_messages=burst, seed=3), drops)
    sink = Sink()
    try:
        for i in range(n):
            inj.submit(PLAN_KEY, _payload(i), sink)
    finally:
        inj.close()
    kept = {p for _, _, p in sink.items}
    lost = np.array([_payload(i) not in kept for i in range(n)])
    assert abs(lost.mean() - loss) < 0.03
    runs = np.count_nonzero(lost[1:] & ~lost[:-1])
    assert abs(np.count_nonzero(lost) / runs - burst) < 0.6
    # Independent losses of the same rate come in runs of 1 / (1 - loss) ~ 1.4.
    assert np.count_nonzero(lost) / runs > 3.0


def test_fixed_delay_without_loss_keeps_every_sample_in_order() -> None:
    drops = DropCounter()
    inj = FaultInjector(FaultConfig(delay_ms=15.0), drops)
    sink = Sink()
    n = 500
    try:
        for i in range(n):
            inj.submit(PLAN_KEY, _payload(i), sink)
        assert wait_for(lambda: len(sink) == n, 5.0)
    finally:
        inj.close()
    assert sink.payloads() == [_payload(i) for i in range(n)]
    assert drops.total == 0


def test_close_with_samples_pending_returns_promptly_and_counts_them() -> None:
    drops = DropCounter()
    inj = FaultInjector(FaultConfig(delay_ms=5000.0), drops)
    sink = Sink()
    for i in range(10):
        inj.submit(PLAN_KEY, _payload(i), sink)
    assert inj.pending == 10
    thread = inj._thread
    assert thread is not None and thread.is_alive() and thread.daemon
    t0 = time.monotonic()
    inj.close()
    assert time.monotonic() - t0 < PROMPT_CLOSE_S
    assert not thread.is_alive()
    assert inj.pending == 0 and len(sink) == 0
    assert drops.get(INJECTED_PENDING_AT_CLOSE) == 10
    inj.submit(PLAN_KEY, b"late", sink)  # after close: ignored, no thread restarted
    inj.close()  # idempotent
    assert len(sink) == 0 and inj._thread is thread


# ------------------------------------------------------------------------- real transport


@pytest.mark.parametrize("inbox", ["ring", "pull"])
def test_transport_injects_on_receive_between_two_sessions(inbox: str) -> None:
    """A pull subscription on a faulty topic is a callback ring too: delays count from the
    arrival."""
    port = free_tcp_port()
    faults = FaultConfig(loss=0.4, delay_ms=20.0, seed=2)
    rx = Transport(
        TransportConfig(swarm=SWARM, listen=(f"tcp/127.0.0.1:{port}",), faults=faults)
    ).start()
    tx = Transport(
        TransportConfig(
            swarm=SWARM,
            listen=(f"tcp/127.0.0.1:{free_tcp_port()}",),
            connect=(f"tcp/127.0.0.1:{port}",),
        )
    ).start()
    try:
        subscribe = rx.subscribe_ring if inbox == "ring" else rx.subscribe_pull
        ring = subscribe(keys.plans_all(SWARM), capacity=2000)
        assert isinstance(ring, Inbox)
        assert isinstance(rx.subscribe_pull(keys.mocap_all(SWARM), 8), PullInbox)  # no faults
        sink = Sink()
        # An unaffected topic; acks block under congestion (plans and mocap may be dropped by
        # Zenoh itself when flooded), so every one must arrive.
        rx.subscribe(keys.acks_all(SWARM), sink)
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while not ring.drain():  # probes until the route is up (some are lost)
            assert time.monotonic() < deadline, "no link"
            tx.put(PLAN_KEY, b"probe")
            time.sleep(0.05)
        assert wait_for(lambda: rx.faults.pending == 0, 1.0)
        time.sleep(0.1)
        ring.drain()
        lost0 = rx.drops.get(INJECTED_LOSS)
        n = 1000
        for i in range(n):
            assert tx.put(PLAN_KEY, _payload(i))
            assert tx.put(keys.ack(SWARM, 3), _payload(i))
            if i % 20 == 19:
                time.sleep(0.002)  # plans and mocap drop under congestion: do not flood
        got: list[bytes] = []

        def settled() -> bool:
            got.extend(p for _, p in ring.drain())
            return len(got) + rx.drops.get(INJECTED_LOSS) - lost0 >= n and len(sink) >= n

        assert wait_for(settled, 5.0)
        lost = rx.drops.get(INJECTED_LOSS) - lost0
        assert lost + len(got) == n
        assert abs(lost / n - 0.4) <= SIGMAS * math.sqrt(0.4 * 0.6 / n)
        ids = [int.from_bytes(p, "big") for p in got if p != b"probe"]
        assert ids == sorted(ids)  # a fixed delay keeps the order
        assert sink.payloads() == [_payload(i) for i in range(n)]  # acks untouched
        assert rx.fault_stats().injected_loss == rx.drops.get(INJECTED_LOSS)
        assert tx.drops.get(INJECTED_LOSS) == 0  # faults act in the configured process only
    finally:
        tx.close()
        rx.close()
    assert rx.faults.pending == 0


def test_swapped_drop_counter_receives_the_injected_losses() -> None:
    t = Transport(TransportConfig(swarm=SWARM, faults=FaultConfig(loss=0.5)))
    shared = DropCounter()
    t.drops = shared  # what a process retrying with a fresh Transport does
    for i in range(100):
        t.faults.submit(PLAN_KEY, _payload(i), lambda k, p: None)
    assert shared.get(INJECTED_LOSS) == t.faults.lost > 0


CHILD = """
import sys, time
sys.path.insert(0, {repo!r})
from zform.runtime import keys
from zform.runtime.transport import FaultConfig, Transport, TransportConfig

def main():
    t = Transport(TransportConfig(swarm="child", faults=FaultConfig(delay_ms=9000.0))).start()
    t.subscribe(keys.plans_all("child"), lambda k, p: None)
    deadline = time.monotonic() + 5.0
    while t.faults.pending == 0 and time.monotonic() < deadline:
        t.put(keys.plan("child", 1), b"x")
        time.sleep(0.05)
    print("pending", t.faults.pending, time.time(), flush=True)
    # Leave main without close(): the exit hook must close the transport and its scheduler.

main()
"""


def test_leaving_main_with_delayed_samples_pending_does_not_hang() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(CHILD.format(repo=str(REPO)))],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        out, err = proc.communicate(timeout=EXIT_TIMEOUT_S + 20.0)  # imports are slow here
        ended = time.time()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
    assert proc.returncode == 0, err
    _, pending, left_main = out.split()
    assert int(pending) >= 1  # the scheduler really had work when the interpreter left
    # It did not wait for the 9 s delay to run out.
    assert ended - float(left_main) < EXIT_TIMEOUT_S


# ------------------------------------------------------------------------- CLI and launcher


@pytest.mark.parametrize(
    "args",
    [
        ["agent", "square-to-line", "--id", "1", "--loss", "1.5"],
        ["agent", "square-to-line", "--id", "1", "--delay", "-5"],
        ["world", "square-to-line", "--jitter", "-1"],
        ["world", "square-to-line", "--fault-topics", "plans"],
        ["up", "square-to-line", "--loss", "1.0"],
    ],
)
def test_cli_rejects_bad_fault_options_before_starting_anything(args: list[str]) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output


def test_cli_reads_fault_options_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ZFORM_LOSS", "1.5")
    result = CliRunner().invoke(app, ["agent", "square-to-line", "--id", "1"])
    assert result.exit_code == 2  # the env value was read and validated


def test_launcher_passes_faults_to_agents_only(tmp_path: Path) -> None:
    sc = load_scenario("square-to-line")
    faults = FaultConfig(
        loss=0.1, delay_ms=50.0, jitter_ms=5.0, topics=("plan", "cmd"), burst_messages=4.0
    )
    launcher = Launcher(
        "square-to-line",
        sc,
        agents=4,
        clock="lockstep",
        actions=[],
        faults=faults,
        workdir=tmp_path,
    )
    agent = launcher.agent_spec(1).argv()
    at = agent.index("--loss")
    args = agent[at : at + 10]
    assert args == [
        "--loss",
        "0.1",
        "--delay",
        "50.0",
        "--jitter",
        "5.0",
        "--burst",
        "4.0",
        "--fault-topics",
        "plan,cmd",
    ]
    parsed = dict(zip(args[::2], args[1::2], strict=True))
    assert FaultConfig(
        loss=float(parsed["--loss"]),
        delay_ms=float(parsed["--delay"]),
        jitter_ms=float(parsed["--jitter"]),
        topics=tuple(parsed["--fault-topics"].split(",")),
        burst_messages=float(parsed["--burst"]),
    ) == replace(faults, seed=0)
    fault_options = {"--loss", "--delay", "--jitter", "--burst", "--fault-topics"}
    assert not fault_options & set(launcher.world_spec().argv())  # the referee sees all
    off = Launcher("square-to-line", sc, agents=4, clock="lockstep", actions=[], workdir=tmp_path)
    assert not fault_options & set(off.agent_spec(1).argv())
    # Nor do the user's own fault variables reach any child through inheritance.
    env = child_environment({"ZFORM_LOSS": "0.5", "ZFORM_DELAY_MS": "100", "PATH": "/bin"})
    assert env["PATH"] == "/bin" and not [k for k in env if k.startswith("ZFORM_")]


# ------------------------------------------------------------------------- simulator monitor


def _random_team_state(rng: np.random.Generator, n: int) -> TradeState:
    """A random but well-formed team state: some pairs mid-handshake, ids 1..n."""
    slot = rng.permutation(n).astype(np.int64)
    phase = np.full(n, IDLE)
    partner = np.full(n, -1)
    epoch = rng.integers(0, 5, n)
    give = np.full(n, -1)
    take = np.full(n, -1)
    order = rng.permutation(n)
    for a, b in zip(order[0::2], order[1::2], strict=False):
        kind = rng.integers(0, 4)
        if kind == 0:
            continue
        # a proposes give = slot[a], take = slot[b]; b accepted (released its slot).
        e = int(epoch[a])
        give[a], take[a] = slot[a], slot[b]
        give[b], take[b] = slot[a], slot[b]
        partner[a], partner[b] = b + 1, a + 1
        epoch[b] = e
        phase[b] = ACCEPTING
        if kind == 1:
            phase[a] = PROPOSING
        elif kind == 2:
            phase[a] = COMMITTED
            slot[a] = take[a]
        else:
            phase[a] = IDLE  # aborted: b will reclaim its slot
            partner[a] = -1
        slot[b] = -1
    z = np.zeros(n, dtype=np.int64)
    return TradeState(slot, phase, partner, epoch, give, take, np.zeros(n), z, z)


def _stack(states: list[TradeState]) -> TradeState:
    fields: dict[str, Any] = {
        f: np.concatenate([getattr(s, f) for s in states]) for f in TradeState.__dataclass_fields__
    }
    return TradeState(**fields)


def _to_zero_based(s: TradeState) -> TradeState:
    return replace(s, partner=np.where(s.partner >= 0, s.partner - 1, -1))


def test_batched_tokens_match_the_reference_and_form_permutations() -> None:
    rng = np.random.default_rng(4)
    n, t = 5, 200
    states = [_random_team_state(rng, n) for _ in range(t)]
    tokens = slot_tokens(_stack(states), t, n)
    for k, s in enumerate(states):
        ref = reference_slot_tokens(_to_zero_based(s), np.ones(n, dtype=bool))
        assert tokens[k].tolist() == ref.tolist()
    assert np.all(is_permutation(tokens, n))
    assert not np.any(owner_conflict(_stack(states).slot.reshape(t, n)))


def test_monitor_counts_a_broken_handshake_and_aborts() -> None:
    n = 4
    idle = TradeState(
        slot=np.array([0, 1, 2, 3]),
        phase=np.zeros(4, dtype=np.int64),
        partner=np.full(4, -1),
        epoch=np.zeros(4, dtype=np.int64),
        give=np.full(4, -1),
        take=np.full(4, -1),
        since=np.zeros(4),
        trades=np.zeros(4, dtype=np.int64),
        proposals=np.zeros(4, dtype=np.int64),
    )
    # Robot 1 proposes to robot 2 (slots 0 <-> 1); a one-sided switch would be a bug:
    proposing = replace(
        idle,
        phase=np.array([PROPOSING, 0, 0, 0]),
        partner=np.array([2, -1, -1, -1]),
        give=np.array([0, -1, -1, -1]),
        take=np.array([1, -1, -1, -1]),
    )
    one_sided = replace(proposing, slot=np.array([1, 1, 2, 3]))  # took 1 without the accept
    m = HandshakeMonitor(1, n)
    m.update(0.025, idle, proposing)
    m.update(0.050, proposing, one_sided)
    m.update(0.075, one_sided, idle)  # gives up: an abort
    c = m.counts()
    assert c.permutation_violations.tolist() == [1]
    assert c.owner_conflicts.tolist() == [1]
    assert c.aborted.tolist() == [1] and c.reclaimed.tolist() == [0]
    assert c.longest_s[0] == pytest.approx(0.025)
    # A handshake that never ends is stuck once it passes the threshold, counted once.
    m2 = HandshakeMonitor(1, n)
    m2.update(0.0, idle, proposing)
    for k in range(1, 60):
        m2.update(k * 0.025, proposing, proposing)
    c2 = m2.counts()
    assert c2.stuck.tolist() == [1] and c2.unfinished.tolist() == [1]
    assert c2.longest_s[0] == pytest.approx(59 * 0.025)


SHORT_STUDY1 = short_study1("study1-faults", duration_s=7.0)


@pytest.mark.slow
def test_simulated_handshake_stays_a_permutation_under_heavy_faults(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SHORT_STUDY1)
    sc = load_scenario(str(path)).with_overrides(assignment="live")  # every trade by messages
    clean, _ = run_batch(sc, list(range(8)))
    faulty, _ = run_batch(sc.with_overrides(loss=0.3, delay_ms=100.0), list(range(8)))
    assert sum(r.swaps for r in clean) > 0  # trades happen: the check is not vacuous
    assert all(r.permutation_violations == 0 and r.owner_conflicts == 0 for r in clean + faulty)
    assert all(r.aborted_handshakes == 0 for r in clean)  # no fault, no abort
    assert max(r.longest_handshake_s for r in clean) <= 0.1  # three plan steps, fault-free
    assert max(r.longest_handshake_s for r in faulty) > max(r.longest_handshake_s for r in clean)


# ------------------------------------------------------------------------- zform up


@pytest.mark.slow
def test_zform_up_with_loss_and_delay_flies_without_collision(tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(SHORT_STUDY1)
    report = tmp_path / "report.json"
    args = [
        "up",
        str(path),
        "--clock",
        "lockstep",
        "--seed",
        "0",
        "--loss",
        "0.1",
        "--delay",
        "50",
        "--quiet",
        "--json",
        str(report),
        "--workdir",
        str(tmp_path / "run"),
    ]
    env = {k: v for k, v in os.environ.items() if not k.startswith("ZFORM_")}
    t0 = time.monotonic()
    result = CliRunner().invoke(app, args, env=env)  # the launcher bounds the run's time
    assert time.monotonic() - t0 < 180.0
    assert report.exists(), f"{result.output}; logs in {tmp_path / 'run'}"
    doc = parse_team_report(json.loads(report.read_text()))
    rt = doc.runtime
    assert rt is not None
    assert_all_gone(rt.pids.values())  # nothing left behind
    faults = rt.faults
    assert faults.active and faults.loss == 0.1 and faults.delay_ms == 50.0
    assert faults.agents_reporting == 4
    assert faults.injected_loss > 0
    assert rt.messages.dropped.get("injected_loss", 0) == faults.injected_loss
    # The world is the referee: it saw every plan and injected nothing.
    assert "injected_loss" not in rt.world.dropped
    assert doc.summary.collisions == 0
    assert rt.slot_conflicts == 0
