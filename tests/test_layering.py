"""The numerical core imports no adapter library: checked in a fresh interpreter.

The planner, trajectories, shapes, assignment and the team and vehicle logic import no
transport, message encoding, CLI, plotting or file validation library (zenoh, msgpack,
typer, matplotlib, pydantic), so that the same core runs in the simulator, in the processes
and under any other adapter. The file loaders alone import pydantic.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ADAPTERS = ["zenoh", "typer", "matplotlib", "msgpack", "pydantic", "foxglove"]
# The modules that validate the scenario and vehicle files: the only ones that may import
# pydantic (docs/contributing.md §4). The rest of the core never loads them, nor it.
FILE_LOADERS = {
    "pydantic": ("zform.toml_files", "zform.scenario_file", "zform.vehicle.params_file"),
}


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
    # Every module of the core and team layers (LAYERS below) but the file loaders, each
    # imported; then the loaders, which bring pydantic and no other adapter.
    loaders = [m for modules in FILE_LOADERS.values() for m in modules]
    core = [
        name
        for name in map(_module_name, _modules())
        if (rank := _layer(name)) is not None
        and LAYERS[rank][0] in ("core", "team")
        and name not in loaders
    ]
    assert "zform.planner" in core and "zform.team.agent_core" in core
    assert _loaded_after(core, ADAPTERS) == []
    assert _loaded_after(loaders, ADAPTERS) == list(FILE_LOADERS)


def test_only_the_recording_sink_and_layout_import_the_foxglove_sdk() -> None:
    found = {
        _module_name(path)
        for path in _modules()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if (isinstance(node, ast.Import) and any(a.name.startswith("foxglove") for a in node.names))
        or (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("foxglove"))
    }
    assert found == {"zform.recording.sink", "zform.recording.layout"}
    # The simulator and the runtime load it only where a recording runs.
    assert _loaded_after(["zform.sim.simulator", "zform.runtime.agent_process"], ["foxglove"]) == []


def test_only_the_file_loaders_import_pydantic() -> None:
    # At module level or inside a function, anywhere in zform.
    found = {
        _module_name(path)
        for path in _modules()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if (isinstance(node, ast.Import) and any(a.name.startswith("pydantic") for a in node.names))
        or (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pydantic"))
    }
    assert found == set(FILE_LOADERS["pydantic"])


# ----------------------------------------------------------------------- layer contracts
# Lowest first. A module may import its own layer and the layers below it, never above;
# the simulator and the runtime are two adapters of the same team logic and do not import
# each other; the API drives the simulator and does not import the runtime; the tooling
# (benchmarks, fuzzer, floor, cross-checks) sits above them and only the CLI imports it.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    (
        "core",
        (
            "zform.errors",
            "zform.polynomials",
            "zform.planner",
            "zform.trajectory",
            "zform.shapes",
            "zform.confidence",
            "zform.assignment",
            "zform.consensus",
            "zform.network",
            "zform.scenario",
            "zform.toml_files",
            "zform.scenario_file",
            "zform.csv_files",
            "zform.vehicle",
            "zform.control",
            "zform.kernels",
        ),
    ),
    ("team", ("zform.team",)),
    ("records", ("zform.records",)),
    ("recording", ("zform.recording",)),
    ("sim", ("zform.sim",)),
    ("runtime", ("zform.runtime",)),
    # The Python API (zform.simulate) drives the simulator; the processes never load it.
    ("api", ("zform.api",)),
    ("tooling", ("zform.tooling",)),
    ("cli", ("zform.cli", "zform.__main__")),
]
PEERS = {("sim", "runtime"), ("runtime", "sim"), ("api", "runtime")}
ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> int | None:
    for rank, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    return None


def _imports(path: Path) -> set[str]:
    """Every zform module ``path`` imports, at module level or inside a function."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return {m for m in found if m == "zform" or m.startswith("zform.")}


def _modules() -> list[Path]:
    return sorted((ROOT / "zform").rglob("*.py"))


def test_every_module_belongs_to_a_layer() -> None:
    unplaced = [_module_name(p) for p in _modules() if _layer(_module_name(p)) is None]
    assert unplaced in ([], ["zform"]), unplaced


def test_no_module_imports_a_layer_above_its_own() -> None:
    wrong = []
    for path in _modules():
        name = _module_name(path)
        rank = _layer(name)
        if rank is None:
            continue
        for target in _imports(path):
            other = _layer(target)
            if other is None:
                continue
            pair = (LAYERS[rank][0], LAYERS[other][0])
            if other > rank or pair in PEERS:
                wrong.append(f"{name} ({pair[0]}) imports {target} ({pair[1]})")
    assert not wrong, "\n".join(sorted(set(wrong)))


def test_the_contract_check_sees_a_wrong_way_import(tmp_path: Path) -> None:
    # The checker itself: a core module importing the runtime inside a function is caught.
    sample = tmp_path / "sample.py"
    sample.write_text("def f():\n    from zform.runtime.transport import Transport\n")
    assert "zform.runtime.transport" in _imports(sample)
    runtime = [name for name, _ in LAYERS].index("runtime")
    assert _layer("zform.runtime.transport") == runtime and _layer("zform.planner") == 0


# Written into each child's sitecustomize: on exit, the zform modules it had loaded.
_DUMP_MODULES = """
import atexit, json, os, sys

def _dump():
    names = sorted(m for m in sys.modules if m == "zform" or m.startswith("zform."))
    role = next((a for a in sys.argv[1:] if a in ("world", "agent")), None)
    if role is not None:
        path = os.path.join(os.environ["LAYERING_TEST_MODULES_DIR"], f"{role}-{os.getpid()}.json")
        with open(path, "w") as fh:
            json.dump(names, fh)

atexit.register(_dump)
"""


@pytest.mark.slow
def test_a_real_agent_and_world_load_no_tooling(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A short lockstep flight of Study 1, the world and four agents as processes started by
    # the launcher; each lists the zform modules it had loaded when it ended.
    from short_scenarios import short_study1
    from testkit import run_launcher

    from zform.runtime.launcher import Launcher
    from zform.scenario_file import load_scenario

    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(_DUMP_MODULES)
    dumps = tmp_path / "modules"
    dumps.mkdir()
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(hook), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("LAYERING_TEST_MODULES_DIR", str(dumps))
    path = tmp_path / "scenario.toml"
    path.write_text(short_study1("layering", duration_s=2.0, change_at_s=0.5, change_for_s=1.5))
    sc = load_scenario(str(path))
    launcher = Launcher(
        str(path),
        sc,
        agents=sc.robots,
        clock="lockstep",
        actions=[],
        workdir=tmp_path / "run",
        timeout_s=120.0,
    )
    doc, _ = run_launcher(launcher)
    assert doc.get("summary"), f"no report; logs in {tmp_path / 'run'}"
    loaded = {p.name: json.loads(p.read_text()) for p in dumps.glob("*.json")}
    assert sum(n.startswith("world-") for n in loaded) == 1
    assert sum(n.startswith("agent-") for n in loaded) == sc.robots
    for name, modules in loaded.items():
        assert "zform.runtime.agent_process" in modules or "zform.runtime.world_process" in modules
        tooling = [m for m in modules if m.startswith("zform.tooling")]
        assert not tooling, f"{name} loaded {tooling}"


def _edges() -> dict[str, set[str]]:
    """Module -> the zform modules it imports (a ``from P import m`` of a submodule counts as
    importing ``P.m``, not the package ``P``)."""
    names = {_module_name(p): p for p in _modules()}
    graph: dict[str, set[str]] = {}
    for name, path in names.items():
        targets = set()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names if a.name in names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names} & names.keys()
                targets.update(subs or ({node.module} & names.keys()))
        graph[name] = targets - {name}
    return graph


def test_no_import_cycle() -> None:
    # Any path back to where it started, through imports at module level or in functions.
    graph = _edges()
    cycles = []
    for start in graph:
        stack = [(start, [start])]
        seen = set()
        while stack:
            node, path = stack.pop()
            for nxt in graph[node]:
                if nxt == start:
                    cycles.append(" -> ".join([*path, start]))
                elif nxt not in seen:
                    seen.add(nxt)
                    stack.append((nxt, [*path, nxt]))
    assert not cycles, "\n".join(sorted(cycles))
