"""The service manager's side channels: readiness notification, the watchdog, socket activation.

Three small protocols of systemd, spoken without a dependency (no ``libsystemd``, no
``python-systemd``), each a no-op when the daemon runs without a service manager:

- **Notification** (``sd_notify(3)``): newline-separated ``KEY=VALUE`` assignments in one
  datagram to the ``AF_UNIX`` socket named by ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the
  abstract namespace). :func:`notify` sends ``READY=1``, ``STATUS=...``, ``RELOADING=1``,
  ``STOPPING=1``, ``WATCHDOG=1``.
- **Watchdog** (``sd_watchdog_enabled(3)``): when the unit has ``WatchdogSec=``, the manager
  sets ``$WATCHDOG_USEC`` (and ``$WATCHDOG_PID``) and kills the service if ``WATCHDOG=1`` does
  not arrive within that interval. :class:`Watchdog` pings at half of it, from the daemon's
  event loop and only while a health check passes, so that a hung loop or a dead engine stops
  the pings and the manager restarts the service.
- **Socket activation** (``sd_listen_fds(3)``): the manager (or ``systemd-socket-activate``)
  passes listening sockets as file descriptors 3, 4, ... and says so in ``$LISTEN_FDS``,
  ``$LISTEN_PID`` and ``$LISTEN_FDNAMES``. :func:`listen_fds` returns them as
  :class:`socket.socket` objects; :func:`activated_unix_socket` picks the daemon's one.

:class:`SystemdManager` puts the three together for ``printerd serve`` (the
``ServiceManager`` of :mod:`printerd.daemon.serve`).

The variables are read from :data:`os.environ`; the notify and listen variables are removed
once used (``unset_environment``), so that the daemon's worker processes neither inherit the
sockets' descriptors nor speak for the main process (the unit also says
``NotifyAccess=main``).

References
----------
.. [systemd] sd_notify(3), sd_watchdog_enabled(3), sd_listen_fds(3), systemd.service(5),
   systemd.socket(5): https://www.freedesktop.org/software/systemd/man/; "The sd_notify
   protocol", systemd's docs/NOTIFY.md (the wire format, and that a datagram must be sent
   with the sender's credentials).
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import stat
import threading
import time
from collections.abc import Callable, Mapping, MutableMapping
from typing import NamedTuple

__all__ = [
    "LISTEN_FDS_START",
    "Notifier",
    "notify",
    "watchdog_interval",
    "Watchdog",
    "ListenFd",
    "listen_fds",
    "activated_unix_socket",
    "monotonic_usec",
    "SystemdManager",
]

log = logging.getLogger(__name__)

#: The first descriptor the manager passes (``SD_LISTEN_FDS_START``): 0-2 are stdio.
LISTEN_FDS_START = 3


# -- notification ------------------------------------------------------------------------------

def _socket_address(name: str) -> str | None:
    """``$NOTIFY_SOCKET`` as :mod:`socket` wants it: a path, or ``\\0name`` for ``@name``."""
    if name.startswith("@") and len(name) > 1:
        return "\0" + name[1:]
    if name.startswith("/"):
        return name
    return None  # "vsock:..." and other forms are not for a local daemon


def _one_line(value: str) -> str:
    """A value made safe for one assignment: a newline would start a forged assignment."""
    return value.replace("\r", " ").replace("\n", " ")


class Notifier:
    """A connection to the service manager's notification socket.

    Parameters
    ----------
    address : str, optional
        The socket, as in ``$NOTIFY_SOCKET``: an absolute path, or ``@name`` for a name in
        the abstract namespace. Default: ``$NOTIFY_SOCKET``; unset or empty means no manager
        listens, and :meth:`notify` does nothing.

    Notes
    -----
    Sending never raises: a manager that went away (``ECONNREFUSED``, ``ENOENT``) must not take
    the daemon down with it. The failure is logged once and :meth:`notify` returns ``False``.
    """

    def __init__(self, address: str | None = None) -> None:
        if address is None:
            address = os.environ.get("NOTIFY_SOCKET", "")
        self.address = address or None
        self._target = _socket_address(address) if address else None
        if address and self._target is None:
            log.warning("NOTIFY_SOCKET=%r is not a path or an @abstract name; not notifying", address)
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()  # the watchdog thread and the loop may both send
        self._warned = False

    @property
    def enabled(self) -> bool:
        """Whether a notification socket is configured (not whether anyone reads it)."""
        return self._target is not None

    def notify(self, *lines: str) -> bool:
        """Send assignments (``"READY=1"``, ``"STATUS=2 jobs queued"``) in one datagram.

        Parameters
        ----------
        *lines : str
            ``KEY=VALUE`` assignments; newlines inside a value are replaced by spaces.

        Returns
        -------
        bool
            ``True`` if the datagram was sent, ``False`` when notification is off or failed.

        Raises
        ------
        ValueError
            When an assignment has no ``=`` (a programming error, not a runtime condition).
        """
        for line in lines:
            if "=" not in line or line.startswith("="):
                raise ValueError(f"not a KEY=VALUE assignment: {line!r}")
        if self._target is None or not lines:
            return False
        payload = "\n".join(_one_line(line) for line in lines).encode("utf-8")
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.sendto(payload, self._target)
            except OSError as exc:
                if not self._warned:
                    log.warning("cannot notify the service manager at %s: %s", self.address, exc.strerror or exc)
                    self._warned = True
                return False
        return True

    def close(self) -> None:
        """Close the datagram socket (a later :meth:`notify` opens a new one)."""
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


_default: Notifier | None = None
_default_kept = False  # True once NOTIFY_SOCKET was consumed by unset_environment
_default_lock = threading.Lock()


def notify(*lines: str, unset_environment: bool = False) -> bool:
    """Send assignments to ``$NOTIFY_SOCKET``, as ``sd_notify(3)`` does; a no-op when unset.

    Parameters
    ----------
    *lines : str
        ``KEY=VALUE`` assignments, e.g. ``"READY=1"``, ``"STATUS=idle"``.
    unset_environment : bool
        Remove ``NOTIFY_SOCKET`` from :data:`os.environ` after this call, so that child
        processes do not inherit it. Later calls in this process keep using the socket.

    Returns
    -------
    bool
        Whether a datagram was sent.

    Examples
    --------
    >>> notify("READY=1", "STATUS=accepting jobs")   # doctest: +SKIP
    True
    """
    global _default, _default_kept
    with _default_lock:
        current = os.environ.get("NOTIFY_SOCKET") or None
        if current is not None and (_default is None or current != _default.address):
            if _default is not None:
                _default.close()
            _default, _default_kept = Notifier(current), False
        elif current is None and not _default_kept:
            # Unset and never consumed here: no manager. Validate the lines all the same.
            return Notifier("").notify(*lines)
        notifier = _default
        assert notifier is not None  # made above whenever NOTIFY_SOCKET is set
        if unset_environment:
            os.environ.pop("NOTIFY_SOCKET", None)
            _default_kept = True
    return notifier.notify(*lines)


# -- watchdog ----------------------------------------------------------------------------------

def watchdog_interval(environ: Mapping[str, str] | None = None, pid: int | None = None) -> float | None:
    """The watchdog's interval in seconds, as ``sd_watchdog_enabled(3)`` reads it.

    Parameters
    ----------
    environ : mapping, optional
        Where to read ``WATCHDOG_USEC`` and ``WATCHDOG_PID``; default :data:`os.environ`.
    pid : int, optional
        This process's id; default :func:`os.getpid`.

    Returns
    -------
    float or None
        Seconds within which ``WATCHDOG=1`` must arrive, or ``None`` when there is no
        watchdog: unset, not a positive integer, or ``WATCHDOG_PID`` names another process
        (the variables were inherited from a parent that is the watched one).
    """
    env = os.environ if environ is None else environ
    usec, owner = env.get("WATCHDOG_USEC"), env.get("WATCHDOG_PID")
    try:
        interval = int(usec) if usec else 0
        if owner and int(owner) != (os.getpid() if pid is None else pid):
            return None
    except ValueError:
        log.warning("WATCHDOG_USEC=%r / WATCHDOG_PID=%r are not integers; no watchdog", usec, owner)
        return None
    return interval / 1e6 if interval > 0 else None


class Watchdog:
    """Pings ``WATCHDOG=1`` at half the manager's interval while the daemon is healthy.

    Parameters
    ----------
    interval : float
        The manager's interval in seconds (:func:`watchdog_interval`); pings go out every
        ``interval / 2``, the margin ``sd_watchdog_enabled(3)`` recommends.
    healthy : callable, optional
        Called before each ping; a ping is sent only when it returns true. The daemon passes a
        check that its engine answers, so a deadlocked engine stops the pings (and is
        restarted) instead of being kept alive by a loop that still ticks.
    notifier : Notifier, optional
        Where to send; default :func:`notify` (``$NOTIFY_SOCKET``).

    Notes
    -----
    Run it with :meth:`run` as a task on the daemon's asyncio loop: a blocked loop then also
    stops the pings, which is the point of a watchdog. :meth:`start_thread` is for code
    without a loop.
    """

    def __init__(self, interval: float, *, healthy: Callable[[], bool] | None = None,
                 notifier: Notifier | None = None) -> None:
        if not interval > 0:
            raise ValueError(f"watchdog interval must be positive, got {interval!r}")
        self.interval = float(interval)
        self.period = self.interval / 2
        self.healthy = healthy
        self._send = notifier.notify if notifier is not None else notify
        self.pings = 0  #: pings sent so far
        self._stop = threading.Event()

    @classmethod
    def from_environ(cls, *, healthy: Callable[[], bool] | None = None,
                     notifier: Notifier | None = None,
                     unset_environment: bool = True) -> Watchdog | None:
        """The watchdog ``$WATCHDOG_USEC`` asks for, or ``None`` when it asks for none.

        With ``unset_environment`` (default), ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` are
        removed from :data:`os.environ` so that worker processes do not inherit them.
        """
        interval = watchdog_interval()
        if unset_environment:
            os.environ.pop("WATCHDOG_USEC", None)
            os.environ.pop("WATCHDOG_PID", None)
        return None if interval is None else cls(interval, healthy=healthy, notifier=notifier)

    def ping(self) -> bool:
        """Send one ``WATCHDOG=1`` if the health check passes; return whether it was sent."""
        try:
            ok = self.healthy is None or bool(self.healthy())
        except Exception:  # noqa: BLE001 - a failing check is an unhealthy daemon
            log.exception("watchdog health check failed")
            ok = False
        if not ok:
            log.warning("daemon unhealthy: withholding the watchdog ping")
            return False
        sent = self._send("WATCHDOG=1")
        self.pings += sent
        return sent

    async def run(self) -> None:
        """Ping every :attr:`period` seconds until cancelled (an asyncio task)."""
        while True:
            self.ping()
            await asyncio.sleep(self.period)

    def start_thread(self) -> threading.Thread:
        """Ping from a daemon thread until :meth:`stop`; returns the started thread."""
        self._stop.clear()

        def loop() -> None:
            while not self._stop.is_set():
                self.ping()
                self._stop.wait(self.period)

        thread = threading.Thread(target=loop, name="systemd-watchdog", daemon=True)
        thread.start()
        return thread

    def stop(self) -> None:
        """Stop the thread of :meth:`start_thread` (a task of :meth:`run` is cancelled instead)."""
        self._stop.set()


def monotonic_usec() -> int:
    """``CLOCK_MONOTONIC`` in microseconds, for ``MONOTONIC_USEC=`` beside ``RELOADING=1``."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000


# -- socket activation -------------------------------------------------------------------------

class ListenFd(NamedTuple):
    """One descriptor passed by the manager."""

    fd: int
    #: Its name from ``LISTEN_FDNAMES`` (``FileDescriptorName=``, default the socket unit's
    #: name), or ``"unknown"``.
    name: str
    #: The socket, or ``None`` when the descriptor is not a socket (a FIFO, a file).
    socket: socket.socket | None


def listen_fds(*, unset_environment: bool = True,
               environ: MutableMapping[str, str] | None = None) -> list[ListenFd]:
    """The descriptors passed by socket activation, as ``sd_listen_fds_with_names(3)`` does.

    Parameters
    ----------
    unset_environment : bool
        Remove ``LISTEN_FDS``, ``LISTEN_PID`` and ``LISTEN_FDNAMES`` afterwards, so that a
        child process does not take the descriptors for its own (default true).
    environ : mutable mapping, optional
        Default :data:`os.environ`.

    Returns
    -------
    list of ListenFd
        Empty when nothing was passed, or when ``LISTEN_PID`` names another process. Each
        descriptor is marked close-on-exec, so worker processes do not inherit it.

    Raises
    ------
    ValueError
        When ``LISTEN_FDS`` or ``LISTEN_PID`` is not an integer, or a passed descriptor is
        not open: the manager and the daemon disagree, and guessing would serve the wrong
        socket.
    """
    env = os.environ if environ is None else environ
    count, pid, names = env.get("LISTEN_FDS"), env.get("LISTEN_PID"), env.get("LISTEN_FDNAMES")
    if unset_environment:
        for key in ("LISTEN_FDS", "LISTEN_PID", "LISTEN_FDNAMES"):
            env.pop(key, None)
    if not count:
        return []
    try:
        n = int(count)
        if pid is None or int(pid) != os.getpid():  # not meant for this process
            return []
    except ValueError:
        raise ValueError(f"LISTEN_FDS={count!r} / LISTEN_PID={pid!r}: not integers") from None
    if n < 0:
        raise ValueError(f"LISTEN_FDS={count!r}: negative")
    labels = names.split(":") if names else []
    if len(labels) != n:  # sd_listen_fds_with_names: a mismatch means no usable names
        labels = ["unknown"] * n
    passed = []
    for fd, name in zip(range(LISTEN_FDS_START, LISTEN_FDS_START + n), labels):
        try:
            mode = os.fstat(fd).st_mode
        except OSError:
            raise ValueError(f"LISTEN_FDS={n}: descriptor {fd} is not open") from None
        os.set_inheritable(fd, False)
        passed.append(ListenFd(fd, name, socket.socket(fileno=fd) if stat.S_ISSOCK(mode) else None))
    return passed


def activated_unix_socket(path: str | os.PathLike[str] | None = None, *,
                          passed: list[ListenFd] | None = None) -> socket.socket | None:
    """The listening ``AF_UNIX`` stream socket the manager passed, or ``None``.

    Parameters
    ----------
    path : path-like, optional
        The socket path the daemon's config names. When several stream sockets were passed,
        the one bound to this path is chosen. A single passed socket bound elsewhere is still
        used (the socket unit decides where the daemon listens), with a warning.
    passed : list of ListenFd, optional
        Default :func:`listen_fds` (which consumes the environment).

    Returns
    -------
    socket.socket or None
        ``None`` without socket activation; the daemon then binds ``path`` itself.

    Raises
    ------
    ValueError
        When several ``AF_UNIX`` stream sockets were passed and none is bound to ``path``.
    """
    passed = listen_fds() if passed is None else passed
    stream = [p for p in passed
              if p.socket is not None and p.socket.family == socket.AF_UNIX and p.socket.type == socket.SOCK_STREAM]
    sockets = [p.socket for p in stream if p.socket is not None]  # all of them: the filter above
    for p in passed:
        if p not in stream:
            log.warning("ignoring passed descriptor %d (%s): not a Unix stream socket", p.fd, p.name)
    if not stream:
        return None
    want = os.fspath(path) if path is not None else None
    for s in sockets:
        if want is not None and s.getsockname() == want:
            return s
    if len(sockets) == 1:
        if want is not None:
            log.warning("socket activation passed %s, not the configured %s: listening on the passed one",
                        sockets[0].getsockname() or "an unnamed socket", want)
        return sockets[0]
    raise ValueError(f"socket activation passed {len(stream)} Unix stream sockets and none is bound to {want}")


# -- the daemon's service manager --------------------------------------------------------------

class SystemdManager:
    """``printerd serve``'s service manager when it is systemd (or nothing at all).

    It has the methods of :class:`printerd.daemon.serve.ServiceManager`, each called at one
    moment of the daemon's life, and each a no-op without the matching variable: without
    ``$NOTIFY_SOCKET``, ``$WATCHDOG_USEC`` and ``$LISTEN_FDS`` the daemon behaves exactly as
    when it runs by hand.

    Parameters
    ----------
    notifier : Notifier, optional
        Default: ``$NOTIFY_SOCKET``, which is then removed from the environment (with the
        watchdog's variables) so that worker processes and the simulated printer's process
        neither inherit nor use it.

    Notes
    -----
    The notifications, per sd_notify(3):

    - ``READY=1`` after the API answers on its socket, with a first ``STATUS=``;
    - ``STATUS=...`` whenever the daemon reports a change (queue length, printer states);
    - ``RELOADING=1`` with ``MONOTONIC_USEC=`` on SIGHUP, then ``READY=1`` when the config
      is applied or was refused (the running one is kept, and ``STATUS=`` says why);
    - ``STOPPING=1`` on SIGTERM, while the daemon drains;
    - ``WATCHDOG=1`` every half ``WatchdogSec=``, from the event loop, while
      :attr:`healthy` (set by the daemon: its engine answers) holds.
    """

    def __init__(self, notifier: Notifier | None = None) -> None:
        self.notifier = notifier if notifier is not None else Notifier()
        os.environ.pop("NOTIFY_SOCKET", None)
        self.healthy: Callable[[], bool] | None = None
        self.watchdog = Watchdog.from_environ(healthy=self._healthy, notifier=self.notifier)
        self._task: asyncio.Task | None = None
        self._last_status: str | None = None
        self._activated: str | None = None  # the passed socket's path, once taken

    def _healthy(self) -> bool:
        return self.healthy is None or bool(self.healthy())

    def listen_socket(self, config) -> socket.socket | None:
        """The API socket passed by socket activation (``printerd.socket``), or ``None``."""
        sock = activated_unix_socket(getattr(config, "socket", None))
        if sock is not None:
            self._activated = sock.getsockname() or "the passed socket"
        return sock

    def ready(self, config) -> None:
        """The API answers: ``READY=1``."""
        self._last_status = f"serving on {self._activated or getattr(config, 'socket', '?')}"
        self.notifier.notify("READY=1", f"STATUS={self._last_status}")

    def reloading(self) -> None:
        """SIGHUP: ``RELOADING=1`` (with the clock systemd compares it to)."""
        self.notifier.notify("RELOADING=1", f"MONOTONIC_USEC={monotonic_usec()}", "STATUS=reloading the config")

    def reloaded(self, ok: bool, message: str = "") -> None:
        """The reload is over: ``READY=1``, and a status saying how it went."""
        text = ("config reloaded" + (f": {message}" if message else "")) if ok else \
            f"config reload failed, running config kept: {message}"
        self.notifier.notify("READY=1", f"STATUS={text}")

    def stopping(self) -> None:
        """SIGTERM: ``STOPPING=1`` while the daemon drains."""
        self.notifier.notify("STOPPING=1", "STATUS=stopping: finishing the jobs printing now")

    def status(self, text: str) -> None:
        """``STATUS=text``, sent only when it changed."""
        if text != self._last_status:
            self._last_status = text
            self.notifier.notify(f"STATUS={text}")

    def start_watchdog(self, loop: asyncio.AbstractEventLoop) -> None:
        """Ping from ``loop`` if ``WatchdogSec=`` asked for it."""
        if self.watchdog is not None and self._task is None:
            self._task = loop.create_task(self.watchdog.run(), name="systemd-watchdog")

    def stop_watchdog(self) -> None:
        """Stop pinging: call it last, after the drain (systemd may watch a draining service)."""
        if self._task is not None:
            self._task.cancel()
            self._task = None
