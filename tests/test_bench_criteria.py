"""The pass criteria of the runtime benchmarks (zform.tooling.runtime_bench), on made-up rows."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zform.tooling.runtime_bench import _meets_failover_targets, _realtime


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


def test_scale_sweep_counts_each_replan_priority_up_to_its_first_failure(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Replans below control fail at 6 (and pass again at 7 by luck: not counted); at control
    priority they pass up to 7; the sweep stops at 8, where neither does."""
    from zform.tooling import runtime_bench as bench

    below, at = bench.RT_PRIORITY - 1, bench.RT_PRIORITY
    failing = {(6, below), (8, below), (8, at)}
    runs: list[tuple[int, int | None]] = []

    def fake_run(
        scenario_arg: str,
        n: int,
        rt_priority: int,
        plan_priority: int | None = None,
        **settings: Any,
    ) -> dict[str, Any]:
        runs.append((n, plan_priority))
        late = 0.05 if (n, plan_priority) in failing else 0.0
        return _rt_row(plan_miss_rate=late)

    monkeypatch.setattr(bench, "_run", fake_run)
    out = bench.bench_runtime(pairs=1, sizes=(4, 5, 6, 7, 8, 9))
    assert out["largest_n_replans_below_control"] == 5
    assert out["largest_n_replans_at_control"] == 7
    assert out["largest_realtime_n_under_1pct_misses"] == 7
    sweep = [r for r in runs if r[1] is not None]
    assert sweep == [(n, p) for n in (4, 5, 6, 7, 8) for p in (below, at)]  # no 9: both failed


def test_replan_priority_label_is_what_the_agents_report() -> None:
    from dataclasses import replace

    from testkit import example_record

    from zform.runtime.report import AgentReport, AgentScheduling
    from zform.tooling.runtime_bench import _replan_priority_label

    template = example_record(AgentReport)

    def agent(p: int | None) -> AgentReport:
        fifo = AgentScheduling(requested=10, policy="fifo", priority=10, error=None)
        default = AgentScheduling(requested=0, policy="other", priority=0, error=None)
        sched = default if p is None else replace(fifo, replan_priority=p)
        return replace(template, scheduling=sched)

    assert _replan_priority_label((agent(9), agent(9))) == "9"
    assert _replan_priority_label((agent(10), agent(9))) == "9/10"
    assert _replan_priority_label((agent(None),)) == "0"
    assert _replan_priority_label(()) == "none"


def test_a_benchmark_table_has_every_column_any_row_has() -> None:
    from zform.tooling.bench import markdown_section

    text = markdown_section(
        "floor", {"rows": [{"robots": 4, "share": 0.1}, {"robots": 4, "above_floor": 0.35}]}
    )
    header, _, first, second = [line for line in text.splitlines() if line.startswith("|")]
    assert header == "| robots | share | above_floor |"
    assert first == "| 4 | 0.1 | None |"
    assert second == "| 4 | None | 0.35 |"


def _trial(**kw: Any) -> Any:
    from zform.team.outcome import TrialResult

    base: dict[str, Any] = {
        "seed": 0,
        "collisions": 0,
        "near_misses": 0,
        "min_separation_m": 0.7,
        "final_shape_error_m": 0.0,
        "rms_shape_error_m": 0.02,
        "rms_shape_error_axis_m": [0.0, 0.0, 0.0],
        "swaps": 1,
        "converged": True,
        "time_to_shape_s": [3.7, 3.7],
    }
    return TrialResult(**(base | kw))


def test_a_fault_cell_is_judged_against_the_no_fault_cell_of_the_same_layer() -> None:
    from zform.tooling.faults import Cell, _row

    seeds = range(0, 2)
    clean = _row("s", Cell(0.0, 0.0), "local", True, seeds, [_trial(), _trial()], 1.0, None)
    late = [
        _trial(rms_shape_error_m=0.04, time_to_shape_s=[4.2, 5.0]),
        _trial(min_separation_m=0.55),
    ]
    row = _row("s", Cell(0.3, 300.0), "local", True, seeds, late, 1.0, clean)
    assert row["rms_vs_nofault"] == pytest.approx(np.sqrt((0.04**2 + 0.02**2) / 2) / 0.02)
    assert row["to_shape_vs_nofault_s"] == pytest.approx((5.0 + 3.7) / 2 - 3.7)
    assert row["below_0.6m"] == 1
    never = [_trial(time_to_shape_s=[3.7, None]), _trial(time_to_shape_s=[3.7, None])]
    assert _row("s", Cell(0.3, 300.0), "local", True, seeds, never, 1.0, clean)[
        "to_shape_vs_nofault_s"
    ] == float("inf")
    assert Cell(0.1, 100.0, jitter_ms=50.0).label == "50-150 ms, loss 0.1"
    assert Cell(0.1, 100.0, burst=5.0).label == "100 ms, loss 0.1, bursts of 5"


def test_a_bench_section_keeps_the_hand_written_sections_around_it(tmp_path: Path) -> None:
    from zform.tooling.bench import update_benchmarks_file

    path = tmp_path / "B.md"
    path.write_text(
        "# zform benchmarks\n\nintro\n\n## zform bench a\n\nold a\n\n"
        "## zform bench b\n\nold b\n\n## Notes\n\nby hand\n"
    )
    update_benchmarks_file(path, "b", "## zform bench b\n\nnew b\n\n")
    update_benchmarks_file(path, "c", "## zform bench c\n\nnew c\n\n")
    update_benchmarks_file(path, "a", "## zform bench a\n\nnew a\n\n")
    text = path.read_text()
    assert "old" not in text
    order = [text.index(s) for s in ("intro", "new a", "new b", "new c", "## Notes", "by hand")]
    assert order == sorted(order)
