"""What the fronts ask of the engine: :class:`PrintService`, the engine's interface to the outside.

The fronts (the local HTTP API, the IPP front, ``printerd.fronts``) are typed against this
Protocol, not against :class:`~printerd.daemon.engine.Engine`: they see the operations of
``docs/api.md`` and nothing of the engine's threads. :class:`~printerd.daemon.engine.Engine`
is the implementation; each method is quick and safe from any thread (the fronts call them
through ``asyncio.to_thread``) and raises the errors of :mod:`printerd.daemon.errors`.
Jobs and printers are the API's Job and Printer objects (dicts, ``docs/api.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from .config import Config

__all__ = ["PrintService"]


class PrintService(Protocol):
    """The engine as the fronts see it (see the module docstring)."""

    #: The config now (a SIGHUP reload replaces it; read it at each request).
    config: Config

    # --- jobs -------------------------------------------------------------------------------

    def submit(self, document: bytes, *, printer: str | None = None, title: str = "", hold: bool = False,
               owner_uid: int, owner: str, requesting_user: str | None = None,
               origin: str = "api") -> dict[str, Any]:
        """Accept a job; its Job once the document is durable and its row committed."""

    def create(self, *, printer: str | None = None, title: str = "", owner_uid: int, owner: str,
               requesting_user: str | None = None, origin: str = "ipp") -> dict[str, Any]:
        """A job whose document comes later (IPP Create-Job): ``pending-held [job-incoming]``."""

    def add_document(self, job_id: int, document: bytes) -> dict[str, Any]:
        """The document of a job made by :meth:`create`."""

    def jobs(self, all: bool = False, printer: str | None = None) -> list[dict[str, Any]]:  # noqa: A002
        """Jobs in id order: active ones, or (``all``) the finished ones kept too."""

    def job(self, job_id: int) -> dict[str, Any]:
        """One Job (NotFound if none)."""

    def cancel(self, job_id: int) -> dict[str, Any]:
        """Cancel a job that has not finished."""

    def hold(self, job_id: int) -> dict[str, Any]:
        """pending -> pending-held."""

    def release(self, job_id: int) -> dict[str, Any]:
        """pending-held -> pending."""

    # --- printers and the daemon ------------------------------------------------------------

    def printers(self) -> list[dict[str, Any]]:
        """Every Printer."""

    def printer(self, name: str) -> dict[str, Any]:
        """One Printer (NotFound if none)."""

    def pause(self, name: str) -> dict[str, Any]:
        """Start no new job on ``name``."""

    def resume(self, name: str) -> dict[str, Any]:
        """Clear a pause and continue a stopped job."""

    def status(self) -> dict[str, Any]:
        """The daemon's status (``GET /v1/status``)."""

    def subscribe(self, callback: Callable[[dict], None]) -> Callable[[], None]:
        """Call ``callback(event)`` on every change; returns the function that unsubscribes."""
