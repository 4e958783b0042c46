"""Fidelity under real light: MERL documents mapped by clip, cluster (default) and gradient, scored on renders.

Documents built from measured MERL materials (the reference data folder's ``merl/``:
``PRINTERD_DATA`` or ``shared/data`` beside the checkout), far out of gamut: two-region
edges, a disk on a ground, stripes, text-like strokes, smooth blends and three-region
layouts (:data:`DOCUMENTS`), each on the full 57-composite ``alps-reference`` set and on it
without silver and gold foil. Each mapping and its target are rendered as flat sheets under
the folder's HDR maps (:data:`ENVMAPS`, 3 tilts x 8 azimuths each) and scored without the
1/f metric (:mod:`gamut.fidelity`): SSIM of L*, region contrast kept, CIEDE2000, halo and
ripple. Rows: one per document, gamut and method, then one summary row per gamut and method
against clipping (SSIM higher in what share of the cases, median contrast kept, mean
CIEDE2000 over clipping's, the largest ripple on the blends).

The gradient method runs in a child process with a time cap (:data:`GRADIENT_SECONDS`); a
case that does not finish is a row with ``finished`` false. ``--quick``: three small
documents, the full set, one map, 2 x 2 views, clip and cluster; its rows are checked by
``tests/test_fidelity.py``.

Targets (the default against clipping, both gamuts, >= 14 documents each): SSIM higher in
>= 75 % of the cases, median contrast kept >= 15 points above clipping's, mean CIEDE2000
<= 1.25x clipping's, no ripple over 1 L* on the blends.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["run", "METHODS", "DOCUMENTS", "ENVMAPS", "GAMUTS", "FidelityDocument", "build_document", "data_folder",
           "GRADIENT_SECONDS"]

#: Environment maps of the renders (names in the data folder's ``envmaps/``).
ENVMAPS = ("uffizi.hdr", "grace.hdr", "pisa.hdr", "studio_small_03_1k.hdr")
#: Working width of the maps (energy-preserving downsample).
ENV_WIDTH = 256
#: Gamuts: name -> physical inks removed from ``alps-reference``.
GAMUTS = {"57 composites": (), "no foil": ("silver", "gold")}
#: Seconds the gradient method may take per case (in a child process).
GRADIENT_SECONDS = 60.0

#: (name, layout, materials): layouts of :func:`build_document`.
DOCUMENTS = (
    ("bronze|gold paint", "edge", ("alum-bronze", "gold-metallic-paint")),
    ("blue|red metallic", "edge", ("blue-metallic-paint", "red-metallic-paint")),
    ("chrome|aluminium", "edge", ("chrome", "aluminium")),
    ("red phenolic disk", "disk", ("black-phenolic", "specular-red-phenolic")),
    ("gold disk on silver", "disk", ("silver-metallic-paint2", "gold-metallic-paint3")),
    ("ss440/hematite stripes", "stripes", ("ss440", "hematite")),
    ("red paint/maroon stripes", "stripes", ("dark-red-paint", "maroon-plastic")),
    ("gold strokes on bronze", "strokes", ("alum-bronze", "two-layer-gold")),
    ("obsidian strokes", "strokes", ("black-phenolic", "black-obsidian")),
    ("acrylic->ss440 blend", "blend", ("blue-acrylic", "ss440")),
    ("green->gold paint blend", "blend", ("green-metallic-paint2", "gold-metallic-paint3")),
    ("chrome->hematite blend", "blend", ("chrome", "hematite")),
    ("paints, three regions", "three", ("color-changing-paint1", "pearl-paint", "purple-paint")),
    ("metals, three regions", "three", ("aluminium", "alum-bronze", "two-layer-gold")),
)
QUICK_DOCUMENTS = (DOCUMENTS[2], DOCUMENTS[9])


@dataclass
class FidelityDocument:
    """A test document: curves (H, W, n_theta, 3), region labels (H, W), blend or not."""

    name: str
    layout: str
    curves: np.ndarray
    labels: np.ndarray

    @property
    def blend(self) -> bool:
        return self.layout == "blend"


def data_folder() -> Path | None:
    """The reference data folder (``PRINTERD_DATA``, else ``shared/data`` beside the checkout)."""
    env = os.environ.get("PRINTERD_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[2] / "shared" / "data")
    for c in candidates:
        if (c / "merl").is_dir() and (c / "envmaps").is_dir():
            return c
    return None


def _layout(layout: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Weights (H, W, M) of a layout of M materials and its region labels."""
    y, x = np.mgrid[0:size, 0:size] + 0.5
    u, v = x / size, y / size
    if layout == "edge":
        lab = (u > 0.5).astype(np.int64)
    elif layout == "disk":
        lab = ((u - 0.5) ** 2 + (v - 0.5) ** 2 <= 0.3 ** 2).astype(np.int64)
    elif layout == "stripes":
        lab = (np.floor(u * 6) % 2).astype(np.int64)
    elif layout == "strokes":  # three horizontal bars and two vertical strokes of 1/12 width
        lab = np.zeros((size, size), np.int64)
        bar = max(1, size // 12)
        for r in (0.25, 0.5, 0.75):
            lab[int(r * size):int(r * size) + bar, size // 8: 7 * size // 8] = 1
        for c in (0.3, 0.65):
            lab[size // 8: 7 * size // 8, int(c * size):int(c * size) + bar] = 1
    elif layout == "three":
        lab = np.where(u < 1 / 3, 0, np.where(v < 0.5, 1, 2)).astype(np.int64)
    elif layout == "blend":
        # along x, with a slight wave down the rows so that every pixel is distinct (more
        # distinct pixels than the cluster method's quantisation cells)
        t = np.clip((u - 0.1) / 0.8 + 0.04 * np.sin(2 * np.pi * v), 0, 1)
        w = np.stack([1 - t, t], axis=-1)
        lab = np.digitize(u, [0.25, 0.75]).astype(np.int64)
        return w, lab
    else:
        raise KeyError(layout)
    m = int(lab.max()) + 1
    return np.eye(m)[lab], lab


def build_document(name: str, layout: str, materials, size: int, data: Path, n_theta: int = 90) -> FidelityDocument:
    """A :class:`FidelityDocument` of MERL ``materials`` (slice names) in ``layout``."""
    from gamut.merl import read_merl_slice

    bases = np.stack([read_merl_slice(data / "merl" / f"{m}.slice", n_theta=n_theta) for m in materials])
    weights, labels = _layout(layout, size)
    return FidelityDocument(name, layout, np.tensordot(weights, bases, axes=(-1, 0)), labels)


_GRADIENT_CHILD = r"""
import sys, numpy as np
from gamut.inks import load_inkset
from gamut.svbrdf import map_svbrdf
curves_path, out_path, removed = sys.argv[1], sys.argv[2], sys.argv[3:]
inks = load_inkset("alps-reference")
if removed:
    inks = inks.without(*removed)
r = map_svbrdf(np.load(curves_path), inks, method="gradient")
np.save(out_path, r.weights)
"""


def _gradient(curves: np.ndarray, removed: tuple[str, ...], seconds: float) -> np.ndarray | None:
    """The gradient method's weights in a child process, or None past ``seconds``."""
    with tempfile.TemporaryDirectory(prefix="fidelity-") as tmp:
        cpath, wpath = Path(tmp) / "curves.npy", Path(tmp) / "weights.npy"
        np.save(cpath, curves)
        try:
            subprocess.run([sys.executable, "-c", _GRADIENT_CHILD, str(cpath), str(wpath), *removed],
                           timeout=seconds, check=True, capture_output=True)
        except subprocess.TimeoutExpired:
            return None
        return np.load(wpath)


#: (row label, method, parameters): ``cluster`` is the default (``map_svbrdf``'s), ``paper``
#: the cluster method with the paper's objective (no guard, alpha 4).
METHODS = (("clip", "clip", {}), ("cluster", "cluster", {}),
           ("paper", "cluster", {"guard": None, "hue_guard": None}), ("gradient", "gradient", {}))


def _summary(rows: list[dict]) -> list[dict]:
    out = []
    for gamut in dict.fromkeys(r["gamut"] for r in rows):
        clip = {r["document"]: r for r in rows if r["gamut"] == gamut and r["method"] == "clip"}
        for method in dict.fromkeys(r["method"] for r in rows):
            mine = [r for r in rows if r["gamut"] == gamut and r["method"] == method and r["finished"]]
            if not mine:
                continue
            pairs = [(r, clip[r["document"]]) for r in mine]
            ripples = [r["ripple"] for r in mine if not np.isnan(r["ripple"])]
            halos = [r["halo"] - c["halo"] for r, c in pairs if not np.isnan(r["halo"])]
            out.append({
                "document": f"summary ({len(mine)} finished)", "gamut": gamut, "method": method, "finished": True,
                "ssim": float(np.mean([r["ssim"] for r in mine])),
                "contrast_kept": float(np.median([r["contrast_kept"] for r in mine])),
                "delta_e00": float(np.mean([r["delta_e00"] for r in mine])),
                "halo": float(max(halos)) if halos else float("nan"),
                "ripple": float(max(ripples)) if ripples else float("nan"),
                "ssim_above_clip": float(np.mean([r["ssim"] > c["ssim"] for r, c in pairs])),
                "contrast_over_clip_points": 100.0 * float(np.median([r["contrast_kept"] for r in mine])
                                                           - np.median([c["contrast_kept"] for _, c in pairs])),
                "delta_e00_over_clip": float(np.mean([r["delta_e00"] for r in mine])
                                             / np.mean([c["delta_e00"] for _, c in pairs])),
                "seconds": float(sum(r["seconds"] for r in mine)),
            })
    return out


def run(quick: bool = False, methods: tuple[str, ...] | None = None) -> list[dict]:
    """Rows as described in the module docstring; ``methods`` (labels of :data:`METHODS`)
    defaults to clip and cluster with ``quick``, to all of them otherwise."""
    from gamut.envmap import downsample, read_envmap
    from gamut.fidelity import render_sheets, score_sheets, sheet_kernels, sheet_views
    from gamut.inks import load_inkset
    from gamut.svbrdf import map_svbrdf

    data = data_folder()
    if data is None:
        raise RuntimeError("fidelity: no reference data folder (set PRINTERD_DATA to a folder with merl/ and envmaps/)")
    size = 10 if quick else 32
    documents = QUICK_DOCUMENTS if quick else DOCUMENTS
    gamuts = dict(list(GAMUTS.items())[:1]) if quick else GAMUTS
    envmaps = ENVMAPS[:1] if quick else ENVMAPS
    base = load_inkset("alps-reference")
    kernels = []
    for name in envmaps:
        env = downsample(read_envmap(data / "envmaps" / name), 64 if quick else ENV_WIDTH)
        views = sheet_views(env, tilts=(40.0,) if quick else (20.0, 45.0, 70.0), n_azimuths=2 if quick else 8)
        kernels.append(sheet_kernels(env, views, base.n_theta))
    kernels = np.concatenate(kernels)
    if methods is None:
        methods = ("clip", "cluster") if quick else tuple(m[0] for m in METHODS)
    chosen = [m for m in METHODS if m[0] in methods]
    rows = []
    for gamut, removed in gamuts.items():
        inks = base.without(*removed) if removed else base
        for name, layout, materials in documents:
            doc = build_document(name, layout, materials, size, data, base.n_theta)
            target = render_sheets(doc.curves, kernels)
            for label, method, params in chosen:
                t0 = time.perf_counter()
                if method == "gradient":
                    weights = _gradient(doc.curves, removed, GRADIENT_SECONDS)
                else:
                    weights = map_svbrdf(doc.curves, inks, method=method, **params).weights
                seconds = time.perf_counter() - t0
                row = {"document": name, "gamut": gamut, "method": label, "finished": weights is not None}
                if weights is None:
                    row.update(ssim=float("nan"), contrast_kept=float("nan"), delta_e00=float("nan"),
                               halo=float("nan"), ripple=float("nan"))
                else:
                    mapped = np.tensordot(np.asarray(weights, np.float64), inks.curves, axes=(-1, 0))
                    s = score_sheets(target, render_sheets(mapped, kernels), doc.labels, blend=doc.blend)
                    row.update(ssim=s.ssim, contrast_kept=s.contrast_kept, delta_e00=s.delta_e00, halo=s.halo,
                               ripple=s.ripple)
                row["seconds"] = seconds
                rows.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    return _summary(rows) + rows
