"""Group trajectory g(t): a minimum-snap piecewise polynomial through waypoints.

Paper Sect. II-A (refs [17, 19]) and docs/model.md §6: the group element g(t) in
R^3 x SO(2) (x, y, z in m, yaw in rad) followed by the real or virtual leader is a
minimum-snap spline through waypoints. This module builds it for any polynomial
order ``p >= 7`` (RotorPy's solver is fixed at order 7; this one is written from
the variational formulation, not from RotorPy's code).

Formulation
-----------
Each segment ``k`` (duration ``T_k``) is written in normalised time
``tau = (t - t_k) / T_k`` in ``[0, 1]`` and in a basis chosen for conditioning
(docs/model.md §4 warns about monomial bases):

- ``phi_n(tau) = tau^n`` for ``n < m`` (``m`` = the minimised derivative, 4 = snap),
- ``phi_n`` for ``n >= m`` is the ``m``-fold integral from 0 of the orthonormal
  shifted Legendre polynomial ``sqrt(2j+1) P_j(2 tau - 1)``, ``j = n - m``.

The ``m``-th derivatives of the basis are orthonormal on [0, 1], so the cost
``int (d^m x / dt^m)^2 dt = T_k^(1-2m) sum_{n>=m} c_n^2`` is *diagonal*. The
equality constraints (waypoints, rest at the ends, continuity at interior knots) are
rows in physical time, scaled by ``T_ref^r`` for derivative ``r`` (``T_ref`` = the
geometric mean duration). The KKT system ``[[W, A^T], [A, 0]]`` is sparse; it is
Ruiz-equilibrated, factorised once with ``scipy.sparse.linalg.splu`` and solved for
the four axes at once, with one step of iterative refinement. Its 1-norm condition
number is estimated and the solve refused above :data:`MAX_KKT_CONDITION`.

What is enforced
----------------
- ``x(t_k) = waypoint_k`` for every knot.
- Rest at both ends: derivatives ``1..max(3, m-1)`` are zero (velocity, acceleration
  and jerk for ``m = 4``).
- Interior knots: continuity of derivatives ``1..max(4, m-1)`` (C^4 for snap).

The minimiser over all ``H^m`` functions with these conditions is the degree
``2m - 1`` spline, which is ``C^(2m-2)`` (C^6 for snap) at the interior knots: the
extra smoothness is delivered by optimality (natural conditions), not enforced, and
the tests check it. Consequently every order ``p >= 2m - 1`` gives the same curve
(higher coefficients come out zero to rounding); the higher orders exist for callers
that add constraints later or want a given coefficient count.

Measured (tests/test_trajectory.py, 4 segments of 0.7-2 s): condition estimate of
the equilibrated KKT 1.7e6 (p = 7) to 5.3e6 (p = 15); agreement with a 50-digit
reference solution below 1e-12 m; p = 15 reproduces p = 7 to 2e-14 m.

Coefficients are finally converted (at the boundary, as docs/model.md §4 asks) to
segment-local monomials in seconds: ``x(t) = sum_n coefficients[k, axis, n] (t - t_k)^n``.
Yaw is interpolated as given: pass an unwrapped yaw sequence (``numpy.unwrap``) if
the path must not turn the long way round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidParameter

__all__ = [
    "JOINT_TOLERANCE",
    "MAX_KKT_CONDITION",
    "MAX_ORDER",
    "MIN_SEGMENT_DURATION_S",
    "ConstantTrajectory",
    "MinSnapTrajectory",
    "PiecewisePolynomialTrajectory",
    "Trajectory",
    "TrajectoryConditioningError",
    "enforced_continuity",
    "kkt_condition",
]

#: Shortest segment produced by the automatic time allocation (``mean_speed``), s.
#: Keeps a zero-length segment (yaw-only or repeated waypoint) from getting T = 0.
MIN_SEGMENT_DURATION_S = 0.5
#: Highest polynomial order accepted. The solve itself is well conditioned far beyond
#: this, but the monomial output format loses digits like ~5.8^p (Legendre->monomial).
MAX_ORDER = 15
#: Largest accepted 1-norm condition estimate of the equilibrated KKT matrix.
MAX_KKT_CONDITION = 1e12
#: Normwise backward error the refined KKT solve must reach (float64 LU gives ~1e-16).
KKT_RESIDUAL_TOL = 1e-12
#: Largest jump of position (m), velocity (m/s) and acceleration (m/s^2) accepted at a joint
#: of a given piecewise polynomial (yaw alike, in rad): the planner's continuity constraints
#: (docs/model.md §3) carry acceleration from one plan to the next, so g must be C^2. The
#: figures leave room for coefficients printed with six significant digits.
JOINT_TOLERANCE = (1e-3, 1e-2, 1e-1)
_RUIZ_ITERATIONS = 8
_AXES = 4


class TrajectoryConditioningError(InvalidParameter):
    """The KKT system is too ill conditioned (extreme duration ratios); names ``durations``."""


@runtime_checkable
class Trajectory(Protocol):
    """Anything the leader can follow: g(t) in R^3 x SO(2) with its derivatives."""

    @property
    def duration(self) -> float:
        """Time after which the trajectory holds its final point, s."""
        ...

    def evaluate(self, t: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """``derivative``-th time derivative at times ``t`` (s), shape ``t.shape + (4,)``."""
        ...


# ---------------------------------------------------------------------------
# basis (exact rational construction, cached per (order, m))


def _shifted_legendre(j: int) -> list[Fraction]:
    """Monomial coefficients in tau of P_j(2 tau - 1) (exact integers)."""
    return [Fraction((-1) ** (j + i) * math.comb(j, i) * math.comb(j + i, i)) for i in range(j + 1)]


def _derivative_at(coeffs: list[Fraction], r: int, tau: int) -> Fraction:
    """r-th derivative at tau in {0, 1} of the polynomial sum coeffs[n] tau^n (exact)."""
    total = Fraction(0)
    for n in range(r, len(coeffs)):
        if tau == 0 and n != r:
            continue
        total += coeffs[n] * math.perm(n, r)
    return total


@dataclass(frozen=True)
class _Basis:
    to_monomial: NDArray[np.float64]  # (p+1, p+1): column n = tau-monomial coeffs of phi_n
    at0: NDArray[np.float64]  # (p+1, p+1): [r, n] = D^r phi_n(0)
    at1: NDArray[np.float64]  # (p+1, p+1): [r, n] = D^r phi_n(1)
    cost: NDArray[np.float64]  # (p+1,): diagonal of int_0^1 (D^m phi)^2 dtau


@lru_cache(maxsize=32)
def _basis(order: int, m: int) -> _Basis:
    size = order + 1
    to_monomial = np.zeros((size, size))
    at0 = np.zeros((size, size))
    at1 = np.zeros((size, size))
    cost = np.zeros(size)
    for n in range(size):
        if n < m:
            coeffs = [Fraction(0)] * n + [Fraction(1)]
            scale = 1.0
        else:
            j = n - m
            legendre = _shifted_legendre(j)
            # m-fold integral from 0: tau^i -> tau^(i+m) i!/(i+m)!
            coeffs = [Fraction(0)] * m + [
                c * Fraction(math.factorial(i), math.factorial(i + m))
                for i, c in enumerate(legendre)
            ]
            scale = math.sqrt(2 * j + 1)  # orthonormal D^m phi_n on [0, 1]
            cost[n] = 1.0
        to_monomial[: len(coeffs), n] = [float(c) * scale for c in coeffs]
        for r in range(size):
            at0[r, n] = float(_derivative_at(coeffs, r, 0)) * scale
            at1[r, n] = float(_derivative_at(coeffs, r, 1)) * scale
    return _Basis(to_monomial, at0, at1, cost)


def enforced_continuity(minimise: int = 4) -> tuple[int, int]:
    """Derivative counts the solver enforces.

    Returns
    -------
    (n_end, n_cont) : derivatives ``1..n_end`` are zero at both ends, derivatives
        ``0..n_cont`` are continuous at interior knots. ``(3, 4)`` for snap.
    """
    return max(3, minimise - 1), max(4, minimise - 1)


# ---------------------------------------------------------------------------
# KKT assembly and solve


def _assemble(
    durations: NDArray[np.float64], order: int, m: int
) -> tuple[sp.csc_matrix, list[tuple[int, int, int]], int]:
    """Sparse KKT matrix and the list of constraint rows.

    Each row is tagged ``(kind, index, r)``: kind 0 = waypoint value (index = waypoint),
    kind 1 = homogeneous (rest or continuity). Returns (K, tags, n_variables).
    """
    basis = _basis(order, m)
    n_seg = durations.size
    size = order + 1
    n_var = n_seg * size
    n_end, n_cont = enforced_continuity(m)
    t_ref = float(np.exp(np.mean(np.log(durations))))
    ratio = t_ref / durations  # row scaling (T_ref / T_k)^r

    rows: list[NDArray[np.float64]] = []
    cols: list[NDArray[np.int64]] = []
    tags: list[tuple[int, int, int]] = []
    seg_cols = [np.arange(k * size, (k + 1) * size) for k in range(n_seg)]

    def add(entries: list[tuple[int, NDArray[np.float64]]], tag: tuple[int, int, int]) -> None:
        row = np.zeros(n_var)
        for k, values in entries:
            row[seg_cols[k]] += values
        nz = np.flatnonzero(row)
        rows.append(row[nz])
        cols.append(nz)
        tags.append(tag)

    for r in range(n_end + 1):  # start: position, then rest
        add([(0, basis.at0[r] * ratio[0] ** r)], (0 if r == 0 else 1, 0, r))
    for knot in range(1, n_seg):
        left, right = knot - 1, knot
        add([(left, basis.at1[0])], (0, knot, 0))
        add([(right, basis.at0[0])], (0, knot, 0))
        for r in range(1, n_cont + 1):
            add(
                [
                    (left, basis.at1[r] * ratio[left] ** r),
                    (right, -basis.at0[r] * ratio[right] ** r),
                ],
                (1, knot, r),
            )
    last = n_seg - 1
    for r in range(n_end + 1):  # end: position, then rest
        add([(last, basis.at1[r] * ratio[last] ** r)], (0 if r == 0 else 1, n_seg, r))

    n_con = len(rows)
    a_rows = np.concatenate([np.full(c.size, i) for i, c in enumerate(cols)])
    a = sp.csr_matrix((np.concatenate(rows), (a_rows, np.concatenate(cols))), shape=(n_con, n_var))
    weights = (durations / t_ref) ** (1 - 2 * m)  # cost of segment k in normalised time
    w = sp.diags(np.kron(weights, basis.cost))
    kkt = sp.bmat([[w, a.T], [a, None]], format="csc")
    return kkt, tags, n_var


def _ruiz(kkt: sp.csc_matrix) -> NDArray[np.float64]:
    """Symmetric Ruiz equilibration: returns d such that diag(d) K diag(d) has unit-ish rows."""
    d = np.ones(kkt.shape[0])
    k = kkt.copy()
    for _ in range(_RUIZ_ITERATIONS):
        row_max = np.asarray(abs(k).max(axis=1).todense()).ravel()
        row_max[row_max == 0.0] = 1.0
        scale = 1.0 / np.sqrt(row_max)
        d *= scale
        s = sp.diags(scale)
        k = (s @ k @ s).tocsc()
    return d


def _condition_1norm(k: sp.csc_matrix, lu: spla.SuperLU) -> float:
    n = k.shape[0]
    norm_k = float(abs(k).sum(axis=0).max())
    if n <= 400:
        inv = lu.solve(np.eye(n))
        return norm_k * float(np.abs(inv).sum(axis=0).max())
    op = spla.LinearOperator(
        (n, n), matvec=lu.solve, rmatvec=lambda x: lu.solve(x, trans="T"), dtype=np.float64
    )
    return norm_k * float(spla.onenormest(op))


def kkt_condition(durations: ArrayLike, *, order: int = 7, minimise: int = 4) -> float:
    """1-norm condition estimate of the equilibrated KKT matrix used by the solver.

    Parameters
    ----------
    durations : (M-1,) array, s
    order, minimise : as in :meth:`MinSnapTrajectory.from_waypoints`
    """
    dur = _check_durations(durations, None)
    _check_order(order, minimise)
    kkt, _, _ = _assemble(dur, order, minimise)
    d = _ruiz(kkt)
    scaled = (sp.diags(d) @ kkt @ sp.diags(d)).tocsc()
    return _condition_1norm(scaled, spla.splu(scaled))


# ---------------------------------------------------------------------------
# validation helpers


def _check_order(order: int, minimise: int) -> None:
    if isinstance(order, bool) or not isinstance(order, int | np.integer):
        raise InvalidParameter(f"order must be an int, got {order!r}")
    if isinstance(minimise, bool) or not isinstance(minimise, int | np.integer):
        raise InvalidParameter(f"minimise must be an int, got {minimise!r}")
    if not 7 <= order <= MAX_ORDER:
        raise InvalidParameter(f"order must be in [7, {MAX_ORDER}], got {order}")
    if not minimise >= 1 or 2 * minimise - 1 > order:
        raise InvalidParameter(
            f"minimise must satisfy 1 <= minimise and 2*minimise - 1 <= order ({order}), "
            f"got {minimise}"
        )


def _check_durations(durations: ArrayLike, n_seg: int | None) -> NDArray[np.float64]:
    dur = np.asarray(durations, dtype=np.float64)
    if dur.ndim != 1 or dur.size == 0 or (n_seg is not None and dur.size != n_seg):
        want = f"({n_seg},)" if n_seg is not None else "(M-1,) with M-1 >= 1"
        raise InvalidParameter(f"durations must have shape {want}, got {dur.shape}")
    if not np.all(np.isfinite(dur)) or np.any(dur <= 0.0):
        raise InvalidParameter(f"durations must be finite and > 0 s, got {dur}")
    return dur


def _as_array4(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or arr.size not in (3, 4) or not np.all(np.isfinite(arr)):
        raise InvalidParameter(f"{name} must be a finite (3,) or (4,) array, got {arr!r}")
    if arr.size == 3:
        arr = np.append(arr, 0.0)
    return arr


def _check_derivative(derivative: int) -> int:
    if isinstance(derivative, bool) or not isinstance(derivative, int | np.integer):
        raise InvalidParameter(f"derivative must be a non-negative int, got {derivative!r}")
    if derivative < 0:
        raise InvalidParameter(f"derivative must be >= 0, got {derivative}")
    return int(derivative)


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------
# trajectories


def _evaluate_pieces(
    knots: NDArray[np.float64], coefficients: NDArray[np.float64], t: ArrayLike, derivative: int
) -> NDArray[np.float64]:
    """A piecewise polynomial in local monomials (``MinSnapTrajectory.evaluate``)."""
    d = _check_derivative(derivative)
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim == 0:
        return _evaluate_piece_at(knots, coefficients, float(tt), d)
    seg = np.minimum(np.maximum(np.searchsorted(knots, tt, side="right") - 1, 0), knots.size - 2)
    local = np.minimum(np.maximum(tt, knots[0]), knots[-1]) - knots[seg]
    coef = coefficients[seg]  # (..., 4, p+1)
    size = coef.shape[-1]
    out = np.zeros((*tt.shape, _AXES))
    if d < size:
        # Horner on the d-th derivative: sum_n perm(n, d) c_n s^(n-d)
        for n in range(size - 1, d - 1, -1):
            out = out * local[..., None] + coef[..., n] * math.perm(n, d)
    if d > 0:
        outside = (tt < knots[0]) | (tt > knots[-1])
        out[outside] = 0.0
    return out


def _evaluate_piece_at(
    knots: NDArray[np.float64], coefficients: NDArray[np.float64], t: float, d: int
) -> NDArray[np.float64]:
    """:func:`_evaluate_pieces` at one time: one row of weights and one product, where the
    array path's Horner loop costs a dozen numpy calls (a replan and the group reference's
    broadcast evaluate g at single times)."""
    lo, hi = float(knots[0]), float(knots[-1])
    k = min(max(int(np.searchsorted(knots, t, side="right")) - 1, 0), knots.size - 2)
    size = coefficients.shape[-1]
    if d >= size or (d > 0 and not lo <= t <= hi):
        return np.zeros(_AXES)
    local = min(max(t, lo), hi) - float(knots[k])
    weights = [0.0] * d + [math.perm(n, d) * local ** (n - d) for n in range(d, size)]
    out: NDArray[np.float64] = coefficients[k] @ np.array(weights)
    return out


@dataclass(frozen=True)
class MinSnapTrajectory:
    """Piecewise polynomial g(t) = [x, y, z, yaw] (m, m, m, rad), time from 0 s.

    Attributes
    ----------
    knots : (M,) array, s
        Segment boundaries, strictly increasing; ``knots[0] = 0`` for trajectories built
        here (evaluation holds the end points before ``knots[0]`` and after ``knots[-1]``).
    coefficients : (M-1, 4, order+1) array
        ``g_axis(t) = sum_n coefficients[k, axis, n] (t - knots[k])^n`` on segment k,
        units m s^-n (rad s^-n for yaw).
    """

    knots: NDArray[np.float64]
    coefficients: NDArray[np.float64] = field(repr=False)

    def __post_init__(self) -> None:
        knots = np.asarray(self.knots, dtype=np.float64)
        coef = np.asarray(self.coefficients, dtype=np.float64)
        if knots.ndim != 1 or knots.size < 2 or not np.all(np.isfinite(knots)):
            raise InvalidParameter(f"knots must be a finite (M,) array, M >= 2, got {knots.shape}")
        if np.any(np.diff(knots) <= 0.0):
            raise InvalidParameter("knots must be strictly increasing")
        if coef.ndim != 3 or coef.shape[:2] != (knots.size - 1, _AXES) or coef.shape[2] < 1:
            raise InvalidParameter(
                f"coefficients must have shape ({knots.size - 1}, 4, order+1), got {coef.shape}"
            )
        if not np.all(np.isfinite(coef)):
            raise InvalidParameter("coefficients must be finite")
        object.__setattr__(self, "knots", _readonly(knots))
        object.__setattr__(self, "coefficients", _readonly(coef))

    # -- construction --------------------------------------------------------

    @classmethod
    def from_waypoints(
        cls,
        waypoints: ArrayLike,
        *,
        durations: ArrayLike | None = None,
        mean_speed: float | None = None,
        order: int = 7,
        minimise: int = 4,
        min_segment_duration: float = MIN_SEGMENT_DURATION_S,
    ) -> MinSnapTrajectory:
        """Minimum-``minimise``-derivative trajectory through ``waypoints``, at rest at both ends.

        Parameters
        ----------
        waypoints : (M, 4) array [x, y, z, yaw] (m, rad) or (M, 3) (yaw 0), M >= 2
        durations : (M-1,) array, s, optional
            Segment durations. Exactly one of ``durations`` and ``mean_speed`` is given.
        mean_speed : float, m/s, optional
            Time allocation ``T_k = max(L_k / mean_speed, min_segment_duration)`` with
            ``L_k`` the 3-D length of segment k (yaw ignored).
        order : int
            Polynomial order p, ``7 <= p <= MAX_ORDER`` and ``p >= 2 minimise - 1``.
        minimise : int
            Derivative whose integral square is minimised (4 = snap).
        min_segment_duration : float, s
            Lower bound of the automatic allocation (see :data:`MIN_SEGMENT_DURATION_S`).

        Raises
        ------
        InvalidParameter
            Naming the offending argument.
        TrajectoryConditioningError
            If the KKT system is too ill conditioned to trust (extreme duration ratios).
        """
        _check_order(order, minimise)
        wp = np.asarray(waypoints, dtype=np.float64)
        if wp.ndim != 2 or wp.shape[0] < 2 or wp.shape[1] not in (3, 4):
            raise InvalidParameter(
                f"waypoints must have shape (M, 3) or (M, 4), M >= 2, got {wp.shape}"
            )
        if not np.all(np.isfinite(wp)):
            raise InvalidParameter("waypoints must be finite")
        if wp.shape[1] == 3:
            wp = np.column_stack([wp, np.zeros(wp.shape[0])])
        n_seg = wp.shape[0] - 1
        if (durations is None) == (mean_speed is None):
            raise InvalidParameter("give exactly one of durations and mean_speed")
        if durations is not None:
            dur = _check_durations(durations, n_seg)
        else:
            speed = float(mean_speed)  # type: ignore[arg-type]
            if not math.isfinite(speed) or speed <= 0.0:
                raise InvalidParameter(f"mean_speed must be finite and > 0 m/s, got {mean_speed}")
            if not math.isfinite(min_segment_duration) or min_segment_duration <= 0.0:
                raise InvalidParameter(
                    f"min_segment_duration must be finite and > 0 s, got {min_segment_duration}"
                )
            lengths = np.linalg.norm(np.diff(wp[:, :3], axis=0), axis=1)
            dur = np.maximum(lengths / speed, min_segment_duration)

        kkt, tags, n_var = _assemble(dur, order, minimise)
        rhs = np.zeros((kkt.shape[0], _AXES))
        for i, (kind, index, _r) in enumerate(tags):
            if kind == 0:
                rhs[n_var + i] = wp[index]
        d = _ruiz(kkt)
        scaled = (sp.diags(d) @ kkt @ sp.diags(d)).tocsc()
        try:
            lu = spla.splu(scaled)
        except RuntimeError as exc:  # exactly singular: cannot happen for valid input
            raise TrajectoryConditioningError(
                f"durations give a singular KKT system: {exc}"
            ) from exc
        cond = _condition_1norm(scaled, lu)
        if not cond <= MAX_KKT_CONDITION:
            raise TrajectoryConditioningError(
                f"durations give a KKT condition number {cond:.3g} > {MAX_KKT_CONDITION:.0e}; "
                "make segment durations less disparate"
            )
        b = d[:, None] * rhs
        y = lu.solve(b)
        y += lu.solve(b - scaled @ y)  # one step of iterative refinement
        # normwise backward error ||r|| / (||K|| ||y|| + ||b||), infinity norms
        norm_k = float(abs(scaled).sum(axis=1).max())
        residual = float(np.abs(scaled @ y - b).max()) / (
            norm_k * float(np.abs(y).max()) + float(np.abs(b).max())
        )
        if not residual <= KKT_RESIDUAL_TOL:
            raise TrajectoryConditioningError(
                f"durations: KKT solve residual {residual:.3g} > {KKT_RESIDUAL_TOL:.0e}"
            )
        x = (d[:, None] * y)[:n_var]  # basis coefficients, (n_var, 4)

        size = order + 1
        basis = _basis(order, minimise)
        c = x.reshape(n_seg, size, _AXES)
        tau_mono = np.einsum("ij,kja->kai", basis.to_monomial, c)  # (S, 4, p+1) in tau
        powers = dur[:, None] ** -np.arange(size)[None, :]  # tau = (t - t_k) / T_k
        coefficients = tau_mono * powers[:, None, :]
        knots = np.concatenate([[0.0], np.cumsum(dur)])
        return cls(knots=knots, coefficients=coefficients)

    # -- queries -------------------------------------------------------------

    @property
    def duration(self) -> float:
        """Total duration, s."""
        return float(self.knots[-1] - self.knots[0])

    @property
    def order(self) -> int:
        """Polynomial order p."""
        return int(self.coefficients.shape[2] - 1)

    @property
    def segment_durations(self) -> NDArray[np.float64]:
        """(M-1,) array, s."""
        return np.diff(self.knots)

    def evaluate(self, t: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """``derivative``-th time derivative of g at times ``t``.

        Parameters
        ----------
        t : scalar or (...) array, s
        derivative : int >= 0

        Returns
        -------
        (..., 4) array : m s^-d (rad s^-d for yaw). Before ``knots[0]`` and after the end
            the trajectory holds its end points (derivatives zero there).
        """
        return _evaluate_pieces(self.knots, self.coefficients, t, derivative)

    def time_scaled(self, factor: float) -> MinSnapTrajectory:
        """Same path traversed ``factor`` times as fast (durations / factor).

        ``g_new(t) = g(factor t)``; ``factor = 2`` is the "twice the speed" of Study 2.
        """
        f = float(factor)
        if not math.isfinite(f) or f <= 0.0:
            raise InvalidParameter(f"factor must be finite and > 0, got {factor}")
        powers = f ** np.arange(self.coefficients.shape[2])
        return MinSnapTrajectory(knots=self.knots / f, coefficients=self.coefficients * powers)


@dataclass(frozen=True)
class ConstantTrajectory:
    """Hover at ``point`` forever (derivatives zero).

    Attributes
    ----------
    point : (4,) array [x, y, z, yaw] (m, rad); a (3,) input gets yaw 0.
    hold : float, s
        Reported :attr:`duration` (how long a scenario should consider it "running").
    """

    point: NDArray[np.float64]
    hold: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _readonly(_as_array4("point", self.point)))
        if not math.isfinite(self.hold) or self.hold < 0.0:
            raise InvalidParameter(f"hold must be finite and >= 0 s, got {self.hold}")

    @property
    def duration(self) -> float:
        """The ``hold`` time, s."""
        return float(self.hold)

    def evaluate(self, t: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """``point`` (derivative 0) or zeros, shape ``t.shape + (4,)``."""
        d = _check_derivative(derivative)
        shape = np.shape(np.asarray(t, dtype=np.float64))
        if d > 0:
            return np.zeros((*shape, _AXES))
        return np.broadcast_to(self.point, (*shape, _AXES)).copy()

    def time_scaled(self, factor: float) -> ConstantTrajectory:
        """Same point, ``hold / factor``."""
        f = float(factor)
        if not math.isfinite(f) or f <= 0.0:
            raise InvalidParameter(f"factor must be finite and > 0, got {factor}")
        return ConstantTrajectory(point=self.point, hold=self.hold / f)


@dataclass(frozen=True)
class PiecewisePolynomialTrajectory:
    """A given piecewise polynomial g(t) = [x, y, z, yaw] (m, m, m, rad), time from 0 s.

    The format of a Crazyswarm / Crazyflie trajectory: pieces of given durations, each a
    polynomial per axis in its own local time ``t - knots[k]``, monomial coefficients with the
    lowest power first. Unlike :class:`MinSnapTrajectory` nothing is fitted: the pieces are
    flown as given, once :meth:`from_pieces` has checked that they join through acceleration
    (:data:`JOINT_TOLERANCE`) and start and end at rest, since g holds its end points before
    and after (docs/model.md §6).

    Attributes
    ----------
    knots : (M,) array, s, strictly increasing, ``knots[0] = 0``
    coefficients : (M-1, 4, order+1) array
        ``g_axis(t) = sum_n coefficients[k, axis, n] (t - knots[k])^n`` on piece k,
        units m s^-n (rad s^-n for yaw).
    """

    knots: NDArray[np.float64]
    coefficients: NDArray[np.float64] = field(repr=False)

    def __post_init__(self) -> None:
        # The same invariants as a min-snap trajectory's (finite, increasing, (M-1, 4, P)).
        checked = MinSnapTrajectory(knots=self.knots, coefficients=self.coefficients)
        object.__setattr__(self, "knots", checked.knots)
        object.__setattr__(self, "coefficients", checked.coefficients)

    @classmethod
    def from_pieces(
        cls, durations: ArrayLike, coefficients: ArrayLike
    ) -> PiecewisePolynomialTrajectory:
        """Pieces of ``durations`` (M-1,) s and local ``coefficients`` (M-1, 4, order+1).

        Raises
        ------
        InvalidParameter
            A duration that is not finite and > 0; coefficients of the wrong shape or not
            finite; a joint (1-based, between piece k and k + 1) where position, velocity or
            acceleration of an axis jumps by more than :data:`JOINT_TOLERANCE`; a start or an
            end not at rest (velocity and acceleration within the same tolerance).
        """
        coef = np.asarray(coefficients, dtype=np.float64)
        dur = np.asarray(durations, dtype=np.float64)
        if dur.ndim != 1 or dur.size == 0:
            raise InvalidParameter(f"durations must have shape (M-1,), M-1 >= 1, got {dur.shape}")
        for k, d in enumerate(dur):
            if not (math.isfinite(d) and d > 0.0):
                raise InvalidParameter(f"piece {k + 1}: duration must be finite and > 0 s, got {d}")
        if coef.ndim != 3 or coef.shape[:2] != (dur.size, _AXES) or coef.shape[2] < 1:
            raise InvalidParameter(
                f"coefficients must have shape ({dur.size}, 4, order+1), got {coef.shape}"
            )
        if not np.all(np.isfinite(coef)):
            raise InvalidParameter("coefficients must be finite")
        traj = cls(knots=np.concatenate([[0.0], np.cumsum(dur)]), coefficients=coef)
        axes = ("x", "y", "z", "yaw")
        names = ("position", "velocity", "acceleration")
        for k in range(dur.size - 1):
            for r, tol in enumerate(JOINT_TOLERANCE):
                jump = traj._local(k + 1, 0.0, r) - traj._local(k, float(dur[k]), r)
                if np.max(np.abs(jump)) > tol:
                    a = int(np.argmax(np.abs(jump)))
                    raise InvalidParameter(
                        f"joint {k + 1} (t = {traj.knots[k + 1]:.4g} s, pieces {k + 1} and "
                        f"{k + 2}): {axes[a]} {names[r]} jumps by {jump[a]:.4g}, more than {tol:g}"
                    )
        last, end_t = dur.size - 1, float(dur[-1])
        ends = [
            ("start", (traj._local(0, 0.0, 1), traj._local(0, 0.0, 2))),
            ("end", (traj._local(last, end_t, 1), traj._local(last, end_t, 2))),
        ]
        for where, values in ends:
            for r, value in enumerate(values, start=1):
                if np.max(np.abs(value)) > JOINT_TOLERANCE[r]:
                    a = int(np.argmax(np.abs(value)))
                    raise InvalidParameter(
                        f"the trajectory must be at rest at its {where}: {axes[a]} {names[r]} "
                        f"{value[a]:.4g}, more than {JOINT_TOLERANCE[r]:g} from 0"
                    )
        return traj

    def _local(self, piece: int, local_t: float, derivative: int) -> NDArray[np.float64]:
        """``derivative`` of piece ``piece`` at its local time ``local_t``, (4,)."""
        coef = self.coefficients[piece]
        n = np.arange(derivative, coef.shape[1])
        factor = np.array([math.perm(int(m), derivative) for m in n], dtype=np.float64)
        return np.asarray(coef[:, derivative:] @ (factor * local_t ** (n - derivative)))

    @property
    def duration(self) -> float:
        """Total duration, s."""
        return float(self.knots[-1] - self.knots[0])

    def evaluate(self, t: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """``derivative``-th time derivative at ``t`` (s), (..., 4); the end points are held
        before ``knots[0]`` and after the end (derivatives zero there)."""
        return _evaluate_pieces(self.knots, self.coefficients, t, derivative)

    def time_scaled(self, factor: float) -> PiecewisePolynomialTrajectory:
        """Same path traversed ``factor`` times as fast: ``g_new(t) = g(factor t)``."""
        f = float(factor)
        if not math.isfinite(f) or f <= 0.0:
            raise InvalidParameter(f"factor must be finite and > 0, got {factor}")
        powers = f ** np.arange(self.coefficients.shape[2])
        return PiecewisePolynomialTrajectory(
            knots=self.knots / f, coefficients=self.coefficients * powers
        )
