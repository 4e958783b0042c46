"""``printerd``: the daemon's command (``printerd serve``, ``printerd demo``, ...).

``printerctl`` (:mod:`printerd.cli`) is the operator's client; ``printerd`` runs things.
Subcommands live in their own modules and are listed in :data:`SUBCOMMANDS` as
``name -> "module:function"``; the function adds its parser to the subparsers and sets
``func``. Modules are imported only when listed commands are built, so a missing optional
dependency of one command never breaks another.

Exit status: 0 success, 1 failure, 2 bad input or usage, 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

#: name -> "module:function adding the subparser"
SUBCOMMANDS: dict[str, str] = {
    "serve": "printerd.daemon.serve:add_parser",
    "install-units": "printerd.install:add_parser",
    "cups": "printerd.cups.install:add_parser",
    "demo": "printerd.demo:add_parser",
}


def _one_line(text: str) -> str:
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="printerd", description="Run printerd: the daemon and its tools.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, target in SUBCOMMANDS.items():
        module, _, func = target.partition(":")
        try:
            add = getattr(importlib.import_module(module), func)
        except ImportError as exc:
            # A command whose module (or one of its dependencies) is missing says so when it
            # is asked for, and leaves the other commands working.
            p = sub.add_parser(name, help=f"(unavailable: {exc})", add_help=False, prefix_chars="\0")
            p.add_argument("rest", nargs=argparse.REMAINDER)
            p.set_defaults(func=_unavailable(exc))
            continue
        add(sub)
    return parser


def _unavailable(exc: ImportError):
    def run(args: argparse.Namespace) -> int:
        print(f"printerd {args.command}: unavailable: {_one_line(f'{type(exc).__name__}: {exc}')}", file=sys.stderr)
        return 1
    return run


def main(argv: list[str] | None = None) -> int:
    """Entry point (``printerd`` in pyproject.toml, ``python -m printerd``)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"printerd {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a message, never a traceback
        print(f"printerd {args.command}: error: {_one_line(f'{type(exc).__name__}: {exc}')}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
