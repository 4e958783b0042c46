"""Proof sheets: labelled grids of renderings and Delta E maps, tone-mapped per sheet, as PNG.

One renderer for every picture of reflectance the project shows people (``printerctl proof``,
``printerd demo``, the figures and comparisons). A sheet is a grid of :class:`Tile` s with a
title, a label over every column and beside every row, an optional caption under each tile
(e.g. its Delta E under the 1/f metric), and a colour bar when it holds Delta E maps.

What makes the pictures readable:

- **Size.** Every tile is at least :data:`MIN_TILE` pixels in its smaller dimension (scalar
  maps are enlarged by an integer factor, nearest neighbour, so their pixels stay visible).
- **Supersampled edges.** Spheres are rendered at ``supersample x supersample`` samples per
  pixel and box-filtered; the silhouette pixel holds the covered fraction of the sphere.
  Cylinders are supersampled along the wrap (the axis is already area-averaged curves).
- **Prefiltered environments.** A real HDR map lights the sphere through its texels, each a
  point light, and a pixel reads the theta_h bins of its centre normal only: where the
  pixel's footprint (in normal angle) or the texel pitch (in half-vector angle) is wider
  than a bin, a mirror-like material sees some texels and misses others, and renders as a
  lattice (moire). :class:`EnvironmentView` replaces each texel's half vector by a uniform
  disk of half vectors around it, as wide as the pixel's footprint and the texel pitch
  combined, and gives each theta_h bin the share of the disk at that distance from the
  normal: the map reconstructed between texels and filtered over the pixel ([Wil83]'s
  prefiltering, done in the BRDF's own coordinate).
- **Tone.** One exposure and tone curve per sheet (:func:`choose_tone`): the exposure puts
  the median luminance of the objects' pixels at a display luminance of
  :data:`MID_DISPLAY` (L* about 70), limited to [1/4, 4]; an extended Reinhard curve
  (Reinhard et al. 2002, eq. 4) with its white at the sheet's brightest luminance rolls the
  highlights off so that nothing clips. The curve acts on luminance with the colour's
  chromaticity kept; a colour that would leave the display gamut is desaturated towards
  its own luminance rather than clipped.
- **Delta E maps** are coloured with a perceptually ordered colour map (viridis) from 0 to
  a rounded maximum shared by the sheet, with a labelled colour bar.

Text is drawn with matplotlib's bundled DejaVu Sans through FreeType (no figure machinery:
the layout is computed here, in pixels, and :class:`SheetLayout` says where everything is).

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, figures 4-13.
.. [RSSF02] E. Reinhard, M. Stark, P. Shirley, J. Ferwerda, "Photographic tone reproduction
   for digital images", SIGGRAPH 2002.
.. [Wil83] L. Williams, "Pyramidal parametrics", SIGGRAPH 1983 (prefiltered lookups).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.atomic import check_file_target
from gamut.colour import SRGB_TO_XYZ_D65, linear_srgb_to_lab
from gamut.envmap import EnvMap, downsample, read_envmap
from gamut.metric import OneOverFMetric
from gamut.reflectance import check_curves, theta_h_midpoints
from gamut.render import encode_srgb8, write_png

__all__ = [
    "MIN_TILE",
    "MID_DISPLAY",
    "LIGHT_LABELS",
    "Tile",
    "ToneCurve",
    "choose_tone",
    "area_average",
    "render_sphere",
    "render_cylinder_tile",
    "EnvironmentView",
    "delta_e_map",
    "scalar_tile",
    "SheetLayout",
    "layout_sheet",
    "compose_sheet",
    "write_sheet",
    "document_sheet",
    "lab_statistics",
]

#: Smallest tile side in pixels.
MIN_TILE = 192
#: Display luminance (linear, 0..1) the median object pixel is exposed to (L* ~ 70).
MID_DISPLAY = 0.42
#: Largest display value: headroom below 1 so no pixel reaches code 255.
_DISPLAY_WHITE = 0.985
#: Human names of the lights.
LIGHT_LABELS = {"1/f": "1/f environment", "point": "point light"}

_LUMINANCE = SRGB_TO_XYZ_D65[1]
_BACKGROUND = 255
_INK = 25
_FONT_PT = {"title": 13.0, "label": 11.0, "caption": 9.5, "tick": 9.0}
_DPI = 100.0


# --------------------------------------------------------------------------- tiles


@dataclass
class Tile:
    """One picture of a sheet.

    Attributes
    ----------
    image : ndarray
        (h, w, 3) linear sRGB for ``kind="linear"`` (premultiplied by ``coverage``), or (h, w)
        values for ``kind="scalar"`` (a Delta E map; NaN shows as the background).
    coverage : ndarray (h, w), optional
        Fraction of each pixel the object covers (default: all of it). Tone statistics use
        the pixels covered at least half.
    caption : str
        One line under the tile.
    kind : {"linear", "scalar"}
    """

    image: NDArray[np.float64]
    coverage: NDArray[np.float64] | None = None
    caption: str = ""
    kind: str = "linear"

    def __post_init__(self) -> None:
        if self.kind not in ("linear", "scalar"):
            raise ValueError(f"kind: expected 'linear' or 'scalar', got {self.kind!r}")
        img = np.asarray(self.image, dtype=np.float64)
        want = 3 if self.kind == "linear" else 2
        if img.ndim != want or (want == 3 and img.shape[2] != 3):
            raise ValueError(f"image: expected shape {'(h, w, 3)' if want == 3 else '(h, w)'}, got {img.shape}")
        self.image = img
        if self.coverage is not None:
            cov = np.asarray(self.coverage, dtype=np.float64)
            if cov.shape != img.shape[:2]:
                raise ValueError(f"coverage: expected shape {img.shape[:2]}, got {cov.shape}")
            self.coverage = cov

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape[:2]

    def object_mask(self) -> NDArray[np.bool_]:
        """Pixels covered at least half by the object."""
        if self.coverage is None:
            return np.ones(self.shape, dtype=bool)
        return self.coverage >= 0.5


def area_average(values: ArrayLike, factor: int) -> NDArray[np.float64]:
    """Mean over ``factor x factor`` blocks of the first two axes (partial edge blocks too).

    Rendering is linear in the curves, so averaging curves (or ink weights) over a block is
    averaging the radiance it shows: the exact box prefilter of a reduced picture.
    """
    a = np.asarray(values, dtype=np.float64)
    f = int(factor)
    if f < 1:
        raise ValueError(f"factor: expected a positive integer, got {factor}")
    if f == 1:
        return a.copy()
    h, w = a.shape[:2]
    hh, ww = -(-h // f), -(-w // f)
    pad = [(0, hh * f - h), (0, ww * f - w)] + [(0, 0)] * (a.ndim - 2)
    s = np.pad(a, pad).reshape((hh, f, ww, f) + a.shape[2:]).sum(axis=(1, 3))
    n = np.pad(np.ones((h, w)), pad[:2]).reshape(hh, f, ww, f).sum(axis=(1, 3))
    return s / n.reshape(n.shape + (1,) * (a.ndim - 2))


def _box_down(img: NDArray, ss: int) -> NDArray:
    if ss == 1:
        return img
    h, w = img.shape[0] // ss, img.shape[1] // ss
    return img.reshape((h, ss, w, ss) + img.shape[2:]).mean(axis=(1, 3))


def _check_tile_size(size: int, what: str = "size") -> int:
    size = int(size)
    if size < 2:
        raise ValueError(f"{what}: expected at least 2 pixels, got {size}")
    return size


def render_sphere(rho: ArrayLike, light: str | EnvMap | "EnvironmentView" = "1/f", size: int = MIN_TILE,
                  supersample: int = 4, caption: str = "") -> Tile:
    """A sphere with curves ``rho`` (n_theta, 3), antialiased, as a :class:`Tile`.

    Parameters
    ----------
    rho : array_like (n_theta, 3)
    light : {"1/f", "point"}, EnvMap or EnvironmentView
        The 1/f environment or a point light at the camera (radially symmetric: each
        sub-pixel sample reads the ring image at its theta_o = asin(r)); an environment map
        goes through a prefiltered :class:`EnvironmentView` (build one yourself to reuse it).
    size : int
        Pixels across (the sphere spans the tile).
    supersample : int
        Samples per pixel along each axis (radial lights; the environment view samples the
        silhouette's coverage this finely and prefilters the interior).
    """
    size = _check_tile_size(size)
    ss = max(1, int(supersample))
    arr = check_curves(rho, name="rho")
    if arr.ndim != 2:
        raise ValueError(f"rho: expected one curve set of shape (n_theta, 3), got {arr.shape}")
    if isinstance(light, EnvMap):
        light = EnvironmentView(light, size=size, n_theta=arr.shape[0], supersample=ss)
    if isinstance(light, EnvironmentView):
        return light.render(arr, caption=caption)
    n = arr.shape[0]
    if light == "1/f":
        metric = OneOverFMetric(n)
        rings, grid = metric.image(arr), metric.theta_o
    elif light == "point":
        grid = theta_h_midpoints(n)
        rings = np.pi * arr * np.cos(grid)[:, None]
    else:
        raise ValueError(f"light: expected '1/f', 'point', an EnvMap or an EnvironmentView, got {light!r}")
    m = size * ss
    c = (np.arange(m) + 0.5) / m * 2 - 1
    r = np.hypot(c[None, :], c[:, None])
    inside = r < 1.0
    theta = np.arcsin(np.minimum(r, 1.0))
    fine = np.zeros((m, m, 3))
    for ch in range(3):
        fine[..., ch] = np.where(inside, np.interp(theta, grid, rings[:, ch]), 0.0)
    return Tile(_box_down(fine, ss), _box_down(inside.astype(np.float64), ss), caption)


def render_cylinder_tile(curves: ArrayLike, light: str = "1/f", height: int | None = None,
                         supersample: int = 4, caption: str = "") -> Tile:
    """The svBRDF ``curves`` (H, W, n_theta, 3) on a cylinder ([PR12] section 6), as a Tile.

    The tile is ``W`` pixels wide (reduce the document first with :func:`area_average`) and
    ``height`` high (default ``max(MIN_TILE, round(H * 2 / pi))``: the visible half of the
    cylinder is pi/2 times its diameter). Each image row is the mean of ``supersample``
    wrap angles, so the steep rows near the top and bottom, where many document rows crowd
    into one pixel, are filtered rather than point-sampled.
    """
    from gamut.svbrdf.render import render_cylinder

    c = check_curves(curves, name="curves")
    if c.ndim != 4:
        raise ValueError(f"curves: expected shape (H, W, n_theta, 3), got {c.shape}")
    h = int(height) if height is not None else max(MIN_TILE, round(c.shape[0] * 2 / np.pi))
    _check_tile_size(h, "height")
    ss = max(1, int(supersample))
    fine = render_cylinder(c, light, height=h * ss)
    img = fine.reshape(h, ss, fine.shape[1], 3).mean(axis=1)
    return Tile(img, None, caption)


# --------------------------------------------------------------------- environments


@numba.njit(cache=True, inline="always")
def _disk_arc(r, d, a):  # pragma: no cover - compiled
    """Angle (0..pi) of the circle of radius r around the origin inside the disk of radius a
    centred at distance d (half of the arc, flat geometry)."""
    if r <= 0.0:
        return np.pi if d < a else 0.0
    if r + d <= a:
        return np.pi
    if r >= d + a or r <= d - a:
        return 0.0
    c = (r * r + d * d - a * a) / (2.0 * r * d)
    return np.arccos(min(max(c, -1.0), 1.0))


#: Midpoint-rule steps per theta_h bin of the disk shares.
_SHARE_STEPS = 4


@numba.njit(cache=True, inline="always")
def _bin_range(d, a, dtheta, n_theta):  # pragma: no cover - compiled
    """First and last theta_h bin (clamped to the grid's last) that a disk of radius a
    centred at distance d from the normal reaches."""
    t0 = int(max(d - a, 0.0) / dtheta)
    t1 = int((d + a) / dtheta)
    if t0 > n_theta - 1:
        t0 = n_theta - 1
    if t1 > n_theta - 1:
        t1 = n_theta - 1
    return t0, t1


@numba.njit(cache=True, inline="always")
def _bin_share(t, d, a, dtheta):  # pragma: no cover - compiled
    """Unnormalised share of that disk within bin t: the density 2 r phi(r) (phi:
    :func:`_disk_arc`) integrated over the bin by a midpoint rule."""
    m = 0.0
    for k in range(_SHARE_STEPS):
        r = (t + (k + 0.5) / _SHARE_STEPS) * dtheta
        m += r * _disk_arc(r, d, a)
    return m


@numba.njit(parallel=True, cache=True)
def _accumulate_disk(normals, radii, dirs, half, power, dtheta, op):  # pragma: no cover - compiled
    """op[c, s, t] += power[j, c] cos(theta_i) * (share of a uniform disk of radius radii[s]
    around the half vector h_j that lies at angular distance from n_s within bin t).

    The share of a disk centred at distance d from n, at distance r from n, has density
    2 r phi(r) / (pi a^2) (phi: :func:`_disk_arc`), integrated per bin by a 4-point midpoint
    rule and normalised to one (what falls beyond the last edge goes to the last bin). One
    pixel per parallel iteration (no write conflicts)."""
    n_theta = op.shape[2]
    for s in numba.prange(normals.shape[0]):
        nx, ny, nz = normals[s, 0], normals[s, 1], normals[s, 2]
        a = radii[s]
        shares = np.zeros(n_theta)
        for j in range(dirs.shape[0]):
            ci = nx * dirs[j, 0] + ny * dirs[j, 1] + nz * dirs[j, 2]
            if ci <= 0.0:
                continue
            ch = nx * half[j, 0] + ny * half[j, 1] + nz * half[j, 2]
            d = np.arccos(min(max(ch, -1.0), 1.0))
            t0, t1 = _bin_range(d, a, dtheta, n_theta)
            total = 0.0
            for t in range(t0, t1 + 1):
                m = _bin_share(t, d, a, dtheta)
                shares[t] = m
                total += m
            if total <= 0.0:  # a disk within one sub-step: all of it in its bin
                t = min(int(d / dtheta), n_theta - 1)
                op[0, s, t] += ci * power[j, 0]
                op[1, s, t] += ci * power[j, 1]
                op[2, s, t] += ci * power[j, 2]
                continue
            for t in range(t0, t1 + 1):
                m = ci * shares[t] / total
                shares[t] = 0.0
                op[0, s, t] += m * power[j, 0]
                op[1, s, t] += m * power[j, 1]
                op[2, s, t] += m * power[j, 2]


#: The disk shares of :func:`_accumulate_disk` are tabulated per radius at this many steps
#: of half-vector distance per theta_h bin, and interpolated linearly between them.
_DISK_TABLE_STEPS = 16
#: Tabulated radii: geometric levels this factor apart (interpolated linearly between them).
_DISK_RADIUS_RATIO = 1.06


@numba.njit(parallel=True, cache=True)
def _disk_tables(levels, widths, offsets, n_theta, dtheta, step, n_steps):  # pragma: no cover - compiled
    """Shares of a disk of radius ``levels[l]`` centred at distance ``g * step`` from the
    normal, per theta_h bin from ``base[l, g]`` on (``widths[l]`` bins, flat at
    ``offsets[l] + g * widths[l]``): what :func:`_accumulate_disk` spreads, once per radius
    level and distance step."""
    table = np.zeros(offsets[-1])
    base = np.zeros((len(levels), n_steps + 1), dtype=np.int64)
    for l in numba.prange(len(levels)):
        a = levels[l]
        width = widths[l]
        for g in range(n_steps + 1):
            row = offsets[l] + g * width
            d = g * step
            t0, t1 = _bin_range(d, a, dtheta, n_theta)
            if t1 - t0 + 1 > width:
                t1 = t0 + width - 1
            base[l, g] = t0
            total = 0.0
            for t in range(t0, t1 + 1):
                m = _bin_share(t, d, a, dtheta)
                table[row + t - t0] = m
                total += m
            if total <= 0.0:  # a disk within one sub-step: all of it in its bin
                base[l, g] = min(int(d / dtheta), n_theta - 1)
                for t in range(width):
                    table[row + t] = 0.0
                table[row] = 1.0
            else:
                for t in range(t1 - t0 + 1):
                    table[row + t] /= total
    return table, base


@numba.njit(parallel=True, cache=True)
def _accumulate_tabulated(normals, level, level_w, dirs, half, power, step, table, base, widths, offsets,
                          op):  # pragma: no cover - compiled
    """:func:`_accumulate_disk` with the shares of :func:`_disk_tables`: pixel ``s`` between
    radius levels ``level[s]`` and the next (weight ``level_w[s]`` on the next), each
    linear between two distance steps. Every interpolated share vector sums to one, so the
    energy is the exact kernel's."""
    n_theta = op.shape[2]
    n_steps = base.shape[1] - 1
    n_levels = base.shape[0]
    for s in numba.prange(normals.shape[0]):
        nx, ny, nz = normals[s, 0], normals[s, 1], normals[s, 2]
        l0 = level[s]
        wl = level_w[s]
        for j in range(dirs.shape[0]):
            ci = nx * dirs[j, 0] + ny * dirs[j, 1] + nz * dirs[j, 2]
            if ci <= 0.0:
                continue
            ch = nx * half[j, 0] + ny * half[j, 1] + nz * half[j, 2]
            x = np.arccos(min(max(ch, -1.0), 1.0)) / step
            g = int(x)
            if g >= n_steps:
                g, w = n_steps - 1, 1.0
            else:
                w = x - g
            for li in range(2):
                l = min(l0 + li, n_levels - 1)
                fl = wl if li else 1.0 - wl
                if fl == 0.0:
                    continue
                width = widths[l]
                for side in range(2):
                    gg = g + side
                    f = ci * fl * (w if side else 1.0 - w)
                    if f == 0.0:
                        continue
                    b = base[l, gg]
                    row = offsets[l] + gg * width
                    for k in range(width):
                        m = f * table[row + k]
                        if m != 0.0 and b + k < n_theta:
                            op[0, s, b + k] += m * power[j, 0]
                            op[1, s, b + k] += m * power[j, 1]
                            op[2, s, b + k] += m * power[j, 2]


class EnvironmentView:
    """A sphere under an HDR lat-long map, prefiltered for the pixel footprint.

    Same camera, sampling and ``"mean"`` normalisation as
    :class:`gamut.metric.EnvironmentMetric` (orthographic, on the horizon, looking at the
    map's centre; a white Lambertian sphere has mean luminance 1), but each texel's half
    vector is spread over a disk of radius ``hypot(footprint / sqrt(pi), pitch)`` (pixel
    footprint in normal angle, texel pitch in half-vector angle; the module docstring says
    why), and each theta_h bin gets the disk's share at its distance. Built once
    (``size^2 x n_theta x 3`` floats) and renders any curves.

    Parameters
    ----------
    env : EnvMap, str or Path
    size : int
        Tile size in pixels.
    n_theta : int
    env_width : int
        Working width of the map (area-downsampled, energy kept).
    supersample : int
        Coverage samples per pixel along each axis at the silhouette.
    prefilter : bool
        False spreads nothing (point-sampled bins, as the metric does; for comparison).
    exact : bool
        Compute every disk's shares for its own radius and distance (the reference); default
        False tabulates them (radii :data:`_DISK_RADIUS_RATIO` apart, :data:`_DISK_TABLE_STEPS`
        distance steps a bin) and interpolates.
    """

    def __init__(self, env: EnvMap | str | Path, size: int = MIN_TILE, n_theta: int = 90, env_width: int = 256,
                 supersample: int = 4, prefilter: bool = True, exact: bool = False) -> None:
        env = env if isinstance(env, EnvMap) else read_envmap(env)
        env = downsample(env, env_width) if env.width > env_width else env
        self.envmap = env
        self.size = size = _check_tile_size(size)
        self.n_theta = int(n_theta)
        ss = max(1, int(supersample))
        # coverage of each pixel, and the normal at the centroid of its covered samples
        m = size * ss
        c = (np.arange(m) + 0.5) / m * 2 - 1
        x, y = np.broadcast_to(c[None, :], (m, m)), np.broadcast_to(-c[:, None], (m, m))
        inside = (x * x + y * y) < 1.0
        cov = _box_down(inside.astype(np.float64), ss)
        with np.errstate(invalid="ignore"):
            cx = _box_down(np.where(inside, x, 0.0), ss) / cov
            cy = _box_down(np.where(inside, y, 0.0), ss) / cov
        rows, cols = np.nonzero(cov > 0)
        px, py = cx[rows, cols], cy[rows, cols]
        r2 = np.minimum(px * px + py * py, 1.0 - 1e-9)
        normals = np.stack([px, py, np.sqrt(1.0 - r2)], axis=-1)
        dtheta = (np.pi / 2) / self.n_theta
        if prefilter:
            # the pixel's square of normals as the disk of equal area; the texels (points at a
            # half-vector pitch of half the direction pitch) as disks one pitch in radius,
            # which overlap like a tent (linear interpolation); combined in quadrature
            footprint = np.minimum((2.0 / size) / np.sqrt(np.maximum(1.0 - r2, 1e-4)), 0.5)
            pitch = np.pi / env.height / 2.0
            radii = np.hypot(footprint / math.sqrt(np.pi), pitch)
        else:
            radii = np.zeros(len(normals))
        dirs = env.directions().reshape(-1, 3)
        power = (env.radiance * env.solid_angles()[..., None]).reshape(-1, 3)
        keep = power.sum(axis=1) > 0
        dirs, power = dirs[keep], power[keep]
        hv = dirs + np.array([0.0, 0.0, 1.0])
        norm = np.linalg.norm(hv, axis=1)
        ok = norm > 1e-12
        dirs, power, hv = dirs[ok], power[ok], hv[ok] / norm[ok, None]
        op = np.zeros((3, len(normals), self.n_theta))
        args = (np.ascontiguousarray(normals), np.ascontiguousarray(dirs), np.ascontiguousarray(hv),
                np.ascontiguousarray(power))
        if exact or not prefilter:
            _accumulate_disk(args[0], np.ascontiguousarray(radii, dtype=np.float64), *args[1:], dtheta, op)
        else:
            # the disks' shares tabulated once per radius level and distance step: the same
            # operator to about 1e-3 (tests/test_proofsheet.py), several times faster
            lo, hi = float(radii.min()), float(radii.max())
            n_levels = max(2, int(math.ceil(math.log(max(hi / lo, 1.0)) / math.log(_DISK_RADIUS_RATIO))) + 1)
            levels = lo * _DISK_RADIUS_RATIO ** np.arange(n_levels)
            pos = np.log(radii / lo) / math.log(_DISK_RADIUS_RATIO)
            level = np.minimum(pos.astype(np.int64), n_levels - 2)
            level_w = np.clip(pos - level, 0.0, 1.0)
            step = dtheta / _DISK_TABLE_STEPS
            n_steps = int(math.ceil((math.pi / 2 + 2 * hi + 2 * dtheta) / step))  # beyond: the last bin
            widths = (2.0 * levels / dtheta).astype(np.int64) + 3
            offsets = np.concatenate([[0], np.cumsum(widths * (n_steps + 1))]).astype(np.int64)
            table, base = _disk_tables(levels, widths, offsets, self.n_theta, dtheta, step, n_steps)
            _accumulate_tabulated(args[0], level, level_w, *args[1:], step, table, base, widths, offsets, op)
        white = _LUMINANCE @ (op.sum(axis=2) / np.pi)
        area = cov[rows, cols]
        ref = float(white @ area / area.sum())
        if not ref > 0:
            raise ValueError(f"{env.name or 'envmap'}: the map lights the sphere with zero luminance")
        self.operator = op / ref
        self.pixels = np.stack([rows, cols], axis=-1)
        self.coverage = cov
        self.name = env.name or "environment"

    def render(self, rho: ArrayLike, caption: str = "") -> Tile:
        """The sphere with curves ``rho`` (n_theta, 3)."""
        arr = check_curves(rho, name="rho", n_theta=self.n_theta)
        img = np.zeros((self.size, self.size, 3))
        vals = np.einsum("cst,tc->sc", self.operator, arr)
        img[self.pixels[:, 0], self.pixels[:, 1]] = vals * self.coverage[self.pixels[:, 0], self.pixels[:, 1], None]
        return Tile(img, self.coverage.copy(), caption)


# ------------------------------------------------------------------------- delta E


def delta_e_map(target: ArrayLike, mapped: ArrayLike, metric=None) -> NDArray[np.float64]:
    """Per-pixel distance of ``mapped`` from ``target`` (both (H, W, n_theta, 3)), default 1/f."""
    t = check_curves(target, name="target")
    m = check_curves(mapped, name="mapped", n_theta=t.shape[-2])
    if t.shape != m.shape or t.ndim != 4:
        raise ValueError(f"target and mapped: expected equal shapes (H, W, n_theta, 3), got {t.shape} and {m.shape}")
    metric = metric if metric is not None else OneOverFMetric(t.shape[-2])
    return np.asarray(metric.distance(t, m), dtype=np.float64)


def scalar_tile(values: ArrayLike, caption: str = "", min_size: int = MIN_TILE) -> Tile:
    """A scalar map (h, w) enlarged by the smallest integer factor that makes its smaller
    side at least ``min_size`` (nearest neighbour: one value, one visible block)."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or v.size == 0:
        raise ValueError(f"values: expected a non-empty (h, w) map, got shape {v.shape}")
    k = max(1, -(-int(min_size) // min(v.shape)))
    return Tile(np.repeat(np.repeat(v, k, axis=0), k, axis=1), None, caption, "scalar")


# ---------------------------------------------------------------------------- tone


@dataclass(frozen=True)
class ToneCurve:
    """Display mapping of a sheet: ``Ld = s * x (1 + x / w^2) / (1 + x)``, ``x = exposure * L``.

    ``w`` (``white``) is the exposed luminance shown at the top of the display range ``s``
    (:data:`_DISPLAY_WHITE`); the colour keeps its chromaticity (scaled by Ld / L) and is
    desaturated towards Ld where a channel would exceed ``s``.
    """

    exposure: float
    white: float

    def display_luminance(self, lum: ArrayLike) -> NDArray[np.float64]:
        x = np.maximum(np.asarray(lum, dtype=np.float64), 0.0) * self.exposure
        w2 = self.white * self.white
        return _DISPLAY_WHITE * x * (1.0 + x / w2) / (1.0 + x)

    def apply(self, linear: ArrayLike) -> NDArray[np.float64]:
        """Linear sRGB (..., 3) -> display-linear sRGB in [0, s]."""
        rgb = np.maximum(np.asarray(linear, dtype=np.float64), 0.0)
        lum = rgb @ _LUMINANCE
        ld = self.display_luminance(lum)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(lum[..., None] > 0, rgb * (ld / lum)[..., None], 0.0)
        peak = out.max(axis=-1)
        over = peak > _DISPLAY_WHITE
        if np.any(over):
            # blend towards the grey of the same luminance until the largest channel fits
            t = np.where(over, (_DISPLAY_WHITE - ld) / np.maximum(peak - ld, 1e-12), 1.0)
            out = ld[..., None] + (out - ld[..., None]) * np.clip(t, 0.0, 1.0)[..., None]
        return np.clip(out, 0.0, _DISPLAY_WHITE)

    def encode(self, linear: ArrayLike) -> NDArray[np.uint8]:
        """Linear sRGB -> 8-bit sRGB through the curve."""
        return encode_srgb8(self.apply(linear))


def choose_tone(tiles: list[Tile]) -> ToneCurve:
    """The tone curve of a sheet of ``tiles`` (the linear ones; see the module docstring).

    The exposure k solves ``Ld(k * median) = MID_DISPLAY`` with the curve's white at
    ``max(k * brightest, 1.5)``, and is limited to [1/4, 4]; a sheet with no lit pixel gets
    k = 1.
    """
    lums = [t.image[t.object_mask()] @ _LUMINANCE for t in tiles if t.kind == "linear"]
    lums = [x for x in lums if x.size]
    if not lums:
        return ToneCurve(1.0, 1.5)
    lum = np.concatenate(lums)
    med, top = float(np.median(lum)), float(lum.max())
    if not med > 0:
        return ToneCurve(1.0, max(top, 1.5))

    def shown(k: float) -> float:
        return float(ToneCurve(k, max(k * top, 1.5)).display_luminance(med))

    lo, hi = 0.25, 4.0
    if shown(lo) >= MID_DISPLAY:
        k = lo
    elif shown(hi) <= MID_DISPLAY:
        k = hi
    else:
        for _ in range(60):  # shown(k) increases with k
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if shown(mid) < MID_DISPLAY else (lo, mid)
        k = math.sqrt(lo * hi)
    return ToneCurve(k, max(k * top, 1.5))


# -------------------------------------------------------------------------- text


@functools.lru_cache(maxsize=1)
def _font_path() -> str:
    from matplotlib import font_manager

    return font_manager.findfont("DejaVu Sans")


@functools.lru_cache(maxsize=512)
def _text_bitmap(text: str, kind: str) -> NDArray[np.uint8]:
    """Coverage (h, w) of ``text`` set in DejaVu Sans at the size of ``kind``."""
    from matplotlib import ft2font

    font = ft2font.FT2Font(_font_path())
    font.set_size(_FONT_PT[kind], _DPI)
    font.set_text(text or " ", 0.0)
    font.draw_glyphs_to_bitmap(antialiased=True)
    img = np.asarray(font.get_image(), dtype=np.uint8)
    if img.size == 0:
        img = np.zeros((1, 1), np.uint8)
    return img.copy()


def _text_size(text: str, kind: str) -> tuple[int, int]:
    """(width, height) in pixels of ``text`` as drawn."""
    h, w = _text_bitmap(text, kind).shape
    return w, h


# ------------------------------------------------------------------------- layout

Box = tuple[int, int, int, int]  # x, y, width, height (pixels, origin top left)


@dataclass
class SheetLayout:
    """Where every element of a sheet goes (pixels, (x, y, width, height), origin top left).

    Attributes
    ----------
    width, height : int
        Canvas size.
    tiles : dict[(row, col), Box]
    texts : list[tuple[str, str, Box]]
        ``(role, text, box)``: role is "title", "column", "row", "caption", "note" or "tick".
    colour_bar : Box or None
    """

    width: int
    height: int
    tiles: dict[tuple[int, int], Box] = field(default_factory=dict)
    texts: list[tuple[str, str, Box]] = field(default_factory=list)
    colour_bar: Box | None = None

    def boxes(self, role: str) -> list[tuple[str, Box]]:
        """``(text, box)`` of every text of ``role``."""
        return [(t, b) for r, t, b in self.texts if r == role]


_MARGIN, _GAP, _PAD = 16, 12, 6
_BAR_W, _BAR_GAP = 18, 18


def layout_sheet(tiles: list[list[Tile | None]], rows: list[str], cols: list[str], title: str = "",
                 notes: list[str] = (), colour_bar: tuple[float, float] | None = None,
                 bar_label: str = "\u0394E (1/f)") -> SheetLayout:
    """Lay out a grid: title; column labels; each row's label at its left; each tile centred
    in its cell with its caption under it; notes under the grid; the colour bar at the right."""
    n_r, n_c = len(tiles), max((len(r) for r in tiles), default=0)
    if len(rows) != n_r or len(cols) != n_c:
        raise ValueError(f"labels: {len(rows)} row and {len(cols)} column labels for a {n_r} x {n_c} grid")
    for i, row in enumerate(tiles):
        for j, t in enumerate(row):
            if t is not None and min(t.shape) < MIN_TILE:
                raise ValueError(f"tile ({i}, {j}): {t.shape[1]} x {t.shape[0]} px, below the {MIN_TILE} px minimum")
    cap_h = _text_size("Ag", "caption")[1] + _PAD
    any_caption = [any(t is not None and t.caption for t in row) for row in tiles]
    col_w = [max([t.shape[1] for row in tiles if j < len(row) and (t := row[j]) is not None] +
                 [_text_size(cols[j], "label")[0], MIN_TILE]) for j in range(n_c)]
    col_w = [max(w, max([_text_size(t.caption, "caption")[0] for row in tiles if j < len(row)
                         and (t := row[j]) is not None] + [0])) for j, w in enumerate(col_w)]
    row_h = [max([t.shape[0] for t in row if t is not None] + [MIN_TILE]) + (cap_h if any_caption[i] else 0)
             for i, row in enumerate(tiles)]
    label_w = max([_text_size(r, "label")[0] for r in rows] + [0])
    x0 = _MARGIN + (label_w + _GAP if label_w else 0)
    y = _MARGIN
    lay = SheetLayout(0, 0)
    if title:
        tw, th = _text_size(title, "title")
        lay.texts.append(("title", title, (_MARGIN, y, tw, th)))
        y += th + _GAP
    lab_h = max([_text_size(c, "label")[1] for c in cols] + [0])
    xs = np.concatenate([[x0], x0 + np.cumsum([w + _GAP for w in col_w])]).astype(int)
    for j, c in enumerate(cols):
        tw, th = _text_size(c, "label")
        lay.texts.append(("column", c, (int(xs[j] + (col_w[j] - tw) // 2), y, tw, th)))
    y += lab_h + _PAD
    grid_right = int(xs[-1] - _GAP)
    for i, row in enumerate(tiles):
        tile_h = row_h[i] - (cap_h if any_caption[i] else 0)
        tw, th = _text_size(rows[i], "label")
        lay.texts.append(("row", rows[i], (_MARGIN, y + (tile_h - th) // 2, tw, th)))
        for j, t in enumerate(row):
            if t is None:
                continue
            h, w = t.shape
            bx = int(xs[j] + (col_w[j] - w) // 2)
            by = int(y + (tile_h - h) // 2)
            lay.tiles[(i, j)] = (bx, by, w, h)
            if t.caption:
                cw, ch = _text_size(t.caption, "caption")
                lay.texts.append(("caption", t.caption, (int(xs[j] + (col_w[j] - cw) // 2), y + tile_h + _PAD // 2, cw, ch)))
        y += row_h[i] + _GAP
    right = grid_right
    if colour_bar is not None:
        bar_top = lay.texts[0][2][1] + lay.texts[0][2][3] + _GAP if title else _MARGIN
        bar_top += lab_h + _PAD
        bar_h = max(MIN_TILE, y - _GAP - bar_top)
        bx = grid_right + _BAR_GAP
        lay.colour_bar = (bx, bar_top, _BAR_W, bar_h)
        lo, hi = colour_bar
        tick_w = 0
        for v in _ticks(lo, hi):
            label = _tick_label(v)
            tw, th = _text_size(label, "tick")
            ty = int(bar_top + (hi - v) / (hi - lo) * (bar_h - 1) - th / 2)
            lay.texts.append(("tick", label, (bx + _BAR_W + 4, ty, tw, th)))
            tick_w = max(tick_w, tw)
        name = bar_label
        tw, th = _text_size(name, "tick")
        lay.texts.append(("tick", name, (bx, bar_top - th - th // 2 - 4, tw, th)))
        right = bx + max(_BAR_W + 4 + tick_w, tw)
    for note in notes:
        tw, th = _text_size(note, "caption")
        lay.texts.append(("note", note, (_MARGIN, y, tw, th)))
        y += th + _PAD // 2
        right = max(right, _MARGIN + tw)
    right = max(right, *(b[0] + b[2] for _, _, b in lay.texts)) if lay.texts else right
    lay.width = int(right + _MARGIN)
    lay.height = int(y + _MARGIN - _GAP + _PAD)
    return lay


def _nice_max(v: float) -> float:
    if not v > 0 or not math.isfinite(v):
        return 1.0
    e = 10 ** math.floor(math.log10(v))
    for m in (1, 2, 2.5, 5, 10):
        if m * e >= v:
            return float(m * e)
    return float(10 * e)


def _ticks(lo: float, hi: float) -> list[float]:
    return [lo + (hi - lo) * k / 4 for k in range(5)]


def _tick_label(v: float) -> str:
    return f"{v:.3g}"


# ----------------------------------------------------------------------- compose


def _colourise(values: NDArray, vmax: float) -> NDArray[np.uint8]:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    rgba = cmap(np.clip(np.nan_to_num(values, nan=0.0) / vmax, 0.0, 1.0), bytes=True)
    out = rgba[..., :3].copy()
    out[np.isnan(values)] = _BACKGROUND
    return out


def _blit_text(canvas: NDArray[np.uint8], text: str, kind: str, box: Box) -> None:
    bmp = _text_bitmap(text, kind).astype(np.float64) / 255.0
    x, y, w, h = box
    region = canvas[y:y + h, x:x + w]
    a = bmp[: region.shape[0], : region.shape[1], None]
    region[...] = np.round(region * (1 - a) + _INK * a).astype(np.uint8)


_TEXT_KIND = {"title": "title", "column": "label", "row": "label", "caption": "caption", "note": "caption",
              "tick": "tick"}


def compose_sheet(tiles: list[list[Tile | None]], rows: list[str], cols: list[str], title: str = "",
                  notes: list[str] = (), tone: ToneCurve | None = None,
                  delta_e_max: float | None = None, bar_label: str = "\u0394E (1/f)"
                  ) -> tuple[NDArray[np.uint8], SheetLayout, ToneCurve]:
    """The sheet as an 8-bit sRGB image (H, W, 3), its layout and the tone curve used.

    Parameters
    ----------
    tiles : list of rows of Tile or None
    rows, cols : list of str
        Row and column labels.
    title : str
    notes : list of str
        Lines under the grid (what the gamut is, how the exposure was set...).
    tone : ToneCurve, optional
        Default :func:`choose_tone` over the linear tiles.
    delta_e_max : float, optional
        Top of the scalar tiles' colour scale (default: their maximum, rounded up to 1, 2,
        2.5 or 5 times a power of ten).
    bar_label : str
        The colour bar's title (what the scalar tiles measure).
    """
    flat = [t for row in tiles for t in row if t is not None]
    tone = tone if tone is not None else choose_tone(flat)
    scalars = [t for t in flat if t.kind == "scalar"]
    bar = None
    if scalars:
        vmax = delta_e_max or _nice_max(max(float(np.nanmax(t.image)) if np.isfinite(t.image).any() else 0.0
                                            for t in scalars))
        bar = (0.0, float(vmax))
    lay = layout_sheet(tiles, rows, cols, title, list(notes), bar, bar_label)
    canvas = np.full((lay.height, lay.width, 3), _BACKGROUND, np.uint8)
    for (i, j), (x, y, w, h) in lay.tiles.items():
        t = tiles[i][j]
        if t.kind == "linear":
            canvas[y:y + h, x:x + w] = tone.encode(t.image)
        else:
            canvas[y:y + h, x:x + w] = _colourise(t.image, bar[1])
    if lay.colour_bar is not None:
        x, y, w, h = lay.colour_bar
        ramp = np.linspace(bar[1], bar[0], h)[:, None].repeat(w, axis=1)
        canvas[y:y + h, x:x + w] = _colourise(ramp, bar[1])
    for role, text, box in lay.texts:
        _blit_text(canvas, text, _TEXT_KIND[role], box)
    return canvas, lay, tone


def write_sheet(path: str | Path, tiles: list[list[Tile | None]], rows: list[str], cols: list[str],
                title: str = "", notes: list[str] = (), tone: ToneCurve | None = None,
                delta_e_max: float | None = None, bar_label: str = "\u0394E (1/f)") -> SheetLayout:
    """Compose a sheet (:func:`compose_sheet`) and write it as PNG atomically
    (:func:`gamut.render.write_png`: never over a device or a folder, mode ``0644``)."""
    path = Path(path)
    check_file_target(path)  # before the composing
    img, lay, _ = compose_sheet(tiles, rows, cols, title, notes, tone, delta_e_max, bar_label)
    write_png(path, img)
    return lay


# --------------------------------------------------------------------- documents


def lab_statistics(img8: NDArray[np.uint8]) -> tuple[float, float]:
    """(mean L*, fraction of pixels with a channel at 255) of an 8-bit sRGB image."""
    v = img8.astype(np.float64) / 255.0
    lin = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
    return float(linear_srgb_to_lab(lin)[..., 0].mean()), float((img8 == 255).any(axis=-1).mean())


def document_sheet(target: ArrayLike, mapped: ArrayLike, mapped_label: str = "mapped",
                   title: str = "", notes: list[str] = (), height: int | None = None,
                   supersample: int = 4) -> tuple[list[list[Tile | None]], list[str], list[str], NDArray[np.float64]]:
    """The proof of a document: target and mapped cylinders under the 1/f environment and a
    point light, and the Delta E (1/f) map, as ``(tiles, rows, cols, delta_e)`` for
    :func:`write_sheet`.

    ``target`` and ``mapped`` are the (already reduced, see :func:`area_average`) curves
    (H, W, n_theta, 3). The captions give the mean and largest Delta E.
    """
    t = check_curves(target, name="target")
    m = check_curves(mapped, name="mapped", n_theta=t.shape[-2])
    de = delta_e_map(t, m)
    if height is None:
        height = max(MIN_TILE, round(t.shape[0] * 2 / np.pi))
    width_scale = max(1, -(-MIN_TILE // t.shape[1]))
    if width_scale > 1:  # narrow documents: repeat columns so the tile is wide enough
        t = np.repeat(t, width_scale, axis=1)
        m = np.repeat(m, width_scale, axis=1)
    rows_out: list[list[Tile | None]] = []
    for light in ("1/f", "point"):
        rows_out.append([render_cylinder_tile(t, light, height, supersample),
                         render_cylinder_tile(m, light, height, supersample)])
    rows_out[0][1].caption = f"\u0394E 1/f: mean {float(de.mean()):.2f}, max {float(de.max()):.2f}"
    rows_out[0].append(scalar_tile(de, caption="per pixel, document plane"))
    rows_out[1].append(None)
    return rows_out, [LIGHT_LABELS["1/f"], LIGHT_LABELS["point"]], ["target", mapped_label, "\u0394E map (1/f)"], de
