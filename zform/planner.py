"""The follower QP of eq. (6): closed form, H-weighted projection, bounded variant, safe plan.

Each axis of a follower's plan is an order-p polynomial in LOCAL time on [0, t_h] that
minimises ``(alpha - tau)^T H (alpha - tau)`` subject to ``E alpha = d`` (Sect. III-B), whose
closed form is ``alpha = (I - Z E) tau + Z d`` with
``Z = H^-1 E^T (E H^-1 E^T)^-1``.  H, E and Z are the same for every robot (A1), so a
:class:`FollowerSolver` precomputes them once and a replan is two small matrix products.

Numerics (docs/model.md §4). In the monomial basis H is so ill-conditioned (cond ~2e19 for
p = 10, t_h = 1 s) that the closed form evaluated naively in float64 is wrong by millimetres.
:class:`FollowerSolver` computes ``I - Z E`` and ``Z`` in exact rational arithmetic
(Fractions), rounds them once and applies them in float64, so the only float error left is
the final product, ``~ eps * |P| |tau| ~ 1e-12 m``. A change of basis alone does not cure H:
even in the shifted-Legendre basis it keeps two near-null directions, close to the
homogeneous solutions ``(a + b t) exp(-3 t)`` of ``(1 + D/3)^2 e = 0``, which the weighted
error barely sees. Those two directions are exactly what the continuity constraints pin
(position and velocity at t = 0), so the problem restricted to the null space of E is well
conditioned; the bounded planner works in an H-orthonormal basis of that null space.

The unconstrained projection :meth:`FollowerSolver.project` inherits the two near-null
directions: its value can be off by far more than the plan's accuracy, but only where the
cost is blind, so the follower plans computed from the projected and the original target
agree to rounding.  :meth:`FollowerSolver.project_feasible` composes the projection with the
follower operator exactly and has no such error.

Where this module departs from the paper (docs/model.md): kappa[k] weights the k-th
derivative of e inside the square (§2); E fixes derivatives 0..l-1 with l = 3 by default
(§3); all coefficients are in local time (§5); :meth:`FollowerSolver.project` is the
H-weighted projection the leader broadcasts (§6).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property, lru_cache

import numpy as np
import piqp
from numpy.typing import ArrayLike, NDArray

from zform import polynomials as poly
from zform.errors import InfeasiblePlan, InvalidParameter

__all__ = [
    "BOUND_TOLERANCE",
    "BoundedQP",
    "FollowerSolver",
    "PlanBounds",
    "follower_solver",
    "safe_plan",
    "solve_constrained",
    "solve_follower",
]

FloatArray = NDArray[np.float64]

#: Allowed violation of a bound at a constraint sample after the QP (m, m/s, m/s^2).
BOUND_TOLERANCE = 1e-6
#: Quadrature of :meth:`FollowerSolver.project`: panels on [0, t_h].
PROJECTION_PANELS = 8
#: Number of bounded axes (x, y, z); a 4th axis (yaw) is never bounded.
BOUNDED_AXES = 3
#: Default deceleration of :func:`safe_plan`, m/s^2.
SAFE_DECELERATION = 2.0


# --------------------------------------------------------------------------- exact precomputation


@lru_cache(maxsize=16)
def _exact_operators(
    order: int, horizon: float, kappa: tuple[float, ...], l: int
) -> tuple[poly.ExactMatrix, poly.ExactMatrix]:
    """Exact ``I - Z E`` ((p+1) x (p+1)) and ``Z`` ((p+1) x l) of the closed form."""
    h = poly.hessian_exact(order, horizon, kappa)
    e = poly.continuity_matrix_exact(order, l)
    et = [list(col) for col in zip(*e, strict=True)]
    x = poly.exact_solve(h, et)  # H^-1 E^T
    schur = poly.exact_matmul(e, x)  # E H^-1 E^T
    z = poly.exact_matmul(x, poly.exact_inverse(schur))
    ze = poly.exact_matmul(z, e)
    n = order + 1
    projector = [[Fraction(int(i == j)) - ze[i][j] for j in range(n)] for i in range(n)]
    return projector, z


def _derivative_row(order: int, t: Fraction, r: int) -> list[Fraction]:
    """Row of the r-th derivative at local time t in the monomial basis."""
    return [
        poly.falling_factorial(k, r) * t ** (k - r) if k >= r else Fraction(0)
        for k in range(order + 1)
    ]


# --------------------------------------------------------------------------- solver


@dataclass(frozen=True, eq=False)
class FollowerSolver:
    """Precomputed follower QP (eq. (6), Sect. III-B) for one (order, horizon, kappa, l).

    Build it with :func:`follower_solver` (cached).  All matrices are float64 in the
    MONOMIAL basis of local time, computed exactly in rational arithmetic and rounded once.

    Attributes
    ----------
    order : int
        Polynomial order p.
    horizon : float, s
        Planning horizon t_h.
    kappa : tuple of float
        Weights of e, e', e'', ... inside the square of eq. (6).
    continuity : int
        Number l of continuity rows in E (derivatives 0..l-1 at local time 0).
    projector : (p+1, p+1) array
        ``I - Z E``.
    lift : (p+1, l) array
        ``Z``.
    """

    order: int
    horizon: float
    kappa: tuple[float, ...]
    continuity: int
    projector: FloatArray = field(repr=False)
    lift: FloatArray = field(repr=False)
    _projector_t: FloatArray = field(repr=False)
    _lift_t: FloatArray = field(repr=False)

    def solve(self, tau: ArrayLike, d: ArrayLike) -> FloatArray:
        """Closed-form plan ``alpha = (I - Z E) tau + Z d`` (Sect. III-B), batched.

        Parameters
        ----------
        tau : (..., p+1) array
            Target coefficients in local time (eq. (6) target ``sum_j c_ij (alpha_j - gamma_ij)``).
        d : (..., l) array
            Current position, velocity, acceleration, ... at local time 0 (m, m/s, m/s^2).

        Returns
        -------
        (..., p+1) array
            Plan coefficients in local time.  Hot path: no validation beyond shapes.
        """
        tau_a = np.asarray(tau, dtype=np.float64)
        d_a = np.asarray(d, dtype=np.float64)
        if tau_a.shape[-1:] != (self.order + 1,) or d_a.shape[-1:] != (self.continuity,):
            raise InvalidParameter(
                f"tau/d: expected (..., {self.order + 1}) and (..., {self.continuity}), "
                f"got {tau_a.shape} and {d_a.shape}"
            )
        return np.matmul(tau_a, self._projector_t) + np.matmul(d_a, self._lift_t)

    @cached_property
    def _quadrature(self) -> tuple[FloatArray, FloatArray]:
        # Composite Gauss-Legendre with p+1 nodes per panel: exact for the degree-2p
        # integrand of H on every panel, and panels resolve spline knots (docs/model.md §6).
        n = max(8, self.order + 1)
        x, w = np.polynomial.legendre.leggauss(n)
        width = self.horizon / PROJECTION_PANELS
        nodes = np.concatenate([(i + (x + 1.0) / 2.0) * width for i in range(PROJECTION_PANELS)])
        weights = np.tile(w * width / 2.0, PROJECTION_PANELS)
        return nodes, weights

    @property
    def nodes(self) -> FloatArray:
        """(Q,) array, s: local times at which :meth:`project` wants samples of f, f', ..."""
        return self._quadrature[0]

    @property
    def projection_stages(self) -> tuple[FloatArray, FloatArray]:
        """The two matrices of :meth:`project` (samples (len(κ) Q,) -> Legendre image (p+1,)
        -> monomials (p+1,)), for compiled code that projects as it does (read-only)."""
        return self._projection_stages

    @cached_property
    def _projection_stages(self) -> tuple[FloatArray, FloatArray]:
        # Minimising int [D(alpha - f)]^2 over order-p alpha, with D = sum_k kappa_k d^k/dt^k
        # a bijection of the order-p polynomials (kappa_0 > 0), gives D alpha = the L2
        # projection r of g = D f onto order-p polynomials, alpha = D^-1 r.  Stage 1 computes
        # r in the shifted-Legendre basis (discrete least squares on the quadrature, cond ~2p,
        # float64); stage 2 maps to monomials with the exact D^-1 M_L rounded once.  A single
        # fused samples->monomial matrix would have entries ~2e8 and its rounding alone
        # would cost ~3e-6 m; the two stages keep the error near 1e-12 m.
        nodes, weights = self._quadrature
        p = self.order
        phi = np.polynomial.legendre.legvander(2.0 * nodes / self.horizon - 1.0, p)  # (Q, n)
        gram = phi.T @ (weights[:, np.newaxis] * phi)
        stage1 = np.linalg.solve(gram, (weights[:, np.newaxis] * phi).T).T  # (Q, n)
        stage1 = np.concatenate([float(k) * stage1 for k in self.kappa], axis=0)  # (K*Q, n)
        stage2 = poly.to_float(self._stage2_exact)
        return np.ascontiguousarray(stage1), np.ascontiguousarray(stage2.T)

    @cached_property
    def _stage2_exact(self) -> poly.ExactMatrix:
        """D^-1 M_L exactly: monomial coefficients from the Legendre ones of D alpha."""
        n = self.order + 1
        kap = [Fraction(k) for k in self.kappa]
        dmat = [
            [
                kap[j - i] * poly.falling_factorial(j, j - i)
                if 0 <= j - i < len(kap)
                else Fraction(0)
                for j in range(n)
            ]
            for i in range(n)
        ]
        return poly.exact_solve(dmat, poly.legendre_to_monomial_exact(self.order, self.horizon))

    @cached_property
    def _feasible_stage2(self) -> FloatArray:
        # (I - Z E) D^-1 M_L, composed exactly and rounded once: D^-1 alone has entries ~2e8
        # in the directions (a + b t) exp(-3 t) the cost barely sees, which I - Z E removes.
        projector, _ = _exact_operators(self.order, self.horizon, self.kappa, self.continuity)
        composite = poly.to_float(poly.exact_matmul(projector, self._stage2_exact))
        return np.ascontiguousarray(composite.T)

    def project_feasible(self, samples: ArrayLike) -> FloatArray:
        """``(I - Z E) project(samples)``, without the projection's large intermediate.

        The follower's plan depends on a target only through this image (``solve`` applies
        ``I - Z E``, a projector), so ``solve(project_feasible(f), d)`` equals
        ``solve(project(f), d)``, to ~1e-12 m instead of ~1e-4 m for a target f that is not a
        polynomial (a kink makes ``project`` put ~1e9 into the near-null directions).

        Parameters
        ----------
        samples : (..., len(kappa), Q) array, as for :meth:`project`

        Returns
        -------
        (..., p+1) array
        """
        return np.matmul(self._legendre_image(samples), self._feasible_stage2)

    def _legendre_image(self, samples: ArrayLike) -> FloatArray:
        """Stage 1 of the projection: samples (..., len(kappa), Q) -> (..., p+1), checked."""
        s = np.asarray(samples, dtype=np.float64)
        k, q = len(self.kappa), self.nodes.shape[0]
        if s.shape[-2:] != (k, q):
            raise InvalidParameter(f"samples: expected shape (..., {k}, {q}), got {s.shape}")
        return np.matmul(s.reshape(*s.shape[:-2], k * q), self._projection_stages[0])

    def project(self, samples: ArrayLike) -> FloatArray:
        """H-weighted projection of a target f onto order-p polynomials (docs/model.md §6).

        Returns the alpha minimising ``int_0^{t_h} [sum_k kappa_k (alpha - f)^(k)]^2 dt``
        (no constraints), the integral evaluated with the composite Gauss-Legendre rule at
        :attr:`nodes`.  Two matmuls on precomputed matrices (see ``_projection_stages`` for
        why not one).  Note that the projection is ill-conditioned in the directions
        ``(a + b t) exp(-3 t)`` that the cost barely sees (module docstring): for a
        non-polynomial f the projected polynomial may differ from f in those directions
        more than the cost suggests; the follower's optimum is insensitive to them.

        Parameters
        ----------
        samples : (..., len(kappa), Q) array
            ``samples[..., k, q] = f^(k)(nodes[q])``.

        Returns
        -------
        (..., p+1) array
        """
        return np.matmul(self._legendre_image(samples), self._projection_stages[1])

    @cached_property
    def _safe_profile(self) -> tuple[FloatArray, float]:
        # Normalised stop q(s), s = t / T: q^(i)(0) fixed for i < l, q^(j)(1) = 0 for j = 1..l.
        l = self.continuity
        n = 2 * l
        rows = [_derivative_row(n - 1, Fraction(0), i) for i in range(l)]
        rows += [_derivative_row(n - 1, Fraction(1), j) for j in range(1, l + 1)]
        inverse = poly.to_float(poly.exact_inverse(rows))  # (2l, 2l): coefficients from rhs
        peak = 0.0
        if l >= 2:
            # Peak |q''| (normalised) of the response to a unit initial velocity: at an
            # interval end or at a real root of the jerk in [0, 1].
            accel = poly.derivative_coefficients(inverse[:, 1], 2)
            jerk = poly.derivative_coefficients(accel, 1)[: max(2, n - 3)]
            roots = np.polynomial.polynomial.polyroots(jerk)
            real = roots.real[(np.abs(roots.imag) < 1e-9) & (roots.real >= 0) & (roots.real <= 1)]
            candidates = np.concatenate([[0.0, 1.0], real])
            peak = float(np.max(np.abs(poly.evaluate(accel, candidates))))
        return inverse, peak


def _ldl_inverse_transpose(a: poly.ExactMatrix) -> tuple[poly.ExactMatrix, list[Fraction]]:
    """Exact ``L^-T`` and ``D`` of ``a = L D L^T`` (unit lower L)."""
    n = len(a)
    lower = [[Fraction(0)] * n for _ in range(n)]
    diag = [Fraction(0)] * n
    for j in range(n):
        diag[j] = a[j][j] - sum((lower[j][k] ** 2 * diag[k] for k in range(j)), Fraction(0))
        lower[j][j] = Fraction(1)
        for i in range(j + 1, n):
            lower[i][j] = (
                a[i][j] - sum((lower[i][k] * lower[j][k] * diag[k] for k in range(j)), Fraction(0))
            ) / diag[j]
    upper = [[lower[j][i] for j in range(n)] for i in range(n)]  # L^T
    return poly.exact_inverse(upper), diag


@lru_cache(maxsize=32)
def _constraint_basis(
    solver: FollowerSolver, samples: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Null-space basis N ((p+1, m)), its constraint rows G ((3S, m)) and rows V ((3S, p+1)).

    ``N^T H N = I`` and ``E N = 0`` exactly before rounding; rows are position, velocity,
    acceleration at the S sample times (position rows first).
    """
    p, l = solver.order, solver.continuity
    h = poly.hessian_exact(p, solver.horizon, solver.kappa)
    h22 = [row[l:] for row in h[l:]]
    linvt, diag = _ldl_inverse_transpose(h22)
    n_exact = [[Fraction(0)] * (p + 1 - l) for _ in range(l)] + linvt  # (p+1, m)
    scale = np.array([1.0 / math.sqrt(float(v)) for v in diag])
    times = [Fraction(float(t)) for t in np.linspace(0.0, solver.horizon, samples)]
    v_exact = [_derivative_row(p, t, r) for r in range(3) for t in times]
    g_exact = poly.exact_matmul(v_exact, n_exact)
    return (poly.to_float(n_exact) * scale, poly.to_float(g_exact) * scale, poly.to_float(v_exact))


def _check_kappa_tuple(kappa: Sequence[float]) -> tuple[float, ...]:
    try:
        values = tuple(float(k) for k in kappa)
    except (TypeError, ValueError) as exc:
        raise InvalidParameter(f"kappa: expected a sequence of numbers, got {kappa!r}") from exc
    if not values or not all(math.isfinite(v) and v >= 0.0 for v in values) or values[0] <= 0:
        raise InvalidParameter(
            f"kappa: expected finite weights >= 0 with kappa[0] > 0, got {kappa!r}"
        )
    return values


def follower_solver(
    order: int = 10,
    horizon: float = 1.0,
    kappa: Sequence[float] = (1.0, 2.0 / 3.0, 1.0 / 9.0),
    continuity: int = 3,
) -> FollowerSolver:
    """Cached :class:`FollowerSolver` for the given parameters (A1: one per team).

    Parameters
    ----------
    order : int
        Polynomial order p >= 1.
    horizon : float, s
        Horizon t_h > 0.
    kappa : sequence of float
        Weights of e, e', e'', ... (kappa[0] > 0, all >= 0).  Floats are taken at their
        exact binary value.
    continuity : int
        Rows of E, 1 <= l <= p.

    Raises
    ------
    InvalidParameter
        Naming the offending argument.
    """
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
        raise InvalidParameter(f"order: expected an integer >= 1, got {order!r}")
    try:
        th = float(horizon)
    except (TypeError, ValueError) as exc:
        raise InvalidParameter(f"horizon: expected a positive number (s), got {horizon!r}") from exc
    if not math.isfinite(th) or th <= 0.0:
        raise InvalidParameter(f"horizon: expected a positive finite number (s), got {horizon!r}")
    kap = _check_kappa_tuple(kappa)
    if (
        isinstance(continuity, bool)
        or not isinstance(continuity, int | np.integer)
        or not 1 <= continuity <= order
    ):
        raise InvalidParameter(f"continuity: expected an integer in [1, order], got {continuity!r}")
    return _build_solver(int(order), th, kap, int(continuity))


@lru_cache(maxsize=64)
def _build_solver(order: int, horizon: float, kappa: tuple[float, ...], l: int) -> FollowerSolver:
    projector_e, lift_e = _exact_operators(order, horizon, kappa, l)
    projector = poly.to_float(projector_e)
    lift = poly.to_float(lift_e)
    projector.setflags(write=False)
    lift.setflags(write=False)
    pt = np.ascontiguousarray(projector.T)
    lt = np.ascontiguousarray(lift.T)
    pt.setflags(write=False)
    lt.setflags(write=False)
    return FollowerSolver(order, horizon, kappa, l, projector, lift, pt, lt)


def solve_follower(
    tau: ArrayLike,
    d: ArrayLike,
    *,
    horizon: float = 1.0,
    kappa: Sequence[float] = (1.0, 2.0 / 3.0, 1.0 / 9.0),
    order: int = 10,
) -> np.ndarray:
    """Follower plan of eq. (6) without inequality constraints (closed form, Sect. III-B).

    Parameters
    ----------
    tau : (order+1,) or (..., order+1) array
        Target coefficients in local time (m, m/s, ... per power of s).
    d : (l,) or (..., l) array
        Position, velocity, acceleration, ... at local time 0; l = d.shape[-1].
    horizon : float, s
        Horizon t_h.
    kappa : sequence of float
        Weights of e, e', e'' inside the square of eq. (6).
    order : int
        Polynomial order p.

    Returns
    -------
    (..., order+1) array
        Plan coefficients in local time; agrees with the exact QP solution to ~1e-12 m.

    Raises
    ------
    InvalidParameter
        If a shape, a value or a parameter is invalid (the message names the argument).
    """
    tau_a = np.asarray(tau, dtype=np.float64)
    d_a = np.asarray(d, dtype=np.float64)
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
        raise InvalidParameter(f"order: expected an integer >= 1, got {order!r}")
    if tau_a.ndim < 1 or tau_a.shape[-1] != order + 1:
        raise InvalidParameter(f"tau: expected shape (..., {order + 1}), got {tau_a.shape}")
    if d_a.ndim < 1 or not 1 <= d_a.shape[-1] <= order:
        raise InvalidParameter(
            f"d: expected shape (..., l) with 1 <= l <= {order}, got {d_a.shape}"
        )
    try:
        np.broadcast_shapes(tau_a.shape[:-1], d_a.shape[:-1])
    except ValueError as exc:
        raise InvalidParameter(
            f"tau/d: leading shapes {tau_a.shape[:-1]} and {d_a.shape[:-1]} do not broadcast"
        ) from exc
    if not np.all(np.isfinite(tau_a)):
        raise InvalidParameter("tau: contains non-finite values")
    if not np.all(np.isfinite(d_a)):
        raise InvalidParameter("d: contains non-finite values")
    solver = follower_solver(order, horizon, kappa, d_a.shape[-1])
    return solver.solve(tau_a, d_a)


# --------------------------------------------------------------------------- bounded planner


@dataclass(frozen=True)
class PlanBounds:
    """Inequality constraints of eq. (6): environment box and actuator limits.

    Attributes
    ----------
    position_min, position_max : (3,) array, m
        Box the plan must stay in (x, y, z).
    velocity_max : (3,) array, m/s
        Per-axis limit on |velocity|.
    acceleration_max : (3,) array, m/s^2
        Per-axis limit on |acceleration|.
    samples : int
        Number of equally spaced local times on [0, t_h] where the bounds are imposed
        (the bounds hold at the samples, not necessarily in between).
    """

    position_min: FloatArray
    position_max: FloatArray
    velocity_max: FloatArray
    acceleration_max: FloatArray
    samples: int = 21

    def __post_init__(self) -> None:
        for name in ("position_min", "position_max", "velocity_max", "acceleration_max"):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != (3,):
                raise InvalidParameter(f"{name}: expected shape (3,), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise InvalidParameter(f"{name}: expected finite values, got {value}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if np.any(self.position_min >= self.position_max):
            raise InvalidParameter("position_min: must be < position_max on every axis")
        if np.any(self.velocity_max <= 0.0):
            raise InvalidParameter("velocity_max: must be > 0 on every axis")
        if np.any(self.acceleration_max <= 0.0):
            raise InvalidParameter("acceleration_max: must be > 0 on every axis")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 2:
            raise InvalidParameter(f"samples: expected an integer >= 2, got {self.samples!r}")


def _axis_limits(bounds: PlanBounds, axis: int, samples: int) -> tuple[FloatArray, FloatArray]:
    lo = np.concatenate(
        [
            np.full(samples, bounds.position_min[axis]),
            np.full(samples, -bounds.velocity_max[axis]),
            np.full(samples, -bounds.acceleration_max[axis]),
        ]
    )
    hi = np.concatenate(
        [
            np.full(samples, bounds.position_max[axis]),
            np.full(samples, bounds.velocity_max[axis]),
            np.full(samples, bounds.acceleration_max[axis]),
        ]
    )
    return lo, hi


class BoundedQP:
    """The per-axis QP of :func:`solve_constrained`, set up once and updated on each call.

    Every bounded axis of every replan of one solver and sample count has the same Hessian
    (the identity) and the same constraint rows G; only the bounds change. piqp is set up
    (workspace allocated, G preconditioned) on the first solve and then only given the new
    bounds. A robot keeps one (zform.team.agent_core); it is not thread-safe.
    """

    def __init__(self) -> None:
        self._qp: piqp.DenseSolver | None = None
        self._rows: FloatArray | None = None

    def solve(self, rows: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[int, FloatArray]:
        """piqp's status and ``argmin 1/2 |y|^2 s.t. lo <= rows y <= hi``."""
        if self._qp is None or self._rows is not rows:
            qp = piqp.DenseSolver()
            qp.settings.verbose = False
            m = rows.shape[1]
            qp.setup(np.eye(m, order="F"), np.zeros(m), None, None, rows, lo, hi)
            self._qp, self._rows = qp, rows
        else:
            self._qp.update(h_l=lo, h_u=hi)
        status = self._qp.solve()
        return status, np.array(self._qp.result.x)


@lru_cache(maxsize=32)
def _free_rows(solver: FollowerSolver, samples: int) -> tuple[NDArray[np.bool_], FloatArray]:
    """The constraint rows not pinned at t = 0 by E (mask and rows, Fortran order for piqp):
    one array per solver and sample count, so that a :class:`BoundedQP` knows its rows."""
    rows_g = _constraint_basis(solver, samples)[1]
    free = np.linalg.norm(rows_g, axis=1) != 0.0
    rows = np.asfortranarray(rows_g[free])
    free.setflags(write=False)
    rows.setflags(write=False)
    return free, rows


def solve_constrained(
    tau: ArrayLike,
    d: ArrayLike,
    bounds: PlanBounds,
    solver: FollowerSolver | None = None,
    qp: BoundedQP | None = None,
) -> FloatArray:
    """Follower plan of eq. (6) WITH the inequality constraints (box, velocity, acceleration).

    Drops assumption (A5) of the paper for the bounded axes; the axes stay decoupled
    because the bounds are per axis.  Each axis whose closed-form plan violates a bound at
    a sample is re-solved as a QP with piqp.  Writing ``alpha = alpha* + N y`` with
    alpha* the closed form and N an H-orthonormal basis of null(E), the QP is exactly
    ``min 1/2 |y|^2  s.t.  lo - V alpha* <= V N y <= hi - V alpha*`` (identity Hessian,
    no equality rows), which is well conditioned (module docstring).

    Parameters
    ----------
    tau : (A, p+1) array
        Targets of the A = 3 or 4 axes (x, y, z[, yaw]), local time.
    d : (A, l) array
        Continuity values per axis (m, m/s, m/s^2).
    bounds : PlanBounds
        Limits; yaw is unbounded.
    solver : FollowerSolver, optional
        Defaults to ``follower_solver()`` (the paper's parameters).
    qp : BoundedQP, optional
        The QP to reuse from one call to the next (a new one per call without it).

    Returns
    -------
    (A, p+1) array
        Plan coefficients in local time.

    Raises
    ------
    InfeasiblePlan
        If the bounds cannot be met (e.g. d outside the bounds at t = 0, or the QP is
        infeasible); fall back to :func:`safe_plan`.
    InvalidParameter
        For malformed inputs.
    """
    sol = follower_solver() if solver is None else solver
    tau_a = np.asarray(tau, dtype=np.float64)
    d_a = np.asarray(d, dtype=np.float64)
    if tau_a.ndim != 2 or tau_a.shape[0] not in (3, 4) or tau_a.shape[1] != sol.order + 1:
        raise InvalidParameter(f"tau: expected shape (3|4, {sol.order + 1}), got {tau_a.shape}")
    if d_a.shape != (tau_a.shape[0], sol.continuity):
        raise InvalidParameter(
            f"d: expected shape ({tau_a.shape[0]}, {sol.continuity}), got {d_a.shape}"
        )
    if not (np.all(np.isfinite(tau_a)) and np.all(np.isfinite(d_a))):
        raise InvalidParameter("tau/d: contain non-finite values")
    alpha = sol.solve(tau_a, d_a)
    basis, _, rows_v = _constraint_basis(sol, bounds.samples)
    free, rows = _free_rows(sol, bounds.samples)
    fixed = ~free  # rows at t = 0 pinned by E
    qp = BoundedQP() if qp is None else qp
    for axis in range(BOUNDED_AXES):
        values = rows_v @ alpha[axis]
        lo, hi = _axis_limits(bounds, axis, bounds.samples)
        if np.all(values >= lo) and np.all(values <= hi):
            continue  # the closed form is feasible, hence optimal
        bad = fixed & ((values < lo - BOUND_TOLERANCE) | (values > hi + BOUND_TOLERANCE))
        if np.any(bad):
            raise InfeasiblePlan(
                f"axis {axis}: current state violates the bounds at t = 0 "
                f"(value {values[bad][0]:.6g}, allowed [{lo[bad][0]:.6g}, {hi[bad][0]:.6g}])"
            )
        status, y = qp.solve(rows, lo[free] - values[free], hi[free] - values[free])
        if status != piqp.PIQP_SOLVED:
            raise InfeasiblePlan(f"axis {axis}: bounded QP not solved (piqp status {status})")
        candidate = alpha[axis] + basis @ y
        check = rows_v @ candidate
        if np.any(check[free] < lo[free] - BOUND_TOLERANCE) or np.any(
            check[free] > hi[free] + BOUND_TOLERANCE
        ):
            raise InfeasiblePlan(f"axis {axis}: QP solution violates the bounds beyond tolerance")
        alpha[axis] = candidate
    return alpha


def safe_plan(
    d: ArrayLike, solver: FollowerSolver | None = None, *, decel: float = SAFE_DECELERATION
) -> FloatArray:
    """Fallback plan when :class:`InfeasiblePlan` is raised: stop smoothly, then hold.

    Per axis, the plan is the polynomial of degree 2l-1 (in ``s = t / T``) that keeps the
    continuity of derivatives 0..l-1 at t = 0 (``E alpha = d``) and has zero velocity,
    acceleration, ..., l-th derivative at ``t = T``: the robot comes to rest at T with no
    jerk step, and holding ``alpha(T)`` afterwards is smooth.  The stop time, common to all
    axes so the robot stops along a smooth curve, is
    ``T = max(t_h, c |v0|max / decel)`` where c is the peak normalised acceleration of the
    unit-velocity stop (c = 16/9 for l = 3): the deceleration caused by the current
    velocity is at most ``decel``; the current acceleration a0 is blended out
    (``a0 (1 - s)^2 (1 - 4 s)`` for l = 3), so |acceleration| <= decel + |a0|; for l = 3 the
    velocity is ``v0 (1-s)^3 (1+3s) + a0 T s (1-s)^3``, which never reverses unless a0
    opposes v0.  With
    T = t_h the plan is at rest exactly at the end of the horizon; with T > t_h the
    horizon ends mid-stop and the next replan continues it.  Bounds are NOT enforced.

    Parameters
    ----------
    d : (A, l) or (l,) array
        Current position, velocity, acceleration, ... per axis (m, m/s, m/s^2).
    solver : FollowerSolver, optional
        Gives order, horizon and l; defaults to ``follower_solver()``.
    decel : float, m/s^2
        Deceleration used to size the stop time, > 0.

    Returns
    -------
    (A, p+1) or (p+1,) array
        Coefficients in local time (meaningful on [0, T]; hold alpha(T) after T).
    """
    sol = follower_solver() if solver is None else solver
    if not (isinstance(decel, int | float) and math.isfinite(decel) and decel > 0.0):
        raise InvalidParameter(f"decel: expected a positive finite number (m/s^2), got {decel!r}")
    d_a = np.asarray(d, dtype=np.float64)
    l = sol.continuity
    if d_a.ndim not in (1, 2) or d_a.shape[-1] != l:
        raise InvalidParameter(f"d: expected shape (A, {l}) or ({l},), got {d_a.shape}")
    if not np.all(np.isfinite(d_a)):
        raise InvalidParameter("d: contains non-finite values")
    if 2 * l - 1 > sol.order:
        raise InvalidParameter(f"continuity: safe_plan needs order >= 2l-1 = {2 * l - 1}")
    inverse, peak = sol._safe_profile
    speed = float(np.max(np.abs(d_a[..., 1]))) if l >= 2 else 0.0
    stop = max(sol.horizon, peak * speed / decel)
    rhs = np.zeros((*d_a.shape[:-1], 2 * l))
    rhs[..., :l] = d_a * stop ** np.arange(l)  # derivatives w.r.t. s = t / T
    coeffs_s = rhs @ inverse.T
    out = np.zeros((*d_a.shape[:-1], sol.order + 1))
    out[..., : 2 * l] = coeffs_s / stop ** np.arange(2 * l)
    return out
