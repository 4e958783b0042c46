"""``printerd serve [--config FILE]``: config, engine, API, signals (and systemd) wired together.

Signals are handled on the asyncio loop (``loop.add_signal_handler``), never in a Python
signal handler running between two bytecodes of some thread:

- ``SIGTERM`` / ``SIGINT``: stop accepting, finish the jobs printing now (up to
  ``--drain-timeout`` seconds), leave every other job in the journal, exit 0;
- ``SIGHUP``: read the config file again and apply it (:meth:`printerd.daemon.engine.Engine.reload`); a config
  that does not load is reported and the running one kept.

The service manager's notifications are in one place, :class:`ServiceManager` (filled in
by :mod:`printerd.systemd`).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .config import Config, ConfigError, check_settings, load_config
from .journal import JournalError
from .spool import SpoolError

__all__ = ["add_parser", "serve", "run", "ServiceManager", "status_line"]

log = logging.getLogger("printerd.serve")


class ServiceManager:
    """Where the daemon tells its service manager (systemd) what it is doing.

    Each method is called at one moment of the daemon's life; they do nothing without a
    service manager. :meth:`listen_socket` may hand over a socket the manager opened
    (socket activation), or return None to let the API bind ``config.socket``.
    """

    #: Set by :func:`serve`: a check that the engine answers; the watchdog pings only while
    #: it returns true.
    healthy: Callable[[], bool] | None = None

    def listen_socket(self, config: Config) -> Any:
        """A listening socket passed by the service manager, or None."""
        return None

    def ready(self, config: Config) -> None:
        """The engine runs and the API answers."""

    def reloading(self) -> None:
        """SIGHUP received; the config is being read again."""

    def reloaded(self, ok: bool, message: str = "") -> None:
        """The reload finished (``ok``) or failed (``message`` says why)."""

    def stopping(self) -> None:
        """SIGTERM received; draining."""

    def status(self, text: str) -> None:
        """A one-line status for the service manager."""

    def start_watchdog(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start pinging the watchdog, if the manager asked for one."""

    def stop_watchdog(self) -> None:
        """Stop pinging."""


def _seconds(text: str) -> float:
    """A finite number of seconds >= 0 (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds >= 0")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``printerd serve``."""
    p = sub.add_parser("serve", help="run the daemon: job journal, printers, local API",
                       description="Run printerd: accept jobs on the local API socket, prepare them in "
                                   "worker processes and print them. Without --config the embedded "
                                   "default runs one simulated printer (see docs/daemon.md).")
    p.add_argument("--config", type=Path, help="the TOML config file (default: the embedded default)")
    p.add_argument("--drain-timeout", type=_seconds, default=60.0, metavar="SECONDS",
                   help="on SIGTERM, wait this long for the jobs printing now (default 60)")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="printerd: %(name)s: %(message)s", stream=sys.stderr)
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"printerd serve: error: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(serve(config, config_path=args.config, drain_timeout=args.drain_timeout))
    except (SpoolError, JournalError) as exc:  # a spool or journal the daemon must not use: one line
        print(f"printerd serve: error: {exc}", file=sys.stderr)
        return 1
    except ConfigError as exc:  # a setting no job could use (check_settings, at the engine's start)
        print(f"printerd serve: error: {exc}", file=sys.stderr)
        return 2


def status_line(status: dict) -> str:
    """The service manager's one-line status from :meth:`printerd.daemon.engine.Engine.status`: queue and printers.

    >>> status_line({"queue_length": 2, "printers": [
    ...     {"name": "sim", "state": "processing", "state_reasons": ["none"]},
    ...     {"name": "alps", "state": "stopped", "state_reasons": ["media-empty"]}]})
    '2 jobs queued; sim: processing, alps: stopped (media-empty)'
    """
    n = status["queue_length"]
    printers = []
    for p in status["printers"]:
        reasons = [r for r in p.get("state_reasons", []) if r != "none"]
        printers.append(f"{p['name']}: {p['state']}" + (f" ({', '.join(reasons)})" if reasons else ""))
    return f"{n} job{'' if n == 1 else 's'} queued" + (f"; {', '.join(printers)}" if printers else "")


def _service_manager() -> ServiceManager:
    try:
        from printerd.systemd import SystemdManager
    except ImportError:
        return ServiceManager()
    return SystemdManager()  # type: ignore[return-value] # has ServiceManager's methods; printerd.systemd must not import the daemon


async def serve(config: Config, *, config_path: Path | None = None, drain_timeout: float = 60.0,
                manager: ServiceManager | None = None) -> int:
    """Run the daemon until SIGTERM/SIGINT; return the exit status."""
    from .engine import Engine

    manager = manager or _service_manager()
    # Taken (and made close-on-exec) before the engine starts its child processes.
    activated = manager.listen_socket(config)
    loop = asyncio.get_running_loop()
    engine = Engine(config)
    try:
        await asyncio.to_thread(engine.start)
    except BaseException:
        # a setting refused (or any failure) once the printer threads run: they finish
        # starting their simulators before those are stopped
        await asyncio.to_thread(engine.stop, True, 30.0)
        raise
    server = ipp = None
    try:
        try:
            from printerd.fronts.http import make_app, serve_unix
        except ImportError as exc:  # pragma: no cover - the API module ships with the engine
            raise RuntimeError(f"the API module is missing: {exc}") from None
        app = make_app(engine, config)
        server = await serve_unix(app, config.socket, mode=config.socket_mode, group=config.socket_group,
                                  sock=activated)
        if config.ipp_listen:  # the IPP Everywhere front (docs/ipp.md), on this loop
            from printerd.fronts.ipp.server import IppServer

            ipp = IppServer(engine)
            await ipp.start(config.ipp_listen)
            print("printerd: IPP on " + ", ".join(f"{h}:{p}" for h, p in ipp.addresses), file=sys.stderr, flush=True)
        stop = asyncio.Event()

        def on_term() -> None:
            log.info("stopping: finishing the jobs printing now")
            manager.stopping()
            stop.set()

        async def reload() -> None:
            manager.reloading()
            if config_path is None:
                manager.reloaded(True, "no config file: nothing to read again")
                return
            try:
                new = await asyncio.to_thread(load_config, config_path)
                await asyncio.to_thread(check_settings, new)  # here: a worker may be busy for minutes
                await asyncio.to_thread(engine.reload, new)
            except (ConfigError, OSError, ValueError) as exc:
                log.error("reload failed, keeping the running config: %s", exc)
                manager.reloaded(False, str(exc))
                return
            log.info("config reloaded from %s", config_path)
            manager.reloaded(True)

        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, on_term)
        loop.add_signal_handler(signal.SIGHUP, lambda: loop.create_task(reload()))
        # The watchdog pings only while the engine answers (a wedged engine blocks the loop,
        # and the pings stop). The status follows every change of jobs and printers, computed
        # on the loop at most once per batch of engine events (they come from engine threads).
        manager.healthy = lambda: engine.status() is not None
        status_due = False

        def report_status() -> None:
            nonlocal status_due
            status_due = False
            manager.status(status_line(engine.status()))

        def on_change(_event: dict) -> None:
            nonlocal status_due
            if not status_due:
                status_due = True
                loop.call_soon_threadsafe(report_status)

        unsubscribe = engine.subscribe(on_change)
        manager.start_watchdog(loop)
        manager.ready(config)
        report_status()
        print(f"printerd: serving on {config.socket}", file=sys.stderr, flush=True)
        await stop.wait()
        unsubscribe()
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            loop.remove_signal_handler(sig)
    finally:
        # The engine drains first, while the API still answers status queries (submissions
        # get 503); then the API stops.
        await asyncio.to_thread(engine.stop, True, drain_timeout)
        if ipp is not None:
            await ipp.stop()
        if server is not None:
            await server.stop()
        manager.stop_watchdog()  # last: the service manager may watch a draining daemon too
    return 0


def run(argv: list[str] | None = None) -> int:
    """``printerd serve`` without the dispatcher (tests)."""
    parser = argparse.ArgumentParser(prog="printerd")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["serve", *(argv or [])])
    return args.func(args)
