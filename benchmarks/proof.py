"""What a proof costs: ``printerctl proof`` of a letter page, stage by stage.

A letter page (8.5 x 11 in) of the PBR gold-and-plastic example at 150 ppi (1275 x 1650
pixels) proofed on the embedded default printer (the reference ink set at 150 dpi, the
default cluster mapping) by :func:`printerd.proof.make_proof`, in this process, one run.
Rows: the proof's own stage timings (``validate``, ``map`` with the default, ``halftone``
to the separation folder, ``render`` of the pictures, of which ``printed`` is the page read
back from its dots and HVS-filtered and ``clip`` the clipping shown beside the default) and
the total. Jobs without a proof pay none of it: the daemon's pipeline makes no proof
(``python -m benchmarks pipeline``). ``--quick``: a 1 x 1.3 in page at 50 ppi.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

__all__ = ["run"]

_LETTER_MM = (215.9, 279.4)


def run(quick: bool = False) -> list[dict]:
    from gamut.document import save
    from gamut.document.examples import gold_and_plastic
    from printerd.proof import make_proof

    size_mm, ppi = ((25.4, 33.0), 50.0) if quick else (_LETTER_MM, 150.0)
    tmp = Path(tempfile.mkdtemp(prefix="printerd-bench-proof-"))
    try:
        doc = tmp / "letter.svbrdf"
        save(gold_and_plastic(ppi=ppi, size_mm=size_mm), doc)
        t0 = time.perf_counter()
        result = make_proof(doc, tmp / "proof")
        total = time.perf_counter() - t0
        timings = result.report["timings_s"]
        page = f"{'1 x 1.3 in' if quick else 'letter'} {ppi:g} ppi"
        rows = [{"page": page, "stage": stage, "seconds": float(seconds)} for stage, seconds in timings.items()]
        rows.append({"page": page, "stage": "total", "seconds": round(total, 3)})
        return rows
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
