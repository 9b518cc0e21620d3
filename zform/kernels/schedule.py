"""The shape schedule's arithmetic of a replan (zform.team.schedule), for numba: eq. (8)'s
shape point update (ShapeSchedule.advance), the shape points, goals and slots of a robot and
its neighbours (ShapeSchedule.shape_points), and the interpolation profiles over the horizon
(ShapeSchedule.horizon_profiles, sampled, or sampled and projected as FollowerSolver.project
projects).

Every replan moves the robot's own shape point and each neighbour's broadcast one on to now,
and samples b(t) and its derivatives over the horizon; as numpy calls on a handful of points
that was some forty calls each time. The arithmetic follows ``ShapeSchedule.active``,
``ShapeSchedule.b``, ``ShapeSchedule.b_derivatives`` and ``zform.shapes.progress`` /
``progress_derivatives`` (both b(t) profiles) operation by operation, so the two agree to
rounding (tests/test_kernels.py, tests/test_schedule.py). Compiled ahead of time with the
other kernels (zform.kernels).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from zform.kernels.layout import PROGRESS_LINEAR, ROLE_VIRTUAL


@numba.njit(cache=False, inline="always")
def _active(starts: np.ndarray, t: float) -> int:
    """Index of the transition in force at t (``searchsorted(starts, t, "right") - 1``)."""
    count = starts.shape[0]
    if t != t:
        return count - 1  # NaN sorts last
    index = -1
    for k in range(count):
        if starts[k] <= t:
            index = k
    return index


@numba.njit(cache=False, inline="always")
def _b(
    kind: int, starts: np.ndarray, ends: np.ndarray, snap_breaks: np.ndarray,
    snap_data: np.ndarray, index: int, t: float,
) -> float:  # fmt: skip
    """b(t) of transition ``index`` (1 for the initial shape)."""
    s1 = starts[index]
    if not math.isfinite(s1):
        return 1.0
    tt = (t - s1) / (ends[index] - s1)
    u = min(max(tt, 0.0), 1.0)
    if kind == PROGRESS_LINEAR:
        return u
    # The constant-snap profile: Taylor expansion from the start of u's piece.
    piece = 0
    for k in range(snap_breaks.shape[0]):
        if snap_breaks[k] <= u:
            piece = k
    piece = min(max(piece, 0), 3)
    h = u - snap_breaks[piece]
    # Term by term as zform.shapes.progress sums them: data * h**n / n!, with numpy's
    # powers for n <= 2 (its square for 2) and the C library's pow for 3 and 4.
    out = 0.0
    out = out + snap_data[piece, 0] * 1.0 / 1.0
    out = out + snap_data[piece, 1] * h / 1.0
    out = out + snap_data[piece, 2] * (h * h) / 2.0
    out = out + snap_data[piece, 3] * math.pow(h, 3.0) / 6.0
    out = out + snap_data[piece, 4] * math.pow(h, 4.0) / 24.0
    if tt > 1.0:
        return 1.0
    if tt < 0.0:
        return 0.0
    return out


@numba.njit(cache=False, inline="always")
def _advance_row(
    q: np.ndarray, goal: np.ndarray, t_from: float, t_to: float, starts: np.ndarray,
    ends: np.ndarray, kind: int, snap_breaks: np.ndarray, snap_data: np.ndarray,
    tail_speed: float, out: np.ndarray,
) -> None:  # fmt: skip
    """One shape point ``q`` (4,) moved from ``t_from`` to ``t_to`` toward ``goal`` (4,) by
    eq. (8), into ``out`` (4,) (ShapeSchedule.advance)."""
    index = _active(starts, t_to)
    b_from = _b(kind, starts, ends, snap_breaks, snap_data, index, t_from)
    b_to = _b(kind, starts, ends, snap_breaks, snap_data, index, t_to)
    denom = 1.0 - b_from
    g0 = goal[0] - q[0]
    g1 = goal[1] - q[1]
    g2 = goal[2] - q[2]
    if denom > 1e-12:
        beta = (b_to - b_from) / denom
    else:
        gap = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        step = tail_speed * max(t_to - t_from, 0.0)
        beta = min(1.0, step / max(gap, 1e-12))
    for i in range(q.shape[0]):
        out[i] = q[i] + beta * (goal[i] - q[i])


def advance(
    q: np.ndarray,
    goal: np.ndarray,
    t_from: np.ndarray,
    t_to: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    kind: int,
    snap_breaks: np.ndarray,
    snap_data: np.ndarray,
    tail_speed: float,
    out: np.ndarray,
) -> None:
    """Shape points ``q`` (M, 4) known at ``t_from`` (M,) moved on to ``t_to`` (M,) toward
    ``goal`` (M, 4) by eq. (8), into ``out`` (M, 4); past the end of their change at
    ``tail_speed`` along the straight line (ShapeSchedule.advance)."""
    for r in range(q.shape[0]):
        _advance_row(q[r], goal[r], t_from[r], t_to[r], starts, ends, kind, snap_breaks,
                     snap_data, tail_speed, out[r])  # fmt: skip


@numba.njit(cache=False, inline="always")
def _b_derivatives(
    kind: int, starts: np.ndarray, ends: np.ndarray, snap_breaks: np.ndarray,
    snap_data: np.ndarray, index: int, t: float, nodes: np.ndarray, out: np.ndarray, row: int,
) -> None:  # fmt: skip
    """b of transition ``index`` and its derivatives 0..count-1 at times ``t + nodes``, into
    ``out[row]`` (count, Q) (ShapeSchedule.b_derivatives, zform.shapes.progress_derivatives)."""
    count = out.shape[1]
    s1 = starts[index]
    if not math.isfinite(s1):  # the initial shape: b = 1, its derivatives 0
        for k in range(count):
            for q in range(nodes.shape[0]):
                out[row, k, q] = 1.0 if k == 0 else 0.0
        return
    span = ends[index] - s1
    powers = np.ones(5)  # h^0 .. h^4, by repeated products as progress_derivatives builds them
    factorials = np.array([1.0, 1.0, 2.0, 6.0, 24.0])
    for q in range(nodes.shape[0]):
        tt = ((t + nodes[q]) - s1) / span
        inside = tt >= 0.0 and tt <= 1.0
        uc = min(max(tt, 0.0), 1.0)
        piece = 0
        if kind != PROGRESS_LINEAR:
            for k in range(snap_breaks.shape[0]):
                if snap_breaks[k] <= uc:
                    piece = k
            piece = min(max(piece, 0), 3)
            h = uc - snap_breaks[piece]
            for m in range(1, 5):
                powers[m] = powers[m - 1] * h
        for k in range(count):
            value = 0.0
            if kind == PROGRESS_LINEAR:
                if k == 0:
                    value = uc
                elif k == 1:
                    value = 1.0 if inside else 0.0
            elif k < 5:
                acc = 0.0
                for n in range(k, 5):
                    acc = acc + snap_data[piece, n] * powers[n - k] / factorials[n - k]
                if k == 0:
                    value = 1.0 if tt > 1.0 else (0.0 if tt < 0.0 else acc)
                else:
                    value = acc if inside else 0.0
            out[row, k, q] = value * math.pow(span, -float(k))


@numba.njit(cache=False, inline="always")
def _profiles_at(
    t: float, nodes: np.ndarray, starts: np.ndarray, ends: np.ndarray, kind: int,
    snap_breaks: np.ndarray, snap_data: np.ndarray, beta1: np.ndarray, beta2: np.ndarray,
    r: int,
) -> None:  # fmt: skip
    """Row ``r`` of :func:`profiles`: β1 and β2 and their derivatives at ``t + nodes``."""
    changes = starts.shape[0]
    count = beta1.shape[1]
    index = _active(starts, t)
    b_now = _b(kind, starts, ends, snap_breaks, snap_data, index, t)
    if 1.0 - b_now > 1e-12:
        denom = max(1.0 - b_now, 1e-12)
        _b_derivatives(kind, starts, ends, snap_breaks, snap_data, index, t, nodes, beta1, r)
        for k in range(count):
            for q in range(nodes.shape[0]):
                value = beta1[r, k, q]
                if k == 0:
                    value = value - b_now
                beta1[r, k, q] = value / denom
    else:
        beta1[r] = 0.0
    if index + 1 < changes:
        _b_derivatives(kind, starts, ends, snap_breaks, snap_data, index + 1, t, nodes, beta2, r)
    else:
        beta2[r] = 0.0


def profiles(
    t: np.ndarray,
    nodes: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    kind: int,
    snap_breaks: np.ndarray,
    snap_data: np.ndarray,
    beta1: np.ndarray,
    beta2: np.ndarray,
) -> None:
    """β1 and β2 of ShapeSchedule.horizon_profiles and their derivatives at the horizon's
    nodes, before projection, for each time of ``t`` (T,): into ``beta1`` and ``beta2``
    (T, count, Q). β1 carries the change in force from its value at t to 1 (eq. (8)); β2 is
    b of the next change (0 where there is none)."""
    for r in range(t.shape[0]):
        _profiles_at(t[r], nodes, starts, ends, kind, snap_breaks, snap_data, beta1, beta2, r)


def projected_profiles(
    t: float,
    nodes: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    kind: int,
    snap_breaks: np.ndarray,
    snap_data: np.ndarray,
    stage1: np.ndarray,
    stage2: np.ndarray,
    beta1: np.ndarray,
    beta2: np.ndarray,
) -> None:
    """:func:`profiles` at one time, projected onto order-p polynomials as
    FollowerSolver.project does (its two stages, ``stage1`` (count Q, n) then ``stage2``
    (n, n)): β1 and β2 of ShapeSchedule.horizon_profiles as monomial coefficients, into
    ``beta1`` and ``beta2`` (n,)."""
    q_count = nodes.shape[0]
    count = stage1.shape[0] // q_count
    n = stage2.shape[0]
    samples1 = np.empty((1, count, q_count))
    samples2 = np.empty((1, count, q_count))
    _profiles_at(t, nodes, starts, ends, kind, snap_breaks, snap_data, samples1, samples2, 0)
    image1 = np.zeros(n)
    image2 = np.zeros(n)
    for k in range(count):
        for q in range(q_count):
            row = k * q_count + q
            for j in range(n):
                image1[j] += samples1[0, k, q] * stage1[row, j]
                image2[j] += samples2[0, k, q] * stage1[row, j]
    for m in range(n):
        s1 = 0.0
        s2 = 0.0
        for j in range(n):
            s1 += image1[j] * stage2[j, m]
            s2 += image2[j] * stage2[j, m]
        beta1[m] = s1
        beta2[m] = s2


PROJECTED_PROFILES_SIGNATURE = (
    "void(f8, f8[:], f8[:], f8[:], i8, f8[:], f8[:, :], f8[:, :], f8[:, :], f8[:], f8[:])"
)
"""The numba signature :func:`projected_profiles` is compiled for (zform/kernels/build.py)."""


@numba.njit(cache=False, inline="always")
def _goal_into(
    offsets: np.ndarray, index: int, slot: int, hold: np.ndarray, out: np.ndarray
) -> None:
    """The goal of ``slot`` in shape ``index`` (ShapeSchedule.goal), ``hold`` where slot < 0."""
    if slot < 0:
        for i in range(out.shape[0]):
            out[i] = hold[i]
        return
    s = min(max(index, 0), offsets.shape[0] - 1)
    n = min(slot, offsets.shape[1] - 1)
    for i in range(out.shape[0]):
        out[i] = offsets[s, n, i]


@numba.njit(cache=False, inline="always")
def _next_goal_into(
    offsets: np.ndarray, slot_maps: np.ndarray, index: int, slot: int, goal: np.ndarray,
    out: np.ndarray,
) -> None:  # fmt: skip
    """G' (ShapeSchedule.next_goal): the goal of ``slot`` in the shape after ``index``
    through its slot map, ``goal`` when there is none or slot < 0."""
    nxt = index + 1
    if nxt >= offsets.shape[0] or slot < 0:
        for i in range(out.shape[0]):
            out[i] = goal[i]
        return
    nxt = min(nxt, offsets.shape[0] - 1)
    mapped = slot_maps[nxt, min(slot, offsets.shape[1] - 1)]
    for i in range(out.shape[0]):
        out[i] = offsets[nxt, mapped, i]


@numba.njit(cache=False, inline="always")
def _relabel(slot: int, since: int, until: int, slot_maps: np.ndarray) -> int:
    """A slot number of shape ``since`` as the same slot of shape ``until``
    (ShapeSchedule.relabel); -1 stays -1. A number beyond the shape's slots is left as it
    is (no slot map can move it)."""
    out = slot
    for k in range(max(since + 1, 1), min(until, slot_maps.shape[0] - 1) + 1):
        if out < 0 or out >= slot_maps.shape[1]:
            break
        out = slot_maps[k, out]
    return out


def neighbourhood(
    t: float,
    shape_index: np.ndarray,
    point: np.ndarray,
    point_time: np.ndarray,
    slot: np.ndarray,
    hazard: np.ndarray,
    waiting: np.ndarray,
    nb_slot: np.ndarray,
    nb_t0: np.ndarray,
    nb_point: np.ndarray,
    nb_hold: np.ndarray,
    nb_role: np.ndarray,
    nb_give: np.ndarray,
    nb_take: np.ndarray,
    max_hold_hops: int,
    offsets: np.ndarray,
    slot_maps: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    kind: int,
    snap_breaks: np.ndarray,
    snap_data: np.ndarray,
    tail_speed: float,
    q: np.ndarray,
    goal: np.ndarray,
    goal_next: np.ndarray,
    trade_goal: np.ndarray,
    sender_index: np.ndarray,
    slot_j: np.ndarray,
    give_j: np.ndarray,
    take_j: np.ndarray,
    goal_j: np.ndarray,
    q_j: np.ndarray,
    trade_goal_j: np.ndarray,
    goal_next_j: np.ndarray,
) -> None:
    """The shape points of a replan at t (AgentBatch.plan), for B robots and K senders.

    Own, per robot: its shape point ``point`` (B, 4), known at ``point_time``, moved on by
    eq. (8) toward the goal of its ``slot`` (or held, while ``hazard`` or ``waiting``) into
    ``q``; the goal it heads for ``goal``, the next shape's ``goal_next`` and the goal its
    trades compare ``trade_goal`` (B, 4).

    Per sender heard: the shape its message numbers slots in ``sender_index`` (B, K); its
    slot and trade slots in the shape in force now (``slot_j``) and in the robot's own
    ``shape_index`` (``give_j``, ``take_j``); its goal, shape point now, the goal its trades
    compare and its next goal (B, K, 4), from its broadcast ``nb_*`` fields (zeros for the
    virtual leader, whose offset is none). A holding sender (``nb_hold`` > 0) stays at its
    broadcast point; one within ``max_hold_hops`` of a dead robot offers that point in trades.
    """
    index = _active(starts, t)
    scratch = np.empty(point.shape[1])
    for b in range(point.shape[0]):
        frozen = hazard[b] or waiting[b]
        if frozen:
            scratch[:] = point[b]
        else:
            _goal_into(offsets, index, slot[b], point[b], scratch)
        _advance_row(point[b], scratch, point_time[b], t, starts, ends, kind, snap_breaks,
                     snap_data, tail_speed, q[b])  # fmt: skip
        _goal_into(offsets, index, slot[b], q[b], scratch)  # the slot's goal
        for i in range(point.shape[1]):
            goal[b, i] = q[b, i] if frozen else scratch[i]
            trade_goal[b, i] = q[b, i] if hazard[b] else scratch[i]
        if hazard[b]:
            goal_next[b] = q[b]
        else:
            _next_goal_into(offsets, slot_maps, index, slot[b], goal[b], goal_next[b])
        for k in range(nb_slot.shape[1]):
            sent_in = _active(starts, nb_t0[b, k])
            sender_index[b, k] = sent_in
            sj = _relabel(nb_slot[b, k], sent_in, index, slot_maps)
            slot_j[b, k] = sj
            give_j[b, k] = _relabel(nb_give[b, k], sent_in, shape_index[b], slot_maps)
            take_j[b, k] = _relabel(nb_take[b, k], sent_in, shape_index[b], slot_maps)
            virtual = nb_role[b, k] == ROLE_VIRTUAL
            if virtual:
                scratch[:] = 0.0
            else:
                _goal_into(offsets, index, sj, nb_point[b, k], scratch)  # the slot's goal
            if nb_hold[b, k] > 0:
                goal_j[b, k] = nb_point[b, k]
            else:
                goal_j[b, k] = scratch
            _advance_row(nb_point[b, k], goal_j[b, k], nb_t0[b, k], t, starts, ends, kind,
                         snap_breaks, snap_data, tail_speed, q_j[b, k])  # fmt: skip
            if virtual:
                q_j[b, k] = 0.0
                goal_next_j[b, k] = 0.0
            else:
                _next_goal_into(offsets, slot_maps, index, sj, goal_j[b, k], goal_next_j[b, k])
            if 0 < nb_hold[b, k] <= max_hold_hops:
                trade_goal_j[b, k] = q_j[b, k]
            else:
                trade_goal_j[b, k] = scratch


NEIGHBOURHOOD_SIGNATURE = (
    "void(f8, i8[:], f8[:, :], f8[:], i8[:], b1[:], b1[:], i8[:, :], f8[:, :], f8[:, :, :], "
    "i8[:, :], i8[:, :], i8[:, :], i8[:, :], i8, f8[:, :, :], i8[:, :], f8[:], f8[:], i8, "
    "f8[:], f8[:, :], f8, f8[:, :], f8[:, :], f8[:, :], f8[:, :], i8[:, :], i8[:, :], "
    "i8[:, :], i8[:, :], f8[:, :, :], f8[:, :, :], f8[:, :, :], f8[:, :, :])"
)
"""The numba signature :func:`neighbourhood` is compiled for (zform/kernels/build.py)."""

PROFILES_SIGNATURE = (
    "void(f8[:], f8[:], f8[:], f8[:], i8, f8[:], f8[:, :], f8[:, :, :], f8[:, :, :])"
)
"""The numba signature :func:`profiles` is compiled for (zform/kernels/build.py)."""

ADVANCE_SIGNATURE = (
    "void(f8[:, :], f8[:, :], f8[:], f8[:], f8[:], f8[:], i8, f8[:], f8[:, :], f8, f8[:, :])"
)
"""The numba signature :func:`advance` is compiled for (zform/kernels/build.py)."""
