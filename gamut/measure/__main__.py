"""Command line: ``python -m gamut.measure {read,measure,fit}``.

- ``read FILE [--geometry G]``: summarise an instrument file (patches, geometries,
  ``theta_h`` range) or refuse it with one line;
- ``measure --inkset NAME_OR_PATH | --true-seed S, --instrument ma12|gonio --noise N
  [--seed K] --out FILE.cxf|FILE.txt``: the virtual instrument (:mod:`.instrument`)
  measures one patch per composite and writes CxF3 or CGATS.17;
- ``fit FILE... --out SET.json [--like alps-reference] [--space log|cbrt] [--chart NAME]
  [--geometry G]``: fit an ink set to the measurements (:mod:`.fit`) and write a
  ``printerd-inkset`` manifest with provenance; composites the data cannot constrain are
  listed on stderr.

Exit status: 0 done, 1 an output could not be written, 2 bad input, 130 interrupted
(see :mod:`gamut.cli`).
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

import numpy as np

from common.atomic import check_file_target

from ..cli import ArgumentParser, check_distinct_output, run_command
from ..inks import InkSetError, load_inkset, save_inkset
from . import MeasurementError, concatenate, read_measurements
from .fit import FIT_SPACES, fit_inkset
from .instrument import INSTRUMENTS, measure_inkset, write_measurement
from .truth import true_inkset

PROG = "python -m gamut.measure"


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("read", help="summarise an instrument file")
    p.add_argument("file", type=Path)
    p.add_argument("--geometry", help="geometry of tables that state none (e.g. 45:0)")
    p = sub.add_parser("measure", help="virtual instrument: measure an ink set's patches")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--inkset", help="ink set measured (name or file)")
    src.add_argument("--true-seed", type=int, help="measure the perturbed true inks of this seed")
    p.add_argument("--instrument", choices=sorted(INSTRUMENTS), required=True)
    p.add_argument("--noise", type=float, default=0.01, help="relative noise per reading (default 0.01)")
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--out", type=Path, required=True, help=".cxf (CxF3) or .txt (CGATS.17)")
    p = sub.add_parser("fit", help="fit an ink set to instrument files")
    p.add_argument("files", type=Path, nargs="+")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--like", default="alps-reference", help="the printer's ink set (composites, stacks)")
    p.add_argument("--space", choices=sorted(FIT_SPACES), default="log")
    p.add_argument("--chart", default="", help="chart name recorded in the provenance")
    p.add_argument("--geometry", help="geometry of tables that state none (e.g. 45:0)")
    args = parser.parse_args(argv)
    return run_command(PROG, lambda: _run(args), bad_input=(InkSetError, MeasurementError))


def _read(path: Path, geometry: str | None):
    options = {"geometry": geometry} if geometry and path.suffix.lower() in (".ti3", ".txt", ".cgats") else {}
    return read_measurements(path, **options)


def _run(args: argparse.Namespace) -> int:
    if args.command == "read":
        s = _read(args.file, args.geometry)
        print(f"{s.source}: {len(s)} samples, {len(s.composites())} composites, "
              f"{len(set(s.geometry))} geometries, theta_h {s.theta_h.min():.1f}..{s.theta_h.max():.1f} deg")
    elif args.command == "measure":
        if args.noise < 0 or not np.isfinite(args.noise):
            raise ValueError(f"--noise: must be a non-negative number, got {args.noise}")
        check_file_target(args.out)
        inks = true_inkset(args.true_seed, n_theta=720) if args.true_seed is not None else load_inkset(args.inkset)
        values = measure_inkset(inks, args.instrument, args.noise, np.random.default_rng(args.seed))
        date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        out = write_measurement(args.out, inks, args.instrument, values, date)
        print(f"wrote {out.name} ({len(inks)} patches x {values.shape[0]} geometries)")
    elif args.command == "fit":
        check_distinct_output(args.files, args.out)
        check_file_target(args.out)
        samples = concatenate([_read(f, args.geometry) for f in args.files])
        result = fit_inkset(samples, load_inkset(args.like), space=args.space,
                            provenance={"chart": args.chart} if args.chart else None)
        save_inkset(result.inkset, args.out)
        worst = max(result.fits, key=lambda f: f.residual)
        print(f"wrote {args.out.name} ({len(result.fits)} composites; worst residual {worst.residual:.4f} "
              f"({args.space}) for {worst.name})")
        for name, why in result.unconstrained.items():
            print(f"{PROG}: {name}: not constrained by the data: {why}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
