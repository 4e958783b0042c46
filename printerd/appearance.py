"""The printed page as appearance: a separation folder rendered as the sheet will look.

A separation folder says, per dot, which physical inks are stacked there; the printer's ink
set says what each stack is (a composite ink) and its theta_h BRDF curve. This module joins
the two, which is why it lives in :mod:`printerd` (it knows separations through
:mod:`halftone` and reflectance through :mod:`gamut`; neither of those, nor ``devices`` or
``sim``, may know both):

1. **Dots to composites** (:func:`composite_indices`): each dot's stack of set bits is
   looked up among the ink set's stacks; a stack the set does not have is refused, naming
   the dot's row and column and its planes (:class:`StackError`).
2. **Viewing distance** (:func:`filtered_coverage`): each composite's one-hot plane is
   low-passed with the halftone's HVS model (:func:`halftone.reconstruct.hvs_kernel`,
   Näsänen's filter at the printer's dpi and the viewing distance) and area-averaged to the
   picture's grid: the fraction of each composite the eye integrates around each point.
   The page's appearance curves are those fractions times the composites' curves
   (:func:`appearance_curves`); they are what the agreement with the continuous mapping is
   measured on.
3. **Flat sheet under light** (:class:`View`, :func:`view_operator`): the sheet is flat, the
   camera and the lights distant, so every point sees the same geometry and its radiance is
   one linear functional of its curve, ``L_c = sum_t rho[t, c] op[t, c]``. The operators:
   a point light of irradiance pi at the given view and light tilts in the plane of
   incidence (``theta_h = |theta_v - theta_l| / 2``, ``theta_i = theta_l``; tilts are
   polar angles from the normal, the light on the far side), the 1/f environment at a view
   tilt (row ``theta_o`` of :class:`gamut.metric.OneOverFMetric`'s matrix) and an HDR
   lat-long map (``sum_j L_j cos theta_i dOmega_j`` at each texel's half-vector angle,
   linearly interpolated between the theta_h bins; the sheet's normal is the map's +Y).
   The ink set's curves are theta_h curves at theta_d = 0 (Pereira & Rusinkiewicz 2012,
   section 4), so that is the BRDF model rendered.
4. **Pictures** (:func:`render_sheet`, :func:`write_animation`): a labelled sheet
   (:mod:`gamut.proofsheet`: one exposure per sheet, highlights rolled off) and an animated
   PNG of the light sweeping across the sheet through the mirror direction, so that foil
   and gloss flash and white ink shows against paper.

``printerctl render FOLDER --out DIR [--env FILE]`` (:func:`add_parser`) writes them; the
proof and ``printerd demo`` use the same functions.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012.
.. [Näs84] R. Näsänen, "Visibility of halftone dot textures", IEEE Trans. SMC 14(6), 1984.
.. [MAG09] W. Matusik et al., "Printing Spatially-Varying Reflectance", ACM TOG 28(5), 2009.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common import atomic

__all__ = [
    "VIEWING_DISTANCE",
    "StackError",
    "Dots",
    "View",
    "POINT_VIEWS",
    "ONE_OVER_F_VIEWS",
    "environment_views",
    "sweep_views",
    "read_dots",
    "composite_indices",
    "dot_cells",
    "filtered_coverage",
    "appearance_curves",
    "agreement",
    "view_operator",
    "render_views",
    "render_sheet",
    "write_animation",
    "render_folder",
    "render_files",
    "is_render_folder",
    "add_parser",
]

#: Default viewing distance in inches (reading distance, as in :mod:`halftone.reconstruct`).
VIEWING_DISTANCE = 12.0
#: Largest picture width (dots area-averaged down to at most this many pixels across).
DEFAULT_WIDTH = 384


class StackError(ValueError):
    """A dot whose stack of physical inks is not a composite of the ink set."""


@dataclass(frozen=True)
class Dots:
    """A page's dots as composite indices.

    Attributes
    ----------
    indices : ndarray (H, W) of int16
        Composite index (into the ink set) per dot; rows from ``rows_available`` on are not
        printed yet (bare substrate when the set has it, else index 0).
    dpi : (float, float)
    rows_available : int
        Rows present (a growing folder may have fewer than ``H``).
    planes : tuple of str
        The folder's planes, in its print order.
    metadata : dict
    """

    indices: NDArray[np.int16]
    dpi: tuple[float, float]
    rows_available: int
    planes: tuple[str, ...]
    metadata: dict[str, Any]

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.indices.shape)


def _stack_lookup(inkset) -> NDArray[np.int16]:
    """Table from a dot's bit code (bit p: ``inkset.physical[p]`` printed) to its composite
    index, -1 where the set has no such stack."""
    physical = list(inkset.physical)
    if len(physical) > 16:
        raise ValueError(f"ink set {inkset.name}: {len(physical)} physical inks; at most 16 are supported")
    table = np.full(1 << len(physical), -1, dtype=np.int16)
    bit = {ink: p for p, ink in enumerate(physical)}
    for i, stack in enumerate(inkset.stacks):
        code = sum(1 << bit[ink] for ink in stack)
        if table[code] < 0:  # the first composite of a stack, as the separation is made
            table[code] = i
    return table


def composite_indices(planes: Mapping[str, NDArray], inkset, *, row_offset: int = 0,
                      where: str = "separations") -> NDArray[np.int16]:
    """Composite index (H, W) of each dot of ``planes`` (``{ink: bool (H, W)}``).

    A physical ink of the set without a plane is not printed anywhere.

    Raises
    ------
    StackError
        A plane of an ink the set does not have, or a dot whose stack is not a composite of
        the set: the message names the dot (row ``row_offset + y``, column ``x``), its
        planes and how many dots share the problem.
    """
    physical = list(inkset.physical)
    unknown = [ink for ink in planes if ink not in physical]
    if unknown:
        raise StackError(f"{where}: plane {unknown[0]!r} is not a physical ink of ink set {inkset.name} "
                         f"({', '.join(physical)})")
    table = _stack_lookup(inkset)
    shape = next(iter(planes.values())).shape if planes else (0, 0)
    code = np.zeros(shape, dtype=np.uint16)
    for p, ink in enumerate(physical):
        if ink in planes:
            code |= np.asarray(planes[ink], dtype=np.uint16) << p
    idx = table[code]
    bad = idx < 0
    if bad.any():
        y, x = (int(v) for v in np.argwhere(bad)[0])
        stack = [ink for p, ink in enumerate(physical) if code[y, x] >> p & 1]
        raise StackError(f"{where}: dot (row {y + row_offset}, column {x}) stacks {'+'.join(stack)}, "
                         f"which ink set {inkset.name} has no composite for ({int(bad.sum())} such dot"
                         f"{'s' if bad.sum() > 1 else ''})")
    return idx


def _substrate(inkset) -> int:
    for i, stack in enumerate(inkset.stacks):
        if not stack:
            return i
    return 0


def read_dots(folder: str | os.PathLike, inkset, *, rows: int = 512) -> Dots:
    """The dots of a separation folder, complete or growing, as composite indices.

    A complete folder (``job.json``) is read band by band; a growing one (``growing.json``
    without ``job.json``: :class:`halftone.folder.GrowingReader`) gives the rows published
    so far, the rest reading as unprinted substrate.

    Raises
    ------
    halftone.SeparationFolderError
        A malformed folder (naming the file and field).
    StackError
        See :func:`composite_indices`.
    """
    from halftone import folder as hf

    folder = Path(folder)
    if (folder / hf.MANIFEST).is_file() or not (folder / hf.GROWING_HEADER).is_file():
        job = hf.read_job(folder)
        idx = np.empty((job.height, job.width), dtype=np.int16)
        for y0, band in hf.iter_bands(folder, rows=rows):
            idx[y0:y0 + next(iter(band.values())).shape[0]] = composite_indices(
                band, inkset, row_offset=y0, where=str(folder))
        return Dots(idx, job.dpi, job.height, job.print_order, dict(job.metadata))
    reader = hf.GrowingReader(folder)
    available = reader.poll()
    if reader.height is None or reader.width is None:
        raise hf.SeparationFolderError(f"{folder}: the growing folder has no header yet")
    idx = np.full((reader.height, reader.width), _substrate(inkset), dtype=np.int16)
    if available:
        band = {ink: np.unpackbits(reader.packed(ink)[:available], axis=1, count=reader.width).astype(bool)
                for ink in reader.print_order}
        idx[:available] = composite_indices(band, inkset, where=str(folder))
    return Dots(idx, reader.dpi, available, reader.print_order, dict(reader.metadata or {}))


def dot_cells(n_dots: int, n_pixels: int | None = None, factor: int = 1) -> NDArray[np.int64]:
    """The picture cell of each of ``n_dots`` dots along one axis: the document pixel whose
    area holds the dot's centre (``n_pixels`` document pixels span the page; default one
    per dot), then that pixel's ``factor``-block (as :func:`gamut.proofsheet.area_average`)."""
    n_pixels = n_dots if n_pixels is None else int(n_pixels)
    pixel = np.floor((np.arange(n_dots) + 0.5) * n_pixels / n_dots).astype(np.int64)
    return np.minimum(pixel, n_pixels - 1) // int(factor)


def filtered_coverage(indices: NDArray, n_composites: int, kernel: NDArray | None, factor: int = 1,
                      pixels: tuple[int, int] | None = None) -> NDArray[np.float64]:
    """Fraction of each composite the eye sees around each point, (h, w, N).

    Each composite's one-hot plane is low-passed with ``kernel`` (an HVS kernel in dots,
    :func:`halftone.reconstruct.hvs_kernel`; ``None``: no filter) and averaged over the dots
    of each picture cell (:func:`dot_cells`: blocks of ``factor`` dots, or with ``pixels``
    (height, width) of ``factor``-blocks of document pixels, as the proof's pictures of the
    document are made). One plane at a time, so memory is one page of floats, not N.
    """
    from halftone.reconstruct import PlaneFilter

    idx = np.asarray(indices)
    h, w = idx.shape
    lowpass = PlaneFilter(kernel, (h, w)) if kernel is not None else None
    ph, pw = pixels if pixels is not None else (h, w)
    ry, rx = dot_cells(h, ph, factor), dot_cells(w, pw, factor)
    ch, cw = int(ry[-1]) + 1, int(rx[-1]) + 1
    cells = (ry[:, None] * cw + rx[None, :]).ravel()
    counts = np.bincount(cells, minlength=ch * cw).astype(np.float64)
    out = np.zeros((ch, cw, int(n_composites)))
    for k in np.unique(idx):
        plane = (idx == k).astype(np.float32)
        if lowpass is not None:
            plane = lowpass(plane)
        out[:, :, int(k)] = (np.bincount(cells, weights=plane.ravel(), minlength=ch * cw) / counts).reshape(ch, cw)
    return out


def appearance_curves(coverage: NDArray, inkset) -> NDArray[np.float64]:
    """The curves (h, w, n_theta, 3) of a filtered coverage (:func:`filtered_coverage`)."""
    return np.tensordot(coverage, np.asarray(inkset.curves, dtype=np.float64), axes=(-1, 0))


def agreement(dots: Dots, weights: NDArray, inkset, kernel: NDArray, *, resample: str = "bilinear",
              band_rows: int = 256, where: NDArray | None = None) -> dict[str, float]:
    """How close the printed dots look to the continuous mapping they came from.

    The mapped weights (H, W, N) are resampled to the dots as the halftoner resamples them
    (:func:`halftone.resample_bands`, ``resample``); the one-hot composites of the dots and
    those weights are low-passed with the same HVS ``kernel`` (the eye sees both through it,
    as in :func:`halftone.reconstruct.hvs_error`), turned into curves with the ink set's, and
    compared per dot with the 1/f metric. Returns the mean, the 95th percentile and the
    maximum Delta E (1/f) over the dots (those of the boolean mask ``where``, if given).

    What is left is the halftone texture the eye still resolves, not a bias: on foil it is
    large, a mirror-like highlight beside a diffuse dot (``docs/proofs.md`` gives the
    figures of the demo pages at several distances).
    """
    from gamut.metric import OneOverFMetric
    from halftone import resample_bands
    from halftone.reconstruct import PlaneFilter

    curves = np.asarray(inkset.curves, dtype=np.float64)
    idx = dots.indices
    shape = idx.shape
    lowpass = PlaneFilter(kernel, shape)
    n = curves.shape[0]
    printed = np.zeros(shape + (n,), dtype=np.float32)
    mapped = np.zeros(shape + (n,), dtype=np.float32)
    for k in range(n):
        column = np.asarray(weights[:, :, k:k + 1], dtype=np.float64)
        dots_k = idx == k
        if not dots_k.any() and not column.any():
            continue
        wk = np.concatenate(list(resample_bands(column, shape, method=resample, band_rows=band_rows)), axis=0)
        printed[:, :, k], mapped[:, :, k] = lowpass(dots_k), lowpass(wk[:, :, 0])
    metric = OneOverFMetric(curves.shape[1])
    de = np.empty(shape)
    for y0 in range(0, shape[0], 64):
        y1 = min(shape[0], y0 + 64)
        de[y0:y1] = metric.distance(appearance_curves(printed[y0:y1], inkset),
                                    np.maximum(appearance_curves(mapped[y0:y1], inkset), 0.0))
    de = de if where is None else de[np.asarray(where, dtype=bool)]
    return {"mean": float(de.mean()), "p95": float(np.percentile(de, 95)), "max": float(de.max())}


# ---------------------------------------------------------------------------- views


@dataclass(frozen=True)
class View:
    """How the flat sheet is looked at and lit.

    Attributes
    ----------
    light : str
        ``"point"``, ``"1/f"`` or ``"env"`` (an HDR map given to :func:`view_operator`).
    view_tilt : float
        Degrees between the sheet's normal and the direction to the camera.
    light_tilt : float
        Point light: degrees from the normal to the light, on the far side of the normal from
        the camera (equal tilts: the mirror direction). Ignored otherwise.
    azimuth : float
        HDR map: the camera's azimuth in degrees (which part of the map the sheet mirrors).
    """

    light: str
    view_tilt: float
    light_tilt: float = 0.0
    azimuth: float = 0.0

    @property
    def theta_h(self) -> float:
        """Point light: the half-vector angle in degrees."""
        return abs(self.view_tilt - self.light_tilt) / 2.0

    def label(self, env_name: str = "") -> str:
        if self.light == "point":
            return (f"point light {self.light_tilt:g}\u00b0, camera {self.view_tilt:g}\u00b0 "
                    f"(\u03b8h {self.theta_h:g}\u00b0)")
        if self.light == "1/f":
            return f"1/f environment, camera {self.view_tilt:g}\u00b0"
        return f"{env_name or 'HDR map'}, camera {self.view_tilt:g}\u00b0 az {self.azimuth:g}\u00b0"


#: The point light at the mirror direction (foil and gloss at their brightest), a little off
#: it (the lobes' edge) and far off it (diffuse colour only).
POINT_VIEWS: tuple[View, ...] = (View("point", 30.0, 30.0), View("point", 30.0, 46.0), View("point", 30.0, 80.0))
#: The 1/f environment seen straight on and tilted.
ONE_OVER_F_VIEWS: tuple[View, ...] = (View("1/f", 5.0), View("1/f", 45.0))


def environment_views(n_azimuths: int = 3, tilt: float = 40.0) -> tuple[View, ...]:
    """An HDR map seen from ``n_azimuths`` camera azimuths at ``tilt`` degrees."""
    return tuple(View("env", tilt, azimuth=360.0 * k / n_azimuths) for k in range(n_azimuths))


def sweep_views(n_frames: int = 16, view_tilt: float = 30.0, lo: float = 0.0, hi: float = 80.0) -> tuple[View, ...]:
    """The point light swept from ``lo`` to ``hi`` degrees of tilt (through the mirror
    direction at ``view_tilt``) and back: the animation's frames."""
    half = np.linspace(lo, hi, max(2, n_frames // 2 + 1))
    tilts = np.concatenate([half, half[-2:0:-1]])
    return tuple(View("point", view_tilt, float(t)) for t in tilts)


def _hat(theta: NDArray, n_theta: int) -> NDArray[np.float64]:
    """Linear interpolation weights (len(theta), n_theta) of angles (radians) between the
    theta_h bin midpoints (clamped at both ends)."""
    from gamut.reflectance import theta_h_midpoints

    grid = theta_h_midpoints(n_theta)
    t = np.clip(np.asarray(theta, dtype=np.float64).ravel(), grid[0], grid[-1])
    j = np.clip(np.searchsorted(grid, t) - 1, 0, n_theta - 2)
    a = (t - grid[j]) / (grid[j + 1] - grid[j])
    w = np.zeros((t.size, n_theta))
    rows = np.arange(t.size)
    w[rows, j] = 1.0 - a
    w[rows, j + 1] += a
    return w


def view_operator(view: View, n_theta: int, env=None) -> NDArray[np.float64]:
    """The linear functional (n_theta, 3) of a curve that is the flat sheet's radiance in
    ``view``: ``L_c = sum_t rho[t, c] op[t, c]`` (see the module docstring).

    Parameters
    ----------
    view : View
    n_theta : int
        Bins of the curves.
    env : gamut.envmap.EnvMap, optional
        The map of an ``"env"`` view (downsample it first: the cost is one term per texel).
    """
    if view.light == "point":
        theta_h = math.radians(view.theta_h)
        cos_i = max(0.0, math.cos(math.radians(view.light_tilt)))
        op = math.pi * cos_i * _hat(np.array([theta_h]), n_theta)[0]
        return np.repeat(op[:, None], 3, axis=1)
    if view.light == "1/f":
        from gamut.metric import OneOverFMetric

        metric = OneOverFMetric(n_theta)
        w = _hat(np.array([math.radians(view.view_tilt)]), n_theta)[0]
        return np.repeat((w @ metric.A)[:, None], 3, axis=1)
    if view.light == "env":
        if env is None:
            raise ValueError("an 'env' view needs the HDR map (env=...)")
        tv, pv = math.radians(view.view_tilt), math.radians(view.azimuth)
        v = np.array([math.sin(tv) * math.sin(pv), math.cos(tv), -math.sin(tv) * math.cos(pv)])
        d = env.directions().reshape(-1, 3)
        power = (env.radiance * env.solid_angles()[..., None]).reshape(-1, 3)
        cos_i = d[:, 1]
        lit = cos_i > 0
        h = d[lit] + v
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        theta_h = np.arccos(np.clip(h[:, 1], -1.0, 1.0))
        return _hat(theta_h, n_theta).T @ (power[lit] * cos_i[lit, None])
    raise ValueError(f"view.light: expected 'point', '1/f' or 'env', got {view.light!r}")


def render_views(coverage: NDArray, inkset, views: Sequence[View], env=None) -> list[NDArray[np.float64]]:
    """Linear sRGB pictures (h, w, 3) of the sheet in each view: per composite its radiance
    (the curve through the view's operator), mixed by the filtered coverage."""
    curves = np.asarray(inkset.curves, dtype=np.float64)
    out = []
    for view in views:
        op = view_operator(view, curves.shape[1], env)
        per_composite = np.einsum("ntc,tc->nc", curves, op)
        out.append(np.tensordot(coverage, per_composite, axes=(-1, 0)))
    return out


def _enlarge(img: NDArray, min_side: int) -> NDArray:
    from gamut.proofsheet import MIN_TILE

    k = max(1, -(-max(MIN_TILE, min_side) // min(img.shape[:2])))
    return np.repeat(np.repeat(img, k, axis=0), k, axis=1) if k > 1 else img


def render_sheet(path: str | os.PathLike, coverage: NDArray, inkset, *, title: str, env=None,
                 env_name: str = "", notes: Sequence[str] = ()) -> dict[str, Any]:
    """Write the labelled sheet of the page: a row per light (the point light at three
    tilts, the 1/f environment, the HDR map when given), one exposure for the sheet.
    Returns the views drawn, by row."""
    from gamut import proofsheet as ps

    groups = [("point light", POINT_VIEWS), ("1/f environment", ONE_OVER_F_VIEWS)]
    if env is not None:
        groups.append((env_name or "HDR map", environment_views()))
    tiles, rows = [], []
    n_cols = max(len(v) for _, v in groups)
    for name, views in groups:
        pictures = render_views(coverage, inkset, views, env)
        row = [ps.Tile(_enlarge(img, 0), caption=view.label(env_name)) for view, img in zip(views, pictures)]
        tiles.append(row + [None] * (n_cols - len(row)))
        rows.append(name)
    ps.write_sheet(Path(path), tiles, rows, [f"view {j + 1}" for j in range(n_cols)], title=title, notes=list(notes))
    return {name: [view.label(env_name) for view in views] for name, views in groups}


def write_animation(path: str | os.PathLike, coverage: NDArray, inkset, *, title: str,
                    views: Sequence[View] | None = None, fps: float = 8.0) -> int:
    """Write an animated PNG (APNG, looping) of the sheet as the point light sweeps across it
    (:func:`sweep_views`), each frame labelled with the light's tilt; one exposure for all
    frames. Written under a temporary name and renamed. Returns the number of frames."""
    from PIL import Image

    from gamut import proofsheet as ps

    views = tuple(views or sweep_views())
    pictures = render_views(coverage, inkset, views)
    tiles = [ps.Tile(_enlarge(img, 0), caption=view.label()) for view, img in zip(views, pictures)]
    tone = ps.choose_tone(tiles)
    frames = []
    for tile in tiles:
        img, _, _ = ps.compose_sheet([[tile]], ["point light"], ["the light sweeps through the mirror direction"],
                                     title=title, tone=tone)
        frames.append(Image.fromarray(img))
    size = (max(f.width for f in frames), max(f.height for f in frames))
    frames = [f if f.size == size else _pad(f, size) for f in frames]
    with atomic.atomic_file(path) as tmp:
        frames[0].save(tmp, format="PNG", save_all=True, append_images=frames[1:],
                       duration=int(round(1000.0 / fps)), loop=0, optimize=True)
    return len(frames)


def _pad(frame, size):
    from PIL import Image

    canvas = Image.new("RGB", size, (255, 255, 255))
    canvas.paste(frame, (0, 0))
    return canvas


# --------------------------------------------------------------------------- folder


def resolve_env(name_or_path: str | os.PathLike, width: int = 128):
    """An HDR map by file (``.hdr``, ``.exr``: anything OpenImageIO reads) or by the name of
    one in the reference data's ``envmaps/`` (``$PRINTERD_DATA``), downsampled keeping energy
    to ``width`` texels across."""
    from gamut.envmap import downsample, read_envmap

    path = Path(name_or_path)
    if not path.is_file():
        from gamut.validate import default_data_dir

        candidate = default_data_dir() / "envmaps" / (path.name if path.suffix else f"{path.name}.hdr")
        if candidate.is_file():
            path = candidate
    return downsample(read_envmap(path), width)


def render_folder(folder: str | os.PathLike, out: str | os.PathLike, inkset, *, env=None, env_name: str = "",
                  viewing_distance: float = VIEWING_DISTANCE, width: int = DEFAULT_WIDTH,
                  animation: bool = True, title: str | None = None, prefix: str = "render") -> dict[str, Any]:
    """Render a separation folder (complete or growing) into ``out``: ``<prefix>.png`` (the
    sheet), ``<prefix>-sweep.png`` (the animation) and ``<prefix>.json`` (what was drawn).

    Returns the ``<prefix>.json`` report.
    """
    from halftone.reconstruct import hvs_kernel

    folder, out = Path(folder), Path(out)
    for name in render_files(prefix):  # before any work: never over a device, a FIFO, a folder
        atomic.check_file_target(out / name)
    dots = read_dots(folder, inkset)
    h, w = dots.shape
    factor = max(1, -(-w // int(width)))
    dpi = float(dots.dpi[0])
    kernel = hvs_kernel(dpi, viewing_distance)
    coverage = filtered_coverage(dots.indices, len(inkset.names), kernel, factor)
    out.mkdir(parents=True, exist_ok=True)
    name = title or folder.name
    notes = [f"ink set {inkset.name}; {w} x {h} dots at {dpi:g} dpi"
             + (f", {dots.rows_available} rows printed so far" if dots.rows_available < h else ""),
             f"seen from {viewing_distance:g} in (N\u00e4s\u00e4nen HVS filter), each pixel the mean of "
             f"{factor} x {factor} dots; flat sheet, distant camera and light, one exposure per sheet"]
    views = render_sheet(out / f"{prefix}.png", coverage, inkset, title=f"{name}: the printed sheet (from its dots)",
                         env=env, env_name=env_name, notes=notes)
    files = {"sheet": f"{prefix}.png"}
    if animation:
        n = write_animation(out / f"{prefix}-sweep.png", coverage, inkset,
                            title=f"{name}: the light sweeps across the sheet")
        files["animation"] = f"{prefix}-sweep.png"
        views["animation"] = [f"{n} frames (APNG, 8 per second, looping)"]
    used, counts = np.unique(dots.indices[:dots.rows_available], return_counts=True)
    total = max(1, dots.rows_available * w)
    report = {"folder": str(folder.name), "inkset": inkset.name, "dots": [w, h], "dpi": list(dots.dpi),
              "rows_available": dots.rows_available, "viewing_distance_in": viewing_distance,
              "block": factor, "grid": [int(coverage.shape[1]), int(coverage.shape[0])], "views": views,
              "composites": {inkset.names[int(k)]: round(float(c) / total, 6)
                             for k, c in zip(used, counts)},
              "files": files}
    files["report"] = f"{prefix}.json"
    atomic.write_text(out / f"{prefix}.json", json.dumps(report, indent=2) + "\n")
    return report


def render_files(prefix: str = "render") -> tuple[str, str, str]:
    """The files :func:`render_folder` writes: the sheet, the animation, the report."""
    return f"{prefix}.png", f"{prefix}-sweep.png", f"{prefix}.json"


def is_render_folder(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a previous ``printerctl render``: its ``render.json`` lists
    itself among the files. What ``--out`` may name when it is not empty."""
    report = atomic.read_manifest(Path(folder) / "render.json")
    return isinstance(report, dict) and isinstance(report.get("files"), dict) \
        and report["files"].get("report") == "render.json"


# ------------------------------------------------------------------------------ CLI


def _inkset_for(dots_folder: Path, requested: str | None):
    from halftone import folder as hf
    from printerd import pipeline
    from printerd.proof import DEFAULT_INKSET

    name = requested
    if name is None:
        meta: dict = {}
        try:
            meta = hf.read_job(dots_folder).metadata
        except hf.SeparationFolderError:
            try:
                meta = hf.GrowingReader(dots_folder).metadata or {}
            except hf.SeparationFolderError:
                pass
        name = meta.get("inkset") or DEFAULT_INKSET
    return pipeline.load_inkset(name)


def _run(args: argparse.Namespace) -> int:
    from gamut.envmap import EnvMapError
    from gamut.inks import InkSetError
    from halftone import SeparationFolderError

    folder = Path(args.folder)
    if (folder / "printed").is_dir() and not (folder / "job.json").is_file():
        folder = folder / "printed"  # a demo document folder: its recording
    try:
        # --out: missing, empty or a previous render; its files of their kind (before any work).
        atomic.check_output_folder(args.out, is_render_folder, "a render folder (printerctl render's render.json)",
                                   files=render_files())
        inkset = _inkset_for(folder, args.inkset)
        env = resolve_env(args.env) if args.env else None
        report = render_folder(folder, args.out, inkset, env=env, env_name=Path(args.env).stem if args.env else "",
                               viewing_distance=args.distance, width=args.width, animation=not args.no_animation)
    except (SeparationFolderError, StackError, InkSetError, EnvMapError, KeyError) as exc:
        print(f"printerctl render: error: {str(exc).strip(chr(39))}", file=sys.stderr)
        return 2
    except atomic.OutputError as exc:  # an output not ours to replace: a failure, not bad input
        print(f"printerctl render: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"printerctl render: error: {exc.filename or args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for f in report["files"].values():
            print(Path(args.out) / f)
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``printerctl render``."""
    p = sub.add_parser("render", help="render a separation folder or a recording as the printed sheet looks",
                       description="Render the dots of a separation folder (a proof's separations/, the "
                                   "simulator's recording, a growing folder) as the sheet will look: under a "
                                   "point light at three angles, the 1/f environment and an HDR map, and an "
                                   "animation of the light sweeping across it.")
    p.add_argument("folder", help="separation folder (or a demo document folder with printed/)")
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument("--inkset", help="the printer's ink set (default: the folder's metadata, else the default printer's)")
    p.add_argument("--env", help="HDR lat-long map (.hdr/.exr file, or the name of one in the reference data's envmaps/)")
    p.add_argument("--distance", type=float, default=VIEWING_DISTANCE,
                   help=f"viewing distance in inches (default {VIEWING_DISTANCE:g})")
    p.add_argument("--width", type=int, default=DEFAULT_WIDTH, help=f"largest picture width (default {DEFAULT_WIDTH})")
    p.add_argument("--no-animation", action="store_true", help="the sheet only")
    p.add_argument("--json", action="store_true", help="print render.json")
    p.set_defaults(func=_run)
