"""Broken scenario and vehicle files through the CLI: ``zform sim``, ``zform up``,
``zform world`` (and ``zform fuzz``) each answer with one error line a mistake, naming the
file and the field, and exit code 2.

Each case writes a scenario (and, for the vehicle cases, the vehicle file it names) into a
temporary folder and runs the real typer app in-process. No process is started: the scenario
is rejected before the launcher or the world would spawn or listen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import pytest
from typer.testing import CliRunner

from zform.cli.main import app

EXIT_BAD_INPUT = 2

GOOD_SCENARIO = """\
name = "bad-files"
robots = 4
duration_s = 8.0
leader = "virtual"
initial_assignment = "ordered"

[trajectory]
kind = "hover"
waypoints = [[0.0, 0.0, 1.5, 0.0]]

[formation]
range_m = "delta"
effective_diameter_m = 0.7

[[formation.shapes]]
shape = "square"
params = { edge = 1.0 }

[[formation.shapes]]
shape = "line"
params = { spacing = 1.0 }
start_s = 1.0
duration_s = 3.0
"""

VEHICLE_LINK = '\n[vehicle]\nfile = "quad.toml"\n'


def _hummingbird() -> str:
    return (resources.files("zform.vehicle") / "hummingbird.toml").read_text()


@dataclass(frozen=True)
class Case:
    """A broken file: what to write, which file the error must name, and which field."""

    name: str
    scenario: Callable[[str], str]  # edit of GOOD_SCENARIO
    field: str
    vehicle: Callable[[str], str] | None = None  # edit of hummingbird.toml, written as quad.toml
    names_vehicle_file: bool = False  # the error names quad.toml (else the scenario file)
    also: str = ""  # another text the message must contain


def _replace(old: str, new: str) -> Callable[[str], str]:
    def edit(text: str) -> str:
        assert old in text, old  # the edit must apply, or the case tests nothing
        return text.replace(old, new, 1)

    return edit


def _with_vehicle(text: str) -> str:
    return text + VEHICLE_LINK


CASES = [
    # ----------------------------------------------------------------- scenario files
    Case("missing field", _replace("robots = 4\n", ""), "robots"),
    Case("missing nested field", _replace('shape = "line"\n', ""), "formation.shapes[1].shape"),
    Case("wrong type", _replace("robots = 4", 'robots = "four"'), "robots", also="'four'"),
    Case(
        "wrong type in an array",
        _replace("[[0.0, 0.0, 1.5, 0.0]]", '[[0.0, "north", 1.5, 0.0]]'),
        "trajectory.waypoints[0][1]",
    ),
    Case(
        "wrong type of a table",
        _replace(
            '[trajectory]\nkind = "hover"\nwaypoints = [[0.0, 0.0, 1.5, 0.0]]\n', "trajectory = 3\n"
        ),
        "trajectory",
        also="a table",
    ),
    Case("out of range", _replace("robots = 4", "robots = 100"), "robots", also="[2, 64]"),
    Case(
        "out of range, nested",
        _replace("effective_diameter_m = 0.7", "effective_diameter_m = -0.7"),
        "formation.effective_diameter_m",
    ),
    Case("not finite", _replace("duration_s = 8.0", "duration_s = nan"), "duration_s"),
    Case("unknown key", _replace('name = "bad-files"', 'name = "x"\ncolour = "red"'), "colour"),
    Case(
        "unknown nested key",
        _replace('range_m = "delta"', 'range_m = "delta"\nspeed = 2.0'),
        "formation.speed",
    ),
    Case(
        "malformed TOML",
        _replace("robots = 4", "robots = = 4"),
        "<toml>",
        also="line 2",
    ),
    Case(
        "inconsistent shapes: slots closer than delta",
        _replace("edge = 1.0", "edge = 0.5"),
        "formation.shapes[0]",
    ),
    Case(
        "inconsistent shapes: a parameter the shape does not take",
        _replace("edge = 1.0 }", "edge = 1.0, sides = 3 }"),
        "formation.shapes[0]",
    ),
    Case(
        "inconsistent times: change outlasts the run",
        _replace("duration_s = 8.0", "duration_s = 2.0"),
        "duration_s",
    ),
    Case(
        "inconsistent times: overlapping changes",
        lambda t: (
            t
            + '\n[[formation.shapes]]\nshape = "square"\nparams = { edge = 1.0 }\n'
            + "start_s = 2.0\nduration_s = 2.0\n"
        ),
        "formation.shapes[2].start_s",
    ),
    # ----------------------------------------------------------------- vehicle files
    Case(
        "vehicle: out of range",
        _with_vehicle,
        "mass_kg",
        vehicle=_replace("mass_kg = 0.500", "mass_kg = -0.5"),
        names_vehicle_file=True,
    ),
    Case(
        "vehicle: missing field",
        _with_vehicle,
        "k_thrust",
        vehicle=_replace("k_thrust = 5.57e-6", ""),
        names_vehicle_file=True,
        also="required",
    ),
    Case(
        "vehicle: wrong type",
        _with_vehicle,
        "inertia_kg_m2",
        vehicle=_replace("[3.65e-3, 3.68e-3, 7.03e-3]", '"heavy"'),
        names_vehicle_file=True,
    ),
    Case(
        "vehicle: wrong shape",
        _with_vehicle,
        "body_drag",
        vehicle=_replace("body_drag = [0.223, 0.223, 0.435]", "body_drag = [0.2, 0.2]"),
        names_vehicle_file=True,
    ),
    Case(
        "vehicle: unknown key",
        _with_vehicle,
        "colour",
        vehicle=lambda t: 'colour = "red"\n' + t,
        names_vehicle_file=True,
    ),
    Case(
        "vehicle: malformed TOML",
        _with_vehicle,
        "<toml>",
        vehicle=_replace("mass_kg = 0.500", "mass_kg = 0.5.0"),
        names_vehicle_file=True,
    ),
    Case(
        "vehicle: inconsistent (cannot hover)",
        _with_vehicle,
        "rotor_speed_max_rad_s",
        vehicle=_replace("rotor_speed_max_rad_s = 1500.0", "rotor_speed_max_rad_s = 300.0"),
        names_vehicle_file=True,
        also="hover",
    ),
    Case("vehicle: file not found", _with_vehicle, "vehicle.file", also="quad.toml"),
    Case(
        "vehicle: link of the wrong type",
        lambda t: t + "\n[vehicle]\nfile = 7\n",
        "vehicle.file",
    ),
]

COMMANDS: dict[str, list[str]] = {
    # Options that would bound a run if the file were (wrongly) accepted.
    "sim": ["--workers", "1"],
    "up": ["--quiet", "--clock", "lockstep"],
    "world": ["--startup-timeout", "0.1", "--clock", "lockstep"],
    "fuzz": ["--messages", "1"],
}


def _flat(text: str) -> str:
    # Rich wraps long lines (and long paths) at the console width: compare without whitespace.
    return "".join(text.split())


def _invoke(command: str, path: str) -> tuple[int, str, BaseException | None]:
    result = CliRunner().invoke(app, [command, path, *COMMANDS[command]])
    return result.exit_code, result.output, result.exception


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_broken_file_is_one_error_naming_file_and_field(
    tmp_path: Path, case: Case, command: str
) -> None:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(case.scenario(GOOD_SCENARIO))
    vehicle = tmp_path / "quad.toml"
    if case.vehicle is not None:
        vehicle.write_text(case.vehicle(_hummingbird()))
    code, output, exc = _invoke(command, str(scenario))
    assert code == EXIT_BAD_INPUT, (output, exc)
    assert isinstance(exc, SystemExit)  # a handled error, not a traceback
    flat = _flat(output)
    named = vehicle if case.names_vehicle_file else scenario
    assert _flat(str(named)) in flat, output
    assert f"field'{case.field}'" in flat, output
    assert _flat(case.also) in flat, output
    assert output.count("error:") == 1, output
    assert "Traceback" not in output


def _error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("error: ")]


THREE_MISTAKES = [
    # (edit of GOOD_SCENARIO, the field named, a text of what it accepts)
    (_replace("robots = 4", "robots = 1"), "robots", "[2, 64]"),
    (
        _replace("params = { spacing = 1.0 }", 'params = { spacing = "wide" }'),
        "formation.shapes[1].params.spacing",
        "a number",
    ),
    (lambda t: t + "\n[network]\nloss = 1.0\n", "network.loss", "[0, 1)"),
]


@pytest.mark.parametrize("command", list(COMMANDS))
def test_three_mistakes_in_three_sections_are_three_errors(tmp_path: Path, command: str) -> None:
    text = GOOD_SCENARIO
    for edit, _, _ in THREE_MISTAKES:
        text = edit(text)
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(text)
    result = CliRunner().invoke(app, [command, str(scenario), *COMMANDS[command]])
    assert result.exit_code == EXIT_BAD_INPUT, (result.output, result.exception)
    assert isinstance(result.exception, SystemExit)
    lines = result.stderr.splitlines()
    assert len(lines) == 3 and lines == _error_lines(result.stderr), result.stderr
    for _, field, accepted in THREE_MISTAKES:
        named = [line for line in lines if line.startswith(f"error: {scenario}: field '{field}':")]
        assert len(named) == 1 and accepted in named[0], (field, lines)


def test_mistakes_in_the_scenario_and_its_vehicle_file_are_reported_together(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "scenario.toml"
    too_short = GOOD_SCENARIO.replace("duration_s = 8.0", "duration_s = 2.0")
    scenario.write_text(_with_vehicle(too_short))
    vehicle = tmp_path / "quad.toml"
    vehicle.write_text(
        _hummingbird()
        .replace("mass_kg = 0.500", "mass_kg = -0.5")
        .replace("k_thrust = 5.57e-6", "k_thrust = true")
    )
    code, output, _ = _invoke("sim", str(scenario))
    assert code == EXIT_BAD_INPUT
    lines = _error_lines(output)
    assert len(lines) == 3, output
    assert lines[0].startswith(f"error: {vehicle}: field 'mass_kg'"), lines
    assert lines[1].startswith(f"error: {vehicle}: field 'k_thrust'"), lines
    assert all(f"in the vehicle file {scenario} names" in line for line in lines[:2])
    assert lines[2].startswith(f"error: {scenario}: field 'duration_s'"), lines


@pytest.mark.parametrize("command", list(COMMANDS))
def test_missing_scenario_file(tmp_path: Path, command: str) -> None:
    path = tmp_path / "nowhere" / "scenario.toml"
    code, output, exc = _invoke(command, str(path))
    assert code == EXIT_BAD_INPUT, (output, exc)
    flat = _flat(output)
    assert _flat(str(path)) in flat and "field'<file>'" in flat, output
    assert "square-to-line" in flat  # says what it accepts: the built-in names


@pytest.mark.parametrize("command", list(COMMANDS))
def test_scenario_that_is_not_utf8(tmp_path: Path, command: str) -> None:
    path = tmp_path / "scenario.toml"
    path.write_bytes(b'name = "\xff\xfe"\nrobots = 4\n')
    code, output, exc = _invoke(command, str(path))
    assert code == EXIT_BAD_INPUT, (output, exc)
    assert _flat(str(path)) in _flat(output), output


def test_good_scenario_with_a_good_vehicle_file_loads(tmp_path: Path) -> None:
    """The reference the cases are edits of: with a valid vehicle file it loads, and the
    scenario points at that file (relative to the scenario's folder)."""
    from zform.scenario_file import load_scenario
    from zform.vehicle.params_file import load_vehicle

    scenario = tmp_path / "scenario.toml"
    scenario.write_text(_with_vehicle(GOOD_SCENARIO))
    (tmp_path / "quad.toml").write_text(_hummingbird().replace("mass_kg = 0.500", "mass_kg = 0.6"))
    sc = load_scenario(str(scenario))
    assert sc.vehicle_file == str(tmp_path / "quad.toml")
    assert load_vehicle(sc.vehicle_file).mass_kg == 0.6


@pytest.mark.parametrize("command", ["sim", "world"])
def test_markup_in_a_bad_value_is_printed_verbatim(tmp_path: Path, command: str) -> None:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(GOOD_SCENARIO.replace("robots = 4", 'robots = "[/]"'))
    code, output, exc = _invoke(command, str(scenario))
    assert code == EXIT_BAD_INPUT, (output, exc)
    assert "'[/]'" in output and "field 'robots'" in output
