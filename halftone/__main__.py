"""Command line: halftone a weights array into a separation folder.

    python -m halftone WEIGHTS.npy OUT_FOLDER [--inkset alps-reference] [--method ostromoukhov]
        [--document-ppi 150] [--dpi 600] [--limit white=0.8 ...] [--band-rows 64]

WEIGHTS.npy holds per-pixel composite weights (H, W, N) at the document resolution, N the
ink set's composites; it is memory-mapped and read band by band.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from . import DIFFUSION_METHODS, SeparationWriter, stream_halftone
from .resample import RESAMPLE_METHODS, printer_shape, resample_bands


def _limit(text: str) -> tuple[str, float]:
    ink, sep, cap = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return ink, float(cap)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--limit {text!r}: expected INK=CAP, e.g. white=0.8") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m halftone", description=__doc__.splitlines()[0])
    parser.add_argument("weights", help="(H, W, N) composite weights, .npy")
    parser.add_argument("out", help="separation folder to write")
    parser.add_argument("--inkset", default="alps-reference", help="ink set name or file (gamut.inks)")
    parser.add_argument("--method", default="ostromoukhov", choices=sorted(DIFFUSION_METHODS))
    parser.add_argument("--resample", default="bilinear", choices=RESAMPLE_METHODS)
    parser.add_argument("--document-ppi", type=float, default=150.0)
    parser.add_argument("--dpi", type=float, default=600.0)
    parser.add_argument("--limit", type=_limit, action="append", default=[],
                        help="coverage cap of a physical ink, INK=CAP (repeatable)")
    parser.add_argument("--band-rows", type=int, default=64)
    args = parser.parse_args(argv)
    try:
        from gamut.inks import load_inkset

        inkset = load_inkset(args.inkset)
        try:
            weights = np.load(args.weights, mmap_mode="r")
        except (OSError, ValueError) as exc:
            raise ValueError(f"{args.weights}: cannot read as .npy: {exc}") from None
        if weights.ndim != 3:
            raise ValueError(f"{args.weights}: weights must have shape (H, W, N); got {weights.shape}")
        shape = printer_shape(weights.shape[:2], args.document_ppi, args.dpi)
        bands = resample_bands(weights, shape, band_rows=args.band_rows, method=args.resample)
        metadata = {"inkset": args.inkset, "method": args.method, "limits": dict(args.limit)}
        # Bands go to disk as they are made: memory stays at one band, whatever the page.
        with SeparationWriter(args.out, inkset.physical, shape[1], shape[0],
                              dpi=(args.dpi, args.dpi), metadata=metadata) as writer:
            for band in stream_halftone(bands, inkset, method=args.method,
                                        limits=dict(args.limit)):
                writer.write_band(band.planes)
        folder = writer.folder
    except (KeyError, ValueError, OSError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"python -m halftone: {message}", file=sys.stderr)
        return 2
    print(f"{folder}: {shape[1]} x {shape[0]} dots, {len(inkset.physical)} separations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
