"""Convergence means every scheduled shape reached in its window (zform.team.progress)."""

from __future__ import annotations

import numpy as np

from zform.network import burst_loss_rates
from zform.scenario_file import load_scenario
from zform.sim.bus import MemoryBus, TrialStreams
from zform.team.progress import ShapeProgress
from zform.team.schedule import ShapeSchedule, build_group_trajectory

PLAN_DT_S = 0.025


def _feed(progress: ShapeProgress, place: object) -> None:
    """Run the schedule at the plan rate with positions from ``place(t, slots, k)``."""
    sched = progress.schedule
    n = sched.offsets.shape[1]
    slots = np.arange(n)[None, :]
    for t in np.arange(0.0, progress.duration_s, PLAN_DT_S):
        positions = place(t, slots)  # type: ignore[operator]
        k = int(sched.active(t))
        q = sched.offsets[k, slots[0], :3][None]
        progress.update(float(t), positions, slots, np.ones((1, n), bool), q)


def _study1() -> tuple[ShapeProgress, ShapeSchedule, object]:
    sc = load_scenario("square-to-line")
    sched = ShapeSchedule.from_scenario(sc)
    traj = build_group_trajectory(sc)
    return ShapeProgress(sched, traj, sc.duration_s, 1), sched, traj


def test_a_team_that_never_leaves_its_first_shape_has_not_converged() -> None:
    progress, sched, traj = _study1()
    g = traj.evaluate(0.0)[:3]  # type: ignore[attr-defined]
    _feed(progress, lambda t, slots: (g + sched.offsets[0, slots[0], :3])[None])
    # Study 1 ends in its first shape: the final check alone would pass.
    assert progress.holds_at_end[0]
    assert not progress.converged()[0]
    assert np.isnan(progress.reached_s[0, 1])


def test_a_team_that_flies_each_shape_on_time_converges() -> None:
    progress, sched, traj = _study1()

    def place(t: float, slots: np.ndarray) -> np.ndarray:
        k = int(sched.active(t))
        done = t >= sched.ends[k] + 0.5 if k else True
        shape = sched.offsets[k if done else k - 1, slots[0], :3]
        return (traj.evaluate(t)[:3] + shape)[None]  # type: ignore[attr-defined]

    _feed(progress, place)
    assert progress.converged()[0]
    np.testing.assert_allclose(progress.time_to_shape_s()[0], [4.5, 4.5], atol=PLAN_DT_S)


def test_a_team_in_shape_but_behind_the_group_trajectory_has_not_converged() -> None:
    progress, sched, traj = _study1()

    def place(t: float, slots: np.ndarray) -> np.ndarray:
        k = int(sched.active(t))
        lag = np.array([0.2, 0.0, 0.0])  # the whole formation 0.2 m off g
        return (traj.evaluate(t)[:3] + sched.offsets[k, slots[0], :3] + lag)[None]  # type: ignore[attr-defined]

    _feed(progress, place)
    assert not progress.converged()[0]
    assert progress.max_tracking_m[0] > 0.19


def test_burst_losses_have_the_asked_rate_and_mean_run() -> None:
    loss, burst = 0.3, 5.0
    enter, leave = burst_loss_rates(loss, burst)  # type: ignore[misc]
    assert abs(enter / (enter + leave) - loss) < 1e-12
    trials, robots = 50, 4
    bus = MemoryBus(
        trials,
        robots,
        10,
        0.025,
        loss=loss,
        burst_messages=burst,
        streams=TrialStreams(list(range(trials))),
    )
    from zform.team.broadcast import PlanBroadcast

    sending = np.ones((trials, robots + 1), dtype=bool)
    lost = []
    for _ in range(400):
        bus.publish(PlanBroadcast.empty((trials, robots + 1), 10), sending)
        bus.deliver()
        lost.append(bus.link_bad.copy())
    series = np.array(lost[50:])  # (ticks, T, N, K)
    assert abs(series.mean() - loss) < 0.02
    # Mean run of consecutive losses on a link.
    flat = series.reshape(series.shape[0], -1)
    starts = np.count_nonzero(flat[1:] & ~flat[:-1])
    assert abs(np.count_nonzero(flat[1:]) / starts - burst) < 0.5
    assert burst_loss_rates(loss, 0.0) is None
