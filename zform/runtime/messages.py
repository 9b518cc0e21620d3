"""The wire schema of zform: msgpack maps, versioned and validated on decode.

Encoding
--------
Every message is a msgpack map with string keys. Two fields are always present:
``"v"`` (schema version, currently :data:`VERSION` = 1) and ``"t"`` (the message
type: ``"plan"``, ``"mocap"``, ``"command"``, ``"world_status"``, ``"ack"``,
``"telemetry"``, ``"mocap_frame"``).
Arrays are packed as (nested) msgpack arrays of float64: a ``(3,)`` vector is a
list of 3 floats and the ``(4, p+1)`` coefficient matrix is a list of 4 lists of
``p+1`` floats. Lists are language-neutral and cost 9 bytes per float, which is
small for these messages (a plan with p = 10 is under 1 kB).

The mocap frame (``"mocap_frame"``, every robot's pose at once, for monitors) carries a
team's arrays instead as packed binary: a msgpack bin of little-endian float64, row-major,
whose length must match the robot count. One bin is read with ``np.frombuffer``, however
many robots it holds, where a list costs a Python object per float.

Validation rules (deliberate choices)
-------------------------------------
- A float field or array element is a msgpack float or int (our encoder always
  writes float64, but many msgpack encoders write a whole-number real as an int);
  it decodes as a Python float. A bool is never a number (``"bad_type"``), nor is
  a scalar where an array is expected or an array where a scalar is expected.
- An int field must be a msgpack int; ``bool`` is rejected (``"bad_type"``)
  although Python treats it as an int. A bool field must be a msgpack bool.
- Floats must be finite (``"not_finite"``), arrays must have the documented
  shape (``"bad_shape"``), values must be in range (``"bad_value"``).
- Unknown fields are ignored, so that a v1 sender may add optional fields
  without breaking v1 receivers; a breaking change bumps ``"v"``.
- The payload size is checked before unpacking (``"too_large"``) and the
  unpacker is limited with msgpack's ``max_*_len`` options.
- A message that names a robot is checked against the id in its key
  (``"sender_mismatch"``), so a process cannot speak for another robot.

:func:`encode` runs the same validation before packing, so zform never sends a
message it would reject.

Every failure raises :class:`~zform.errors.InvalidMessage` whose ``reason`` is
one of :data:`REASONS`; receivers count it in a :class:`DropCounter`.
This module is pure (no Zenoh, no clock).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from collections.abc import Callable, Container, Mapping
from dataclasses import dataclass, field
from itertools import pairwise, repeat
from typing import Annotated, Any, Final, Literal, TypeVar

import msgpack
import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidMessage

_log = logging.getLogger(__name__)

VERSION: Final = 1
"""Schema version written to and required in field ``"v"``."""

REASONS: Final = (
    "not_msgpack",
    "not_a_map",
    "bad_version",
    "missing_field",
    "bad_type",
    "bad_shape",
    "not_finite",
    "too_large",
    "sender_mismatch",
    "bad_value",
)
"""Reasons a decoder raises (also the names of the drop counters)."""

REPLAYED: Final = "replayed"
"""Drop reason counted by :class:`SequenceFilter`."""

FUTURE_STAMP: Final = "future_stamp"
"""Drop reason of a plan stamped later than the receiver's clock allows (:class:`PlanFilter`)."""
STALE_STAMP: Final = "stale_stamp"
"""Drop reason of a plan stamped too far in the past to say anything about now."""
IMPOSSIBLE_JUMP: Final = "impossible_jump"
"""Drop reason of a plan that puts its sender farther from its previous plan than it can fly."""

BAD_KEY: Final = "bad_key"
"""Drop reason of a message whose key does not parse (``keys.parse_robot_id`` failed)."""

UNKNOWN_ROBOT: Final = "unknown_robot"
"""Drop reason of a message whose key names a robot that is not in the team."""

OWN_KEY: Final = "own_key"
"""Drop reason of a message on a receiver's own key that the receiver did not send (spoofing)."""

DECODER_ERROR: Final = "decoder_error"
"""Drop reason of a payload on which a decoder raised something other than InvalidMessage
(a bug in this module; counted so that hostile input never stops a receiving loop)."""

MIN_ORDER: Final = 1
MAX_ORDER: Final = 16
"""Allowed polynomial order p of a plan (coefficients have p + 1 columns)."""

QUATERNION_NORM_TOL: Final = 1e-3
"""Allowed deviation of an attitude quaternion's norm from 1."""

MAX_THRUST_N: Final = 1000.0
"""Upper bound on a commanded collective thrust, N (far above any small multirotor)."""

MAX_HOLD_LEVEL: Final = 8
"""Largest safety hold level on the wire (zform.team.agent_core.MAX_HOLD_HOPS is lower)."""
MAX_SLOT: Final = 1 << 20
"""Slot indices must be below this (and >= -1)."""

MAX_INT: Final = 2**63 - 1
"""Integer fields must fit an int64."""

MAX_ROBOT_ID: Final = 2**31 - 1
"""Largest robot id (same bound as the keys)."""

MAX_LIST_LEN: Final = 16384
"""Longest list (e.g. robots alive) a world status may carry."""

MAX_FRAME_ROBOTS: Final = 4096
"""Most robots one mocap frame may carry."""

MAX_PAYLOAD_BYTES: Final = {
    "plan": 4096,
    "mocap": 1024,
    "command": 1024,
    "ack": 256,
    "world_status": 16 * MAX_LIST_LEN + 1024,
    "telemetry": 8 * MAX_LIST_LEN + 256,
    "mocap_frame": 72 * MAX_FRAME_ROBOTS + 256,
}
"""Largest accepted payload per message type, bytes (checked before unpacking)."""

ROLES: Final = ("leader", "follower", "virtual-leader")
"""Roles a plan's sender may have."""

CLOCKS: Final = ("realtime", "lockstep")
"""Clock modes of the world."""

TRADE_PHASES: Final = 4
"""Trade handshake phases are 0 .. TRADE_PHASES - 1."""

Float64Array = NDArray[np.float64]


# ----------------------------------------------------------------------------- helpers


def _frozen_array(value: ArrayLike, shape: tuple[int | None, ...], name: str) -> Float64Array:
    """A read-only float64 copy of ``value``; raises InvalidMessage on a bad shape.

    An array that is already float64, read-only and owns its data (what most decoders build)
    is kept as it is: nobody else holds a writeable view of it.
    """
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.base is None  # owns its data
        and not value.flags.writeable
    ):
        array = value
    else:
        array = np.array(value, dtype=np.float64, copy=True)
        array.setflags(write=False)
    got = array.shape
    # Every plan a robot hears is built here: the exact-shape test first, it is the cheap one.
    if got != shape and (
        len(got) != len(shape)
        or any(want is not None and g != want for g, want in zip(got, shape, strict=True))
    ):
        raise InvalidMessage("bad_shape", f"{name}: expected shape {shape}, got {got}")
    return array


def _field(d: Mapping[str, Any], name: str) -> Any:
    if name not in d:
        raise InvalidMessage("missing_field", name)
    return d[name]


def _int(d: Mapping[str, Any], name: str, lo: int = -MAX_INT, hi: int = MAX_INT) -> int:
    value = _field(d, name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidMessage("bad_type", f"{name}: expected int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise InvalidMessage("bad_value", f"{name}: {value} not in [{lo}, {hi}]")
    return value


def _real(value: Any) -> bool:
    """True for a number a float field accepts: a float or an int, never a bool."""
    return isinstance(value, float) or (isinstance(value, int) and not isinstance(value, bool))


def _float(d: Mapping[str, Any], name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    value = _field(d, name)
    if not _real(value):
        raise InvalidMessage("bad_type", f"{name}: expected float, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise InvalidMessage("not_finite", f"{name}: {value}")
    if not lo <= value <= hi:
        raise InvalidMessage("bad_value", f"{name}: {value} not in [{lo}, {hi}]")
    return value


def _bool(d: Mapping[str, Any], name: str) -> bool:
    value = _field(d, name)
    if not isinstance(value, bool):
        raise InvalidMessage("bad_type", f"{name}: expected bool, got {type(value).__name__}")
    return value


def _choice(d: Mapping[str, Any], name: str, allowed: tuple[str, ...]) -> str:
    value = _field(d, name)
    if not isinstance(value, str):
        raise InvalidMessage("bad_type", f"{name}: expected str, got {type(value).__name__}")
    if value not in allowed:
        raise InvalidMessage("bad_value", f"{name}: {value!r} not in {allowed}")
    return value


def _float_list(value: Any, name: str, length: int | None) -> list[float]:
    if not isinstance(value, list):
        raise InvalidMessage("bad_type", f"{name}: expected array, got {type(value).__name__}")
    if length is not None and len(value) != length:
        raise InvalidMessage("bad_shape", f"{name}: expected {length} elements, got {len(value)}")
    # The check runs in C (map, all); the loop below only finds the culprit for the message.
    if not all(map(isinstance, value, repeat(float))):
        for element in value:
            if not _real(element):
                raise InvalidMessage(
                    "bad_type", f"{name}: expected float elements, got {type(element).__name__}"
                )
        return [float(element) for element in value]
    return value


def _finite_floats(value: Any, name: str, length: int) -> list[float]:
    values = _float_list(value, name, length)
    # Checked on the floats: for a handful of values numpy's calls cost more than the test.
    if not all(map(math.isfinite, values)):
        raise InvalidMessage("not_finite", name)
    return values


def _vector(d: Mapping[str, Any], name: str, length: int) -> Float64Array:
    array = np.array(_finite_floats(_field(d, name), name, length), dtype=np.float64)
    array.setflags(write=False)
    return array


def _matrix(
    d: Mapping[str, Any], name: str, rows: int, min_cols: int, max_cols: int
) -> Float64Array:
    value = _field(d, name)
    if not isinstance(value, list):
        raise InvalidMessage("bad_type", f"{name}: expected array, got {type(value).__name__}")
    if len(value) != rows:
        raise InvalidMessage("bad_shape", f"{name}: expected {rows} rows, got {len(value)}")
    cols: int | None = None
    checked = []
    for index, row in enumerate(value):
        checked.append(_float_list(row, f"{name}[{index}]", cols))
        cols = len(checked[-1])
    assert cols is not None  # rows >= 1
    if not min_cols <= cols <= max_cols:
        raise InvalidMessage("bad_shape", f"{name}: {cols} columns not in [{min_cols}, {max_cols}]")
    array = np.array(checked, dtype=np.float64)
    if not np.isfinite(array).all():
        raise InvalidMessage("not_finite", name)
    array.setflags(write=False)
    return array


def _checked(cls: type[_M], **fields: Any) -> _M:
    """A message of fields its decoder has just checked (each array float64, read-only, of its
    shape, owning its data or a view of one read-only array the decoder made: what
    ``__post_init__`` would establish).

    Skips the frozen dataclass's ``__init__`` (one ``object.__setattr__`` per field) and the
    re-checks of ``__post_init__``, on every plan every agent, the world and the launcher hear,
    and again in every ``encode``, where they would repeat checks just made. Every field must
    be given.
    """
    message = object.__new__(cls)
    message.__dict__.update(fields)
    return message


def _int_list(d: Mapping[str, Any], name: str, lo: int, hi: int) -> list[int]:
    value = _field(d, name)
    if not isinstance(value, list):
        raise InvalidMessage("bad_type", f"{name}: expected array, got {type(value).__name__}")
    if len(value) > MAX_LIST_LEN:
        raise InvalidMessage("too_large", f"{name}: {len(value)} > {MAX_LIST_LEN} elements")
    for element in value:
        if isinstance(element, bool) or not isinstance(element, int):
            raise InvalidMessage(
                "bad_type", f"{name}: expected int elements, got {type(element).__name__}"
            )
        if not lo <= element <= hi:
            raise InvalidMessage("bad_value", f"{name}: element {element} not in [{lo}, {hi}]")
    return list(value)


def _unit_quaternion(d: Mapping[str, Any], name: str) -> Float64Array:
    q = _vector(d, name, 4)
    _check_unit(q.tolist(), name)
    return q


_UNIT_SQUARED: Final = ((1.0 - QUATERNION_NORM_TOL) ** 2, (1.0 + QUATERNION_NORM_TOL) ** 2)
"""Bounds of a unit quaternion's squared norm (its norm within QUATERNION_NORM_TOL of 1)."""


def _check_units(rows: Float64Array, name: str) -> None:
    """Raise InvalidMessage unless every row of the finite (k, 4) array is a unit quaternion
    (the test of :func:`_check_unit`, on all rows at once, on the squared norms)."""
    if not rows.size:
        return
    # On Python floats: for a team's few rows numpy's reductions cost more than the test.
    entries = rows.ravel().tolist()
    if max(entries) > 2.0 or min(entries) < -2.0:
        # Checked first so the squares below cannot overflow on huge entries.
        raise InvalidMessage("bad_value", f"{name}: entries of a unit quaternion exceed 1")
    row_entries = [iter(entries)] * 4
    squared = [w * w + x * x + y * y + z * z for w, x, y, z in zip(*row_entries, strict=True)]
    lo, hi = _UNIT_SQUARED
    if min(squared) < lo or max(squared) > hi:
        row = max(range(len(squared)), key=lambda i: abs(squared[i] - 1.0))
        raise InvalidMessage("bad_value", f"{name}[{row}]: norm is not 1")


def _check_finite(array: Float64Array, name: str) -> None:
    # One sum is cheaper than isfinite + all; a NaN or an infinity makes it non-finite, and
    # so may huge finite values (then the element test decides).
    if not math.isfinite(float(array.sum())) and not np.isfinite(array).all():
        raise InvalidMessage("not_finite", name)


def _packed(d: Mapping[str, Any], name: str, rows: int, cols: int) -> Float64Array:
    """A packed (rows, cols) float64 array: a bin of little-endian float64, finite, read-only."""
    value = _field(d, name)
    if not isinstance(value, bytes):
        raise InvalidMessage("bad_type", f"{name}: expected bin, got {type(value).__name__}")
    if len(value) != 8 * rows * cols:
        raise InvalidMessage(
            "bad_shape", f"{name}: {len(value)} bytes, expected {8 * rows * cols} for {rows} rows"
        )
    array = np.frombuffer(value, dtype="<f8")  # a read-only view of the immutable bytes
    array.shape = (rows, cols)
    _check_finite(array, name)
    return array.astype(np.float64, copy=False)


def _check_unit(values: list[float], name: str) -> None:
    """Raise InvalidMessage unless the 4 finite floats are a unit quaternion (to the tolerance)."""
    if max(map(abs, values)) > 2.0:
        # Checked first so the norm below cannot overflow on huge entries.
        raise InvalidMessage("bad_value", f"{name}: entries of a unit quaternion exceed 1")
    norm = math.sqrt(math.fsum(v * v for v in values))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise InvalidMessage("bad_value", f"{name}: norm {norm} is not 1")


def _check_sender(robot_id: int, key_id: int | None) -> None:
    if key_id is not None and robot_id != key_id:
        raise InvalidMessage("sender_mismatch", f"message robot_id {robot_id} != key id {key_id}")


def _unpack(payload: bytes, kind: str) -> dict[str, Any]:
    """Unpack and check the envelope (size, map, version, type) of a payload."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise InvalidMessage("not_msgpack", f"payload is a {type(payload).__name__}")
    limit = MAX_PAYLOAD_BYTES[kind]
    if len(payload) > limit:
        raise InvalidMessage("too_large", f"{len(payload)} bytes > {limit}")
    try:
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            use_list=True,
            # Nothing in the schema is longer than this; the limits bound the
            # unpacker's allocations before any validation runs.
            max_str_len=limit,
            max_bin_len=limit,
            max_array_len=MAX_LIST_LEN,
            max_map_len=64,
            max_ext_len=0,
        )
    except (ValueError, TypeError, OverflowError, msgpack.UnpackException) as exc:
        # ExtraData, FormatError, StackError, UnicodeDecodeError are ValueErrors.
        raise InvalidMessage("not_msgpack", f"{type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise InvalidMessage("not_a_map", f"top level is a {type(obj).__name__}")
    version = obj.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        if "v" not in obj:
            raise InvalidMessage("missing_field", "v")
        raise InvalidMessage("bad_type", f"v: expected int, got {type(version).__name__}")
    if version != VERSION:
        raise InvalidMessage("bad_version", f"v = {version}, expected {VERSION}")
    _choice(obj, "t", (kind,))
    return obj


def _list(array: Float64Array) -> Any:
    return array.tolist()


# ----------------------------------------------------------------------------- messages


@dataclass(frozen=True, eq=False)
class PlanMessage:
    """A robot's broadcast plan and state (40 Hz).

    Attributes
    ----------
    robot_id : sender id
    seq : sequence number, >= 0, increasing per sender
    t0 : local time origin of the polynomials, s (synchronised clock, A2; docs/model.md §5)
    horizon : planning horizon t_h, s, > 0
    coefficients : (4, p+1) array; monomial coefficients of x, y, z (m) and yaw (rad)
        in local time ``t - t0`` (s), lowest power first, 1 <= p <= 16
    position : (3,) array, m (the robot's state estimate)
    velocity : (3,) array, m/s
    yaw : rad
    slot : assigned goal slot, -1 while in transit
    shape_point : (4,) array; current shape vector v relative to the group reference, eq. (8)
    goal_point : (4,) array; goal shape vector w
    role : "leader", "follower" or "virtual-leader"
    trade_phase : trade handshake phase, 0..3
    trade_partner : partner robot id, -1 none
    trade_epoch : handshake epoch, >= 0
    trade_give : slot offered, -1 none
    trade_take : slot requested, -1 none
    hold : safety hold level: 0 none, 1 holding near a dead robot still in the air, k > 1
        holding because a holding robot (level k - 1) is near (zform.team.agent_core)
    mission : the highest operator mission change the sender holds (0: none;
        zform.team.mission), so that the team's agreement on the mission is visible
    """

    robot_id: int
    seq: int
    t0: float
    horizon: float
    coefficients: Float64Array
    position: Float64Array
    velocity: Float64Array
    yaw: float
    slot: int
    shape_point: Float64Array
    goal_point: Float64Array
    role: str
    trade_phase: int = 0
    trade_partner: int = -1
    trade_epoch: int = 0
    trade_give: int = -1
    trade_take: int = -1
    hold: int = 0
    mission: int = 0

    def __post_init__(self) -> None:
        _freeze(self, "coefficients", (4, None))
        _freeze(self, "position", (3,))
        _freeze(self, "velocity", (3,))
        _freeze(self, "shape_point", (4,))
        _freeze(self, "goal_point", (4,))

    @property
    def order(self) -> int:
        """Polynomial order p."""
        return int(self.coefficients.shape[1]) - 1


PLAN_FIELDS: Final[dict[str, tuple[Callable[..., Any], tuple[Any, ...]]]] = {
    "robot_id": (_int, (0, MAX_ROBOT_ID)),
    "seq": (_int, (0,)),
    "t0": (_float, ()),
    "horizon": (_float, (0.0,)),
    "coefficients": (_matrix, (4, MIN_ORDER + 1, MAX_ORDER + 1)),
    "position": (_vector, (3,)),
    "velocity": (_vector, (3,)),
    "yaw": (_float, ()),
    "slot": (_int, (-1, MAX_SLOT - 1)),
    "shape_point": (_vector, (4,)),
    "goal_point": (_vector, (4,)),
    "role": (_choice, (ROLES,)),
    "trade_phase": (_int, (0, TRADE_PHASES - 1)),
    "trade_partner": (_int, (-1, MAX_ROBOT_ID)),
    "trade_epoch": (_int, (0,)),
    "trade_give": (_int, (-1, MAX_SLOT - 1)),
    "trade_take": (_int, (-1, MAX_SLOT - 1)),
    "hold": (_int, (0, MAX_HOLD_LEVEL)),
    "mission": (_int, (0,)),
}
"""The plan's one field list: each field in wire order with its decoder's check and that
check's arguments (``check(body, name, *arguments)``).
:class:`PlanMessage` declares exactly these fields (a test holds them equal), its wire form
and its decoder follow from this table, and ``zform.runtime.wire`` maps every field that
:class:`~zform.team.broadcast.PlanBroadcast` shares with it by name."""
_PLAN_OPTIONAL: Final = {"hold": 0, "mission": 0}
"""Plan fields a sender may leave out, and the value they then take (older senders broadcast
no hold level, nor a mission version)."""
_PLAN_BODY_FIELDS: Final = tuple(
    (name, spec)
    for name, spec in PLAN_FIELDS.items()
    if name != "robot_id"  # checked first, against the key
)


@dataclass(frozen=True, eq=False)
class MocapMessage:
    """A motion-capture pose (world -> agent, 150 Hz).

    Attributes
    ----------
    robot_id : robot measured
    seq : sequence number, >= 0
    time : measurement time, s (synchronised clock)
    position : (3,) array, m
    attitude : (4,) array; unit quaternion [w, x, y, z]
    frame : mocap frame number, >= 0
    """

    robot_id: int
    seq: int
    time: float
    position: Float64Array
    attitude: Float64Array
    frame: int

    def __post_init__(self) -> None:
        _freeze(self, "position", (3,))
        _freeze(self, "attitude", (4,))


@dataclass(frozen=True, eq=False)
class CommandMessage:
    """A low-level command (agent -> world/vehicle, 50 Hz).

    Attributes
    ----------
    robot_id : commanded robot
    seq : sequence number, >= 0
    time : command time, s
    thrust_n : collective thrust, N, in [0, MAX_THRUST_N]
    attitude : (4,) array; desired unit quaternion [w, x, y, z]
    angular_velocity : (3,) array, rad/s (body frame feed-forward)
    frame : mocap frame this command answers, -1 none
    """

    robot_id: int
    seq: int
    time: float
    thrust_n: float
    attitude: Float64Array
    angular_velocity: Float64Array
    frame: int = -1

    def __post_init__(self) -> None:
        _freeze(self, "attitude", (4,))
        _freeze(self, "angular_velocity", (3,))


MOCAP_FIELDS: Final[dict[str, tuple[Callable[..., Any], tuple[Any, ...]]]] = {
    "robot_id": (_int, (0, MAX_ROBOT_ID)),
    "seq": (_int, (0,)),
    "time": (_float, ()),
    "position": (_vector, (3,)),
    "attitude": (_unit_quaternion, ()),
    "frame": (_int, (0,)),
}
"""The pose's field list, as :data:`PLAN_FIELDS` is the plan's."""
COMMAND_FIELDS: Final[dict[str, tuple[Callable[..., Any], tuple[Any, ...]]]] = {
    "robot_id": (_int, (0, MAX_ROBOT_ID)),
    "seq": (_int, (0,)),
    "time": (_float, ()),
    "thrust_n": (_float, (0.0, MAX_THRUST_N)),
    "attitude": (_unit_quaternion, ()),
    "angular_velocity": (_vector, (3,)),
    "frame": (_int, (-1,)),
}
"""The command's field list, as :data:`PLAN_FIELDS` is the plan's."""


@dataclass(frozen=True)
class WorldStatus:
    """The world's status.

    Attributes
    ----------
    time : simulation time, s
    frame : current mocap frame, >= 0
    clock : "realtime" or "lockstep"
    alive : ids of robots flying
    landed : ids of robots landed
    collisions : number of contacts so far (below the physical diameter; docs/model.md §9)
    near_misses : number of intrusions into d_r so far
    done : the run has ended
    unpiloted : ids of vehicles in the air without their agent (its commands stopped: the
        onboard failsafe flies them down), optional on the wire (absent: none)
    unpiloted_positions : (len(unpiloted), 3) m — their mocap positions at ``time``. The
        agents hold their shape near these obstacles (zform.team.agent_core); the last
        position a dead robot broadcast goes stale as it descends.
    """

    time: float
    frame: int
    clock: str
    alive: tuple[int, ...]
    landed: tuple[int, ...]
    collisions: int
    near_misses: int
    done: bool
    unpiloted: tuple[int, ...] = ()
    unpiloted_positions: Float64Array = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "alive", tuple(self.alive))
        object.__setattr__(self, "landed", tuple(self.landed))
        object.__setattr__(self, "unpiloted", tuple(self.unpiloted))
        _freeze(self, "unpiloted_positions", (len(self.unpiloted), 3))


@dataclass(frozen=True)
class AckMessage:
    """A lockstep clock answer: ``robot_id`` has processed mocap ``frame``."""

    robot_id: int
    frame: int


@dataclass(frozen=True)
class TelemetryMessage:
    """What an agent reports about itself for monitors and recordings (10 Hz).

    Attributes
    ----------
    robot_id : reporting robot
    seq : sequence number, >= 0
    time : team time of the report, s
    heard : ids of the senders whose plans it planned with at ``time`` (0: the virtual
        leader), ascending, without itself
    """

    robot_id: int
    seq: int
    time: float
    heard: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "heard", tuple(int(k) for k in self.heard))


@dataclass(frozen=True, eq=False)
class MocapFrameMessage:
    """Every robot's pose in one mocap frame (world -> monitors, 150 Hz).

    The agents hear their own :class:`MocapMessage`; a monitor that records the whole team
    hears this one message per frame instead of one per robot.

    Attributes
    ----------
    seq : sequence number, >= 0
    time : measurement time, s (synchronised clock)
    frame : mocap frame number, >= 0
    robot_ids : (k,) ids of the robots measured, ascending, each >= 1
    positions : (k, 3) array, m
    attitudes : (k, 4) array; unit quaternions [w, x, y, z]
    """

    seq: int
    time: float
    frame: int
    robot_ids: tuple[int, ...]
    positions: Float64Array
    attitudes: Float64Array

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot_ids", tuple(int(k) for k in self.robot_ids))
        k = len(self.robot_ids)
        _freeze(self, "positions", (k, 3))
        _freeze(self, "attitudes", (k, 4))


Message = (
    PlanMessage
    | MocapMessage
    | CommandMessage
    | WorldStatus
    | AckMessage
    | TelemetryMessage
    | MocapFrameMessage
)


def _freeze(obj: object, name: str, shape: tuple[int | None, ...]) -> None:
    object.__setattr__(obj, name, _frozen_array(getattr(obj, name), shape, name))


# ----------------------------------------------------------------------------- to dicts


def _plan_dict(m: PlanMessage) -> dict[str, Any]:
    # Written out, in PLAN_FIELDS' order (a test holds them equal): arrays as nested lists,
    # floats as Python's.
    return {
        "robot_id": m.robot_id,
        "seq": m.seq,
        "t0": float(m.t0),
        "horizon": float(m.horizon),
        "coefficients": m.coefficients.tolist(),
        "position": m.position.tolist(),
        "velocity": m.velocity.tolist(),
        "yaw": float(m.yaw),
        "slot": m.slot,
        "shape_point": m.shape_point.tolist(),
        "goal_point": m.goal_point.tolist(),
        "role": m.role,
        "trade_phase": m.trade_phase,
        "trade_partner": m.trade_partner,
        "trade_epoch": m.trade_epoch,
        "trade_give": m.trade_give,
        "trade_take": m.trade_take,
        "hold": m.hold,
        "mission": m.mission,
    }


def _mocap_dict(m: MocapMessage) -> dict[str, Any]:
    return {
        "robot_id": m.robot_id,
        "seq": m.seq,
        "time": float(m.time),
        "position": _list(m.position),
        "attitude": _list(m.attitude),
        "frame": m.frame,
    }


def _command_dict(m: CommandMessage) -> dict[str, Any]:
    return {
        "robot_id": m.robot_id,
        "seq": m.seq,
        "time": float(m.time),
        "thrust_n": float(m.thrust_n),
        "attitude": _list(m.attitude),
        "angular_velocity": _list(m.angular_velocity),
        "frame": m.frame,
    }


def _status_dict(m: WorldStatus) -> dict[str, Any]:
    return {
        "time": float(m.time),
        "frame": m.frame,
        "clock": m.clock,
        "alive": list(m.alive),
        "landed": list(m.landed),
        "collisions": m.collisions,
        "near_misses": m.near_misses,
        "done": m.done,
        "unpiloted": list(m.unpiloted),
        "unpiloted_positions": [_list(p) for p in m.unpiloted_positions],
    }


def _ack_dict(m: AckMessage) -> dict[str, Any]:
    return {"robot_id": m.robot_id, "frame": m.frame}


def _mocap_frame_dict(m: MocapFrameMessage) -> dict[str, Any]:
    return {
        "seq": m.seq,
        "time": float(m.time),
        "frame": m.frame,
        "robot_ids": list(m.robot_ids),
        "positions": _packed_bytes(m.positions),
        "attitudes": _packed_bytes(m.attitudes),
    }


def _packed_bytes(array: Float64Array) -> bytes:
    return np.ascontiguousarray(array, dtype="<f8").tobytes()


def _telemetry_dict(m: TelemetryMessage) -> dict[str, Any]:
    return {"robot_id": m.robot_id, "seq": m.seq, "time": float(m.time), "heard": list(m.heard)}


# ----------------------------------------------------------------------------- from dicts


def _plan_from(d: Mapping[str, Any], key_id: int | None) -> PlanMessage:
    # The sender first: a message on another robot's key is refused as such.
    robot_id = _int(d, "robot_id", 0, MAX_ROBOT_ID)
    _check_sender(robot_id, key_id)
    for name, default in _PLAN_OPTIONAL.items():
        if name not in d:
            d = {**d, name: default}
    fields: dict[str, Any] = {"robot_id": robot_id}
    for name, (check, arguments) in _PLAN_BODY_FIELDS:
        fields[name] = check(d, name, *arguments)
    return _checked(PlanMessage, **fields)


def _check_horizon(m: PlanMessage) -> PlanMessage:
    # A zero horizon describes no trajectory; _float only enforces >= 0.
    if not m.horizon > 0.0:
        raise InvalidMessage("bad_value", f"horizon: {m.horizon} must be > 0")
    return m


def _from_table(
    cls: type[_M],
    table: Mapping[str, tuple[Callable[..., Any], tuple[Any, ...]]],
    d: Mapping[str, Any],
    key_id: int | None,
) -> _M:
    """The message of a body checked field by field in ``table``'s order, the sender first
    (a message on another robot's key is refused as such)."""
    robot_id = _int(d, "robot_id", 0, MAX_ROBOT_ID)
    _check_sender(robot_id, key_id)
    fields: dict[str, Any] = {"robot_id": robot_id}
    for name, (check, arguments) in table.items():
        if name != "robot_id":
            fields[name] = check(d, name, *arguments)
    return _checked(cls, **fields)


def _mocap_from(d: Mapping[str, Any], key_id: int | None) -> MocapMessage:
    return _from_table(MocapMessage, MOCAP_FIELDS, d, key_id)


def _command_from(d: Mapping[str, Any], key_id: int | None) -> CommandMessage:
    return _from_table(CommandMessage, COMMAND_FIELDS, d, key_id)


def _status_from(d: Mapping[str, Any], key_id: int | None) -> WorldStatus:
    del key_id  # the status key names no robot
    return WorldStatus(
        time=_float(d, "time"),
        frame=_int(d, "frame", 0),
        clock=_choice(d, "clock", CLOCKS),
        alive=tuple(_int_list(d, "alive", 0, MAX_ROBOT_ID)),
        landed=tuple(_int_list(d, "landed", 0, MAX_ROBOT_ID)),
        collisions=_int(d, "collisions", 0),
        near_misses=_int(d, "near_misses", 0),
        done=_bool(d, "done"),
        **_unpiloted(d),
    )


def _unpiloted(d: Mapping[str, Any]) -> dict[str, Any]:
    """The optional ``unpiloted`` ids and their positions (a v1 field added later)."""
    if "unpiloted" not in d and "unpiloted_positions" not in d:
        return {}
    ids = _int_list(d, "unpiloted", 1, MAX_ROBOT_ID)
    if len(set(ids)) != len(ids):
        raise InvalidMessage("bad_value", "unpiloted: repeated id")
    if not ids:
        if _field(d, "unpiloted_positions") != []:
            raise InvalidMessage("bad_shape", "unpiloted_positions: expected 0 rows")
        return {"unpiloted": (), "unpiloted_positions": np.zeros((0, 3))}
    positions = _matrix(d, "unpiloted_positions", len(ids), 3, 3)
    return {"unpiloted": tuple(ids), "unpiloted_positions": positions}


def _ack_from(d: Mapping[str, Any], key_id: int | None) -> AckMessage:
    robot_id = _int(d, "robot_id", 0, MAX_ROBOT_ID)
    _check_sender(robot_id, key_id)
    return AckMessage(robot_id=robot_id, frame=_int(d, "frame", 0))


def _telemetry_from(d: Mapping[str, Any], key_id: int | None) -> TelemetryMessage:
    robot_id = _int(d, "robot_id", 1, MAX_ROBOT_ID)
    _check_sender(robot_id, key_id)
    heard = _int_list(d, "heard", 0, MAX_ROBOT_ID)
    if heard != sorted(set(heard)) or robot_id in heard:
        raise InvalidMessage("bad_value", "heard: ids must ascend, once each, without the sender")
    return TelemetryMessage(
        robot_id=robot_id, seq=_int(d, "seq", 0), time=_float(d, "time"), heard=tuple(heard)
    )


def _frame_ids(d: Mapping[str, Any]) -> list[int]:
    ids = _int_list(d, "robot_ids", 1, MAX_ROBOT_ID)
    if len(ids) > MAX_FRAME_ROBOTS:
        raise InvalidMessage("too_large", f"robot_ids: {len(ids)} > {MAX_FRAME_ROBOTS} robots")
    if any(a >= b for a, b in pairwise(ids)):
        raise InvalidMessage("bad_value", "robot_ids: ids must ascend, once each")
    return ids


def _mocap_frame_from(d: Mapping[str, Any], key_id: int | None) -> MocapFrameMessage:
    ids = _frame_ids(d)
    k = len(ids)
    attitudes = _packed(d, "attitudes", k, 4)
    _check_units(attitudes, "attitudes")
    return _checked(
        MocapFrameMessage,
        seq=_int(d, "seq", 0),
        time=_float(d, "time"),
        frame=_int(d, "frame", 0),
        robot_ids=tuple(ids),
        positions=_packed(d, "positions", k, 3),
        attitudes=attitudes,
    )


# ----------------------------------------------------------------------------- fast paths
# The decoders above check field by field, one call each, to name the reason a message is
# refused. A valid plan, pose or command (nearly every message a robot hears, hundreds a
# second) is decoded here instead by msgspec against a type built from its field table
# (PLAN_FIELDS, MOCAP_FIELDS, COMMAND_FIELDS): one pass in C over the bytes that checks every
# field's type, range and shape as the checked decoder does, without building a dict; never
# more lenient. Anything this does not accept as plainly valid (None) goes through the
# field-by-field decoder, which then accepts it or names its reason.

_DOUBLE_MAX: Final = float(np.finfo(np.float64).max)
_FiniteFloat = Annotated[float, msgspec.Meta(ge=-_DOUBLE_MAX, le=_DOUBLE_MAX)]
"""A finite number (msgspec's float also takes a msgpack int, as :func:`_real` does; the
bounds refuse NaN and the infinities)."""


def _wire_type(check: Callable[..., Any], arguments: tuple[Any, ...]) -> Any:
    """The msgspec type that accepts what ``check(body, name, *arguments)`` accepts."""
    if check is _int:
        lo = arguments[0] if arguments else -MAX_INT
        hi = arguments[1] if len(arguments) > 1 else MAX_INT
        return Annotated[int, msgspec.Meta(ge=lo, le=hi)]
    if check is _float:
        lo = max(arguments[0], -_DOUBLE_MAX) if arguments else -_DOUBLE_MAX
        hi = min(arguments[1], _DOUBLE_MAX) if len(arguments) > 1 else _DOUBLE_MAX
        return Annotated[float, msgspec.Meta(ge=lo, le=hi)]
    if check is _vector or check is _unit_quaternion:
        # The unit norm of a quaternion is checked after decoding (_is_unit).
        (length,) = arguments or (4,)
        return Annotated[list[_FiniteFloat], msgspec.Meta(min_length=length, max_length=length)]
    if check is _matrix:
        rows, min_cols, max_cols = arguments
        row = Annotated[list[_FiniteFloat], msgspec.Meta(min_length=min_cols, max_length=max_cols)]
        return Annotated[list[row], msgspec.Meta(min_length=rows, max_length=rows)]
    if check is _choice:
        (allowed,) = arguments
        return Literal[allowed]
    raise TypeError(f"no wire type for {check.__name__}")


def _wire_decoder(
    kind: str,
    table: Mapping[str, tuple[Callable[..., Any], tuple[Any, ...]]],
    optional: Mapping[str, Any],
) -> msgspec.msgpack.Decoder[Any]:
    """msgspec's decoder of a ``kind`` payload whose body is ``table`` (fields in wire order,
    ``optional`` ones with their default)."""
    wire = msgspec.defstruct(
        f"_{kind}_wire",
        [
            ("v", Literal[VERSION]),
            ("t", Literal[kind]),
            *(
                (name, _wire_type(check, arguments), optional[name])
                if name in optional
                else (name, _wire_type(check, arguments))
                for name, (check, arguments) in table.items()
            ),
        ],
        # A field the type does not know goes to the checked decoder, which unpacks it under
        # the unpacker's limits (msgspec would skip it unread).
        forbid_unknown_fields=True,
    )
    return msgspec.msgpack.Decoder(wire)


_PLAN_DECODER: Final = _wire_decoder("plan", PLAN_FIELDS, _PLAN_OPTIONAL)
_MOCAP_DECODER: Final = _wire_decoder("mocap", MOCAP_FIELDS, {})
_COMMAND_DECODER: Final = _wire_decoder("command", COMMAND_FIELDS, {})
_ENCODER: Final = msgspec.msgpack.Encoder()
_MAX_MAP_LEN: Final = 64
"""Most entries of a message's map (the unpacker's ``max_map_len``)."""


def _map_len(payload: bytes | bytearray | memoryview) -> int | None:
    """The entry count of the msgpack map the payload starts with, or None if it does not
    start with a fixmap or a map16 header."""
    head = payload[0] if len(payload) else 0
    if 0x80 <= head <= 0x8F:
        return head & 0x0F
    if head == 0xDE and len(payload) >= 3:
        return (payload[1] << 8) | payload[2]
    return None


def _read(
    decoder: msgspec.msgpack.Decoder[Any],
    payload: bytes | bytearray | memoryview,
    key_id: int | None,
) -> Any:
    """The typed decoder's reading of a payload (the checks of its field table and of
    :func:`_unpack`, the sender against ``key_id``), else None."""
    entries = _map_len(payload)
    if entries is None or entries > _MAX_MAP_LEN:
        return None  # a map with repeated keys can be longer than the unpacker allows
    try:
        w: Any = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    if key_id is not None and w.robot_id != key_id:
        return None
    return w


def _float_buffer(values: list[float]) -> Float64Array:
    """One read-only array of a message's floats, on the immutable bytes a struct packs them
    into in C (one copy, where np.array or array.array take two passes): the message's arrays
    are views of it."""
    return np.frombuffer(_float_packer(len(values)).pack(*values), dtype=np.float64)


def _float_packer(n: int) -> struct.Struct:
    """The packer of ``n`` native doubles (kept for the lengths a sender can pick: bounded)."""
    packer = _FLOAT_PACKERS.get(n)
    if packer is None:
        packer = struct.Struct(f"={n}d")
        if len(_FLOAT_PACKERS) < _FLOAT_PACKERS_KEPT:
            _FLOAT_PACKERS[n] = packer
    return packer


_FLOAT_PACKERS: dict[int, struct.Struct] = {}
_FLOAT_PACKERS_KEPT: Final = 64


def _is_unit(quaternion: list[float]) -> bool:
    try:
        _check_unit(quaternion, "attitude")
    except InvalidMessage:
        return False
    return True


def _typed_plan_fields(payload: bytes | bytearray | memoryview, key_id: int | None) -> Any:
    """The typed decoder's reading of a plainly valid plan payload (every check of
    :data:`PLAN_FIELDS`, :func:`_unpack` and :func:`_check_horizon`), else None."""
    w = _read(_PLAN_DECODER, payload, key_id)
    if w is None:
        return None
    rows = w.coefficients
    cols = len(rows[0])
    if not w.horizon > 0.0 or len(rows[1]) != cols or len(rows[2]) != cols or len(rows[3]) != cols:
        return None
    return w


def _typed_plan(payload: bytes | bytearray | memoryview, key_id: int | None) -> PlanMessage | None:
    """A plainly valid plan payload as a message (:func:`_typed_plan_fields`), else None: the
    checked decoder then accepts it or names its reason."""
    w = _typed_plan_fields(payload, key_id)
    if w is None:
        return None
    rows = w.coefficients
    cols = len(rows[0])
    n = 4 * cols
    # _float_buffer's array, packed from the fields without a list in between.
    packed = _float_packer(n + 14).pack(
        *rows[0], *rows[1], *rows[2], *rows[3], *w.position, *w.velocity, *w.shape_point,
        *w.goal_point,
    )  # fmt: skip
    flat = np.frombuffer(packed, dtype=np.float64)
    message = object.__new__(PlanMessage)
    # What _checked does, with the fields written out (a dict display costs less than keywords).
    message.__dict__.update(
        {
            "robot_id": w.robot_id,
            "seq": w.seq,
            "t0": w.t0,
            "horizon": w.horizon,
            "coefficients": flat[:n].reshape(4, cols),
            "position": flat[n : n + 3],
            "velocity": flat[n + 3 : n + 6],
            "yaw": w.yaw,
            "slot": w.slot,
            "shape_point": flat[n + 6 : n + 10],
            "goal_point": flat[n + 10 : n + 14],
            "role": w.role,
            "trade_phase": w.trade_phase,
            "trade_partner": w.trade_partner,
            "trade_epoch": w.trade_epoch,
            "trade_give": w.trade_give,
            "trade_take": w.trade_take,
            "hold": w.hold,
            "mission": w.mission,
        }
    )
    return message


def _typed_mocap_fields(payload: bytes | bytearray | memoryview, key_id: int | None) -> Any:
    """The typed decoder's reading of a plainly valid pose payload (:data:`MOCAP_FIELDS`),
    else None."""
    w = _read(_MOCAP_DECODER, payload, key_id)
    return w if w is not None and _is_unit(w.attitude) else None


def _typed_mocap(payload: bytes | bytearray | memoryview, key_id: int | None) -> Any:
    """A plainly valid pose payload as a message, else None (see :func:`_typed_plan`)."""
    w = _typed_mocap_fields(payload, key_id)
    if w is None:
        return None
    flat = _float_buffer([*w.position, *w.attitude])
    message = object.__new__(MocapMessage)
    message.__dict__.update(
        {
            "robot_id": w.robot_id,
            "seq": w.seq,
            "time": w.time,
            "position": flat[:3],
            "attitude": flat[3:],
            "frame": w.frame,
        }
    )
    return message


def _typed_command_fields(payload: bytes | bytearray | memoryview, key_id: int | None) -> Any:
    """The typed decoder's reading of a plainly valid command payload
    (:data:`COMMAND_FIELDS`), else None."""
    w = _read(_COMMAND_DECODER, payload, key_id)
    return w if w is not None and _is_unit(w.attitude) else None


def _typed_command(payload: bytes | bytearray | memoryview, key_id: int | None) -> Any:
    """A plainly valid command payload as a message, else None (see :func:`_typed_plan`)."""
    w = _typed_command_fields(payload, key_id)
    if w is None:
        return None
    flat = _float_buffer([*w.attitude, *w.angular_velocity])
    message = object.__new__(CommandMessage)
    message.__dict__.update(
        {
            "robot_id": w.robot_id,
            "seq": w.seq,
            "time": w.time,
            "thrust_n": w.thrust_n,
            "attitude": flat[:4],
            "angular_velocity": flat[4:],
            "frame": w.frame,
        }
    )
    return message


_TYPED: Final[dict[str, Callable[[bytes, int | None], Any]]] = {
    "plan": _typed_plan,
    "mocap": _typed_mocap,
    "command": _typed_command,
}
"""The message types decoded by msgspec from their bytes (see above)."""
_TYPED_CHECK: Final[dict[str, Callable[[bytes, int | None], Any]]] = {
    "plan": _typed_plan_fields,
    "mocap": _typed_mocap_fields,
    "command": _typed_command_fields,
}
"""Their checks alone, without building the message (what :func:`encode` needs)."""


_M = TypeVar("_M")


def _type_name(msg: object) -> str:
    if isinstance(msg, PlanMessage):
        return "plan"
    if isinstance(msg, MocapMessage):
        return "mocap"
    if isinstance(msg, CommandMessage):
        return "command"
    if isinstance(msg, WorldStatus):
        return "world_status"
    if isinstance(msg, AckMessage):
        return "ack"
    if isinstance(msg, TelemetryMessage):
        return "telemetry"
    if isinstance(msg, MocapFrameMessage):
        return "mocap_frame"
    raise TypeError(f"not a zform message: {type(msg).__name__}")


def _to_dict(msg: Message) -> dict[str, Any]:
    if isinstance(msg, PlanMessage):
        return _plan_dict(msg)
    if isinstance(msg, MocapMessage):
        return _mocap_dict(msg)
    if isinstance(msg, CommandMessage):
        return _command_dict(msg)
    if isinstance(msg, WorldStatus):
        return _status_dict(msg)
    if isinstance(msg, TelemetryMessage):
        return _telemetry_dict(msg)
    if isinstance(msg, MocapFrameMessage):
        return _mocap_frame_dict(msg)
    return _ack_dict(msg)


_FROM: Final[dict[str, Callable[[Mapping[str, Any], int | None], Any]]] = {
    "plan": lambda d, k: _check_horizon(_plan_from(d, k)),
    "mocap": _mocap_from,
    "command": _command_from,
    "world_status": _status_from,
    "ack": _ack_from,
    "telemetry": _telemetry_from,
    "mocap_frame": _mocap_frame_from,
}


def encode(msg: Message) -> bytes:
    """Validate and pack a message.

    Raises
    ------
    InvalidMessage
        If the message would be rejected by its decoder (same reasons), so a bad
        message is caught at the sender.
    TypeError
        If ``msg`` is not a zform message.
    """
    kind = _type_name(msg)
    return _pack_checked(kind, _to_dict(msg))


def _pack_checked(kind: str, body: dict[str, Any]) -> bytes:
    """A message body packed, after the checks its decoder would run: a message we would drop
    is never sent. A type that msgspec reads is packed first and read back by its typed
    decoder; whatever that refuses, and every other type, goes through the field-by-field
    decoder, which names the reason."""
    envelope = {"v": VERSION, "t": kind, **body}
    typed = _TYPED_CHECK.get(kind)
    payload = b""
    if typed is not None:
        try:
            payload = _ENCODER.encode(envelope)
        except (TypeError, OverflowError):
            payload = b""  # a value msgpack has no form for: the checks below name it
    if typed is None or typed(payload, None) is None:
        _FROM[kind](body, None)
        payload = msgpack.packb(envelope, use_bin_type=True)
    if len(payload) > MAX_PAYLOAD_BYTES[kind]:
        raise InvalidMessage("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES[kind]}")
    return payload


def encode_mocap(
    robot_id: int, seq: int, time: float, position: list[float], attitude: list[float], frame: int
) -> bytes:
    """``encode(MocapMessage(...))`` without building the message: the same checks, the same
    bytes.

    Why: the world encodes one pose per robot per frame (150 Hz each), and a frozen dataclass
    per pose would cost more than packing and checking it. ``position`` and ``attitude`` are
    lists of floats (``tolist()``).

    Raises
    ------
    InvalidMessage
        For the values :func:`decode_mocap` would reject (type, range, not finite, not a unit
        quaternion).
    """
    body = {
        "robot_id": robot_id,
        "seq": seq,
        "time": time,
        "position": position,
        "attitude": attitude,
        "frame": frame,
    }
    return _pack_checked("mocap", body)


def encode_mocap_frame(
    seq: int,
    time: float,
    frame: int,
    robot_ids: list[int],
    positions: Float64Array,
    attitudes: Float64Array,
) -> bytes:
    """``encode(MocapFrameMessage(...))`` without building the message: the same checks, the
    same bytes. ``positions`` (k, 3) and ``attitudes`` (k, 4) are float64 arrays.

    Why: the world sends one every mocap frame; the checks run on its arrays as they are
    rather than on the bytes unpacked again.

    Raises
    ------
    InvalidMessage
        For the values :func:`decode_mocap_frame` would reject.
    """
    body: dict[str, Any] = {"seq": seq, "time": time, "frame": frame, "robot_ids": robot_ids}
    _int(body, "seq", 0)
    _float(body, "time")
    _int(body, "frame", 0)
    k = len(_frame_ids(body))
    for name, array, cols in (("positions", positions, 3), ("attitudes", attitudes, 4)):
        values = np.asarray(array, dtype="<f8")
        if values.shape != (k, cols):
            raise InvalidMessage("bad_shape", f"{name}: shape {values.shape}, expected {(k, cols)}")
        _check_finite(values, name)
        body[name] = values.tobytes()
    _check_units(np.asarray(attitudes, dtype=np.float64), "attitudes")
    payload: bytes = msgpack.packb({"v": VERSION, "t": "mocap_frame", **body}, use_bin_type=True)
    limit = MAX_PAYLOAD_BYTES["mocap_frame"]
    if len(payload) > limit:
        raise InvalidMessage("too_large", f"{len(payload)} bytes > {limit}")
    return payload


def _decode(payload: bytes, kind: str, key_id: int | None) -> Any:
    typed = _TYPED.get(kind)
    if (
        typed is not None
        and isinstance(payload, bytes | bytearray | memoryview)
        and len(payload) <= MAX_PAYLOAD_BYTES[kind]
    ):
        message = typed(payload, key_id)
        if message is not None:
            return message
    return _FROM[kind](_unpack(payload, kind), key_id)


def decode_plan(payload: bytes, key_id: int | None) -> PlanMessage:
    """Decode a plan; ``key_id`` is the robot id of the key it arrived on (or None)."""
    result: PlanMessage = _decode(payload, "plan", key_id)
    return result


def decode_mocap(payload: bytes, key_id: int | None) -> MocapMessage:
    """Decode a mocap pose; ``key_id`` is the robot id of the key it arrived on (or None)."""
    result: MocapMessage = _decode(payload, "mocap", key_id)
    return result


def decode_command(payload: bytes, key_id: int | None) -> CommandMessage:
    """Decode a command; ``key_id`` is the robot id of the key it arrived on (or None)."""
    result: CommandMessage = _decode(payload, "command", key_id)
    return result


def decode_world_status(payload: bytes, key_id: int | None = None) -> WorldStatus:
    """Decode a world status (its key names no robot, so ``key_id`` is ignored)."""
    result: WorldStatus = _decode(payload, "world_status", key_id)
    return result


def decode_ack(payload: bytes, key_id: int | None) -> AckMessage:
    """Decode a lockstep answer; ``key_id`` is the robot id of the key (or None)."""
    result: AckMessage = _decode(payload, "ack", key_id)
    return result


def decode_telemetry(payload: bytes, key_id: int | None) -> TelemetryMessage:
    """Decode an agent's telemetry; ``key_id`` is the robot id of the key (or None)."""
    result: TelemetryMessage = _decode(payload, "telemetry", key_id)
    return result


def decode_mocap_frame(payload: bytes, key_id: int | None = None) -> MocapFrameMessage:
    """Decode a mocap frame (its key names no robot, so ``key_id`` is ignored)."""
    result: MocapFrameMessage = _decode(payload, "mocap_frame", key_id)
    return result


# ----------------------------------------------------------------------------- receive side


@dataclass
class DropCounter:
    """Thread-safe counts of dropped messages by reason (receive callbacks run on Zenoh threads)."""

    _counts: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def count(self, reason: str) -> None:
        """Add one drop under ``reason``."""
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1

    def get(self, reason: str) -> int:
        """Drops counted under ``reason`` so far."""
        with self._lock:
            return self._counts.get(reason, 0)

    def snapshot(self) -> dict[str, int]:
        """A copy of all counts."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        """All drops counted."""
        with self._lock:
            return sum(self._counts.values())


class SequenceFilter:
    """Rejects replayed and out-of-order messages per sender.

    A message is accepted when its ``seq`` is strictly larger than the last
    accepted one from the same sender; otherwise it is counted as
    ``"replayed"`` in ``counter``. Call :meth:`reset` when a peer restarts
    (presence lost and regained): its sequence numbers start again from 0.

    A second copy of the last accepted message (same ``seq``, byte for byte the same
    ``payload``) is not accepted either, but it is no drop: nothing it says is lost. It is
    counted in :attr:`duplicates`. Two robots that both host the virtual leader for a moment
    (their presence views disagree) send exactly that in lockstep: the same group reference
    for the same frame, under the same sequence number.
    """

    def __init__(self, counter: DropCounter | None = None) -> None:
        self.counter = counter if counter is not None else DropCounter()
        self._last: dict[int, int] = {}
        self._last_payload: dict[int, bytes | None] = {}
        self._duplicates = 0
        self._replayed = 0
        self._lock = threading.Lock()

    def accept(self, sender: int, seq: int, payload: bytes | None = None) -> bool:
        """True if ``seq`` is new for ``sender`` (and remember it, with ``payload``)."""
        duplicate = False
        with self._lock:
            last = self._last.get(sender)
            if last is not None and seq <= last:
                accepted = False
                if seq == last and payload is not None:
                    duplicate = payload == self._last_payload.get(sender)
                    if duplicate:
                        self._duplicates += 1
            else:
                self._last[sender] = seq
                self._last_payload[sender] = payload
                accepted = True
            replay = not accepted and not duplicate
            if replay:
                self._replayed += 1
        if replay:
            self.counter.count(REPLAYED)
        return accepted

    @property
    def replayed(self) -> int:
        """Messages this filter counted as ``"replayed"`` (the counter may be shared by several
        filters: this tells which stream they came on)."""
        with self._lock:
            return self._replayed

    @property
    def duplicates(self) -> int:
        """Second copies of an accepted message seen so far (not drops)."""
        with self._lock:
            return self._duplicates

    def reset(self, sender: int) -> None:
        """Forget ``sender``'s last sequence number."""
        with self._lock:
            self._last.pop(sender, None)
            self._last_payload.pop(sender, None)

    def accept_counting_gap(
        self, sender: int, seq: int, payload: bytes | None = None
    ) -> int | None:
        """:meth:`accept`, and how many sequence numbers ``sender`` skipped since its last
        accepted message (for a sender that numbers its messages one by one, those that never
        came; 0 for its first). None if not accepted."""
        with self._lock:
            last = self._last.get(sender)
        skipped = 0 if last is None else max(0, seq - last - 1)
        return skipped if self.accept(sender, seq, payload) else None

    def last(self, sender: int) -> int | None:
        """Last accepted sequence number of ``sender``, or None."""
        with self._lock:
            return self._last.get(sender)


@dataclass(frozen=True)
class PlanBounds:
    """What :class:`PlanFilter` accepts of a plan's time stamp and of its sender's motion.

    Attributes
    ----------
    future_s : a plan may be stamped at most this far after the receiver's now, s (the
        clocks' residual offset and one plan period)
    past_s : ... and at most this far before it, s (older says nothing about now)
    jump_m, jump_accel : a sender's next plan within ``jump_m + jump_accel dt^2 / 2`` of
        where its previous plan put it (dt between their stamps): far beyond what any
        vehicle flies, so only a forgery or a restart breaks it
    jump_window_s : the jump test applies for dt up to this; after it a plan re-synchronises
        (a forged first plan cannot silence its sender for longer)
    period_s : the sender's plan period (a plausible gap of sequence numbers is dt / period)
    """

    future_s: float
    past_s: float
    period_s: float
    jump_m: float = 1.0
    jump_accel: float = 20.0
    jump_window_s: float = 0.5


class PlanFilter:
    """Accepts each sender's plans in the order of their time stamps, counting the rest.

    A plan is accepted when its t0 is within the bounds of now and later than the last plan
    accepted from its sender, and when its position is one its sender can have flown to
    since (:class:`PlanBounds`). Order by t0, not by sequence number: a forged plan with a huge
    sequence number cannot make its sender's real plans look replayed, and a forged t0 is
    bounded by ``future_s``. Sequence numbers only count the plans that never came, when
    their gap is one the sender's period explains. Outside the secure profile a sender is not
    authenticated: a forgery can be rejected only where it contradicts what is held.
    """

    def __init__(self, bounds: PlanBounds, counter: DropCounter | None = None) -> None:
        self.bounds = bounds
        self.counter = counter if counter is not None else DropCounter()
        self._last: dict[int, tuple[PlanMessage, bytes | None]] = {}
        self._lock = threading.Lock()
        self.duplicates = 0
        self.replayed = 0

    def accept(
        self, sender: int, msg: PlanMessage, now: float, payload: bytes | None = None
    ) -> int | None:
        """How many plans ``sender`` skipped since its last accepted one (0 for its first),
        or None if ``msg`` is not accepted (its reason counted, a duplicate not)."""
        b = self.bounds
        reason = None
        skipped = 0
        with self._lock:
            held = self._last.get(sender)
            if held is not None and msg.t0 <= held[0].t0:
                if msg.t0 == held[0].t0 and payload is not None and payload == held[1]:
                    self.duplicates += 1
                    return None
                reason = REPLAYED
                self.replayed += 1
            elif msg.t0 > now + b.future_s:
                reason = FUTURE_STAMP
            elif msg.t0 < now - b.past_s:
                reason = STALE_STAMP
            elif held is not None and _jumped(held[0], msg, b):
                reason = IMPOSSIBLE_JUMP
            else:
                if held is not None:
                    gap = msg.seq - held[0].seq - 1
                    plausible = (msg.t0 - held[0].t0) / b.period_s + 1.0
                    skipped = gap if 0 <= gap <= plausible else 0
                self._last[sender] = (msg, payload)
        if reason is not None:
            self.counter.count(reason)
            return None
        return skipped

    def reset(self, sender: int) -> None:
        """Forget ``sender`` (it restarted: presence lost and regained)."""
        with self._lock:
            self._last.pop(sender, None)


def _jumped(held: PlanMessage, msg: PlanMessage, b: PlanBounds) -> bool:
    dt = msg.t0 - held.t0
    if dt > b.jump_window_s or held.robot_id == 0:
        return False
    u = min(dt, held.horizon)
    powers = u ** np.arange(held.coefficients.shape[1])
    then = held.coefficients[:3] @ powers
    if dt > held.horizon:
        rate = held.coefficients[:3, 1:] @ (np.arange(1, powers.shape[0]) * powers[:-1])
        then = then + (dt - held.horizon) * rate
    return bool(np.linalg.norm(msg.position - then) > b.jump_m + 0.5 * b.jump_accel * dt * dt)


def decode_counted(
    decoder: Callable[[bytes, int | None], _M],
    payload: bytes,
    key_id: int | None,
    counter: DropCounter,
    *,
    known: Container[int] | None = None,
) -> _M | None:
    """Run ``decoder``; on InvalidMessage count its reason and return None.

    Parameters
    ----------
    known : robot ids the receiver expects on this key (e.g. ``range(0, N + 1)`` for plans);
        a ``key_id`` outside it is counted as :data:`UNKNOWN_ROBOT` without decoding, so
        that valid messages from robots that do not exist cannot grow a receiver's tables.

    Every payload ends either decoded or counted: an exception other than InvalidMessage
    (which would be a bug here, never a property of the input) is counted as
    :data:`DECODER_ERROR` and logged, because a receiving loop must survive any input.
    """
    if known is not None and key_id is not None and key_id not in known:
        counter.count(UNKNOWN_ROBOT)
        return None
    try:
        return decoder(payload, key_id)
    except InvalidMessage as exc:
        counter.count(exc.reason)
        return None
    except Exception:  # see the docstring: counted and logged, never silent
        counter.count(DECODER_ERROR)
        _log.exception("decoder %s raised on a %d-byte payload", decoder.__name__, len(payload))
        return None


# ============================================================================= operator commands
# The operator's commands, the group-reference host's replies and the mission changes it
# accepts (zform.team.mission; docs/runtime.md §10). Not in :data:`Message`: a command and
# its reply travel as a Zenoh query and its reply, a change on ``mission/<id>``; each has
# its own encoder and decoder, with the same envelope, checks and reasons as the rest.

COMMAND_KINDS: Final = ("shape", "goto", "hold", "land")
"""Kinds of operator command (zform.team.mission.COMMAND_KINDS)."""
CHANGE_KINDS: Final = ("shape", "trajectory")
"""Kinds of mission change (zform.team.mission.CHANGE_KINDS)."""
PIECE_COLUMNS: Final = 8
"""Columns of a trajectory change's coefficients (a degree-7 piece)."""
MAX_TEXT: Final = 512
"""Longest free text (a refusal's detail), characters."""
MAX_NAME: Final = 64
"""Longest name (shape, label, issuer, reason), characters."""
MAX_PARAMS: Final = 16
"""Most shape parameters a command may carry."""
NONCE_CHARS: Final = (16, 64)
"""A nonce is this many lowercase hexadecimal characters."""
MAX_PAYLOAD_BYTES.update(
    {"operator_command": 2048, "command_reply": 2048, "mission_change": 64 * 1024}
)


def _text(d: Mapping[str, Any], name: str, max_len: int, *, empty: bool = True) -> str:
    value = _field(d, name)
    if not isinstance(value, str):
        raise InvalidMessage("bad_type", f"{name}: expected str, got {type(value).__name__}")
    if len(value) > max_len or (not empty and not value):
        raise InvalidMessage("bad_value", f"{name}: length {len(value)} not in [1, {max_len}]")
    return value


def _nonce(d: Mapping[str, Any], name: str = "nonce") -> str:
    value = _text(d, name, NONCE_CHARS[1])
    lo, hi = NONCE_CHARS
    if not lo <= len(value) <= hi or value.strip("0123456789abcdef"):
        raise InvalidMessage("bad_value", f"{name}: not {lo}..{hi} lowercase hex characters")
    return value


def _params(d: Mapping[str, Any], name: str = "params") -> tuple[tuple[str, float], ...]:
    value = _field(d, name)
    if not isinstance(value, dict):
        raise InvalidMessage("bad_type", f"{name}: expected map, got {type(value).__name__}")
    if len(value) > MAX_PARAMS:
        raise InvalidMessage("too_large", f"{name}: {len(value)} > {MAX_PARAMS} entries")
    out = []
    for key in sorted(value):
        _text({"key": key}, "key", MAX_NAME, empty=False)
        out.append((key, _float(value, key)))
    return tuple(out)


@dataclass(frozen=True)
class OperatorCommandMessage:
    """An operator's command (a query to the group-reference host, key ``operator``).

    Attributes
    ----------
    kind : ``shape``, ``goto``, ``hold`` or ``land``
    shape : library shape name (``shape``; else "")
    params : the shape's parameters, (name, value) pairs sorted by name
    target : (4,) x, y, z (m), yaw (rad) of the group reference at the end (``goto``)
    keep_yaw : ``goto`` keeps the reference's yaw (the target's is ignored)
    speed_mps : peak speed of a ``goto``, m/s, >= 0
    duration_s : length of a shape change, s, >= 0
    nonce : 16..64 lowercase hex characters, never reused (a replay is refused)
    issuer : the sending principal's name
    issued_unix_s : the sender's wall clock when it sent the command, s (the replay window)
    """

    kind: str
    shape: str
    params: tuple[tuple[str, float], ...]
    target: Float64Array
    keep_yaw: bool
    speed_mps: float
    duration_s: float
    nonce: str
    issuer: str
    issued_unix_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", tuple(sorted(self.params)))
        _freeze(self, "target", (4,))


@dataclass(frozen=True)
class CommandReplyMessage:
    """The host's answer to an operator command.

    Attributes
    ----------
    accepted : the command will be flown
    reason : "" if accepted, else why not (zform.team.mission.REFUSALS, ``replayed``,
        ``stale_command``, ``not_host``, ``bad_command``)
    detail : a sentence for the operator
    version : the mission change's version (0 if refused)
    start_s : its t_s on the team's clock, s (0 if refused)
    host : robot id of the host that answered
    nonce : the command's nonce
    """

    accepted: bool
    reason: str
    detail: str
    version: int
    start_s: float
    host: int
    nonce: str


@dataclass(frozen=True, eq=False)
class MissionChangeMessage:
    """An accepted mission change, as published (and re-published once) on ``mission/<id>``.

    Attributes
    ----------
    robot_id : the publishing robot (the host, or a robot passing it on)
    version, start_s, kind, duration_s, label, nonce, issuer : as
        zform.team.mission.MissionChange
    offsets : (N, 4) slot offsets of a ``shape`` change ((0, 4) for ``trajectory``)
    slot_map : (N,) a permutation of 0..N-1 (``shape``; empty for ``trajectory``)
    coefficients : (4, 8) piece coefficients (``trajectory``; (4, 0) for ``shape``)
    """

    robot_id: int
    version: int
    start_s: float
    kind: str
    duration_s: float
    offsets: Float64Array
    slot_map: tuple[int, ...]
    coefficients: Float64Array
    label: str
    nonce: str
    issuer: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "slot_map", tuple(int(v) for v in self.slot_map))
        _freeze(self, "offsets", (None, 4))
        _freeze(self, "coefficients", (4, None))


OperatorMessage = OperatorCommandMessage | CommandReplyMessage | MissionChangeMessage


def _operator_command_from(d: Mapping[str, Any], key_id: int | None) -> OperatorCommandMessage:
    del key_id  # the operator's key names no robot
    return OperatorCommandMessage(
        kind=_choice(d, "kind", COMMAND_KINDS),
        shape=_text(d, "shape", MAX_NAME),
        params=_params(d),
        target=_vector(d, "target", 4),
        keep_yaw=_bool(d, "keep_yaw"),
        speed_mps=_float(d, "speed_mps", 0.0),
        duration_s=_float(d, "duration_s", 0.0),
        nonce=_nonce(d),
        issuer=_text(d, "issuer", MAX_NAME, empty=False),
        issued_unix_s=_float(d, "issued_unix_s", 0.0),
    )


def _command_reply_from(d: Mapping[str, Any], key_id: int | None) -> CommandReplyMessage:
    del key_id
    accepted = _bool(d, "accepted")
    reason = _text(d, "reason", MAX_NAME)
    if accepted == bool(reason):
        raise InvalidMessage("bad_value", "reason: empty exactly when accepted")
    return CommandReplyMessage(
        accepted=accepted,
        reason=reason,
        detail=_text(d, "detail", MAX_TEXT),
        version=_int(d, "version", 0),
        start_s=_float(d, "start_s"),
        host=_int(d, "host", 0, MAX_ROBOT_ID),
        nonce=_nonce(d),
    )


def _mission_change_from(d: Mapping[str, Any], key_id: int | None) -> MissionChangeMessage:
    robot_id = _int(d, "robot_id", 1, MAX_ROBOT_ID)
    _check_sender(robot_id, key_id)
    kind = _choice(d, "kind", CHANGE_KINDS)
    duration = _float(d, "duration_s", 0.0)
    if not duration > 0.0:
        raise InvalidMessage("bad_value", f"duration_s: {duration} must be > 0")
    slot_map = _int_list(d, "slot_map", 0, MAX_SLOT - 1)
    if kind == "shape":
        if not slot_map:
            raise InvalidMessage("bad_shape", "slot_map: empty for a shape change")
        if sorted(slot_map) != list(range(len(slot_map))):
            raise InvalidMessage("bad_value", "slot_map: not a permutation")
        offsets = _matrix(d, "offsets", len(slot_map), 4, 4)
        if _field(d, "coefficients") != []:
            raise InvalidMessage("bad_shape", "coefficients: expected none for a shape change")
        coefficients = np.zeros((4, 0))
    else:
        if slot_map or _field(d, "offsets") != []:
            raise InvalidMessage("bad_shape", "offsets, slot_map: expected none for a trajectory")
        offsets = np.zeros((0, 4))
        coefficients = _matrix(d, "coefficients", 4, PIECE_COLUMNS, PIECE_COLUMNS)
    return MissionChangeMessage(
        robot_id=robot_id,
        version=_int(d, "version", 1),
        start_s=_float(d, "start_s"),
        kind=kind,
        duration_s=duration,
        offsets=offsets,
        slot_map=tuple(slot_map),
        coefficients=coefficients,
        label=_text(d, "label", MAX_NAME),
        nonce=_nonce(d),
        issuer=_text(d, "issuer", MAX_NAME, empty=False),
    )


def _operator_dict(msg: OperatorMessage) -> tuple[str, dict[str, Any]]:
    if isinstance(msg, OperatorCommandMessage):
        return "operator_command", {
            "kind": msg.kind,
            "shape": msg.shape,
            "params": {k: float(v) for k, v in msg.params},
            "target": _list(msg.target),
            "keep_yaw": msg.keep_yaw,
            "speed_mps": float(msg.speed_mps),
            "duration_s": float(msg.duration_s),
            "nonce": msg.nonce,
            "issuer": msg.issuer,
            "issued_unix_s": float(msg.issued_unix_s),
        }
    if isinstance(msg, CommandReplyMessage):
        return "command_reply", {
            "accepted": msg.accepted,
            "reason": msg.reason,
            "detail": msg.detail,
            "version": msg.version,
            "start_s": float(msg.start_s),
            "host": msg.host,
            "nonce": msg.nonce,
        }
    if isinstance(msg, MissionChangeMessage):
        return "mission_change", {
            "robot_id": msg.robot_id,
            "version": msg.version,
            "start_s": float(msg.start_s),
            "kind": msg.kind,
            "duration_s": float(msg.duration_s),
            "offsets": _list(msg.offsets),
            "slot_map": list(msg.slot_map),
            "coefficients": _list(msg.coefficients) if msg.coefficients.size else [],
            "label": msg.label,
            "nonce": msg.nonce,
            "issuer": msg.issuer,
        }
    raise TypeError(f"not an operator message: {type(msg).__name__}")


_OPERATOR_FROM: Final[dict[str, Callable[[Mapping[str, Any], int | None], Any]]] = {
    "operator_command": _operator_command_from,
    "command_reply": _command_reply_from,
    "mission_change": _mission_change_from,
}


def encode_operator(msg: OperatorMessage) -> bytes:
    """Validate and pack an operator command, a reply or a mission change (as :func:`encode`).

    Raises
    ------
    InvalidMessage
        If its decoder would reject it.
    """
    kind, body = _operator_dict(msg)
    _OPERATOR_FROM[kind](body, None)
    payload: bytes = msgpack.packb({"v": VERSION, "t": kind, **body}, use_bin_type=True)
    if len(payload) > MAX_PAYLOAD_BYTES[kind]:
        raise InvalidMessage("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES[kind]}")
    return payload


def decode_operator_command(payload: bytes, key_id: int | None = None) -> OperatorCommandMessage:
    """Decode an operator command (its key names no robot)."""
    result: OperatorCommandMessage = _OPERATOR_FROM["operator_command"](
        _unpack(payload, "operator_command"), key_id
    )
    return result


def decode_command_reply(payload: bytes, key_id: int | None = None) -> CommandReplyMessage:
    """Decode a host's reply to an operator command."""
    result: CommandReplyMessage = _OPERATOR_FROM["command_reply"](
        _unpack(payload, "command_reply"), key_id
    )
    return result


def decode_mission_change(payload: bytes, key_id: int | None) -> MissionChangeMessage:
    """Decode a mission change; ``key_id`` is the robot id of its ``mission/<id>`` key."""
    result: MissionChangeMessage = _OPERATOR_FROM["mission_change"](
        _unpack(payload, "mission_change"), key_id
    )
    return result


class NonceWindow:
    """The nonces of the operator commands seen in the last ``window_s`` seconds, at most
    ``capacity`` (bounded memory), for refusing a replayed command.

    A command is fresh when its ``issued_unix_s`` is within ``window_s`` of the receiver's
    wall clock (else ``stale_command``) and its nonce is not held (else ``replayed``); a
    nonce leaves the window with its time stamp, by when the command itself is stale. Full,
    the window refuses new commands (``replayed``) rather than forget a nonce still inside
    it. Pure: the caller passes the time.
    """

    def __init__(self, window_s: float = 30.0, capacity: int = 4096) -> None:
        self.window_s = window_s
        self.capacity = capacity
        self._seen: dict[str, float] = {}
        self._lock = threading.Lock()

    def check(self, nonce: str, issued_unix_s: float, now_unix_s: float) -> str:
        """ "" if the command is fresh (and its nonce is now held), else the refusal reason."""
        with self._lock:
            for old in [n for n, t in self._seen.items() if t < now_unix_s - self.window_s]:
                del self._seen[old]
            if abs(issued_unix_s - now_unix_s) > self.window_s:
                return "stale_command"
            if nonce in self._seen or len(self._seen) >= self.capacity:
                return REPLAYED
            self._seen[nonce] = issued_unix_s
            return ""
