"""What robots exchange, as struct-of-arrays: plan broadcasts and a receiver's view of them.

One :class:`PlanBroadcast` row is one plan message (Algorithm 1, step 2): coefficients with
their time origin t0, the sender's state estimate, slot, current and goal shape points and
the trade handshake fields. The simulator keeps a batch of thousands of rows; an agent
process decodes one message into a one-row broadcast (``zform.runtime.messages``).

A :class:`NeighbourView` is what B receivers currently hold about K possible senders (index
0 is the virtual leader, indices 1..N the robots): the latest accepted message of each, and
whether that sender is fresh and alive.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

# The role codes a plan broadcast carries, shared with the kernels (zform.kernels.layout).
from zform.kernels.layout import ROLE_FOLLOWER as ROLE_FOLLOWER
from zform.kernels.layout import ROLE_LEADER as ROLE_LEADER
from zform.kernels.layout import ROLE_VIRTUAL as ROLE_VIRTUAL

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

ROLE_NAMES = ("virtual-leader", "leader", "follower")


@dataclass
class PlanBroadcast:
    """Plan messages, one per row (leading axes are batch axes).

    Attributes
    ----------
    robot_id : (...,) int — 0 for the virtual leader, 1..N for robots
    seq : (...,) int — sender's sequence number
    t0 : (...,) float, s — local time origin of the coefficients
    coefficients : (..., 4, p+1) float — x, y, z (m) and yaw (rad), monomial in t - t0
    position : (..., 3) float, m — sender's state estimate at t0
    velocity : (..., 3) float, m/s
    slot : (...,) int — owned slot, -1 while in transit
    shape_point : (..., 4) — current shape point q (eq. (8)) at t0, in the scenario's
        formation frame (heading-frame axes for ``frame = "heading"``, docs/model.md §12)
    goal_point : (..., 4) — goal shape point G, in the same frame
    role : (...,) int — ROLE_VIRTUAL, ROLE_LEADER or ROLE_FOLLOWER
    trade_phase, trade_partner, trade_epoch, trade_give, trade_take : (...,) int
        handshake state (zform.assignment)
    hold : (...,) int — safety hold level (0 none; see AgentBatch.plan)
    """

    robot_id: IntArray
    seq: IntArray
    t0: FloatArray
    coefficients: FloatArray
    position: FloatArray
    velocity: FloatArray
    slot: IntArray
    shape_point: FloatArray
    goal_point: FloatArray
    role: IntArray
    trade_phase: IntArray
    trade_partner: IntArray
    trade_epoch: IntArray
    trade_give: IntArray
    trade_take: IntArray
    hold: IntArray

    @classmethod
    def empty(cls, shape: tuple[int, ...], order: int) -> PlanBroadcast:
        """Rows that hold nothing yet (never valid until written)."""
        zi = np.zeros(shape, dtype=np.int64)
        return cls(
            robot_id=zi.copy(),
            seq=np.full(shape, -1, dtype=np.int64),
            t0=np.zeros(shape),
            coefficients=np.zeros((*shape, 4, order + 1)),
            position=np.zeros((*shape, 3)),
            velocity=np.zeros((*shape, 3)),
            slot=np.full(shape, -1, dtype=np.int64),
            shape_point=np.zeros((*shape, 4)),
            goal_point=np.zeros((*shape, 4)),
            role=np.full(shape, ROLE_FOLLOWER, dtype=np.int64),
            trade_phase=zi.copy(),
            trade_partner=np.full(shape, -1, dtype=np.int64),
            trade_epoch=zi.copy(),
            trade_give=np.full(shape, -1, dtype=np.int64),
            trade_take=np.full(shape, -1, dtype=np.int64),
            hold=zi.copy(),
        )

    def take(self, index: tuple[NDArray[np.int64], ...] | NDArray[np.int64]) -> PlanBroadcast:
        """Fancy-index every field with the same index (gathers rows)."""
        return PlanBroadcast(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def put(
        self, index: tuple[NDArray[np.int64], ...] | NDArray[np.int64], rows: PlanBroadcast
    ) -> None:
        """Write ``rows`` at ``index`` (scatter), in place."""
        for f in fields(self):
            getattr(self, f.name)[index] = getattr(rows, f.name)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.seq.shape)

    def reshaped(self, batch: tuple[int, ...]) -> PlanBroadcast:
        """The same rows with the batch axes reshaped to ``batch``."""
        nb = len(self.batch_shape)
        return PlanBroadcast(
            **{
                f.name: getattr(self, f.name).reshape(batch + getattr(self, f.name).shape[nb:])
                for f in fields(self)
            }
        )

    def copy(self) -> PlanBroadcast:
        return PlanBroadcast(**{f.name: getattr(self, f.name).copy() for f in fields(self)})


@dataclass
class NeighbourView:
    """What B receivers hold about K senders.

    Attributes
    ----------
    latest : PlanBroadcast with batch shape (B, K) — latest accepted message per sender
    valid : (B, K) bool — a message is held (its age is judged by the planner,
        ``AgentBatch.plan``)
    alive : (B, K) bool — presence: the sender has not been declared dead
    """

    latest: PlanBroadcast
    valid: BoolArray
    alive: BoolArray


def heard_senders(view: NeighbourView, t: float, stale_s: float) -> BoolArray:
    """``(B, K)`` bool: the senders each receiver plans with at ``t`` — a message held, its
    sender present, and no older than ``stale_s`` (AgentBatch.plan's rule; the receiver's own
    row included, drop it where it matters)."""
    return view.valid & view.alive & ((t - view.latest.t0) <= stale_s)
