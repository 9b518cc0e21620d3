"""The separation layer (zform.team.separation) and the handling of late plans.

Against independent references: the QP's response to a continued plan against a dense KKT
solve of the same cost in another basis; predictions against a closed form; the filter
against the distances it must keep; and closed loops that collide without the layer.
"""

from __future__ import annotations

import numpy as np
import pytest

from zform import polynomials as poly
from zform.planner import follower_solver
from zform.scenario_file import load_scenario
from zform.sim.simulator import run_batch
from zform.team.agent_core import AgentBatch
from zform.team.broadcast import ROLE_FOLLOWER, ROLE_VIRTUAL, PlanBroadcast
from zform.team.schedule import ShapePoints, ShapeSchedule, build_group_trajectory
from zform.team.separation import Neighbours, SeparationConfig, SeparationLayer, predict
from zform.team.setup import agent_config
from zform.vehicle.params_file import load_vehicle

PLAN_TOLERANCE_M = 1e-9  # QP responses that must agree (float64, well-conditioned paths)
KEEP_TOLERANCE_M = 0.02  # filtered plan vs the distance it keeps (projection of a sampled path)


def _kkt_reference(samples: np.ndarray, d: np.ndarray) -> np.ndarray:
    """min sum_q w_q (sum_k kappa_k (alpha^(k) - f^(k))(t_q))^2 s.t. alpha^(k)(0) = d_k,
    solved densely in the Legendre basis on the solver's quadrature (one axis); returns the
    plan's values at 50 times."""
    sol = follower_solver()
    n = sol.order + 1
    x = 2.0 * sol.nodes / sol.horizon - 1.0
    eye = np.eye(n)
    rows = [np.polynomial.legendre.legvander(x, sol.order)]
    for k in (1, 2):
        rows.append(
            np.stack(
                [
                    np.polynomial.legendre.legval(x, np.polynomial.legendre.legder(eye[m], k))
                    * 2.0**k
                    for m in range(n)
                ],
                axis=1,
            )
        )
    weights = np.tile(np.polynomial.legendre.leggauss(n)[1] / 16.0, 8)
    a = sum(sol.kappa[k] * rows[k] for k in range(3))
    rhs = sum(sol.kappa[k] * samples[k] for k in range(3))
    e = np.stack(
        [
            np.array(
                [
                    np.polynomial.legendre.legval(-1.0, np.polynomial.legendre.legder(eye[m], k))
                    * 2.0**k
                    if k
                    else (-1.0) ** m
                    for m in range(n)
                ]
            )
            for k in range(3)
        ]
    )
    sw = np.sqrt(weights)[:, None]
    kkt = np.block([[2.0 * (a * sw).T @ (a * sw), e.T], [e, np.zeros((3, 3))]])
    rhs_full = np.concatenate([2.0 * (a * sw).T @ (rhs * sw[:, 0]), d])
    legendre = np.linalg.solve(kkt, rhs_full)[:n]
    return np.polynomial.legendre.legval(2.0 * np.linspace(0.0, 1.0, 50) - 1.0, legendre)


def test_predict_is_the_plan_inside_its_horizon_and_a_straight_line_after() -> None:
    rng = np.random.default_rng(1)
    c = rng.normal(size=(3, 11)) * 0.3
    times = np.linspace(0.0, 1.0, 21)
    age = 0.4
    p, v, a = predict(c, np.array(age), times, 1.0)
    for axis in range(3):
        for k, s in enumerate(times):
            u = age + s
            if u <= 1.0:
                want = poly.evaluate(c[axis], u)
                want_v = poly.evaluate(c[axis], u, 1)
                want_a = poly.evaluate(c[axis], u, 2)
            else:
                want_v = poly.evaluate(c[axis], 1.0, 1)
                want = poly.evaluate(c[axis], 1.0) + (u - 1.0) * want_v
                want_a = 0.0
            assert p[k, axis] == pytest.approx(want, abs=1e-12)
            assert v[k, axis] == pytest.approx(want_v, abs=1e-12)
            assert a[k, axis] == pytest.approx(want_a, abs=1e-12)


def test_the_qp_answers_a_continued_plan_as_a_dense_kkt_solve_does() -> None:
    sol = follower_solver()
    rng = np.random.default_rng(0)
    c = rng.normal(size=(4, 11)) * 0.3
    d = rng.normal(size=(4, 3))
    times = np.linspace(0.0, 1.0, 50)
    for age in (0.1, 0.3, 0.5):
        p, v, a = predict(c, np.array(age), sol.nodes, sol.horizon)
        samples = np.moveaxis(np.stack([p, v, a], axis=0), -1, 0)  # (4, 3, Q)
        plan = sol.solve(sol.project_feasible(samples), d)
        for axis in range(4):
            ref = _kkt_reference(samples[axis], d[axis])
            assert np.max(np.abs(poly.evaluate(plan[axis], times) - ref)) < PLAN_TOLERANCE_M


def _batch(scenario: str = "square-to-line") -> AgentBatch:
    sc = load_scenario(scenario)
    cfg = agent_config(sc, load_vehicle(sc.vehicle_file))
    return AgentBatch(
        cfg,
        ShapeSchedule.from_scenario(sc),
        build_group_trajectory(sc),
        np.array([1]),
        np.zeros((1, 3)),
        np.array([0]),
        sc.robots + 1,
    )


def _targets(
    batch: AgentBatch, c: np.ndarray, age: np.ndarray, robot: np.ndarray, weighed: np.ndarray
) -> np.ndarray:
    """Each sender's plan ``c`` (B, K, 4, P), ``age`` (B, K) s old, as the replan's target
    takes it (AgentBatch._target with all the weight on that sender, no shape terms)."""
    b, k, _, p = c.shape
    t = 10.0
    latest = PlanBroadcast.empty((b, k), p - 1)
    latest.coefficients[...] = c
    latest.t0[...] = t - age
    latest.role[...] = np.where(robot, ROLE_FOLLOWER, ROLE_VIRTUAL)
    here, there = np.zeros((b, 4)), np.zeros((b, k, 4))
    points = ShapePoints(
        q=here, goal=here, goal_next=here, trade_goal=here, sender_index=np.zeros((b, k), int),
        slot_j=np.zeros((b, k), int), give_j=np.zeros((b, k), int),
        take_j=np.zeros((b, k), int), goal_j=there, q_j=there, trade_goal_j=there,
        goal_next_j=there,
    )  # fmt: skip
    out = np.empty_like(c)
    for j in range(k):
        weight = np.zeros((b, k))
        weight[:, j] = 1.0
        none = np.zeros(p)
        out[:, j] = batch._target(t, latest, weight, weighed, points, none, none, False)[0]
    return out


def test_a_late_follower_plan_is_continued_not_extrapolated() -> None:
    """A follower plan with a steep tail, half a second late: the old shift put the target
    metres off at the end of the horizon; the continuation keeps the QP's answer to it."""
    batch = _batch()
    sol = batch.solver
    c = np.zeros((1, 1, 4, 11))
    c[0, 0, 0, 1] = 0.5  # 0.5 m/s along x ...
    c[0, 0, 0, 10] = 2.0  # ... with a tail the QP left free: +2 m at t_h, steep after
    age = np.array([[0.5]])
    target = _targets(batch, c, age, np.array([[True]]), np.array([[True]]))[0, 0]
    shifted = poly.shift(c[0, 0], 0.5)
    d = np.zeros((4, 3))
    times = np.linspace(0.0, 1.0, 50)
    p, v, a = predict(c[0, 0], np.array(0.5), sol.nodes, sol.horizon)
    samples = np.moveaxis(np.stack([p, v, a], axis=0), -1, 0)
    ref = _kkt_reference(samples[0], d[0])
    got = poly.evaluate(sol.solve(target, d)[0], times)
    old = poly.evaluate(sol.solve(shifted, d)[0], times)
    assert np.max(np.abs(got - ref)) < PLAN_TOLERANCE_M
    assert np.max(np.abs(poly.evaluate(shifted[0], times))) > 10.0  # what the shift asked for
    assert np.max(np.abs(old - ref)) > 1.0


def test_the_virtual_leaders_plan_is_shifted_at_any_age() -> None:
    batch = _batch()
    c = np.random.default_rng(2).normal(size=(1, 1, 4, 11))
    heard = np.array([[True]])
    target = _targets(batch, c, np.array([[0.3]]), np.array([[False]]), heard)
    np.testing.assert_allclose(target[0, 0], poly.shift(c[0, 0], 0.3), rtol=0, atol=1e-12)


def test_plans_without_weight_are_not_continued() -> None:
    """A sender never heard, or dead, has a plan that only grows older: its row carries no
    weight, so it adds nothing and builds no continuation; a heard late plan still does."""
    batch = _batch()
    c = np.random.default_rng(3).normal(size=(1, 3, 4, 11))
    robot = np.array([[True, True, True]])
    weighed = np.array([[False, True, False]])
    for replan in range(5):
        age = np.array([[2.0 + 0.025 * replan, 0.5, 7.0 + 0.025 * replan]])
        target = _targets(batch, c, age, robot, weighed)
        assert np.all(target[0, [0, 2]] == 0.0)
        continued = c[0, 1] @ batch._continuation(1000).T
        np.testing.assert_array_equal(target[0, 1], continued)
    assert list(batch._continuations) == [1000]  # the heard plan's age only


def _straight(start: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """(4, P) plan: start + velocity t, yaw 0."""
    c = np.zeros((4, 11))
    c[:3, 0] = start
    c[:3, 1] = velocity
    return c


def _layer(**kw: float) -> SeparationLayer:
    return SeparationLayer(SeparationConfig(**kw), follower_solver())  # type: ignore[arg-type]


def test_a_plan_far_from_everyone_is_kept_exactly() -> None:
    layer = _layer()
    alpha = _straight(np.array([0.0, 0.0, 1.5]), np.array([0.5, 0.0, 0.0]))[None]
    other = _straight(np.array([0.0, 5.0, 1.5]), np.array([0.5, 0.0, 0.0]))[None, None]
    d = np.stack([alpha[0, :, 0], alpha[0, :, 1], 2 * alpha[0, :, 2]], axis=-1)[None]
    out = layer.apply(alpha, d, Neighbours(other, np.array([[0.3]]), np.ones((1, 1), bool)))
    assert not out.filtered[0]
    assert out.coefficients is alpha


def test_head_on_the_filtered_plan_keeps_the_margin_from_the_prediction() -> None:
    """Two robots 2 m apart closing at 1.6 m/s; robot 2's plan is 0.3 s old."""
    layer = _layer()
    cfg = layer.config
    age = 0.3
    alpha = _straight(np.array([0.0, 0.0, 1.5]), np.array([0.8, 0.0, 0.0]))[None]
    # Robot 2's plan started 0.3 s ago at x = 2.24 heading back toward robot 1.
    other = _straight(np.array([2.0 + 0.8 * age, 0.0, 1.5]), np.array([-0.8, 0.0, 0.0]))
    d = np.stack([alpha[0, :, 0], alpha[0, :, 1], 2 * alpha[0, :, 2]], axis=-1)[None]
    nb = Neighbours(other[None, None], np.array([[age]]), np.ones((1, 1), bool))
    out = layer.apply(alpha, d, nb)
    assert out.filtered[0]
    times = np.linspace(0.0, 1.0, 101)
    mine, _, _ = predict(out.coefficients[0, :3], np.array(0.0), times, 1.0)
    theirs, _, _ = predict(other[:3], np.array(age), times, 1.0)
    gap = np.linalg.norm(mine - theirs, axis=-1)
    margin = float(cfg.margin(np.array(age), np.array(0.8)))
    assert gap.min() > margin - KEEP_TOLERANCE_M
    # ... while the QP's plan went straight through.
    straight, _, _ = predict(alpha[0, :3], np.array(0.0), times, 1.0)
    assert np.linalg.norm(straight - theirs, axis=-1).min() < margin - 0.2
    # The filtered plan starts where the QP's did (continuity kept).
    np.testing.assert_allclose(out.coefficients[0, :3, :2], alpha[0, :3, :2], atol=1e-9)


def test_the_floor_is_a_barrier_too() -> None:
    layer = _layer()
    alpha = _straight(np.array([0.0, 0.0, 0.8]), np.array([0.0, 0.0, -1.0]))[None]
    d = np.stack([alpha[0, :, 0], alpha[0, :, 1], 2 * alpha[0, :, 2]], axis=-1)[None]
    nb = Neighbours(np.zeros((1, 0, 4, 11)), np.zeros((1, 0)), np.zeros((1, 0), bool))
    out = layer.apply(alpha, d, nb)
    assert out.filtered[0]
    z, _, _ = predict(out.coefficients[0, 2:3], np.array(0.0), np.linspace(0, 1, 101), 1.0)
    lowest = layer.config.box_min[2] + layer.config.wall_margin_m
    assert z.min() > lowest - KEEP_TOLERANCE_M


def test_an_invalid_setting_names_its_field() -> None:
    from zform.errors import InvalidParameter

    with pytest.raises(InvalidParameter, match=r"safety\.separation_m"):
        SeparationConfig(separation_m=-1.0)
    with pytest.raises(InvalidParameter, match="box_min/box_max"):
        SeparationConfig(box_min=(0.0, 0.0, 5.0), box_max=(1.0, 1.0, 5.1))


@pytest.mark.slow
def test_study1_at_300_ms_collides_without_the_layer_and_not_with_it() -> None:
    # Every trade through the handshake ("live"): trades then take a second at 300 ms.
    sc = load_scenario("square-to-line").with_overrides(delay_ms=300.0, assignment="live")
    seeds = [9, 10, 11]
    with_layer, _ = run_batch(sc, seeds)
    without, _ = run_batch(sc.with_overrides(safety=False), seeds)
    assert sum(r.collisions for r in without) > 0
    assert all(r.collisions == 0 for r in with_layer)
    assert min(r.min_separation_m for r in with_layer) > 0.6
    assert all(r.converged for r in with_layer)
    assert all(r.swaps > 0 for r in with_layer)  # trades complete at 300 ms
    assert sum(r.safety_interventions for r in with_layer) > 0


def test_activity_log_keeps_the_largest_shift_and_hold_of_each_window() -> None:
    from zform.team.separation import ActivityLog

    log = ActivityLog(2, rate_hz=20.0)
    rng = np.random.default_rng(1)
    shifts = rng.uniform(0.0, 0.5, size=(40, 2))
    holds = rng.integers(0, 5, size=(40, 2))
    for k in range(40):  # 1 s of 40 Hz replans, two per window
        log.update(k / 40.0, shifts[k], holds[k])
    a = log.arrays()
    assert a["activity_time"].tolist() == pytest.approx([k / 20.0 for k in range(20)])
    # A sample is taken at the first replan of its window and holds what came before it.
    assert a["layer_shift_m"][0].tolist() == shifts[0].tolist()
    for w in range(1, 20):
        window = slice(2 * w - 1, 2 * w + 1)
        assert a["layer_shift_m"][w].tolist() == shifts[window].max(axis=0).tolist()
        assert a["hold"][w].tolist() == holds[window].max(axis=0).tolist()
    assert log.arrays(slice(1, 2))["layer_shift_m"].shape == (20, 1)


@pytest.mark.slow
def test_the_recording_shows_what_the_layer_did_as_the_trial_counted_it() -> None:
    sc = load_scenario("square-to-line").with_overrides(delay_ms=300.0, assignment="live")
    results, rec = run_batch(sc, [9, 10], record=2)
    a = rec.arrays()
    assert a["layer_shift_m"].shape == (a["activity_time"].size, 2, 4) == a["hold"].shape
    for r, result in enumerate(results):
        assert result.safety_max_shift_m > 0.0
        assert a["layer_shift_m"][:, r].max() == pytest.approx(result.safety_max_shift_m)
    assert a["hold"].max() > 0  # robots waited for their trades at 300 ms


def _continued(coefficients: np.ndarray, u: float, horizon: float) -> tuple[np.ndarray, ...]:
    """Position, velocity, acceleration of one plan (A, n) at local time u, by numpy's own
    polynomial evaluation; past the horizon, on at the velocity it ends with."""
    from numpy.polynomial import polynomial as npoly

    at = min(u, horizon)
    p, v, a = (
        np.array([npoly.polyval(at, npoly.polyder(c, m)) for c in coefficients]) for m in range(3)
    )
    if u > horizon:
        return p + (u - horizon) * v, v, np.zeros_like(a)
    return p, v, a


@pytest.mark.parametrize("lead", [(7,), (3, 5)])
def test_predictions_match_polynomial_evaluation(lead: tuple[int, ...]) -> None:
    """Plans all of one age (the shared-basis product) and of different ages (a basis per
    plan), inside and past the horizon, against numpy's evaluation of each plan alone."""
    rng = np.random.default_rng(4)
    coefficients = rng.normal(size=(*lead, 3, 11)) * 0.5
    cases = [
        (ages, times)
        for ages in (np.zeros(lead), np.full(lead, 0.3), rng.uniform(0.0, 0.5, size=lead))
        for times in (np.linspace(0.0, 1.4, 15), np.linspace(0.0, 0.45, 10))  # past, inside
    ]
    for ages, times in cases:
        got = predict(coefficients, ages, times, 1.0)
        for index in np.ndindex(*lead):
            for s, t in enumerate(times):
                want = _continued(coefficients[index], ages[index] + t, 1.0)
                for g, w in zip(got, want, strict=True):
                    np.testing.assert_allclose(g[index][s], w, rtol=1e-10, atol=1e-10)


def test_a_batch_can_continue_late_plans_before_its_first_replan() -> None:
    """The exact feasible projection behind the continuations is built with the batch, not
    at the first late plan in flight."""
    from zform.planner import FollowerSolver

    solver = follower_solver()
    solver.__dict__.pop("_feasible_stage2", None)  # as in a process that never used it
    assert "_feasible_stage2" not in solver.__dict__
    batch = _batch()
    assert batch.solver is solver
    assert isinstance(solver, FollowerSolver) and "_feasible_stage2" in solver.__dict__
