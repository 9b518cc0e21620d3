"""The pass criteria of the runtime benchmarks (zform.runtime.bench), on made-up rows."""

from __future__ import annotations

from typing import Any

import pytest

from zform.runtime.bench import _meets_failover_targets, _realtime


def _rt_row(**kw: Any) -> dict[str, Any]:
    return {"miss_rate": 0.0, "plan_miss_rate": 0.0, "world_late_rate": 0.0} | kw


@pytest.mark.parametrize(
    ("row", "ok"),
    [
        (_rt_row(), True),
        (_rt_row(miss_rate=0.0099, plan_miss_rate=0.0099, world_late_rate=0.0099), True),
        (_rt_row(miss_rate=0.01), False),
        (_rt_row(plan_miss_rate=0.02), False),
        # Commands late as the world sees them count, though every agent was on time.
        (_rt_row(world_late_rate=0.03), False),
        (_rt_row(world_late_rate=None), False),  # no round trip measured: not shown realtime
    ],
)
def test_realtime_needs_every_deadline_kept(row: dict[str, Any], ok: bool) -> None:
    assert _realtime(row) is ok


def _fo_row(**kw: Any) -> dict[str, Any]:
    base = {
        "detected_after_ms": 20.0,
        "new_plan_after_ms": 40.0,
        "collisions": 0,
        "back_within_0_1m_after_s": 1.5,
    }
    return base | kw


@pytest.mark.parametrize(
    ("row", "ok"),
    [
        (_fo_row(), True),
        (
            _fo_row(detected_after_ms=50.0, new_plan_after_ms=100.0, back_within_0_1m_after_s=3.0),
            True,
        ),
        (_fo_row(detected_after_ms=50.1), False),
        (_fo_row(new_plan_after_ms=100.1), False),
        (_fo_row(collisions=1), False),
        (_fo_row(back_within_0_1m_after_s=3.01), False),
        (_fo_row(back_within_0_1m_after_s=None), False),  # never back in formation
        (_fo_row(detected_after_ms=None), False),  # the loss was never detected
    ],
)
def test_failover_targets_are_the_issues_figures(row: dict[str, Any], ok: bool) -> None:
    assert _meets_failover_targets(row) is ok
