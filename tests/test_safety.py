"""Collision / near-miss event counting on hand-made trajectories (docs/model.md §9)."""

from __future__ import annotations

import numpy as np
import pytest

from zform.errors import InvalidParameter
from zform.vehicle.params_file import load_vehicle
from zform.vehicle.safety import (
    SafetyMonitor,
    inside_downwash,
    pair_indices,
    pairwise_distances,
)

PARAMS = load_vehicle()
DIST_TOL = 1e-12


def _monitor(trials: int, robots: int) -> SafetyMonitor:
    return SafetyMonitor.from_params(PARAMS, trials, robots)


def test_pairwise_distances_against_loops() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 4, 3))
    d = pairwise_distances(x)
    for t in range(5):
        for i in range(4):
            for j in range(4):
                assert d[t, i, j] == pytest.approx(np.linalg.norm(x[t, i] - x[t, j]), abs=DIST_TOL)


def test_downwash_ellipsoid_versus_sphere() -> None:
    a, c = PARAMS.downwash_radius_m, PARAMS.downwash_half_height_m
    d_r = PARAMS.effective_diameter_m
    # 1 m straight above: outside the 0.7 m sphere, inside the 1.4 m tall ellipsoid
    above = np.array([0.0, 0.0, 1.0])
    assert np.linalg.norm(above) > d_r and inside_downwash(above, a, c)
    # 0.75 m to the side: outside both
    side = np.array([0.75, 0.0, 0.0])
    assert not inside_downwash(side, a, c) and np.linalg.norm(side) > d_r
    # boundary points: (a cos t, 0, c sin t) is on the surface; scaled by 0.999 inside, 1.001 out
    angle = np.linspace(0, 2 * np.pi, 50)
    surface = np.stack([a * np.cos(angle), np.zeros(50), c * np.sin(angle)], axis=1)
    assert np.all(inside_downwash(0.999 * surface, a, c))
    assert not np.any(inside_downwash(1.001 * surface, a, c))
    # symmetric in the pair
    assert inside_downwash(-above, a, c)


def test_collision_and_near_miss_events_are_counted_once_per_entry() -> None:
    monitor = _monitor(2, 2)
    # trial 0: robot 1 approaches along x to 0.5 m (contact < 0.54), leaves, comes back once more
    # trial 1: robot 1 passes 1.0 m directly above robot 0 (near miss by downwash only)
    path = [2.0, 1.0, 0.65, 0.5, 0.45, 0.5, 0.65, 1.0, 2.0, 0.5, 2.0]
    for k, s in enumerate(path):
        x = np.zeros((2, 2, 3))
        x[0, 1] = [s, 0.0, 0.0]
        x[1, 1] = [2.0 - 0.4 * k, 0.0, 1.0]  # horizontal sweep from 2 m to -2 m at 1 m height
        monitor.update(x)
    summary = monitor.summary()
    np.testing.assert_array_equal(summary.collisions, [2, 0])
    # trial 0 enters the envelope twice; trial 1 enters the downwash ellipsoid once
    np.testing.assert_array_equal(summary.near_misses, [2, 1])
    assert summary.min_separation_m[0] == pytest.approx(0.45)
    assert summary.min_separation_m[1] == pytest.approx(1.0)
    assert summary.steps == len(path)


def test_sphere_counts_near_miss_even_outside_a_flat_ellipsoid() -> None:
    monitor = SafetyMonitor(1, 2, 0.54, 0.7, 0.5, 0.6)  # a narrower ellipsoid than the sphere
    x = np.zeros((1, 2, 3))
    x[0, 1] = [0.6, 0.0, 0.0]  # outside the ellipsoid (0.6 > a = 0.5), inside the 0.7 m sphere
    assert not inside_downwash(x[0, 1], 0.5, 0.6)
    monitor.update(x)
    assert monitor.summary().near_misses[0] == 1 and monitor.summary().collisions[0] == 0


def test_dead_robots_are_ignored_and_per_pair_minimum() -> None:
    monitor = _monitor(1, 3)
    x = np.zeros((1, 3, 3))
    x[0, 1] = [0.3, 0, 0]
    x[0, 2] = [5.0, 0, 0]
    monitor.update(x, alive_mask=np.array([[True, False, True]]))
    summary = monitor.summary()
    assert summary.collisions[0] == 0 and summary.near_misses[0] == 0
    i, j = pair_indices(3)
    pair = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(i, j, strict=True))}
    assert np.isinf(summary.min_separation_pair_m[0, pair[(0, 1)]])
    assert summary.min_separation_pair_m[0, pair[(0, 2)]] == pytest.approx(5.0)
    assert summary.min_separation_pair_m[0, pair[(1, 2)]] == np.inf
    monitor.update(x)  # now robot 1 is alive: a new collision event
    assert monitor.summary().collisions[0] == 1


def test_monitor_validates_shapes() -> None:
    monitor = _monitor(2, 3)
    with pytest.raises(InvalidParameter):
        monitor.update(np.zeros((3, 3, 3)))
    with pytest.raises(InvalidParameter):
        SafetyMonitor(1, 2, -1.0, 0.7, 0.7, 1.4)


def test_many_instants_at_once_count_as_one_at_a_time() -> None:
    rng = np.random.default_rng(11)
    t, n, steps = 3, 5, 400
    # Random walks in a small box: contacts, near misses and downwash intrusions come and go.
    x = np.cumsum(rng.normal(scale=0.04, size=(steps, t, n, 3)), axis=0) + rng.uniform(
        -0.6, 0.6, size=(1, t, n, 3)
    )
    alive = rng.random((steps, t, n)) > 0.05  # robots drop out and come back
    kw = dict(
        physical_diameter_m=0.3,
        effective_diameter_m=0.6,
        downwash_radius_m=0.3,
        downwash_half_height_m=0.8,
    )
    one = SafetyMonitor(t, n, **kw)
    many = SafetyMonitor(t, n, **kw)
    for s in range(steps):
        one.update(x[s], alive[s])
    start = 0
    while start < steps:  # uneven chunks, as frames of 6 or 7 physics steps
        size = int(rng.integers(1, 9))
        many.update_many(x[start : start + size], alive[start : start + size])
        start += size
    a, b = one.summary(), many.summary()
    assert a.collisions.sum() > 0 and a.near_misses.sum() > 0  # the case is not trivial
    np.testing.assert_array_equal(a.collisions, b.collisions)
    np.testing.assert_array_equal(a.near_misses, b.near_misses)
    np.testing.assert_array_equal(a.min_separation_pair_m, b.min_separation_pair_m)
    assert a.steps == b.steps == steps
    with pytest.raises(InvalidParameter):
        many.update_many(x[0])  # one instant without its leading axis
    with pytest.raises(InvalidParameter):
        many.update_many(x[:2], alive[:1])
