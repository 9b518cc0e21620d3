"""The launcher's work folder: a temporary one is removed after a passing run, kept otherwise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from short_scenarios import short_study1
from testkit import assert_all_gone

from zform.errors import InvalidParameter
from zform.runtime.launcher import Launcher
from zform.scenario import load_scenario


def _launcher(workdir: Path | None) -> Launcher:
    return Launcher(
        "square-to-line",
        load_scenario("square-to-line"),
        agents=4,
        clock="lockstep",
        actions=[],
        workdir=workdir,
    )


def test_a_temporary_work_folder_is_removed_on_request() -> None:
    launcher = _launcher(None)
    assert launcher.temporary_workdir and launcher.workdir.is_dir()
    (launcher.workdir / "world.log").write_text("log")
    assert launcher.discard_workdir()
    assert not launcher.workdir.exists()


def test_a_folder_the_caller_gave_is_never_removed(tmp_path: Path) -> None:
    launcher = _launcher(tmp_path / "run")
    (launcher.workdir / "world.log").write_text("log")
    assert not launcher.temporary_workdir
    assert not launcher.discard_workdir()
    assert (tmp_path / "run" / "world.log").read_text() == "log"


@pytest.mark.slow
def test_a_passing_zform_up_leaves_no_folder_behind_and_writes_its_outputs(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(short_study1("up-short", duration_s=6.0))
    tmp = tmp_path / "tmp"  # the run's temporary directory (TMPDIR), empty before
    tmp.mkdir()
    report, plots = tmp_path / "report.json", tmp_path / "plots"
    args = ["up", str(scenario), "--clock", "lockstep", "--quiet", "--json", str(report)]
    proc = subprocess.run(
        [sys.executable, "-m", "zform", *args, "--plots", str(plots)],
        env={**os.environ, "TMPDIR": str(tmp)},
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads(report.read_text())
    assert_all_gone(doc["runtime"]["pids"].values())
    # The recording and the agents' activity were read before the folder went.
    assert {p.name for p in plots.glob("*.png")} == {
        "fig5-paths.png", "fig6-shape.png", "separation.png"
    }  # fmt: skip
    assert not [p.name for p in tmp.iterdir() if p.name.startswith("zform-up-")]


def test_an_unknown_topology_is_refused_before_anything_starts(tmp_path: Path) -> None:
    with pytest.raises(InvalidParameter, match="topology"):
        Launcher(
            "square-to-line",
            load_scenario("square-to-line"),
            agents=4,
            clock="lockstep",
            actions=[],
            workdir=tmp_path / "run",
            topology="ring",
        )
    assert not (tmp_path / "run").exists()  # refused before the work folder is made


def test_the_launcher_passes_its_settings_to_its_children_as_options() -> None:
    # The children's behaviour switches travel as their CLI options, never as environment
    # variables, and each option is one the child command accepts.
    from typer.testing import CliRunner

    from zform.cli.main import app
    from zform.runtime.settings import AgentSettings, MocapIntake, Physics, WorldSettings

    agent = AgentSettings(aligned_replans=True, mocap_intake=MocapIntake.callback)
    world = WorldSettings(physics=Physics.numpy)
    assert agent.argv() == ["--mocap-intake", "callback", "--aligned-replans"]
    assert "--no-aligned-replans" in AgentSettings().argv()  # never left to an inherited default
    assert world.argv() == ["--physics", "numpy"]
    runner = CliRunner()
    for command, argv in (("agent", agent.argv()), ("world", world.argv())):
        out = runner.invoke(app, [command, "-h"])
        assert out.exit_code == 0
        for option in (a for a in argv if a.startswith("--")):
            assert option in out.output, (command, option)
