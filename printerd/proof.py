"""``printerctl proof FILE --out DIR``: what the printer would make of a document, without a daemon.

Runs the daemon's own stages (:mod:`printerd.pipeline`: validate, map, halftone) in this
process, with the settings of a configured printer (``--config FILE [--printer NAME]``) or
of the embedded default printer, and writes into ``DIR``:

``proof.png``
    The proof sheet (:mod:`gamut.proofsheet`): a row per light (the 1/f environment, a
    point light at the camera), the document on a cylinder: target | mapped with the
    default method (continuous tone) | printed (the separations' dots through the HVS
    filter, :mod:`printerd.appearance`) | the Delta E map of printed against target under
    the row's light | per-pixel clipping (continuous) beside the default; captions give
    Delta E against the target and the region contrast kept (:func:`compare`).
``delta-e.png``
    The Delta E (1/f) map of the default mapping against the target, larger.
``separations/``
    The separation folder (one 1-bit plane per physical ink), exactly what a printer is
    sent; the same settings and seed give the same dots as the daemon's job.
``report.md``, ``report.json``
    The document, ink set, settings, per-stage timings, Delta E statistics, the
    comparison's numbers (mapped and printed against the target per light, contrast kept)
    and the files.

Pictures are made from the document reduced to at most ``--proof-width`` pixels across by
area averaging (rendering is linear in the curves, so this is the exact box filter), and
the Delta E map is measured on that reduced grid. Every file is written under a temporary
name and renamed into place (:mod:`common.atomic`), so ``DIR`` never holds a half-written
file; ``DIR`` must be missing, empty or a previous proof, and is checked with every file it
would replace before any work (:func:`check_proof_target`). A progress bar is shown when
stdout is a terminal.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import atomic

__all__ = ["ProofSettings", "ProofResult", "make_proof", "add_parser", "check_proof_target", "is_proof_folder",
           "PROOF_FILES", "DEFAULT_DPI", "DEFAULT_INKSET"]

#: The embedded default printer's ink set and resolution (``printerd serve`` without a config).
DEFAULT_INKSET = "alps-reference"
DEFAULT_DPI = 150.0
#: Largest proof tile width (document pixels after area averaging).
DEFAULT_PROOF_WIDTH = 384


@dataclass(frozen=True)
class ProofSettings:
    """What :func:`make_proof` does. ``mapping`` and ``halftone`` are
    :class:`printerd.pipeline.MapSettings` and :class:`~printerd.pipeline.HalftoneSettings`
    (their defaults are the daemon's)."""

    inkset: str = DEFAULT_INKSET
    dpi: float = DEFAULT_DPI
    mapping: Any = None
    halftone: Any = None
    proof_width: int = DEFAULT_PROOF_WIDTH
    separations: bool = True


@dataclass
class ProofResult:
    """What :func:`make_proof` wrote: the report (as in ``report.json``) and the paths."""

    out: Path
    report: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)


#: The files :func:`make_proof` writes into its folder (``separations/`` besides).
PROOF_FILES = ("proof.png", "delta-e.png", "report.json", "report.md")


def is_proof_folder(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a proof :func:`make_proof` wrote: its ``report.json`` lists
    itself among the proof's files. What ``--out`` may name when it is not empty."""
    report = atomic.read_manifest(Path(folder) / "report.json")
    return isinstance(report, dict) and isinstance(report.get("files"), dict) \
        and report["files"].get("report_json") == "report.json"


def check_proof_target(out: str | os.PathLike) -> None:
    """Refuse, before any work, a ``--out`` that is not ours to write into.

    ``out`` must be missing, empty or a previous proof (:func:`is_proof_folder`); each file
    the proof replaces must be a regular file or absent, and ``separations/`` a separation
    folder or absent (:func:`common.atomic.check_output_folder`).

    Raises
    ------
    common.atomic.OutputError
        Naming the folder or file refused.
    """
    from halftone.folder import is_separation_folder

    atomic.check_output_folder(out, is_proof_folder, "a proof folder (printerctl proof's report.json)",
                               files=PROOF_FILES,
                               folders=[("separations", is_separation_folder, "a separation folder")])


def reduced_curves(doc, factor: int):
    """The document's curves area-averaged over ``factor x factor`` blocks, read by bands."""
    import numpy as np

    from gamut.proofsheet import area_average

    rows = factor * max(1, 16 // factor)
    parts = [area_average(band, factor).astype(np.float64) for _, band in doc.iter_bands(rows=rows)]
    return np.concatenate(parts, axis=0)


def make_proof(document: str | os.PathLike, out: str | os.PathLike, settings: ProofSettings = ProofSettings(),
               progress: Callable[[str, float, str], None] | None = None, title: str | None = None) -> ProofResult:
    """Map, halftone and render ``document`` into the folder ``out`` (created if missing).

    Parameters
    ----------
    document : path
        An ``.svbrdf`` file.
    out : path
        Output folder; existing proof files in it are replaced.
    settings : ProofSettings
    progress : callable, optional
        ``progress(stage, fraction, detail)``: the pipeline's stages, then ``"rendering"``.
    title : str, optional
        The sheet's title (default: the file name).

    Returns
    -------
    ProofResult

    Raises
    ------
    gamut.document.DocumentError
        A bad document (one line naming the file and the problem).
    common.atomic.OutputError
        ``out`` is not ours to write into (:func:`check_proof_target`), before any work.
    OSError
        ``out`` cannot be created or written.
    """
    import numpy as np

    from gamut import proofsheet as ps
    from gamut.document import load
    from printerd import appearance, pipeline

    report_cb = progress or (lambda stage, fraction, detail: None)
    mapping = settings.mapping or pipeline.MapSettings()
    halftone = settings.halftone or pipeline.HalftoneSettings()
    src = Path(document)
    out = Path(out)
    inks = pipeline.load_inkset(settings.inkset)
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    info = pipeline.check_document(src)  # a bad document fails before anything is written
    timings["validate"] = time.perf_counter() - t0
    check_proof_target(out)  # so does an output that is not ours
    out.mkdir(parents=True, exist_ok=True)
    report_cb("validating", 1.0, f"{info.get('width')}x{info.get('height')} pixels")

    t0 = time.perf_counter()
    mapped = pipeline.map_document(src, inks, mapping, progress=report_cb)
    timings["map"] = time.perf_counter() - t0

    files: dict[str, Path] = {}
    sep_info: dict[str, Any] | None = None
    if settings.separations:
        import halftone as ht

        t0 = time.perf_counter()
        folder = pipeline.halftone_to_folder(mapped, inks, out / "separations", dpi=settings.dpi,
                                             settings=halftone, progress=report_cb, overwrite=True,
                                             metadata={"document": src.name})
        timings["halftone"] = time.perf_counter() - t0
        job = ht.read_separations(folder)
        sep_info = {"path": "separations", "width_dots": int(job.shape[1]), "height_dots": int(job.shape[0]),
                    "dpi": float(settings.dpi), "print_order": list(job.print_order),
                    "coverage": {ink: round(float(np.mean(job.planes[ink])), 6) for ink in job.print_order}}
        files["separations"] = folder

    t0 = time.perf_counter()
    report_cb("rendering", 0.0, "reducing the document")
    height, width = mapped.shape
    factor = max(1, -(-width // int(settings.proof_width)))
    with load(src) as doc:
        target = reduced_curves(doc, factor)
        regions = region_labels(doc, factor, target)
    columns = {mapping.method: _curves_of(ps.area_average(mapped.weights, factor), inks)}
    printed = None
    if settings.separations:
        from halftone.reconstruct import hvs_kernel

        report_cb("rendering", 0.15, "the printed page from its dots")
        t_printed = time.perf_counter()
        dots = appearance.read_dots(folder, inks)
        cov = appearance.filtered_coverage(dots.indices, len(inks.names),
                                           hvs_kernel(settings.dpi, appearance.VIEWING_DISTANCE), factor,
                                           pixels=(height, width))
        printed = appearance.appearance_curves(cov, inks)
        timings["printed"] = time.perf_counter() - t_printed  # within "render"
    if mapping.method != "clip":  # the default beside per-pixel clipping, what it is measured against
        from gamut.project import project

        t_clip = time.perf_counter()
        report_cb("rendering", 0.2, "clipping, for comparison")
        flat = target.reshape(target.shape[0] * target.shape[1], -1)
        distinct, inverse = np.unique(flat, axis=0, return_inverse=True)  # each distinct curve once
        clipped = project(distinct.reshape((-1,) + target.shape[-2:]), inks, mapping.metric, method="batched")
        columns["clip"] = _curves_of(clipped.weights[inverse.ravel()].reshape(target.shape[:2] + (-1,)), inks)
        timings["clip"] = time.perf_counter() - t_clip  # within "render"
    report_cb("rendering", 0.3, "rendering the proof sheet")
    name = title or src.name
    comparison = compare(target, columns, printed, mapping.method, regions)
    tiles, rows, cols = proof_tiles(target, columns, printed, mapping.method, comparison)
    de = comparison["mapped"][mapping.method]["1/f"]["map"]
    notes = [f"gamut: {inks.name} ({len(inks.names)} composites of {len(inks.physical)} inks); "
             f"mapping: {mapping.method}, metric {mapping.metric}, seed {mapping.seed}"
             + ("; clipping beside it (each picture pixel's target clipped)" if "clip" in columns else ""),
             f"pictures and \u0394E on {target.shape[1]} x {target.shape[0]} px "
             f"(each the mean of {factor} x {factor} document pixels); \u0394E under the light of its row",
             "mapped: the continuous-tone weights; printed: the separations' dots seen from "
             f"{appearance.VIEWING_DISTANCE:g} in (N\u00e4s\u00e4nen HVS filter) at {settings.dpi:g} dpi"
             if printed is not None else "printed: not made (--no-separations)"]
    if regions is not None:
        notes.append(f"contrast kept: mean 1/f distance between the {int(regions[0].max()) + 1} regions' mean "
                     f"curves ({comparison['regions']}), against the target's")
    # one colour scale for both lights' maps, topped at the larger 95th percentile (the point
    # light's highlights reach hundreds and would flatten the 1/f map); above it shows as the top
    scale = max([float(np.percentile(e[light]["map"], 95)) for e in comparison["printed"].values()
                 for light in PROOF_LIGHTS] + [1e-9])
    if printed is not None:
        notes.append(f"\u0394E maps: one colour scale to the larger 95th percentile ({ps._nice_max(scale):g}); "
                     "larger values show as its top")
    ps.write_sheet(out / "proof.png", tiles, rows, cols, delta_e_max=ps._nice_max(scale),
                   title=f"{name}: target | mapped | printed" if printed is not None else f"{name}: target | mapped",
                   notes=notes, bar_label="\u0394E (its row's light)")
    files["proof"] = out / "proof.png"
    report_cb("rendering", 0.8, "the Delta E map")
    label = f"mapped: {mapping.method}"
    big = ps.scalar_tile(de, caption=f"mean {float(de.mean()):.2f}, 95th percentile "
                                     f"{float(np.percentile(de, 95)):.2f}, max {float(de.max()):.2f}",
                         min_size=max(ps.MIN_TILE, 2 * min(de.shape)))
    ps.write_sheet(out / "delta-e.png", [[big]], ["\u0394E (1/f)"], [label],
                   title=f"{name}: \u0394E of the mapping under the 1/f metric")
    files["delta_e"] = out / "delta-e.png"
    timings["render"] = time.perf_counter() - t0
    report_cb("rendering", 1.0, "done")

    report: dict[str, Any] = {
        "document": {"file": src.name, "width": int(width), "height": int(height), "ppi": float(mapped.ppi),
                     "form": info.get("form"), "materials": info.get("materials")},
        "inkset": {"name": inks.name, "composites": len(inks.names), "physical": list(inks.physical)},
        "mapping": mapping.as_dict(),
        "halftone": halftone.as_dict() if settings.separations else None,
        "separations": sep_info,
        "delta_e": {"metric": "1/f", "grid": [int(de.shape[1]), int(de.shape[0])], "block": factor,
                    "mean": float(de.mean()), "p95": float(np.percentile(de, 95)), "max": float(de.max())},
        "comparison": _comparison_numbers(comparison),
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "files": {k: os.path.relpath(v, out) for k, v in files.items()},
    }
    files["report_json"] = out / "report.json"
    files["report_md"] = out / "report.md"
    report["files"].update(report_json="report.json", report_md="report.md")
    atomic.write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    atomic.write_text(out / "report.md", report_markdown(report, title=name))
    return ProofResult(out, report, files)


#: The lights of the proof's rows: metric name -> row label.
PROOF_LIGHTS = {"1/f": "1/f environment", "point": "point light"}


def _curves_of(weights, inks):
    import numpy as np

    return np.tensordot(weights, inks.curves, axes=(-1, 0))


def region_labels(doc, factor: int, target, max_regions: int = 4):
    """Regions of the page (labels (h, w) on the reduced grid), for the contrast kept.

    A basis-form document's regions are where each basis material dominates its weights; any
    other is split into at most ``max_regions`` by k-means (seed 0; centres from 4096 evenly
    spaced pixels) on the target's 1/f images. Regions under 5 % of the page are left out (label -1); ``None`` when fewer than
    two are left.
    """
    import numpy as np

    from gamut.metric import OneOverFMetric
    from gamut.proofsheet import area_average

    if doc.form == "basis":
        weights = np.concatenate([area_average(band, factor) for _, band in
                                  doc.iter_weight_bands(rows=factor * max(1, 16 // factor))], axis=0)
        labels = np.argmax(weights, axis=-1)
        kind = "dominant basis material"
    else:
        from scipy.cluster.vq import kmeans2, vq

        images = OneOverFMetric(target.shape[-2]).image(target).reshape(-1, target.shape[-2] * 3)
        # centres from an evenly spaced sample (a letter proof has ~190,000 pixels), then
        # every pixel to its nearest
        sample = images[np.linspace(0, len(images) - 1, min(len(images), 4096)).astype(int)]
        centres, _ = kmeans2(sample, max_regions, minit="++", seed=0)
        flat, _ = vq(images, centres)
        labels = flat.reshape(target.shape[:2])
        kind = "k-means of the 1/f images"
    keep = [r for r in np.unique(labels) if (labels == r).mean() >= 0.05]
    if len(keep) < 2:
        return None
    out = np.full(labels.shape, -1)
    for i, r in enumerate(keep):
        out[labels == r] = i
    return out, kind


def region_contrast(curves, labels, metric) -> float:
    """Mean distance between the regions' mean curves (regions: ``labels`` >= 0)."""
    import itertools

    import numpy as np

    means = [curves[labels == r].mean(axis=0) for r in range(int(labels.max()) + 1)]
    return float(np.mean([metric.distance(a, b) for a, b in itertools.combinations(means, 2)]))


def compare(target, columns, printed, default: str, regions) -> dict:
    """Delta E maps under each light of :data:`PROOF_LIGHTS` of every mapped column and of the
    printed page against the target, and the contrast each keeps (``regions``: what
    :func:`region_labels` returns)."""
    from gamut.metric import get_metric
    from gamut.proofsheet import delta_e_map

    n_theta = target.shape[-2]
    metrics = {light: get_metric(light, n_theta=n_theta) for light in PROOF_LIGHTS}
    one_f = metrics["1/f"]
    labels = regions[0] if regions is not None else None
    base = region_contrast(target, labels, one_f) if labels is not None else None

    def entry(curves):
        d = {light: {"map": delta_e_map(target, curves, m)} for light, m in metrics.items()}
        d["contrast_kept"] = (region_contrast(curves, labels, one_f) / base) if base else None
        return d

    out = {"mapped": {name: entry(c) for name, c in columns.items()},
           "printed": {default: entry(printed)} if printed is not None else {},
           "regions": regions[1] if regions is not None else None}
    return out


def _caption(entry, light: str) -> str:
    de = entry[light]["map"]
    text = f"\u0394E {light}: mean {float(de.mean()):.2f}, max {float(de.max()):.1f}"
    if light == "1/f" and entry.get("contrast_kept") is not None:
        text += f"; contrast {100 * entry['contrast_kept']:.0f} %"
    return text


def proof_tiles(target, columns, printed, default: str, comparison):
    """The proof sheet's grid: a row per light; target | mapped (continuous) | printed (from
    the dots) | Delta E of printed against target | each other mapping (continuous)."""
    import numpy as np

    from gamut import proofsheet as ps

    height = max(ps.MIN_TILE, round(target.shape[0] * 2 / np.pi))
    scale = max(1, -(-ps.MIN_TILE // target.shape[1]))

    def wide(c):  # narrow documents: repeat columns so the tile is wide enough
        return np.repeat(c, scale, axis=1) if scale > 1 else c

    cols = ["target", f"mapped: {default} (continuous)"]
    if printed is not None:
        cols += [f"printed: {default} (from the dots)", "\u0394E printed vs target"]
    others = [name for name in columns if name != default]
    cols += [f"mapped: {name} (continuous)" for name in others]
    rows = []
    for light in PROOF_LIGHTS:
        row = [ps.render_cylinder_tile(wide(target), light, height)]
        row.append(ps.render_cylinder_tile(wide(columns[default]), light, height,
                                           caption=_caption(comparison["mapped"][default], light)))
        if printed is not None:
            entry = comparison["printed"][default]
            row.append(ps.render_cylinder_tile(wide(printed), light, height, caption=_caption(entry, light)))
            row.append(ps.scalar_tile(entry[light]["map"], caption=f"printed vs target, {light}"))
        for name in others:
            row.append(ps.render_cylinder_tile(wide(columns[name]), light, height,
                                               caption=_caption(comparison["mapped"][name], light)))
        rows.append(row)
    return rows, list(PROOF_LIGHTS.values()), cols


def _comparison_numbers(comparison) -> dict:
    """The report's numbers of :func:`compare` (statistics, not maps)."""
    import numpy as np

    def numbers(entry):
        out = {light: {"mean": round(float(entry[light]["map"].mean()), 4),
                       "p95": round(float(np.percentile(entry[light]["map"], 95)), 4),
                       "max": round(float(entry[light]["map"].max()), 4)} for light in PROOF_LIGHTS}
        out["contrast_kept"] = None if entry["contrast_kept"] is None else round(float(entry["contrast_kept"]), 4)
        return out

    return {"mapped": {k: numbers(v) for k, v in comparison["mapped"].items()},
            "printed": {k: numbers(v) for k, v in comparison["printed"].items()},
            "regions": comparison["regions"]}


def report_markdown(report: dict[str, Any], title: str) -> str:
    """``report.md``: the report as a short human page."""
    d, m, de, t = report["document"], report["mapping"], report["delta_e"], report["timings_s"]
    lines = [f"# Proof of {title}", "",
             f"- document: {d['file']}, {d['width']} x {d['height']} px at {d['ppi']:g} ppi, {d['form']} form",
             f"- ink set: {report['inkset']['name']} ({report['inkset']['composites']} composites; inks "
             f"{', '.join(report['inkset']['physical'])})",
             f"- mapping: {m['method']}, metric {m['metric']}, seed {m['seed']}"
             + (f", {m['n_clusters']} clusters" if m["method"] == "cluster" else ""),
             f"- Delta E (1/f) on a {de['grid'][0]} x {de['grid'][1]} grid: mean {de['mean']:.2f}, "
             f"95th percentile {de['p95']:.2f}, max {de['max']:.2f}"]
    c = report.get("comparison")
    if c:
        lines += ["", "| against the target | \u0394E 1/f mean | max | \u0394E point mean | max | contrast kept |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for kind, entries in (("mapped", c["mapped"]), ("printed", c["printed"])):
            for method, e in entries.items():
                kept = "" if e["contrast_kept"] is None else f"{100 * e['contrast_kept']:.0f} %"
                lines.append(f"| {kind}: {method} | {e['1/f']['mean']:.2f} | {e['1/f']['max']:.1f} | "
                             f"{e['point']['mean']:.2f} | {e['point']['max']:.1f} | {kept} |")
        lines.append("")
    s = report.get("separations")
    if s:
        lines.append(f"- separations: {s['width_dots']} x {s['height_dots']} dots at {s['dpi']:g} dpi, "
                     f"passes {', '.join(s['print_order'])}")
        lines.append("- ink coverage: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in s["coverage"].items()))
    lines += ["", "| stage | seconds |", "| --- | --- |"] + [f"| {k} | {v:.2f} |" for k, v in t.items()]
    lines += ["", "Files: " + ", ".join(f"`{v}`" for v in report["files"].values()), ""]
    return "\n".join(lines)


class _Bar:
    """A rich progress bar over the stages when stdout is a terminal; nothing otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._progress: Any = None  # a rich Progress once entered on a terminal
        self._tasks: dict[str, Any] = {}

    def __enter__(self) -> "_Bar":
        if self.enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn("{task.fields[stage]:<11}"), BarColumn(),
                                      TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                                      TextColumn("{task.fields[detail]}"), transient=False)
            self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()

    def __call__(self, stage: str, fraction: float, detail: str) -> None:
        if self._progress is None:
            return
        task = self._tasks.get(stage)
        if task is None:
            task = self._tasks[stage] = self._progress.add_task(stage, total=1.0, stage=stage, detail="")
        self._progress.update(task, completed=max(0.0, min(1.0, float(fraction))), detail=str(detail)[:60])


class _BadInput(Exception):
    """Bad input: one line on stderr, exit status 2."""


def _run(args: argparse.Namespace) -> int:
    # Reported here rather than through printerd.cli's CommandError: under ``python -m
    # printerd.cli`` that module is ``__main__`` and an import of it is another class.
    try:
        return _proof(args)
    except _BadInput as exc:
        text = "".join(c if c.isprintable() else ascii(c)[1:-1] for c in str(exc))
        print(f"printerctl proof: error: {text}", file=sys.stderr)
        return 2


def _proof(args: argparse.Namespace) -> int:
    from gamut.document import DocumentError
    from gamut.inks import InkSetError
    from printerd import pipeline

    if not os.path.isfile(args.file):
        raise _BadInput(f"{args.file}: no such file")
    settings = _settings(args, pipeline)
    try:
        with _Bar(sys.stdout.isatty() and not args.json) as bar:
            result = make_proof(args.file, args.out, settings, progress=bar)
    except DocumentError as exc:
        raise _BadInput(str(exc)) from None
    except InkSetError as exc:
        raise _BadInput(f"--inkset {args.inkset}: {exc}") from None
    except ValueError as exc:  # settings the mapping refuses (more clusters than pixels, ...)
        raise _BadInput(str(exc)) from None
    except atomic.OutputError as exc:  # an output not ours to replace: a failure, not bad input
        print(f"printerctl proof: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    except OSError as exc:
        raise _BadInput(f"{exc.filename or args.out}: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps(result.report, indent=2))
    else:
        de = result.report["delta_e"]
        print(f"{args.file}: Delta E (1/f) mean {de['mean']:.2f}, max {de['max']:.2f}")
        for key in ("proof", "delta_e", "separations", "report_md", "report_json"):
            if key in result.files:
                print(f"  {result.files[key]}")
    return 0


def _settings(args: argparse.Namespace, pipeline) -> ProofSettings:
    """The proof's settings: a configured printer's (``--config``, ``--printer``), else the
    embedded default printer's, with each option given on the command line on top."""
    inkset, dpi = DEFAULT_INKSET, DEFAULT_DPI
    mapping, halftone = pipeline.MapSettings(), pipeline.HalftoneSettings()
    if args.config is not None or args.printer is not None:
        from printerd.daemon.config import ConfigError, load_config

        try:
            config = load_config(args.config)
        except ConfigError as exc:
            raise _BadInput(str(exc)) from None
        try:
            printer = config.printer(args.printer) if args.printer else config.printers[0]
        except KeyError:
            raise _BadInput(f"--printer {args.printer}: no such printer in {config.source}; "
                            f"configured: {', '.join(p.name for p in config.printers)}") from None
        inkset, dpi = printer.inkset, float(printer.dpi)
        mapping, halftone = config.mapping_for(printer), config.halftone_for(printer)
    if args.inkset is not None:
        inkset = args.inkset
    if args.dpi is not None:
        if args.dpi <= 0:
            raise _BadInput(f"--dpi: expected a positive resolution, got {args.dpi:g}")
        dpi = float(args.dpi)
    changes = {k: v for k, v in (("method", args.method), ("n_clusters", args.clusters), ("seed", args.seed))
               if v is not None}
    if changes:
        from dataclasses import replace

        mapping = replace(mapping, **changes)
    if args.proof_width < 16:
        raise _BadInput(f"--proof-width: expected at least 16 pixels, got {args.proof_width}")
    return ProofSettings(inkset, dpi, mapping, halftone, args.proof_width, not args.no_separations)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``printerctl proof``."""
    p = sub.add_parser("proof", help="map and halftone a document locally and write proof pictures",
                       description="Map and halftone a document as the daemon would, without a daemon, and write "
                                   "proof pictures, a Delta E map, the separations and a report into --out.")
    p.add_argument("file", help="the .svbrdf document")
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument("--config", type=Path, help="take the printer's settings from this daemon config "
                                                 "(default: the embedded default printer's)")
    p.add_argument("--printer", help="the configured printer whose settings to use (default: the first)")
    p.add_argument("--inkset", help=f"shipped ink-set name or file (default: the printer's, {DEFAULT_INKSET})")
    p.add_argument("--dpi", type=float, help=f"printer resolution (default: the printer's, {DEFAULT_DPI:g})")
    p.add_argument("--method", choices=("cluster", "clip", "compress", "gradient"),
                   help="mapping method (default: the config's, cluster)")
    p.add_argument("--clusters", type=int, help="clusters of the cluster method (default: the config's, 16)")
    p.add_argument("--seed", type=int, help="seed of the mapping (default: the config's, 0)")
    p.add_argument("--proof-width", type=int, default=DEFAULT_PROOF_WIDTH,
                   help=f"largest picture width in pixels (default {DEFAULT_PROOF_WIDTH})")
    p.add_argument("--no-separations", action="store_true", help="render the proof only, no halftoning")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_run)
