"""Run reports and recordings on disk: the JSON document, written atomically.

The JSON layout is a contract (an external check reads it):
``{"scenario", "trials": [...], "summary": {...}}`` with the per-trial fields of
:class:`zform.team.outcome.TrialResult` and the summary fields of
:class:`zform.team.outcome.RunSummary`; multi-process runs add a ``runtime`` object.
Reports are written atomically (temporary file, fsync, rename) so a reader never sees half
a file. The simulator's CLI, the world and the agents write through this module.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, is_dataclass, replace
from pathlib import Path
from types import UnionType
from typing import (
    Any,
    BinaryIO,
    Generic,
    TypeVar,
    Union,
    get_args,
    get_origin,
    get_type_hints,
    overload,
)

from zform.errors import InvalidReport
from zform.scenario import Scenario
from zform.team.outcome import RunSummary, TrialResult

GIT_TIMEOUT_S = 2.0
"""How long :func:`git_commit` waits for ``git`` before saying the commit is unknown."""


@dataclass(frozen=True)
class Provenance:
    """What produced a report or a recording, so that it can be reproduced and told apart.

    Attributes
    ----------
    zform_version : the installed package's version
    git_commit : the commit of the source tree zform runs from, or None (an installed wheel,
        no git); ``+dirty`` when the tree has uncommitted changes
    scenario : the scenario's name
    scenario_sha256 : hash of the scenario as flown, overrides included (``--delay``,
        ``--h``, ``--no-safety`` ...): two runs with equal hashes flew the same definitions
    seeds : the trials' seeds (one per trial)
    command : the command line of the process that wrote it
    """

    zform_version: str
    git_commit: str | None
    scenario: str
    scenario_sha256: str
    seeds: tuple[int, ...]
    command: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return as_json(self)


def scenario_hash(scenario: Scenario) -> str:
    """SHA-256 of the scenario's every field as flown (its dataclass repr, which names each
    field and value, with the file it came from left out)."""
    return hashlib.sha256(repr(replace(scenario, source=None)).encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the git checkout this package runs from, or None when it is not one."""
    here = Path(__file__).resolve().parent
    try:
        top, commit = _git(here, "rev-parse", "--show-toplevel", "HEAD").split()
        if here.parent != Path(top):  # zform/ is not at the top of that checkout: not ours
            return None
        dirty = _git(here.parent, "status", "--porcelain", "--untracked-files=no").strip()
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return commit + ("+dirty" if dirty else "")


def _git(folder: Path, *args: str) -> str:
    """What ``git -C folder args`` prints (CalledProcessError if it fails)."""
    return subprocess.run(
        ["git", "-C", str(folder), *args],
        capture_output=True,
        text=True,
        timeout=GIT_TIMEOUT_S,
        check=True,
    ).stdout


def provenance(
    scenario: Scenario, seeds: list[int] | range, command: list[str] | None = None
) -> Provenance:
    """The provenance of a run of ``scenario`` with ``seeds``, by this process."""
    from zform import __version__

    try:
        from importlib.metadata import version

        installed = version("zform")
    except Exception:  # not installed (run from a source tree)
        installed = __version__
    return Provenance(
        zform_version=installed,
        git_commit=git_commit(),
        scenario=scenario.name,
        scenario_sha256=scenario_hash(scenario),
        seeds=tuple(int(s) for s in seeds),
        command=tuple(sys.argv if command is None else command),
    )


def report_document(
    scenario: str,
    results: list[TrialResult],
    summary: RunSummary,
    extra: dict[str, Any] | None = None,
    *,
    origin: Provenance | None = None,
) -> dict[str, Any]:
    """The report: scenario, trials, summary, ``provenance`` (what produced it) when
    known, then ``extra`` (the runtime's own sections)."""
    doc: dict[str, Any] = {
        "scenario": scenario,
        "trials": [r.to_json() for r in results],
        "summary": summary.to_json(),
    }
    if origin is not None:
        doc["provenance"] = origin.to_json()
    if extra:
        doc.update(extra)
    return doc


R = TypeVar("R")


@dataclass(frozen=True)
class Report(Generic[R]):
    """A run report as read back (:func:`parse_report`): the typed parts of the document
    :func:`report_document` writes, and its ``runtime`` section as the schema it was read
    with (zform.runtime.report), None when the report has none."""

    scenario: str
    trials: tuple[TrialResult, ...]
    summary: RunSummary
    provenance: Provenance | None = None
    partial: bool | None = None
    runtime: R | None = None


_REPORT_KEYS = {"scenario", "trials", "summary", "provenance", "partial", "runtime"}


@overload
def parse_report(doc: Any) -> Report[None]: ...
@overload
def parse_report(doc: Any, runtime: type[R]) -> Report[R]: ...
def parse_report(doc: Any, runtime: type[Any] | None = None) -> Report[Any]:
    """Read a report document strictly: a missing or unknown field, or a value of the wrong
    type, raises :class:`~zform.errors.InvalidReport` naming it. Numbers that were not
    finite were written as ``null`` (strict JSON) and read back as NaN.

    ``runtime`` is the dataclass of the ``runtime`` section (zform.runtime.report, a layer
    above this one); a document with that section and no schema for it is refused.
    """
    if not isinstance(doc, dict):
        raise InvalidReport(f"report: expected an object, got {type(doc).__name__}")
    unknown = set(doc) - _REPORT_KEYS
    if unknown:
        raise InvalidReport(f"report: unknown field(s) {sorted(unknown)}")
    for key in ("scenario", "trials", "summary"):
        if key not in doc:
            raise InvalidReport(f"report: missing field {key!r}")
    if not isinstance(doc["scenario"], str):
        raise InvalidReport("report.scenario: expected a string")
    trials = _value(tuple[TrialResult, ...], doc["trials"], "report.trials")
    origin = doc.get("provenance")
    partial = doc.get("partial")
    if partial is not None and not isinstance(partial, bool):
        raise InvalidReport("report.partial: expected true or false")
    section = doc.get("runtime")
    if section is not None:
        if runtime is None:
            raise InvalidReport("report.runtime: no schema given to read it")
        section = read_as(runtime, section, "report.runtime")
    return Report(
        scenario=doc["scenario"],
        trials=trials,
        summary=read_as(RunSummary, doc["summary"], "report.summary"),
        provenance=None if origin is None else read_as(Provenance, origin, "report.provenance"),
        partial=partial,
        runtime=section,
    )


def read_as(cls: type[Any], raw: Any, where: str) -> Any:
    """``cls(**raw)`` for a dataclass ``cls``, after checking that ``raw`` has exactly its
    fields, each of the declared kind; ``where`` names ``raw`` in the error's message.

    Kinds read: int, float (null: NaN), bool, str, ``X | None``, nested dataclasses,
    ``list[X]``, ``tuple[X, ...]`` and fixed tuples (JSON lists), ``dict[str, X]``.
    """
    if not isinstance(raw, dict):
        raise InvalidReport(f"{where}: expected an object, got {type(raw).__name__}")
    hints = get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    missing = [n for n in names if n not in raw]
    unknown = sorted(set(raw) - set(names))
    if missing or unknown:
        raise InvalidReport(f"{where}: missing {missing}, unknown {unknown}")
    values = {n: _value(hints[n], raw[n], f"{where}.{n}") for n in names}
    return cls(**values)


def _value(hint: Any, value: Any, where: str) -> Any:
    """``value`` as a field of type ``hint`` (a JSON null of a float field is NaN)."""
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, UnionType) and type(None) in args:
        if value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _value(inner, value, where)
    if hint is float:
        if value is None:
            return math.nan
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InvalidReport(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise InvalidReport(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidReport(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise InvalidReport(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(hint, type) and is_dataclass(hint):
        return read_as(hint, value, where)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise InvalidReport(f"{where}: expected a list, got {value!r}")
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [args[0]] * len(value)
        elif len(args) != len(value):
            raise InvalidReport(f"{where}: expected {len(args)} items, got {len(value)}")
        else:
            items = list(args)
        out = [
            _value(h, v, f"{where}[{i}]") for i, (h, v) in enumerate(zip(items, value, strict=True))
        ]
        return out if origin is list else tuple(out)
    if origin is dict and args and args[0] is str:
        if not isinstance(value, dict):
            raise InvalidReport(f"{where}: expected an object, got {value!r}")
        return {k: _value(args[1], v, f"{where}.{k}") for k, v in value.items()}
    raise InvalidReport(f"{where}: no reader for {hint!r}")  # a schema this code cannot read


def as_json(record: Any) -> dict[str, Any]:
    """A report's dataclass (and the dataclasses in it) as a JSON-ready dict: the one way
    report sections are written, read back by :func:`read_as`."""
    document: dict[str, Any] = json_ready(asdict(record))
    return document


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
