"""printerd.appearance: the printed page rendered from its dots.

A small page of convex composite weights (regions of paper, white ink, gloss-finished cyan,
a gold and white blend, silver, and a ramp) is halftoned at the default printer's 150 dpi by
the daemon's own ``halftone_to_folder``. The render's curves are checked against an
independent computation (each cell's dots' composite curves averaged by a loop over the
cells, the stacks looked up in a dictionary), and its HVS-filtered curves against the
weights; white ink and the finish are removed from the folder and the render must change
where they were printed and nowhere else; a stack the ink set lacks is refused naming the
dot; ``printerctl render`` writes the sheet, the animation and the report, with a user's
OpenEXR environment.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import halftone
from gamut.metric import OneOverFMetric
from gamut.proofsheet import area_average
from halftone.reconstruct import hvs_kernel
from printerd import appearance, pipeline

ROOT = Path(__file__).resolve().parents[1]
DPI = 150.0
PPI = 50.0


@pytest.fixture(scope="module")
def inks():
    return pipeline.load_inkset("alps-reference")


def _weights(inks) -> np.ndarray:
    """48 x 72 px: six vertical regions, the bottom third a ramp of each region into paper."""
    stacks = {"+".join(s): i for i, s in enumerate(inks.stacks)}
    regions = [{"": 1.0}, {"white": 1.0}, {"cyan+finish": 0.7, "finish": 0.3},
               {"gold": 0.5, "white": 0.5}, {"silver+finish": 0.6, "white+magenta": 0.4}, {"yellow": 1.0}]
    w = np.zeros((48, 72, len(inks.names)))
    for r, mix in enumerate(regions):
        for name, v in mix.items():
            w[:, 12 * r:12 * r + 12, stacks[name]] = v
    ramp = np.linspace(1.0, 0.0, 16)[:, None, None]
    w[32:] = ramp * w[32:] + (1 - ramp) * np.eye(len(inks.names))[stacks[""]]
    return w


@pytest.fixture(scope="module")
def page(tmp_path_factory, inks):
    tmp = tmp_path_factory.mktemp("appearance")
    weights = _weights(inks)
    mapped = pipeline.Mapped(weights, PPI, weights.shape[:2], tuple(inks.names))
    folder = pipeline.halftone_to_folder(mapped, inks, tmp / "separations", dpi=DPI)
    return tmp, weights, folder


def test_the_render_agrees_with_the_weights_it_came_from(page, inks):
    _, weights, folder = page
    dots = appearance.read_dots(folder, inks)
    assert dots.shape == (144, 216) and dots.rows_available == 144
    # independent: every cell's dots looked up by their stack and their curves averaged in a loop
    job = halftone.read_separations(folder)
    by_stack = {s: inks.curves[i] for i, s in reversed(list(enumerate(inks.stacks)))}
    factor = 4  # document pixels per picture cell: 12 x 12 dots
    h, w = weights.shape[0] // factor, weights.shape[1] // factor
    direct = np.zeros((h, w) + inks.curves.shape[1:])
    k = int(DPI / PPI) * factor
    for cy in range(h):
        for cx in range(w):
            acc = 0.0
            for y in range(cy * k, cy * k + k):
                for x in range(cx * k, cx * k + k):
                    acc = acc + by_stack[tuple(ink for ink in inks.physical if job.planes[ink][y, x])]
            direct[cy, cx] = acc / (k * k)
    boxed = appearance.appearance_curves(
        appearance.filtered_coverage(dots.indices, len(inks.names), None, factor, pixels=weights.shape[:2]), inks)
    np.testing.assert_allclose(boxed, direct, rtol=1e-9, atol=1e-12)
    metric = OneOverFMetric(inks.curves.shape[1])
    mapped = np.tensordot(area_average(weights, factor), inks.curves, axes=(-1, 0))
    box_de = float(np.mean(metric.distance(direct, mapped)))
    # the eye's view: the dots and the weights resampled to them, through the same HVS filter
    kernel = hvs_kernel(DPI, appearance.VIEWING_DISTANCE)
    seen = appearance.agreement(dots, weights, inks, kernel)
    # foil-free regions (paper, white, cyan under the finish; yellow), away from the foils by a kernel
    r = kernel.shape[0] // 2
    foil_free = np.zeros(dots.shape, bool)
    foil_free[:, :108 - r] = foil_free[:, 180 + r:] = True
    diffuse = appearance.agreement(dots, weights, inks, kernel, where=foil_free)
    far = appearance.agreement(dots, weights, inks, hvs_kernel(DPI, 48.0))
    print(f"Delta E (1/f) printed vs mapped: 12-dot cells {box_de:.2f}; HVS per dot at 12 in {seen['mean']:.2f} "
          f"(foil-free {diffuse['mean']:.2f}), at 48 in {far['mean']:.2f}")
    assert box_de <= 1.5
    assert diffuse["mean"] <= 1.5
    # foil's texture is what the eye still sees at 12 in: it fades with distance
    assert far["mean"] < seen["mean"]


def _without(folder: Path, dest: Path, inks_to_drop: tuple[str, ...]) -> Path:
    job = halftone.read_separations(folder)
    planes = {k: v for k, v in job.planes.items() if k not in inks_to_drop}
    return halftone.write_separations(planes, dest, dpi=job.dpi, print_order=[k for k in job.print_order
                                                                              if k in planes])


def test_white_ink_and_the_finish_change_the_render_where_they_are_printed(page, inks):
    tmp, _, folder = page
    kernel = hvs_kernel(DPI, appearance.VIEWING_DISTANCE)
    full = appearance.read_dots(folder, inks)
    bare = appearance.read_dots(_without(folder, tmp / "bare", ("white", "finish")), inks)
    views = (appearance.View("point", 30.0, 30.0), appearance.View("1/f", 5.0))
    a = appearance.render_views(appearance.filtered_coverage(full.indices, len(inks.names), kernel), inks, views)
    b = appearance.render_views(appearance.filtered_coverage(bare.indices, len(inks.names), kernel), inks, views)
    job = halftone.read_separations(folder)
    r = kernel.shape[0] // 2
    near = {}
    for ink in ("white", "finish"):
        # dots within the kernel's reach of this ink
        near[ink] = appearance.filtered_coverage(job.planes[ink].astype(np.int16), 2, np.ones_like(kernel))[..., 1] > 1e-6
        assert job.planes[ink].mean() > 0.05
    untouched = ~(near["white"] | near["finish"])
    assert untouched.mean() > 0.05 and r > 0
    for pa, pb, view in zip(a, b, views):
        diff = np.abs(pa - pb).sum(axis=-1)
        assert diff[untouched].max() < 1e-5 * pa.max(), view  # nowhere else (single-precision filter)
    # white ink over paper lightens the 1/f view; the finish's gloss brightens the mirror view
    white_only = job.planes["white"] & ~job.planes["finish"]
    assert (a[1].sum(-1)[white_only] - b[1].sum(-1)[white_only]).mean() > 0.02
    gloss = job.planes["finish"] & ~job.planes["white"]
    assert (a[0].sum(-1)[gloss] - b[0].sum(-1)[gloss]).mean() > 0.1


def test_a_stack_the_inkset_lacks_is_refused_naming_the_dot(tmp_path, inks):
    planes = {ink: np.zeros((8, 10), bool) for ink in inks.physical}
    planes["black"][3, 5] = planes["finish"][3, 5] = True  # black is printed without a finish
    planes["cyan"][6, 1] = planes["magenta"][6, 1] = planes["yellow"][6, 1] = True
    folder = halftone.write_separations(planes, tmp_path / "bad", inks, dpi=DPI)
    with pytest.raises(appearance.StackError, match=r"dot \(row 3, column 5\) stacks black\+finish.*2 such dots"):
        appearance.read_dots(folder, inks)
    run = subprocess.run([sys.executable, "-m", "printerd.cli", "render", str(folder), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "row 3, column 5" in run.stderr and "black+finish" in run.stderr
    assert not (tmp_path / "o" / "render.png").exists()


def test_a_growing_folder_renders_the_rows_published_so_far(page, inks, tmp_path):
    _, _, folder = page
    job = halftone.read_separations(folder)
    writer = halftone.folder.GrowingWriter(tmp_path / "growing", job.print_order, job.width, job.height, dpi=DPI)
    writer.write_band({k: v[:64] for k, v in job.planes.items()})
    dots = appearance.read_dots(tmp_path / "growing", inks)
    assert dots.rows_available == 64
    full = appearance.read_dots(folder, inks)
    assert np.array_equal(dots.indices[:64], full.indices[:64])
    paper = next(i for i, s in enumerate(inks.stacks) if not s)
    assert np.all(dots.indices[64:] == paper)
    writer.write_band({k: v[64:] for k, v in job.planes.items()})
    writer.close()


def _write_exr(path: Path) -> None:
    import OpenImageIO as oiio

    env = np.full((16, 32, 3), 0.2, np.float32)
    env[2:5, 14:18] = (40.0, 30.0, 20.0)  # a warm window high in the sky
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(32, 16, 3, "float")) and out.write_image(env), oiio.geterror()
    out.close()


def test_printerctl_render_writes_the_sheet_animation_and_report(page, inks, tmp_path):
    from PIL import Image

    _, _, folder = page
    _write_exr(tmp_path / "window.exr")
    run = subprocess.run([sys.executable, "-m", "printerd.cli", "render", str(folder), "--out", str(tmp_path / "out"),
                          "--env", str(tmp_path / "window.exr"), "--json"],
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report == json.loads((tmp_path / "out" / "render.json").read_text())
    assert report["dots"] == [216, 144] and report["inkset"] == "alps-reference"
    assert list(report["views"]) == ["point light", "1/f environment", "window", "animation"]
    sheet = Image.open(tmp_path / "out" / "render.png")
    assert sheet.width > 3 * 192 and sheet.height > 3 * 192
    anim = Image.open(tmp_path / "out" / "render-sweep.png")
    assert anim.format == "PNG" and getattr(anim, "n_frames", 1) == len(appearance.sweep_views())
    frames = []
    for i in range(anim.n_frames):
        anim.seek(i)
        frames.append(np.asarray(anim.convert("RGB"), dtype=np.float64))
    assert max(np.abs(f - frames[0]).mean() for f in frames) > 2.0  # the light moves: the frames differ
