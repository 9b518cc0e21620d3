"""Conversions between the wire messages and the core's struct-of-arrays.

The processes decode messages with ``zform.runtime.messages`` (validated, counted drops) and
hand the core one-row :class:`~zform.team.broadcast.PlanBroadcast` / view arrays; this module
is the only place that knows both layouts.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from zform.runtime.messages import MissionChangeMessage, PlanMessage
from zform.team.broadcast import (
    ROLE_FOLLOWER,
    ROLE_LEADER,
    ROLE_NAMES,
    ROLE_VIRTUAL,
    NeighbourView,
    PlanBroadcast,
)
from zform.team.mission import MissionChange

ROLE_CODES = {"virtual-leader": ROLE_VIRTUAL, "leader": ROLE_LEADER, "follower": ROLE_FOLLOWER}

SHARED_FIELDS = tuple(f.name for f in fields(PlanBroadcast) if f.name != "role")
"""The fields a broadcast row and a wire message share, by name (``role`` is a code in the
core and a name on the wire; ``horizon``, ``yaw`` and ``mission`` exist on the wire only)."""


def _row_value(array: np.ndarray, row: int) -> object:
    value = array[row]
    if array.ndim > 1:
        return value
    return int(value) if array.dtype.kind == "i" else float(value)


def plan_message(
    b: PlanBroadcast, row: int, horizon: float, yaw: float = 0.0, mission: int = 0
) -> PlanMessage:
    """Row ``row`` of a broadcast batch as a wire message; ``mission``: the highest mission
    change version the sender holds (zform.team.mission)."""
    shared = {name: _row_value(getattr(b, name), row) for name in SHARED_FIELDS}
    return PlanMessage(
        **shared,  # type: ignore[arg-type]
        horizon=float(horizon),
        yaw=float(yaw),
        role=ROLE_NAMES[int(b.role[row])],
        mission=int(mission),
    )


def virtual_leader_message(
    coefficients: np.ndarray, position: np.ndarray, velocity: np.ndarray, t: float, seq: int,
    horizon: float,
) -> PlanMessage:
    """The virtual leader's plan at ``t`` as a wire message
    (zform.team.agent_core.virtual_leader_reference): the same message as
    :func:`plan_message` of its one-row broadcast, without building the broadcast (the host
    sends one each replan)."""
    return PlanMessage(
        robot_id=0, seq=int(seq), t0=float(t), horizon=float(horizon),
        coefficients=coefficients, position=position, velocity=velocity, yaw=0.0, slot=-1,
        shape_point=_ORIGIN, goal_point=_ORIGIN, role=ROLE_NAMES[ROLE_VIRTUAL], trade_phase=0,
        trade_partner=-1, trade_epoch=0, trade_give=-1, trade_take=-1, hold=0, mission=0,
    )  # fmt: skip


_ORIGIN = np.zeros(4)
_ORIGIN.setflags(write=False)  # shared by every virtual leader message


def build_view(
    latest: dict[int, PlanMessage],
    alive: set[int],
    senders: int,
    order: int,
    *,
    now: float,
    stale_s: float,
) -> NeighbourView:
    """A one-receiver view (batch (1, K)) from the latest message of each sender.

    A sender is valid if a message of the right order is held; the virtual leader (index 0)
    is alive while its plan is fresher than ``stale_s`` (it is hosted by whichever agent
    holds the role, so presence of a particular process says nothing about it).
    """
    view = PlanBroadcast.empty((1, senders), order)
    valid = np.zeros((1, senders), dtype=bool)
    alive_v = np.zeros((1, senders), dtype=bool)
    for k, m in latest.items():
        if not 0 <= k < senders or m.coefficients.shape != (4, order + 1):
            continue
        for name in SHARED_FIELDS:
            getattr(view, name)[0, k] = getattr(m, name)
        view.role[0, k] = ROLE_CODES[m.role]
        valid[0, k] = True
    for k in alive:
        if 0 < k < senders:
            alive_v[0, k] = True
    if 0 in latest:
        alive_v[0, 0] = (now - latest[0].t0) <= stale_s
    return NeighbourView(latest=view, valid=valid, alive=alive_v)


# ----------------------------------------------------------------------------- mission changes


def change_message(change: MissionChange, robot_id: int) -> MissionChangeMessage:
    """A mission change as robot ``robot_id`` publishes it (zform.team.mission)."""
    return MissionChangeMessage(
        robot_id=robot_id,
        version=change.version,
        start_s=change.start_s,
        kind=change.kind,
        duration_s=change.duration_s,
        offsets=change.offsets,
        slot_map=tuple(int(v) for v in change.slot_map),
        coefficients=change.coefficients,
        label=change.label,
        nonce=change.nonce,
        issuer=change.issuer,
    )


def change_of(msg: MissionChangeMessage) -> MissionChange:
    """The core's mission change of a decoded message (the same values, bit for bit)."""
    return MissionChange(
        version=msg.version,
        start_s=msg.start_s,
        kind=msg.kind,
        duration_s=msg.duration_s,
        offsets=np.array(msg.offsets, dtype=np.float64),
        slot_map=np.array(msg.slot_map, dtype=np.int64),
        coefficients=np.array(msg.coefficients, dtype=np.float64),
        label=msg.label,
        nonce=msg.nonce,
        issuer=msg.issuer,
    )
