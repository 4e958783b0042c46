"""Command line: ``python -m benchmarks NAME [NAME ...] [--json] [--quick] [the benchmarks' own options]``."""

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
    args, rest = parser.parse_known_args(argv)
    return run_command("python -m benchmarks", lambda: _run(parser, args, rest))


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace, rest: list[str]) -> int:
    if args.list or not args.names:
        if rest:
            parser.error(f"unrecognized arguments: {' '.join(rest)}")
        for name in available():
            doc = (load(name).__doc__ or "").strip().splitlines()
            print(f"{name:16s} {doc[0] if doc else ''}")
        return 0 if args.list else 2
    modules = {}
    for name in args.names:
        try:
            modules[name] = load(name)
        except KeyError as exc:
            print(exc.args[0], file=sys.stderr)
            return 2
    # A benchmark with options of its own (``add_arguments(parser)``) takes them from the rest.
    own = argparse.ArgumentParser(prog=f"python -m benchmarks {' '.join(args.names)}", add_help=False)
    for module in modules.values():
        if hasattr(module, "add_arguments"):
            module.add_arguments(own)
    options = vars(own.parse_args(rest))
    results, status = {}, 0
    for name, module in modules.items():
        mine = {k: v for k, v in options.items() if hasattr(module, "add_arguments") and _takes(module, k)}
        results[name] = module.run(quick=args.quick, **mine)
        if hasattr(module, "exit_status"):
            status = max(status, module.exit_status(results[name]))
    if args.json:
        json.dump(results, sys.stdout, indent=2)
        print()
    else:
        for name, rows in results.items():
            print(f"## {name}")
            module = modules[name]
            print(module.format_result(rows) if hasattr(module, "format_result") else format_table(rows))
            print()
    return status


def _takes(module, option: str) -> bool:
    import inspect

    return option in inspect.signature(module.run).parameters


if __name__ == "__main__":
    sys.exit(main())
