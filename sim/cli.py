"""``python -m sim serve --pty --record DIR [--baud N] [--ber RATE] [--fault SPEC]``.

``serve`` prints the path of its tty (a stable symlink to the current pseudo-terminal) as the
first line on stdout, then serves until SIGTERM or SIGINT. SIGUSR1 is the operator: reload
paper, clear a jam, close the cover. Fault specs are described in ``sim.faults`` and ``docs/simulator.md``.

Exit status: 0 after a signal stopped it, 2 for a bad option (one line naming it, including
a ``--link`` that is a user's file or another simulator's link), 1 when the environment fails
(an unwritable ``--record`` folder), 130 on Ctrl-C before it started serving.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from dataclasses import replace
from pathlib import Path

from devices import interrupts

from .faults import parse_faults
from .printer import DEFAULT_INKS, SimConfig, SimPrinter

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line (the usage block is ``--help``'s)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (--help for usage)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m sim", description="The simulated printer.")
    sub = parser.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="serve the simulated printer on a pseudo-terminal")
    serve.add_argument("--pty", action="store_true", required=True,
                       help="serve on a pseudo-terminal (the only medium across processes)")
    serve.add_argument("--record", type=Path, help="record each job as a separation folder in DIR")
    serve.add_argument("--link", type=Path, help="path of the symlink to the tty (default: a temporary one)")
    serve.add_argument("--baud", type=float, help="pace the line at this rate (8N1), e.g. 921600")
    serve.add_argument("--ber", type=float, default=0.0, help="bit error rate on both directions")
    serve.add_argument("--fault", action="append", default=[], metavar="SPEC",
                       help="inject a fault (repeatable): paper-out@pass=K, jam@pass=K,row=R, cover-open@pass=K, "
                            "disconnect@pass=K,row=R, restart@pass=K,row=R, drop=P, dup=P, "
                            "slow-ack=S, ribbon=INK:DOTS, reload=S|never, seed=N")
    serve.add_argument("--inks", default=",".join(DEFAULT_INKS), help="physical inks loaded, comma-separated")
    serve.add_argument("--dpi", type=int, nargs=2, default=(600, 600), metavar=("X", "Y"))
    serve.add_argument("--max-width", type=int, default=SimConfig.max_width)
    serve.add_argument("--row-time", type=float, default=0.0, help="print-head seconds per row")
    serve.add_argument("--sheets", type=int, default=SimConfig.sheets)
    serve.add_argument("--ribbon-dots", type=int, default=SimConfig.ribbon_dots, help="capacity of each ribbon")
    serve.add_argument("--window", type=int, default=SimConfig.window, help="link receive window, frames")
    serve.add_argument("--max-payload", type=int, default=SimConfig.max_payload, help="largest frame payload accepted")
    serve.add_argument("--link-version", type=int, choices=(1, 2), default=SimConfig.link_version,
                       help="highest link protocol version spoken (1: no control lane, no SACK)")
    serve.add_argument("--control-window", type=int, default=SimConfig.control_window,
                       help="control lane receive window, frames (link version 2)")
    serve.add_argument("--serial", default=SimConfig.serial, help="serial number reported by IDENTIFY")
    serve.add_argument("-v", "--verbose", action="store_true", help="log device events to stderr")
    return parser


def _serve(args: argparse.Namespace) -> int:
    from .pty_server import PtyServer  # imported here: `--help` stays cheap

    faults = parse_faults(args.fault)
    if args.ber:
        faults = replace(faults, bit_error_rate=args.ber)
    if not 0.0 <= faults.bit_error_rate <= 1.0:
        raise ValueError(f"--ber {args.ber}: not in [0, 1]")
    inks = tuple(i.strip() for i in args.inks.split(",") if i.strip())
    if not inks:
        raise ValueError("--inks: no inks given")
    if not 1 <= args.window < 32768:
        raise ValueError(f"--window {args.window}: not in 1..32767")
    if not 16 <= args.max_payload <= 32768:
        raise ValueError(f"--max-payload {args.max_payload}: not in 16..32768")
    if not 0 <= args.control_window < 32768:
        raise ValueError(f"--control-window {args.control_window}: not in 0..32767")
    if args.baud is not None and not (math.isfinite(args.baud) and args.baud > 0):
        raise ValueError(f"--baud {args.baud}: must be a finite rate above 0")
    if not all(1 <= d <= 0xFFFF for d in args.dpi):
        raise ValueError(f"--dpi {args.dpi[0]} {args.dpi[1]}: each must be in 1..65535")
    if not 1 <= args.max_width <= 0xFFFFFFFF:
        raise ValueError(f"--max-width {args.max_width}: not in 1..4294967295")
    if not (math.isfinite(args.row_time) and args.row_time >= 0):
        raise ValueError(f"--row-time {args.row_time}: must be a finite number of seconds, not negative")
    if args.sheets < 0:
        raise ValueError(f"--sheets {args.sheets}: must not be negative")
    if args.ribbon_dots < 0:
        raise ValueError(f"--ribbon-dots {args.ribbon_dots}: must not be negative")
    repeated = sorted({ink for ink in inks if inks.count(ink) > 1}, key=inks.index)
    if repeated:
        raise ValueError(f"--inks: {', '.join(map(repr, repeated))} given more than once (each physical ink "
                         "is one slot of the printer)")
    if len(inks) > 255:
        raise ValueError(f"--inks: {len(inks)} inks, the protocol carries at most 255")
    for option, text in (("--serial", args.serial), *(("--inks", ink) for ink in inks)):
        if len(text.encode("utf-8")) > 255:
            raise ValueError(f"{option} {text[:20]}...: longer than the protocol's 255 UTF-8 bytes")
    config = SimConfig(inks=inks, dpi=tuple(args.dpi), max_width=args.max_width,
                       ribbon_dots=args.ribbon_dots, sheets=args.sheets, row_time=args.row_time,
                       window=args.window, max_payload=args.max_payload, serial=args.serial,
                       link_version=args.link_version, control_window=args.control_window,
                       record=args.record)
    printer = SimPrinter(config, faults)
    # Every option that reaches the wire must encode now, not at the first IDENTIFY of a
    # connected host (the simulator would die mid-session).
    printer.identify_reply().encode()
    server = PtyServer(printer, link_path=args.link, baudrate=args.baud)
    server.claim()  # a user's file or another simulator's link: refused before anything else
    if args.record is not None:
        try:
            args.record.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            server.cleanup()
            raise _Environment(f"--record {args.record}: {exc.strerror or exc}") from None

    def stop(signum: int, frame: object) -> None:
        server.stop()

    signal.signal(signal.SIGTERM, stop)
    # Ctrl-C is recorded by devices.interrupts (installed by python -m sim): serving, it stops
    # the server; one that came during start-up, before this line, is exit 130 just below.
    interrupts.on_interrupt(server.stop)
    try:
        interrupts.check()
    except KeyboardInterrupt:
        server.cleanup()
        raise
    signal.signal(signal.SIGUSR1, lambda signum, frame: printer.service())

    # The PackBits kernels (numba) load now, not inside the first BAND: on a loaded machine
    # loading them took seconds, during which the link answered nothing and the host's
    # first job ran at a tenth of its speed (retransmissions into a deaf device).
    from devices import packbits

    packbits.decode(packbits.encode(bytes(64)), expected_size=64)

    def ready(path: Path) -> None:
        print(path, flush=True)

    with interrupts.held():  # serving, Ctrl-C stops the server (above); the link's waits go on
        server.serve(ready)
    return 0


class _Environment(Exception):
    """The machine, not the options, failed (exit 1)."""


def main(argv: list[str] | None = None) -> int:
    try:
        interrupts.check()
        args = build_parser().parse_args(argv)
        logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                            format="sim: %(message)s", stream=sys.stderr)
        return _serve(args)
    except KeyboardInterrupt:  # before the handlers of _serve are installed
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("python -m sim: interrupted", file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f"python -m sim: {exc}", file=sys.stderr)
        return 2
    except (_Environment, OSError) as exc:
        print(f"python -m sim: {exc}", file=sys.stderr)
        return 1

