"""svBRDF documents: streaming a 4096^2 PBR page band by band (peak RSS vs the full curve array).

Each case writes a document into a temporary directory, then a fresh Python subprocess
loads it (``gamut.document.load``, which also streams every map once to check its values)
and iterates all bands of curves with ``Document.iter_bands``. The child reports its own
peak resident set size (``getrusage``), so the number includes the interpreter, numpy,
OpenImageIO and the JIT, and is compared with the size the whole page's float64 curves
would take. Cases:

- ``pbr``: the brushed-gold / blue-plastic texture set of :mod:`gamut.document.examples`
  (8-bit sRGB base colour, packed 8-bit metallic-roughness);
- ``pbr-noise``: every texel distinct (random base colour, metallic and roughness), the
  worst case for the per-band evaluation of distinct texels, on a smaller page;
- ``basis``: the business card's four materials with 16-bit weights, same page as ``pbr``.

``pbr`` and ``basis`` are also iterated with float32 bands (``iter_bands(dtype=float32)``);
``full_curves`` is always the float64 size.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["run"]

# Peak RSS is read from /proc/self/status (VmHWM): getrusage's ru_maxrss would include the
# parent's resident size, which Linux carries into a forked child across exec.
_CHILD = r"""
import json, sys, time
def hwm_kib():
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
from gamut.document import load
rss0 = hwm_kib()
t0 = time.perf_counter()
doc = load(sys.argv[1])
t1 = time.perf_counter()
doc.curves_band(0, 1)  # compiles the reflectance kernels, so the loop below times steady work
tw = time.perf_counter()
t1, first_band = tw, tw - t1
bands = 0
rows = 0
checksum = 0.0
for y0, curves in doc.iter_bands(dtype=sys.argv[2]):
    bands += 1
    rows += curves.shape[0]
    checksum += float(curves[0, 0, 0, 0])
t2 = time.perf_counter()
assert rows == doc.height
print(json.dumps({"load_s": t1 - t0 - first_band, "first_row_s": first_band, "iterate_s": t2 - t1, "bands": bands, "rows_per_band": doc.default_rows(),
                  "rss_start_kib": rss0, "peak_rss_kib": hwm_kib()}))
"""


def _pbr(size: int):
    from gamut.document.examples import gold_and_plastic

    ppi = 600.0
    return gold_and_plastic(ppi=ppi, size_mm=(size * 25.4 / ppi, size * 25.4 / ppi))


def _pbr_noise(size: int):
    from gamut.document import Page, pbr_document

    rng = np.random.default_rng(1)
    return pbr_document(Page.from_pixels(size, size, 600), base_color=rng.integers(0, 256, (size, size, 3), np.uint8),
                        metallic_roughness=rng.integers(0, 256, (size, size, 3), np.uint8))


def _basis(size: int):
    from gamut.document import basis_document
    from gamut.document.examples import card

    small = card(ppi=300)  # its materials and weights, tiled to the benchmark's page
    weights = small.image_pixels("maps/weights.png")
    reps = (-(-size // weights.shape[0]), -(-size // weights.shape[1]), 1)
    tiled = np.tile(weights, reps)[:size, :size]
    mats = {m.name: (m.model, dict(m.params)) for m in small.materials}
    from gamut.document import Page

    return basis_document(Page.from_pixels(size, size, 600), mats, tiled)


def _measure(name: str, build, size: int, repeats: int, dtypes: tuple[str, ...] = ("float64",)) -> list[dict]:
    from gamut.document import save

    with tempfile.TemporaryDirectory(prefix="bench-document-") as tmp:
        path = Path(tmp) / f"{name}.svbrdf"
        t0 = time.perf_counter()
        doc = build(size)
        save(doc, path)
        write_s = time.perf_counter() - t0
        n_theta = doc.n_theta
        del doc
        file_mib = path.stat().st_size / 2**20
        return [_row(name, path, size, n_theta, repeats, dtype, write_s, file_mib) for dtype in dtypes]


def _row(name: str, path: Path, size: int, n_theta: int, repeats: int, dtype: str, write_s: float,
         file_mib: float) -> dict:
    runs = []
    for _ in range(repeats):
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(path), dtype], capture_output=True, text=True,
                              check=True)
        runs.append(json.loads(proc.stdout))
    med = lambda key: statistics.median(r[key] for r in runs)  # noqa: E731
    full_curve_bytes = size * size * n_theta * 3 * 8  # float64, whatever the bands' dtype
    peak = med("peak_rss_kib") * 1024
    return {
        "case": name,
        "dtype": dtype,
        "pixels": f"{size}x{size}",
        "file_MiB": round(file_mib, 2),
        "write_s": write_s,
        "load_check_s": med("load_s"),
        "first_row_s": med("first_row_s"),
        "iterate_s": med("iterate_s"),
        "bands": runs[0]["bands"],
        "rows_per_band": runs[0]["rows_per_band"],
        "bands_per_s": runs[0]["bands"] / med("iterate_s"),
        "Mpixel_per_s": size * size / med("iterate_s") / 1e6,
        "full_curves_GB": full_curve_bytes / 1e9,
        "full_curves_GiB": full_curve_bytes / 2**30,
        "start_rss_MiB": med("rss_start_kib") / 1024,
        "peak_rss_MiB": peak / 2**20,
        "peak_over_full": peak / full_curve_bytes,
    }


def run(quick: bool = False) -> list[dict]:
    """Rows for the ``pbr`` and ``basis`` cases (float64 and float32 bands) and ``pbr-noise``.

    ``quick``: 512^2 and 256^2 pages, one run each.
    """
    size = 512 if quick else 4096
    noise = 256 if quick else 1024
    repeats = 1 if quick else 3
    return (_measure("pbr", _pbr, size, repeats, ("float64", "float32"))
            + _measure("pbr-noise", _pbr_noise, noise, repeats)
            + _measure("basis", _basis, size, repeats, ("float64", "float32")))
