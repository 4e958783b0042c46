"""svBRDF gamut mapping: cluster on 1024 x 1024, gradient on 64 x 64, clip and compress for reference.

Each row runs in a fresh subprocess (``python -c``) so its peak memory (``VmHWM`` of that
process, which includes the interpreter and imports, about 250 MiB) is its own; the time is the
median of ``repeats`` runs inside the subprocess, after one warm-up run on a small copy (numba
and CasADi compile once per process). Inputs are the figure-9 "noise" case (three basis
materials, noisy weights: every pixel distinct) as a *basis document*, so per-pixel curves are
never formed whole (a 1024 x 1024 page of curves would be 2.3 GiB in float64).

Targets: cluster 1024 x 1024 <= 20 s and <= 2 GiB; gradient 64 x 64 <= 60 s.

Letter pages (215.9 x 279.4 mm) with the cluster method and the 57-composite reference ink
set, one run each (issue 15): the PBR example ``gold_and_plastic`` made at letter size (a
document read by bands) and the business card's basis form stretched to the letter page (its
weight maps resampled nearest-neighbour), at 150 and 300 ppi, through
:func:`gamut.svbrdf.stream_svbrdf` with each band checked and dropped as a consumer would (a
300 ppi page's weights alone would be 1.9 GiB in float32); ``cpu_s`` is the mapping's CPU
time (all threads), the figure to compare on a loaded machine. Targets on 2 cores: 150 ppi
<= 10 s, 300 ppi <= 40 s, peak RSS <= 2 GiB.
"""

from __future__ import annotations

import json
import subprocess
import sys

__all__ = ["run", "CASES"]

#: (method, size, params, repeats) per row; ``quick`` shrinks sizes.
CASES = [
    ("clip", 128, {}, 1),
    ("compress", 1024, {}, 3),
    ("cluster", 1024, {}, 3),
    ("gradient", 64, {}, 1),
]

_CHILD = r"""
import json, sys, time
import numpy as np
from benchmarks import median_time
from gamut.svbrdf import map_svbrdf
from gamut.testcases import figure9_cases, figure9_inkset

method, size, params, repeats = json.loads(sys.argv[1])
inks = figure9_inkset()

class Doc:
    def __init__(self, case):
        self.basis_curves = case.basis_curves
        self._w = case.weights
    def basis_weights(self):
        return self._w

doc = Doc(figure9_cases(size, size)["noise"])
small = Doc(figure9_cases(8, 8)["noise"])
map_svbrdf(small, inks, method=method, **params)  # warm-up: compile numba / CasADi plugins
out = {}
def once():
    out["r"] = map_svbrdf(doc, inks, method=method, **params)
seconds = median_time(once, repeats=repeats, warmup=0)
r = out["r"]
w = r.weights.reshape(-1, r.weights.shape[-1])
print(json.dumps({
    "seconds": seconds,
    # VmHWM, not ru_maxrss: Linux keeps ru_maxrss across fork and exec, so a child would
    # report its parent's peak if that were larger
    "peak_mib": next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")) / 1024,
    "convex": bool(np.all(w >= 0) and np.allclose(w.sum(1), 1, atol=1e-5)),
    "stages": {k: round(v, 3) for k, v in r.timings.items()},  # of the last run
    "iterations": r.iterations,
}))
"""


#: (document, ppi) of the letter-page rows; ``quick`` uses 20 ppi.
LETTER_CASES = [("pbr", 150), ("card", 150), ("pbr", 300), ("card", 300)]
LETTER_MM = (215.9, 279.4)

_LETTER_CHILD = r"""
import json, sys, time
import numpy as np
from gamut.document.examples import card, gold_and_plastic
from gamut.inks import load_inkset
from gamut.svbrdf import map_svbrdf

kind, ppi, mm = json.loads(sys.argv[1])
inks = load_inkset("alps-reference")

class Stretched:
    # The card's basis form on another page size: weight maps resampled nearest-neighbour.
    def __init__(self, doc, height, width):
        w = doc.basis_weights()
        rows = np.minimum((np.arange(height) + 0.5) * w.shape[0] / height, w.shape[0] - 1).astype(int)
        cols = np.minimum((np.arange(width) + 0.5) * w.shape[1] / width, w.shape[1] - 1).astype(int)
        self.basis_curves = doc.basis_curves
        self._w = w[rows][:, cols]
    def basis_weights(self):
        return self._w

def make(ppi, mm):
    if kind == "pbr":
        return gold_and_plastic(ppi=ppi, size_mm=tuple(mm))
    h, w = (round(v / 25.4 * ppi) for v in (mm[1], mm[0]))
    return Stretched(card(ppi=150), h, w)

map_svbrdf(make(10, (20.0, 20.0)), inks, method="cluster", seed=0)  # warm-up: numba, CasADi
doc = make(ppi, mm)
t0, c0 = time.perf_counter(), time.process_time()
convex = True
def check(b):
    b = np.asarray(b, dtype=np.float64).reshape(-1, b.shape[-1])
    return bool(np.all(b >= 0) and np.allclose(b.sum(1), 1, atol=1e-5))
try:
    from gamut.svbrdf import stream_svbrdf
except ImportError:  # before the streamed output: the whole result, then checked by bands
    r = map_svbrdf(doc, inks, method="cluster", seed=0)
    shape = r.weights.shape[:2]
    for i in range(0, shape[0], 256):
        convex = convex and check(r.weights[i:i + 256])
    streamed = False
else:  # as a consumer would: each band used (checked) and dropped, never the whole page
    r = stream_svbrdf(doc, inks, method="cluster", seed=0)
    shape = r.shape
    for row0, row1, band in r.bands():
        convex = convex and check(band)
    streamed = True
seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
print(json.dumps({
    "seconds": seconds, "cpu_seconds": cpu, "streamed": streamed, "shape": list(shape), "convex": convex,
    "peak_mib": next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")) / 1024,
    "stages": {k: round(v, 3) for k, v in r.timings.items()},
}))
"""


def _run_letter(kind: str, ppi: float) -> dict:
    proc = subprocess.run([sys.executable, "-c", _LETTER_CHILD, json.dumps([kind, ppi, LETTER_MM])],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"svbrdf letter benchmark child ({kind}, {ppi} ppi) failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _run_child(method: str, size: int, params: dict, repeats: int) -> dict:
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps([method, size, params, repeats])],
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"svbrdf benchmark child ({method}, {size}) failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> list[dict]:
    """Rows: method, size, median seconds, peak MiB, stage times, target."""
    rows = []
    targets = {("cluster", 1024): "<= 20 s, <= 2048 MiB", ("gradient", 64): "<= 60 s"}
    for method, size, params, repeats in CASES:
        if quick:
            size, repeats = min(size, 16 if method == "gradient" else 64), 1
        res = _run_child(method, size, params, repeats)
        rows.append({
            "method": method,
            "pixels": f"{size}x{size}",
            "median_s": res["seconds"],
            "peak_mib": res["peak_mib"],
            "convex": res["convex"],
            "stages": " ".join(f"{k}={v:.2f}" for k, v in res["stages"].items()),
            "target": targets.get((method, size), ""),
        })
    for kind, ppi in LETTER_CASES:
        if quick:
            if ppi != 150:
                continue
            ppi = 20
        res = _run_letter(kind, ppi)
        h, w = res["shape"]
        rows.append({
            "method": f"cluster, letter {kind} {ppi} ppi" + (", streamed" if res.get("streamed") else ""),
            "pixels": f"{w}x{h}",
            "median_s": res["seconds"],
            "cpu_s": res.get("cpu_seconds"),
            "peak_mib": res["peak_mib"],
            "convex": res["convex"],
            "stages": " ".join(f"{k}={v:.2f}" for k, v in res["stages"].items()),
            "target": "<= 10 s, <= 2048 MiB" if ppi == 150 else ("<= 40 s, <= 2048 MiB" if ppi == 300 else ""),
        })
    return rows
