"""``python -m devices``: send a separation folder, see or abort the printer's job, list printers.

``send`` streams the folder as one job, showing progress on stderr, and exits 0 only when the
printer confirmed the whole job (``JOB_DONE`` with matching totals). ``status`` shows the
printer's state and the job it holds; ``abort`` drops that job (one a crashed or interrupted
host left behind, which keeps the printer busy). Exit status, for every subcommand: 0 done,
1 the printer failed the job or could not be reached (the environment), 2 bad input (an
option, the folder), 130 interrupted (Ctrl-C, at any moment: :mod:`devices.interrupts`
records it, the driver acts on it at its next wait and aborts the job it was sending). Errors
are one line on stderr, naming the option, file or port; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from . import interrupts

__all__ = ["main", "build_parser", "ProgressPrinter", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE",
           "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
PROG = "python -m devices"


def _seconds(text: str) -> float:
    """argparse type: a finite, positive number of seconds (NaN and inf are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number of seconds above 0")
    return value


def _count(limit: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not 1 <= value <= limit:
            raise argparse.ArgumentTypeError(f"{text!r}: must be in 1..{limit}")
        return value
    return parse


def _job_id(text: str) -> int:
    return _count(0xFFFFFFFF)(text)


def _add_port(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True,
                        help="printer URL or tty: serial:///dev/ttyUSB0?baud=921600, /dev/pts/3, usb://VID:PID")
    parser.add_argument("--baud", type=_count(100_000_000), help="serial line rate (overrides the URL's)")
    parser.add_argument("--connect-timeout", type=_seconds, default=5.0,
                        help="seconds to keep trying to reach a printer that does not answer (default 5)")


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (the usage block is ``--help``'s)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (--help for usage)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="printerd devices")
    sub = parser.add_subparsers(dest="command", required=True)
    send = sub.add_parser("send", help="print a separation folder as one job")
    _add_port(send)
    send.add_argument("folder", type=Path, help="separation folder (job.json and one 1-bit TIFF per ink)")
    send.add_argument("--band-rows", type=_count(65535), help="most rows per band")
    send.add_argument("--no-compress", action="store_true", help="send bands without PackBits")
    send.add_argument("--timeout", type=_seconds, help="give up (and abort the job) after this many seconds")
    send.add_argument("--reconnect-timeout", type=_seconds, default=15.0,
                      help="seconds to keep trying to reach the printer after a disconnect")
    send.add_argument("--job-id", type=_job_id, help="job id (default: random)")
    send.add_argument("--json", action="store_true", help="print the confirmed totals as JSON on stdout")
    send.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    status = sub.add_parser("status", help="the printer's state and the job it holds")
    _add_port(status)
    status.add_argument("--json", action="store_true", help="JSON output")
    abort = sub.add_parser("abort", help="abort the job the printer holds (e.g. one an interrupted host left)")
    _add_port(abort)
    abort.add_argument("--job", type=_job_id, help="the job's id (default: the printer's current job)")
    listing = sub.add_parser("list", help="list serial ports and USB printers")
    listing.add_argument("--detach", action="store_true",
                         help="briefly detach usblp to read a printer's IEEE 1284 id")
    listing.add_argument("--json", action="store_true", help="JSON output")
    return parser


class ProgressPrinter:
    """Progress on a stream: one line per event, a rewritten status line for bands on a tty."""

    def __init__(self, stream=sys.stderr) -> None:
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self._last_percent = -1

    def __call__(self, p) -> None:
        if p.event == "band":
            percent = int(100 * p.fraction)
            line = (f"pass {p.pass_index + 1}/{p.pass_count} {p.ink}: rows {p.rows_sent}/{p.height}, "
                    f"job {percent}%")
            if self.tty:
                if percent != self._last_percent:
                    self.stream.write("\r" + line + "\x1b[K")
                    self.stream.flush()
            elif percent // 10 != self._last_percent // 10:
                print(line, file=self.stream, flush=True)  # a line per 10 % crossed
            self._last_percent = percent
            return
        if self.tty:
            self.stream.write("\r\x1b[K")
        if p.message:
            print(p.message, file=self.stream, flush=True)


class _Failure(Exception):
    """A one-line error and its exit status."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


def _connect(args: argparse.Namespace, **options: object):
    from .driver import Printer
    from .errors import DeviceError

    transport_options = {"baud": args.baud} if args.baud else {}
    try:
        return Printer.connect(args.port, transport_options=transport_options,
                               connect_timeout=args.connect_timeout, **options)
    except ValueError as exc:  # a bad URL or URL option
        raise _Failure(f"--port {args.port}: {exc}", EXIT_USAGE) from None
    except (DeviceError, OSError) as exc:
        raise _Failure(str(exc), EXIT_FAILED) from None


def _interrupted(what: str) -> int:
    # Cleanup after the first Ctrl-C is bounded (closing the link); a second one must not
    # turn it into a traceback or a second message.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(f"{PROG}: interrupted; {what}", file=sys.stderr, flush=True)
    return EXIT_INTERRUPTED


def _send(args: argparse.Namespace) -> int:
    from .driver import pack_job
    from .errors import DeviceError

    if not args.no_compress:  # numba loads here, before the job, not at its first band
        from .packbits import load_kernels

        load_kernels()
    interrupts.check()  # one that came while the modules loaded: nothing was sent

    try:
        packed = pack_job(args.folder)
    except ValueError as exc:  # SeparationFolderError is a ValueError
        raise _Failure(_naming(args.folder, str(exc)), EXIT_USAGE) from None
    except OSError as exc:
        raise _Failure(_naming(args.folder, exc.strerror or str(exc)), EXIT_USAGE) from None
    except RecursionError:  # json's decoder on absurdly nested job.json
        raise _Failure(f"{args.folder / 'job.json'}: nested too deeply to be a job description",
                       EXIT_USAGE) from None
    progress = None if args.quiet else ProgressPrinter(sys.stderr)
    printer = _connect(args, reconnect_timeout=args.reconnect_timeout)
    try:
        if progress is not None and printer.identity is not None:
            ident = printer.identity
            print(f"printer: {ident.model} serial {ident.serial} firmware {ident.firmware}",
                  file=sys.stderr, flush=True)
        result = printer.print_job(packed, progress=progress, band_rows=args.band_rows,
                                   compress=not args.no_compress, timeout=args.timeout,
                                   job_id=args.job_id)
    except KeyboardInterrupt:
        return _interrupted(_left(printer))
    except ValueError as exc:
        raise _Failure(_naming(args.folder, str(exc)), EXIT_USAGE) from None
    except (DeviceError, OSError, TimeoutError) as exc:
        left = _left(printer) if printer.left_behind is not None else ""
        raise _Failure(f"{exc}" + (f"; {left}" if left else ""), EXIT_FAILED) from None
    finally:
        printer.close()
    if interrupts.requested():  # after the job's last wait: it printed, but the user asked to stop
        return _interrupted(f"job {result.job_id} had printed and was confirmed")
    if not args.quiet:
        levels = ", ".join(f"{ink} {level}%" for ink, level in result.ink_levels.items() if level != 255)
        print(f"job {result.job_id} confirmed: {result.pass_count} passes, {result.rows} rows, "
              f"{result.byte_count} bytes, crc {result.crc32:08x}"
              + (f"; ribbons: {levels}" if levels else ""), file=sys.stderr)
    if args.json:
        json.dump(asdict(result), sys.stdout)
        print()
    return EXIT_OK


def _naming(path: Path, message: str) -> str:
    """``message``, prefixed with ``path`` unless it names a path of the folder already."""
    return message if str(path) in message else f"{path}: {message}"


def _left(printer) -> str:
    job = printer.left_behind
    if job is None:
        return "the job was not confirmed and was aborted on the printer"
    return (f"job {job} was not confirmed aborted and may still be on the printer: `{PROG} abort --port {printer.url} "
            f"--job {job}` drops it")


def _status(args: argparse.Namespace) -> int:
    from .errors import DeviceError

    printer = _connect(args)
    try:
        status = printer.status()
        job = printer.current_job()
    except KeyboardInterrupt:
        return _interrupted("no change made")
    except DeviceError as exc:
        raise _Failure(str(exc), EXIT_FAILED) from None
    finally:
        printer.close()
    ident = printer.identity
    if args.json:
        out = {"model": ident.model, "serial": ident.serial, "state": status.state.name,
               "conditions": int(status.conditions),
               "job": None if job is None else {
                   "job_id": job.job_id, "state": job.state.name,
                   "passes": [{"rows": p.rows, "ended": bool(p.ended)} for p in job.passes]}}
        json.dump(out, sys.stdout)
        print()
        return EXIT_OK
    print(f"printer: {ident.model} serial {ident.serial}: {status.state.name.lower()}")
    if job is None:
        print("job: none")
    else:
        ended = sum(1 for p in job.passes if p.ended)
        print(f"job {job.job_id}: {job.state.name.lower()}, {ended}/{len(job.passes)} passes received")
    return EXIT_OK


def _abort(args: argparse.Namespace) -> int:
    from .errors import DeviceError

    printer = _connect(args)
    try:
        failed = printer.abort_job(args.job)
    except KeyboardInterrupt:
        return _interrupted("the job may or may not have been aborted")
    except DeviceError as exc:
        raise _Failure(str(exc), EXIT_FAILED) from None
    finally:
        printer.close()
    if failed is None:
        print("no job " + (f"{args.job} " if args.job else "") + "on the printer", file=sys.stderr)
        # Not an error for "abort whatever is there"; a named job that is not there is.
        return EXIT_OK if args.job is None else EXIT_FAILED
    print(f"job {failed.job_id}: {failed.error.name.lower()}"
          + (f" ({failed.detail})" if failed.detail else ""), file=sys.stderr)
    return EXIT_OK


def _list(args: argparse.Namespace) -> int:
    from .discovery import list_serial_ports, list_usb_printers

    serial = list_serial_ports()
    usb_printers = list_usb_printers(detach=args.detach)
    if args.json:
        json.dump({"serial": [asdict(p) for p in serial], "usb": [asdict(p) for p in usb_printers]},
                  sys.stdout, indent=2)
        print()
        return EXIT_OK
    print("serial ports:")
    for p in serial:
        print(f"  {p.url}  {p.description}" + (f"  [{p.hwid}]" if p.hwid and p.hwid != "n/a" else ""))
    if not serial:
        print("  (none)")
    print("USB printers:")
    for u in usb_printers:
        name = " ".join(x for x in (u.manufacturer, u.product) if x) or "?"
        print(f"  {u.url}  {name}  " + (f"1284: {u.device_id}" if u.device_id else u.note))
    if not usb_printers:
        print("  (none)")
    return EXIT_OK


_COMMANDS = {"send": _send, "status": _status, "abort": _abort, "list": _list}


def main(argv: list[str] | None = None) -> int:
    """Run a subcommand; returns the exit status (usage errors exit 2 through argparse)."""
    try:
        interrupts.check()
        args = build_parser().parse_args(argv)
        status = _COMMANDS[args.command](args)
        if status != EXIT_INTERRUPTED:  # (the command said so already)
            interrupts.check()  # one that came after the command's last wait still ends in 130
        return status
    except KeyboardInterrupt:  # anywhere else: reading the folder, reaching the printer
        return _interrupted("nothing was sent" if "send" in (argv or sys.argv[1:2]) else "no change made")
    except _Failure as exc:
        print(f"{PROG}: {_one_line(str(exc))}", file=sys.stderr)
        return exc.status
    except BrokenPipeError:
        # stdout closed by the reader (`| head`): nothing to say, and nothing more to flush
        # at exit (Python would complain about the lost pipe there).
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    except Exception as exc:  # noqa: BLE001  (the boundary: a bug is one line, not a traceback)
        print(f"{PROG}: internal error: {type(exc).__name__}: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_FAILED


def _one_line(text: str) -> str:
    return " ".join(text.split())
