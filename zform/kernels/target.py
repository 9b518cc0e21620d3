"""The follower's target of a replan, for numba (AgentBatch.plan, Sect. III-B): the
neighbours' plans moved to this replan's time and weighed by confidence, plus the shape
terms over the horizon (docs/model.md §1, §6).

τ_i = Σ_j c_ij (α_j - γ_ij): each weighed neighbour's plan re-expressed about now by the
Taylor shift of zform.polynomials.shift (its binomial and exponent tables), summed with
its weight; then the shape terms, ``dq e_0 + dg β1 + dn β2`` with dq, dg, dn the robot's own
shape point, goal step and next-goal step less the neighbours' weighed ones. Plans too late
to shift (AgentBatch._target) come in already continued. The sums run over the
senders one by one, where numpy's einsum may group them otherwise: the two agree to
rounding (tests/test_kernels.py). Compiled ahead of time with the other kernels
(zform.kernels).
"""

from __future__ import annotations

import math

import numpy as np


def target(
    c: np.ndarray,
    coefficients: np.ndarray,
    age: np.ndarray,
    weighed: np.ndarray,
    late: np.ndarray,
    continued: np.ndarray,
    binom: np.ndarray,
    exponent: np.ndarray,
    q: np.ndarray,
    goal: np.ndarray,
    goal_next: np.ndarray,
    q_j: np.ndarray,
    goal_j: np.ndarray,
    goal_next_j: np.ndarray,
    beta1: np.ndarray,
    beta2: np.ndarray,
    shape_terms: bool,
    tau: np.ndarray,
    dq: np.ndarray,
    dg: np.ndarray,
    dn: np.ndarray,
) -> None:
    """Targets ``tau`` (B, A, P) of B robots from K senders' plans ``coefficients``
    (B, K, A, P), ``age`` (B, K) s old, weighed by ``c`` (B, K) where ``weighed``; rows
    ``late`` are taken from ``continued`` instead of shifted. Writes the shape-term weights
    ``dq``, ``dg``, ``dn`` (B, A) from the shape points and goals (B, A) and (B, K, A), and
    adds ``dq e_0 + dg β1 + dn β2`` (``beta1``, ``beta2`` (P,)) to the target if
    ``shape_terms`` (else the caller adds its own, as the heading frame does)."""
    axes = coefficients.shape[2]
    p = coefficients.shape[3]
    powers = np.empty(p)
    row = np.empty(p)
    for b in range(c.shape[0]):
        for a in range(axes):
            for m in range(p):
                tau[b, a, m] = 0.0
        for k in range(c.shape[1]):
            if not weighed[b, k]:
                continue
            weight = c[b, k]
            if not late[b, k]:
                for m in range(p):
                    powers[m] = math.pow(age[b, k], float(m))
            for a in range(axes):
                if late[b, k]:
                    for m in range(p):
                        row[m] = continued[b, k, a, m]
                else:
                    for j in range(p):
                        s = 0.0
                        for i in range(p):
                            s += binom[j, i] * powers[exponent[j, i]] * coefficients[b, k, a, i]
                        row[j] = s
                for m in range(p):
                    tau[b, a, m] += weight * row[m]
        for a in range(axes):
            sq = 0.0
            sg = 0.0
            sn = 0.0
            for k in range(c.shape[1]):
                sq += c[b, k] * q_j[b, k, a]
                sg += c[b, k] * (goal_j[b, k, a] - q_j[b, k, a])
                sn += c[b, k] * (goal_next_j[b, k, a] - goal_j[b, k, a])
            dq[b, a] = q[b, a] - sq
            dg[b, a] = (goal[b, a] - q[b, a]) - sg
            dn[b, a] = (goal_next[b, a] - goal[b, a]) - sn
            if shape_terms:
                tau[b, a, 0] += dq[b, a]
                for m in range(p):
                    tau[b, a, m] += dg[b, a] * beta1[m] + dn[b, a] * beta2[m]


TARGET_SIGNATURE = (
    "void(f8[:, :], f8[:, :, :, :], f8[:, :], b1[:, :], b1[:, :], f8[:, :, :, :], f8[:, :], "
    "i8[:, :], f8[:, :], f8[:, :], f8[:, :], f8[:, :, :], f8[:, :, :], f8[:, :, :], f8[:], "
    "f8[:], b1, f8[:, :, :], f8[:, :], f8[:, :], f8[:, :])"
)
"""The numba signature :func:`target` is compiled for (zform/kernels/build.py)."""
