"""The row-stochastic confidence matrix C (paper Sect. II-B).

Robot i weighs its neighbours ``j in N_i`` with ``c_ij >= 0``, ``sum_j c_ij = 1``.
The leader's row (real leader) is ``e_leader`` (``c_11 = 1``); followers have
``c_ii = 0``. Neighbourhoods come from the communication range h (A3):
``j in N_i`` iff ``||r_i - r_j|| <= h``.

A follower with no neighbour inside h gets an all-zero row: C is then *not*
row-stochastic, and the caller must decide what that robot does (hold its last
plan, fall back to the leader's broadcast, ...). :func:`orphans` finds those rows.

A replan runs these rules compiled (zform.kernels.confidence.gate, with its gating in
one pass); :func:`confidence_weights`, :func:`leader_floor_for_age` and
:func:`with_leader_floor` are their numpy form, which tests/test_kernels.py holds the
kernel to bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.distance import cdist

from zform.errors import InvalidParameter

__all__ = [
    "DISTANCE_WEIGHT_FLOOR",
    "POLICIES",
    "confidence_matrix",
    "confidence_weights",
    "is_row_stochastic",
    "orphans",
]

#: Names accepted by the ``policy`` arguments.
POLICIES = ("uniform", "distance")
#: Floor added to the raw distance weight, so a neighbour exactly at h keeps a
#: positive weight (A3 includes d = h).
DISTANCE_WEIGHT_FLOOR = 1e-3


def confidence_weights(
    neighbour_mask: ArrayLike,
    distances: ArrayLike | None,
    *,
    policy: str = "uniform",
    h: float | None = None,
) -> NDArray[np.float64]:
    """Convex weights over usable neighbours, batched over leading axes.

    Parameters
    ----------
    neighbour_mask : (..., K) bool array
        Which of K possible senders are usable neighbours (self already excluded).
    distances : (..., K) array, m, or None for ``policy="uniform"``
        Only entries inside the mask are read (others may be inf / nan).
    policy : {"uniform", "distance"}
        ``"uniform"``: ``1 / |N_i|``.
        ``"distance"``: ``raw_j = max(0, 1 - (d_j / h)^2)^2 + DISTANCE_WEIGHT_FLOOR``,
        normalised. The bump ``(1 - (d/h)^2)^2`` is smooth, decreasing in d on [0, h]
        and reaches 0 with zero slope at h, so a neighbour entering or leaving range
        shifts the target only by ~``DISTANCE_WEIGHT_FLOOR`` instead of a uniform
        weight's ``1/|N_i|`` jump; the floor keeps every neighbour in range (d <= h,
        as A3 counts it) strictly positive. A masked neighbour beyond h gets the floor.
    h : float, m
        Range; required by ``"distance"``.

    Returns
    -------
    (..., K) array: non-negative, summing to 1 over the mask; all-zero rows where
    the mask is empty.
    """
    mask = np.asarray(neighbour_mask, dtype=bool)
    if policy not in POLICIES:
        raise InvalidParameter(f"policy must be one of {POLICIES}, got {policy!r}")
    if policy == "uniform":
        raw = mask.astype(np.float64)
    else:
        if h is None:
            raise InvalidParameter("h is required by policy 'distance'")
        hh = float(h)
        if not math.isfinite(hh) or hh <= 0.0:
            raise InvalidParameter(f"h must be finite and > 0 m, got {h!r}")
        if distances is None:
            raise InvalidParameter("distances are required by policy 'distance'")
        d = np.asarray(distances, dtype=np.float64)
        if d.shape != mask.shape:
            raise InvalidParameter(
                f"distances must have the shape of neighbour_mask {mask.shape}, got {d.shape}"
            )
        d_in = np.where(mask, d, 0.0)
        if not np.all(np.isfinite(d_in)) or np.any(d_in < 0.0):
            raise InvalidParameter("distances of masked neighbours must be finite and >= 0 m")
        bump = np.clip(1.0 - (d_in / hh) ** 2, 0.0, None) ** 2
        raw = np.where(mask, bump + DISTANCE_WEIGHT_FLOOR, 0.0)
    total = raw.sum(axis=-1, keepdims=True)
    return np.where(total > 0.0, raw / np.where(total > 0.0, total, 1.0), 0.0)


def confidence_matrix(
    positions: ArrayLike,
    h: float,
    *,
    leader: int | None = 0,
    policy: str = "uniform",
) -> NDArray[np.float64]:
    """Confidence matrix C from positions and range h (A3).

    Parameters
    ----------
    positions : (..., N, 3) or (..., N, 4) array, m (a yaw column is ignored)
    h : float, m: ``j in N_i`` iff ``||r_i - r_j|| <= h`` (inclusive)
    leader : int or None
        0-based index of the leader, whose row is ``e_leader``; ``None``: no robot
        leads (virtual leader outside the matrix), every row is a follower row.
    policy : see :func:`confidence_weights`

    Returns
    -------
    (..., N, N) array: followers have ``c_ii = 0`` and rows summing to 1, except
    orphans (no neighbour in range), whose rows are zero; see :func:`orphans`.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim < 2 or pos.shape[-1] not in (3, 4) or pos.shape[-2] < 1:
        raise InvalidParameter(f"positions must have shape (..., N, 3|4), got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise InvalidParameter("positions must be finite")
    hh = float(h)
    if not math.isfinite(hh) or hh < 0.0:
        raise InvalidParameter(f"h must be finite and >= 0 m, got {h!r}")
    n = pos.shape[-2]
    if leader is not None and (
        isinstance(leader, bool) or not isinstance(leader, int | np.integer) or not 0 <= leader < n
    ):
        raise InvalidParameter(f"leader must be None or an int in [0, {n}), got {leader!r}")
    xyz = pos[..., :3]
    if xyz.ndim == 2:
        dist = cdist(xyz, xyz)
    else:
        dist = np.linalg.norm(xyz[..., None, :, :] - xyz[..., :, None, :], axis=-1)
    mask = (dist <= hh) & ~np.eye(n, dtype=bool)  # A3, self excluded
    if policy == "distance" and hh == 0.0:
        raise InvalidParameter("h must be > 0 m for policy 'distance'")
    C = confidence_weights(mask, dist, policy=policy, h=hh if policy == "distance" else None)
    if leader is not None:
        C[..., leader, :] = 0.0
        C[..., leader, leader] = 1.0  # c_11 = 1 (Sect. II-B)
    return C


def orphans(C: ArrayLike) -> NDArray[np.bool_]:
    """(..., N) bool mask of rows of ``C`` that are all zero (followers out of range)."""
    c = np.asarray(C, dtype=np.float64)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise InvalidParameter(f"C must have shape (..., N, N), got {c.shape}")
    return np.all(c == 0.0, axis=-1)


def is_row_stochastic(C: ArrayLike, atol: float = 1e-12) -> bool:
    """True iff every entry is ``>= -atol`` and every row sums to 1 within ``atol``."""
    c = np.asarray(C, dtype=np.float64)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise InvalidParameter(f"C must have shape (..., N, N), got {c.shape}")
    if not np.all(np.isfinite(c)):
        return False
    return bool(np.all(c >= -atol) and np.all(np.abs(c.sum(axis=-1) - 1.0) <= atol))


LEADER_WEIGHT_FLOOR = 0.5
"""Default least confidence c_i,leader a follower puts on a leader it hears.

Why: at δ = 1/40 s the per-tick update of a follower coupled to other followers through an
eigenvalue λ of its follower block of C is (λ (I - ZE) + ZE) Y (eq. (7)). Its spectral
radius is 0.928 for |λ| <= 0.75 but exceeds 1 for |λ| >~ 0.83 (1.06 at λ = 0.9, p = 10,
l = 3, κ = (1, 2/3, 1/9); tests/test_consensus_stability.py). With neighbours' plans one
extra period old the margin shrinks: |λ| = 0.75 gives 1.046, |λ| = 0.5 stays at 0.928 (one
extra tick) and 0.954 (two). The uniform weights of a follower that hears n followers and
the leader put |λ| near 1 - 1/(n+1), which diverges: Theorem 3.1 holds only for δ -> 0
(docs/model.md §7). A floor of 0.5 on the leader keeps every row of the follower block at sum
<= 0.5, hence |λ| <= 0.5, with margin for up to 50 ms of extra message age.
"""


FOLLOWER_WEIGHT_BOUND = (
    0.795, 0.643, 0.525, 0.431, 0.355, 0.293, 0.242, 0.201, 0.166, 0.138, 0.114,
    0.095, 0.079, 0.066, 0.055, 0.046, 0.038, 0.032, 0.026, 0.022, 0.018,
)  # fmt: skip
"""Largest total confidence a follower may put on other followers when their plans are
``d`` plan periods older than the usual one (index d = 0..20), for the default planner
(p = 10, l = 3, κ = (1, 2/3, 1/9), t_h = 1 s, δ = 1/40 s).

Why: with neighbours' plans d periods late, the mode update of eq. (7) gains d delay states
(tests/test_consensus_stability.py builds it); the entries are the largest |λ| for which
every mode of the follower block stays at spectral radius < 0.97, found by bisection. Late
plans (lossy or slow links, a stalled CPU) must weigh less, or the formation loop itself
diverges: Study 1 at 100 ms delay collided with the fixed floor of 0.5 (BENCHMARKS.md,
faults). Recomputed in the tests.
"""


def leader_floor_for_age(
    extra_periods: ArrayLike, base: float = LEADER_WEIGHT_FLOOR
) -> NDArray[np.float64]:
    """Least leader confidence when the followers' plans are ``extra_periods`` late (>= 0).

    ``max(base, 1 - FOLLOWER_WEIGHT_BOUND[d])``, with the last entry beyond the table.
    """
    d = np.minimum(
        np.maximum(np.asarray(extra_periods, dtype=np.int64), 0), len(FOLLOWER_WEIGHT_BOUND) - 1
    )
    return np.maximum(base, 1.0 - np.asarray(FOLLOWER_WEIGHT_BOUND)[d])


def with_leader_floor(
    weights: ArrayLike, leader_mask: ArrayLike, floor: ArrayLike = LEADER_WEIGHT_FLOOR
) -> NDArray[np.float64]:
    """Raise the weight of a heard leader to at least ``floor``, rescaling the others.

    Parameters
    ----------
    weights : (..., K) row-stochastic weights (rows may be all zero)
    leader_mask : (..., K) bool, True at the leader's column where it is heard
    floor : in [0, 1], a scalar or one per row (shape ``weights.shape[:-1]``)

    Returns
    -------
    (..., K) weights, still summing to 1 per non-empty row.
    """
    f = np.asarray(floor, dtype=np.float64)
    if not np.all((f >= 0.0) & (f <= 1.0)):
        raise InvalidParameter(f"floor must be in [0, 1], got {floor!r}")
    w = np.asarray(weights, dtype=np.float64)
    floor = f[..., None] if f.ndim else f
    lead = np.asarray(leader_mask, dtype=bool)
    c_lead = np.sum(np.where(lead, w, 0.0), axis=-1, keepdims=True)
    heard = np.any(lead, axis=-1, keepdims=True)
    raise_it = heard & (c_lead < floor)
    others = 1.0 - c_lead
    scale = np.where(others > 0.0, (1.0 - floor) / np.where(others > 0.0, others, 1.0), 0.0)
    n_lead = np.maximum(np.sum(lead, axis=-1, keepdims=True), 1)
    new = np.where(lead, floor / n_lead, w * scale)
    return np.where(raise_it, new, w)
