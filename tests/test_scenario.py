"""Scenario files: built-ins load; each kind of mistake gives one clear error (file, field)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from zform.cli.main import app
from zform.errors import InvalidScenario
from zform.scenario import builtin_names, load_scenario

GOOD = """
name = "t"
robots = 4
duration_s = 10.0
[trajectory]
kind = "hover"
waypoints = [[0.0, 0.0, 1.5, 0.0]]
[formation]
range_m = "delta"
[[formation.shapes]]
shape = "square"
params = { edge = 1.0 }
[[formation.shapes]]
shape = "line"
params = { spacing = 1.0 }
start_s = 1.0
duration_s = 4.0
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scenario.toml"
    p.write_text(text)
    return p


def test_builtins_load_and_have_required_ones() -> None:
    names = builtin_names()
    for required in ("square-to-line", "study2", "leader-follow"):
        assert required in names
    sizes = []
    for name in names:
        sc = load_scenario(name)
        sizes.append(sc.robots)
    assert sum(6 <= n <= 12 for n in sizes) >= 3


def test_study1_parameters_match_the_paper() -> None:
    sc = load_scenario("square-to-line")
    assert sc.robots == 4
    assert sc.leader == "virtual"
    assert sc.formation.effective_diameter_m == 0.7
    assert math.isclose(sc.formation.delta_m, math.sqrt(2) * 0.7)
    assert math.isclose(sc.formation.range_m, sc.formation.delta_m)  # h = Δ
    assert sc.planner.order == 10 and sc.planner.horizon_s == 1.0
    assert sc.planner.kappa == pytest.approx((1.0, 2 / 3, 1 / 9))


def test_good_file_loads(tmp_path: Path) -> None:
    sc = load_scenario(str(write(tmp_path, GOOD)))
    assert sc.robots == 4 and len(sc.transitions) == 1


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda s: s.replace("robots = 4", "robots = 1"), "robots"),
        (lambda s: s.replace("robots = 4", 'robots = "four"'), "robots"),
        (lambda s: s.replace("duration_s = 10.0\n", ""), "duration_s"),
        (lambda s: s.replace("duration_s = 10.0", "duration_s = 2.0"), "duration_s"),
        (lambda s: s.replace('kind = "hover"', 'kind = "teleport"'), "trajectory.kind"),
        (lambda s: s.replace("[[0.0, 0.0, 1.5, 0.0]]", "[[0.0, 0.0]]"), "trajectory.waypoints[0]"),
        (lambda s: s.replace('range_m = "delta"', "range_m = -1.0"), "formation.range_m"),
        (lambda s: s.replace("edge = 1.0", "edge = 0.5"), "formation.shapes[0]"),
        (lambda s: s.replace('shape = "line"', 'shape = "blob"'), "formation.shapes[1]"),
        (
            lambda s: s.replace("duration_s = 4.0", "duration_s = 0.0"),
            "formation.shapes[1].duration_s",
        ),
        (lambda s: "bogus = 1\n" + s, "bogus"),
        (lambda s: s + "\n[planner]\nkappa = [0.0, 1.0]\n", "planner.kappa[0]"),
        (lambda s: s + "\n[rates]\nplan_hz = 5000.0\n", "rates.plan_hz"),
        (lambda s: s + "\n[network]\nloss = 1.5\n", "network.loss"),
        (lambda s: s.replace("robots = 4", "robots = nan"), "robots"),
        (lambda s: s.replace('range_m = "delta"', "range_m = 0.8"), "formation.range_m"),
        (lambda s: s + "\n[network]\nburst_messages = 0.5\n", "network.burst_messages"),
        (lambda s: s + "\n[safety]\nseparation_m = 0.0\n", "safety.separation_m"),
        (lambda s: s + "\n[safety]\nenabled = 1\n", "safety.enabled"),
        (lambda s: s + "\n[safety]\nbox_min = [0.0, 0.0]\n", "safety.box_min"),
        (lambda s: s + "\n[safety]\nbogus = 1.0\n", "safety.bogus"),
    ],
)
def test_each_mistake_names_file_and_field(tmp_path: Path, edit, field: str) -> None:  # type: ignore[no-untyped-def]
    path = write(tmp_path, edit(GOOD))
    with pytest.raises(InvalidScenario) as err:
        load_scenario(str(path))
    assert err.value.field == field
    assert str(path) in str(err.value)


def test_syntax_error_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InvalidScenario) as err:
        load_scenario(str(write(tmp_path, "robots = [")))
    assert err.value.field == "<toml>"
    with pytest.raises(InvalidScenario):
        load_scenario(str(tmp_path / "nope.toml"))


def test_cli_bad_scenario_exits_2_with_one_clear_error(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD.replace("robots = 4", "robots = 1"))
    result = CliRunner().invoke(app, ["sim", str(path)])
    assert result.exit_code == 2
    assert "robots" in result.output and str(path.name) in result.output


def test_range_below_delta_needs_an_explicit_opt_in(tmp_path: Path) -> None:
    below = GOOD.replace('range_m = "delta"', "range_m = 0.8")
    opted = below.replace(
        "[[formation.shapes]]", "allow_range_below_delta = true\n[[formation.shapes]]", 1
    )
    sc = load_scenario(str(write(tmp_path, opted)))
    assert sc.formation.range_m == 0.8 and sc.formation.allow_range_below_delta
    with pytest.raises(InvalidScenario) as err:
        load_scenario("square-to-line").with_overrides(range_m=0.8)
    assert err.value.field == "formation.range_m"
    sc2 = load_scenario("square-to-line").with_overrides(range_m=0.8, allow_range_below_delta=True)
    assert sc2.formation.range_m == 0.8


def test_the_safety_section_is_read_and_can_be_switched_off(tmp_path: Path) -> None:
    text = GOOD + "\n[safety]\nenabled = false\nseparation_m = 0.65\nbox_min = [-5.0, -5.0, 0.5]\n"
    sc = load_scenario(str(write(tmp_path, text)))
    assert not sc.safety.enabled
    assert sc.safety.separation_m == 0.65 and sc.safety.box_min == (-5.0, -5.0, 0.5)
    assert load_scenario("square-to-line").with_overrides(safety=False).safety.enabled is False
