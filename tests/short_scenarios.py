"""Short scenario files shared by the integration tests (not a test module).

The multi-process tests fly Study 1 shortened to a few seconds: one square -> line change,
virtual leader, h = Δ. Each test picks the length and timing it needs.
"""

from __future__ import annotations

from pathlib import Path


def short_study1(
    name: str,
    *,
    duration_s: float,
    change_at_s: float = 1.0,
    change_for_s: float = 4.0,
    assignment: str = "random",
) -> str:
    """TOML of 4 robots: 1 m square, then a 1 m line from ``change_at_s`` for ``change_for_s``."""
    return f"""
name = "{name}"
robots = 4
duration_s = {duration_s}
leader = "virtual"
initial_assignment = "{assignment}"
[trajectory]
kind = "hover"
waypoints = [[0.0, 0.0, 1.5, 0.0]]
[formation]
range_m = "delta"
[[formation.shapes]]
shape = "square"
params = {{ edge = 1.0 }}
[[formation.shapes]]
shape = "line"
params = {{ spacing = 1.0 }}
start_s = {change_at_s}
duration_s = {change_for_s}
"""


def write_scenario(folder: Path, text: str, name: str = "scenario.toml") -> Path:
    """Write ``text`` as ``folder/name`` and return the path."""
    path = folder / name
    path.write_text(text)
    return path
