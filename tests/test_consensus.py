"""Tests of the Theorem 3.1 analysis (eq. (7)) against a per-robot replan reference."""

from __future__ import annotations

import numpy as np
import pytest

from zform.consensus import (
    consensus_errors,
    consensus_report,
    empirical_rate,
    iterate,
    spectral_radius,
    update_matrices,
)
from zform.errors import InvalidParameter
from zform.planner import follower_solver
from zform.polynomials import continuity_matrix, evaluate, shift_matrix

ORDER = 10
L = 3
DELTA = 1.0 / 40.0  # s, 40 Hz planning
CONSENSUS_TOL = 1e-6  # m (coefficients of an O(1) m plan) after the iteration settles
STEP_TOL = 1e-8  # relative, one step of eq. (7) vs the per-robot closed form
RATE_TOL = 0.02  # absolute, empirical vs spectral rate
EIG_TOL = 1e-6

SOLVER = follower_solver(order=ORDER, horizon=1.0, kappa=(1.0, 2.0 / 3.0, 1.0 / 9.0), continuity=L)

#: Leader 0; followers 1-2-3 in a chain, 1 also hears the leader.
C_CHAIN = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0], [0.0, 0.5, 0.0, 0.5], [0.0, 0.0, 1.0, 0.0]]
)
#: Leader 0; every follower hears the leader and the two others.
C_FULL = np.array(
    [
        [1.0, 0.0, 0.0, 0.0],
        [1 / 3, 0.0, 1 / 3, 1 / 3],
        [1 / 3, 1 / 3, 0.0, 1 / 3],
        [1 / 3, 1 / 3, 1 / 3, 0.0],
    ]
)
#: Followers 2 and 3 only hear each other: no path to the leader.
C_CUT = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0], [0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 0.0]]
)
#: Followers average each other only (C^k converges, but not to the leader).
C_CLIQUE = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5], [0.0, 0.5, 0.0, 0.5], [0.0, 0.5, 0.5, 0.0]]
)

OFFSETS = np.array([0.0, 1.0, -1.0, 2.0])  # m, s_{1,j} = x_j - x_1 (one axis, constant)


def offsets_g() -> np.ndarray:
    g = np.zeros((4, ORDER + 1))
    g[:, 0] = OFFSETS
    return g


def replan_reference(C: np.ndarray, A: np.ndarray, G: np.ndarray, delta: float) -> np.ndarray:
    """One replan of every robot with the planner's own closed form (second formulation).

    Neighbours' plans and shapes are shifted by delta, tau_i = sum_j c_ij (alpha_j - gamma_ij)
    with gamma_ij = gamma_1j - gamma_1i (docs/model.md §1), d_i = own plan's derivatives at delta.
    """
    n = C.shape[0]
    y = shift_matrix(ORDER, delta)
    e = continuity_matrix(ORDER, L)
    shifted = A @ y.T
    g_next = G @ y.T
    out = np.empty_like(A)
    for i in range(n):
        tau = sum(C[i, j] * (shifted[j] - (g_next[j] - g_next[i])) for j in range(n))
        d = e @ shifted[i]
        # d must equal the derivatives of the previous plan at delta.
        for r in range(L):
            assert d[r] == pytest.approx(evaluate(A[i], delta, derivative=r), rel=1e-12, abs=1e-12)
        out[i] = SOLVER.solve(tau, d)
    return out


@pytest.mark.parametrize("C", [C_CHAIN, C_FULL, C_CUT])
@pytest.mark.parametrize("delta", [0.0, DELTA])
def test_update_matrices_match_per_robot_replans(C: np.ndarray, delta: float) -> None:
    rng = np.random.default_rng(4)
    A = rng.normal(size=(4, ORDER + 1)) * 0.3 ** np.arange(ORDER + 1)
    G = offsets_g() + np.concatenate([np.zeros((4, 1)), rng.normal(size=(4, ORDER)) * 0.1], axis=1)
    G[0] = 0.0
    M, Lm, T = update_matrices(C, SOLVER, delta)
    step = (M @ A.reshape(-1) - Lm @ T @ G.reshape(-1)).reshape(A.shape)
    ref = replan_reference(C, A, G, delta)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(step, ref, atol=STEP_TOL * scale)
    np.testing.assert_allclose(
        iterate(C, SOLVER, delta, A, G, 1)[1], step, rtol=0, atol=STEP_TOL * scale
    )


def test_limit_spectrum_is_unit_block_and_spectrum_of_c() -> None:
    """T = I: spectrum of M = {1 (N l times)} + eig(C) (p + 1 - l times each)."""
    M, _, _ = update_matrices(C_CHAIN, SOLVER, 0.0)
    ev = np.linalg.eigvals(M)
    ev_c = np.linalg.eigvals(C_CHAIN)
    expected = np.concatenate([np.ones(4 * L), np.repeat(ev_c, ORDER + 1 - L)])
    key = np.lexsort
    got = ev[key((np.round(ev.imag, 6), np.round(ev.real, 6)))]
    want = expected[key((np.round(expected.imag, 6), np.round(expected.real, 6)))]
    np.testing.assert_allclose(got, want, atol=EIG_TOL)
    report = consensus_report(C_CHAIN, SOLVER, DELTA)
    non_unit_c = np.abs(ev_c[np.abs(ev_c - 1.0) > EIG_TOL]).max()
    assert report.rate_limit == pytest.approx(non_unit_c, abs=EIG_TOL)
    assert report.rho_limit == pytest.approx(1.0, abs=EIG_TOL)
    assert spectral_radius(M) == pytest.approx(1.0, abs=EIG_TOL)


@pytest.mark.parametrize("C", [C_CHAIN, C_FULL])
def test_limit_iteration_reaches_consensus_on_the_trajectory(C: np.ndarray) -> None:
    """delta -> 0: followers' plans -> leader's plan + offset (not mirrored), at rate of M."""
    rng = np.random.default_rng(11)
    G = offsets_g()
    leader = rng.normal(size=ORDER + 1) * 0.5 ** np.arange(ORDER + 1)
    A0 = rng.normal(size=(4, ORDER + 1))
    A0[0] = leader
    # Followers start at the formation's position, velocity, acceleration:
    # E alpha_i = E (alpha_1 + g_i).
    e = continuity_matrix(ORDER, L)
    for i in range(1, 4):
        A0[i, :L] = (leader + G[i])[:L]
    assert np.allclose(e @ A0[1], e @ (leader + G[1]))
    hist = iterate(C, SOLVER, 0.0, A0, G, 400)
    final = hist[-1]
    np.testing.assert_allclose(final[0], leader, atol=1e-12)  # the leader never changes
    for i in range(1, 4):
        np.testing.assert_allclose(final[i], leader + G[i], atol=CONSENSUS_TOL)
        # Evaluate the trajectories: x_i(t) - x_1(t) = s_{1,i} = +OFFSETS[i].
        t = np.linspace(0.0, 1.0, 11)
        gap = evaluate(final[i], t) - evaluate(final[0], t)
        np.testing.assert_allclose(gap, OFFSETS[i], atol=CONSENSUS_TOL)
    report = consensus_report(C, SOLVER, DELTA)
    assert report.consensus and report.c_converges and report.leader == 0 and report.leader_row_ok
    assert empirical_rate(hist) == pytest.approx(report.rate_limit, abs=RATE_TOL)


def test_limit_fixed_point_with_inconsistent_initial_derivatives() -> None:
    """The continuity values never change at T = I: A_c = P(alpha_1 + g_i) + Z E alpha_i(0)."""
    rng = np.random.default_rng(12)
    G = offsets_g()
    A0 = rng.normal(size=(4, ORDER + 1))
    hist = iterate(C_CHAIN, SOLVER, 0.0, A0, G, 600)
    e = continuity_matrix(ORDER, L)
    for i in range(1, 4):
        expected = SOLVER.projector @ (A0[0] + G[i]) + SOLVER.lift @ (e @ A0[i])
        np.testing.assert_allclose(
            hist[-1, i], expected, atol=CONSENSUS_TOL * np.abs(expected).max()
        )


@pytest.mark.parametrize("C", [C_CUT, C_CLIQUE])
def test_no_leader_path_is_not_consensus(C: np.ndarray) -> None:
    report = consensus_report(C, SOLVER, DELTA)
    assert not report.consensus
    assert report.leader == 0 and report.leader_row_ok
    if C is C_CUT:
        assert not report.c_converges  # the 2-3 pair oscillates (eigenvalue -1)
        assert report.rate_limit == pytest.approx(1.0, abs=EIG_TOL)
    else:
        assert report.c_converges  # converges, but to the followers' own average
    # And the iteration indeed misses the leader's plan.
    G = offsets_g()
    rng = np.random.default_rng(2)
    A0 = np.zeros((4, ORDER + 1))
    A0[:, 0] = rng.normal(size=4) + OFFSETS
    hist = iterate(C, SOLVER, 0.0, A0, G, 400)
    errs = consensus_errors(hist, G, 0.0)
    assert errs[-1] > 1e-3


def test_leader_row_check() -> None:
    bad = C_CHAIN.copy()
    bad[2] = [0.0, 0.25, 0.5, 0.25]  # c_22 != 0 for a follower
    assert not consensus_report(bad, SOLVER, DELTA).leader_row_ok
    with pytest.raises(InvalidParameter):
        consensus_report(C_CHAIN * 0.9, SOLVER, DELTA)


@pytest.mark.parametrize("C", [C_CHAIN, C_FULL])
def test_delta_error_rate_matches_spectrum(
    C: np.ndarray, capsys: pytest.CaptureFixture[str]
) -> None:
    """delta = 1/40 s (not covered by the proof): measure, don't assume (docs/model.md §7)."""
    report = consensus_report(C, SOLVER, DELTA)
    rng = np.random.default_rng(5)
    G = offsets_g()
    A0 = rng.normal(size=(4, ORDER + 1)) * 1e-3
    # A moving leader of low degree (constant acceleration): its shifted coefficients grow
    # only quadratically in k, so round-off does not masquerade as error growth.
    A0[0, :3] = [0.3, 1.0, -0.5]
    A0[1:, 0] += OFFSETS[1:]
    hist = iterate(C, SOLVER, DELTA, A0, G, 200)
    errs = consensus_errors(hist, G, DELTA)
    rate = empirical_rate(errs)
    assert rate == pytest.approx(report.error_rho_delta, abs=RATE_TOL)
    assert report.rho_delta >= 1.0 - EIG_TOL  # the leader block is Y
    assert report.error_stable_delta == (report.error_rho_delta < 1.0)
    with capsys.disabled():
        print(
            f"\ndelta=1/40: rho(M)={report.rho_delta:.6f}, error rho={report.error_rho_delta:.6f}, "
            f"empirical={rate:.6f}, rate_limit={report.rate_limit:.6f}, "
            f"top |eig|={np.round(report.magnitudes_delta[:4], 6).tolist()}"
        )


def test_delta_hovering_leader_coefficients_converge_when_stable() -> None:
    """A hovering leader and constant offsets: A(k) itself converges iff the error is stable."""
    report = consensus_report(C_FULL, SOLVER, DELTA)
    assert report.error_stable_delta
    G = offsets_g()
    A0 = np.zeros((4, ORDER + 1))
    A0[:, 0] = OFFSETS + np.array([0.0, 0.2, -0.1, 0.3])
    hist = iterate(C_FULL, SOLVER, DELTA, A0, G, 800)
    assert empirical_rate(hist) == pytest.approx(report.error_rho_delta, abs=RATE_TOL)
    np.testing.assert_allclose(hist[-1, :, 0], OFFSETS, atol=CONSENSUS_TOL)
