"""Reconstruction check: how close does the halftone look to the weights it stands for?

The printed page is rendered back to continuous tone by low-pass filtering its one-hot
composite planes with a model of the human visual system (HVS), and compared with the equally
filtered weights. The smaller the HVS-weighted error, the less visible the halftone texture.

Filters (``HVS_FILTERS``), both normalised to unit DC gain:

``"nasanen"``
    Näsänen's (1984) exponential contrast sensitivity, H(f) = exp(-f / (c ln L + d)) with
    f in cycles/degree, c = 0.525, d = 3.91 and display luminance L = 11 cd/m^2, as used in
    direct binary search (Analoui and Allebach 1992; Kim and Allebach 2002). Its 2-D inverse
    Fourier transform is closed-form, h(r) = s / (2 pi (s^2 + r^2)^{3/2}) with
    s = 1 / (2 pi f0) in dots, f0 the cut-off converted to cycles/dot at the viewing distance
    and resolution. Sampled on a disc of radius 10 s (the tail beyond holds s / R of the mass).
``"gaussian"``
    A Gaussian of standard deviation ``sigma`` arcminutes at the eye (default 1.2 arcmin,
    about the width of the foveal point spread).

References
----------
.. [Näs84] R. Näsänen, "Visibility of halftone dot textures", IEEE Trans. SMC 14(6), 920-924,
   1984.
.. [AA92] M. Analoui, J. P. Allebach, "Model-based halftoning using direct binary search",
   Proc. SPIE 1666, 96-108, 1992.
.. [KA02] S. H. Kim, J. P. Allebach, "Impact of HVS models on model-based halftoning", IEEE
   TIP 11(3), 258-269, 2002.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["HVS_FILTERS", "dots_per_degree", "hvs_kernel", "lowpass", "PlaneFilter", "render_halftone",
           "hvs_error"]

NASANEN_C = 0.525
NASANEN_D = 3.91


def dots_per_degree(dpi: float, viewing_distance: float) -> float:
    """Printer dots per degree of visual angle at ``viewing_distance`` inches."""
    if dpi <= 0 or viewing_distance <= 0:
        raise ValueError(f"dpi and viewing_distance must be > 0; got {dpi}, {viewing_distance}")
    return viewing_distance * math.tan(math.radians(1.0)) * dpi


def _nasanen(dpd: float, luminance: float = 11.0) -> np.ndarray:
    f0 = (NASANEN_C * math.log(luminance) + NASANEN_D) / dpd  # cycles per dot
    s = 1.0 / (2.0 * math.pi * f0)
    radius = max(1, math.ceil(10.0 * s))
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    k = s / (2.0 * math.pi * (s * s + x * x + y * y) ** 1.5)
    return k / k.sum()


def _gaussian(dpd: float, sigma_arcmin: float = 1.2) -> np.ndarray:
    sigma = sigma_arcmin / 60.0 * dpd
    radius = max(1, math.ceil(4.0 * sigma))
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    k = np.exp(-(x * x + y * y) / (2.0 * sigma * sigma))
    return k / k.sum()


HVS_FILTERS: dict[str, Callable[..., np.ndarray]] = {"nasanen": _nasanen, "gaussian": _gaussian}


def hvs_kernel(dpi: float = 600.0, viewing_distance: float = 12.0, model: str = "nasanen",
               **params: float) -> np.ndarray:
    """Spatial HVS low-pass kernel (2R+1, 2R+1) in printer dots, summing to 1.

    Parameters
    ----------
    dpi : float
        Printer resolution.
    viewing_distance : float
        Inches from eye to page (12 in is reading distance).
    model : {"nasanen", "gaussian"}
        A key of ``HVS_FILTERS``.
    **params
        ``luminance`` (cd/m^2) for "nasanen", ``sigma_arcmin`` for "gaussian".
    """
    try:
        make = HVS_FILTERS[model]
    except KeyError:
        raise ValueError(f"unknown HVS model {model!r}; known: {', '.join(HVS_FILTERS)}") from None
    return make(dots_per_degree(dpi, viewing_distance), **params)


def lowpass(planes: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Filter each plane of (H, W, N) with ``kernel``, reflecting at the borders."""
    # Imported here: scipy.signal costs ~1.5 s to import, and the driver and the simulator
    # import halftone (for the separation folder) without ever filtering.
    from scipy.signal import fftconvolve

    planes = np.asarray(planes, dtype=np.float64)
    r = kernel.shape[0] // 2
    out = np.empty_like(planes)
    for i in range(planes.shape[2]):
        padded = np.pad(planes[:, :, i], r, mode="reflect")
        out[:, :, i] = fftconvolve(padded, kernel, mode="valid")
    return out


class PlaneFilter:
    """:func:`lowpass` of many planes of one shape: the kernel's spectrum is computed once
    and each plane costs one single-precision real FFT and its inverse (about 12x faster
    than :func:`lowpass` on a 1275 x 1650 page; the same result to ~1e-6 of full scale).

    Parameters
    ----------
    kernel : ndarray (2R+1, 2R+1)
    shape : (int, int)
        The planes' (height, width).
    """

    def __init__(self, kernel: np.ndarray, shape: tuple[int, int]) -> None:
        from scipy import fft

        self._fft = fft
        self.radius = kernel.shape[0] // 2
        self.shape = (int(shape[0]), int(shape[1]))
        padded = (self.shape[0] + 2 * self.radius, self.shape[1] + 2 * self.radius)
        self._size = tuple(fft.next_fast_len(n, real=True) for n in padded)
        self._spectrum = fft.rfft2(np.asarray(kernel, dtype=np.float32), self._size)

    def __call__(self, plane: np.ndarray) -> np.ndarray:
        """The plane (H, W) low-passed, reflecting at the borders, as float32."""
        r, (h, w) = self.radius, self.shape
        if np.shape(plane) != self.shape:
            raise ValueError(f"plane shape {np.shape(plane)}, expected {self.shape}")
        padded = np.pad(np.asarray(plane, dtype=np.float32), r, mode="reflect")
        full = self._fft.irfft2(self._fft.rfft2(padded, self._size) * self._spectrum, self._size)
        return full[2 * r:2 * r + h, 2 * r:2 * r + w]


def render_halftone(indices: np.ndarray, n_composites: int, kernel: np.ndarray) -> np.ndarray:
    """Continuous-tone rendering (H, W, N) of a halftone: its one-hot planes, low-passed."""
    idx = np.asarray(indices)
    onehot = np.zeros(idx.shape + (n_composites,))
    np.put_along_axis(onehot, idx[..., None].astype(np.int64), 1.0, axis=-1)
    return lowpass(onehot, kernel)


def hvs_error(indices: np.ndarray, weights: np.ndarray, *, dpi: float = 600.0,
              viewing_distance: float = 12.0, model: str = "nasanen", margin: int | None = None,
              **params: float) -> float:
    """HVS-weighted RMS difference between a halftone and the weights it reproduces.

    Both the one-hot planes of ``indices`` and ``weights`` are filtered with ``hvs_kernel``;
    the result is sqrt(mean over dots and composites of the squared difference), ignoring a
    border of ``margin`` dots (default: the kernel radius) where reflection and the diffusion's
    start-up dominate.

    Parameters
    ----------
    indices : ndarray (H, W) of int
        The halftone.
    weights : ndarray (H, W, N)
        The weights it was made from.
    dpi, viewing_distance, model, **params
        As for ``hvs_kernel``.
    margin : int, optional
        Border excluded from the mean.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 3 or w.shape[:2] != np.shape(indices):
        raise ValueError(f"weights shape {w.shape} does not match indices shape {np.shape(indices)}")
    kernel = hvs_kernel(dpi, viewing_distance, model, **params)
    m = kernel.shape[0] // 2 if margin is None else int(margin)
    diff = render_halftone(indices, w.shape[2], kernel) - lowpass(w, kernel)
    h, wd = diff.shape[:2]
    if 2 * m >= h or 2 * m >= wd:
        raise ValueError(f"margin {m} leaves nothing of a {h} x {wd} page")
    inner = diff[m:h - m, m:wd - m]
    return float(np.sqrt(np.mean(inner * inner)))
