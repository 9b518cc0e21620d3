"""Hostile input: every generator of ``zform.tooling.fuzz`` is rejected by the real decoders
with the reason it claims, and a live team under fuzz keeps flying with every message counted.

The unit tests use the decoders of :mod:`zform.runtime.messages` and the key parser of
:mod:`zform.runtime.keys` directly (not the harness). The live test starts the world and the
agents as real processes (lockstep clock) through the harness and checks the per-receiver,
per-reason accounting against the processes' own counters.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from short_scenarios import short_study1
from testkit import assert_all_gone

from zform.errors import InvalidMessage
from zform.runtime import keys
from zform.runtime import messages as m
from zform.tooling import fuzz as f

SAMPLES_PER_GENERATOR = 200
SWARM = "fuzz-test"
ROBOTS = 4

PAIRS = [(kind, name) for kind in f.KINDS for name in f.applicable(kind)]


def _reason(kind: str, payload: bytes, key_id: int | None) -> str | None:
    """The reason the real decoder drops ``payload`` for, or None if it accepts it."""
    try:
        f.DECODERS[kind](payload, key_id)
    except InvalidMessage as exc:
        return exc.reason
    return None


@pytest.mark.parametrize("kind", f.KINDS)
def test_templates_are_valid(kind: str) -> None:
    """The unmutated templates decode: every rejection below is the mutation's doing."""
    for rid in (0, 1, 3):
        key_id = None if kind == "world_status" else rid
        assert _reason(kind, m.encode(f.valid_message(kind, rid)), key_id) is None
        assert _reason(kind, f.pack(f.valid_map(kind, rid)), key_id) is None


@pytest.mark.parametrize(("kind", "generator"), PAIRS, ids=[f"{k}-{g}" for k, g in PAIRS])
def test_generator_output_is_rejected_with_its_reason(kind: str, generator: str) -> None:
    rng = np.random.default_rng(abs(hash((kind, generator))) % 2**32)
    seen: Counter[bytes] = Counter()
    for _ in range(SAMPLES_PER_GENERATOR):
        key_id = int(rng.integers(0 if kind == "plan" else 1, ROBOTS + 1))
        made = f.GENERATORS[generator](rng, kind, key_id)
        assert made is not None
        got = _reason(kind, made.payload, None if kind == "world_status" else key_id)
        assert got == made.reason, (kind, generator, made.payload[:80])
        assert made.reason in (*m.REASONS, m.REPLAYED)
        seen[made.payload] += 1
    if generator not in ("invalid_utf8", "missing_version"):  # fixed payloads by design
        assert len(seen) > 1  # random, not one payload repeated


# ----------------------------------------------------------------- operator commands

OPERATOR_PAIRS = [(kind, name) for kind in f.OPERATOR_KINDS for name in f.applicable(kind)]


@pytest.mark.parametrize("kind", f.OPERATOR_KINDS)
def test_operator_templates_are_valid(kind: str) -> None:
    for rid in (1, 3):
        key_id = None if kind in f.KEYLESS else rid
        assert _reason(kind, f.encoded(kind, rid), key_id) is None
        assert _reason(kind, f.pack(f.valid_map(kind, rid)), key_id) is None


@pytest.mark.parametrize(
    ("kind", "generator"), OPERATOR_PAIRS, ids=[f"{k}-{g}" for k, g in OPERATOR_PAIRS]
)
def test_operator_generator_output_is_rejected_with_its_reason(kind: str, generator: str) -> None:
    rng = np.random.default_rng(abs(hash((kind, generator))) % 2**32)
    for _ in range(SAMPLES_PER_GENERATOR // 4):
        key_id = int(rng.integers(1, ROBOTS + 1))
        made = f.GENERATORS[generator](rng, kind, key_id)
        assert made is not None
        got = _reason(kind, made.payload, None if kind in f.KEYLESS else key_id)
        assert got == made.reason, (kind, generator, made.payload[:80])


def test_the_operator_generators_reach_every_decoder_reason() -> None:
    rng = np.random.default_rng(8)
    reasons = {f.GENERATORS[g](rng, k, 1).reason for k, g in OPERATOR_PAIRS}  # type: ignore[union-attr]
    assert reasons == set(m.REASONS)


def test_every_reason_of_the_decoders_is_produced() -> None:
    """The generators reach every decoder reason, not a convenient subset."""
    rng = np.random.default_rng(7)
    reasons = {
        f.GENERATORS[g](rng, k, 1).reason  # type: ignore[union-attr]
        for k, g in PAIRS
    }
    assert reasons == set(m.REASONS)


def test_generators_that_do_not_apply_say_so() -> None:
    rng = np.random.default_rng(0)
    assert f.not_finite(rng, "ack", 1) is None  # an ack carries no float
    assert f.wrong_shape(rng, "world_status", 0) is None  # nor a fixed-shape array
    assert f.sender_mismatch(rng, "world_status", 0) is None  # the status names no robot
    assert f.deep_nesting(rng, "mocap", 1) is None  # 2 kB of nesting is simply too large


def test_oversized_payloads_are_refused_before_unpacking(monkeypatch: pytest.MonkeyPatch) -> None:
    """``too_large`` must be decided on the size alone: the unpacker never sees the payload."""
    rng = np.random.default_rng(3)
    made = {kind: f.oversized(rng, kind, 1) for kind in ("plan", "mocap", "command", "ack")}
    calls: list[int] = []
    real = msgpack.unpackb

    def spy(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(msgpack, "unpackb", spy)
    for kind, x in made.items():
        assert x.reason == "too_large" and len(x.payload) > m.MAX_PAYLOAD_BYTES[kind]
        assert _reason(kind, x.payload, 1) == "too_large"
    assert not calls


def test_bad_keys_are_rejected_by_the_key_parser() -> None:
    rng = np.random.default_rng(1)
    for kind in ("plan", "command", "ack"):
        for _ in range(50):
            msg = f.bad_key_message(rng, SWARM, kind)
            with pytest.raises(InvalidMessage) as caught:
                keys.parse_robot_id(msg.key)
            assert caught.value.reason == msg.reason == "bad_key"
            assert keys.topic_of(msg.key) == f.TOPIC_OF_KIND[kind]
            assert _reason(kind, msg.payload, None) is None  # only the key is wrong


def test_unknown_robot_commands_are_valid_but_for_no_team_robot() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        msg = f.unknown_robot_message(rng, SWARM, ROBOTS)
        rid = keys.parse_robot_id(msg.key)
        assert not 1 <= rid <= ROBOTS
        assert _reason("command", msg.payload, rid) is None
        counter = m.DropCounter()
        decoded = m.decode_counted(
            m.decode_command, msg.payload, rid, counter, known=range(1, ROBOTS + 1)
        )
        assert decoded is None and counter.snapshot() == {m.UNKNOWN_ROBOT: 1}


def test_replayed_sequence_numbers_are_counted_not_silent() -> None:
    counter = m.DropCounter()
    seqs = m.SequenceFilter(counter)
    new = m.encode(f.valid_message("plan", 2, seq=5))
    old = m.encode(f.valid_message("plan", 2, seq=4))
    for payload, accepted in ((new, True), (new, False), (old, False)):
        msg = m.decode_counted(m.decode_plan, payload, 2, counter)
        assert msg is not None  # a replay is a valid message ...
        assert seqs.accept(2, msg.seq) is accepted  # ... that the sequence filter drops
    assert counter.snapshot() == {m.REPLAYED: 2}


def test_decode_counted_counts_a_decoder_bug_instead_of_raising() -> None:
    def broken(payload: bytes, key_id: int | None) -> object:
        raise TypeError("a bug, not the input")

    counter = m.DropCounter()
    assert m.decode_counted(broken, b"\x80", 1, counter) is None
    assert counter.snapshot() == {m.DECODER_ERROR: 1}


def test_receivers_model_the_subscriptions() -> None:
    agents = [f"agent{i}" for i in range(1, ROBOTS + 1)]
    assert f.receivers(keys.plan(SWARM, 3), SWARM, ROBOTS) == ["world", *agents]
    assert f.receivers(keys.plan(SWARM, 0), SWARM, ROBOTS) == ["world", *agents]
    assert f.receivers(f"zform/{SWARM}/plan/abc", SWARM, ROBOTS) == ["world", *agents]
    assert f.receivers(keys.mocap(SWARM, 2), SWARM, ROBOTS) == ["agent2"]
    assert f.receivers(keys.mocap(SWARM, 9), SWARM, ROBOTS) == []
    assert f.receivers(keys.command(SWARM, 0), SWARM, ROBOTS) == ["world"]
    assert f.receivers(f"zform/{SWARM}/ack/01", SWARM, ROBOTS) == ["world"]
    assert f.receivers(keys.world_status(SWARM), SWARM, ROBOTS) == agents


def test_accounting_counts_a_plan_once_per_receiver() -> None:
    acc = f.Accounting()
    acc.add(f.FuzzMessage(keys.plan(SWARM, 2), b"\xc1", "random_bytes", "not_msgpack"), SWARM, 4)
    acc.add(f.FuzzMessage(keys.world_status(SWARM), b"", "truncated", "not_msgpack"), SWARM, 4)
    assert acc.sent == 2
    assert acc.expected["world"] == Counter(not_msgpack=1)
    # Agent 2 drops the plan on its own key before decoding it: a forgery.
    assert acc.expected["agent2"] == Counter(not_msgpack=1, own_key=1)
    assert acc.expected["agent1"] == Counter(not_msgpack=2)
    # A replayed command counts on the world's command stream, a replayed plan on each
    # receiver's plan stream but its sender's (an own-key forgery there).
    acc.add(f.FuzzMessage(keys.command(SWARM, 3), b"", "replayed", m.REPLAYED), SWARM, 4)
    acc.add(f.FuzzMessage(keys.plan(SWARM, 2), b"", "replayed", m.REPLAYED), SWARM, 4)
    assert acc.expected_replays["world"] == Counter(cmd=1, plan=1)
    assert acc.expected_replays["agent1"] == Counter(plan=1)
    assert "agent2" not in acc.expected_replays


# ----------------------------------------------------------------------------- live


# 6 s: the fuzzer spreads its messages over the frames it sees, and on a loaded machine it
# sees them late (one CI run sent 2 846 of 3 000 within a 5 s flight).
SHORT_SCENARIO = short_study1("fuzz-short", duration_s=6.0, change_for_s=3.0, assignment="ordered")

LIVE_MESSAGES = 3000


@pytest.mark.slow
def test_live_team_under_fuzz_counts_every_message(tmp_path: Path) -> None:
    path = tmp_path / "scenario.toml"
    path.write_text(SHORT_SCENARIO)
    result = f.run_fuzz(
        str(path), messages=LIVE_MESSAGES, seed=3, workdir=tmp_path / "run", timeout_s=180.0
    )
    codes = result["exit_codes"]
    assert set(codes) == {"world", "agent1", "agent2", "agent3", "agent4"}
    assert all(code == 0 for code in codes.values()), (codes, result["workdir"])
    assert result["fuzzer_error"] is None
    assert result["messages_sent"] >= LIVE_MESSAGES
    assert result["collisions"] == 0 and result["converged"] == 1
    rows = {r["receiver"]: r for r in result["rows"]}
    for name, row in rows.items():
        # Exact, reason by reason: what the harness sent there is what the process counted.
        assert row["counted_by_reason"] == row["expected_by_reason"], (name, row)
        assert row["counted_replays_by_stream"] == row["expected_replays_by_stream"], (name, row)
        assert row["fuzz_received"] > 0
    # Every kind of attack went out, and replays were counted (by the world and the agents).
    assert set(result["sent_by_generator"]) >= {*f.GENERATORS, "replayed", "bad_key"}
    assert "unknown_robot" in result["sent_by_generator"]
    assert rows["world"]["counted_by_reason"].get(m.REPLAYED, 0) > 0
    assert any(rows[f"agent{i}"]["counted_by_reason"].get(m.REPLAYED, 0) > 0 for i in (1, 2))
    # A plan reaches the world and three agents: more deliveries than messages sent.
    assert sum(r["fuzz_received"] for r in rows.values()) > result["messages_sent"]
    assert result["ok"] is True
    assert_all_gone(_pids(tmp_path / "run"))  # nothing left behind


def _pids(workdir: Path) -> list[int]:
    import json

    doc = json.loads((workdir / "report.json").read_text())
    return [int(a["pid"]) for a in doc.get("runtime", {}).get("agents", [])] + [
        int(doc["runtime"]["world_pid"])
    ]
