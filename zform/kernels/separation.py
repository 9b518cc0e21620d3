"""The separation layer's check (docs/safety.md §2-4), as loops over scalars, for numba.

:func:`check` is what :meth:`zform.team.separation.SeparationLayer.apply` asks of every replan:
the robot's new plan and each neighbour's last plan sampled on the layer's steps, the margin
D_ij of every neighbour, and whether the plan breaks a barrier (a neighbour's or the flight
box's) anywhere over the horizon. As numpy calls on (B, K, S, 3) arrays this was about a
hundred calls per replan whatever B is, and the largest part of the simulator's time in the
layer; as loops it is a few thousand multiply-adds per robot.

The arithmetic follows :mod:`zform.team.separation` formula by formula (``predict``,
``SeparationConfig.margin``, ``_barrier_bounds``, ``_wall_bounds``); numba neither contracts
nor reorders floating-point operations without ``fastmath``, so the two agree to rounding
(tests/test_kernels.py checks them against each other).

This module is compiled ahead of time into :mod:`zform.kernels._compiled` when zform is
built (zform/kernels/build.py), so the processes that run it never import numba; see
:mod:`zform.kernels`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from zform.kernels.layout import (
    BOX_MAX,
    BOX_MIN,
    CLOCK,
    DEVIATION,
    GAIN,
    MONITOR_CLOCK,
    MONITOR_DEVIATION,
    MONITOR_HORIZON,
    MONITOR_MAX_AGE,
    MONITOR_PERIOD,
    MONITOR_TRACKING,
    SEPARATION,
    TOLERANCE,
    TRACKING,
    WALL_MARGIN,
)


@numba.njit(cache=False, inline="always")
def _basis(u: float, basis: np.ndarray, at: int) -> None:
    """The monomials u^m and their first two derivatives, m = 0..n-1, into ``basis[at]``
    (3, n), as zform.team.separation.time_basis builds them (powers by repeated products)."""
    n = basis.shape[-1]
    basis[at, 0, 0] = 1.0
    basis[at, 1, 0] = 0.0
    basis[at, 2, 0] = 0.0
    for m in range(1, n):
        basis[at, 0, m] = basis[at, 0, m - 1] * u
        basis[at, 1, m] = m * basis[at, 0, m - 1]
        basis[at, 2, m] = (m * (m - 1.0)) * basis[at, 0, m - 2] if m >= 2 else 0.0


@numba.njit(cache=False, inline="always")
def _evaluate(
    coefficients: np.ndarray,
    r: int,
    j: int,
    basis: np.ndarray,
    at: int,
    out_p: np.ndarray,
    out_v: np.ndarray,
    out_a: np.ndarray,
    r_out: int,
    j_out: int,
    s_out: int,
) -> None:
    """Position, velocity and acceleration of the position axes of plan ``coefficients[r, j]``
    on ``basis[at]``, into ``out_*[r_out, j_out, s_out]``.

    Each sum runs over the monomials in order; the nine sums go on side by side, so none
    waits for the one before."""
    p0 = p1 = p2 = v0 = v1 = v2 = a0 = a1 = a2 = 0.0
    for m in range(basis.shape[-1]):
        bp = basis[at, 0, m]
        bv = basis[at, 1, m]
        ba = basis[at, 2, m]
        c0 = coefficients[r, j, 0, m]
        c1 = coefficients[r, j, 1, m]
        c2 = coefficients[r, j, 2, m]
        p0 += bp * c0
        p1 += bp * c1
        p2 += bp * c2
        v0 += bv * c0
        v1 += bv * c1
        v2 += bv * c2
        a0 += ba * c0
        a1 += ba * c1
        a2 += ba * c2
    out_p[r_out, j_out, s_out, 0] = p0
    out_p[r_out, j_out, s_out, 1] = p1
    out_p[r_out, j_out, s_out, 2] = p2
    out_v[r_out, j_out, s_out, 0] = v0
    out_v[r_out, j_out, s_out, 1] = v1
    out_v[r_out, j_out, s_out, 2] = v2
    out_a[r_out, j_out, s_out, 0] = a0
    out_a[r_out, j_out, s_out, 1] = a1
    out_a[r_out, j_out, s_out, 2] = a2


def check(
    alpha: np.ndarray,
    neighbour_coefficients: np.ndarray,
    neighbour_age: np.ndarray,
    mask: np.ndarray,
    steps: np.ndarray,
    horizon: float,
    params: np.ndarray,
    own_p: np.ndarray,
    own_v: np.ndarray,
    own_a: np.ndarray,
    pj: np.ndarray,
    vj: np.ndarray,
    aj: np.ndarray,
    margin: np.ndarray,
    bad: np.ndarray,
) -> None:
    """Sample the plans and check every barrier over the horizon, for B robots.

    Inputs: ``alpha`` (B, 1, 4, n) the QP's new plans (local time 0 = now);
    ``neighbour_coefficients`` (B, K, 4, n) last plans heard and ``neighbour_age`` (B, K) their
    ages, s; ``mask`` (B, K) the senders to keep apart from; ``steps`` (S,) sample offsets, s,
    all inside the horizon; ``horizon`` t_h, s; ``params`` the configuration
    (zform.kernels.layout).

    Outputs, written in place: ``own_p``, ``own_v``, ``own_a`` (B, 1, S, 3) the new plans on
    the steps; ``pj``, ``vj``, ``aj`` (B, K, S, 3) the neighbours' predictions, continued past their
    horizons at their end velocity (zeros in rows without any neighbour to keep apart from);
    ``margin`` (B, K) D_ij (0 in those rows); ``bad`` (B,) a barrier is broken by more than the
    tolerance.

    Indices only, no array views inside the loops: a view costs a reference count each.
    """
    rows, senders = mask.shape
    count = steps.shape[0]
    n = alpha.shape[-1]
    k = params[GAIN]
    tol = params[TOLERANCE]
    # The own plans' basis is the same in every row (age 0 on the steps): built once.
    own_basis = np.empty((count, 3, n))
    for s in range(count):
        _basis(steps[s], own_basis, s)
    basis = np.empty((1, 3, n))
    for r in range(rows):
        broken = False
        for s in range(count):
            _evaluate(alpha, r, 0, own_basis, s, own_p, own_v, own_a, r, 0, s)
            for i in range(3):
                p = own_p[r, 0, s, i]
                v = own_v[r, 0, s, i]
                a = own_a[r, 0, s, i]
                # The flight box (_wall_bounds): h = p - lo >= 0 and h = hi - p >= 0.
                lo = -2.0 * k * v - k * k * (p - (params[BOX_MIN + i] + params[WALL_MARGIN]))
                hi = -2.0 * k * v + k * k * ((params[BOX_MAX + i] - params[WALL_MARGIN]) - p)
                hi = max(hi, lo)
                if a < lo - tol or a > hi + tol:
                    broken = True
        heard = False
        for j in range(senders):
            if mask[r, j]:
                heard = True
        for j in range(senders):
            age = neighbour_age[r, j]
            for s in range(count):
                u = age + steps[s]
                beyond = max(u - horizon, 0.0)
                if not heard:
                    for i in range(3):
                        pj[r, j, s, i] = 0.0
                        vj[r, j, s, i] = 0.0
                        aj[r, j, s, i] = 0.0
                    continue
                _basis(min(u, horizon), basis, 0)
                _evaluate(neighbour_coefficients, r, j, basis, 0, pj, vj, aj, r, j, s)
                if beyond > 0.0:
                    for i in range(3):
                        pj[r, j, s, i] = pj[r, j, s, i] + beyond * vj[r, j, s, i]
                        aj[r, j, s, i] = 0.0
            if not heard:
                margin[r, j] = 0.0
                continue
            speed = math.sqrt(
                vj[r, j, 0, 0] * vj[r, j, 0, 0]
                + vj[r, j, 0, 1] * vj[r, j, 0, 1]
                + vj[r, j, 0, 2] * vj[r, j, 0, 2]
            )
            margin[r, j] = (
                params[SEPARATION]
                + 2.0 * params[TRACKING]
                + 0.5 * params[DEVIATION] * max(age, 0.0) ** 2
                + speed * params[CLOCK]
            )
            if not mask[r, j]:
                continue
            for s in range(count):
                if _barrier_broken(own_p, own_v, own_a, pj, vj, aj, r, j, s, margin[r, j], k, tol):
                    broken = True
        bad[r] = broken


@numba.njit(cache=False, inline="always")
def _barrier_broken(
    own_p: np.ndarray,
    own_v: np.ndarray,
    own_a: np.ndarray,
    pj: np.ndarray,
    vj: np.ndarray,
    aj: np.ndarray,
    r: int,
    j: int,
    s: int,
    margin: float,
    k: float,
    tol: float,
) -> bool:
    """Whether robot r's plan at step s breaks its barrier with neighbour j
    (``h'' + 2 k h' + k^2 h >= 0``, h = |p - pj| - margin; _barrier_bounds)."""
    d0 = own_p[r, 0, s, 0] - pj[r, j, s, 0]
    d1 = own_p[r, 0, s, 1] - pj[r, j, s, 1]
    d2 = own_p[r, 0, s, 2] - pj[r, j, s, 2]
    e0 = own_v[r, 0, s, 0] - vj[r, j, s, 0]
    e1 = own_v[r, 0, s, 1] - vj[r, j, s, 1]
    e2 = own_v[r, 0, s, 2] - vj[r, j, s, 2]
    dist = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-6)
    n0 = d0 / dist
    n1 = d1 / dist
    n2 = d2 / dist
    h = dist - margin
    hd = n0 * e0 + n1 * e1 + n2 * e2
    tangential = ((e0 * e0 + e1 * e1 + e2 * e2) - hd * hd) / dist
    bound = (
        (n0 * aj[r, j, s, 0] + n1 * aj[r, j, s, 1] + n2 * aj[r, j, s, 2])
        - tangential
        - 2.0 * k * hd
        - k * k * h
    )
    lhs = n0 * own_a[r, 0, s, 0] + n1 * own_a[r, 0, s, 1] + n2 * own_a[r, 0, s, 2]
    return lhs < bound - tol


def positions(coefficients: np.ndarray, age: np.ndarray, horizon: float, out: np.ndarray) -> None:
    """Where plans ``coefficients`` (B, K, 4, n) put their senders at ``age`` (B, K), s, past
    the horizon on at the end velocity (zform.team.separation.predict at one time): into
    ``out`` (B, K, 3)."""
    rows, senders = age.shape
    n = coefficients.shape[-1]
    basis = np.empty((1, 3, n))
    velocity = np.empty((rows, senders, 1, 3))
    acceleration = np.empty((rows, senders, 1, 3))
    sample = np.empty((rows, senders, 1, 3))
    for r in range(rows):
        for j in range(senders):
            u = age[r, j]
            _basis(min(u, horizon), basis, 0)
            _evaluate(coefficients, r, j, basis, 0, sample, velocity, acceleration, r, j, 0)
            beyond = max(u - horizon, 0.0)
            for i in range(3):
                p = sample[r, j, 0, i]
                if beyond > 0.0:
                    p = p + beyond * velocity[r, j, 0, i]
                out[r, j, i] = p


def monitor(
    t: float,
    t0: np.ndarray,
    seq: np.ndarray,
    position: np.ndarray,
    coefficients: np.ndarray,
    mask: np.ndarray,
    own_reference: np.ndarray,
    estimate: np.ndarray,
    params: np.ndarray,
    held_coefficients: np.ndarray,
    held_t0: np.ndarray,
    held_seq: np.ndarray,
    stale: np.ndarray,
    future_stamps: np.ndarray,
    mispredicted: np.ndarray,
    max_prediction_error: np.ndarray,
    off_plan: np.ndarray,
    max_off_plan: np.ndarray,
) -> None:
    """The layer's assumptions at one replan at ``t``, for B robots
    (zform.team.separation.AssumptionMonitor.check).

    ``t0``, ``seq``, ``position``, ``coefficients`` (B, K, ...) the plans held now, ``mask``
    (B, K) the neighbours kept apart from, ``own_reference`` and ``estimate`` (B, 3) the
    robot's plan now and its state estimate; ``held_*`` the plans held at the replan before,
    updated in place to these; the counters (B,) are added to in place.

    A maximum becomes NaN once a NaN distance reaches it, as numpy's maximum does.
    """
    rows, senders = mask.shape
    n = coefficients.shape[-1]
    max_age = params[MONITOR_MAX_AGE]
    clock = params[MONITOR_CLOCK]
    tracking = params[MONITOR_TRACKING]
    deviation = params[MONITOR_DEVIATION]
    horizon = params[MONITOR_HORIZON]
    early = -(clock + params[MONITOR_PERIOD])
    basis = np.empty((1, 3, n))
    then = np.empty((1, 1, 1, 3))
    velocity = np.empty((1, 1, 1, 3))
    acceleration = np.empty((1, 1, 1, 3))
    for r in range(rows):
        for j in range(senders):
            if mask[r, j]:
                age = t - t0[r, j]
                if age > max_age:
                    stale[r] += 1
                if age < early:
                    future_stamps[r] += 1
                if seq[r, j] != held_seq[r, j] and held_seq[r, j] >= 0 and t0[r, j] > held_t0[r, j]:
                    # A new plan: was its sender where its previous plan said it would be?
                    dt = t0[r, j] - held_t0[r, j]
                    _basis(min(dt, horizon), basis, 0)
                    _evaluate(
                        held_coefficients, r, j, basis, 0, then, velocity, acceleration, 0, 0, 0
                    )
                    beyond = max(dt - horizon, 0.0)
                    e0 = position[r, j, 0] - (then[0, 0, 0, 0] + beyond * velocity[0, 0, 0, 0])
                    e1 = position[r, j, 1] - (then[0, 0, 0, 1] + beyond * velocity[0, 0, 0, 1])
                    e2 = position[r, j, 2] - (then[0, 0, 0, 2] + beyond * velocity[0, 0, 0, 2])
                    error = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                    speed = math.sqrt(
                        velocity[0, 0, 0, 0] * velocity[0, 0, 0, 0]
                        + velocity[0, 0, 0, 1] * velocity[0, 0, 0, 1]
                        + velocity[0, 0, 0, 2] * velocity[0, 0, 0, 2]
                    )
                    bound = 2.0 * tracking + 0.5 * deviation * dt**2 + speed * clock
                    if error > bound:
                        mispredicted[r] += 1
                    max_prediction_error[r] = _maximum(max_prediction_error[r], error)
        o0 = estimate[r, 0] - own_reference[r, 0]
        o1 = estimate[r, 1] - own_reference[r, 1]
        o2 = estimate[r, 2] - own_reference[r, 2]
        off = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        if off > tracking:
            off_plan[r] += 1
        max_off_plan[r] = _maximum(max_off_plan[r], off)
        for j in range(senders):
            if seq[r, j] >= 0:
                for i in range(3):
                    for m in range(n):
                        held_coefficients[r, j, i, m] = coefficients[r, j, i, m]
                held_t0[r, j] = t0[r, j]
                held_seq[r, j] = seq[r, j]


@numba.njit(cache=False, inline="always")
def _maximum(a: float, b: float) -> float:
    """numpy's maximum of two floats: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


POSITIONS_SIGNATURE = "void(f8[:, :, :, :], f8[:, :], f8, f8[:, :, :])"
"""The numba signature :func:`positions` is compiled for."""

MONITOR_SIGNATURE = (
    "void(f8, f8[:, :], i8[:, :], f8[:, :, :], f8[:, :, :, :], b1[:, :], f8[:, :], f8[:, :], "
    "f8[:], f8[:, :, :, :], f8[:, :], i8[:, :], i8[:], i8[:], i8[:], f8[:], i8[:], f8[:])"
)
"""The numba signature :func:`monitor` is compiled for."""

CHECK_SIGNATURE = (
    "void(f8[:, :, :, :], f8[:, :, :, :], f8[:, :], b1[:, :], f8[:], f8, f8[:], "
    "f8[:, :, :, :], f8[:, :, :, :], f8[:, :, :, :], f8[:, :, :, :], f8[:, :, :, :], "
    "f8[:, :, :, :], "
    "f8[:, :], b1[:])"
)
"""The numba signature :func:`check` is compiled for (zform/kernels/build.py)."""
