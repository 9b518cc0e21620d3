"""Who a robot hears and how much it trusts each, for numba: the gating and the confidence
weights of a replan (AgentBatch.plan, between its safety holds and its target).

Per robot and sender: the hold level near dead or holding robots, the senders usable (fresh,
alive, not itself), who leads (the lowest-id live robot when the leader is a robot), the
neighbourhood within h (A3), the confidence weights of zform.confidence (``uniform`` or
``distance``) with the leader's floor for the followers' plan ages, the held lateness and
link age. The arithmetic follows zform.confidence and AgentBatch.plan operation by
operation, and sums as numpy's ``add.reduce`` does (:func:`_sum`), so the two agree bit for
bit (tests/test_kernels.py). Compiled ahead of time with the other kernels (zform.kernels).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from zform.kernels.layout import (
    GATE_BAD_DISTANCE,
    GATE_DISTANCE_FLOOR,
    GATE_DISTANCE_POLICY,
    GATE_HAZARD_RADIUS,
    GATE_HOLD_WAITING,
    GATE_LATE_TOLERANCE,
    GATE_LEADER_FLOOR,
    GATE_MAX_HOLD_HOPS,
    GATE_PERIOD,
    GATE_RANGE,
    GATE_RELEASE,
    GATE_ROBOT_LEADER,
    GATE_STALE,
    ROLE_FOLLOWER,
    ROLE_LEADER,
    ROLE_VIRTUAL,
)


@numba.njit(cache=False, inline="always")
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:
    """``a[lo:lo + n]``, n <= 128, summed as numpy's pairwise sum sums a block: one by one
    below 8 values, else in eight interleaved partial sums."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=False, inline="always")
def _sum(a: np.ndarray, n: int) -> float:
    """``a[:n]`` summed as numpy's ``add.reduce`` sums a row: blocks of up to 128 values
    (:func:`_block_sum`), longer rows as the sum of their two halves (the first a multiple
    of 8 long), recursively; here with an explicit stack, as a compiled kernel cannot
    inline a recursion."""
    if n <= 128:
        return _block_sum(a, 0, n)
    # Post-order walk of the halving tree: (lo, n, children done) frames, partial sums.
    frames = np.empty((64, 3), dtype=np.int64)
    values = np.empty(64)
    top = 0
    depth = 0
    frames[0, 0], frames[0, 1], frames[0, 2] = 0, n, 0
    while top >= 0:
        lo, size, done = frames[top, 0], frames[top, 1], frames[top, 2]
        if size <= 128:
            values[depth] = _block_sum(a, lo, size)
            depth += 1
            top -= 1
            continue
        half = size // 2
        half -= half % 8
        if done == 0:
            frames[top, 2] = 1
            top += 1
            frames[top, 0], frames[top, 1], frames[top, 2] = lo, half, 0
        elif done == 1:
            frames[top, 2] = 2
            top += 1
            frames[top, 0], frames[top, 1], frames[top, 2] = lo + half, size - half, 0
        else:
            depth -= 1
            values[depth - 1] = values[depth - 1] + values[depth]
            top -= 1
    return values[0]


@numba.njit(cache=False, inline="always")
def _nan_max(a: float, b: float) -> float:
    """np.maximum: NaN if either is."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


@numba.njit(cache=False, inline="always")
def _gap(p: np.ndarray, b: int, k: int, position: np.ndarray) -> float:
    """|p[b, k] - position[b]| as np.linalg.norm sums its squares."""
    dx = p[b, k, 0] - position[b, 0]
    dy = p[b, k, 1] - position[b, 1]
    dz = p[b, k, 2] - position[b, 2]
    return math.sqrt(0.0 + dx * dx + dy * dy + dz * dz)


def gate(
    t: float,
    me: np.ndarray,
    position: np.ndarray,
    waiting: np.ndarray,
    valid: np.ndarray,
    alive: np.ndarray,
    nb_position: np.ndarray,
    nb_t0: np.ndarray,
    nb_role: np.ndarray,
    nb_hold: np.ndarray,
    nb_seq: np.ndarray,
    flying_dead: np.ndarray,
    dead_position: np.ndarray,
    follower_bound: np.ndarray,
    params: np.ndarray,
    hold_level: np.ndarray,
    role: np.ndarray,
    leader_id: np.ndarray,
    lateness: np.ndarray,
    link_age: np.ndarray,
    distance: np.ndarray,
    usable: np.ndarray,
    in_range: np.ndarray,
    mask: np.ndarray,
    weights: np.ndarray,
    neighbour_count: np.ndarray,
    orphan: np.ndarray,
) -> int:
    """The gating and weights of a replan at t for B robots ``me`` at ``position`` (B, 3)
    and K senders (their broadcast fields ``nb_*`` (B, K) and ``valid``, ``alive`` masks).

    ``flying_dead`` (B, K) marks dead senders still in the air, at ``dead_position``
    (B, K, 3; non-finite components fall back to the broadcast position). Writes the hold
    level (B,) (near a dead robot 1, near a holding one its level + 1 up to the hop limit,
    else the waiting level if ``waiting``), and, if the leader is a robot, ``role`` and
    ``leader_id``; updates the held ``lateness`` and ``link_age`` in place; writes the
    senders' ``distance``, the ``usable``, ``in_range`` and weighed (``mask``) senders, the
    ``weights`` (B, K), the count of neighbours in range and who is an ``orphan``. Returns 0,
    or GATE_BAD_DISTANCE if a weighed sender's distance is not finite under the distance policy
    (then ``weights`` are not all written)."""
    k_count = valid.shape[1]
    radius = params[GATE_HAZARD_RADIUS]
    max_hops = int(params[GATE_MAX_HOLD_HOPS])
    period = params[GATE_PERIOD]
    h = params[GATE_RANGE]
    release = params[GATE_RELEASE]
    distance_policy = params[GATE_DISTANCE_POLICY] != 0.0
    raw = np.empty(k_count)
    lead = np.empty(k_count, dtype=np.bool_)
    c_lead_terms = np.empty(k_count)
    status = 0
    for b in range(me.shape[0]):
        # Safety holds near a dead robot in the air, and near a holding robot.
        relayed = max_hops + 1
        dead_near = False
        for k in range(k_count):
            d = _gap(nb_position, b, k, position)
            distance[b, k] = d
            fresh = valid[b, k] and alive[b, k] and nb_role[b, k] != ROLE_VIRTUAL
            if d < radius and k != me[b] and fresh and nb_hold[b, k] > 0:
                relayed = min(relayed, nb_hold[b, k] + 1)
            if flying_dead[b, k]:
                dx = dead_position[b, k, 0]
                dy = dead_position[b, k, 1]
                dz = dead_position[b, k, 2]
                dx = (dx if math.isfinite(dx) else nb_position[b, k, 0]) - position[b, 0]
                dy = (dy if math.isfinite(dy) else nb_position[b, k, 1]) - position[b, 1]
                dz = (dz if math.isfinite(dz) else nb_position[b, k, 2]) - position[b, 2]
                if math.sqrt(0.0 + dx * dx + dy * dy + dz * dz) < radius:
                    dead_near = True
        level = relayed if relayed <= max_hops else 0
        if dead_near:
            level = 1
        if level > 0:
            hold_level[b] = level
        else:
            hold_level[b] = int(params[GATE_HOLD_WAITING]) if waiting[b] else 0

        # Who leads: the lowest-id live robot when the leader is a robot (failover).
        if params[GATE_ROBOT_LEADER] != 0.0:
            first = 0
            for k in range(k_count):
                if (alive[b, k] and nb_seq[b, k] >= 0 and k >= 1) or k == me[b]:
                    first = k
                    break
            leader_id[b] = first
            role[b] = ROLE_LEADER if first == me[b] else ROLE_FOLLOWER

        # The neighbourhood N_i within h (A3); the virtual leader is never range-gated.
        heard = False
        count = 0
        now_late = 0.0
        age_now = 0.0
        for k in range(k_count):
            age = t - nb_t0[b, k]
            ok = valid[b, k] and alive[b, k] and age <= params[GATE_STALE] and k != me[b]
            usable[b, k] = ok
            virtual = nb_role[b, k] == ROLE_VIRTUAL
            near = ok and not virtual and distance[b, k] <= h
            in_range[b, k] = near
            weighed = near or (ok and virtual)
            mask[b, k] = weighed
            heard = heard or weighed
            count += 1 if near else 0
            leader_col = weighed and (virtual or nb_role[b, k] == ROLE_LEADER)
            lead[k] = leader_col
            late = age / period - 1.0 - params[GATE_LATE_TOLERANCE]
            now_late = _nan_max(now_late, late if near and not leader_col else 0.0)
            age_now = _nan_max(age_now, age if near else 0.0)
            if not weighed:
                raw[k] = 0.0
            elif distance_policy:
                dk = 0.0 if virtual else distance[b, k]
                if not math.isfinite(dk) or dk < 0.0:
                    status = GATE_BAD_DISTANCE
                ratio = dk / h
                bump = max(1.0 - ratio * ratio, 0.0)
                raw[k] = bump * bump + params[GATE_DISTANCE_FLOOR]
            else:
                raw[k] = 1.0
        neighbour_count[b] = count
        orphan[b] = not heard and role[b] != ROLE_LEADER
        # Held, and released slowly (AgentBatch.plan).
        lateness[b] = _nan_max(math.ceil(now_late), lateness[b] - release)
        link_age[b] = _nan_max(age_now, link_age[b] - release * period)

        # Convex weights over the weighed senders, then the leader's floor for the age.
        total = _sum(raw, k_count)
        n_lead = 0
        for k in range(k_count):
            weights[b, k] = raw[k] / total if total > 0.0 else 0.0
        for k in range(k_count):
            c_lead_terms[k] = weights[b, k] if lead[k] else 0.0
            n_lead += 1 if lead[k] else 0
        ceiling = math.ceil(lateness[b])
        d = 0 if ceiling != ceiling else int(ceiling)
        d = min(max(d, 0), follower_bound.shape[0] - 1)
        floor = max(params[GATE_LEADER_FLOOR], 1.0 - follower_bound[d])
        c_lead = _sum(c_lead_terms, k_count)
        if n_lead > 0 and c_lead < floor:
            others = 1.0 - c_lead
            scale = (1.0 - floor) / others if others > 0.0 else 0.0
            for k in range(k_count):
                weights[b, k] = floor / max(n_lead, 1) if lead[k] else weights[b, k] * scale
    return status


GATE_SIGNATURE = (
    "i8(f8, i8[:], f8[:, :], b1[:], b1[:, :], b1[:, :], f8[:, :, :], f8[:, :], i8[:, :], "
    "i8[:, :], i8[:, :], b1[:, :], f8[:, :, :], f8[:], f8[:], i8[:], i8[:], i8[:], f8[:], "
    "f8[:], f8[:, :], b1[:, :], b1[:, :], b1[:, :], f8[:, :], i8[:], b1[:])"
)
"""The numba signature :func:`gate` is compiled for (zform/kernels/build.py)."""
