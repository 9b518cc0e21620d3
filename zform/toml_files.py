"""What the pydantic models of zform's TOML files share (docs/contributing.md §4).

The scenario file (:mod:`zform.scenario_file`) and the vehicle file
(:mod:`zform.vehicle.params_file`) are pydantic models: strict about types (a number is a TOML
integer or float, never a string or a boolean), refusing unknown fields, and converting into
the frozen dataclasses the rest of zform uses. Here is what both use: :class:`FileModel`; the
field metadata :class:`Range`, :class:`Items` and :class:`Either`, whose errors say what they
accept in plain words; :func:`refuse`, for the checks across fields; reading a TOML file; and
:func:`validate`, which raises every mistake pydantic finds as one
:class:`zform.errors.InvalidScenario`, a :class:`zform.errors.FieldError` each.

This module and the two file models are the only ones that import pydantic
(tests/test_layering.py).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from typing import Any, NamedTuple, TypeVar, get_args

from pydantic import (
    BaseModel,
    ConfigDict,
    GetCoreSchemaHandler,
    GetJsonSchemaHandler,
    ValidationError,
)
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, InitErrorDetails, PydanticCustomError, core_schema

from zform.errors import FieldError, InvalidScenario

Model = TypeVar("Model", bound=BaseModel)

# The error type of zform's own checks; its context holds the phrase of what is accepted.
_ACCEPTED = "accepted"
# The error type of a field that names a file with mistakes; its context holds them.
_OTHER_FILE = "other_file"

#: What a field accepts, by the type of pydantic's error (the others carry their own phrase).
_PHRASES = {
    "missing": "a value (the field is required)",
    "model_type": "a table",
    "dict_type": "a table",
    "string_type": "a string",
    "bool_type": "true or false",
}


class FileModel(BaseModel):
    """A table of a zform TOML file: unknown fields refused, values frozen, and each field's
    JSON Schema title the field's name in the file."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, field_title_generator=lambda name, _: name
    )


def not_null(schema: dict[str, Any]) -> None:
    """``json_schema_extra`` of an optional field (``X | None = None``, absent by default):
    TOML has no null, so the schema shows ``X`` alone, with no default."""
    schema.pop("default", None)
    kept = [s for s in schema.pop("anyOf", ()) if s != {"type": "null"}]
    schema.update(*kept)


def accepted(phrase: str) -> PydanticCustomError:
    """The error of a value that is not ``phrase`` (what the field accepts, plain words)."""
    return PydanticCustomError(_ACCEPTED, "{accepted}", {"accepted": phrase})


@dataclass(frozen=True)
class Range:
    """Metadata of a number field: finite, in [lo, hi] (an open end with ``open_lo`` or
    ``open_hi``). An ``int`` field takes a TOML integer; a ``float`` field an integer or a
    float, read as a float. Booleans and strings are refused with the same phrase."""

    lo: float
    hi: float
    open_lo: bool = False
    open_hi: bool = False

    def describe(self, *, integer: bool = False) -> str:
        """What the field accepts: ``a number in [0.5, 3600]``."""
        left, right = "(" if self.open_lo else "[", ")" if self.open_hi else "]"
        kind = "an integer" if integer else "a number"
        return f"{kind} in {left}{self.lo:g}, {self.hi:g}{right}"

    def holds(self, value: float) -> bool:
        """Whether the finite ``value`` lies in the range."""
        above = value > self.lo if self.open_lo else value >= self.lo
        below = value < self.hi if self.open_hi else value <= self.hi
        return above and below

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        integer = source is int
        phrase = self.describe(integer=integer)

        def check(value: Any) -> Any:
            number = isinstance(value, int) if integer else isinstance(value, int | float)
            if isinstance(value, bool) or not number:
                raise accepted(phrase)
            if not (math.isfinite(value) and self.holds(value)):
                raise accepted(phrase)
            return value if integer else float(value)

        return core_schema.no_info_plain_validator_function(
            check, json_schema_input_schema=self._shown(integer=integer)
        )

    def _shown(self, *, integer: bool) -> CoreSchema:
        """The field as its JSON Schema shows it: a number (or an integer) with the bounds."""
        ge, gt = (None, self.lo) if self.open_lo else (self.lo, None)
        le, lt = (None, self.hi) if self.open_hi else (self.hi, None)
        if integer:
            ints = [None if v is None else int(v) for v in (ge, gt, le, lt)]
            return core_schema.int_schema(ge=ints[0], gt=ints[1], le=ints[2], lt=ints[3])
        return core_schema.float_schema(ge=ge, gt=gt, le=le, lt=lt)


@dataclass(frozen=True)
class Items:
    """Metadata of a list field (a TOML array) of ``least`` to ``most`` items (``None``: no
    upper limit), each checked by its own type; ``what`` names them in the error."""

    least: int
    most: int | None
    what: str

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        phrase = f"a list of {self.what}"

        def check(value: Any) -> Any:
            if not isinstance(value, list | tuple):
                raise accepted(phrase)
            if len(value) < self.least or (self.most is not None and len(value) > self.most):
                raise accepted(phrase)
            return value

        return core_schema.no_info_before_validator_function(check, handler(source))

    def __get_pydantic_json_schema__(
        self, schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        found = handler(schema)
        found["minItems"] = self.least
        if self.most is not None:
            found["maxItems"] = self.most
        return found


@dataclass(frozen=True)
class Either:
    """Metadata of a union field: one error saying what is ``accepted`` where pydantic
    would give one error per alternative."""

    accepted: str

    def __get_pydantic_core_schema__(
        self, source: Any, handler: GetCoreSchemaHandler
    ) -> CoreSchema:
        def check(value: Any, inner: Callable[[Any], Any]) -> Any:
            try:
                return inner(value)
            except ValidationError:
                raise accepted(self.accepted) from None

        return core_schema.no_info_wrap_validator_function(check, handler(source))


class Problem(NamedTuple):
    """A mistake found by a check across fields: where, relative to the table that checks
    (``("shapes", 2, "start_s")``), what is accepted, and the value found."""

    at: tuple[str | int, ...]
    accepted: str
    got: object = None


def refuse(table: str, problems: Iterable[Problem]) -> None:
    """Raise each of ``problems`` at its own location (the way a validator of ``table``
    reports several mistakes at once); return when there is none."""
    details = [InitErrorDetails(type=accepted(p.accepted), loc=p.at, input=p.got) for p in problems]
    if details:
        raise ValidationError.from_exception_data(table, details)


def in_vehicle_file(error: InvalidScenario, scenario: str) -> PydanticCustomError:
    """The error of a field that names a vehicle file with mistakes: they are reported as
    they are, each naming the vehicle file, and saying that ``scenario`` names it."""
    errors = tuple(
        FieldError(e.path, e.field, f"{e.allowed}, in the vehicle file {scenario} names", e.got)
        for e in error.errors
    )
    return PydanticCustomError(_OTHER_FILE, "mistakes in the file it names", {"errors": errors})


def read_toml(file: Traversable, name: str) -> dict[str, Any]:
    """The mapping in the TOML file ``file`` (called ``name`` in errors).

    Raises
    ------
    InvalidScenario
        field ``<file>`` if it cannot be read as UTF-8, ``<toml>`` if it is not TOML.
    """
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidScenario(name, "<file>", "a readable UTF-8 TOML file", str(exc)) from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidScenario(name, "<toml>", "valid TOML syntax", str(exc)) from exc


def schema_of(model: type[BaseModel]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of the file ``model`` describes."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **model.model_json_schema()}


def validate(
    model: type[Model], data: object, path: str | None, context: dict[str, Any] | None = None
) -> Model:
    """``data`` validated as ``model`` (``context`` goes to its validators).

    Raises
    ------
    InvalidScenario
        with every mistake, each naming ``path`` (or the file it is in), its dotted field and
        what the field accepts.
    """
    try:
        return model.model_validate(data, context=context)
    except ValidationError as exc:
        raise InvalidScenario.of(tuple(_field_errors(exc, path, model))) from exc


def _field_errors(
    exc: ValidationError, path: str | None, model: type[BaseModel]
) -> Iterator[FieldError]:
    for error in exc.errors(include_url=False):
        kind, loc = error["type"], error["loc"]
        ctx = error.get("ctx", {})
        if kind == _OTHER_FILE:
            yield from ctx["errors"]
            continue
        if kind == "extra_forbidden":
            known = ", ".join(sorted(_table_at(model, loc[:-1]).model_fields))
            yield FieldError(path, _dotted(loc), f"one of the known fields ({known})")
            continue
        if kind == _ACCEPTED:
            phrase = ctx["accepted"]
        elif kind == "literal_error":
            phrase = "one of " + ctx["expected"]
        else:
            phrase = _PHRASES.get(kind, error["msg"])
        yield FieldError(path, _dotted(loc), phrase, None if kind == "missing" else error["input"])


def _dotted(loc: tuple[str | int, ...]) -> str:
    """The dotted field of a pydantic location: ``("formation", "shapes", 1, "params",
    "spacing")`` is ``formation.shapes[1].params.spacing``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}" if out else part
    return out


def _table_at(model: type[BaseModel], loc: tuple[str | int, ...]) -> type[BaseModel]:
    """The model of the table at ``loc`` (list indices skipped: the items share a model)."""
    table = model
    for part in loc:
        if isinstance(part, str):
            table = _model_in(table.model_fields[part].annotation)
    return table


def _model_in(annotation: Any) -> type[BaseModel]:
    """The model a field's annotation holds: itself, or inside an optional or a list."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        try:
            return _model_in(arg)
        except LookupError:
            continue
    raise LookupError(annotation)
