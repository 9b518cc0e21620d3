"""The command line follows typer/click conventions: ``-h``, ``--version``, choices that click
checks, conventional metavars, one ``error:`` line and exit 2 for a user mistake before any
work starts, ``zform bench`` writing a file only when asked, and ``zform up``'s start-up line
and Ctrl-C. In-process (typer's CliRunner): no team, no benchmark is run (fakes stand in)."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterator
from importlib import resources
from importlib.metadata import version
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import typer
from rich.console import Console
from typer.testing import CliRunner

from zform.cli import main as cli
from zform.cli.main import app

runner = CliRunner()


def _paths(command: Any, prefix: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    """Every command path of the app: (), ("sim",), ..., ("secure",), ("secure", "init")."""
    yield prefix
    for name, sub in getattr(command, "commands", {}).items():
        yield from _paths(sub, (*prefix, name))


ALL_PATHS = list(_paths(typer.main.get_command(app)))


@pytest.fixture(autouse=True)
def _signal_handlers() -> Iterator[None]:
    """Commands install SIGINT/SIGTERM handlers (exit_on_signals): restore pytest's."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def _one_error_line(result: Any) -> str:
    """The single stderr line of a user mistake (exit 2, no traceback); returns it."""
    assert result.exit_code == 2, (result.output, result.exception)
    assert isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


# ------------------------------------------------------------------------------ help, version


def test_every_command_is_found() -> None:
    names = {p[-1] for p in ALL_PATHS if p}
    assert {"sim", "bench", "world", "agent", "up", "health", "fuzz", "secure", "init"} <= names
    assert "schema" in names


@pytest.mark.parametrize("path", ALL_PATHS, ids=lambda p: " ".join(p) or "zform")
def test_dash_h_is_help_on_the_app_and_every_command(path: tuple[str, ...]) -> None:
    short = runner.invoke(app, [*path, "-h"])
    long = runner.invoke(app, [*path, "--help"])
    assert short.exit_code == 0, short.output
    assert long.exit_code == 0, long.output
    assert "Usage:" in short.stdout and "-h, --help" in short.stdout
    assert short.stdout == long.stdout


def test_version_prints_the_package_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0, result.output
    assert result.stdout == f"zform {version('zform')}\n"


# ------------------------------------------------------------------------------ metavars


@pytest.mark.parametrize("path", ALL_PATHS, ids=lambda p: " ".join(p) or "zform")
def test_help_labels_are_conventional(path: tuple[str, ...]) -> None:
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0 and "--help" in result.stdout, result.output
    text = result.stdout
    for typer_label in ("<str>", "<int", "<float", "<bool>", "<path>", "<list", "range>"):
        assert typer_label not in text, (typer_label, text)


def test_help_names_values_by_metavar() -> None:
    up = runner.invoke(app, ["up", "-h"]).stdout
    for label in (
        "SCENARIO  ",
        "--json PATH",
        "--plots DIR",
        "--delay MS",
        "--agents N",
        "--kill ID@SECONDS",
        "--clock [realtime|lockstep]",
        "--topology [mesh|star]",
    ):
        assert label in up, (label, up)
    assert "--quiet / --no-quiet  " in up  # a flag takes no value: no metavar
    sim = runner.invoke(app, ["sim", "-h"]).stdout
    assert "--assignment [local|live|optimal]" in sim and "--trials N" in sim
    health = runner.invoke(app, ["health", "-h"]).stdout
    assert "--role [agent|world|leader-host|ready]" in health


# ------------------------------------------------------------------------------ choices


def test_choices_match_what_the_runtime_accepts() -> None:
    from zform.runtime.keys import ROLES
    from zform.runtime.messages import CLOCKS
    from zform.runtime.transport import MODES, TOPOLOGIES
    from zform.scenario import ASSIGNMENT_RULES
    from zform.tooling.bench import RUNNERS

    assert tuple(cli.Clock) == CLOCKS
    assert tuple(cli.Topology) == TOPOLOGIES
    assert tuple(cli.Mode) == MODES
    assert tuple(cli.Role) == ROLES
    assert tuple(cli.Assignment) == ASSIGNMENT_RULES
    assert tuple(cli.Benchmark) == tuple(RUNNERS)


@pytest.mark.parametrize(
    ("args", "name", "accepted"),
    [
        (["health", "--role", "foo"], "'--role'", cli.Role),
        (["up", "square-to-line", "--clock", "foo"], "'--clock'", cli.Clock),
        (["world", "square-to-line", "--clock", "foo"], "'--clock'", cli.Clock),
        (["agent", "square-to-line", "--id", "1", "--clock", "x"], "'--clock'", cli.Clock),
        (["agent", "square-to-line", "--id", "1", "--mode", "x"], "'--mode'", cli.Mode),
        (["up", "square-to-line", "--topology", "ring"], "'--topology'", cli.Topology),
        (["sim", "square-to-line", "--assignment", "x"], "'--assignment'", cli.Assignment),
        (["bench", "nope"], "'NAME'", cli.Benchmark),
    ],
)
def test_a_value_outside_the_choices_is_clicks_usage_error(
    args: list[str], name: str, accepted: Any
) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert isinstance(result.exception, SystemExit)  # no traceback
    assert "Traceback" not in result.output
    error = [line for line in result.stderr.splitlines() if line.startswith("Error:")]
    assert len(error) == 1, result.stderr
    assert name in error[0], error
    for value in accepted:
        assert f"'{value.value}'" in error[0], error


def test_a_choice_from_the_environment_is_checked_too() -> None:
    result = runner.invoke(app, ["up", "square-to-line"], env={"ZFORM_CLOCK": "fast"})
    assert result.exit_code == 2, result.output
    assert "'--clock'" in result.stderr and "'fast'" in result.stderr


# ------------------------------------------------------------------------------ user mistakes


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Starting any work (a simulation, a team, a benchmark) fails the test."""

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("work started before the options were checked")

    monkeypatch.setattr("zform.sim.simulator.run_trials", refuse)
    monkeypatch.setattr("zform.runtime.launcher.Launcher", refuse)
    monkeypatch.setattr("zform.runtime.world_process.WorldProcess", refuse)
    monkeypatch.setattr("zform.runtime.agent_process.AgentProcess", refuse)
    monkeypatch.setattr("zform.tooling.fuzz.run_fuzz", refuse)
    from zform.tooling import bench

    for name in bench.RUNNERS:
        monkeypatch.setitem(bench.RUNNERS, name, refuse)


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["sim", "square-to-line", "--json", "/proc/nope/x.json"], "--json"),
        (["sim", "square-to-line", "--plots", "/proc/nope"], "--plots"),
        (["up", "square-to-line", "--json", "/proc/nope/x.json"], "--json"),
        (["up", "square-to-line", "--workdir", "/proc/nope/run"], "--workdir"),
        (["bench", "planner", "--markdown", "/proc/nope/B.md"], "--markdown"),
        (["bench", "planner", "--json", "/proc/nope/b.json"], "--json"),
        (["fuzz", "square-to-line", "--json", "/proc/nope/f.json"], "--json"),
        (["world", "square-to-line", "--report", "/proc/nope/r.json"], "--report"),
        (["agent", "square-to-line", "--id", "1", "--stats", "/proc/nope/s.json"], "--stats"),
        (["schema", "scenario", "--output", "/proc/nope/s.json"], "--output"),
    ],
)
def test_an_output_path_that_cannot_be_written_fails_up_front(args: list[str], option: str) -> None:
    line = _one_error_line(runner.invoke(app, args))
    assert line.startswith(f"error: {option} /proc/nope"), line
    assert "writable folder" in line


@pytest.mark.usefixtures("no_work")
def test_output_paths_under_a_file_or_onto_a_folder_fail_up_front(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("")
    under = _one_error_line(runner.invoke(app, ["sim", "x", "--json", str(a_file / "x.json")]))
    assert under.startswith("error: x: field '<file>'")  # the scenario is checked first
    under = _one_error_line(
        runner.invoke(app, ["sim", "square-to-line", "--json", str(a_file / "x.json")])
    )
    assert f"{a_file} is not a directory" in under
    onto = _one_error_line(runner.invoke(app, ["sim", "square-to-line", "--json", str(tmp_path)]))
    assert "is a directory; expected a file path" in onto
    plots = _one_error_line(runner.invoke(app, ["up", "square-to-line", "--plots", str(a_file)]))
    assert "--plots" in plots and "not a directory" in plots


def test_missing_output_folders_are_fine(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A path in folders that do not exist yet passes the check (they are made when written),
    and the check leaves nothing behind."""
    seen: dict[str, Any] = {}

    def fake_run_trials(*args: Any, **kwargs: Any) -> Any:
        seen["ran"] = True
        raise cli.ZformError("stop here")

    monkeypatch.setattr("zform.sim.simulator.run_trials", fake_run_trials)
    target = tmp_path / "new" / "deeper" / "x.json"
    result = runner.invoke(app, ["sim", "square-to-line", "--json", str(target)])
    assert seen.get("ran"), result.output
    assert list(tmp_path.iterdir()) == []  # no probe file, no folder made by the check


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize("option", ["--kill", "--stop"])
@pytest.mark.parametrize("value", ["9@3", "5@1", "-1@2"])
def test_kill_or_stop_of_a_robot_the_team_does_not_have(option: str, value: str) -> None:
    line = _one_error_line(runner.invoke(app, ["up", "square-to-line", option, value]))
    assert line.startswith(f"error: {option} {value}:"), line
    assert "robot ids are 1..4" in line and "0:" in line  # what is accepted


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize("value", ["1@-3", "1@nan", "1@inf", "x", "1@", "@2", "1@2@3"])
def test_kill_at_a_time_that_is_not_one(value: str) -> None:
    line = _one_error_line(runner.invoke(app, ["up", "square-to-line", "--kill", value]))
    assert "--kill" in line and "SECONDS" in line, line


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize(
    "args",
    [
        ["sim", "no-such-scenario"],
        ["up", "no-such-scenario"],
        ["sim", "/proc/self"],  # a folder, not a file
        ["up", "square-to-line", "--agents", "3"],
        ["up", "square-to-line", "--loss", "2"],
        ["agent", "square-to-line", "--id", "1", "--fault-topics", "plans"],
    ],
)
def test_other_mistakes_are_one_line_too(args: list[str]) -> None:
    line = _one_error_line(runner.invoke(app, args))
    assert len(line) > len("error: ")


def test_a_long_error_is_not_wrapped() -> None:
    """Rich wraps at 80 columns off a terminal: the error line must stay whole."""
    line = _one_error_line(runner.invoke(app, ["sim", "no-such-scenario"]))
    assert len(line) > 80
    assert "square-to-line" in line and "study2" in line  # the built-in names it accepts


@pytest.mark.usefixtures("no_work")
def test_health_with_a_bad_role_never_reaches_the_network() -> None:
    result = runner.invoke(app, ["health", "--role", "foo"])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)


class Made(Exception):
    """Raised by the stand-in launcher once ``zform up`` has built its arguments."""


@pytest.fixture
def launcher_kwargs(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """The keyword arguments ``zform up`` passes to the Launcher, which never starts."""
    made: dict[str, Any] = {}

    def fake_launcher(*args: Any, **kwargs: Any) -> Any:
        made.update(kwargs)
        raise Made

    monkeypatch.setattr("zform.runtime.launcher.Launcher", fake_launcher)
    return made


def test_the_leader_and_every_robot_id_are_accepted(launcher_kwargs: dict[str, Any]) -> None:
    made = launcher_kwargs
    args = ["up", "square-to-line", "--kill", "0@2", "--kill", "4@3.5", "--stop", "1@0"]
    result = runner.invoke(app, [*args, "--clock", "lockstep", "--topology", "star"])
    assert isinstance(result.exception, Made), result.output
    assert [(a.kind, a.robot_id, a.at_s) for a in made["actions"]] == [
        ("kill", 0, 2.0),
        ("kill", 4, 3.5),
        ("stop", 1, 0.0),
    ]
    assert made["clock"] == "lockstep" and type(made["clock"]) is str
    assert made["topology"] == "star" and type(made["topology"]) is str


def test_up_flies_the_scenarios_network_section_unless_faults_are_given(
    launcher_kwargs: dict[str, Any], tmp_path: Path
) -> None:
    from importlib import resources

    made = launcher_kwargs
    text = (resources.files("zform") / "scenarios" / "square-to-line.toml").read_text()
    path = tmp_path / "lossy.toml"
    path.write_text(text + "\n[network]\nloss = 0.2\ndelay_ms = 40.0\n")
    result = runner.invoke(app, ["up", str(path)])
    assert isinstance(result.exception, Made), result.output
    assert (made["faults"].loss, made["faults"].delay_ms) == (0.2, 40.0)
    result = runner.invoke(app, ["up", str(path), "--delay", "10"])
    assert isinstance(result.exception, Made), result.output
    assert (made["faults"].loss, made["faults"].delay_ms) == (0.0, 10.0)


# ------------------------------------------------------------------------------ zform schema


def _schema(what: str) -> dict[str, Any]:
    result = runner.invoke(app, ["schema", what])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)  # valid JSON, and nothing else on stdout
    assert isinstance(document, dict)
    return document


def _covers(value: Any, schema: dict[str, Any], defs: dict[str, Any], at: str = "") -> None:
    """``value`` is valid under ``schema``, for the keywords zform's schemas use (jsonschema
    is not a dependency): each table and field one it describes, of its type, range, choices
    and length."""
    if "$ref" in schema:
        schema = defs[schema["$ref"].rsplit("/", 1)[-1]]
    if "anyOf" in schema:  # the alternative of the value's type (range_m: a number or "delta")
        fits = [s for s in schema["anyOf"] if _is(s.get("type"), _json_type(value))]
        assert fits, (at, value, schema)
        schema = fits[0]
    assert _is(schema.get("type", _json_type(value)), _json_type(value)), (at, value, schema)
    assert value in schema.get("enum", [value]) and value == schema.get("const", value), at
    if _json_type(value) in ("integer", "number"):
        assert schema.get("minimum", value) <= value <= schema.get("maximum", value), at
        assert value > schema.get("exclusiveMinimum", value - 1), at
        assert value < schema.get("exclusiveMaximum", value + 1), at
    if isinstance(value, dict):
        fields = schema.get("properties")
        for key, item in value.items():
            assert fields is None or key in fields, (at, key)
            sub = fields[key] if fields is not None else schema["additionalProperties"]
            _covers(item, sub, defs, f"{at}.{key}")
        assert set(schema.get("required", ())) <= set(value), (at, schema["required"])
    elif isinstance(value, list):
        for k, item in enumerate(value):
            _covers(item, schema["items"], defs, f"{at}[{k}]")
        assert schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value))


def _is(kind: str | None, found: str) -> bool:
    """Whether a value of JSON type ``found`` is of the schema's type ``kind``."""
    return kind == found or (kind, found) == ("number", "integer")


def _json_type(value: Any) -> str:
    for kind, types in (
        ("boolean", bool),
        ("integer", int),
        ("number", float),
        ("string", str),
        ("array", list),
        ("object", dict),
    ):
        if isinstance(value, types):
            return kind
    raise AssertionError(value)


def test_schema_of_the_scenario_file_describes_every_section_and_builtin() -> None:
    import tomllib

    from zform.scenario import builtin_names
    from zform.scenario_file import ScenarioFile

    schema = _schema("scenario")
    assert schema["$schema"].startswith("https://json-schema.org/")
    sections = {
        "vehicle", "trajectory", "formation", "planner", "rates", "mocap", "network",
        "control", "bounds", "safety",
    }  # fmt: skip
    assert sections | {"name", "description", "robots", "duration_s"} <= set(schema["properties"])
    assert set(schema["properties"]) == set(ScenarioFile.model_fields)
    assert schema["additionalProperties"] is False and "robots" in schema["required"]
    duration = schema["properties"]["duration_s"]
    assert duration["title"] == "duration_s" and duration["description"].startswith(
        "flight length, s"
    )
    assert (duration["minimum"], duration["maximum"]) == (0.5, 3600.0)
    for name in builtin_names():
        text = (resources.files("zform") / "scenarios" / f"{name}.toml").read_text()
        data = tomllib.loads(text)
        ScenarioFile.model_validate(data, context={"source": f"<builtin {name}>"})
        _covers(data, schema, schema["$defs"], name)


def test_schema_of_the_vehicle_file_describes_the_hummingbird(tmp_path: Path) -> None:
    import tomllib

    from zform.vehicle.params_file import VehicleFile

    schema = _schema("vehicle")
    data = tomllib.loads((resources.files("zform.vehicle") / "hummingbird.toml").read_text())
    VehicleFile.model_validate(data)
    _covers(data, schema, schema.get("$defs", {}))
    assert set(schema["properties"]) == set(VehicleFile.model_fields)
    assert "kg" in schema["properties"]["mass_kg"]["description"]
    out = tmp_path / "schemas" / "vehicle.json"
    result = runner.invoke(app, ["schema", "vehicle", "--output", str(out)])
    assert result.exit_code == 0, result.output
    assert result.stdout == "" and str(out) in result.stderr
    assert json.loads(out.read_text()) == schema


def test_schema_refuses_a_format_it_does_not_know() -> None:
    result = runner.invoke(app, ["schema", "mission"])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
    assert "'scenario'" in result.stderr and "'vehicle'" in result.stderr


# ------------------------------------------------------------------------------ zform bench


@pytest.fixture
def fake_bench(monkeypatch: pytest.MonkeyPatch) -> None:
    from zform.tooling import bench

    monkeypatch.setitem(
        bench.RUNNERS, "planner", lambda opts: {"closed_form_median_us": 12.5, "ok": True}
    )
    monkeypatch.setattr("zform.runtime.transport.exit_on_signals", lambda: None)


@pytest.mark.usefixtures("fake_bench")
def test_bench_prints_its_table_and_writes_no_file_unasked(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["bench", "planner"])
    assert result.exit_code == 0, result.output
    assert "| metric | value |" in result.stdout
    assert "| closed_form_median_us | 12.5 |" in result.stdout
    assert list(tmp_path.iterdir()) == []  # no BENCHMARKS.md in the current folder


@pytest.mark.usefixtures("fake_bench")
def test_bench_markdown_updates_only_its_section_of_path(tmp_path: Path) -> None:
    path = tmp_path / "docs" / "B.md"
    path.parent.mkdir()
    path.write_text(
        "# zform benchmarks\n\nintro\n\n"
        "## zform bench planner\n\nold planner figures\n\n"
        "## zform bench physics\n\nphysics figures\n"
    )
    result = runner.invoke(app, ["bench", "planner", "--markdown", str(path)])
    assert result.exit_code == 0, result.output
    text = path.read_text()
    assert "old planner figures" not in text
    assert text.count("## zform bench planner\n") == 1
    assert "| closed_form_median_us | 12.5 |" in text
    assert "intro" in text and "## zform bench physics\n\nphysics figures" in text
    fresh = tmp_path / "new.md"
    assert runner.invoke(app, ["bench", "planner", "--markdown", str(fresh)]).exit_code == 0
    assert fresh.read_text().startswith("# zform benchmarks\n")
    assert "## zform bench planner\n" in fresh.read_text()


# ------------------------------------------------------------------------------ zform up


class FakeProc:
    def __init__(self, pid: int, returncode: int | None = None) -> None:
        self.pid = pid
        self.returncode = returncode

    def poll(self) -> int | None:
        return self.returncode


class FakeLauncher:
    """What `zform up` uses of zform.runtime.launcher.Launcher; run() is given per test."""

    instances: ClassVar[list[FakeLauncher]] = []

    def __init__(self, scenario_arg: str, scenario: Any, **kwargs: Any) -> None:
        from zform.runtime.launcher import LiveState
        from zform.runtime.messages import DropCounter

        self.agents = kwargs["agents"]
        self.swarm = "up-test"
        self.endpoint = "tcp/127.0.0.1:1"
        self.workdir = Path(kwargs.get("workdir") or "/nonexistent")
        self.temporary_workdir = kwargs.get("workdir") is None
        self.live = LiveState()
        self.drops = DropCounter()
        self.procs = {"world": FakeProc(100)} | {
            f"agent{i}": FakeProc(100 + i) for i in range(1, self.agents + 1)
        }
        self.stopped = False
        self.stop_calls = 0
        self.discarded = False
        FakeLauncher.instances.append(self)

    def run(self, on_tick: Any = None) -> dict[str, Any]:
        # Each test sets its own run (a flight that ends, or one interrupted by a signal).
        raise NotImplementedError("the test did not set FakeLauncher.run")

    def stop_all(self) -> None:
        self.stop_calls += 1

    def report(self) -> dict[str, Any]:
        return {"scenario": "square-to-line", "partial": True, "runtime": {"pids": {}}}

    def discard_workdir(self) -> bool:
        self.discarded = True
        return True


def _render(renderable: Any) -> str:
    out = Console(width=120, record=True, file=open(os.devnull, "w"))  # noqa: SIM115
    out.print(renderable)
    return out.export_text()


def test_up_shows_a_start_up_line_until_the_world_reports_robots_alive() -> None:
    launcher = FakeLauncher("square-to-line", None, agents=4)
    view = cli.UpView(launcher)  # type: ignore[arg-type]
    first = _render(view())
    assert "waiting for the world and 4 agents" in first
    assert "t =" not in first and "alive" not in first  # no table of robots all "alive no"
    launcher.procs["agent2"].returncode = 1
    assert "agent2 exited 1" in _render(view())
    launcher.live.alive = (1, 2, 3, 4)
    launcher.live.time = 1.5
    table = _render(view())
    assert "zform up — t =   1.50 s" in table and "alive" in table
    launcher.live.alive = ()  # every robot down later: still the table, not the start-up line
    assert "zform up — t =" in _render(view())


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_up_interrupted_stops_the_team_and_still_writes_the_report(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, signum: int, code: int
) -> None:
    def run(self: FakeLauncher, on_tick: Any = None) -> dict[str, Any]:
        try:
            os.kill(os.getpid(), signum)
            time.sleep(5.0)  # the signal interrupts this
            raise AssertionError("the signal did not stop the run")
        finally:
            # A second signal while the team stops must not cut the cleanup short.
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            self.stopped = True

    monkeypatch.setattr(FakeLauncher, "run", run)
    monkeypatch.setattr("zform.runtime.launcher.Launcher", FakeLauncher)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    report = tmp_path / "report.json"
    result = runner.invoke(app, ["up", "square-to-line", "--quiet", "--json", str(report)])
    assert result.exit_code == code, (result.output, result.exception)
    assert "interrupted: stopping the team" in result.stderr
    launcher = FakeLauncher.instances[-1]
    assert launcher.stopped and launcher.stop_calls == 1 and not launcher.discarded
    assert '"partial": true' in report.read_text()
    assert "no report: the world did not finish" in result.stdout  # the partial one has none
    assert {s: signal.getsignal(s) for s in before} == before  # handlers restored


def test_up_without_interruption_keeps_its_exit_codes(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    def run(self: FakeLauncher, on_tick: Any = None) -> dict[str, Any]:
        return {"scenario": "square-to-line", "runtime": {}}  # no summary: the run failed

    monkeypatch.setattr(FakeLauncher, "run", run)
    monkeypatch.setattr("zform.runtime.launcher.Launcher", FakeLauncher)
    result = runner.invoke(app, ["up", "square-to-line", "--quiet"])
    assert result.exit_code == 1, result.output
    assert "interrupted" not in result.output


# ------------------------------------------------------------------------------ wording


@pytest.mark.parametrize(("trials", "word"), [(1, "1 trial"), (3, "3 trials")])
def test_plot_title_counts_trials_in_the_right_number(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, trials: int, word: str
) -> None:
    from zform.cli import plots

    titles: list[str] = []

    def capture(path: Path, *args: Any) -> Path:
        titles.append(args[-1])
        return path

    monkeypatch.setattr(plots, "plot_paths", capture)
    monkeypatch.setattr(plots, "plot_relative_shape", capture)
    arrays = {
        "time": np.zeros(2),
        "positions": np.zeros((2, trials, 4, 3)),
        "reference": np.zeros((2, 4)),
        "desired": np.zeros((2, trials, 4, 3)),
    }
    plots.plot_run(tmp_path, "square-to-line", arrays, [])
    assert titles[0] == f"square-to-line: x-y paths of {word}"


def test_the_separation_plot_merges_every_agents_activity(tmp_path: Path) -> None:
    import dataclasses
    import json

    from testkit import example_record

    from zform.cli import plots
    from zform.records import as_json
    from zform.runtime.report import Activity, AgentReport

    for i, (t0, shift) in enumerate([(0.0, 0.2), (0.025, 0.0), (0.0, 0.0)], start=1):
        activity = Activity(
            period_s=0.05,
            t=tuple(t0 + k * 0.05 for k in range(10)),
            layer_shift_m=tuple(shift if k == 3 else 0.0 for k in range(10)),
            hold=tuple(4 if (i == 2 and k >= 5) else 0 for k in range(10)),
        )
        agent = dataclasses.replace(example_record(AgentReport), robot_id=i, activity=activity)
        (tmp_path / f"agent{i}.json").write_text(json.dumps(as_json(agent)))
    a = plots.agents_activity(tmp_path, 4)  # robot 4 wrote nothing
    assert a["layer_shift_m"].shape == (a["activity_time"].size, 1, 4)
    assert a["layer_shift_m"][3, 0].tolist() == [0.2, 0.0, 0.0, 0.0]
    assert a["hold"][:, 0, 1].tolist()[-4:] == [4, 4, 4, 4] and a["hold"][:, 0, 3].max() == 0
    arrays = {
        "time": np.linspace(0.0, 0.5, 11),
        "positions": np.arange(11 * 4 * 3, dtype=float).reshape(11, 1, 4, 3),
        "reference": np.zeros((11, 4)),
        "desired": np.zeros((11, 1, 4, 4)),
        **a,
    }
    written = plots.plot_run(tmp_path / "out", "square-to-line", arrays, [], 0.7)
    assert [p.name for p in written] == ["fig5-paths.png", "fig6-shape.png", "separation.png"]
    assert plots.agents_activity(tmp_path / "out", 4) == {}  # no agent file: no panel
