"""Errors that carry their HTTP status, so the service maps every failure with one handler."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input, located as precisely as we can.

    Attributes:
        message: what is wrong, in words a submitter can act on.
        file: the file's name, when the problem is in a file.
        row: 1-based data row (header not counted), when known.
        column: column name, when known.
    """

    message: str
    file: str | None = None
    row: int | None = None
    column: str | None = None

    def __str__(self) -> str:
        where = [p for p in (self.file, f"row {self.row}" if self.row else None,
                             f"column {self.column!r}" if self.column else None) if p]
        return f"{', '.join(where)}: {self.message}" if where else self.message

    def to_dict(self) -> dict:
        return {"message": self.message, "file": self.file, "row": self.row, "column": self.column}


class WavebenchError(Exception):
    """Base error: a message, an HTTP status, a machine-readable code and the problems behind it."""

    status: int = 500
    code: str = "internal_error"

    def __init__(self, message: str, problems: list[Problem] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.problems = list(problems or [])

    def to_dict(self) -> dict:
        """The one JSON error shape: ``{"error": {"code", "message", "problems": [...]}}``."""
        return {"error": {"code": self.code, "message": self.message,
                          "problems": [p.to_dict() for p in self.problems]}}


class InvalidInput(WavebenchError):
    status, code = 400, "invalid_input"


class TrajectoryError(InvalidInput):
    """A trajectory file that breaks the contract; ``problems`` names file, row and column."""

    code = "invalid_trajectory"


class NotFound(WavebenchError):
    status, code = 404, "not_found"


class Unauthorized(WavebenchError):
    status, code = 401, "unauthorized"


class Forbidden(WavebenchError):
    status, code = 403, "forbidden"


class PayloadTooLarge(WavebenchError):
    status, code = 413, "payload_too_large"


class TooManyRequests(WavebenchError):
    """A client over its write rate; ``retry_after_s`` [s] says when it may write again."""

    status, code = 429, "too_many_requests"

    def __init__(self, message: str, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class Unavailable(WavebenchError):
    """Something the service depends on (the object store, the queue, the catalog) cannot be
    reached or is busy; nothing was changed and the client may retry after ``retry_after_s`` [s]."""

    status, code = 503, "unavailable"

    def __init__(self, message: str, retry_after_s: float = 5.0) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class Conflict(WavebenchError):
    status, code = 409, "conflict"
