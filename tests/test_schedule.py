"""The shape schedule's fast paths against the general ones they stand in for."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from zform.planner import follower_solver
from zform.scenario_file import load_scenario
from zform.shapes import Progress, progress, progress_derivatives
from zform.team.schedule import ShapeSchedule

SCENARIOS = ("square-to-line", "hexagon-to-v", "leader-follow", "study2", "grid-to-line-9")


@pytest.mark.parametrize("kind", list(Progress))
def test_all_derivatives_at_once_equal_one_at_a_time(kind: Progress) -> None:
    u = np.concatenate([np.linspace(-0.5, 1.5, 4001), [0.0, 1.0, 0.1464, 0.5]])
    stacked = progress_derivatives(kind, u, 5)
    for k in range(5):
        one = progress(kind, u, 0.0, 1.0, k)
        # Near a zero crossing the summation order shows: absolute, at the derivative's scale.
        np.testing.assert_allclose(stacked[k], one, rtol=0, atol=1e-13 * (1 + np.max(np.abs(one))))


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("kind", list(Progress))
def test_b_derivatives_equal_b(name: str, kind: Progress) -> None:
    sch = dataclasses.replace(ShapeSchedule.from_scenario(load_scenario(name)), kind=kind)
    t = np.linspace(-1.0, 25.0, 2601)
    for index in range(sch.offsets.shape[0]):
        stacked = sch.b_derivatives(np.asarray(index), t, 3)
        for k in range(3):
            one = sch.b(index, t, k)
            np.testing.assert_allclose(
                stacked[k], one, rtol=0, atol=1e-13 * (1 + np.max(np.abs(one)))
            )


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("kind", list(Progress))
def test_settled_horizon_profiles_are_exactly_the_general_ones(
    name: str, kind: Progress, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = load_scenario(name)
    sch = dataclasses.replace(ShapeSchedule.from_scenario(sc), kind=kind)
    solver = follower_solver()
    reach = float(solver.nodes.max())
    edges = np.concatenate([sch.starts[1:] - reach, sch.starts[1:], sch.ends[1:]])
    times = np.concatenate([np.linspace(-1.0, sc.duration_s + 2.0, 2001), edges])
    times = np.concatenate([times, np.nextafter(times, -np.inf), np.nextafter(times, np.inf)])
    settled = [t for t in times if sch._settled_over_horizon(float(t), reach)]
    assert 0 < len(settled) < times.size  # both cases occur
    fast = [sch.horizon_profiles(float(t), solver) for t in settled]
    monkeypatch.setattr(ShapeSchedule, "_settled_over_horizon", lambda self, t, h: False)
    for t, (b1, b2) in zip(settled, fast, strict=True):
        g1, g2 = sch.horizon_profiles(float(t), solver)  # the general computation
        assert not np.any(b1) and not np.any(b2)
        assert not np.any(g1) and not np.any(g2), t  # exactly what the fast path returns


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("kind", list(Progress))
def test_the_profiles_are_the_sampled_formulas(name: str, kind: Progress) -> None:
    """The compiled profiles (zform.kernels.schedule) are b's numpy derivatives, re-based as
    eq. (8) re-bases them, to rounding, around every change's start and end; zero exactly
    where those are zero (a profile over, or not begun within the horizon)."""
    sc = load_scenario(name)
    sch = dataclasses.replace(ShapeSchedule.from_scenario(sc), kind=kind)
    solver = follower_solver()
    reach = float(solver.nodes.max())
    k = len(solver.kappa)
    edges = np.concatenate([sch.starts[1:] - reach, sch.starts[1:], sch.ends[1:]])
    times = np.concatenate([np.linspace(-1.0, sc.duration_s + 2.0, 401), edges])
    times = np.concatenate([times, np.nextafter(times, -np.inf), np.nextafter(times, np.inf)])
    skipped = 0
    for t in times:
        tt = np.asarray(t)
        nodes = tt[..., None] + solver.nodes
        idx = sch.active(tt)
        b_now = sch.b(idx, tt)
        s1 = sch.b_derivatives(idx, nodes, k)
        s1[..., 0, :] -= b_now[..., None]
        s1 = np.where((1.0 - b_now)[..., None, None] > 1e-12, s1 / max(1.0 - b_now, 1e-12), 0.0)
        nxt = min(int(idx) + 1, sch.offsets.shape[0] - 1)
        s2 = np.where(int(idx) + 1 < sch.offsets.shape[0], sch.b_derivatives(nxt, nodes, k), 0.0)
        for got, want in zip(sch._profile_samples(tt, solver), (s1, s2), strict=True):
            np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
            assert np.array_equal(got == 0.0, want == 0.0)
        skipped += not np.any(s2)
    assert 0 < skipped < times.size


def test_a_point_held_past_the_end_of_its_change_goes_on_without_jumping() -> None:
    from zform.team.schedule import TAIL_SPEED_MPS

    sc = load_scenario("square-to-line")
    sched = ShapeSchedule.from_scenario(sc)
    end = float(sched.ends[1])
    q = np.array([[0.0, 0.0, 0.0, 0.0]])
    goal = np.array([[1.5, 0.0, 0.0, 0.0]])
    # Eq. (8) proper still brings a moving point to its goal at the end of its change.
    at_end = sched.advance(q, goal, end - 1.0, end)
    np.testing.assert_allclose(at_end, goal, atol=1e-12)
    # A point still 1.5 m short after the end moves at TAIL_SPEED_MPS, not all the way.
    later = sched.advance(q, goal, end + 0.1, end + 0.6)
    np.testing.assert_allclose(later[0, 0], 0.5 * TAIL_SPEED_MPS, atol=1e-12)
    # In two steps or one: a neighbour moving a broadcast point on agrees with its robot.
    mid = sched.advance(q, goal, end + 0.1, end + 0.35)
    np.testing.assert_allclose(sched.advance(mid, goal, end + 0.35, end + 0.6), later, atol=1e-12)
    # And it arrives (1.5 m at 0.8 m/s, before the next change starts at 7 s).
    np.testing.assert_allclose(sched.advance(q, goal, end + 0.1, end + 1.99), goal, atol=1e-12)


def test_relabel_follows_the_slot_maps_of_every_change_in_between() -> None:
    from zform.scenario_file import load_scenario

    sched = ShapeSchedule.from_scenario(load_scenario("helix-12"))
    m1, m2 = sched.slot_maps[1], sched.slot_maps[2]
    slots = np.array([0, 5, 11, -1])
    assert sched.relabel(slots, np.zeros(4, int), np.zeros(4, int)).tolist() == slots.tolist()
    assert sched.relabel(slots, np.zeros(4, int), np.ones(4, int)).tolist() == [
        int(m1[0]), int(m1[5]), int(m1[11]), -1
    ]
    two = sched.relabel(slots, np.zeros(4, int), np.full(4, 2))
    assert two.tolist() == [int(m2[m1[0]]), int(m2[m1[5]]), int(m2[m1[11]]), -1]
    # Per element: each slot from its own shape.
    mixed = sched.relabel(np.array([3, 3]), np.array([0, 1]), np.array([2, 2]))
    assert mixed.tolist() == [int(m2[m1[3]]), int(m2[3])]


@pytest.mark.parametrize("name", ["study2", "square-to-line", "leader-follow"])
def test_a_horizon_inside_one_piece_projects_to_that_piece_exactly(name: str) -> None:
    """Where g is one polynomial over the whole horizon, project_trajectory gives g itself
    (values and the derivatives the cost weighs, at every quadrature node), without sampling;
    a horizon that meets a knot falls back to the sampled projection."""
    from zform.team import schedule as sched_mod

    sc = load_scenario(name)
    traj = sched_mod.build_group_trajectory(sc)
    solver = follower_solver(order=10, horizon=sc.planner.horizon_s)
    powers = np.arange(solver.order + 1)
    exact_windows = sampled = 0
    for t in np.linspace(-1.0, sc.duration_s + 1.0, 157):
        exact = sched_mod.window_polynomial(traj, float(t), solver.horizon, solver.order)
        nodes = float(t) + solver.nodes
        if exact is None:
            sampled += 1
            inner = getattr(traj, "inner", traj)
            local = float(t) - getattr(traj, "delay_s", 0.0)
            knots = np.asarray(inner.knots)
            assert np.any((knots > local) & (knots < local + solver.horizon)), t
            continue
        exact_windows += 1
        assert np.array_equal(sched_mod.project_trajectory(traj, float(t), solver), exact)
        for d in range(len(solver.kappa)):
            # d-th derivative of sum_n c_n u^n at the nodes' local times u
            scale = np.array([float(np.prod(np.arange(n - d + 1, n + 1))) for n in powers])
            u_pow = solver.nodes[:, None] ** np.clip(powers - d, 0, None)
            values = (u_pow * np.where(powers >= d, scale, 0.0)) @ exact.T
            np.testing.assert_allclose(values, traj.evaluate(nodes, d), rtol=0, atol=1e-9)
    assert exact_windows > 0
    if name != "square-to-line":  # a hover has no knot
        assert sampled > 0


def test_the_shape_in_force_at_one_time_is_searchsorteds() -> None:
    """ShapeSchedule.active of one float (a replan's time) against its array form: before,
    at and between the changes' starts, NaN and infinities."""
    sched = ShapeSchedule.from_scenario(load_scenario("square-to-line"))
    times = [-np.inf, -1.0, 0.0, 1.0, 1.0 - 1e-12, 3.0, 7.0, 7.0 + 1e-12, 40.0, np.inf, np.nan]
    for t in times:
        one = sched.active(float(t))
        assert one == sched.active(np.array([t]))[0], t
        assert isinstance(one, np.integer)
    assert sched.active(7.0) == 2 and sched.active(6.99) == 1
