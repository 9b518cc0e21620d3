"""The world's pose-to-command round-trip meter and its stall log (zform.runtime.roundtrip)."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest

from zform.errors import InvalidParameter
from zform.records import as_json
from zform.runtime.report import Stall
from zform.runtime.roundtrip import (
    FRAMES_KEPT,
    STALLS_KEPT,
    RoundTripMeter,
    StallLog,
    cpu_by_role,
    cpu_seconds,
    thread_cpu_seconds,
)

PERIOD = 1.0 / 150.0


def test_each_command_is_timed_from_its_own_robots_pose_of_its_frame() -> None:
    m = RoundTripMeter(3, PERIOD)
    m.published(1, 10, at=100.000)
    m.published(2, 10, at=100.001)  # robot 2's pose of the same frame left 1 ms later
    m.published(1, 11, at=100.010)
    assert m.answered(2, 10, at=100.003) == pytest.approx(0.002)
    assert m.answered(1, 11, at=100.012) == pytest.approx(0.002)
    assert m.answered(1, 10, at=100.009) == pytest.approx(0.009)  # late: > 6.7 ms
    doc = m.report()
    assert doc.samples == 3 and doc.late == 1 and doc.unmatched == 0
    assert doc.late_rate == pytest.approx(1 / 3)
    assert doc.worst_per_robot_us == pytest.approx((9000.0, 2000.0, 0.0))


def test_percentiles_are_those_of_the_samples() -> None:
    rng = np.random.default_rng(3)
    rtt = rng.uniform(0.0002, 0.012, size=500)
    m = RoundTripMeter(1, PERIOD)
    for f, r in enumerate(rtt):
        m.published(1, f, at=float(f))
        m.answered(1, f, at=float(f) + float(r))
    doc = m.report()
    us = rtt * 1e6
    assert doc.p50 == pytest.approx(np.percentile(us, 50), rel=1e-6)
    assert doc.p99 == pytest.approx(np.percentile(us, 99), rel=1e-6)
    assert doc.max == pytest.approx(us.max(), rel=1e-6)
    assert doc.late == int(np.sum(rtt > PERIOD))


def test_unknown_stale_and_repeated_answers_are_counted_not_timed() -> None:
    m = RoundTripMeter(2, PERIOD)
    m.published(1, 5, at=1.0)
    assert m.answered(1, 6, at=1.1) is None  # never published
    assert m.answered(2, 5, at=1.1) is None  # another robot's frame
    assert m.answered(1, -1, at=1.1) is None  # a command answering no frame
    assert m.answered(1, 5, at=1.002) is not None
    assert m.answered(1, 5, at=1.003) is None  # the same frame answered twice
    m.published(1, 7, at=2.0)
    m.published(1, 7 + FRAMES_KEPT, at=3.0)  # frame 7's slot now holds a newer frame
    assert m.answered(1, 7, at=3.001) is None
    doc = m.report()
    assert doc.samples == 1 and doc.unmatched == 5


def test_an_empty_meter_reports_nulls_as_strict_json() -> None:
    doc = RoundTripMeter(2, PERIOD).report()
    assert doc.samples == 0 and doc.p99 is None and doc.late_rate is None
    json.dumps(as_json(doc), allow_nan=False)


@pytest.mark.parametrize(("robots", "period"), [(0, PERIOD), (2, 0.0), (2, float("nan"))])
def test_bad_parameters_are_refused(robots: int, period: float) -> None:
    with pytest.raises(InvalidParameter):
        RoundTripMeter(robots, period)


def test_cpu_seconds_grow_with_work() -> None:
    before = cpu_seconds()
    x = 0
    for i in range(2_000_000):
        x += i * i
    after = cpu_seconds()
    assert after["user"] + after["system"] > before["user"] + before["system"]


_PEAK_CHILD = """
import sys
import numpy as np
from zform.runtime.roundtrip import peak_memory_mb
before = peak_memory_mb()
block = np.ones(int(sys.argv[1]) * 2**20 // 8)  # touched: resident
print(before, peak_memory_mb())
"""


def test_peak_memory_is_the_processs_own() -> None:
    """A child spawned by a parent holding 300 MB reports its own peak, not the parent's
    (``ru_maxrss`` survives ``exec``), and it grows by what the child touches."""
    import subprocess
    import sys

    hold = np.ones(300 * 2**20 // 8)  # the parent's 300 MB, resident
    out = subprocess.run(
        [sys.executable, "-c", _PEAK_CHILD, "150"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    before, after = (float(x) for x in out.stdout.split())
    assert before < 250.0 < 300.0 <= hold.nbytes / 2**20  # not the parent's
    assert after - before >= 140.0  # the child's own 150 MB


def test_a_stall_is_one_run_of_late_frames() -> None:
    log = StallLog()
    log.on_time()
    log.late(1.0, 0.030)
    log.late(1.0067, 0.012)
    log.on_time()
    log.late(2.0, 0.008)  # a second stall
    doc = log.report()
    assert doc.count == 2
    first, second = doc.listed
    assert first == Stall(t=1.0, frames_late=2, behind_ms=30.0)
    assert second == Stall(t=2.0, frames_late=1, behind_ms=8.0)
    # The report holds copies: a stall going on does not change a report being written.
    log.late(2.0067, 0.02)
    assert doc.listed[1].frames_late == 1
    json.dumps(as_json(doc))


def test_stalls_listed_are_capped_and_counted() -> None:
    log = StallLog()
    for k in range(STALLS_KEPT + 5):
        log.late(float(k), 0.01)
        log.on_time()
    doc = log.report()
    assert doc.count == STALLS_KEPT + 5 and len(doc.listed) == STALLS_KEPT


def test_cpu_by_role_names_threads_by_id_then_zenoh_by_name_else_other() -> None:
    before = {1: ("python3", 1.0), 2: ("python3", 0.5), 3: ("tx-0", 0.2)}
    after = {
        1: ("python3", 1.25),  # the control loop
        2: ("python3", 2.5),  # the replan thread
        3: ("tx-0", 0.45),
        4: ("app-0", 0.3),  # started after the first reading: all of it counts
        5: ("python3", 0.05),  # a callback thread
    }
    got = cpu_by_role(before, after, {1: "control", 2: "replan"})
    assert got == pytest.approx({"control": 0.25, "replan": 2.0, "zenoh": 0.55, "other": 0.05})
    assert cpu_by_role({}, {}, {1: "control"}) == {"control": 0.0, "zenoh": 0.0, "other": 0.0}


@pytest.mark.skipif(
    not os.path.isdir("/proc/self/task"), reason="per-thread CPU comes from /proc/self/task"
)
def test_thread_cpu_sees_a_busy_thread_of_this_process() -> None:
    spin_s = 0.3
    ids: list[int] = []
    spun, done = threading.Event(), threading.Event()

    def spin() -> None:
        ids.append(threading.get_native_id())
        end = time.thread_time() + spin_s
        while time.thread_time() < end:
            pass
        spun.set()
        done.wait(10.0)  # stay alive, idle, to be read

    before = thread_cpu_seconds()
    worker = threading.Thread(target=spin)
    worker.start()
    try:
        assert spun.wait(30.0)
        after = thread_cpu_seconds()
    finally:
        done.set()
        worker.join()
    assert threading.get_native_id() in before and ids[0] in after
    got = cpu_by_role(before, after, {ids[0]: "spinner"})
    # Its CPU as the kernel counts it (clock ticks, 10 ms), not the others'.
    assert spin_s - 0.05 <= got["spinner"] <= spin_s + 0.05
