"""Command line: ``python -m benchmarks NAME [NAME ...] [--json] [--quick]``."""

from __future__ import annotations

import argparse
import json
import sys

from gamut.cli import ArgumentParser, run_command

from . import available, format_table, load


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (see --list)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--quick", action="store_true", help="small problem sizes (smoke test)")
    parser.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = parser.parse_args(argv)
    return run_command("python -m benchmarks", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    if args.list or not args.names:
        for name in available():
            doc = (load(name).__doc__ or "").strip().splitlines()
            print(f"{name:16s} {doc[0] if doc else ''}")
        return 0 if args.list else 2
    results = {}
    for name in args.names:
        try:
            module = load(name)
        except KeyError as exc:
            print(exc.args[0], file=sys.stderr)
            return 2
        results[name] = module.run(quick=args.quick)
    if args.json:
        json.dump(results, sys.stdout, indent=2)
        print()
    else:
        for name, rows in results.items():
            print(f"## {name}")
            print(format_table(rows))
            print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
