"""Conversions between the wire messages and the core's struct-of-arrays.

The processes decode messages with ``zform.runtime.messages`` (validated, counted drops) and
hand the core one-row :class:`~zform.team.broadcast.PlanBroadcast` / view arrays; this module
is the only place that knows both layouts.
"""

from __future__ import annotations

import numpy as np

from zform.runtime.messages import PlanMessage
from zform.team.broadcast import (
    ROLE_FOLLOWER,
    ROLE_LEADER,
    ROLE_NAMES,
    ROLE_VIRTUAL,
    NeighbourView,
    PlanBroadcast,
)

ROLE_CODES = {"virtual-leader": ROLE_VIRTUAL, "leader": ROLE_LEADER, "follower": ROLE_FOLLOWER}


def plan_message(b: PlanBroadcast, row: int, horizon: float, yaw: float = 0.0) -> PlanMessage:
    """Row ``row`` of a broadcast batch as a wire message."""
    return PlanMessage(
        robot_id=int(b.robot_id[row]),
        seq=int(b.seq[row]),
        t0=float(b.t0[row]),
        horizon=float(horizon),
        coefficients=b.coefficients[row],
        position=b.position[row],
        velocity=b.velocity[row],
        yaw=float(yaw),
        slot=int(b.slot[row]),
        shape_point=b.shape_point[row],
        goal_point=b.goal_point[row],
        role=ROLE_NAMES[int(b.role[row])],
        trade_phase=int(b.trade_phase[row]),
        trade_partner=int(b.trade_partner[row]),
        trade_epoch=int(b.trade_epoch[row]),
        trade_give=int(b.trade_give[row]),
        trade_take=int(b.trade_take[row]),
        hold=int(b.hold[row]),
    )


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
        view.robot_id[0, k] = m.robot_id
        view.seq[0, k] = m.seq
        view.t0[0, k] = m.t0
        view.coefficients[0, k] = m.coefficients
        view.position[0, k] = m.position
        view.velocity[0, k] = m.velocity
        view.slot[0, k] = m.slot
        view.shape_point[0, k] = m.shape_point
        view.goal_point[0, k] = m.goal_point
        view.role[0, k] = ROLE_CODES[m.role]
        view.trade_phase[0, k] = m.trade_phase
        view.trade_partner[0, k] = m.trade_partner
        view.trade_epoch[0, k] = m.trade_epoch
        view.trade_give[0, k] = m.trade_give
        view.trade_take[0, k] = m.trade_take
        view.hold[0, k] = m.hold
        valid[0, k] = True
    for k in alive:
        if 0 < k < senders:
            alive_v[0, k] = True
    if 0 in latest:
        alive_v[0, 0] = (now - latest[0].t0) <= stale_s
    return NeighbourView(latest=view, valid=valid, alive=alive_v)
