"""No lost data: reports and recordings are written atomically, and a world stopped by SIGTERM
leaves a readable partial report and recording that say they are partial."""

from __future__ import annotations

import json
import math
import os
import re
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from testkit import example_record, run_launcher

from zform.records import write_json_atomic, write_npz_atomic, write_text_atomic


def _crash_on_replace(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(src: str, dst: str) -> None:
        raise OSError("disk pulled out mid-write")

    monkeypatch.setattr(os, "replace", boom)


def test_a_failed_write_leaves_the_old_file_whole_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    report = tmp_path / "report.json"
    write_json_atomic(report, {"run": 1})
    rec = tmp_path / "report.npz"
    write_npz_atomic(rec, {"time": np.arange(3.0)})
    _crash_on_replace(monkeypatch)
    with pytest.raises(OSError):
        write_json_atomic(report, {"run": 2})
    with pytest.raises(OSError):
        write_npz_atomic(rec, {"time": np.arange(5.0)})
    with pytest.raises(OSError):
        write_text_atomic(tmp_path / "new.txt", "x")
    monkeypatch.undo()
    assert json.loads(report.read_text()) == {"run": 1}
    assert np.load(rec)["time"].shape == (3,)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json", "report.npz"]


def test_written_files_are_readable_by_others(tmp_path: Path) -> None:
    write_json_atomic(tmp_path / "r.json", {"a": 1})
    write_npz_atomic(tmp_path / "r.npz", {"a": np.zeros(2)})
    for name in ("r.json", "r.npz"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644


def _strict(text: str) -> Any:
    """Parse as strict JSON: NaN and Infinity are not JSON."""

    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_reports_are_strict_json_with_unmeasured_figures_as_null(tmp_path: Path) -> None:
    doc = {
        "worst_error_m": float("nan"),
        "min_separation_m": np.float64("inf"),
        "series": np.array([1.0, np.nan, -np.inf]),
        "nested": [{"x": np.float32(2.5), "n": np.int64(3), "ok": np.bool_(True)}],
        "pair": (1, "a"),
        "none": None,
    }
    write_json_atomic(tmp_path / "r.json", doc)
    assert _strict((tmp_path / "r.json").read_text()) == {
        "worst_error_m": None,
        "min_separation_m": None,
        "series": [1.0, None, None],
        "nested": [{"x": 2.5, "n": 3, "ok": True}],
        "pair": [1, "a"],
        "none": None,
    }
    with pytest.raises(TypeError, match="not JSON serialisable"):
        write_json_atomic(tmp_path / "bad.json", {"what": object()})


def test_the_run_summary_prints_unmeasured_figures_as_a_dash() -> None:
    from rich.console import Console

    from zform.cli.report import print_up_summary
    from zform.records import Report
    from zform.team.outcome import RunSummary

    summary = RunSummary(
        trials=1, collisions=0, near_misses=0, min_separation_m=math.nan,
        max_final_shape_error_m=math.nan, rms_shape_error_m=0.0123, max_swaps=0,
        converged=0, wall_s=1.0,
    )  # fmt: skip
    console = Console(record=True, width=200)
    print_up_summary(Report(scenario="s", trials=(), summary=summary), console)
    text = console.export_text()
    assert "0.012 m" in text
    assert "minimum separation" in text and "FAIL" in text
    row = next(line for line in text.splitlines() if "max final shape error" in line)
    assert row.rstrip(" │|").endswith("-"), row


HOVER = """
name = "hover-long"
robots = 3
duration_s = 30.0
leader = "virtual"
initial_assignment = "ordered"
[trajectory]
kind = "hover"
waypoints = [[0.0, 0.0, 1.5, 0.0]]
[formation]
range_m = 3.0
[[formation.shapes]]
shape = "polygon"
params = { radius = 1.0 }
"""


@pytest.mark.slow
def test_sigterm_of_the_world_leaves_a_partial_report_and_recording(tmp_path: Path) -> None:
    from zform.runtime.launcher import Launcher
    from zform.scenario_file import load_scenario

    path = tmp_path / "hover.toml"
    path.write_text(HOVER)
    sc = load_scenario(str(path))
    launcher = Launcher(
        str(path),
        sc,
        agents=3,
        clock="lockstep",
        actions=[],
        workdir=tmp_path / "run",
        timeout_s=120.0,
    )
    sent: list[float] = []

    def cut_short(lch: Any) -> None:
        if not sent and lch.live.time >= 2.5:
            sent.append(lch.live.time)
            lch.procs["world"].send_signal(signal.SIGTERM)

    doc, _ = run_launcher(launcher, on_tick=cut_short)
    assert sent, "the run ended before the world could be stopped"
    assert launcher.procs["world"].returncode is not None
    from zform.runtime.report import parse_team_report, parse_world_report

    # The world's own report and the launcher's, each read strictly through its schema.
    report = parse_world_report(_strict((tmp_path / "run" / "report.json").read_text()))
    assert report.partial is True
    assert report.runtime is not None and report.runtime.partial is True
    team = parse_team_report(doc)
    assert team.partial is True and team.runtime is not None
    assert team.runtime.world == report.runtime.world
    assert len(team.runtime.agents) == 3
    # Cut at 2.5 s of a 30 s run: the report covers what flew, not the whole scenario.
    assert sent[0] - 0.01 <= report.runtime.simulated_s < 10.0
    rec = np.load(tmp_path / "run" / "report.npz")
    assert bool(rec["partial"]) is True
    assert rec["time"][-1] >= 2.0
    assert rec["positions"].shape[-1] == 3 and np.all(np.isfinite(rec["positions"]))


def test_a_sim_report_says_what_produced_it(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from zform import __version__
    from zform.cli.main import app
    from zform.records import scenario_hash
    from zform.scenario_file import load_scenario

    out = tmp_path / "r.json"
    args = ["sim", "square-to-line", "--trials", "2", "--seed", "5", "--delay", "50"]
    result = CliRunner().invoke(app, [*args, "--workers", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    origin = json.loads(out.read_text())["provenance"]
    assert origin["seeds"] == [5, 6]
    assert origin["zform_version"] == __version__
    flown = load_scenario("square-to-line").with_overrides(delay_ms=50.0)
    assert origin["scenario_sha256"] == scenario_hash(flown)
    # The hash tells the definitions apart: the same file without the delay is another run.
    assert origin["scenario_sha256"] != scenario_hash(load_scenario("square-to-line"))
    assert origin["git_commit"] is None or len(origin["git_commit"].split("+")[0]) == 40
    # Read back through the schema it was written with, strictly.
    from zform.records import parse_report

    report = parse_report(json.loads(out.read_text()))
    assert [t.seed for t in report.trials] == [5, 6] and report.summary.trials == 2
    assert report.provenance is not None and report.provenance.seeds == (5, 6)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.pop("summary"), "'summary'"),
        (lambda d: d.update(extra=1), "extra"),
        (lambda d: d["trials"][0].pop("collisions"), "collisions"),
        (lambda d: d["trials"][0].update(collisions=1.5), "report.trials[0].collisions"),
        (lambda d: d["trials"][0].update(converged=1), "report.trials[0].converged"),
        (lambda d: d["summary"].update(bogus=0), "bogus"),
        (lambda d: d["provenance"].update(seeds="0-9"), "report.provenance.seeds"),
        (lambda d: d.update(partial="no"), "report.partial"),
    ],
)
def test_a_report_that_breaks_its_schema_is_refused_naming_the_field(edit: Any, field: str) -> None:
    from zform.errors import InvalidReport
    from zform.records import json_text, parse_report, provenance, report_document
    from zform.scenario_file import load_scenario
    from zform.team.outcome import TrialResult, summarise

    sc = load_scenario("square-to-line")
    trial = TrialResult(
        seed=1,
        collisions=0,
        near_misses=0,
        min_separation_m=float("inf"),  # written as null, read back as NaN
        final_shape_error_m=0.01,
        rms_shape_error_m=0.02,
        rms_shape_error_axis_m=[0.01, 0.01, 0.0],
        swaps=2,
        converged=True,
        time_to_shape_s=[3.5, None],
    )
    doc = json.loads(
        json_text(
            report_document(sc.name, [trial], summarise([trial], 1.0), origin=provenance(sc, [1]))
        )
    )
    good = parse_report(json.loads(json.dumps(doc)))
    assert good.trials[0].time_to_shape_s == [3.5, None]
    assert math.isnan(good.trials[0].min_separation_m)
    edit(doc)
    with pytest.raises(InvalidReport, match=re.escape(field)):
        parse_report(doc)


@pytest.mark.slow
def test_a_zform_up_report_reads_back_through_its_schema(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from zform.cli.main import app
    from zform.runtime.report import parse_team_report

    path = tmp_path / "hover.toml"
    path.write_text(HOVER.replace("duration_s = 30.0", "duration_s = 2.0"))
    out = tmp_path / "up.json"
    args = ["up", str(path), "--clock", "lockstep", "--quiet", "--json", str(out)]
    result = CliRunner().invoke(app, [*args, "--workdir", str(tmp_path / "run")])
    assert out.exists(), result.output
    report = parse_team_report(_strict(out.read_text()))
    rt = report.runtime
    assert rt is not None and report.partial is False and rt.partial is False
    assert [a.robot_id for a in rt.agents] == [1, 2, 3]
    assert rt.faults.agents_reporting == 3 and rt.launcher is not None
    assert rt.commands == sum(a.commands for a in rt.agents) > 0
    assert rt.latency_us is not None
    assert rt.latency_us.p99_max == max(a.latency_us.p99 for a in rt.agents)
    assert rt.messages.sent["mocap"] == rt.world.sent.mocap > 0


def _team_document() -> dict[str, Any]:
    """A zform up report with every field of its runtime section set, as written."""
    from zform.records import as_json, report_document
    from zform.runtime.report import RuntimeReport
    from zform.team.outcome import TrialResult, summarise

    trial = example_record(TrialResult)
    runtime = as_json(example_record(RuntimeReport))
    doc = report_document("s", [trial], summarise([trial], 1.0), {"runtime": runtime})
    parsed: dict[str, Any] = json.loads(json.dumps(doc))
    return parsed


def test_the_runtime_section_round_trips_through_its_schema() -> None:
    from zform.records import as_json
    from zform.runtime.report import RuntimeReport, parse_team_report

    built = example_record(RuntimeReport)
    doc = _team_document()
    assert doc["runtime"] == json.loads(json.dumps(as_json(built)))
    assert parse_team_report(doc).runtime == built
    # Optional parts are written as null and read back as None.
    doc["runtime"]["launcher"] = doc["runtime"]["latency_us"] = None
    back = parse_team_report(doc).runtime
    assert back is not None and back.launcher is None and back.latency_us is None


@pytest.mark.parametrize(
    ("edit", "where"),
    [
        (
            lambda rt: rt["world"].update(bogus=1),
            "report.runtime.world: missing [], unknown ['bogus']",
        ),
        (lambda rt: rt["world"].pop("frames"), "report.runtime.world: missing ['frames']"),
        (lambda rt: rt["agents"][0].update(bogus=1), "report.runtime.agents[0]: missing []"),
        (lambda rt: rt["agents"][0].pop("pid"), "report.runtime.agents[0]: missing ['pid']"),
        (lambda rt: rt["agents"][0]["faults"].pop("pending"), "report.runtime.agents[0].faults"),
        (lambda rt: rt["world"]["round_trip_us"].update(late="1"), "round_trip_us.late"),
        (lambda rt: rt["messages"]["sent"].update(plan=1.5), "report.runtime.messages.sent.plan"),
        (lambda rt: rt["agents"][0]["slow_commands"][0].append(1.0), "slow_commands[0]"),
        (lambda rt: rt.pop("launcher"), "report.runtime: missing ['launcher']"),
        (lambda rt: rt.update(bogus=1), "report.runtime: missing [], unknown ['bogus']"),
    ],
)
def test_a_runtime_section_that_breaks_its_schema_is_refused_naming_the_path(
    edit: Any, where: str
) -> None:
    from zform.errors import InvalidReport
    from zform.runtime.report import parse_team_report

    doc = _team_document()
    edit(doc["runtime"])
    with pytest.raises(InvalidReport, match=re.escape(where)):
        parse_team_report(doc)


def test_a_runtime_section_without_its_schema_is_refused() -> None:
    from zform.errors import InvalidReport
    from zform.records import parse_report

    with pytest.raises(InvalidReport, match=re.escape("report.runtime: no schema")):
        parse_report(_team_document())


def test_without_a_world_report_the_launcher_writes_its_own_counts_alone(tmp_path: Path) -> None:
    from zform.errors import InvalidReport
    from zform.records import read_as
    from zform.runtime.launcher import Launcher
    from zform.runtime.report import TeamCounts, parse_team_report
    from zform.scenario_file import load_scenario

    sc = load_scenario("square-to-line")
    launcher = Launcher(
        "square-to-line", sc, agents=4, clock="lockstep", actions=[], workdir=tmp_path
    )
    doc = json.loads(json.dumps(launcher.report()))  # the world died before writing one
    assert list(doc) == ["runtime"]
    team = read_as(TeamCounts, doc["runtime"], "runtime")
    assert team.agents == () and team.latency_us is None and team.launcher is None
    assert team.separation.filtered_s == 0.0 and isinstance(
        doc["runtime"]["separation"]["filtered_s"], float
    )
    with pytest.raises(InvalidReport, match="missing field 'scenario'"):
        parse_team_report(doc)  # no trial, no summary: no run report
