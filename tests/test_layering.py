"""The layers import only what they use: checked in a fresh interpreter each time.

The numerical core (planner, trajectories, shapes, assignment, the team and vehicle logic)
imports no transport, CLI or plotting library. An agent process does not load numba: the
compiled kernel is the world's physics, and loading numba costs an agent about 60 MB of
memory and a third of a second of CPU at start, times N robots on one machine.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

CORE = [
    "zform.polynomials",
    "zform.planner",
    "zform.trajectory",
    "zform.shapes",
    "zform.confidence",
    "zform.assignment",
    "zform.consensus",
    "zform.scenario",
    "zform.team.agent_core",
    "zform.team.world_core",
    "zform.team.config",
    "zform.vehicle.quadrotor",
    "zform.control.se3",
    "zform.control.estimator",
]
ADAPTERS = ["zenoh", "typer", "matplotlib", "msgpack"]


def _loaded_after(modules: list[str], watch: list[str]) -> list[str]:
    code = (
        "import importlib, json, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"print(json.dumps([w for w in {watch!r} if w in sys.modules]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return list(json.loads(out.stdout))


def test_the_numerical_core_imports_no_adapter_library() -> None:
    assert _loaded_after(CORE, ADAPTERS) == []


@pytest.mark.parametrize("entry", ["zform.runtime.agent_process", "zform.cli.main"])
def test_an_agent_does_not_load_the_compiled_physics(entry: str) -> None:
    assert _loaded_after([entry], ["numba", "matplotlib"]) == []


def test_the_world_does_load_it() -> None:
    """The probe can see numba when it is there (the test above is not vacuous)."""
    assert _loaded_after(["zform.runtime.world_process"], ["numba"]) == ["numba"]
