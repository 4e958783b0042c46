"""Errors of the daemon's engine, each carrying the API's error keyword and HTTP status.

The API turns any :class:`EngineError` into ``{"error": {"code": ..., "message": ...}}`` with
:attr:`EngineError.status`; anything else is an internal error (500, logged, no traceback
shown to the client).
"""

from __future__ import annotations

__all__ = ["EngineError", "BadRequest", "Forbidden", "NotFound", "Conflict", "TooLarge", "Unavailable",
           "SpoolFull"]


class EngineError(Exception):
    """Base of the engine's refusals: :attr:`code` is the API keyword, :attr:`status` HTTP's."""

    code = "internal-error"
    status = 500

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class BadRequest(EngineError):
    code, status = "bad-request", 400


class Forbidden(EngineError):
    code, status = "forbidden", 403


class NotFound(EngineError):
    code, status = "not-found", 404


class Conflict(EngineError):
    """The request does not fit the object's state (release a job that is not held, ...)."""

    code, status = "conflict", 409


class TooLarge(EngineError):
    code, status = "too-large", 413


class Unavailable(EngineError):
    """Shutting down, or not accepting jobs."""

    code, status = "unavailable", 503


class SpoolFull(Unavailable):
    """The spool's filesystem is full: nothing can be accepted until space is freed (HTTP 507,
    Insufficient Storage; IPP sees it as the service unavailable)."""

    code, status = "spool-full", 507
