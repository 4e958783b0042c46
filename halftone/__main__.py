"""Command line: halftone a weights array into a separation folder.

    python -m halftone WEIGHTS.npy OUT_FOLDER [--inkset alps-reference] [--method ostromoukhov]
        [--document-ppi 150] [--dpi 600] [--limit white=0.8 ...] [--band-rows 64]

WEIGHTS.npy holds per-pixel composite weights (H, W, N) at the document resolution, N the
ink set's composites; it is memory-mapped and read band by band.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from gamut.cli import ArgumentParser, BadInput, positive_int, run_command

from . import DIFFUSION_METHODS, SeparationFolderError, SeparationWriter, replacing_folder, stream_halftone
from .resample import RESAMPLE_METHODS, printer_shape, resample_bands


PROG = "python -m halftone"


def _limit(text: str) -> tuple[str, float]:
    ink, sep, cap = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return ink, float(cap)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--limit {text!r}: expected INK=CAP, e.g. white=0.8") from None


def _load_weights(path: str) -> np.ndarray:
    """Memory-map the weights, refusing what is not a real (H, W, N) .npy with one line."""
    if not path:
        raise BadInput("weights: an empty file name")
    p = Path(path)
    if not p.is_file():
        raise BadInput(f"{path}: cannot read as .npy: no such file")
    if p.stat().st_size == 0:
        raise BadInput(f"{path}: empty file (0 bytes), expected a .npy array")
    with p.open("rb") as fh:
        magic = fh.read(6)
    if magic.startswith(b"PK"):
        raise BadInput(f"{path}: a .npz archive; give one array saved with numpy.save (.npy)")
    if magic != b"\x93NUMPY":
        raise BadInput(f"{path}: not a .npy file (no NumPy header)")
    try:
        weights = np.load(p, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        reason = "holds Python objects, not numbers" if "allow_pickle" in str(exc) else str(exc)
        raise BadInput(f"{path}: cannot read as .npy: {reason}") from None
    if not np.issubdtype(weights.dtype, np.floating) and not np.issubdtype(weights.dtype, np.integer):
        raise BadInput(f"{path}: weights must be real numbers; got dtype {weights.dtype}")
    if weights.ndim != 3:
        raise BadInput(f"{path}: weights must have shape (H, W, N); got {weights.shape}")
    if 0 in weights.shape:
        raise BadInput(f"{path}: weights are empty, shape {weights.shape}")
    return weights


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("weights", help="(H, W, N) composite weights, .npy")
    parser.add_argument("out", help="separation folder to write (replaced only once complete)")
    parser.add_argument("--inkset", default="alps-reference", help="ink set name or file (gamut.inks)")
    parser.add_argument("--method", default="ostromoukhov", choices=sorted(DIFFUSION_METHODS))
    parser.add_argument("--resample", default="bilinear", choices=RESAMPLE_METHODS)
    parser.add_argument("--document-ppi", type=float, default=150.0)
    parser.add_argument("--dpi", type=float, default=600.0)
    parser.add_argument("--limit", type=_limit, action="append", default=[],
                        help="coverage cap of a physical ink, INK=CAP (repeatable)")
    parser.add_argument("--band-rows", type=positive_int, default=64)
    args = parser.parse_args(argv)
    return run_command(PROG, lambda: _run(args), bad_input=(SeparationFolderError,))


def _run(args: argparse.Namespace) -> int:
    from gamut.inks import load_inkset

    if not args.out:
        raise BadInput("out: an empty folder name")
    inkset = load_inkset(args.inkset)
    weights = _load_weights(args.weights)
    shape = printer_shape(weights.shape[:2], args.document_ppi, args.dpi)
    metadata = {"inkset": args.inkset, "method": args.method, "limits": dict(args.limit)}
    # The folder is written under a temporary name and renamed into place when complete: a
    # failed or interrupted run leaves a previous job at OUT as it was.
    with replacing_folder(args.out) as folder:
        bands = resample_bands(weights, shape, band_rows=args.band_rows, method=args.resample)
        # Bands go to disk as they are made: memory stays at one band, whatever the page.
        with SeparationWriter(folder, inkset.physical, shape[1], shape[0],
                              dpi=(args.dpi, args.dpi), metadata=metadata) as writer:
            try:
                for band in stream_halftone(bands, inkset, method=args.method,
                                            limits=dict(args.limit)):
                    writer.write_band(band.planes)
            except SeparationFolderError:
                raise
            except ValueError as exc:  # the weights' values (NaN, the ink count): name the file
                raise BadInput(f"{args.weights}: {exc}") from None
    print(f"{args.out}: {shape[1]} x {shape[0]} dots, {len(inkset.physical)} separations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
