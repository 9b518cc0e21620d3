"""Order-p polynomials in local time: evaluation, shifts, the cost matrix H and E.

Every trajectory in zform is a polynomial ``q(t) = sum_k c_k t^k`` (paper Sect. II-A,
eq. (2)) in LOCAL time ``t = t_global - t0`` (docs/model.md §5: never use global time as the
polynomial variable).  Coefficient arrays have the coefficient index ``k = 0..p`` on the
LAST axis and any number of leading batch axes: ``(..., p+1)``.

Besides the float64 routines used on hot paths, this module offers exact rational
versions (``*_exact``, returning nested lists of :class:`fractions.Fraction`) of H, E and
of the conversion between the monomial basis and the shifted Legendre basis
``P_n(2 t / t_h - 1)`` on the normalised time ``s = t / t_h``.  H is ill-conditioned in the
monomial basis (cond(H) ~ 2e19 for p = 10, t_h = 1 s, docs/model.md §4), so anything derived
from H is computed exactly and rounded once; see :mod:`zform.planner`.

Exactness convention: float inputs (horizon, kappa, delta) are converted to
:class:`~fractions.Fraction` exactly (``Fraction(0.1)`` is the binary value of ``0.1``).
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction
from functools import lru_cache
from math import comb, factorial, isfinite

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zform.errors import InvalidParameter

__all__ = [
    "continuity_matrix",
    "continuity_matrix_exact",
    "derivative_coefficients",
    "evaluate",
    "exact_inverse",
    "exact_matmul",
    "exact_solve",
    "falling_factorial",
    "hessian",
    "hessian_exact",
    "legendre_to_monomial",
    "legendre_to_monomial_exact",
    "monomial_to_legendre",
    "monomial_to_legendre_exact",
    "shift",
    "shift_matrix",
    "shift_tables",
    "to_float",
]

FloatArray = NDArray[np.float64]
ExactMatrix = list[list[Fraction]]
Number = int | float | Fraction


# --------------------------------------------------------------------------- validation


def _check_order(order: int) -> int:
    if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 0:
        raise InvalidParameter(f"order: expected an integer >= 0, got {order!r}")
    return int(order)


def _check_horizon(horizon: Number) -> Fraction:
    try:
        value = float(horizon)
    except (TypeError, ValueError) as exc:
        raise InvalidParameter(
            f"horizon: expected a positive finite number, got {horizon!r}"
        ) from exc
    if not np.isfinite(value) or value <= 0.0:
        raise InvalidParameter(f"horizon: expected a positive finite number (s), got {horizon!r}")
    return Fraction(horizon)


def _check_kappa(kappa: Sequence[Number]) -> tuple[Fraction, ...]:
    try:
        values = tuple(Fraction(k) for k in kappa)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidParameter(
            f"kappa: expected finite non-negative weights, got {kappa!r}"
        ) from exc
    if len(values) == 0:
        raise InvalidParameter("kappa: expected at least one weight")
    if any(v < 0 for v in values):
        raise InvalidParameter(f"kappa: weights must be non-negative, got {kappa!r}")
    # docs/model.md §2: the weight of e itself must be positive, it makes H positive definite.
    if values[0] <= 0:
        raise InvalidParameter(f"kappa: kappa[0] (weight of e) must be > 0, got {kappa!r}")
    return values


# --------------------------------------------------------------------------- exact linear algebra


def falling_factorial(n: int, k: int) -> int:
    """``n! / (n - k)!``, the factor of ``d^k/dt^k t^n`` (0 when ``k > n``)."""
    if k > n:
        return 0
    return factorial(n) // factorial(n - k)


def exact_matmul(a: ExactMatrix, b: ExactMatrix) -> ExactMatrix:
    """Product of two exact matrices given as nested lists."""
    bt = list(zip(*b, strict=True))
    return [
        [sum((x * y for x, y in zip(row, col, strict=True)), Fraction(0)) for col in bt]
        for row in a
    ]


def exact_solve(a: ExactMatrix, b: ExactMatrix) -> ExactMatrix:
    """Solve ``a x = b`` exactly (Gauss-Jordan on Fractions); ``a`` square and regular.

    Raises
    ------
    InvalidParameter
        If ``a`` is singular.
    """
    n = len(a)
    m = len(b[0])
    aug = [[Fraction(v) for v in a[i]] + [Fraction(v) for v in b[i]] for i in range(n)]
    for col in range(n):
        pivot = next((r for r in range(col, n) if aug[r][col] != 0), None)
        if pivot is None:
            raise InvalidParameter("matrix: singular system in exact solve")
        aug[col], aug[pivot] = aug[pivot], aug[col]
        inv = 1 / aug[col][col]
        prow = [v * inv for v in aug[col]]
        aug[col] = prow
        for r in range(n):
            if r != col and aug[r][col] != 0:
                f = aug[r][col]
                aug[r] = [x - f * y for x, y in zip(aug[r], prow, strict=True)]
    return [row[n : n + m] for row in aug]


def exact_inverse(a: ExactMatrix) -> ExactMatrix:
    """Exact inverse of a regular square matrix."""
    n = len(a)
    eye = [[Fraction(int(i == j)) for j in range(n)] for i in range(n)]
    return exact_solve(a, eye)


def to_float(a: ExactMatrix) -> FloatArray:
    """Round an exact matrix once to float64 (``Fraction.__float__`` is correctly rounded)."""
    return np.array([[float(v) for v in row] for row in a], dtype=np.float64)


# --------------------------------------------------------------------------- evaluation


def derivative_coefficients(coeffs: ArrayLike, k: int = 1) -> FloatArray:
    """Coefficients of the k-th time derivative, zero-padded to the same length.

    Parameters
    ----------
    coeffs : (..., p+1) array
        Monomial coefficients in local time (units of the quantity per s^j).
    k : int
        Derivative order, >= 0.

    Returns
    -------
    (..., p+1) array
        ``out[..., j] = coeffs[..., j + k] * (j + k)! / j!`` and zeros for ``j > p - k``.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim < 1:
        raise InvalidParameter(f"coeffs: expected shape (..., p+1), got {c.shape}")
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
        raise InvalidParameter(f"k: expected an integer >= 0, got {k!r}")
    n = c.shape[-1]
    out = np.zeros_like(c)
    if k < n:
        factors = np.array([falling_factorial(j + k, k) for j in range(n - k)], dtype=np.float64)
        out[..., : n - k] = c[..., k:] * factors
    return out


def evaluate(coeffs: ArrayLike, t: ArrayLike, derivative: int = 0) -> FloatArray:
    """Evaluate the polynomial (or its ``derivative``-th derivative) at local time(s) t.

    Parameters
    ----------
    coeffs : (..., p+1) array
        Monomial coefficients in local time.
    t : float or (Q,) array, s
        Local times.
    derivative : int
        Derivative order, >= 0.

    Returns
    -------
    (...,) array if t is a scalar, else (..., Q) array.
    """
    c = (
        derivative_coefficients(coeffs, derivative)
        if derivative
        else np.asarray(coeffs, dtype=np.float64)
    )
    if c.ndim < 1:
        raise InvalidParameter(f"coeffs: expected shape (..., p+1), got {c.shape}")
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim > 1:
        raise InvalidParameter(f"t: expected a scalar or a (Q,) array, got shape {tt.shape}")
    cc = c[..., np.newaxis, :] if tt.ndim == 1 else c
    # Horner's scheme: backward stable, one multiply-add per coefficient.
    result = np.zeros(np.broadcast_shapes(cc.shape[:-1], tt.shape)) + cc[..., -1]
    for j in range(c.shape[-1] - 2, -1, -1):
        result = result * tt + cc[..., j]
    return result


# --------------------------------------------------------------------------- time shift


def shift_matrix(order: int, delta: float) -> FloatArray:
    """The time-shift matrix Y of Sect. III-B (binomial).

    If ``q(t) = sum_i c_i t^i`` then ``q(t + delta) = sum_j (Y c)_j t^j`` with
    ``Y[j, i] = C(i, j) delta^(i - j)`` for ``i >= j``.  This is also the T of eq. (7)
    (``T = I kron Y``) and the operation a receiver applies to move a neighbour's plan from
    its t0 to the receiver's t_c (docs/model.md §5).

    Parameters
    ----------
    order : int
        Polynomial order p.
    delta : float, s
        Shift of the time origin.

    Returns
    -------
    (p+1, p+1) array
    """
    p = _check_order(order)
    d = float(delta)
    if not np.isfinite(d):
        raise InvalidParameter(f"delta: expected a finite number (s), got {delta!r}")
    y = np.zeros((p + 1, p + 1), dtype=np.float64)
    for i in range(p + 1):
        for j in range(i + 1):
            y[j, i] = comb(i, j) * d ** (i - j)
    return y


def shift(coeffs: ArrayLike, delta: ArrayLike) -> FloatArray:
    """Coefficients of ``q(t + delta)``: re-express a plan with its time origin moved by delta.

    Parameters
    ----------
    coeffs : (..., p+1) array
        Monomial coefficients in local time.
    delta : float or (...) array, s
        Shift, broadcasting against the leading axes of ``coeffs``.

    Returns
    -------
    (..., p+1) array
    """
    c = np.asarray(coeffs, dtype=np.float64)
    if c.ndim < 1:
        raise InvalidParameter(f"coeffs: expected shape (..., p+1), got {c.shape}")
    d = np.asarray(delta, dtype=np.float64)
    n = c.shape[-1]
    binom, exponent = shift_tables(n)
    scalar = common_value(d, c.shape[:-1])
    if scalar is not None:
        # One delta for all (a scalar, or the simulator's synchronous replans): shift_matrix's
        # Y from the cached tables, one array power and one product, no Y per polynomial.
        if not isfinite(scalar):
            raise InvalidParameter("delta: expected finite values (s)")
        return c @ (binom * scalar**exponent).T
    if not np.all(np.isfinite(d)):
        raise InvalidParameter("delta: expected finite values (s)")
    # Batched delta: Y[..., j, i] = C(i, j) delta^(i-j), built from a power table.
    powers = d[..., np.newaxis] ** np.arange(n, dtype=np.float64)  # (..., n)
    y = binom * powers[..., exponent]  # (..., n, n), zero below the diagonal via binom
    return np.einsum("...ji,...i->...j", y, c)


def common_value(values: FloatArray, lead: tuple[int, ...]) -> float | None:
    """The value every entry of ``values`` holds, when one scalar can stand for them all
    against arrays of leading shape ``lead`` (``values`` broadcasts into it); else None.

    A 0-d array is its own value; NaN entries never count as equal.
    """
    if values.ndim == 0:
        return float(values)
    if not values.size or np.broadcast_shapes(values.shape, lead) != lead:
        return None
    first = float(values.flat[0])
    return first if bool(np.all(values == first)) else None


@lru_cache(maxsize=32)
def shift_tables(n: int) -> tuple[FloatArray, NDArray[np.intp]]:
    """Binomials C(i, j) at [j, i] and exponents max(i - j, 0) of the Taylor shift of
    polynomials with ``n`` coefficients (:func:`shift`, zform.kernels.target; read-only).

    Cached: every replan shifts all neighbours' plans (a few µs instead of ~100 rebuilt).
    """
    i_idx, j_idx = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")  # [j, i]
    binom = np.array([[comb(i, j) for i in range(n)] for j in range(n)], dtype=np.float64)
    exponent = np.clip(i_idx - j_idx, 0, None)
    binom.setflags(write=False)
    exponent.setflags(write=False)
    return binom, exponent


# --------------------------------------------------------------------------- cost and constraints


def hessian_exact(order: int, horizon: Number, kappa: Sequence[Number]) -> ExactMatrix:
    """Exact H of ``int_0^{t_h} [sum_k kappa_k e^(k)(t)]^2 dt = c^T H c`` (eq. (6)).

    ``e(t) = sum_i c_i t^i``; ``kappa[k]`` multiplies the k-th derivative INSIDE the square,
    as in eq. (6) (docs/model.md §2: kappa = (1, 2/3, 1/9) makes the weighted error the
    critically damped operator (1 + s/3)^2 applied to e).

    With ``(D t^i)(t) = sum_k kappa_k i!/(i-k)! t^(i-k)``,
    ``H[i, j] = sum_{k,m} kappa_k kappa_m i!/(i-k)! j!/(j-m)! t_h^(a+1) / (a+1)``,
    ``a = (i - k) + (j - m)``.

    Returns
    -------
    (p+1) x (p+1) nested list of Fraction
    """
    p = _check_order(order)
    th = _check_horizon(horizon)
    kap = _check_kappa(kappa)
    # Coefficients of D t^i as {power: coefficient}.
    ops: list[dict[int, Fraction]] = []
    for i in range(p + 1):
        terms: dict[int, Fraction] = {}
        for k, kk in enumerate(kap):
            if k <= i and kk != 0:
                terms[i - k] = terms.get(i - k, Fraction(0)) + kk * falling_factorial(i, k)
        ops.append(terms)
    powers = [th ** (n + 1) / (n + 1) for n in range(2 * p + 1)]
    h = [[Fraction(0)] * (p + 1) for _ in range(p + 1)]
    for i in range(p + 1):
        for j in range(i, p + 1):
            acc = Fraction(0)
            for a, ca in ops[i].items():
                for b, cb in ops[j].items():
                    acc += ca * cb * powers[a + b]
            h[i][j] = acc
            h[j][i] = acc
    return h


def hessian(order: int, horizon: float, kappa: Sequence[float]) -> FloatArray:
    """H of the cost of eq. (6) in the monomial basis, computed exactly and rounded once.

    Parameters
    ----------
    order : int
        Polynomial order p.
    horizon : float, s
        Horizon t_h; the integral runs over local time [0, t_h].
    kappa : sequence of float
        ``kappa[k]`` weights the k-th derivative inside the square (kappa[0] > 0).

    Returns
    -------
    (p+1, p+1) array, symmetric positive definite (but cond ~ 2e19 for the paper's values).
    """
    return to_float(hessian_exact(order, horizon, kappa))


def continuity_matrix_exact(order: int, l: int) -> ExactMatrix:
    """Exact E (l x (p+1)): row r gives the r-th derivative at local time 0, ``E[r, r] = r!``."""
    p = _check_order(order)
    if isinstance(l, bool) or not isinstance(l, int | np.integer) or not 0 < l <= p + 1:
        raise InvalidParameter(f"l: expected an integer in [1, order+1], got {l!r}")
    return [
        [Fraction(factorial(r)) if c == r else Fraction(0) for c in range(p + 1)]
        for r in range(int(l))
    ]


def continuity_matrix(order: int, l: int) -> FloatArray:
    """E of ``E alpha = d`` (Sect. III-B): rows are derivatives 0..l-1 at local time 0.

    Returns
    -------
    (l, p+1) array
    """
    return to_float(continuity_matrix_exact(order, l))


# --------------------------------------------------------------------------- Legendre basis


def legendre_to_monomial_exact(order: int, horizon: Number) -> ExactMatrix:
    """Exact M with ``monomial = M @ legendre`` for the basis ``P_n(2 t / t_h - 1)``.

    The shifted Legendre polynomial is
    ``P_n(2s - 1) = sum_k (-1)^(n+k) C(n, k) C(n+k, k) s^k`` with ``s = t / t_h``, so
    ``M[k, n] = (-1)^(n+k) C(n, k) C(n+k, k) / t_h^k``.
    """
    p = _check_order(order)
    th = _check_horizon(horizon)
    return [
        [
            Fraction((-1) ** (n + k) * comb(n, k) * comb(n + k, k)) / th**k
            if k <= n
            else Fraction(0)
            for n in range(p + 1)
        ]
        for k in range(p + 1)
    ]


def monomial_to_legendre_exact(order: int, horizon: Number) -> ExactMatrix:
    """Exact inverse of :func:`legendre_to_monomial_exact`."""
    return exact_inverse(legendre_to_monomial_exact(order, horizon))


def legendre_to_monomial(order: int, horizon: float) -> FloatArray:
    """M (p+1, p+1): monomial coefficients in local time from shifted-Legendre coefficients.

    The Legendre basis ``P_n(2 t / t_h - 1)`` on the normalised time ``s = t / t_h`` is
    orthogonal on [0, t_h]; it is the well-conditioned basis the planner works in.
    """
    return to_float(legendre_to_monomial_exact(order, horizon))


def monomial_to_legendre(order: int, horizon: float) -> FloatArray:
    """Inverse of :func:`legendre_to_monomial`, computed exactly and rounded once."""
    return to_float(monomial_to_legendre_exact(order, horizon))
