"""Tests of zform.polynomials against independent references (numpy.polynomial, mpmath)."""

from __future__ import annotations

from fractions import Fraction
from math import comb

import mpmath
import numpy as np
import pytest
from numpy.polynomial import legendre as npleg
from numpy.polynomial import polynomial as nppoly

from zform import polynomials as poly
from zform.errors import InvalidParameter
from zform.team.agent_core import _derivative_matrices, evaluate_rows

#: Relative agreement of float routines with numpy.polynomial / direct evaluation.
FLOAT_RTOL = 1e-12
#: Relative agreement of the exact H with an mpmath quadrature at 40 digits.
EXACT_RTOL = mpmath.mpf("1e-30")
PAPER_KAPPA = (1.0, 2.0 / 3.0, 1.0 / 9.0)

RNG = np.random.default_rng(20121)


def test_evaluate_matches_numpy_polyval() -> None:
    c = RNG.normal(size=(4, 3, 11))
    t = np.linspace(-1.0, 2.0, 17)
    ref = nppoly.polyval(t, np.moveaxis(c, -1, 0), tensor=True)
    got = poly.evaluate(c, t)
    assert got.shape == (4, 3, 17)
    np.testing.assert_allclose(got, ref, rtol=FLOAT_RTOL, atol=1e-12)
    assert poly.evaluate(c, 0.25).shape == (4, 3)
    ref_scalar = nppoly.polyval(0.25, np.moveaxis(c, -1, 0))
    np.testing.assert_allclose(poly.evaluate(c, 0.25), ref_scalar, rtol=FLOAT_RTOL)


@pytest.mark.parametrize("k", [0, 1, 2, 3, 10, 12])
def test_derivative_coefficients_match_polyder(k: int) -> None:
    c = RNG.normal(size=(2, 11))
    got = poly.derivative_coefficients(c, k)
    assert got.shape == c.shape
    for row, out in zip(c, got, strict=True):
        padded = np.zeros(11)
        if k <= 10:
            ref = nppoly.polyder(row, k)
            padded[: len(ref)] = ref
        np.testing.assert_allclose(out, padded, rtol=FLOAT_RTOL, atol=1e-12)
    t = np.array([0.3, 0.9])
    np.testing.assert_allclose(
        poly.evaluate(c, t, derivative=k), poly.evaluate(got, t), rtol=FLOAT_RTOL, atol=1e-12
    )


@pytest.mark.parametrize("delta", [0.025, -0.4, 1.3])
def test_shift_matrix_against_direct_evaluation(delta: float) -> None:
    c = RNG.normal(size=11)
    y = poly.shift_matrix(10, delta)
    t = np.linspace(0.0, 1.0, 21)
    direct = nppoly.polyval(t + delta, c)
    np.testing.assert_allclose(nppoly.polyval(t, y @ c), direct, rtol=1e-11, atol=1e-11)
    # Entries are binomial: Y[j, i] = C(i, j) delta^(i - j).
    assert y[2, 5] == pytest.approx(comb(5, 2) * delta**3, rel=1e-15)
    assert np.all(np.tril(y, -1) == 0.0)
    # Composition: shifting by a then b equals shifting by a + b.
    np.testing.assert_allclose(
        poly.shift_matrix(10, 0.2) @ poly.shift_matrix(10, delta),
        poly.shift_matrix(10, 0.2 + delta),
        rtol=1e-12,
        atol=1e-12,
    )


def test_shift_batched_delta_broadcasts() -> None:
    c = RNG.normal(size=(5, 4, 11))
    delta = RNG.uniform(-0.5, 0.5, size=(5, 1))
    got = poly.shift(c, delta)
    assert got.shape == c.shape
    for i in range(5):
        for a in range(4):
            np.testing.assert_allclose(
                got[i, a],
                poly.shift_matrix(10, float(delta[i, 0])) @ c[i, a],
                rtol=1e-13,
                atol=1e-13,
            )
    np.testing.assert_allclose(poly.shift(c, 0.1), c @ poly.shift_matrix(10, 0.1).T, rtol=1e-14)


def test_shift_by_one_delta_array_is_each_rows_shift() -> None:
    """An array of equal deltas (the shared product) shifts each row as its own matrix does,
    and a delta with more leading axes than the rows broadcasts them (not the shared path)."""
    c = RNG.normal(size=(5, 4, 11))
    same = poly.shift(c, np.full((5, 1), 0.3))
    for i in range(5):
        for a in range(4):
            want = poly.shift_matrix(10, 0.3) @ c[i, a]
            np.testing.assert_allclose(same[i, a], want, rtol=1e-13, atol=1e-13)
    row = c[0]  # (4, 11)
    wide = poly.shift(row, np.full((3, 4), 0.3))
    assert wide.shape == (3, 4, 11)
    np.testing.assert_allclose(wide, np.broadcast_to(same[0], (3, 4, 11)), rtol=1e-13, atol=1e-13)


def _weighted_error_quad(c: list[Fraction], horizon: float, kappa: tuple[float, ...]) -> mpmath.mpf:
    """int_0^t_h [sum_k kappa_k e^(k)]^2 dt by mpmath quadrature (independent of H)."""
    cm = [mpmath.mpf(v.numerator) / v.denominator for v in c]
    km = [mpmath.mpf(k) for k in kappa]

    def integrand(t: mpmath.mpf) -> mpmath.mpf:
        total = mpmath.mpf(0)
        for k, kk in enumerate(km):
            total += kk * sum(cm[j] * mpmath.ff(j, k) * t ** (j - k) for j in range(k, len(cm)))
        return total**2

    return mpmath.quad(integrand, [0, mpmath.mpf(horizon) / 2, mpmath.mpf(horizon)])


@pytest.mark.parametrize(
    ("order", "horizon", "kappa"),
    [
        (10, 1.0, PAPER_KAPPA),
        (6, 0.5, (2.0, 0.0, 0.25)),
        (4, 1.7, (1.0,)),
        (7, 1.0, (1.0, 0.3, 0.0, 0.01)),
    ],
)
def test_hessian_against_mpmath_integral(
    order: int, horizon: float, kappa: tuple[float, ...]
) -> None:
    h = poly.hessian_exact(order, horizon, kappa)
    with mpmath.workdps(40):
        for _ in range(3):
            c = [Fraction(float(v)) for v in RNG.normal(size=order + 1)]
            quad = _weighted_error_quad(c, horizon, kappa)
            quadratic = sum(
                c[i] * h[i][j] * c[j] for i in range(order + 1) for j in range(order + 1)
            )
            exact = mpmath.mpf(quadratic.numerator) / quadratic.denominator
            assert abs(exact - quad) <= EXACT_RTOL * abs(quad)
    hf = poly.hessian(order, horizon, kappa)
    np.testing.assert_array_equal(hf, poly.to_float(h))  # rounded once, symmetric
    np.testing.assert_array_equal(hf, hf.T)


def test_hessian_is_positive_definite_in_exact_arithmetic() -> None:
    # All leading minors of the exact H are positive (Sylvester), although float eig fails.
    h = poly.hessian_exact(10, 1.0, PAPER_KAPPA)
    m = [row[:] for row in h]
    for col in range(11):  # Gaussian elimination without pivoting: pivots = minor ratios
        assert m[col][col] > 0
        for r in range(col + 1, 11):
            f = m[r][col] / m[col][col]
            m[r] = [x - f * y for x, y in zip(m[r], m[col], strict=True)]


def test_continuity_matrix_gives_derivatives_at_zero() -> None:
    e = poly.continuity_matrix(10, 3)
    assert e.shape == (3, 11)
    c = RNG.normal(size=(6, 11))
    got = c @ e.T
    ref = np.stack([poly.evaluate(c, 0.0, derivative=r) for r in range(3)], axis=-1)
    np.testing.assert_allclose(got, ref, rtol=1e-15)


@pytest.mark.parametrize("horizon", [1.0, 0.6])
def test_legendre_conversion_exact_and_matches_numpy(horizon: float) -> None:
    m = poly.legendre_to_monomial_exact(10, horizon)
    minv = poly.monomial_to_legendre_exact(10, horizon)
    prod = poly.exact_matmul(m, minv)
    assert all(prod[i][j] == (1 if i == j else 0) for i in range(11) for j in range(11))
    t = np.linspace(0.0, horizon, 13)
    mf = poly.legendre_to_monomial(10, horizon)
    for n in range(11):
        unit = np.zeros(11)
        unit[n] = 1.0
        np.testing.assert_allclose(
            nppoly.polyval(t, mf[:, n]),
            npleg.legval(2 * t / horizon - 1, unit),
            rtol=1e-9,
            atol=1e-9,
        )


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: poly.hessian(10, 0.0, PAPER_KAPPA), "horizon"),
        (lambda: poly.hessian(10, 1.0, (0.0, 1.0)), "kappa"),
        (lambda: poly.hessian(10, 1.0, (1.0, -1.0)), "kappa"),
        (lambda: poly.hessian(-1, 1.0, PAPER_KAPPA), "order"),
        (lambda: poly.continuity_matrix(10, 0), "l"),
        (lambda: poly.shift_matrix(10, float("nan")), "delta"),
        (lambda: poly.derivative_coefficients(np.ones(3), -1), "k"),
    ],
)
def test_invalid_parameters_name_the_argument(call: object, name: str) -> None:
    with pytest.raises(InvalidParameter, match=name):
        call()  # type: ignore[operator]


def test_evaluate_rows_matches_numpy_per_row() -> None:
    """Each row's value and derivatives at its own time, against numpy's polynomial
    evaluation of that row alone."""
    rng = np.random.default_rng(7)
    coefficients = rng.normal(size=(6, 4, 11))
    local_t = rng.uniform(0.0, 1.0, size=6)
    got = evaluate_rows(coefficients, local_t, _derivative_matrices(10, 4))  # (D, B, A)
    assert got.shape == (4, 6, 4)
    for b in range(6):
        for a in range(4):
            for d in range(4):
                want = nppoly.polyval(local_t[b], nppoly.polyder(coefficients[b, a], d))
                assert got[d, b, a] == pytest.approx(want, rel=1e-12, abs=1e-12)
