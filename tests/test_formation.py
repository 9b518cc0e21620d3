"""Closed-loop formation tests of the in-process simulator (full dynamics at 1 kHz).

They would fail if the shape vectors had the wrong sign, if the trade handshake broke the
permutation, if the bus delivered stale or lost messages wrongly, or if results depended on
how trials are batched.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from zform.scenario_file import load_scenario
from zform.sim.simulator import CONVERGED_TOLERANCE_M, run_batch
from zform.team.schedule import ShapeSchedule

POSITION_TOLERANCE_M = 0.05


def test_robots_end_at_the_right_relative_positions_not_mirrored() -> None:
    # An asymmetric shape (a V with its apex forward) and ordered slots: robot k must end at
    # g + offset[k]. With s_ij of the wrong sign the team would form the mirror image.
    sc = load_scenario("hexagon-to-v")
    sc = replace(
        sc,
        initial_assignment="ordered",
        duration_s=9.0,
        formation=replace(sc.formation, shapes=sc.formation.shapes[:2]),
    )
    results, rec = run_batch(sc, [0], record=1)
    arrays = rec.arrays()
    final = arrays["positions"][-1, 0]  # (N, 3)
    g = arrays["reference"][-1][:3]
    offsets = ShapeSchedule.from_scenario(sc).offsets[-1][:, :3]
    # Robots may have traded slots: compare the SET of final relative positions with the
    # slot offsets (a V with its apex forward, so the mirror image is a different set).
    rel = final - g
    to_slots = np.linalg.norm(rel[:, None, :] - offsets[None, :, :], axis=-1)
    assert np.all(to_slots.min(axis=1) < POSITION_TOLERANCE_M)
    assert sorted(to_slots.argmin(axis=1).tolist()) == list(range(len(offsets)))
    to_mirror = np.linalg.norm(rel[:, None, :] + offsets[None, :, :], axis=-1)
    assert np.max(to_mirror.min(axis=1)) > 0.5
    assert results[0].converged


def test_study1_trials_converge_without_collision() -> None:
    sc = load_scenario("square-to-line")
    results, _ = run_batch(sc, list(range(12)))
    n = sc.robots
    for r in results:
        assert r.collisions == 0
        assert r.converged
        assert r.final_shape_error_m < CONVERGED_TOLERANCE_M
        assert r.swaps <= 2 * n * (n - 1) // 2  # two shape changes, each bounded by local descent
        assert r.min_separation_m > 0.54  # physical diameter


def test_a_trial_does_not_depend_on_its_batch() -> None:
    sc = load_scenario("square-to-line")
    sc = replace(
        sc, duration_s=6.0, network=replace(sc.network, loss=0.2, delay_ms=30.0, jitter_ms=20.0)
    )
    alone, _ = run_batch(sc, [7])
    batched, _ = run_batch(sc, [3, 7, 11])
    assert alone[0] == batched[1]


def test_lossy_delayed_network_still_converges_safely() -> None:
    sc = load_scenario("square-to-line")
    sc = replace(sc, network=replace(sc.network, loss=0.3, delay_ms=50.0, jitter_ms=10.0))
    results, _ = run_batch(sc, list(range(6)))
    for r in results:
        assert r.collisions == 0
        assert r.converged


@pytest.mark.parametrize("name", ["study2", "grid-to-line-9", "leader-follow"])
def test_builtin_scenarios_fly_safely(name: str) -> None:
    (r,), _ = run_batch(load_scenario(name), [0])
    assert r.collisions == 0
    assert r.converged


def test_study2_error_grows_with_speed_and_stays_bounded() -> None:
    sc = load_scenario("study2")
    (slow,), _ = run_batch(sc, [0])
    fast_sc = sc.with_overrides(speed_factor=2.0)  # path and shape schedule twice as fast
    (fast,), _ = run_batch(fast_sc, [0])
    assert fast.rms_shape_error_m > 1.5 * slow.rms_shape_error_m
    assert fast.rms_shape_error_m < 0.3
    assert fast.collisions == 0 and slow.collisions == 0


def _children(pid: int) -> list[int]:
    """Live child processes of ``pid`` (Linux /proc)."""
    from pathlib import Path

    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def test_sigterm_stops_zform_sim_and_its_workers_at_once() -> None:
    """A Monte Carlo run stopped by SIGTERM exits 143 within seconds and leaves no worker
    running the chunks still queued (they would run on for minutes)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "zform", "sim", "square-to-line", "--trials", "400"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60.0
        while len(workers := _children(proc.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(workers) >= 2, "the workers never started"
        time.sleep(1.0)  # inside their first chunks
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10.0) == 128 + signal.SIGTERM
        end = time.monotonic() + 5.0
        while any(_children_alive(w) for w in workers) and time.monotonic() < end:
            time.sleep(0.1)
        assert not any(_children_alive(w) for w in workers)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for w in workers:  # started by this test: never left running
            if _children_alive(w):
                os.kill(w, signal.SIGKILL)


def _children_alive(pid: int) -> bool:
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_monte_carlo_workers_run_one_blas_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each worker of the pool runs its batch with one BLAS thread (the pool itself fills the
    cores); the forked workers see the patched batch runner."""
    from threadpoolctl import threadpool_info

    from zform.sim import simulator
    from zform.sim.simulator import Recording

    def blas_threads(args: object) -> tuple[list[int], Recording]:
        return [max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")], (
            Recording()
        )

    monkeypatch.setattr(simulator, "_worker", blas_threads)
    results, _, _ = simulator.run_trials(load_scenario("square-to-line"), 4, 0, workers=2, chunk=1)
    assert results == [1, 1, 1, 1]
