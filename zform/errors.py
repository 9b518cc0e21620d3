"""The exceptions zform raises; catch :class:`ZformError` to catch them all."""

from __future__ import annotations


class ZformError(Exception):
    """Base class of every error zform raises on purpose."""


class InvalidParameter(ZformError, ValueError):
    """A numerical parameter is out of its allowed range (names the parameter)."""


class InvalidShape(ZformError, ValueError):
    """Shape vectors violate the properties (3) of the paper (names the pair)."""


class InfeasiblePlan(ZformError):
    """The constrained follower QP has no solution; the caller falls back to a safe plan."""


class InvalidScenario(ZformError, ValueError):
    """A scenario or vehicle file is malformed.

    Attributes
    ----------
    path : the file, or ``None`` for an in-memory scenario
    field : dotted name of the offending field
    allowed : what the field accepts
    """

    def __init__(self, path: str | None, field: str, allowed: str, got: object = None) -> None:
        self.path = path
        self.field = field
        self.allowed = allowed
        self.got = got
        where = path if path is not None else "<scenario>"
        detail = f" (got {got!r})" if got is not None else ""
        super().__init__(f"{where}: field '{field}': expected {allowed}{detail}")

    def __reduce__(self) -> tuple[type[InvalidScenario], tuple[object, ...]]:
        # Raised in a simulator worker process, it must cross the process pool intact.
        return (type(self), (self.path, self.field, self.allowed, self.got))


class InvalidMessage(ZformError, ValueError):
    """A received message failed validation; ``reason`` is the counter it is dropped under."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class TransportError(ZformError):
    """The Zenoh session could not be opened or used."""


class InvalidReport(ZformError, ValueError):
    """A run report does not follow its schema (zform.records.parse_report); names the
    field."""
