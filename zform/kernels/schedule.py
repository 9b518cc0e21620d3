"""The shape schedule's arithmetic of a replan (zform.team.schedule), for numba: eq. (8)'s
shape point update (ShapeSchedule.advance) and the interpolation profiles over the horizon
(ShapeSchedule.horizon_profiles, before their projection).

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

from zform.kernels.layout import PROGRESS_LINEAR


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
        index = _active(starts, t_to[r])
        b_from = _b(kind, starts, ends, snap_breaks, snap_data, index, t_from[r])
        b_to = _b(kind, starts, ends, snap_breaks, snap_data, index, t_to[r])
        denom = 1.0 - b_from
        g0 = goal[r, 0] - q[r, 0]
        g1 = goal[r, 1] - q[r, 1]
        g2 = goal[r, 2] - q[r, 2]
        if denom > 1e-12:
            beta = (b_to - b_from) / denom
        else:
            gap = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            step = tail_speed * max(t_to[r] - t_from[r], 0.0)
            beta = min(1.0, step / max(gap, 1e-12))
        for i in range(q.shape[1]):
            out[r, i] = q[r, i] + beta * (goal[r, i] - q[r, i])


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
    changes = starts.shape[0]
    count = beta1.shape[1]
    for r in range(t.shape[0]):
        index = _active(starts, t[r])
        b_now = _b(kind, starts, ends, snap_breaks, snap_data, index, t[r])
        if 1.0 - b_now > 1e-12:
            denom = max(1.0 - b_now, 1e-12)
            _b_derivatives(kind, starts, ends, snap_breaks, snap_data, index, t[r], nodes,
                           beta1, r)  # fmt: skip
            for k in range(count):
                for q in range(nodes.shape[0]):
                    value = beta1[r, k, q]
                    if k == 0:
                        value = value - b_now
                    beta1[r, k, q] = value / denom
        else:
            beta1[r] = 0.0
        if index + 1 < changes:
            _b_derivatives(kind, starts, ends, snap_breaks, snap_data, index + 1, t[r], nodes,
                           beta2, r)  # fmt: skip
        else:
            beta2[r] = 0.0


PROFILES_SIGNATURE = (
    "void(f8[:], f8[:], f8[:], f8[:], i8, f8[:], f8[:, :], f8[:, :, :], f8[:, :, :])"
)
"""The numba signature :func:`profiles` is compiled for (zform/kernels/build.py)."""

ADVANCE_SIGNATURE = (
    "void(f8[:, :], f8[:, :], f8[:], f8[:], f8[:], f8[:], i8, f8[:], f8[:, :], f8, f8[:, :])"
)
"""The numba signature :func:`advance` is compiled for (zform/kernels/build.py)."""
