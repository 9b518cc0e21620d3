"""The launcher: its work folder (a temporary one is removed after a passing run, kept
otherwise) and the process specs it starts its children from."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import MISSING, fields
from pathlib import Path
from typing import Any

import pytest
from short_scenarios import short_study1
from testkit import assert_all_gone, cli_spec, team_runtime

from zform.errors import InvalidParameter
from zform.runtime.faults import FaultConfig
from zform.runtime.launcher import Launcher
from zform.runtime.process_spec import AgentSpec, FlightSpec, WorldSpec
from zform.runtime.settings import AgentSettings, MocapIntake, Physics, WorldSettings
from zform.scenario_file import load_scenario


def _launcher(workdir: Path | None, **options: Any) -> Launcher:
    return Launcher(
        "square-to-line",
        load_scenario("square-to-line"),
        agents=4,
        clock="lockstep",
        actions=[],
        workdir=workdir,
        **options,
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
    assert_all_gone(team_runtime(json.loads(report.read_text())).pids.values())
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


# ------------------------------------------------------------------------- process specs


def _off_defaults(spec: FlightSpec) -> list[str]:
    """The fields of ``spec`` left at their default (a required field has none)."""
    return [
        f.name
        for f in fields(spec)
        if f.default is not MISSING and getattr(spec, f.name) == f.default
    ]


# The fields of every flight, each off its default.
FLIGHT: dict[str, Any] = {
    "scenario": "study1",
    "clock": "lockstep",
    "endpoint": "tcp/127.0.0.1:7000",
    "multicast": True,
    "gossip": False,
    "swarm": "team-a",
    "seed": 7,
    "range_m": 1.5,
    "rt_priority": 5,
}
WORLD = WorldSpec(
    **FLIGHT,
    listen=("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"),
    connect=("tcp/10.0.0.1:7447",),
    mode="router",
    report=Path("/tmp/run/report.json"),
    startup_timeout_s=12.5,
    await_recorder=True,
    credentials=Path("/tmp/team/world.json"),
    faults=FaultConfig(
        loss=0.1, delay_ms=20.0, jitter_ms=5.0, burst_messages=3.0, topics=("plan", "cmd")
    ),
    settings=WorldSettings(physics=Physics.numpy, health_file=Path("/tmp/health")),
)
AGENT = AgentSpec(
    **FLIGHT,
    robot_id=3,
    listen=("tcp/127.0.0.1:7003",),
    connect=("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"),
    mode="client",
    stats=Path("/tmp/run/agent3.json"),
    credentials=Path("/tmp/team/robot-3.json"),
    faults=FaultConfig(loss=0.2, delay_ms=40.0, jitter_ms=1.0, burst_messages=2.0),
    scoped=True,
    plan_priority=4,
    safety=False,
    settings=AgentSettings(
        aligned_replans=True, mocap_intake=MocapIntake.callback, health_file=Path("/tmp/h")
    ),
)


@pytest.mark.parametrize("spec", [WORLD, AGENT], ids=["world", "agent"])
def test_a_spec_comes_back_equal_from_its_argv_through_the_cli(
    spec: FlightSpec, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert _off_defaults(spec) == []  # every option is written, and parsed back
    argv = spec.argv()
    assert argv[:2] == [spec.role, "study1"]
    assert cli_spec(monkeypatch, argv) == spec


@pytest.mark.parametrize(
    "spec",
    [WORLD, AGENT, WorldSpec(scenario="x"), AgentSpec(scenario="x", robot_id=1)],
    ids=["world", "agent", "default-world", "default-agent"],
)
def test_a_spec_comes_back_equal_from_its_json(spec: FlightSpec) -> None:
    assert type(spec).from_json(spec.to_json()) == spec


def test_options_at_their_defaults_are_left_out(monkeypatch: pytest.MonkeyPatch) -> None:
    # The child then takes the option's own default; the launcher's children have no ZFORM_*
    # variable to take it from instead (child_environment).
    assert WorldSpec(scenario="x").argv() == ["world", "x"]
    assert AgentSpec(scenario="x", robot_id=2).argv() == ["agent", "x", "--id", "2"]
    assert cli_spec(monkeypatch, ["agent", "x", "--id", "2"]) == AgentSpec(scenario="x", robot_id=2)


def test_each_process_draws_its_own_fault_stream() -> None:
    faults = FaultConfig(loss=0.1, seed=99)
    assert AgentSpec(scenario="x", robot_id=3, seed=7, faults=faults).faults.seed == 10
    assert WorldSpec(scenario="x", seed=7, faults=faults).faults.seed == 7


@pytest.mark.parametrize(
    "kw",
    [
        {"robot_id": 0},
        {"robot_id": True},
        {"rt_priority": 99},
        {"plan_priority": 3},  # without a control priority
        {"rt_priority": 2, "plan_priority": 3},
        {"listen": "tcp/127.0.0.1:7000"},  # one string, not a sequence
    ],
)
def test_bad_agent_specs_are_refused(kw: dict[str, Any]) -> None:
    with pytest.raises(InvalidParameter):
        AgentSpec(**{"scenario": "x", "robot_id": 1, **kw})


def test_a_world_is_a_peer_or_a_router() -> None:
    with pytest.raises(InvalidParameter, match="mode"):
        WorldSpec(scenario="x", mode="client")


@pytest.mark.parametrize("topology", ["mesh", "star"])
def test_the_launcher_starts_the_specs_the_cli_reads_back(
    topology: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    launcher = _launcher(
        tmp_path,
        seed=3,
        topology=topology,
        faults=FaultConfig(loss=0.1, seed=3),
        scoped=True,
        rt_priority=10,
        safety=False,
        agent_settings=AgentSettings(aligned_replans=True),
        world_settings=WorldSettings(physics=Physics.numpy),
    )
    world, agent = launcher.world_spec(), launcher.agent_spec(2)
    assert cli_spec(monkeypatch, world.argv()) == world
    assert cli_spec(monkeypatch, agent.argv()) == agent
    assert world.endpoint == agent.endpoint == launcher.endpoint
    assert (world.rt_priority, agent.rt_priority) == (11, 10)
    assert world.faults == FaultConfig(seed=3)  # the referee sees every message
    assert agent.faults == FaultConfig(loss=0.1, seed=3 + 2)
    assert (world.report, agent.stats) == (tmp_path / "report.json", tmp_path / "agent2.json")
    if topology == "star":
        assert (world.mode, agent.mode, agent.listen) == ("router", "client", ())
    else:
        assert (world.mode, agent.mode) == ("peer", "peer")
        assert agent.listen != launcher.agent_spec(3).listen
