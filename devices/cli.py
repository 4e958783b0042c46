"""``python -m devices``: send a separation folder to a printer, list reachable printers.

``send`` streams the folder as one job, showing progress on stderr, and exits 0 only when the
printer confirmed the whole job (``JOB_DONE`` with matching totals); 1 when the job failed
or the printer was lost; 2 on bad input. Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from .discovery import list_serial_ports, list_usb_printers
from .driver import PackedJob, Printer, PrinterError, Progress, pack_job
from .transport import TransportError

__all__ = ["main", "build_parser", "ProgressPrinter"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m devices", description="printerd devices")
    sub = parser.add_subparsers(dest="command", required=True)
    send = sub.add_parser("send", help="print a separation folder as one job")
    send.add_argument("--port", required=True,
                      help="printer URL or tty: serial:///dev/ttyUSB0?baud=921600, /dev/pts/3, usb://VID:PID")
    send.add_argument("folder", type=Path, help="separation folder (job.json and one TIFF per ink)")
    send.add_argument("--baud", type=int, help="serial line rate (overrides the URL's)")
    send.add_argument("--band-rows", type=int, help="most rows per band")
    send.add_argument("--no-compress", action="store_true", help="send bands without PackBits")
    send.add_argument("--timeout", type=float, help="give up after this many seconds")
    send.add_argument("--reconnect-timeout", type=float, default=15.0,
                      help="seconds to keep trying to reach the printer after a disconnect")
    send.add_argument("--json", action="store_true", help="print the confirmed totals as JSON on stdout")
    send.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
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

    def __call__(self, p: Progress) -> None:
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


def _send(args: argparse.Namespace) -> int:
    try:
        packed: PackedJob = pack_job(args.folder)
    except (ValueError, OSError) as exc:  # SeparationFolderError is a ValueError
        print(f"python -m devices send: {args.folder}: {exc}", file=sys.stderr)
        return 2
    options = {"baud": args.baud} if args.baud else {}
    progress = None if args.quiet else ProgressPrinter(sys.stderr)
    try:
        printer = Printer.connect(args.port, transport_options=options,
                                  reconnect_timeout=args.reconnect_timeout)
    except (PrinterError, TransportError, ValueError) as exc:
        print(f"python -m devices send: {exc}", file=sys.stderr)
        return 1
    try:
        if progress is not None and printer.identity is not None:
            ident = printer.identity
            print(f"printer: {ident.model} serial {ident.serial} firmware {ident.firmware}",
                  file=sys.stderr, flush=True)
        result = printer.print_job(packed, progress=progress, band_rows=args.band_rows,
                                   compress=not args.no_compress, timeout=args.timeout)
    except ValueError as exc:
        print(f"python -m devices send: {args.folder}: {exc}", file=sys.stderr)
        return 2
    except (PrinterError, TransportError, TimeoutError) as exc:
        print(f"python -m devices send: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("python -m devices send: interrupted; the job was not confirmed", file=sys.stderr)
        return 130
    finally:
        printer.close()
    if not args.quiet:
        levels = ", ".join(f"{ink} {level}%" for ink, level in result.ink_levels.items() if level != 255)
        print(f"job {result.job_id} confirmed: {result.pass_count} passes, {result.rows} rows, "
              f"{result.byte_count} bytes, crc {result.crc32:08x}"
              + (f"; ribbons: {levels}" if levels else ""), file=sys.stderr)
    if args.json:
        json.dump(asdict(result), sys.stdout)
        print()
    return 0


def _list(args: argparse.Namespace) -> int:
    serial = list_serial_ports()
    usb_printers = list_usb_printers(detach=args.detach)
    if args.json:
        json.dump({"serial": [asdict(p) for p in serial], "usb": [asdict(p) for p in usb_printers]},
                  sys.stdout, indent=2)
        print()
        return 0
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
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "send":
        try:
            return _send(args)
        except KeyboardInterrupt:  # while reading the folder or reaching the printer
            print("python -m devices send: interrupted; the job was not confirmed", file=sys.stderr)
            return 130
    return _list(args)
