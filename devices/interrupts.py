"""Ctrl-C for the ``devices`` and ``sim`` commands: recorded when it comes, acted on at waits.

Python's own SIGINT handler raises ``KeyboardInterrupt`` wherever the main thread happens to
be: inside a C extension's module initialisation (OpenImageIO's nanobind then aborts the
process, exit -6), inside a finalizer (CPython drops it, "Exception ignored in ... __del__",
and the command went on connecting), or halfway through the driver's bookkeeping.
:func:`install` replaces it by a handler that only records the interrupt and runs the
callbacks registered with :func:`on_interrupt` (the simulator's stop). :func:`check` raises
:class:`Interrupted`, a ``KeyboardInterrupt``, in the main thread once one was recorded; the
link and the driver call it at each of their waits (which all look up at least every few
tenths of a second), so an interrupt at any moment ends the wait it lands in or the next one,
and the driver's give-up path aborts the job on the printer (waits inside :func:`held`, as
that path's are, do not raise again).

A program that never calls :func:`install` (the daemon, a library user) records nothing:
:func:`check` is then one flag test, and its threads are never interrupted by it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["Interrupted", "install", "check", "requested", "held", "on_interrupt"]


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, raised by :func:`check` at a wait of the main thread."""


_requested = threading.Event()
_callbacks: list[Callable[[], None]] = []
_held = threading.local()


def _record(signum: int, frame: object) -> None:
    _requested.set()
    for callback in list(_callbacks):
        callback()


def install() -> None:
    """Record SIGINT from now on instead of raising ``KeyboardInterrupt`` (main thread only)."""
    signal.signal(signal.SIGINT, _record)


def on_interrupt(callback: Callable[[], None]) -> None:
    """Also call ``callback()`` (in the main thread, from the signal handler) at each SIGINT.

    It must not block; it runs between two bytecodes of whatever the main thread was doing.
    """
    _callbacks.append(callback)


def requested() -> bool:
    """Whether a SIGINT was recorded since :func:`install`."""
    return _requested.is_set()


def check() -> None:
    """Raise :class:`Interrupted` if a SIGINT was recorded and this is the main thread,
    outside :func:`held`."""
    if _requested.is_set() and threading.current_thread() is threading.main_thread() \
            and not getattr(_held, "depth", 0):
        raise Interrupted()


@contextmanager
def held() -> Iterator[None]:
    """Inside, :func:`check` does not raise: for bounded clean-up that must finish (telling the
    printer to abort the job) after an interrupt was already raised."""
    _held.depth = getattr(_held, "depth", 0) + 1
    try:
        yield
    finally:
        _held.depth -= 1
