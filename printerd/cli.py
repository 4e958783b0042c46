"""``printerctl``: the operator's command line.

Subcommands are registered in :data:`SUBCOMMANDS` (name -> function adding its parser), so
later commands (the daemon's ``submit``, ``status``, ...) slot in beside ``validate``.

Exit status: 0 success, 2 bad input or usage (one line on stderr, never a traceback),
1 an unexpected failure (reported, again without a traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["EXIT_OK", "EXIT_FAILURE", "EXIT_BAD_INPUT", "SUBCOMMANDS", "build_parser", "main"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2


class CommandError(Exception):
    """Bad input to a subcommand: reported as one line and exit status 2."""


@contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """Silence file descriptor 2 while image decoders run.

    libpng and friends print their own complaints ("libpng error: IHDR: CRC error") straight to
    fd 2; the error that matters comes back as an exception and is reported as one line.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _validate(args: argparse.Namespace) -> int:
    from gamut.document import DocumentError, load

    try:
        with _native_stderr_silenced(), load(args.file) as doc:
            lines, info = doc.summary(), doc.info()
    except DocumentError as exc:
        raise CommandError(str(exc)) from None
    except OSError as exc:
        raise CommandError(f"{args.file}: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        # A file name that is not UTF-8 arrives with surrogate escapes, which a strict UTF-8
        # stdout cannot encode: show them as escapes rather than fail on a good document.
        text = "\n".join(lines + [f"{args.file}: OK"])
        print(text.encode("utf-8", "backslashreplace").decode("utf-8"))
    return EXIT_OK


def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check an svBRDF document and summarise it",
                       description="Read an .svbrdf document, check its manifest, members and every "
                                   "pixel value, and print its size, resolution, form and materials.")
    p.add_argument("file", help="the .svbrdf document")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_validate)


#: Subcommand name -> function registering it on the subparsers object.
SUBCOMMANDS: dict[str, Callable[[argparse._SubParsersAction], None]] = {
    "validate": _add_validate,
}


def _one_line(text: str) -> str:
    """``text`` with control characters escaped (a file name may hold a newline)."""
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="printerctl", description="Operate printerd: documents, jobs, printers.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in SUBCOMMANDS.values():
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point (``printerctl`` in pyproject.toml); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)  # usage errors: argparse prints one line, exits 2
    try:
        return args.func(args)
    except CommandError as exc:
        print(f"printerctl {args.command}: error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"printerctl {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI promise: a message, never a traceback
        print(f"printerctl {args.command}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
