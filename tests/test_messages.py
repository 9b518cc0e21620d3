"""Tests of the wire schema (messages.py) and the key expressions (keys.py)."""

from __future__ import annotations

import math
import random
import threading
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zform.errors import InvalidMessage, InvalidParameter
from zform.runtime import keys
from zform.runtime import messages as m

FUZZ_CASES = 5000
"""Number of random or mutated payloads in the fuzz test."""
FUZZ_SEED = 20120514

finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e12, max_value=1e12)
ids = st.integers(0, m.MAX_ROBOT_ID)
seqs = st.integers(0, 2**63 - 1)


def vec(n: int) -> st.SearchStrategy[np.ndarray]:
    return st.lists(finite, min_size=n, max_size=n).map(np.array)


@st.composite
def unit_quaternions(draw: st.DrawFn) -> np.ndarray:
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    return q / np.linalg.norm(q)


@st.composite
def plans(draw: st.DrawFn) -> m.PlanMessage:
    p = draw(st.integers(m.MIN_ORDER, m.MAX_ORDER))
    coefficients = np.array(draw(st.lists(finite, min_size=4 * (p + 1), max_size=4 * (p + 1))))
    return m.PlanMessage(
        robot_id=draw(ids),
        seq=draw(seqs),
        t0=draw(finite),
        horizon=draw(st.floats(1e-6, 100.0)),
        coefficients=coefficients.reshape(4, p + 1),
        position=draw(vec(3)),
        velocity=draw(vec(3)),
        yaw=draw(finite),
        slot=draw(st.integers(-1, m.MAX_SLOT - 1)),
        shape_point=draw(vec(4)),
        goal_point=draw(vec(4)),
        role=draw(st.sampled_from(m.ROLES)),
        trade_phase=draw(st.integers(0, 3)),
        trade_partner=draw(st.integers(-1, m.MAX_ROBOT_ID)),
        trade_epoch=draw(seqs),
        trade_give=draw(st.integers(-1, m.MAX_SLOT - 1)),
        trade_take=draw(st.integers(-1, m.MAX_SLOT - 1)),
    )


@st.composite
def mocaps(draw: st.DrawFn) -> m.MocapMessage:
    return m.MocapMessage(
        robot_id=draw(ids),
        seq=draw(seqs),
        time=draw(finite),
        position=draw(vec(3)),
        attitude=draw(unit_quaternions()),
        frame=draw(seqs),
    )


@st.composite
def commands(draw: st.DrawFn) -> m.CommandMessage:
    return m.CommandMessage(
        robot_id=draw(ids),
        seq=draw(seqs),
        time=draw(finite),
        thrust_n=draw(st.floats(0.0, m.MAX_THRUST_N)),
        attitude=draw(unit_quaternions()),
        angular_velocity=draw(vec(3)),
        frame=draw(st.integers(-1, 2**63 - 1)),
    )


@st.composite
def statuses(draw: st.DrawFn) -> m.WorldStatus:
    unpiloted = draw(st.lists(st.integers(1, m.MAX_ROBOT_ID), max_size=20, unique=True))
    positions = [draw(vec(3)) for _ in unpiloted]
    return m.WorldStatus(
        time=draw(finite),
        frame=draw(seqs),
        clock=draw(st.sampled_from(m.CLOCKS)),
        alive=tuple(draw(st.lists(ids, max_size=50))),
        landed=tuple(draw(st.lists(ids, max_size=50))),
        collisions=draw(seqs),
        near_misses=draw(seqs),
        done=draw(st.booleans()),
        unpiloted=tuple(unpiloted),
        unpiloted_positions=np.array(positions).reshape(len(unpiloted), 3),
    )


acks = st.builds(m.AckMessage, robot_id=ids, frame=seqs)


def _assert_same(a: Any, b: Any) -> None:
    assert type(a) is type(b)
    # Decoders build messages without __init__ (messages._checked): every field, nothing else.
    assert vars(a).keys() == vars(b).keys() == a.__dataclass_fields__.keys()
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype == np.float64
            assert x.shape == y.shape
            assert np.array_equal(x, y), name  # float64 survives msgpack exactly
            assert not y.flags.writeable
            # Owns its data, or views arrays only the decoder holds, read-only too, down to
            # one that owns its data or to immutable bytes: no writeable view of it anywhere.
            base = y.base
            while isinstance(base, np.ndarray):
                assert not base.flags.writeable
                base = base.base
            assert base is None or isinstance(base, bytes)
        else:
            assert type(x) is type(y), name
            assert x == y, name


DECODERS: dict[str, Callable[[bytes, int | None], Any]] = {
    "plan": m.decode_plan,
    "mocap": m.decode_mocap,
    "command": m.decode_command,
    "world_status": m.decode_world_status,
    "ack": m.decode_ack,
}


# --------------------------------------------------------------------- round trips


@settings(max_examples=150, deadline=None)
@given(plans())
def test_plan_round_trip(msg: m.PlanMessage) -> None:
    _assert_same(msg, m.decode_plan(m.encode(msg), msg.robot_id))


@settings(max_examples=150, deadline=None)
@given(mocaps())
def test_mocap_round_trip(msg: m.MocapMessage) -> None:
    _assert_same(msg, m.decode_mocap(m.encode(msg), msg.robot_id))


@settings(max_examples=150, deadline=None)
@given(mocaps())
def test_encode_mocap_gives_the_bytes_of_encode(msg: m.MocapMessage) -> None:
    """The world's fast path (encode_mocap, no dataclass) against encode(MocapMessage)."""
    fast = m.encode_mocap(
        msg.robot_id, msg.seq, msg.time, msg.position.tolist(), msg.attitude.tolist(), msg.frame
    )
    assert fast == m.encode(msg)


def test_encode_mocap_refuses_what_decode_would_reject() -> None:
    good: dict[str, Any] = {
        "robot_id": 2,
        "seq": 5,
        "time": 1.5,
        "position": [0.0, 1.0, 2.0],
        "attitude": [1.0, 0.0, 0.0, 0.0],
        "frame": 7,
    }
    m.decode_mocap(m.encode_mocap(**good), 2)
    cases: list[tuple[dict[str, Any], str]] = [
        ({"robot_id": -1}, "bad_value"),
        ({"seq": 1.0}, "bad_type"),
        ({"time": math.inf}, "not_finite"),
        ({"position": [0.0, math.nan, 1.0]}, "not_finite"),
        ({"position": [0.0, 1.0]}, "bad_shape"),
        ({"attitude": [1.0, 0.0, 0.0, True]}, "bad_type"),
        ({"attitude": [0.9, 0.0, 0.0, 0.0]}, "bad_value"),
        ({"frame": -3}, "bad_value"),
    ]
    for change, reason in cases:
        with pytest.raises(InvalidMessage) as info:
            m.encode_mocap(**(good | change))
        assert info.value.reason == reason, change


@settings(max_examples=150, deadline=None)
@given(commands())
def test_command_round_trip(msg: m.CommandMessage) -> None:
    _assert_same(msg, m.decode_command(m.encode(msg), msg.robot_id))


@settings(max_examples=100, deadline=None)
@given(statuses())
def test_world_status_round_trip(msg: m.WorldStatus) -> None:
    _assert_same(msg, m.decode_world_status(m.encode(msg)))


@settings(max_examples=100, deadline=None)
@given(acks)
def test_ack_round_trip(msg: m.AckMessage) -> None:
    _assert_same(msg, m.decode_ack(m.encode(msg), msg.robot_id))
    _assert_same(msg, m.decode_ack(m.encode(msg), None))


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, m.MAX_ROBOT_ID),
    st.integers(0, 2**40),
    st.floats(-1e6, 1e6),
    st.sets(st.integers(0, 64), max_size=20),
)
def test_telemetry_round_trip(rid: int, seq: int, t: float, heard: set[int]) -> None:
    msg = m.TelemetryMessage(rid, seq, t, tuple(sorted(heard - {rid})))
    assert m.decode_telemetry(m.encode(msg), rid) == msg
    assert keys.parse_robot_id(keys.telemetry("s", rid)) == rid


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ({"heard": [3, 2]}, "bad_value"),  # not ascending
        ({"heard": [2, 2]}, "bad_value"),  # twice
        ({"heard": [1]}, "bad_value"),  # itself
        ({"heard": [-1]}, "bad_value"),
        ({"heard": 2}, "bad_type"),
        ({"robot_id": 0}, "bad_value"),  # the virtual leader reports nothing
        ({"time": float("nan")}, "not_finite"),
        ({"seq": True}, "bad_type"),
    ],
)
def test_telemetry_rejections(body: dict[str, Any], reason: str) -> None:
    doc = {"v": 1, "t": "telemetry", "robot_id": 1, "seq": 1, "time": 0.5, "heard": [0, 2]}
    m.decode_telemetry(msgpack.packb(doc), 1)  # the valid one passes
    with pytest.raises(InvalidMessage) as e:
        m.decode_telemetry(msgpack.packb({**doc, **body}), None)
    assert e.value.reason == reason
    with pytest.raises(InvalidMessage) as e:
        m.decode_telemetry(msgpack.packb(doc), 2)  # another robot's key
    assert e.value.reason == "sender_mismatch"


# --------------------------------------------------------------------- the mocap frame


@st.composite
def mocap_frames(draw: st.DrawFn) -> m.MocapFrameMessage:
    robots = draw(st.lists(st.integers(1, m.MAX_ROBOT_ID), max_size=40, unique=True))
    k = len(robots)
    positions = np.array(draw(st.lists(finite, min_size=3 * k, max_size=3 * k))).reshape(k, 3)
    attitudes = np.array([draw(unit_quaternions()) for _ in range(k)]).reshape(k, 4)
    return m.MocapFrameMessage(
        seq=draw(seqs),
        time=draw(finite),
        frame=draw(seqs),
        robot_ids=tuple(sorted(robots)),
        positions=positions,
        attitudes=attitudes,
    )


@settings(max_examples=100, deadline=None)
@given(mocap_frames())
def test_mocap_frame_round_trip(msg: m.MocapFrameMessage) -> None:
    payload = m.encode(msg)
    _assert_same(msg, m.decode_mocap_frame(payload))
    # The world's encoder writes the same bytes, and the arrays travel as little-endian
    # float64, row-major: what a reader in another language unpacks.
    ids = list(msg.robot_ids)
    assert (
        m.encode_mocap_frame(msg.seq, msg.time, msg.frame, ids, msg.positions, msg.attitudes)
        == payload
    )
    doc = msgpack.unpackb(payload)
    assert doc["positions"] == msg.positions.astype("<f8").tobytes()
    assert doc["attitudes"] == msg.attitudes.astype("<f8").tobytes()


def _frame_doc(k: int = 3) -> dict[str, Any]:
    attitudes = np.tile([1.0, 0.0, 0.0, 0.0], (k, 1))
    payload = m.encode_mocap_frame(7, 0.5, 7, list(range(1, k + 1)), np.ones((k, 3)), attitudes)
    doc: dict[str, Any] = msgpack.unpackb(payload)
    return doc


def _f64(*values: float) -> bytes:
    return np.array(values, dtype="<f8").tobytes()


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ({"robot_ids": [1, 3, 2]}, "bad_value"),  # not ascending
        ({"robot_ids": [1, 1, 2]}, "bad_value"),  # twice
        ({"robot_ids": [0, 1, 2]}, "bad_value"),  # the virtual leader is not measured
        ({"robot_ids": [1, 2, 2.0]}, "bad_type"),
        ({"robot_ids": 3}, "bad_type"),
        ({"robot_ids": list(range(1, m.MAX_FRAME_ROBOTS + 2))}, "too_large"),
        ({"positions": [1.0] * 9}, "bad_type"),  # a list where the bin belongs
        ({"positions": _f64(*[1.0] * 8)}, "bad_shape"),  # 8 floats for 3 robots
        ({"robot_ids": [1, 2]}, "bad_shape"),  # the arrays hold 3
        ({"positions": _f64(*[1.0] * 8, math.nan)}, "not_finite"),
        ({"attitudes": _f64(*[1.0, 0.0, 0.0, 0.0] * 2, math.inf, 0.0, 0.0, 0.0)}, "not_finite"),
        ({"attitudes": _f64(*[1.0, 0.0, 0.0, 0.0] * 2, 0.9, 0.0, 0.0, 0.0)}, "bad_value"),
        ({"attitudes": _f64(*[1.0, 0.0, 0.0, 0.0] * 2, 1e300, 1e300, 0.0, 0.0)}, "bad_value"),
        ({"time": float("nan")}, "not_finite"),
        ({"seq": -1}, "bad_value"),
        ({"frame": True}, "bad_type"),
    ],
)
def test_mocap_frame_rejections(body: dict[str, Any], reason: str) -> None:
    doc = _frame_doc()
    m.decode_mocap_frame(msgpack.packb(doc))  # the valid one passes
    with pytest.raises(InvalidMessage) as e:
        m.decode_mocap_frame(msgpack.packb({**doc, **body}))
    assert e.value.reason == reason


@pytest.mark.parametrize("name", ["seq", "time", "frame", "robot_ids", "positions", "attitudes"])
def test_mocap_frame_missing_fields(name: str) -> None:
    doc = _frame_doc()
    del doc[name]
    with pytest.raises(InvalidMessage) as e:
        m.decode_mocap_frame(msgpack.packb(doc))
    assert e.value.reason == "missing_field"


def test_encode_mocap_frame_refuses_what_decode_would_reject() -> None:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    bad = [
        ([2, 1], np.zeros((2, 3)), q, "bad_value"),
        ([1, 2], np.array([[0.0, 0.0, math.nan], [0.0, 0.0, 0.0]]), q, "not_finite"),
        ([1, 2], np.zeros((2, 3)), 2.0 * q, "bad_value"),
        ([1, 2, 3], np.zeros((2, 3)), q, "bad_shape"),
    ]
    for ids_, positions, attitudes, reason in bad:
        with pytest.raises(InvalidMessage) as e:
            m.encode_mocap_frame(1, 0.5, 1, ids_, positions, attitudes)
        assert e.value.reason == reason
    payload = m.encode_mocap_frame(1, 0.5, 1, [], np.zeros((0, 3)), np.zeros((0, 4)))
    assert m.decode_mocap_frame(payload).robot_ids == ()  # a team with nobody measured


def test_a_mutated_mocap_frame_raises_only_invalid_message() -> None:
    """Flipped, cut and spliced bytes of a valid frame: a decoded frame or a named reason,
    never another exception (the unpacker and the packed arrays see hostile bytes)."""
    rng = random.Random(FUZZ_SEED + 2)
    base = bytearray(msgpack.packb(_frame_doc(5)))
    counter = m.DropCounter()
    accepted = 0
    for _ in range(FUZZ_CASES):
        payload = bytearray(base)
        for _ in range(rng.randint(1, 4)):
            action = rng.random()
            i = rng.randrange(len(payload))
            if action < 0.6:
                payload[i] = rng.randrange(256)
            elif action < 0.8:
                del payload[i:]
            else:
                payload[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
            if not payload:
                payload = bytearray(b"\x90")
        try:
            m.decode_mocap_frame(bytes(payload))
            accepted += 1
        except InvalidMessage as exc:
            assert exc.reason in m.REASONS, exc.reason
            counter.count(exc.reason)
    assert counter.total + accepted == FUZZ_CASES
    counts = counter.snapshot()
    # Corrupt floats inside the packed arrays are the common survivors of the unpacker.
    assert {"not_msgpack", "bad_value", "not_finite"} <= set(counts), counts
    assert accepted > 0  # flips in the float bits that keep a valid frame


# --------------------------------------------------------------------- crafted rejections


def _plan_dict() -> dict[str, Any]:
    msg = m.PlanMessage(
        robot_id=5,
        seq=3,
        t0=12.5,
        horizon=1.0,
        coefficients=np.arange(44, dtype=float).reshape(4, 11),
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.zeros(3),
        yaw=0.1,
        slot=2,
        shape_point=np.ones(4),
        goal_point=np.ones(4),
        role="follower",
    )
    result: dict[str, Any] = msgpack.unpackb(m.encode(msg))
    return result


def _mocap_dict() -> dict[str, Any]:
    msg = m.MocapMessage(5, 1, 0.5, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), 10)
    result: dict[str, Any] = msgpack.unpackb(m.encode(msg))
    return result


def _command_dict() -> dict[str, Any]:
    msg = m.CommandMessage(5, 1, 0.5, 4.9, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), 10)
    result: dict[str, Any] = msgpack.unpackb(m.encode(msg))
    return result


def _pack(d: Any) -> bytes:
    payload: bytes = msgpack.packb(d, use_bin_type=True)
    return payload


def _status_dict() -> dict[str, Any]:
    msg = m.WorldStatus(
        1.0, 3, "realtime", (2, 3), (), 0, 0, False, (1,), np.array([[0.5, 0.0, 1.2]])
    )
    result: dict[str, Any] = msgpack.unpackb(m.encode(msg))
    return result


def _with(base: dict[str, Any], **changes: Any) -> bytes:
    d = dict(base)
    for name, value in changes.items():
        if value is _DELETE:
            del d[name]
        else:
            d[name] = value
    return _pack(d)


_DELETE = object()

CRAFTED: list[tuple[str, str, bytes, int | None]] = [
    ("not_msgpack", "plan", b"\xc1", 5),
    ("not_msgpack", "plan", _pack(_plan_dict())[:-3], 5),
    ("not_msgpack", "plan", _pack(_plan_dict()) + b"\x00", 5),
    ("not_msgpack", "ack", _pack({1: 2}), 5),
    ("not_msgpack", "ack", _pack(msgpack.ExtType(3, b"abc")), 5),
    ("not_a_map", "plan", _pack([1, 2, 3]), 5),
    ("not_a_map", "ack", _pack(1.5), 5),
    ("missing_field", "plan", _with(_plan_dict(), v=_DELETE), 5),
    ("bad_version", "plan", _with(_plan_dict(), v=2), 5),
    ("bad_type", "plan", _with(_plan_dict(), v="1"), 5),
    ("bad_value", "plan", _with(_plan_dict(), t="mocap"), 5),
    ("missing_field", "plan", _with(_plan_dict(), coefficients=_DELETE), 5),
    ("missing_field", "mocap", _with(_mocap_dict(), frame=_DELETE), 5),
    ("bad_type", "plan", _with(_plan_dict(), seq=True), 5),
    ("bad_type", "plan", _with(_plan_dict(), seq=3.0), 5),
    ("bad_type", "plan", _with(_plan_dict(), t0=False), 5),
    ("bad_type", "plan", _with(_plan_dict(), position=1.0), 5),
    ("bad_type", "plan", _with(_plan_dict(), position=[1.0, True, 3.0]), 5),
    ("bad_type", "plan", _with(_plan_dict(), role=3), 5),
    ("bad_type", "plan", _with(_plan_dict(), coefficients=[[1.0, 2.0]] * 3 + [3.0]), 5),
    ("bad_type", "ack", _pack({"v": 1, "t": "ack", "robot_id": [5], "frame": 1}), 5),
    ("bad_type", "world_status", _pack({"v": 1, "t": "world_status", "time": 1.0, "frame": 1,
                                        "clock": "lockstep", "alive": [1], "landed": [],
                                        "collisions": 0, "near_misses": 0, "done": 1}), None),
    ("bad_shape", "plan", _with(_plan_dict(), position=[1.0, 2.0]), 5),
    ("bad_shape", "plan", _with(_plan_dict(), coefficients=[[1.0] * 11] * 3), 5),
    ("bad_shape", "plan", _with(_plan_dict(), coefficients=[[1.0] * 11] * 3 + [[1.0] * 10]), 5),
    ("bad_shape", "plan", _with(_plan_dict(), coefficients=[[1.0]] * 4), 5),  # p = 0
    ("bad_shape", "plan", _with(_plan_dict(), coefficients=[[1.0] * 18] * 4), 5),  # p = 17
    ("bad_shape", "mocap", _with(_mocap_dict(), attitude=[1.0, 0.0, 0.0]), 5),
    ("not_finite", "plan", _with(_plan_dict(), t0=math.nan), 5),
    ("not_finite", "plan", _with(_plan_dict(), position=[1.0, math.inf, 3.0]), 5),
    ("not_finite", "plan", _with(_plan_dict(), coefficients=[[-math.inf] * 11] * 4), 5),
    ("not_finite", "command", _with(_command_dict(), thrust_n=math.nan), 5),
    ("too_large", "plan", b"\x00" * (m.MAX_PAYLOAD_BYTES["plan"] + 1), 5),
    ("too_large", "ack", _pack({"v": 1, "t": "ack", "pad": "x" * 300}), 5),
    ("sender_mismatch", "plan", _pack(_plan_dict()), 6),
    ("sender_mismatch", "mocap", _pack(_mocap_dict()), 0),
    ("sender_mismatch", "command", _pack(_command_dict()), 4),
    ("bad_value", "plan", _with(_plan_dict(), horizon=-1.0), 5),
    ("bad_value", "plan", _with(_plan_dict(), horizon=0.0), 5),
    ("bad_value", "plan", _with(_plan_dict(), seq=-1), 5),
    ("bad_value", "plan", _with(_plan_dict(), role="captain"), 5),
    ("bad_value", "plan", _with(_plan_dict(), slot=-2), 5),
    ("bad_value", "plan", _with(_plan_dict(), slot=m.MAX_SLOT), 5),
    ("bad_value", "plan", _with(_plan_dict(), trade_phase=4), 5),
    ("bad_value", "plan", _with(_plan_dict(), trade_partner=-2), 5),
    ("bad_value", "mocap", _with(_mocap_dict(), attitude=[1.0, 0.1, 0.0, 0.0]), 5),
    ("bad_value", "command", _with(_command_dict(), thrust_n=-0.1), 5),
    ("bad_value", "command", _with(_command_dict(), thrust_n=2 * m.MAX_THRUST_N), 5),
    ("bad_value", "command", _with(_command_dict(), frame=-2), 5),
    ("bad_value", "world_status", _pack({"v": 1, "t": "world_status", "time": 1.0, "frame": 1,
                                         "clock": "sometimes", "alive": [], "landed": [],
                                         "collisions": 0, "near_misses": 0, "done": True}), None),
    ("bad_value", "world_status", _with(_status_dict(), unpiloted=[2, 2],
                                        unpiloted_positions=[[0.0, 0.0, 1.0]] * 2), None),
    ("bad_value", "world_status", _with(_status_dict(), unpiloted=[0],
                                        unpiloted_positions=[[0.0, 0.0, 1.0]]), None),
    ("bad_shape", "world_status", _with(_status_dict(), unpiloted=[2, 3],
                                        unpiloted_positions=[[0.0, 0.0, 1.0]]), None),
    ("bad_shape", "world_status", _with(_status_dict(), unpiloted=[],
                                        unpiloted_positions=[[0.0, 0.0, 1.0]]), None),
    ("bad_shape", "world_status", _with(_status_dict(), unpiloted_positions=[[0.0, 1.0]]), None),
    ("not_finite", "world_status", _with(_status_dict(),
                                         unpiloted_positions=[[0.0, math.nan, 1.0]]), None),
    ("missing_field", "world_status", _with(_status_dict(), unpiloted_positions=_DELETE), None),
]  # fmt: skip


def test_a_status_without_unpiloted_vehicles_decodes_as_none() -> None:
    # The fields came later in v1; a world that does not send them reports none.
    legacy = _with(_status_dict(), unpiloted=_DELETE, unpiloted_positions=_DELETE)
    status = m.decode_world_status(legacy)
    assert status.unpiloted == () and status.unpiloted_positions.shape == (0, 3)


@pytest.mark.parametrize(("reason", "kind", "payload", "key_id"), CRAFTED)
def test_crafted_payload_is_rejected_with_reason(
    reason: str, kind: str, payload: bytes, key_id: int | None
) -> None:
    with pytest.raises(InvalidMessage) as info:
        DECODERS[kind](payload, key_id)
    assert info.value.reason == reason, str(info.value)


def test_every_reason_has_a_crafted_case() -> None:
    assert {reason for reason, *_ in CRAFTED} == set(m.REASONS)


def test_integers_are_accepted_where_reals_are_expected() -> None:
    """Many msgpack encoders write a whole-number real as an int: such a plan, pose or
    command decodes to the same message as its all-float form (a bool never does)."""
    plan = _plan_dict()
    as_ints = {
        **plan,
        "t0": 12,
        "yaw": 0,
        "position": [1, 2, 3],
        "coefficients": [[int(c) for c in row] for row in plan["coefficients"]],
    }
    as_floats = {
        **as_ints,
        "t0": 12.0,
        "yaw": 0.0,
        "position": [1.0, 2.0, 3.0],
        "coefficients": [[float(c) for c in row] for row in as_ints["coefficients"]],
    }
    _assert_same(m.decode_plan(_pack(as_floats), 5), m.decode_plan(_pack(as_ints), 5))
    assert type(m.decode_plan(_pack(as_ints), 5).t0) is float
    pose = {**_mocap_dict(), "time": 3, "attitude": [1, 0, 0, 0]}
    decoded = m.decode_mocap(_pack(pose), 5)
    assert decoded.time == 3.0 and type(decoded.time) is float
    assert decoded.attitude.tolist() == [1.0, 0.0, 0.0, 0.0]
    command = {**_command_dict(), "thrust_n": 5}
    assert m.decode_command(_pack(command), 5).thrust_n == 5.0


def test_unknown_fields_are_ignored() -> None:
    payload = _with(_plan_dict(), future_field=[1, 2, {"x": None}])
    assert m.decode_plan(payload, 5).robot_id == 5


def test_encode_refuses_what_decode_would_reject() -> None:
    good = m.decode_plan(_pack(_plan_dict()), 5)
    cases: list[tuple[dict[str, Any], str]] = [
        ({"horizon": -1.0}, "bad_value"),
        ({"t0": math.nan}, "not_finite"),
        ({"role": "boss"}, "bad_value"),
    ]
    for kwargs, reason in cases:
        fields: dict[str, Any] = {name: getattr(good, name) for name in good.__dataclass_fields__}
        fields.update(kwargs)
        with pytest.raises(InvalidMessage) as info:
            m.encode(m.PlanMessage(**fields))
        assert info.value.reason == reason
    for kwargs, reason in (({"seq": 2**70}, "bad_value"), ({"slot": np.int64(1)}, "bad_type")):
        # Values msgpack has no form for are named by the checks, not by the packer.
        fields = {name: getattr(good, name) for name in good.__dataclass_fields__} | kwargs
        with pytest.raises(InvalidMessage) as info:
            m.encode(m.PlanMessage(**fields))
        assert info.value.reason == reason, kwargs
    with pytest.raises(InvalidMessage) as shape:
        m.MocapMessage(1, 0, 0.0, np.zeros(2), np.array([1.0, 0, 0, 0]), 0)
    assert shape.value.reason == "bad_shape"
    with pytest.raises(TypeError):
        m.encode("not a message")  # type: ignore[arg-type]


# --------------------------------------------------------------------- fuzz


def _mutate_value(rng: random.Random, value: Any) -> Any:
    choice = rng.randrange(12)
    if choice == 0:
        return math.nan
    if choice == 1:
        return rng.choice([math.inf, -math.inf])
    if choice == 2:
        return rng.choice([True, False, None])
    if choice == 3:
        return rng.randint(-(2**64) + 1, 2**64 - 1)
    if choice == 4:
        return "".join(rng.choice("abc-_ ") for _ in range(rng.randrange(8)))
    if choice == 5:
        return [rng.random() for _ in range(rng.choice([0, 1, 5, 17, 500, 20000]))]
    if choice == 6:
        return {"nested": [value, {"deeper": [value]}]}
    if choice == 7:
        return rng.random() * 10 ** rng.randint(-300, 300)
    if choice == 8 and isinstance(value, list) and value:
        mutated = list(value)
        mutated[rng.randrange(len(mutated))] = _mutate_value(rng, mutated[0])
        return mutated
    if choice == 9:
        return b"\x00" * rng.randrange(64)
    if choice == 10:
        return msgpack.ExtType(rng.randrange(128), b"x")
    return -1


def _fuzz_payload(rng: random.Random, seeds: list[tuple[str, dict[str, Any]]]) -> bytes:
    _kind, base = rng.choice(seeds)
    mode = rng.randrange(7)
    if mode == 6:  # the whole message swapped for another type
        return _pack(rng.choice([list(base.values()), 1.0, "plan", None, True, 3]))
    if mode == 0:
        return rng.randbytes(rng.randrange(0, 2048))
    packed = _pack(base)
    if mode == 1:
        return packed[: rng.randrange(len(packed))]
    if mode == 2:
        data = bytearray(packed)
        for _ in range(rng.randint(1, 8)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        return bytes(data)
    d = dict(base)
    for _ in range(rng.randint(1, 3)):
        name = rng.choice(list(d))
        if mode == 3:
            d[name] = _mutate_value(rng, d[name])
        elif mode == 4:
            del d[name]
            if not d:
                break
        else:
            d[name], d[rng.choice(list(d))] = d[rng.choice(list(d))], d[name]
    try:
        return _pack(d)
    except (OverflowError, ValueError):
        return packed[::-1]


def test_fuzz_only_invalid_message_escapes() -> None:
    rng = random.Random(FUZZ_SEED)
    seeds = [
        ("plan", _plan_dict()),
        ("mocap", _mocap_dict()),
        ("command", _command_dict()),
        ("ack", msgpack.unpackb(m.encode(m.AckMessage(5, 3)))),
        (
            "world_status",
            msgpack.unpackb(m.encode(m.WorldStatus(1.0, 3, "realtime", (1, 5), (2,), 0, 1, False))),
        ),
    ]
    counter = m.DropCounter()
    accepted = 0
    for _ in range(FUZZ_CASES):
        payload = _fuzz_payload(rng, seeds)
        for decoder in DECODERS.values():
            try:
                decoder(payload, 5)
                accepted += 1
            except InvalidMessage as exc:
                assert exc.reason in m.REASONS, exc.reason
                counter.count(exc.reason)
    counts = counter.snapshot()
    print(f"fuzz: accepted {accepted}, drops {counts}")
    assert counter.total + accepted == FUZZ_CASES * len(DECODERS)
    # The mutations reach every reason except a key mismatch, which needs a wrong id.
    expected = set(m.REASONS) - {"sender_mismatch"}
    assert expected <= set(counts), expected - set(counts)


def _fast(kind: str, body: dict[str, Any], key_id: int | None) -> Any:
    """The typed decoder's answer for a body (it reads the body's bytes)."""
    return m._TYPED[kind](_pack(body), key_id)


def test_the_fast_paths_accept_only_what_the_checked_decoders_accept() -> None:
    """A plan, pose or command is decoded by msgspec against its field table's types
    (messages._TYPED), and only otherwise field by field: on the fuzz corpus above (mutated
    values, missing and swapped fields), whatever the typed decoder returns is what the
    checked decoder returns, and it never accepts a body that the checked decoder refuses."""
    rng = random.Random(FUZZ_SEED + 1)
    bases = {"plan": _plan_dict(), "mocap": _mocap_dict(), "command": _command_dict()}
    taken = refused = 0
    for _ in range(FUZZ_CASES):
        kind = rng.choice(list(bases))
        try:
            body = msgpack.unpackb(_fuzz_payload(rng, [(kind, bases[kind])]), raw=False)
        except (ValueError, msgpack.UnpackException):
            continue
        if not isinstance(body, dict):
            continue
        for key_id in (None, 5, 6):
            fast = _fast(kind, body, key_id)
            try:
                checked = m._FROM[kind](body, key_id)
            except InvalidMessage:
                assert fast is None, (kind, body)
                refused += 1
                continue
            if fast is not None:
                _assert_same(checked, fast)
                taken += 1
    assert taken > 100 and refused > 100  # both outcomes were exercised


def test_the_typed_plan_decoder_refuses_what_the_unpacker_would() -> None:
    """msgspec reads only the fields its type knows: a payload with any other field, too many
    map entries (repeated keys), extension types or trailing bytes goes to the checked
    decoder, which unpacks it under msgpack's limits and decides."""
    body = _plan_dict()
    assert m._typed_plan(_pack(body), 5) is not None
    assert m._typed_plan(_pack({**body, "future": 1}), 5) is None
    assert m.decode_plan(_pack({**body, "future": 1}), 5).robot_id == 5
    assert m._typed_plan(_pack(body) + b"\x00", 5) is None
    entries = list(body.items()) + [("seq", body["seq"])] * 60  # 81 entries, seq repeated
    raw = b"\xde" + len(entries).to_bytes(2, "big")
    raw += b"".join(_pack(k) + _pack(v) for k, v in entries)
    assert m._typed_plan(raw, 5) is None
    with pytest.raises(InvalidMessage) as info:
        m.decode_plan(raw, 5)
    assert info.value.reason == "not_msgpack"
    ext = {**body, "future": msgpack.ExtType(1, b"ab")}
    with pytest.raises(InvalidMessage) as info:
        m.decode_plan(_pack(ext), 5)
    assert info.value.reason == "not_msgpack"


def test_the_plan_encoder_writes_what_msgpack_writes() -> None:
    """The plan is packed by msgspec: the same bytes as msgpack's packer gives the same map."""
    msg = m.decode_plan(_pack(_plan_dict()), 5)
    assert list(m._plan_dict(msg)) == list(m.PLAN_FIELDS)  # the wire order of the table
    envelope = {"v": m.VERSION, "t": "plan", **m._plan_dict(msg)}
    assert m.encode(msg) == msgpack.packb(envelope, use_bin_type=True)


@settings(max_examples=100, deadline=None)
@given(plans(), mocaps(), commands())
def test_every_valid_plan_pose_and_command_takes_the_fast_path(
    plan: m.PlanMessage, pose: m.MocapMessage, command: m.CommandMessage
) -> None:
    for kind, msg in (("plan", plan), ("mocap", pose), ("command", command)):
        body = msgpack.unpackb(m.encode(msg), raw=False)
        fast = _fast(kind, body, msg.robot_id)
        assert fast is not None, kind
        _assert_same(msg, fast)


# --------------------------------------------------------------------- counters & filters


def test_drop_counter_is_thread_safe() -> None:
    counter = m.DropCounter()
    threads, per_thread = 8, 5000

    def work(index: int) -> None:
        for _ in range(per_thread):
            counter.count(m.REASONS[index % 2])

    workers = [threading.Thread(target=work, args=(i,)) for i in range(threads)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    assert counter.total == threads * per_thread
    assert counter.snapshot() == {m.REASONS[0]: 20000, m.REASONS[1]: 20000}
    assert counter.get("never") == 0


def test_decode_counted_counts_reason() -> None:
    counter = m.DropCounter()
    assert m.decode_counted(m.decode_ack, b"\xc1", 1, counter) is None
    assert m.decode_counted(m.decode_ack, m.encode(m.AckMessage(1, 2)), 1, counter) is not None
    assert counter.snapshot() == {"not_msgpack": 1}


def test_sequence_filter_rejects_replay_and_reordering() -> None:
    counter = m.DropCounter()
    f = m.SequenceFilter(counter)
    assert f.accept(1, 0)
    assert f.accept(1, 5)
    assert not f.accept(1, 5)  # replay
    assert not f.accept(1, 3)  # out of order
    assert f.accept(2, 0)  # senders are independent
    assert f.accept(1, 6)
    assert counter.get(m.REPLAYED) == 2
    f.reset(1)  # the peer restarted: its sequence starts over
    assert f.last(1) is None
    assert f.accept(1, 0)
    assert counter.get(m.REPLAYED) == 2


def test_sequence_filter_tells_a_second_copy_from_a_replay() -> None:
    counter = m.DropCounter()
    f = m.SequenceFilter(counter)
    assert f.accept(0, 10, b"group reference at 10 ms")
    # The same message again (a second host, same frame): not new, but no drop.
    assert not f.accept(0, 10, b"group reference at 10 ms")
    assert (f.duplicates, counter.get(m.REPLAYED)) == (1, 0)
    # Same number, other bytes: a forgery or a stale copy, counted as a replay.
    assert not f.accept(0, 10, b"something else")
    assert not f.accept(0, 10)  # no payload to compare: a replay too
    # An older message, even byte for byte an earlier one, is a replay.
    assert f.accept(0, 11, b"group reference at 11 ms")
    assert not f.accept(0, 10, b"group reference at 10 ms")
    assert (f.duplicates, counter.get(m.REPLAYED)) == (1, 3)
    # Two streams, one counter: each filter knows its own share of the replays.
    other = m.SequenceFilter(counter)
    assert other.accept(5, 7) and not other.accept(5, 7)
    assert (f.replayed, other.replayed, counter.get(m.REPLAYED)) == (3, 1, 4)
    f.reset(0)  # forgets the payload too
    assert f.accept(0, 11, b"group reference at 11 ms")
    assert f.duplicates == 1


# --------------------------------------------------------------------- keys


def test_keys_are_scoped_and_parse_back() -> None:
    assert keys.mocap("team-a", 3) == "zform/team-a/mocap/3"
    assert keys.command("t", 3) == "zform/t/cmd/3"
    assert keys.world_status("t") == "zform/t/world/status"
    for make, match in [
        (keys.mocap, keys.mocap_all),
        (keys.command, keys.commands_all),
        (keys.plan, keys.plans_all),
        (keys.trade, keys.trades_all),
        (keys.ack, keys.acks_all),
    ]:
        key = make("s_1", 17)
        assert keys.parse_robot_id(key) == 17
        assert match("s_1").removesuffix("*") == key.removesuffix("17")
        assert keys.parse_swarm(key) == "s_1"
    for role in keys.ROLES:
        key = keys.presence("s", role, 0)
        assert keys.parse_presence(key) == (role, 0)
        assert keys.presence_all("s") == "zform/s/presence/*/*"
    # Two swarms never share a key.
    assert keys.plan("a", 1) != keys.plan("b", 1)


@pytest.mark.parametrize("swarm", ["", "a b", "a/b", "a*", "é", "a$"])
def test_bad_swarm_names_are_rejected(swarm: str) -> None:
    with pytest.raises(InvalidParameter):
        keys.plan(swarm, 1)


@pytest.mark.parametrize("robot_id", [-1, True, 1.0, 2**31])
def test_bad_robot_ids_are_rejected(robot_id: Any) -> None:
    with pytest.raises(InvalidParameter):
        keys.mocap("s", robot_id)
    with pytest.raises(InvalidParameter):
        keys.presence("s", "boss", 1)


@pytest.mark.parametrize(
    "key",
    [
        "zform/s/plan/x",
        "zform/s/plan/01",
        "zform/s/plan/-1",
        "zform/s/plan/2147483648",
        "zform/s/plan",
        "zform/s/plan/1/2",
        "zform/s/other/1",
        "other/s/plan/1",
        "zform/s s/plan/1",
        "zform/s/presence/agent/1",
        "",
    ],
)
def test_parse_robot_id_rejects_bad_keys(key: str) -> None:
    with pytest.raises(InvalidMessage) as info:
        keys.parse_robot_id(key)
    assert info.value.reason == "bad_key"


@pytest.mark.parametrize(
    "key",
    [
        "zform/s/presence/boss/1",
        "zform/s/presence/agent",
        "zform/s/plan/1",
        "zform/s/presence/agent/x",
    ],
)
def test_parse_presence_rejects_bad_keys(key: str) -> None:
    with pytest.raises(InvalidMessage) as info:
        keys.parse_presence(key)
    assert info.value.reason == "bad_key"


# ----------------------------------------------------------------- one field list for a plan


def test_plan_message_declares_exactly_the_field_list() -> None:
    from dataclasses import fields

    assert tuple(f.name for f in fields(m.PlanMessage)) == tuple(m.PLAN_FIELDS)


def test_every_broadcast_field_reaches_the_wire_and_comes_back() -> None:
    # Broadcast row -> message -> bytes -> message -> receiver's view: every field the core
    # broadcasts survives, so a field added to PlanBroadcast cannot be dropped on the way.
    from dataclasses import fields

    from zform.runtime import wire
    from zform.team.broadcast import ROLE_LEADER, PlanBroadcast

    rng = np.random.default_rng(4)
    b = PlanBroadcast.empty((2,), 10)
    for f in fields(b):
        array = getattr(b, f.name)
        if array.dtype.kind == "f":
            array[...] = rng.normal(size=array.shape)
        else:
            array[...] = rng.integers(1, 3, size=array.shape)
    b.role[...] = ROLE_LEADER
    b.trade_phase[...] = 2
    payload = m.encode(wire.plan_message(b, 1, horizon=1.0, yaw=0.25))
    decoded = m.decode_plan(payload, int(b.robot_id[1]))
    assert decoded.horizon == 1.0 and decoded.yaw == 0.25
    k = int(b.robot_id[1])
    view = wire.build_view({k: decoded}, {k}, 4, 10, now=0.0, stale_s=1.0)
    for f in fields(b):
        np.testing.assert_array_equal(getattr(view.latest, f.name)[0, k], getattr(b, f.name)[1])
    assert set(wire.SHARED_FIELDS) | {"role"} == {f.name for f in fields(b)}


@pytest.mark.parametrize("t", [0.0, 0.5, 3.0, 6.0, 30.0])
def test_the_virtual_leader_message_is_its_broadcast_row_on_the_wire(t: float) -> None:
    """The host's direct message and the broadcast route give the same bytes: before g
    starts, across a knot (the sampled projection), inside one piece (the exact window), and
    after its end."""
    from zform.runtime import wire
    from zform.scenario_file import load_scenario
    from zform.team.agent_core import virtual_leader_broadcast, virtual_leader_reference
    from zform.team.schedule import build_group_trajectory, window_polynomial
    from zform.team.setup import agent_config
    from zform.vehicle.params_file import load_vehicle

    sc = load_scenario("leader-follow")
    trajectory = build_group_trajectory(sc)
    solver = agent_config(sc, load_vehicle(sc.vehicle_file)).solver
    seq = 1234
    via_rows = wire.plan_message(virtual_leader_broadcast(trajectory, solver, t, seq, (1,)), 0, 1.0)
    direct = wire.virtual_leader_message(
        *virtual_leader_reference(trajectory, solver, t), t, seq, 1.0
    )
    assert m.encode(direct) == m.encode(via_rows)
    assert m.decode_plan(m.encode(direct), 0).role == "virtual-leader"
    exact = window_polynomial(trajectory, t, solver.horizon, solver.order) is not None
    assert exact == (t not in (0.5, 6.0))  # the knots of leader-follow's g


def test_a_plan_without_a_hold_level_decodes_as_no_hold() -> None:
    body = _plan_dict()
    body["hold"] = 2
    assert m.decode_plan(_pack(body), None).hold == 2
    del body["hold"]
    assert m.decode_plan(_pack(body), None).hold == 0


# ----------------------------------------------------------------- operator commands


def _change(kind: str = "shape") -> m.MissionChangeMessage:
    nonce = "ab" * 16
    if kind == "shape":
        offsets = np.arange(16, dtype=float).reshape(4, 4)
        return m.MissionChangeMessage(
            2, 1, 3.25, "shape", 4.0, offsets, (1, 0, 2, 3), np.zeros((4, 0)), "shape line",
            nonce, "operator",
        )  # fmt: skip
    coefficients = np.linspace(0.0, 1.0, 32).reshape(4, 8)
    return m.MissionChangeMessage(
        2, 2, 5.0, "trajectory", 2.5, np.zeros((0, 4)), (), coefficients, "goto", nonce, "op"
    )


@pytest.mark.parametrize("kind", ["shape", "trajectory"])
def test_a_mission_change_round_trips_bit_for_bit(kind: str) -> None:
    from zform.runtime import wire

    msg = _change(kind)
    back = m.decode_mission_change(m.encode_operator(msg), 2)
    change = wire.change_of(back)
    again = wire.change_message(change, 2)
    assert m.encode_operator(again) == m.encode_operator(msg)
    assert change.offsets.tobytes() == np.asarray(msg.offsets).tobytes()
    assert change.coefficients.tobytes() == np.asarray(msg.coefficients).tobytes()


def test_a_mission_change_names_its_sender_and_a_permutation() -> None:
    payload = m.encode_operator(_change())
    with pytest.raises(InvalidMessage) as info:
        m.decode_mission_change(payload, 3)
    assert info.value.reason == "sender_mismatch"
    body = msgpack.unpackb(payload)
    body["slot_map"] = [0, 0, 2, 3]
    with pytest.raises(InvalidMessage) as info:
        m.decode_mission_change(msgpack.packb(body), 2)
    assert info.value.reason == "bad_value"
    body = msgpack.unpackb(m.encode_operator(_change("trajectory")))
    body["offsets"] = [[0.0] * 4]
    with pytest.raises(InvalidMessage) as info:
        m.decode_mission_change(msgpack.packb(body), 2)
    assert info.value.reason == "bad_shape"


def test_an_operator_command_and_its_reply_round_trip() -> None:
    cmd = m.OperatorCommandMessage(
        "goto", "", (), np.array([1.0, 2.0, 3.0, 0.5]), False, 0.7, 0.0, "0f" * 8, "operator",
        1.7e9,
    )  # fmt: skip
    back = m.decode_operator_command(m.encode_operator(cmd))
    assert back.target.tolist() == [1.0, 2.0, 3.0, 0.5] and back.nonce == "0f" * 8
    reply = m.CommandReplyMessage(True, "", "goto: version 1", 1, 2.5, 1, "0f" * 8)
    assert m.decode_command_reply(m.encode_operator(reply)) == reply
    with pytest.raises(InvalidMessage) as info:
        m.encode_operator(m.CommandReplyMessage(True, "too_fast", "", 1, 2.5, 1, "0f" * 8))
    assert info.value.reason == "bad_value"  # accepted with a reason


def test_the_nonce_window_refuses_replays_and_stale_commands_in_bounded_memory() -> None:
    w = m.NonceWindow(window_s=10.0, capacity=3)
    assert w.check("a" * 16, 100.0, 100.0) == ""
    assert w.check("a" * 16, 100.0, 101.0) == "replayed"
    assert w.check("b" * 16, 80.0, 101.0) == "stale_command"  # issued long ago
    assert w.check("c" * 16, 200.0, 101.0) == "stale_command"  # or far ahead
    assert w.check("d" * 16, 101.0, 101.0) == "" and w.check("e" * 16, 101.0, 101.0) == ""
    assert w.check("f" * 16, 101.0, 101.0) == "replayed"  # full: refuse, never forget
    # 100 s later every nonce has left with its time stamp: room again.
    assert w.check("f" * 16, 200.0, 200.0) == ""
    assert w.check("a" * 16, 100.0, 200.0) == "stale_command"  # the old replay is stale


def test_a_plan_without_a_mission_version_holds_none() -> None:
    body = _plan_dict()
    body["mission"] = 3
    assert m.decode_plan(_pack(body), None).mission == 3
    del body["mission"]
    assert m.decode_plan(_pack(body), None).mission == 0
    body["mission"] = -1
    with pytest.raises(InvalidMessage) as info:
        m.decode_plan(_pack(body), None)
    assert info.value.reason == "bad_value"


def test_the_plan_fast_path_takes_its_bounds_from_the_field_table() -> None:
    """Every range of PLAN_FIELDS, at and just past each end, is decided alike by the typed
    decoder (its msgspec type is built from the table) and the checked decoder."""
    base = _plan_dict()
    cases = 0
    for name, (check, arguments) in m.PLAN_FIELDS.items():
        values: list[Any]
        if check is m._int:
            lo = arguments[0] if arguments else -m.MAX_INT
            hi = arguments[1] if len(arguments) > 1 else m.MAX_INT
            values = [lo - 1, lo, hi, hi + 1]
        elif check is m._float:
            lo = arguments[0] if arguments else -math.inf
            values = [math.nextafter(lo, -math.inf), lo, 0.5, math.inf, math.nan]
        else:
            continue
        for value in values:
            body = {**base, name: value}
            key_id = value if name == "robot_id" and 0 <= value <= m.MAX_ROBOT_ID else None
            try:
                want = m._FROM["plan"](body, key_id)
            except InvalidMessage:
                want = None
            fast = m._typed_plan(_pack(body), key_id)
            assert (fast is None) == (want is None), (name, value)
            cases += 1
    assert cases > 40
