"""Neighbour-scoped traffic: zones (zform.team.zones), zone keys, and a real scoped flight."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from testkit import team_runtime

from zform.errors import InvalidMessage, InvalidParameter
from zform.runtime import keys
from zform.team.zones import ZoneGrid, update_zones

coord = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(
    x=coord,
    y=coord,
    r=st.floats(min_value=0.0, max_value=1.0),
    angle=st.floats(min_value=0.0, max_value=2 * math.pi),
    size=st.floats(min_value=0.3, max_value=4.0),
    h=st.floats(min_value=0.3, max_value=4.0),
)
def test_every_neighbour_within_h_is_in_a_listened_zone(
    x: float, y: float, r: float, angle: float, size: float, h: float
) -> None:
    """The property scoped traffic rests on (A3): nothing within h goes unheard."""
    grid = ZoneGrid(size_m=size, range_m=h, margin_m=0.0)
    nx, ny = x + r * h * math.cos(angle), y + r * h * math.sin(angle)
    assert grid.zone_of(nx, ny) in grid.listen(x, y)


def test_zone_sets_match_a_brute_force_reference() -> None:
    grid = ZoneGrid(size_m=1.0, range_m=1.2, margin_m=0.3)
    x, y = 0.4, -2.7
    half = 1.5
    # Reference: zones hit by a fine sampling of the square, plus the zones of its corners.
    steps = 301
    ref = set()
    for i in range(steps):
        for j in range(steps):
            px = x - half + 2 * half * i / (steps - 1)
            py = y - half + 2 * half * j / (steps - 1)
            ref.add((math.floor(px), math.floor(py)))
    assert grid.listen(x, y) == ref
    assert len(ref) == 4 * 4  # [-1.1, 1.9] x [-4.2, -1.2] meets 4 x 4 unit zones


def test_hysteresis_keeps_a_boundary_crosser_subscribed() -> None:
    grid = ZoneGrid(size_m=2.0, range_m=2.0, margin_m=0.25, hysteresis_m=0.5)
    current: set[tuple[int, int]] = set()
    changes = 0
    for k in range(200):
        x = 2.24 + 0.02 * math.sin(k)  # zig-zags across the edge where a zone enters listening
        ch = update_zones(grid, current, x, 0.0)
        current |= ch.add
        current -= ch.remove
        changes += len(ch.remove)
        assert grid.listen(x, 0.0) <= current
    assert changes == 0
    # Far away, the old zones go.
    ch = update_zones(grid, current, 40.0, 0.0)
    assert ch.remove == frozenset(current)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan])
def test_grid_validates(bad: float) -> None:
    with pytest.raises(InvalidParameter):
        ZoneGrid(size_m=bad, range_m=1.0)
    with pytest.raises(InvalidParameter):
        ZoneGrid(size_m=1.0, range_m=bad)
    with pytest.raises(InvalidParameter):
        ZoneGrid(size_m=1.0, range_m=1.0).zone_of(math.nan, 0.0)


def test_zone_keys_round_trip_and_reject_garbage() -> None:
    key = keys.zone_plan("team", (-3, 12), 7)
    assert key == "zform/team/zone/-3/12/7"
    assert keys.parse_robot_id(key) == 7
    assert keys.parse_zone(key) == (-3, 12)
    assert keys.zone_plans("team", (0, -1)) == "zform/team/zone/0/-1/*"
    for bad in (
        "zform/team/zone/-0/1/7",
        "zform/team/zone/01/1/7",
        "zform/team/zone/x/1/7",
        "zform/team/zone/1/1/-7",
        "zform/team/zone/1/7",
        f"zform/team/zone/{2**31}/0/7",
    ):
        with pytest.raises(InvalidMessage):
            keys.parse_robot_id(bad)
    with pytest.raises(InvalidParameter):
        keys.zone_plan("team", (1, True), 1)  # type: ignore[arg-type]
    with pytest.raises(InvalidParameter):
        keys.zone_plan("team", (1,), 1)  # type: ignore[arg-type]


SPREAD_LINE = """
name = "spread-line"
robots = 6
duration_s = 5.0
leader = "virtual"
initial_assignment = "ordered"
[trajectory]
kind = "hover"
waypoints = [[0.0, 0.0, 1.5, 0.0]]
[formation]
range_m = 1.5
[[formation.shapes]]
shape = "line"
params = { spacing = 1.5 }
"""


@pytest.mark.slow
def test_scoped_team_hears_fewer_plans_and_flies_the_same(tmp_path: Path) -> None:
    """A 7.5 m line with h = 1.5 m: the end robots cannot hear each other in the scoped design,
    and the flight is as good as the flat one."""
    from zform.runtime.launcher import Launcher
    from zform.scenario_file import load_scenario

    path = tmp_path / "spread-line.toml"
    path.write_text(SPREAD_LINE)
    sc = load_scenario(str(path))
    docs = {}
    for scoped in (False, True):
        launcher = Launcher(
            str(path),
            sc,
            agents=6,
            clock="lockstep",
            actions=[],
            scoped=scoped,
            workdir=tmp_path / ("scoped" if scoped else "flat"),
            timeout_s=150.0,
        )
        docs[scoped] = launcher.run()
        assert all(p.poll() is not None for p in launcher.procs.values())
    received = {
        s: {a.robot_id: a.received.plan for a in team_runtime(d).agents} for s, d in docs.items()
    }
    for s, d in docs.items():
        assert d["summary"]["collisions"] == 0, s
        assert d["summary"]["converged"] == 1, s
        assert len(received[s]) == 6
    # Flat: everyone hears all five others (and the virtual leader). Scoped: the robots at the
    # ends hear at most the zones within 1.65 m (zones of 1.5 m): far fewer.
    for rid in (1, 6):
        assert received[True][rid] < 0.75 * received[False][rid], received
    assert all(received[True][r] <= received[False][r] for r in received[True]), received


def test_injected_faults_hit_zone_plans_like_flat_plans() -> None:
    from zform.runtime.messages import DropCounter
    from zform.runtime.transport import FaultConfig, FaultInjector

    inj = FaultInjector(FaultConfig(loss=0.5, seed=1), DropCounter())
    assert inj.affects(keys.zone_plan("team", (2, -1), 3))
    assert inj.affects(keys.plan("team", 3))
    assert not inj.affects(keys.mocap("team", 3))
