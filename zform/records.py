"""Run reports and recordings on disk: the JSON document, written atomically.

The JSON layout is a contract (an external check reads it):
``{"scenario", "trials": [...], "summary": {...}}`` with the per-trial fields of
:class:`zform.team.outcome.TrialResult` and the summary fields of
:class:`zform.team.outcome.RunSummary`; multi-process runs add a ``runtime`` object.
Reports are written atomically (temporary file, fsync, rename) so a reader never sees half
a file. The simulator's CLI, the world and the agents write through this module.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from zform.team.outcome import RunSummary, TrialResult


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
