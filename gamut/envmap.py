"""HDR latitude-longitude environment maps: read, validate, downsample keeping energy.

Layout (the usual lat-long convention, +Y up): row 0 is the zenith, rows run down to the nadir
uniformly in the polar angle theta in [0, pi]; columns run uniformly in azimuth. Texel (y, x)
has centre direction

    theta = pi (y + 0.5) / H,   phi = 2 pi ((x + 0.5) / W - 0.5),
    d = (sin(theta) sin(phi), cos(theta), -sin(theta) cos(phi)),

so the map's centre column looks along -Z (and +X is to its right), and solid angle

    dOmega_y = (2 pi / W) (cos(theta_top) - cos(theta_bottom)).

Downsampling integrates the (piecewise-constant) source radiance exactly over each target
texel: overlaps are measured in cos(theta) for rows and in phi for columns, so the total
energy sum_j L_j dOmega_j (per channel) is unchanged.

References
----------
.. [Deb98] P. Debevec, Rendering synthetic objects into real scenes, SIGGRAPH 1998 (light probes).
.. [War91] G. Ward, Real pixels, Graphics Gems II, 1991 (the Radiance RGBE .hdr format).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "EnvMap",
    "EnvMapError",
    "read_envmap",
    "downsample",
    "constant_envmap",
    "texel_directions",
    "row_solid_angles",
]


class EnvMapError(ValueError):
    """An environment map file is unreadable, truncated or not a valid lat-long HDR map."""


def _row_edges(height: int) -> NDArray[np.float64]:
    return np.linspace(0.0, np.pi, height + 1)


def row_solid_angles(height: int, width: int) -> NDArray[np.float64]:
    """Solid angle of one texel in each row, shape (height,); they sum (x width) to 4 pi."""
    e = _row_edges(height)
    return (2 * np.pi / width) * (np.cos(e[:-1]) - np.cos(e[1:]))


def texel_directions(height: int, width: int) -> NDArray[np.float64]:
    """Unit direction of each texel centre, shape (height, width, 3) (see module docstring)."""
    theta = np.pi * (np.arange(height) + 0.5) / height
    phi = 2 * np.pi * ((np.arange(width) + 0.5) / width - 0.5)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    return np.stack(
        [st * np.sin(phi)[None, :], np.broadcast_to(ct, (height, width)), -st * np.cos(phi)[None, :]], axis=-1
    )


@dataclass(frozen=True)
class EnvMap:
    """A lat-long environment: radiance (height, width, 3), linear RGB, float64.

    Attributes
    ----------
    radiance : ndarray (H, W, 3)
    name : str
        File stem, or a description for synthetic maps.
    """

    radiance: NDArray[np.float64]
    name: str = ""

    def __post_init__(self) -> None:
        # a copy: the map is read-only and must neither freeze nor alias the caller's array
        r = np.array(self.radiance, dtype=np.float64, copy=True)
        if r.ndim != 3 or r.shape[2] != 3 or r.shape[0] < 1 or r.shape[1] < 1:
            raise EnvMapError(f"{self.name or 'envmap'}: expected radiance of shape (H, W, 3), got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise EnvMapError(f"{self.name or 'envmap'}: radiance contains NaN or infinite values")
        if np.any(r < 0):
            raise EnvMapError(f"{self.name or 'envmap'}: radiance contains negative values")
        r.setflags(write=False)
        object.__setattr__(self, "radiance", r)

    @property
    def height(self) -> int:
        return int(self.radiance.shape[0])

    @property
    def width(self) -> int:
        return int(self.radiance.shape[1])

    def solid_angles(self) -> NDArray[np.float64]:
        """Per-texel solid angle, shape (H, W)."""
        return np.broadcast_to(row_solid_angles(self.height, self.width)[:, None], (self.height, self.width))

    def directions(self) -> NDArray[np.float64]:
        """Per-texel direction, shape (H, W, 3)."""
        return texel_directions(self.height, self.width)

    def energy(self) -> NDArray[np.float64]:
        """Total ``sum_j L_j dOmega_j`` per channel, shape (3,)."""
        return np.einsum("hwc,hw->c", self.radiance, self.solid_angles())


def read_envmap(path: str | Path) -> EnvMap:
    """Read an HDR lat-long map (any format OpenImageIO reads; Radiance .hdr expected).

    Raises
    ------
    EnvMapError
        Naming the file: cannot be opened, read error (e.g. truncated: the scanline is quoted),
        fewer than 3 channels, not 2:1 (lat-long), NaN/inf or negative texels.
    """
    import OpenImageIO as oiio

    path = Path(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise EnvMapError(f"{path}: cannot open as an image: {oiio.geterror().strip() or 'unknown error'}")
    try:
        spec = inp.spec()
        w, h, nc = spec.width, spec.height, spec.nchannels
        if nc < 3:
            raise EnvMapError(f"{path}: expected at least 3 colour channels, got {nc}")
        if w != 2 * h:
            raise EnvMapError(f"{path}: a lat-long map is twice as wide as high; got {w} x {h}")
        pixels = inp.read_image(0, 0, 0, 3, oiio.FLOAT)
        if pixels is None:
            raise EnvMapError(f"{path}: read error (truncated or corrupt file?): {inp.geterror().strip()}")
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float64).reshape(h, w, 3)
    try:
        return EnvMap(pixels, name=path.stem)
    except EnvMapError as exc:
        raise EnvMapError(f"{path}: {exc}") from None


def _overlap(src_edges: NDArray, dst_edges: NDArray) -> NDArray[np.float64]:
    """Length of the overlap of each dst interval with each src interval, shape (dst, src)."""
    lo = np.maximum(dst_edges[:-1, None], src_edges[None, :-1])
    hi = np.minimum(dst_edges[1:, None], src_edges[None, 1:])
    return np.clip(hi - lo, 0.0, None)


def downsample(env: EnvMap, width: int) -> EnvMap:
    """Area-weighted downsample to (width / 2, width), keeping the energy of each channel.

    A map already at most ``width`` wide is returned unchanged (no upsampling).
    """
    width = int(width)
    if width < 2 or width % 2:
        raise ValueError(f"width: expected an even number >= 2, got {width}")
    if env.width <= width:
        return env
    height = width // 2
    # rows: overlap in cos(theta) (solid-angle measure), columns: overlap in phi
    ry = _overlap(-np.cos(_row_edges(env.height)), -np.cos(_row_edges(height)))  # (h, H)
    rx = _overlap(np.linspace(0, 1, env.width + 1), np.linspace(0, 1, width + 1))  # (w, W)
    rows = (ry @ env.radiance.reshape(env.height, -1)).reshape(height, env.width, 3)  # (h, W, 3)
    energy = np.einsum("kx,ixc->ikc", rx, rows, optimize=True)
    area = ry.sum(1)[:, None] * rx.sum(1)[None, :]
    return EnvMap(energy / area[..., None], name=env.name)


def constant_envmap(radiance: ArrayLike = (1.0, 1.0, 1.0), width: int = 32, name: str = "constant") -> EnvMap:
    """A map of constant radiance (the white furnace), shape (width / 2, width, 3)."""
    rgb = np.broadcast_to(np.asarray(radiance, dtype=np.float64), (3,))
    return EnvMap(np.broadcast_to(rgb, (width // 2, width, 3)).copy(), name=name)
