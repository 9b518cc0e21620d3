"""Run reports: the JSON document and the human summary table.

The JSON layout is a contract (an external check reads it):
``{"scenario", "trials": [...], "summary": {...}}`` with the per-trial fields of
:class:`zform.sim.simulator.TrialResult` and the summary fields of
:class:`zform.sim.simulator.RunSummary`; multi-process runs add a ``runtime`` object.
Reports are written atomically (temporary file, fsync, rename) so a reader never sees half
a file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from rich.console import Console
from rich.table import Table

from zform.sim.simulator import RunSummary, TrialResult


def report_document(
    scenario: str,
    results: list[TrialResult],
    summary: RunSummary,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "scenario": scenario,
        "trials": [r.to_json() for r in results],
        "summary": summary.to_json(),
    }
    if extra:
        doc.update(extra)
    return doc


def _write_atomic(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Run ``write`` on a temporary file beside ``path``, fsync it, then rename it over
    ``path``: a reader (or a crash at any instant) sees the old or the new complete file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a report is meant to be read by others
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` so that ``path`` always holds either the old or the new complete file."""
    data = text.encode()

    def write(fh: BinaryIO) -> None:
        fh.write(data)

    _write_atomic(path, write)


def write_npz_atomic(path: str | Path, arrays: dict[str, Any]) -> None:
    """Write numpy arrays as a compressed ``.npz``, atomically (see :func:`write_text_atomic`)."""
    import numpy as np

    _write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))


def write_json_atomic(path: str | Path, document: dict[str, Any]) -> None:
    """Write a JSON document atomically (see :func:`write_text_atomic`).

    Strict JSON: a number that is not finite (a minimum over no sample, a figure that could
    not be measured) is written as ``null``, since NaN and Infinity are not JSON and other
    readers (jq, browsers, most JSON libraries) refuse the whole file.
    """
    write_text_atomic(path, json_text(document) + "\n")


def json_text(document: Any) -> str:
    """Strict, indented JSON of a report document (see :func:`write_json_atomic`)."""
    return json.dumps(json_ready(document), indent=2, allow_nan=False)


def json_ready(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python values and non-finite floats as None."""
    import numpy as np

    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, int | str):
        return obj
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _seconds(summary: RunSummary) -> str:
    times = summary.median_time_to_shape_s
    if not times:
        return "no shape change"
    return ", ".join("not reached" if v is None else f"{v:.2f} s" for v in times)


def print_summary(scenario: str, summary: RunSummary, console: Console | None = None) -> None:
    """The human summary table at the end of a run."""
    console = console or Console()
    table = Table(title=f"zform — {scenario}", show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    verdict = "PASS" if summary.collisions == 0 and summary.converged == summary.trials else "FAIL"
    rows = [
        ("trials", f"{summary.trials}"),
        ("collisions (contact < physical diameter)", f"{summary.collisions}"),
        ("near misses (inside d_r sphere or downwash ellipsoid)", f"{summary.near_misses}"),
        ("minimum separation", _metres(summary.min_separation_m)),
        ("converged: every shape reached in its window", f"{summary.converged}/{summary.trials}"),
        ("median time to each shape after its change starts", _seconds(summary)),
        ("max final shape error", _metres(summary.max_final_shape_error_m)),
        ("RMS shape error", _metres(summary.rms_shape_error_m)),
        ("max tracking error of g(t)", _metres(summary.max_tracking_error_m)),
        ("max swaps in a trial", f"{summary.max_swaps}"),
        ("separation layer: plans changed", f"{summary.safety_interventions}"),
        ("wall time", f"{summary.wall_s:.1f} s"),
        ("verdict", verdict),
    ]
    for k, v in rows:
        table.add_row(k, v)
    console.print(table)


def print_up_summary(doc: dict[str, Any], console: Console | None = None) -> None:
    """Summary of a multi-process run: the simulator's table plus the runtime figures."""
    console = console or Console()
    s = doc.get("summary")
    if not s:
        console.print("[bold red]no report: the world did not finish[/]")
        return
    print_summary(doc.get("scenario", "?"), RunSummary(**s), console)
    rt = doc.get("runtime", {})
    table = Table(title="runtime", show_header=True, header_style="bold")
    table.add_column("item")
    table.add_column("value", justify="right")
    table.add_row("clock", str(rt.get("clock")))
    table.add_row("pids", ", ".join(f"{k}={v}" for k, v in rt.get("pids", {}).items()))
    table.add_row("deadline misses", str(rt.get("deadline_misses")))
    lat = rt.get("latency_us", {})
    if lat:
        table.add_row(
            "pose-to-command latency p50 / p99 (worst agent)",
            f"{lat.get('p50_max', 0):.0f} / {lat.get('p99_max', 0):.0f} µs",
        )
    rtt = rt.get("world", {}).get("round_trip_us") or {}
    if rtt.get("samples"):
        table.add_row(
            "pose-to-command round trip at the world p50 / p99, late",
            f"{rtt['p50']:.0f} / {rtt['p99']:.0f} µs, {rtt['late']} of {rtt['samples']}",
        )
    msgs = rt.get("messages", {})
    table.add_row("messages sent", json.dumps(msgs.get("sent", {})))
    table.add_row("messages received", json.dumps(msgs.get("received", {})))
    # Gaps in the senders' sequence numbers: sent, never reached a receiver's planner.
    table.add_row("messages missed", json.dumps(msgs.get("missed", {})))
    table.add_row("messages dropped", json.dumps(msgs.get("dropped", {})))
    for f in rt.get("failovers", []):
        table.add_row(
            f"failover of robot {f['dead_id']}",
            f"new leader {f.get('new_leader_id')}, detected {_ms(f.get('detected_after_ms'))}, "
            f"new plan {_ms(f.get('new_plan_after_ms'))}",
        )
    console.print(table)


def _metres(v: float | None) -> str:
    """A length, or "-" where it could not be measured (null in a report read back)."""
    return "-" if v is None or not math.isfinite(v) else f"{v:.3f} m"


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f} ms"
