"""Analysis of the plan-consensus iteration of Theorem 3.1 (paper Sect. III-B, eq. (7)).

Every delta seconds each follower i replans ``alpha_i = (I - Z E) tau_i + Z d_i`` with
``tau_i = sum_j c_ij (alpha_j - gamma_ij)`` (docs/model.md §1 sign) from its neighbours'
previous plans shifted by delta, and with continuity values ``d_i = E Y alpha_i`` taken
from its OWN previous plan evaluated at delta (the idealised update: every robot tracks its
plan perfectly).  Stacking the N robots' coefficients of one axis gives

    A(k+1) = M A(k) - L T G(k),     G(k+1) = T G(k),
    M = (C kron (I - Z E) + I kron Z E) T,   L = (C - I) kron (I - Z E),   T = I kron Y(delta),

where G stacks ``gamma_{1,j}``, the coefficients of ``s_{1,j} = x_j - x_1`` (robot j's offset
from the leader).  The paper writes ``+ L T G``: with docs/model.md §1 (``s_ij = x_j - x_i``,
``gamma_ij = gamma_1j - gamma_1i``) the forcing term enters with a minus sign, and the
consensus it reaches is ``alpha_i = alpha_1 + gamma_{1,i}`` (followers' plans equal the
leader's plan shifted by their offsets, not mirrored).

What the analysis shows (docs/model.md §7):

* delta -> 0 (T = I): ``I - Z E`` and ``Z E`` are complementary projectors, so the spectrum
  of M is {1 (N l times, semisimple: the continuity values never change)} together with the
  eigenvalues of C (each p + 1 - l times).  The iteration converges iff ``C^k`` converges,
  at the rate of C's largest non-unit eigenvalue, and with a leader row it converges to
  ``alpha_i = (I - Z E)(alpha_1 + gamma_1i) + Z E alpha_i(0)``: consensus on the trajectory
  when the followers' initial derivatives agree with the formation.
* delta > 0: the leader's block is Y (all eigenvalues 1), so rho(M) >= 1 and the
  coefficients themselves do not converge unless the leader hovers.  The quantity that
  matters is the consensus error ``alpha_i - alpha_1 - gamma_1i``, which evolves by M
  restricted to the followers; its spectral radius is not covered by the proof and is
  measured here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidParameter
from zform.polynomials import continuity_matrix, shift_matrix

__all__ = [
    "ConsensusReport",
    "consensus_errors",
    "consensus_report",
    "empirical_rate",
    "iterate",
    "spectral_radius",
    "update_matrices",
]

FloatArray = NDArray[np.float64]

#: Row-sum / leader-row tolerance of the confidence matrix.
ROW_TOLERANCE = 1e-12
#: Distance to 1 below which an eigenvalue counts as a unit (invariant) eigenvalue.
UNIT_EIGENVALUE_TOLERANCE = 1e-6
#: Relative floor under which differences are ignored by :func:`empirical_rate`.
RATE_FLOOR = 1e-11


class FollowerOperators(Protocol):
    """What this module needs of :func:`zform.planner.follower_solver`'s result."""

    @property
    def projector(self) -> FloatArray:
        """(p+1, p+1) array ``I - Z E``."""
        ...

    @property
    def lift(self) -> FloatArray:
        """(p+1, l) array ``Z``."""
        ...


def _check_confidence(C: ArrayLike) -> FloatArray:
    c = np.asarray(C, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise InvalidParameter(f"C: expected a square matrix, got shape {c.shape}")
    if (c < 0.0).any() or not np.allclose(c.sum(axis=1), 1.0, atol=ROW_TOLERANCE):
        raise InvalidParameter("C: expected non-negative entries and unit row sums")
    return c


def _operators(solver: FollowerOperators) -> tuple[FloatArray, FloatArray, int, int]:
    projector = np.asarray(solver.projector, dtype=np.float64)
    lift = np.asarray(solver.lift, dtype=np.float64)
    n1, l = lift.shape
    return projector, lift, n1 - 1, l


def update_matrices(
    C: ArrayLike, solver: FollowerOperators, delta: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The matrices of eq. (7): ``A(k+1) = M A(k) - L T G(k)`` (sign: docs/model.md §1).

    ``M = (C kron (I - Z E) + I kron Z E) T``, ``L = (C - I) kron (I - Z E)``,
    ``T = I kron Y(delta)``.  The ``I kron Z E`` term comes from the continuity values of
    the idealised update, ``d_i = E Y alpha_i``: each robot's own previous plan evaluated
    at delta (perfect tracking).

    Parameters
    ----------
    C : (N, N) array
        Confidence matrix (row-stochastic).
    solver : object with ``projector`` (p+1, p+1) and ``lift`` (p+1, l)
        E.g. ``zform.planner.follower_solver(...)``; monomial local-time basis.
    delta : float, s
        Replanning period.

    Returns
    -------
    M, L, T : (N(p+1), N(p+1)) arrays
    """
    c = _check_confidence(C)
    projector, lift, order, l = _operators(solver)
    n = c.shape[0]
    e = continuity_matrix(order, l)
    ze = lift @ e
    eye_n = np.eye(n)
    t_mat = np.kron(eye_n, shift_matrix(order, delta))
    m_mat = (np.kron(c, projector) + np.kron(eye_n, ze)) @ t_mat
    l_mat = np.asarray(np.kron(c - eye_n, projector), dtype=np.float64)
    return np.asarray(m_mat, dtype=np.float64), l_mat, np.asarray(t_mat, dtype=np.float64)


def spectral_radius(M: ArrayLike) -> float:
    """Largest eigenvalue magnitude of a square matrix."""
    return float(np.abs(np.linalg.eigvals(np.asarray(M, dtype=np.float64))).max())


@dataclass(frozen=True)
class ConsensusReport:
    """Spectral facts about eq. (7) for one confidence matrix.

    Attributes
    ----------
    delta : float, s
    rho_limit : float, rho(M) with T = I (delta -> 0); 1 whenever a leader exists
    rho_delta : float, rho(M) at delta; >= 1 (the leader block is Y)
    rate_limit : float, largest |eigenvalue| of M (T = I) other than the unit ones: the
        geometric convergence rate of Theorem 3.1's iteration (= largest non-unit |lambda(C)|)
    error_rho_delta : float, spectral radius of M restricted to the followers at delta: the
        rate of the consensus error ``alpha_i - alpha_1 - gamma_1i`` (nan without a leader)
    error_rho_limit : float, same with T = I (1: the continuity values are invariant)
    magnitudes_limit, magnitudes_delta : eigenvalue magnitudes of M, descending
    c_converges : bool, whether C^k converges (only eigenvalue 1 on the unit circle, and
        semisimple)
    leader : int or None, index of the unique row equal to e_i, if any
    leader_row_ok : bool, exactly one leader row and c_ii = 0 on every other row
    consensus : bool, C^k -> 1 e_leader^T (every robot's influence traces to the leader):
        the limit Theorem 3.1 needs
    error_stable_delta : bool, error_rho_delta < 1
    """

    delta: float
    rho_limit: float
    rho_delta: float
    rate_limit: float
    error_rho_delta: float
    error_rho_limit: float
    magnitudes_limit: tuple[float, ...]
    magnitudes_delta: tuple[float, ...]
    c_converges: bool
    leader: int | None
    leader_row_ok: bool
    consensus: bool
    error_stable_delta: bool


def _leader(c: FloatArray) -> tuple[int | None, bool]:
    n = c.shape[0]
    eye = np.eye(n)
    rows = [i for i in range(n) if np.allclose(c[i], eye[i], atol=ROW_TOLERANCE)]
    if len(rows) != 1:
        return None, False
    lead = rows[0]
    others = [i for i in range(n) if i != lead]
    return lead, bool(np.all(np.abs(c[others, others]) <= ROW_TOLERANCE))


def _power_converges(c: FloatArray) -> tuple[bool, FloatArray]:
    """Whether C^k converges, by repeated squaring (stable: entries stay in [0, 1])."""
    p = c.copy()
    for _ in range(40):  # C^(2^40)
        p = p @ p
    q = p @ c
    return bool(np.allclose(p, q, atol=1e-9)), p


def consensus_report(
    C: ArrayLike, solver: FollowerOperators, delta: float = 1.0 / 40.0
) -> ConsensusReport:
    """Spectra of eq. (7) at delta -> 0 and at ``delta`` (docs/model.md §7).

    Parameters
    ----------
    C : (N, N) array, confidence matrix
    solver : object with ``projector`` and ``lift`` (see :func:`update_matrices`)
    delta : float, s, replanning period (default 1/40 s, 40 Hz)

    Returns
    -------
    ConsensusReport
    """
    c = _check_confidence(C)
    n = c.shape[0]
    m0, _, _ = update_matrices(c, solver, 0.0)
    md, _, _ = update_matrices(c, solver, delta)
    ev0 = np.linalg.eigvals(m0)
    evd = np.linalg.eigvals(md)
    mag0 = np.sort(np.abs(ev0))[::-1]
    magd = np.sort(np.abs(evd))[::-1]
    non_unit = np.abs(ev0[np.abs(ev0 - 1.0) > UNIT_EIGENVALUE_TOLERANCE])
    rate_limit = float(non_unit.max()) if non_unit.size else 0.0

    lead, row_ok = _leader(c)
    c_conv, c_inf = _power_converges(c)
    consensus = False
    err_d = err_0 = float("nan")
    if lead is not None:
        target = np.zeros((n, n))
        target[:, lead] = 1.0
        consensus = c_conv and bool(np.allclose(c_inf, target, atol=1e-9))
        size = md.shape[0] // n
        keep = np.concatenate([np.arange(i * size, (i + 1) * size) for i in range(n) if i != lead])
        if keep.size:
            err_d = spectral_radius(md[np.ix_(keep, keep)])
            err_0 = spectral_radius(m0[np.ix_(keep, keep)])
    return ConsensusReport(
        delta=float(delta),
        rho_limit=float(mag0[0]),
        rho_delta=float(magd[0]),
        rate_limit=rate_limit,
        error_rho_delta=err_d,
        error_rho_limit=err_0,
        magnitudes_limit=tuple(float(x) for x in mag0),
        magnitudes_delta=tuple(float(x) for x in magd),
        c_converges=c_conv,
        leader=lead,
        leader_row_ok=row_ok,
        consensus=consensus,
        error_stable_delta=bool(err_d < 1.0),
    )


def iterate(
    C: ArrayLike,
    solver: FollowerOperators,
    delta: float,
    A0: ArrayLike,
    G: ArrayLike,
    steps: int,
) -> FloatArray:
    """Evaluate eq. (7) by iteration: ``A(k+1) = M A(k) - L T G(k)``, ``G(k+1) = T G(k)``.

    Parameters
    ----------
    C : (N, N) array, confidence matrix
    solver : object with ``projector`` and ``lift``
    delta : float, s
    A0 : (N, p+1) array, m / s^k
        Initial plan coefficients of one axis, local time.
    G : (N, p+1) array, m / s^k
        Coefficients of ``s_{1,j} = x_j - x_1`` at k = 0 (row of the leader is 0).  Shapes
        constant in time (only the degree-0 coefficient) are left unchanged by T.
    steps : int >= 0

    Returns
    -------
    (steps + 1, N, p+1) array
        ``A(0) .. A(steps)``.
    """
    if steps < 0:
        raise InvalidParameter(f"steps must be >= 0, got {steps}")
    m_mat, l_mat, t_mat = update_matrices(C, solver, delta)
    a = np.asarray(A0, dtype=np.float64)
    g = np.asarray(G, dtype=np.float64).reshape(-1)
    shape = a.shape
    if a.size != m_mat.shape[0] or g.size != m_mat.shape[0]:
        raise InvalidParameter(f"A0 and G must be (N, p+1) = {shape}, got {a.shape}")
    vec = a.reshape(-1)
    out = [vec.copy()]
    for _ in range(steps):
        g_next = t_mat @ g
        vec = m_mat @ vec - l_mat @ g_next  # L T G(k) = L G(k+1)
        g = g_next
        out.append(vec.copy())
    return np.stack(out).reshape((steps + 1, *shape))


def consensus_errors(history: ArrayLike, G: ArrayLike, delta: float, leader: int = 0) -> FloatArray:
    """Norm of the consensus error ``alpha_i(k) - alpha_leader(k) - gamma_{1,i}(k)``.

    Parameters
    ----------
    history : (K, N, p+1) array, from :func:`iterate`
    G : (N, p+1) array, offsets at k = 0 (as given to :func:`iterate`)
    delta : float, s
    leader : int

    Returns
    -------
    (K,) array, Euclidean norm over followers and coefficients
    """
    h = np.asarray(history, dtype=np.float64)
    g = np.asarray(G, dtype=np.float64)
    y = shift_matrix(h.shape[-1] - 1, delta)
    errs = []
    for k in range(h.shape[0]):
        err = h[k] - h[k, leader] - g
        err[leader] = 0.0
        errs.append(float(np.linalg.norm(err)))
        g = g @ y.T
    return np.asarray(errs)


def empirical_rate(history: ArrayLike) -> float:
    """Geometric rate of ``r_k = ||A(k+1) - A(k)||`` (or of a sequence of norms).

    A least-squares fit of ``log r_k`` against k over the second half of the sequence, after
    dropping values below ``RATE_FLOOR`` times the largest (round-off).

    Parameters
    ----------
    history : (K, ...) array of iterates, or (K,) array of positive norms

    Returns
    -------
    float
        ``exp(slope)``; 0 if the differences vanish.
    """
    h = np.asarray(history, dtype=np.float64)
    if h.ndim == 1:
        r = np.abs(h)
    else:
        r = np.linalg.norm((h[1:] - h[:-1]).reshape(h.shape[0] - 1, -1), axis=1)
    if r.size == 0 or r.max() == 0.0:
        return 0.0
    k = np.arange(r.size)
    good = r > RATE_FLOOR * r.max()
    k, r = k[good], r[good]
    half = k >= (k.max() + k.min()) / 2 if k.size else good
    k, r = k[half], r[half]
    if k.size < 2:
        return 0.0
    slope = np.polyfit(k, np.log(r), 1)[0]
    return float(np.exp(slope))
