"""Command line: ``python -m gamut.inks {regenerate,list,show,check,import}``.

- ``regenerate [--out FILE]``: recompute the shipped reference ink set from the model
  (:mod:`gamut.inks.model`) and write it (default: the shipped file in the package);
- ``list``: the shipped ink sets;
- ``show NAME_OR_PATH``: composites, stacks and a summary of each curve;
- ``check PATH``: validate a file (exit status 2 with the message if it is refused);
- ``import CSV OUT.json``: convert a measured CSV table to a manifest (OUT must not be CSV).

Exit status: 0 done, 1 an output could not be written, 2 bad input, 130 interrupted
(see :mod:`gamut.cli`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from common.atomic import check_file_target

from ..cli import ArgumentParser, check_distinct_output, run_command
from . import SHIPPED_DIR, InkSetError, available_inksets, load_inkset, read_measured_csv, save_inkset
from .model import REFERENCE_NAME, build_reference_inkset


PROG = "python -m gamut.inks"


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m gamut.inks", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("regenerate", help="recompute the shipped reference ink set from the model")
    p.add_argument("--out", type=Path, default=SHIPPED_DIR / f"{REFERENCE_NAME}.json")
    sub.add_parser("list", help="list the shipped ink sets")
    p = sub.add_parser("show", help="describe an ink set")
    p.add_argument("inkset")
    p = sub.add_parser("check", help="validate an ink-set file")
    p.add_argument("path")
    p = sub.add_parser("import", help="convert a measured CSV table to a JSON manifest")
    p.add_argument("csv", type=Path)
    p.add_argument("out", type=Path)
    args = parser.parse_args(argv)
    return run_command(PROG, lambda: _run(args), bad_input=(InkSetError,))


def _run(args: argparse.Namespace) -> int:
    if args.command == "regenerate":
        check_file_target(args.out)  # before the model runs
        out = save_inkset(build_reference_inkset(), args.out)
        print(f"wrote {out.name} ({len(build_reference_inkset())} composites)")
    elif args.command == "list":
        for name in available_inksets():
            print(name)
    elif args.command == "show":
        inks = load_inkset(args.inkset)
        print(f"{inks.name}: {len(inks)} composites, {inks.n_theta} theta_h bins")
        print(f"physical inks (print order): {', '.join(inks.physical)}")
        for name, stack, curve in zip(inks.names, inks.stacks, inks.curves):
            peak = curve.max(axis=0)
            tail = curve[-1]
            print(f"  {name:32s} {'+'.join(stack) or '(paper)':32s} peak {peak.round(3)} at 90deg {tail.round(3)}")
    elif args.command == "check":
        inks = load_inkset(args.path)
        print(f"{args.path}: ok ({len(inks)} composites, {inks.n_theta} bins)")
    elif args.command == "import":
        # The output replaces nothing until it is complete; and it must not be the measured
        # input itself (the resampled manifest would overwrite the measurements).
        check_distinct_output([args.csv], args.out)
        check_file_target(args.out)
        out = save_inkset(read_measured_csv(args.csv), args.out)
        print(f"wrote {out.name}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
