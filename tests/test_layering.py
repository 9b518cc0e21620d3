"""The numerical core imports no adapter library: checked in a fresh interpreter.

The planner, trajectories, shapes, assignment and the team and vehicle logic import no
transport, message encoding, CLI or plotting library (zenoh, msgpack, typer, matplotlib),
so that the same core runs in the simulator, in the processes and under any other adapter.
"""

from __future__ import annotations

import json
import subprocess
import sys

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
