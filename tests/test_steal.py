"""The machine's stolen time, read by the benchmarks around each run (zform.tooling.steal)."""

from __future__ import annotations

from typing import ClassVar

import pytest

from zform.tooling import steal
from zform.tooling.steal import StolenTime, stolen_ms_during


def test_stolen_time_of_this_machine_never_goes_back() -> None:
    stolen = StolenTime()
    try:
        a = stolen.seconds()
        b = stolen.seconds()
        if a is not None:  # Linux: /proc/stat has the steal column
            assert b is not None and 0.0 <= a <= b
    finally:
        stolen.close()
    assert stolen.seconds() is None  # closed


class _Clock(StolenTime):
    """Stolen time the test sets, s (None: a kernel that does not say)."""

    readings: ClassVar[list[float | None]] = []

    def __init__(self) -> None:
        self._fd = None

    def seconds(self) -> float | None:
        return self.readings.pop(0)


def test_the_time_stolen_during_a_run_is_the_difference_around_it(monkeypatch) -> None:
    monkeypatch.setattr(steal, "StolenTime", _Clock)
    _Clock.readings = [10.5, 10.54]
    assert stolen_ms_during(lambda: "report") == ("report", pytest.approx(40.0))
    _Clock.readings = [None, None]
    assert stolen_ms_during(lambda: 3) == (3, None)
