"""Why followers keep a least confidence in the leader (zform.confidence.LEADER_WEIGHT_FLOOR).

At δ = 1/40 s the per-tick plan update of a follower mode coupled through an eigenvalue λ of
the follower block of C is (λ (I - ZE) + ZE) Y (eq. (7)); Theorem 3.1 only covers δ -> 0.
These tests pin the numbers the floor is chosen from, and show the floor stabilises a
graph (a 3 x 3 grid where uniform weights diverge).
"""

from __future__ import annotations

import numpy as np

from zform.confidence import LEADER_WEIGHT_FLOOR, confidence_weights, with_leader_floor
from zform.consensus import update_matrices
from zform.planner import follower_solver
from zform.polynomials import shift_matrix
from zform.shapes import grid

DELTA_S = 1.0 / 40.0


def mode_radius(lam: complex, extra_ticks: int = 0) -> float:
    """Spectral radius of a scalar mode with neighbours' plans ``extra_ticks`` older."""
    s = follower_solver()
    y = shift_matrix(s.order, DELTA_S)
    p = s.projector
    ze = np.eye(s.order + 1) - p
    n = s.order + 1
    d = extra_ticks
    a = np.zeros(((d + 1) * n, (d + 1) * n), dtype=complex)
    a[:n, :n] = ze @ y
    a[:n, d * n : (d + 1) * n] += lam * p @ np.linalg.matrix_power(y, 1 + d)
    for j in range(1, d + 1):
        a[j * n : (j + 1) * n, (j - 1) * n : j * n] = np.eye(n)
    return float(max(abs(np.linalg.eigvals(a))))


def test_mode_is_stable_inside_the_floor_and_unstable_near_one() -> None:
    bound = 1.0 - LEADER_WEIGHT_FLOOR
    for theta in np.linspace(0.0, 2.0 * np.pi, 25):
        lam = bound * np.exp(1j * theta)
        assert mode_radius(lam) < 0.93
        assert mode_radius(lam, extra_ticks=1) < 0.95
        assert mode_radius(lam, extra_ticks=2) < 0.96
    assert mode_radius(0.9) > 1.05  # what uniform weights over many neighbours give


def grid_confidence(floor: float | None) -> np.ndarray:
    offsets = grid(3, 3, 1.2).offsets[:, :3]
    n = len(offsets) + 1
    c = np.zeros((n, n))
    c[0, 0] = 1.0  # the (virtual) leader's row e_1
    for i, o in enumerate(offsets):
        d = np.linalg.norm(offsets - o, axis=1)
        mask = np.concatenate([[True], (d <= 1.8) & (d > 0)])
        w = confidence_weights(
            mask[None], np.concatenate([[0.0], d])[None], policy="uniform", h=1.8
        )
        if floor is not None:
            lead = np.zeros(n, dtype=bool)
            lead[0] = True
            w = with_leader_floor(w, lead[None], floor)
        c[i + 1] = w[0]
    return c


def follower_error_radius(c: np.ndarray, extra_ticks: int = 0) -> float:
    """Radius of the followers' error dynamics; neighbours' plans ``extra_ticks`` older."""
    s = follower_solver()
    n = s.order + 1
    if extra_ticks == 0:
        m, _, _ = update_matrices(c, s, DELTA_S)
        # The leader's block is Y (radius 1); the consensus error lives on the followers' block.
        return float(max(abs(np.linalg.eigvals(m[n:, n:]))))
    y = shift_matrix(s.order, DELTA_S)
    cf = c[1:, 1:]
    f = cf.shape[0] * n
    own = np.kron(np.eye(cf.shape[0]), (np.eye(n) - s.projector) @ y)
    coupled = np.kron(cf, s.projector @ np.linalg.matrix_power(y, 1 + extra_ticks))
    d = extra_ticks
    a = np.zeros(((d + 1) * f, (d + 1) * f))
    a[:f, :f] = own
    a[:f, d * f :] += coupled
    for j in range(1, d + 1):
        a[j * f : (j + 1) * f, (j - 1) * f : j * f] = np.eye(f)
    return float(max(abs(np.linalg.eigvals(a))))


def test_floor_stabilises_a_grid_that_uniform_weights_do_not() -> None:
    uniform = grid_confidence(None)
    floored = grid_confidence(LEADER_WEIGHT_FLOOR)
    # Uniform weights are barely stable with fresh plans and diverge with plans one period
    # older (a phase offset between robots' clocks, or one lost message).
    assert 0.95 < follower_error_radius(uniform) < 1.0
    assert follower_error_radius(uniform, extra_ticks=1) > 1.0
    assert follower_error_radius(floored) < 0.93
    assert follower_error_radius(floored, extra_ticks=2) < 0.96


def test_floor_keeps_rows_stochastic() -> None:
    c = grid_confidence(LEADER_WEIGHT_FLOOR)
    np.testing.assert_allclose(c.sum(axis=1), 1.0)
    assert np.all(c[1:, 0] >= LEADER_WEIGHT_FLOOR - 1e-12)
    assert np.all(np.diag(c)[1:] == 0.0)


def test_follower_weight_bounds_are_the_stability_limits_for_late_plans() -> None:
    """FOLLOWER_WEIGHT_BOUND[d]: stable (radius < 0.97) on the whole circle |λ| = bound, and
    a few percent more is not (the table is tight, not merely safe)."""
    from zform.confidence import FOLLOWER_WEIGHT_BOUND

    angles = np.linspace(0.0, 2.0 * np.pi, 13)
    for d in (0, 2, 4, 8):
        b = FOLLOWER_WEIGHT_BOUND[d]
        assert max(mode_radius(b * np.exp(1j * th), d) for th in angles) < 0.97
        assert max(mode_radius(1.03 * b * np.exp(1j * th), d) for th in angles) > 0.97
    assert np.all(np.diff(FOLLOWER_WEIGHT_BOUND) < 0.0)


def test_leader_floor_grows_with_plan_age() -> None:
    from zform.confidence import FOLLOWER_WEIGHT_BOUND, leader_floor_for_age

    floors = leader_floor_for_age(np.arange(25))
    assert floors[0] == LEADER_WEIGHT_FLOOR  # fresh plans: the fixed floor
    assert floors[4] == 1.0 - FOLLOWER_WEIGHT_BOUND[4]
    assert np.all(np.diff(floors) >= 0.0) and floors[-1] == 1.0 - FOLLOWER_WEIGHT_BOUND[-1]
    rows = with_leader_floor(
        np.array([[0.25, 0.25, 0.5], [0.25, 0.25, 0.5]]),
        np.array([[False, False, True], [False, False, True]]),
        np.array([0.5, 0.8]),
    )
    assert np.allclose(rows.sum(axis=1), 1.0)
    assert np.allclose(rows[:, 2], [0.5, 0.8]) and np.allclose(rows[1, :2], [0.1, 0.1])


def test_study1_survives_100_ms_of_plan_delay() -> None:
    """With the fixed floor this cell collided in 356 of 500 trials (BENCHMARKS.md, faults):
    the age-aware floor keeps the formation loop stable."""
    from zform.scenario_file import load_scenario
    from zform.sim.simulator import run_batch

    sc = load_scenario("square-to-line").with_overrides(delay_ms=100.0)
    results, _ = run_batch(sc, list(range(12)))
    assert sum(r.collisions for r in results) == 0
    assert all(r.converged for r in results)
    assert min(r.min_separation_m for r in results) > 0.5
