"""``zform fuzz``: hostile input against a live team, every message accounted for.

Two halves:

- **Generators** (pure functions of a ``numpy.random.Generator``): each builds one kind of
  malformed payload for one message type (``"plan"``, ``"mocap"``, ``"command"``, ``"ack"``,
  ``"world_status"``) and knows the drop reason the decoders of
  :mod:`zform.runtime.messages` must count it under. Random bytes, truncated msgpack, lying
  array headers, deep nesting, invalid UTF-8, non-map documents, missing fields, unknown
  versions, wrong types, NaN and infinities, wrong shapes, oversized payloads, out-of-range
  values, a sender id that does not match the key; plus key-level attacks (malformed ids,
  commands for robots that do not exist) and replays of captured legitimate messages.
- **The harness** (:func:`run_fuzz`): starts the world and the agents as real processes with
  :class:`zform.runtime.launcher.Launcher` on the lockstep clock (a loaded CPU slows the run
  down but cannot make a deadline miss), joins the team's Zenoh network with a separate
  session and, frame by frame while the team flies, publishes the malformed messages at the
  keys of the world and of the agents.

Accounting
----------
A message published once reaches every process subscribed to a matching key expression: a
plan at ``plan/3`` is decoded by the world and by agents 1, 2 and 4, and agent 3 counts it
as ``own_key`` (a message on its own key that it did not send); a status reaches every
agent; ``mocap/i`` only agent ``i``; commands and acks only the world. :func:`receivers` is
that model; the harness adds every message to the
expected drop count of each receiver under the message's reason, and at the end compares it,
reason by reason, with the drop counters the world writes to its report
(``runtime.world.dropped``) and each agent to its stats file (``dropped``). The baseline of a
clean lockstep run is no drop at all, so the two must be equal.

The rings the processes decode from have a bounded size (agent mocap 8, agent plans
8 (N + 1), world commands 8 N, world plans 16 (N + 1)): a burst that overflows one would
replace a fuzz message's reason by ``ring_overflow`` (or push out a legitimate pose; the agents'
plan ring is Zenoh's own, which counts nothing: a fuzz message pushed out of it would be
missing from the agent's drops, a legitimate plan would show in its ``missed``). Bursts
are therefore sized per frame (:data:`FRAME_CAPS`) and sent once per world frame, well inside
those rings. Our own
session can also drop: messages published with congestion control DROP (commands, poses:
express, REAL_TIME priority) wait only briefly for the link's queue, which a burst of blocking
acks on the same priority can hold; so each burst sends one of them per link, before its acks.
The messages are generated before the flight (:meth:`Fuzzer.prepare`, seeded) so that during
it the harness only publishes and keeps pace with the frames; replays come from live capture.
"""

from __future__ import annotations

import functools
import math
import tempfile
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import msgpack
import numpy as np

from zform.errors import InvalidMessage
from zform.runtime import keys
from zform.runtime import messages as m
from zform.runtime.report import RuntimeReport, parse_team_report

KINDS: Final = ("plan", "mocap", "command", "ack", "world_status")
"""Message types the generators know."""

TOPIC_OF_KIND: Final = {
    "plan": "plan",
    "mocap": "mocap",
    "command": "cmd",
    "ack": "ack",
    "world_status": "world",
}
"""Key topic (third key chunk) each message type is published on."""

DECODERS: Final[dict[str, Callable[[bytes, int | None], Any]]] = {
    "plan": m.decode_plan,
    "mocap": m.decode_mocap,
    "command": m.decode_command,
    "ack": m.decode_ack,
    "world_status": m.decode_world_status,
}

BAD_KEY: Final = m.BAD_KEY
"""Drop reason of a per-robot key whose id chunk does not parse (world and agents)."""

UNKNOWN_ROBOT: Final = m.UNKNOWN_ROBOT
"""Drop reason of the world for a command addressed to a robot that is not in the team."""

BAD_ID_CHUNKS: Final = ("abc", "01", "-1", "99999999999", "1x", "+2", "0x1")
"""Key id chunks that are not canonical robot ids (keys.parse_robot_id rejects them)."""

# Per-frame burst caps, per topic (PER_ROBOT_CAPS ones are multiplied by N). Inbox sizes:
# agent mocap 8 (drained one pose at a time; the next pose waits for every agent's ack), agent
# plans 8 (N + 1) (drained at each replan, every ~4 frames), world commands 8 N and world
# plans 16 (N + 1) (drained every frame). Zenoh may hand a receiver several bursts at once
# (measured: with 3 N commands a frame the world's command inbox overflowed 90 times in
# 100 000 messages), so each inbox must hold
# several bursts and its legitimate traffic. Commands and poses are also express messages that
# our own session drops when the link's queue is busy for a millisecond (measured: 9 of 54 000
# lost with 4 commands a burst): one per link and burst. Acks and statuses are decoded on
# Zenoh's threads (no inbox) and take most of the volume.
FRAME_CAPS: Final = {"mocap": 1, "cmd": 1, "plan": 3, "ack": 16, "world": 48}
PER_ROBOT_CAPS: Final = ("mocap", "ack")
BLOCKING_TOPICS: Final = ("ack", "trade")
"""Topics zform.runtime.transport publishes with congestion control BLOCK (the rest DROP)."""

START_FRAME: Final = 10
"""First frame at which fuzzing starts (every process subscribed and flying)."""
TAIL_FRAMES: Final = 120
"""Fuzzing stops this many frames before the last one, so every receiver has decoded (and
counted) every fuzz message before it writes its counters."""
REPLAY_AGE_FRAMES: Final = 30
"""A replayed message is at least this old (0.2 s): its sender has sent newer ones since, so
every receiver has accepted a larger sequence number."""
HISTORY: Final = 1024
"""Captured samples kept per topic for replays (about 80 frames of traffic and echoes)."""

NESTING_PAST_LIMIT: Final = 1025
"""Nesting depth at which msgpack's unpacker gives up (StackError; measured with 1.1)."""

Generator = np.random.Generator


# ----------------------------------------------------------------------------- templates


def valid_message(kind: str, robot_id: int, seq: int = 1) -> m.Message:
    """A valid message of ``kind`` sent by ``robot_id`` (the template the mutations start from)."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    if kind == "plan":
        coefficients = np.zeros((4, 11))
        coefficients[:, 0] = [0.1, -0.2, 1.5, 0.0]
        return m.PlanMessage(
            robot_id=robot_id,
            seq=seq,
            t0=0.5,
            horizon=1.0,
            coefficients=coefficients,
            position=np.array([0.1, -0.2, 1.5]),
            velocity=np.zeros(3),
            yaw=0.0,
            slot=max(robot_id - 1, 0),
            shape_point=np.array([0.5, 0.5, 0.0, 0.0]),
            goal_point=np.array([0.5, 0.5, 0.0, 0.0]),
            role="follower",
        )
    if kind == "mocap":
        return m.MocapMessage(robot_id, seq, 0.5, np.array([0.0, 0.0, 1.5]), q, seq)
    if kind == "command":
        return m.CommandMessage(robot_id, seq, 0.5, 4.9, q, np.zeros(3), seq)
    if kind == "ack":
        return m.AckMessage(robot_id, seq)
    if kind == "world_status":
        falling = np.array([[0.0, 0.0, 0.8]])
        return m.WorldStatus(0.5, seq, "lockstep", (1, 2), (), 0, 0, False, (3,), falling)
    raise ValueError(f"unknown message kind {kind!r}")


def valid_map(kind: str, robot_id: int, seq: int = 1) -> dict[str, Any]:
    """The msgpack map (envelope included) of :func:`valid_message`."""
    doc: dict[str, Any] = msgpack.unpackb(encoded(kind, robot_id, seq), raw=False)
    return doc


def encoded(kind: str, robot_id: int, seq: int = 1) -> bytes:
    """The payload of :func:`valid_message` (or, for an operator kind, of
    :func:`valid_operator_message`)."""
    if kind in OPERATOR_KINDS:
        return m.encode_operator(valid_operator_message(kind, robot_id))
    return m.encode(valid_message(kind, robot_id, seq))


def pack(doc: Any) -> bytes:
    """msgpack with the encoder zform uses (floats as float64, bytes as bin)."""
    payload: bytes = msgpack.packb(doc, use_bin_type=True)
    return payload


# Field types of each message body, as the decoders check them.
_INT, _FLOAT, _VECTOR, _MATRIX, _CHOICE, _BOOL, _INT_LIST = (
    "int",
    "float",
    "vector",
    "matrix",
    "choice",
    "bool",
    "int_list",
)
FIELDS: Final[dict[str, dict[str, str]]] = {
    "plan": {
        "robot_id": _INT,
        "seq": _INT,
        "t0": _FLOAT,
        "horizon": _FLOAT,
        "coefficients": _MATRIX,
        "position": _VECTOR,
        "velocity": _VECTOR,
        "yaw": _FLOAT,
        "slot": _INT,
        "shape_point": _VECTOR,
        "goal_point": _VECTOR,
        "role": _CHOICE,
        "trade_phase": _INT,
        "trade_partner": _INT,
        "trade_epoch": _INT,
        "trade_give": _INT,
        "trade_take": _INT,
        "hold": _INT,
        "mission": _INT,
    },
    "mocap": {
        "robot_id": _INT,
        "seq": _INT,
        "time": _FLOAT,
        "position": _VECTOR,
        "attitude": _VECTOR,
        "frame": _INT,
    },
    "command": {
        "robot_id": _INT,
        "seq": _INT,
        "time": _FLOAT,
        "thrust_n": _FLOAT,
        "attitude": _VECTOR,
        "angular_velocity": _VECTOR,
        "frame": _INT,
    },
    "ack": {"robot_id": _INT, "frame": _INT},
    "world_status": {
        "time": _FLOAT,
        "frame": _INT,
        "clock": _CHOICE,
        "alive": _INT_LIST,
        "landed": _INT_LIST,
        "collisions": _INT,
        "near_misses": _INT,
        "done": _BOOL,
    },
}
"""Every field of each message type and how its decoder checks it."""

OPTIONAL_FIELDS: Final = {"plan": ("hold", "mission")}
"""Fields a decoder accepts when absent (a v1 sender without the field)."""

# Out-of-range values per (kind, field): the decoders answer "bad_value" for each.
OUT_OF_RANGE: Final[dict[str, dict[str, tuple[Any, ...]]]] = {
    "plan": {
        "robot_id": (-1, m.MAX_ROBOT_ID + 1),
        "seq": (-1, 2**64 - 1),
        "horizon": (0.0, -1.0),
        "slot": (-2, m.MAX_SLOT),
        "role": ("pilot", ""),
        "trade_phase": (-1, m.TRADE_PHASES),
        "trade_partner": (-2,),
        "trade_epoch": (-1,),
        "trade_give": (-2, m.MAX_SLOT),
        "trade_take": (-2,),
        "hold": (-1, m.MAX_HOLD_LEVEL + 1),
        "mission": (-1,),
    },
    "mocap": {
        "seq": (-1, 2**64 - 1),
        "attitude": ([0.5, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]),
        "frame": (-1,),
    },
    "command": {
        "seq": (-7,),
        "thrust_n": (-1.0, m.MAX_THRUST_N * 2.0),
        "attitude": ([0.9, 0.0, 0.0, 0.0], [1e300, 1e300, 0.0, 0.0]),
        "frame": (-2,),
    },
    "ack": {"robot_id": (-1,), "frame": (-1, 2**63)},
    "world_status": {
        "frame": (-1,),
        "clock": ("sundial",),
        "alive": ([-1], [m.MAX_ROBOT_ID + 1]),
        "landed": ([-3],),
        "collisions": (-1,),
        "near_misses": (-1,),
    },
}


# ----------------------------------------------------------------------------- operator kinds
# The operator's command, the host's reply and the mission change (docs/runtime.md §10): the
# generators apply to them too (tests/test_fuzz.py checks each reason); the live harness
# publishes the five kinds above only.

OPERATOR_KINDS: Final = ("operator_command", "command_reply", "mission_change")
"""Operator message types the generators know."""
KEYLESS: Final = ("world_status", "operator_command", "command_reply")
"""Message types whose key names no robot (decoded with ``key_id`` None)."""
_TEXT, _PARAMS = "text", "params"
DECODERS.update(
    {
        "operator_command": m.decode_operator_command,
        "command_reply": m.decode_command_reply,
        "mission_change": m.decode_mission_change,
    }
)
FIELDS.update(
    {
        "operator_command": {
            "kind": _CHOICE,
            "shape": _TEXT,
            "params": _PARAMS,
            "target": _VECTOR,
            "keep_yaw": _BOOL,
            "speed_mps": _FLOAT,
            "duration_s": _FLOAT,
            "nonce": _TEXT,
            "issuer": _TEXT,
            "issued_unix_s": _FLOAT,
        },
        "command_reply": {
            "accepted": _BOOL,
            "reason": _TEXT,
            "detail": _TEXT,
            "version": _INT,
            "start_s": _FLOAT,
            "host": _INT,
            "nonce": _TEXT,
        },
        # A trajectory change: its offsets are empty (any other value is "bad_shape").
        "mission_change": {
            "robot_id": _INT,
            "version": _INT,
            "start_s": _FLOAT,
            "kind": _CHOICE,
            "duration_s": _FLOAT,
            "slot_map": _INT_LIST,
            "coefficients": _MATRIX,
            "label": _TEXT,
            "nonce": _TEXT,
            "issuer": _TEXT,
        },
    }
)
OUT_OF_RANGE.update(
    {
        "operator_command": {
            "kind": ("jump", ""),
            "shape": ("s" * (m.MAX_NAME + 1),),
            "speed_mps": (-1.0,),
            "duration_s": (-0.5,),
            "nonce": ("xyz", "ABCDEF0123456789", "0" * 8, "g" * 16),
            "issuer": ("", "x" * (m.MAX_NAME + 1)),
            "issued_unix_s": (-1.0,),
        },
        "command_reply": {
            "reason": ("",),  # refused without a reason
            "detail": ("d" * (m.MAX_TEXT + 1),),
            "version": (-1,),
            "host": (-1, m.MAX_ROBOT_ID + 1),
            "nonce": ("zz",),
        },
        "mission_change": {
            "robot_id": (0, -1),
            "version": (0, -3),
            "kind": ("teleport",),
            "duration_s": (0.0, -1.0),
            "label": ("l" * (m.MAX_NAME + 1),),
            "nonce": ("q" * 16,),
            "issuer": ("",),
        },
    }
)


def valid_operator_message(kind: str, robot_id: int) -> m.OperatorMessage:
    """A valid operator message of ``kind`` (a mission change sent by ``robot_id``)."""
    nonce = "0123456789abcdef" * 2
    if kind == "operator_command":
        return m.OperatorCommandMessage(
            "shape", "line", (("spacing", 1.0),), np.zeros(4), True, 0.5, 4.0, nonce,
            "operator", 1.7e9,
        )  # fmt: skip
    if kind == "command_reply":
        return m.CommandReplyMessage(False, "too_close", "below Delta", 0, 0.0, 1, nonce)
    if kind == "mission_change":
        coefficients = np.zeros((4, m.PIECE_COLUMNS))
        coefficients[:, 0] = [0.0, 0.0, 1.5, 0.0]
        return m.MissionChangeMessage(
            robot_id, 2, 3.5, "trajectory", 2.0, np.zeros((0, 4)), (), coefficients, "goto",
            nonce, "operator",
        )  # fmt: skip
    raise ValueError(f"unknown operator message kind {kind!r}")


# ----------------------------------------------------------------------------- generators


@dataclass(frozen=True)
class Malformed:
    """One malformed payload and the reason its decoder must drop it under."""

    payload: bytes
    reason: str


MakeFn = Callable[[Generator, str, int], Malformed | None]


def _pick(rng: Generator, options: Any) -> Any:
    options = list(options)
    return options[int(rng.integers(len(options)))]


def random_bytes(rng: Generator, kind: str, key_id: int) -> Malformed:
    """Random bytes behind 0xc1, the one byte msgpack never uses: never a document."""
    tail = rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
    return Malformed(b"\xc1" + tail, "not_msgpack")


def truncated(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A valid message cut short anywhere (the empty payload included)."""
    full = encoded(kind, key_id)
    return Malformed(full[: int(rng.integers(0, len(full)))], "not_msgpack")


def trailing_bytes(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A valid message followed by extra bytes (two documents in one payload)."""
    extra = rng.integers(0, 128, size=int(rng.integers(1, 8)), dtype=np.uint8).tobytes()
    return Malformed(encoded(kind, key_id) + extra, "not_msgpack")


def lying_array_header(rng: Generator, kind: str, key_id: int) -> Malformed:
    """An array32 header announcing up to 2^32 - 1 elements in a few bytes (an allocation
    attack the unpacker's ``max_array_len`` must stop before allocating)."""
    count = int(rng.integers(m.MAX_LIST_LEN + 1, 2**32))
    return Malformed(b"\xdd" + count.to_bytes(4, "big"), "not_msgpack")


def deep_nesting(rng: Generator, kind: str, key_id: int) -> Malformed | None:
    """Over 1024 nested one-element arrays: past the unpacker's stack limit (1024 levels)."""
    limit = min(m.MAX_PAYLOAD_BYTES[kind], 4096)
    if limit < NESTING_PAST_LIMIT + 1:
        return None  # too big for this type: it would be "too_large" (see oversized)
    depth = int(rng.integers(NESTING_PAST_LIMIT, limit))
    return Malformed(b"\x91" * depth + b"\xc0", "not_msgpack")


def invalid_utf8(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A map whose key is a msgpack str holding bytes that are not UTF-8."""
    return Malformed(b"\x81\xa2\xff\xfe\x01", "not_msgpack")


def non_string_map_key(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A valid message with one extra integer map key (msgpack allows it, the schema not)."""
    doc: dict[Any, Any] = dict(valid_map(kind, key_id))
    doc[int(rng.integers(0, 1000))] = 1.0
    return Malformed(pack(doc), "not_msgpack")


def extension_type(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A msgpack extension value (none is allowed: ``max_ext_len = 0``)."""
    return Malformed(b"\xd4" + bytes([int(rng.integers(0, 128)), 0]), "not_msgpack")


def not_a_map(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A well-formed msgpack document that is not a map."""
    value = _pick(
        rng,
        ([1, 2, 3], 42, "plan", None, 1.5, b"\x00\x01", True, [valid_map(kind, key_id)]),
    )
    return Malformed(pack(value), "not_a_map")


def missing_version(rng: Generator, kind: str, key_id: int) -> Malformed:
    """No ``"v"`` field."""
    doc = valid_map(kind, key_id)
    del doc["v"]
    return Malformed(pack(doc), "missing_field")


def unknown_version(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A schema version this receiver does not speak."""
    doc = valid_map(kind, key_id)
    doc["v"] = _pick(rng, (0, 2, 3, 255, -1, 2**40))
    return Malformed(pack(doc), "bad_version")


def version_wrong_type(rng: Generator, kind: str, key_id: int) -> Malformed:
    """``"v"`` of the wrong type (a str, a float, a bool)."""
    doc = valid_map(kind, key_id)
    doc["v"] = _pick(rng, ("1", 1.0, True, [1]))
    return Malformed(pack(doc), "bad_type")


def wrong_message_type(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A valid message of another type on this type's key (``"t"`` does not match)."""
    # Only types small enough for this key's size limit (else the answer is "too_large").
    fits = [
        k
        for k in KINDS
        if k != kind and len(m.encode(valid_message(k, key_id))) <= m.MAX_PAYLOAD_BYTES[kind]
    ]
    other = _pick(rng, fits)
    return Malformed(m.encode(valid_message(other, key_id)), "bad_value")


def missing_field(rng: Generator, kind: str, key_id: int) -> Malformed:
    """One required field (or ``"t"``) removed."""
    doc = valid_map(kind, key_id)
    optional = OPTIONAL_FIELDS.get(kind, ())
    del doc[_pick(rng, [f for f in (*FIELDS[kind], "t") if f not in optional])]
    return Malformed(pack(doc), "missing_field")


def _wrong_type_value(rng: Generator, ftype: str, doc_value: Any) -> Any:
    if ftype == _INT:
        return _pick(rng, ("7", 1.5, True, [1], None))
    # A msgpack int is a valid real (messages: many encoders write whole numbers as ints).
    if ftype == _FLOAT:
        return _pick(rng, ("x", False, [1.0], None))
    if ftype == _VECTOR:
        n = len(doc_value)
        return _pick(rng, ("abc", 1.0, None, ["x"] * n, [True] * n, {"a": 1.0}))
    if ftype == _MATRIX:
        cols = len(doc_value[0])
        return _pick(rng, ("abc", 1.0, [[False] * cols] * 4, ["row"] * 4, [[None] * cols] * 4))
    if ftype == _CHOICE:
        return _pick(rng, (3, None, ["leader"], 1.0))
    if ftype == _BOOL:
        return _pick(rng, (1, "true", None, 0.0))
    if ftype == _INT_LIST:
        return _pick(rng, ("1,2", 3, [1.0], [True], [None]))
    if ftype == _TEXT:
        return _pick(rng, (1, 1.0, None, ["a"], True, b"ab"))
    if ftype == _PARAMS:
        return _pick(rng, ("spacing=1", 1, [1.0], None, {"spacing": True}, {"spacing": "1"}))
    raise AssertionError(ftype)


def wrong_type(rng: Generator, kind: str, key_id: int) -> Malformed:
    """One field of the wrong msgpack type (bool for float or int, str for array...)."""
    doc = valid_map(kind, key_id)
    name = _pick(rng, FIELDS[kind])
    doc[name] = _wrong_type_value(rng, FIELDS[kind][name], doc[name])
    return Malformed(pack(doc), "bad_type")


def not_finite(rng: Generator, kind: str, key_id: int) -> Malformed | None:
    """NaN, +inf or -inf in a float field or an array element."""
    doc = valid_map(kind, key_id)
    names = [f for f, t in FIELDS[kind].items() if t in (_FLOAT, _VECTOR, _MATRIX)]
    if not names:
        return None  # an ack carries no float
    name = _pick(rng, names)
    bad = _pick(rng, (math.nan, math.inf, -math.inf))
    ftype = FIELDS[kind][name]
    if ftype == _FLOAT:
        doc[name] = bad
    elif ftype == _VECTOR:
        doc[name][int(rng.integers(len(doc[name])))] = bad
    else:
        row = doc[name][int(rng.integers(len(doc[name])))]
        row[int(rng.integers(len(row)))] = bad
    return Malformed(pack(doc), "not_finite")


def wrong_shape(rng: Generator, kind: str, key_id: int) -> Malformed | None:
    """An array of the wrong length, a matrix with the wrong rows, columns or ragged rows."""
    doc = valid_map(kind, key_id)
    names = [f for f, t in FIELDS[kind].items() if t in (_VECTOR, _MATRIX)]
    if not names:
        return None  # acks and statuses have no fixed-shape arrays
    name = _pick(rng, names)
    value = doc[name]
    if FIELDS[kind][name] == _VECTOR:
        n = len(value)
        doc[name] = [0.0] * _pick(rng, [k for k in (0, 1, n - 1, n + 1, 2 * n) if k != n])
    else:
        cols = len(value[0])
        choice = int(rng.integers(4))
        if choice == 0:
            doc[name] = [[0.0] * cols] * _pick(rng, (0, 3, 5))
        elif choice == 1:
            doc[name] = [[0.0] * _pick(rng, (1, m.MAX_ORDER + 2))] * 4
        elif choice == 2:
            doc[name] = [[0.0] * cols, [0.0] * cols, [0.0] * (cols - 1), [0.0] * cols]
        else:
            doc[name] = [[0.0] * cols] * 3 + [[0.0] * (cols + 1)]
    return Malformed(pack(doc), "bad_shape")


def oversized(rng: Generator, kind: str, key_id: int) -> Malformed:
    """An array far longer than the schema allows.

    For every type but the status the payload passes its size limit, so it is refused before
    unpacking (``too_large``); a status may legitimately be 256 kB (16384 robots), so its
    oversized ``alive`` list is refused by the unpacker's ``max_array_len`` instead.
    """
    doc = valid_map(kind, key_id)
    if kind == "world_status":
        doc["alive"] = [1] * (m.MAX_LIST_LEN + 1 + int(rng.integers(0, 100)))
        return Malformed(pack(doc), "not_msgpack")
    names = [f for f, t in FIELDS[kind].items() if t in (_VECTOR, _MATRIX)] or list(FIELDS[kind])
    length = m.MAX_PAYLOAD_BYTES[kind] // 9 + 1 + int(rng.integers(0, 500))
    doc[_pick(rng, names)] = [0.5] * length
    return Malformed(pack(doc), "too_large")


def out_of_range(rng: Generator, kind: str, key_id: int) -> Malformed:
    """A field of the right type with a value out of its range (or the wrong ``"t"``)."""
    doc = valid_map(kind, key_id)
    table = OUT_OF_RANGE[kind]
    name = _pick(rng, table)
    doc[name] = _pick(rng, table[name])
    return Malformed(pack(doc), "bad_value")


def sender_mismatch(rng: Generator, kind: str, key_id: int) -> Malformed | None:
    """A valid message whose ``robot_id`` is not the id in its key (speaking for another)."""
    if kind in KEYLESS:
        return None  # the key names no robot
    other = (key_id + 1 + int(rng.integers(0, 5))) % (m.MAX_ROBOT_ID + 1)
    if kind == "mission_change" and other == 0:
        other = key_id + 1  # a change names a robot, never the virtual leader
    return Malformed(encoded(kind, other), "sender_mismatch")


GENERATORS: Final[dict[str, MakeFn]] = {
    "random_bytes": random_bytes,
    "truncated": truncated,
    "trailing_bytes": trailing_bytes,
    "lying_array_header": lying_array_header,
    "deep_nesting": deep_nesting,
    "invalid_utf8": invalid_utf8,
    "non_string_map_key": non_string_map_key,
    "extension_type": extension_type,
    "not_a_map": not_a_map,
    "missing_version": missing_version,
    "unknown_version": unknown_version,
    "version_wrong_type": version_wrong_type,
    "wrong_message_type": wrong_message_type,
    "missing_field": missing_field,
    "wrong_type": wrong_type,
    "not_finite": not_finite,
    "wrong_shape": wrong_shape,
    "oversized": oversized,
    "out_of_range": out_of_range,
    "sender_mismatch": sender_mismatch,
}
"""Payload generators: ``make(rng, kind, key_id)`` -> :class:`Malformed` or None if the
mutation does not apply to that message type."""


_KIND_OF_TOPIC: Final = {topic: kind for kind, topic in TOPIC_OF_KIND.items()}


def applicable(kind: str) -> list[str]:
    """Names of the generators that apply to message type ``kind``."""
    rng = np.random.default_rng(0)
    return [name for name, make in GENERATORS.items() if make(rng, kind, 1) is not None]


# ----------------------------------------------------------------------------- keys and receivers


@dataclass(frozen=True)
class FuzzMessage:
    """A message the harness publishes: where, what, why it must be dropped."""

    key: str
    payload: bytes
    generator: str
    reason: str


def bad_key_message(rng: Generator, swarm: str, kind: str) -> FuzzMessage:
    """A valid ``kind`` payload on a per-robot key whose id chunk is not a canonical robot id
    (``kind`` is ``"plan"``, ``"command"`` or ``"ack"``: the topics subscribed with ``*``)."""
    chunk = _pick(rng, BAD_ID_CHUNKS)
    key = f"{keys.PREFIX}/{swarm}/{TOPIC_OF_KIND[kind]}/{chunk}"
    return FuzzMessage(key, m.encode(valid_message(kind, 1)), "bad_key", BAD_KEY)


def unknown_robot_message(rng: Generator, swarm: str, robots: int) -> FuzzMessage:
    """A valid command for a robot id the team does not have (0, N + 1, ...)."""
    rid = _pick(rng, (0, robots + 1, robots + 7, keys.MAX_ROBOT_ID))
    return FuzzMessage(
        keys.command(swarm, rid),
        m.encode(valid_message("command", rid)),
        "unknown_robot",
        UNKNOWN_ROBOT,
    )


def payload_message(
    rng: Generator, swarm: str, robots: int, kind: str, generator: str
) -> FuzzMessage | None:
    """Generator ``generator``'s payload for ``kind`` on a key of a team robot."""
    if kind == "world_status":
        key, key_id = keys.world_status(swarm), 0
    else:
        lo = 0 if kind == "plan" else 1  # plan/0 is the virtual leader's key
        key_id = int(rng.integers(lo, robots + 1))
        key = {
            "plan": keys.plan,
            "mocap": keys.mocap,
            "command": keys.command,
            "ack": keys.ack,
        }[kind](swarm, key_id)
    made = GENERATORS[generator](rng, kind, key_id)
    if made is None:
        return None
    return FuzzMessage(key, made.payload, generator, made.reason)


def receivers(key: str, swarm: str, robots: int) -> list[str]:
    """Processes that receive *and count* a message published on ``key`` ("world", "agent3").

    Mirrors the subscriptions of :mod:`zform.runtime.world_process` (``cmd/*``, ``plan/*``,
    ``ack/*``) and :mod:`zform.runtime.agent_process` (``mocap/<id>``, ``plan/*``,
    ``world/status``); an agent counts a plan on its own key that it did not send as
    ``own_key`` whatever the payload (see :func:`expected_reason`).
    """
    agents = [f"agent{i}" for i in range(1, robots + 1)]
    if key == keys.world_status(swarm):
        return agents
    topic = keys.topic_of(key)
    try:
        rid: int | None = keys.parse_robot_id(key)
    except InvalidMessage:
        rid = None
    if topic in ("cmd", "ack"):
        return ["world"]
    if topic == "plan":
        return ["world", *agents]
    if topic == "mocap":
        return [f"agent{rid}"] if rid is not None and 1 <= rid <= robots else []
    return []


def expected_reason(msg: FuzzMessage, receiver: str, topic: str) -> str:
    """The reason ``receiver`` counts ``msg`` under: its own, except a plan on an agent's own
    key, which that agent drops as :data:`zform.runtime.messages.OWN_KEY` before decoding."""
    if topic == "plan" and receiver.startswith("agent"):
        try:
            if keys.parse_robot_id(msg.key) == int(receiver.removeprefix("agent")):
                return m.OWN_KEY
        except InvalidMessage:
            pass
    return msg.reason


def _water_fill(caps: dict[str, int], budget: float) -> dict[str, float]:
    """Messages per topic when ``budget`` are drawn uniformly among the topics not yet at
    their cap (the way a burst is filled)."""
    share = dict.fromkeys(caps, 0.0)
    open_topics = set(caps)
    left = budget
    while open_topics and left > 1e-9:
        each = left / len(open_topics)
        full = {t for t in open_topics if caps[t] - share[t] <= each}
        if not full:
            for t in open_topics:
                share[t] += each
            break
        for t in full:
            left -= caps[t] - share[t]
            share[t] = float(caps[t])
        open_topics -= full
    return share


# A few dozen distinct keys carry every message: parse each once.
_topic = functools.lru_cache(maxsize=4096)(keys.topic_of)


@functools.lru_cache(maxsize=4096)
def _receivers(key: str, swarm: str, robots: int) -> tuple[str, ...]:
    return tuple(receivers(key, swarm, robots))


# ----------------------------------------------------------------------------- the harness


@dataclass
class Accounting:
    """What the harness sent and what each receiver must have counted, by reason."""

    sent: int = 0
    sent_by_generator: Counter[str] = field(default_factory=Counter)
    sent_by_topic: Counter[str] = field(default_factory=Counter)
    expected: dict[str, Counter[str]] = field(default_factory=dict)
    expected_by_topic: dict[str, Counter[str]] = field(default_factory=dict)
    # receiver -> topic -> replays it must have counted on that stream
    expected_replays: dict[str, Counter[str]] = field(default_factory=dict)

    def add(self, msg: FuzzMessage, swarm: str, robots: int) -> None:
        topic = _topic(msg.key)
        self.sent += 1
        self.sent_by_generator[msg.generator] += 1
        self.sent_by_topic[topic] += 1
        who = _receivers(msg.key, swarm, robots)
        for r in who:
            reason = expected_reason(msg, r, topic)
            self.expected.setdefault(r, Counter())[reason] += 1
            self.expected_by_topic.setdefault(r, Counter())[topic] += 1
            if reason == m.REPLAYED:
                self.expected_replays.setdefault(r, Counter())[topic] += 1


class _Capture:
    """Legitimate traffic seen by the fuzz session: the newest frame, old messages to replay."""

    def __init__(self, robots: int) -> None:
        self.robots = robots
        self.frame = -1
        self.plan_senders: set[int] = set()
        self.history: dict[str, deque[tuple[int, str, bytes]]] = {
            "mocap": deque(maxlen=HISTORY),
            "cmd": deque(maxlen=HISTORY),
            "plan": deque(maxlen=HISTORY),
        }
        self.changed = threading.Condition()

    def on_sample(self, key: str, payload: bytes) -> None:
        try:
            topic = keys.topic_of(key)
            rid = keys.parse_robot_id(key)
        except InvalidMessage:
            return  # one of our own bad keys
        if topic == "mocap" and rid == 1:
            try:
                frame = m.decode_mocap(payload, 1).frame
            except InvalidMessage:
                return  # our own fuzz echoed back to us
            with self.changed:
                if frame > self.frame:
                    self.frame = frame
                    self.changed.notify_all()
        if topic == "plan":
            self.plan_senders.add(rid)
        history = self.history.get(topic)
        if history is not None:
            history.append((self.frame, key, payload))

    def wait_frame(self, after: int, timeout_s: float) -> int:
        with self.changed:
            if self.frame <= after:
                self.changed.wait(timeout_s)
            return self.frame

    def replay(self, rng: Generator, topic: str, now: int) -> FuzzMessage | None:
        """An old legitimate message of ``topic`` (decodes cleanly; its seq is stale now)."""
        history = self.history[topic]
        # Only team robots' keys (and the virtual leader's plan key): a captured command for
        # a robot that does not exist is one of our own "unknown_robot" messages.
        lo = 0 if topic == "plan" else 1
        old = [
            h
            for h in list(history)
            if h[0] <= now - REPLAY_AGE_FRAMES and lo <= keys.parse_robot_id(h[1]) <= self.robots
        ]
        kind = {"mocap": "mocap", "cmd": "command", "plan": "plan"}[topic]
        for _ in range(4):
            if not old:
                return None
            _, key, payload = old[int(rng.integers(len(old)))]
            try:
                DECODERS[kind](payload, keys.parse_robot_id(key))
            except InvalidMessage:
                continue  # one of our own malformed messages, echoed
            return FuzzMessage(key, payload, "replayed", m.REPLAYED)
        return None


class Fuzzer:
    """The hostile session: joins the team's network, fuzzes once per frame until stopped."""

    def __init__(
        self,
        swarm: str,
        endpoint: str,
        robots: int,
        *,
        messages: int,
        last_frame: int,
        seed: int,
        peers: Callable[[], tuple[str, ...] | None] | None = None,
    ) -> None:
        self.swarm = swarm
        self.endpoint = endpoint
        self.peers = peers
        self.robots = robots
        self.messages = messages
        self.last_frame = last_frame
        self.rng = np.random.default_rng(seed)
        self.capture = _Capture(robots)
        self.accounting = Accounting()
        self.frames_fuzzed = 0
        self.first_frame: int | None = None
        self.last_fuzzed_frame: int | None = None
        self.last_burst_wall: float | None = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="zform-fuzz", daemon=True)
        self._kinds = {kind: applicable(kind) for kind in KINDS}
        self._pool_rng = np.random.default_rng([seed, 1])
        self._pool: dict[str, deque[FuzzMessage]] = {}

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10.0)

    # -------------------------------------------------------------- messages
    def _options(self, topic: str) -> list[str]:
        options = list(self._kinds[_KIND_OF_TOPIC[topic]])
        if topic in ("plan", "cmd", "ack"):
            options.append("bad_key")
        if topic == "cmd":
            options.append("unknown_robot")
        return options

    def _make(self, rng: Generator, topic: str) -> FuzzMessage:
        """A malformed message for ``topic`` (anything but a replay, which needs the capture)."""
        kind = _KIND_OF_TOPIC[topic]
        options = self._options(topic)
        while True:
            name = _pick(rng, options)
            msg: FuzzMessage | None
            if name == "bad_key":
                msg = bad_key_message(rng, self.swarm, kind)
            elif name == "unknown_robot":
                msg = unknown_robot_message(rng, self.swarm, self.robots)
            else:
                msg = payload_message(rng, self.swarm, self.robots, kind, name)
            if msg is not None:
                return msg

    def prepare(self) -> None:
        """Generate the messages ahead of the flight (pure, seeded): during the flight the
        harness only publishes them, and keeps pace with the world's frames."""
        caps = self._caps()
        frames = max(self.last_frame - TAIL_FRAMES - START_FRAME, 1)
        share = _water_fill(caps, self.messages / frames)  # what _burst picks, on average
        for topic in caps:
            want = min(math.ceil(share[topic] * frames * 1.2) + 64, self.messages)
            self._pool[topic] = deque(self._make(self._pool_rng, topic) for _ in range(want))

    def _next(self, topic: str, frame: int) -> FuzzMessage:
        # Replays take the share of one generator among the topic's others.
        if topic in self.capture.history and self.rng.random() < 1.0 / (
            len(self._options(topic)) + 1
        ):
            replay = self.capture.replay(self.rng, topic, frame)
            if replay is not None:
                return replay
        pool = self._pool.get(topic)
        return pool.popleft() if pool else self._make(self.rng, topic)

    def _caps(self) -> dict[str, int]:
        return {t: c * (self.robots if t in PER_ROBOT_CAPS else 1) for t, c in FRAME_CAPS.items()}

    def _burst(self, frame: int, remaining_frames: int) -> list[FuzzMessage]:
        remaining = self.messages - self.accounting.sent
        budget = max(0, math.ceil(remaining / max(remaining_frames, 1)))
        caps = self._caps()
        counts = dict.fromkeys(caps, 0)
        mocap_keys: Counter[str] = Counter()
        out: list[FuzzMessage] = []
        while len(out) < budget:
            open_topics = [t for t in caps if counts[t] < caps[t]]
            if not open_topics:
                break
            topic = _pick(self.rng, open_topics)
            counts[topic] += 1
            msg = self._next(topic, frame)
            if topic == "mocap":
                # The cap is per agent inbox and per link: one pose a burst for each agent.
                if mocap_keys[msg.key] >= FRAME_CAPS["mocap"]:
                    if msg.generator != "replayed":
                        self._pool["mocap"].appendleft(msg)  # for a later burst
                    continue
                mocap_keys[msg.key] += 1
            out.append(msg)
        return out

    # -------------------------------------------------------------- the loop
    def _run(self) -> None:
        from zform.runtime.transport import Transport, TransportConfig

        try:
            # Plans and statuses reach an agent only over a direct link (peer mesh). Gossip
            # finds the agents through the world, but slowly under load (once 2 s of the
            # flight): connect to every agent's listening endpoint as soon as it is known.
            found: tuple[str, ...] | None = None
            while self.peers is not None and found is None and not self._stop.is_set():
                found = self.peers()
                time.sleep(0.05)
            connect = (self.endpoint,) if found is None else found
            cfg = TransportConfig(swarm=self.swarm, connect=connect)
            transport = Transport(cfg)
            deadline = time.monotonic() + 30.0
            while not self._stop.is_set():
                try:
                    transport.start()
                    break
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
                    transport = Transport(cfg)
            with transport:
                for expr in (
                    keys.mocap_all(self.swarm),
                    keys.commands_all(self.swarm),
                    keys.plans_all(self.swarm),
                ):
                    transport.subscribe(expr, self.capture.on_sample)
                self._fuzz(transport)
        except BaseException as exc:  # reported by run_fuzz, never lost in the thread
            self.error = exc

    def _fuzz(self, transport: Any) -> None:
        cap = self.capture
        everyone = set(range(1, self.robots + 1))
        seen = -1
        while not self._stop.is_set():
            frame = cap.wait_frame(seen, 0.2)
            if frame <= seen:
                continue
            seen = frame
            # Our links to every agent exist once each agent's plans reach us (peer mesh).
            if frame < START_FRAME or not everyone <= cap.plan_senders:
                continue
            if frame >= self.last_frame - TAIL_FRAMES or self.accounting.sent >= self.messages:
                return
            if self.first_frame is None:
                self.first_frame = frame
            # Frames we see late collapse into one burst: plan on the share of frames we
            # actually get a burst in so far, with a margin, so the budget is met in time.
            elapsed = frame - self.first_frame + 1
            ratio = self.frames_fuzzed / elapsed if elapsed >= 20 else 1.0
            bursts_left = (self.last_frame - TAIL_FRAMES - frame) * min(ratio, 1.0) * 0.9
            burst = self._burst(frame, max(1, math.floor(bursts_left)))
            # Our publishers share Zenoh's priority queues: commands and mocap (REAL_TIME,
            # express, DROP after a short wait) queued behind a burst of acks (REAL_TIME,
            # BLOCK) can be dropped by our own session before they leave. Send the topics
            # that drop under congestion first, the blocking ones after them.
            burst.sort(key=lambda msg: _topic(msg.key) in BLOCKING_TOPICS)
            for msg in burst:
                # Blocking: under load our own session must not drop what it has counted as sent.
                transport.put(msg.key, msg.payload, block=True)
                self.accounting.add(msg, self.swarm, self.robots)
            self.frames_fuzzed += 1
            self.last_fuzzed_frame = frame
            self.last_burst_wall = time.time()


def _margin(report: Path, last_burst_wall: float | None) -> float | None:
    if last_burst_wall is None or not report.exists():
        return None
    return report.stat().st_mtime - last_burst_wall


def _per_process(rt: RuntimeReport | None, section: str) -> dict[str, dict[str, int]]:
    """``section`` (``dropped`` or ``replayed_by_stream``) of each process's report (the
    world's and each agent's), by process name; none without a report."""
    if rt is None:
        return {}
    procs: list[tuple[str, Any]] = [("world", rt.world)]
    procs += [(f"agent{a.robot_id}", a) for a in rt.agents]
    out = {}
    for name, proc in procs:
        counts = getattr(proc, section)
        out[name] = dict(counts) if isinstance(counts, dict) else asdict(counts)
    return out


def run_fuzz(
    scenario_arg: str,
    *,
    messages: int = 100_000,
    seed: int = 0,
    workdir: Path | None = None,
    timeout_s: float | None = None,
) -> dict[str, Any]:
    """Fly ``scenario_arg`` (lockstep, real processes) under ``messages`` malformed messages.

    Returns a JSON-able result: what was sent (by generator, by topic), per receiver the
    expected and the counted drops by reason, the processes' exit codes, the flight summary,
    and the verdict ``ok`` (no crash, exact accounting, at least ``messages`` sent, no
    collision).
    """
    from zform.runtime.launcher import Launcher
    from zform.scenario_file import load_scenario

    sc = load_scenario(scenario_arg)
    work = Path(workdir or tempfile.mkdtemp(prefix="zform-fuzz-"))
    launcher = Launcher(
        scenario_arg,
        sc,
        agents=sc.robots,
        clock="lockstep",
        actions=[],
        seed=seed,
        workdir=work,
        timeout_s=timeout_s,
    )
    last_frame = math.floor(sc.duration_s * sc.rates.mocap_hz + 1e-9)

    def peers() -> tuple[str, ...] | None:
        """The world's endpoint and every agent's, once the launcher has started them all."""
        agents = [p for name, p in list(launcher.procs.items()) if name.startswith("agent")]
        if len(agents) < sc.robots:
            return None
        out = [launcher.endpoint]
        for proc in agents:
            args = [str(a) for a in proc.args]  # type: ignore[union-attr]
            if "--listen" in args:  # else the agent listens nowhere of its own: gossip decides
                out.append(args[args.index("--listen") + 1])
        return tuple(out)

    fuzzer = Fuzzer(
        launcher.swarm,
        launcher.endpoint,
        sc.robots,
        messages=messages,
        last_frame=last_frame,
        seed=seed,
        peers=peers,
    )
    fuzzer.prepare()
    started = time.monotonic()
    fuzzer.start()
    try:
        doc = launcher.run()
    finally:
        fuzzer.stop()
    wall = time.monotonic() - started
    acc = fuzzer.accounting
    # A document without a summary is no report: the world died before writing one.
    report = parse_team_report(doc) if doc.get("summary") else None
    rt = None if report is None else report.runtime
    counted = _per_process(rt, "dropped")
    replays = _per_process(rt, "replayed_by_stream")
    names = ["world", *(f"agent{i}" for i in range(1, sc.robots + 1))]
    rows = []
    exact = True
    for name in names:
        want = {k: v for k, v in acc.expected.get(name, Counter()).items() if v}
        got = {k: int(v) for k, v in counted.get(name, {}).items() if v}
        # Replays stream by stream too: a legitimate message taken for a replay names its stream.
        want_replays = {k: v for k, v in acc.expected_replays.get(name, Counter()).items() if v}
        got_replays = {k: int(v) for k, v in replays.get(name, {}).items() if v}
        match = name in counted and want == got and want_replays == got_replays
        exact &= match
        rows.append(
            {
                "receiver": name,
                "exit_code": launcher.procs[name].returncode if name in launcher.procs else None,
                "fuzz_received": sum(want.values()),
                "drops_counted": sum(got.values()),
                "match": match,
                "fuzz_received_by_topic": dict(sorted(acc.expected_by_topic.get(name, {}).items())),
                "expected_by_reason": dict(sorted(want.items())),
                "counted_by_reason": dict(sorted(got.items())),
                "expected_replays_by_stream": dict(sorted(want_replays.items())),
                "counted_replays_by_stream": dict(sorted(got_replays.items())),
            }
        )
    codes = {name: p.returncode for name, p in launcher.procs.items()}
    summary = doc.get("summary", {})
    crashes = sum(1 for c in codes.values() if c != 0)
    ok = bool(
        fuzzer.error is None
        and crashes == 0
        and exact
        and acc.sent >= messages
        and summary.get("collisions") == 0
    )
    return {
        "scenario": sc.name,
        "clock": "lockstep",
        "seed": seed,
        "messages_requested": messages,
        "messages_sent": acc.sent,
        "frames_fuzzed": fuzzer.frames_fuzzed,
        "first_fuzzed_frame": fuzzer.first_frame,
        "last_fuzzed_frame": fuzzer.last_fuzzed_frame,
        "world_frames": None if rt is None else rt.world.frames,
        "lockstep_timeouts": None if rt is None else rt.world.lockstep_timeouts,
        "wall_s": wall,
        # Margin between our last burst and the world's final report (which freezes its
        # counters): it must be positive, or the last messages arrived too late to be counted.
        "last_burst_before_world_report_s": _margin(work / "report.json", fuzzer.last_burst_wall),
        "sent_by_generator": dict(sorted(acc.sent_by_generator.items())),
        "sent_by_topic": dict(sorted(acc.sent_by_topic.items())),
        "rows": rows,
        "exit_codes": codes,
        "crashes": crashes,
        "accounting_exact": exact,
        "collisions": summary.get("collisions"),
        "near_misses": summary.get("near_misses"),
        "converged": summary.get("converged"),
        "max_final_shape_error_m": summary.get("max_final_shape_error_m"),
        "fuzzer_error": None if fuzzer.error is None else repr(fuzzer.error),
        "workdir": str(work),
        "ok": ok,
    }


def bench_fuzz_cli(opts: Any) -> dict[str, Any]:
    """``zform bench fuzz``: 100 000 malformed messages at Study 1 (lockstep)."""
    result = run_fuzz("square-to-line", messages=100_000, seed=0)
    # BENCHMARKS.md gets one row per receiver; nested dicts become compact text.
    rows = [
        {
            "receiver": r["receiver"],
            "exit_code": r["exit_code"],
            "fuzz_received": r["fuzz_received"],
            "drops_counted": r["drops_counted"],
            "match": r["match"],
            "by_reason": ", ".join(f"{k} {v}" for k, v in r["counted_by_reason"].items()),
            "replays_by_stream": ", ".join(
                f"{k} {v}" for k, v in r["counted_replays_by_stream"].items()
            ),
        }
        for r in result["rows"]
    ]
    keep = (
        "messages_sent",
        "frames_fuzzed",
        "lockstep_timeouts",
        "wall_s",
        "crashes",
        "accounting_exact",
        "collisions",
        "converged",
        "ok",
    )
    return {"rows": rows, **{k: result[k] for k in keep}}
