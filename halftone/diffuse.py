"""Vector error diffusion over composite inks: weights (H, W, N) -> composite index per dot.

At each printer dot the composite with the largest (weight + accumulated error) is printed and
the vector error (weight + error - one-hot) is diffused to unprocessed neighbours, with a
serpentine scan. Methods differ by their diffusion coefficients and are registered by name in
``DIFFUSION_METHODS``:

``"floyd-steinberg"``
    Fixed weights 7/16, 3/16, 5/16, 1/16 (Floyd and Steinberg 1976).
``"ostromoukhov"``
    Ostromoukhov's (2001) variable coefficients, chosen per dot by the level
    round(255 * max_i w_i): the weight of the dominant composite, which is the density of the
    pattern that composite forms (for two composites at 1/2 the mid-grey coefficients, for
    eight at 1/8 those of a 1/8 tone). It removes the worm and regular-texture artefacts of
    Floyd-Steinberg at the tones where they are worst.
``"zhou-fang"``
    Zhou and Fang's (2003) optimised variable coefficients with threshold modulation, for
    vectors: the printed composite is argmax_i (v_i + a u_i), u_i pseudo-random in [0, 1)
    and a half their modulation strength s at the dominant weight's level, so that for two
    composites the comparison is jittered over a width s, as their binary threshold is.

The result is deterministic: ties go to the lowest composite index, and the modulation's
numbers are a counter-based hash of (seed, page row, column, composite).

References
----------
.. [FS76] R. W. Floyd, L. Steinberg, "An adaptive algorithm for spatial greyscale", Proc. SID
   17(2), 75-77, 1976.
.. [Ost01] V. Ostromoukhov, "A simple and efficient error-diffusion algorithm", SIGGRAPH 2001.
.. [ZF03] B. Zhou, X. Fang, "Improving mid-tone quality of variable-coefficient error
   diffusion using threshold modulation", SIGGRAPH 2003, 437-444.
.. [SLF14] G. L. Steele, D. Lea, C. H. Flood, "Fast splittable pseudorandom number
   generators", OOPSLA 2014 (splitmix64).
.. [SAFS96] D. Shaked, N. Arad, A. Fitzhugh, I. Sobel, "Color diffusion: error diffusion for
   color halftones", HP Labs technical report HPL-96-128R1, 1996 (vector error diffusion).
.. [ML11] J. Morovic, J. Lammens et al., "HANS: Halftone area Neugebauer separation", 2011
   (halftoning over Neugebauer primaries rather than per colorant).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from gamut.registry import Registry

from . import kernels
from .validate import (DEFAULT_TOLERANCE, NOT_NORMALISED, OK, check_shape, diagnose_pixel,
                       raise_invalid)

__all__ = ["DiffusionMethod", "DIFFUSION_METHODS", "Diffuser", "diffuse", "index_dtype"]


@dataclass(frozen=True)
class DiffusionMethod:
    """One registered error-diffusion scheme.

    Attributes
    ----------
    name : str
        Registry key.
    coefficients : ndarray (256, 4)
        (right, down-left, down, down-right) shares per level, relative to the scan direction.
    variable : bool
        Whether the coefficient row is chosen per dot by the dominant weight's level.
    reference : str
        Where the scheme comes from.
    modulation : ndarray (256,)
        Threshold-modulation strength per level (zeros: plain argmax).
    """

    name: str
    coefficients: np.ndarray = field(repr=False)
    variable: bool
    reference: str
    modulation: np.ndarray = field(repr=False,
                                   default_factory=lambda: np.zeros(kernels.LEVELS, np.float32))


DIFFUSION_METHODS: Registry[DiffusionMethod] = Registry("method", {
    "floyd-steinberg": DiffusionMethod(
        "floyd-steinberg", kernels.coefficient_table("floyd-steinberg"), False,
        "Floyd and Steinberg (1976), Proc. SID 17(2)"),
    "ostromoukhov": DiffusionMethod(
        "ostromoukhov", kernels.coefficient_table("ostromoukhov"), True,
        "Ostromoukhov (2001), SIGGRAPH, variable coefficients by dominant weight"),
    "zhou-fang": DiffusionMethod(
        "zhou-fang", kernels.coefficient_table("zhou-fang"), True,
        "Zhou and Fang (2003), SIGGRAPH, variable coefficients with threshold modulation",
        kernels.modulation_table("zhou-fang")),
})


def index_dtype(n_composites: int) -> np.dtype:
    """Smallest unsigned dtype holding composite indices 0..n_composites-1 (uint8 or uint16)."""
    if n_composites <= 256:
        return np.dtype(np.uint8)
    if n_composites <= 65536:
        return np.dtype(np.uint16)
    raise ValueError(f"n_composites = {n_composites}: at most 65536 composites")


def _method(method: str) -> DiffusionMethod:
    return DIFFUSION_METHODS.lookup(method)


class Diffuser:
    """Streaming vector error diffusion: feed row bands of one page top to bottom.

    The error state (two rows of N values) is carried across bands, so feeding a page in bands
    of any heights gives exactly the whole-page result with memory bounded by one band.

    Parameters
    ----------
    n_composites : int
        Number of composites N.
    width : int
        Page width in dots.
    method : str
        A key of ``DIFFUSION_METHODS``.
    tol : float
        Tolerance of the weight checks (see ``halftone.validate.check_weights``).
    seed : int
        Seed of the threshold modulation (``"zhou-fang"``); the pseudo-random numbers are a
        hash of (seed, page row, column, composite), so results are deterministic and do not
        depend on the band split.
    start_row : int
        Page row of the first band fed.
    error : ndarray (width, N), optional
        The error arriving at ``start_row``: another diffuser's :attr:`error` after it fed
        rows up to ``start_row``. With it a page can be diffused in consecutive swaths by
        different processes (the state moves, not the page) with exactly the one-pass dots;
        without it the first row starts with no incoming error, as a page's top does.

    Examples
    --------
    >>> d = Diffuser(3, 4)
    >>> d.process(np.full((2, 4, 3), 1 / 3)).shape
    (2, 4)
    """

    def __init__(self, n_composites: int, width: int, method: str = "ostromoukhov", *,
                 tol: float = DEFAULT_TOLERANCE, seed: int = 0, start_row: int = 0,
                 error: np.ndarray | None = None) -> None:
        if int(n_composites) < 1:
            raise ValueError(f"n_composites must be >= 1; got {n_composites}")
        if int(width) < 1:
            raise ValueError(f"width must be >= 1; got {width}")
        self.method = _method(method)
        self.n_composites = int(n_composites)
        self.width = int(width)
        self.tol = float(tol)
        if not 0 <= int(seed) < 2**63:
            raise ValueError(f"seed must be in [0, 2**63); got {seed}")
        self.seed = int(seed)
        self.dtype = index_dtype(self.n_composites)
        self._carry = np.zeros((self.width, self.n_composites), dtype=np.float32)
        self._scratch = np.zeros((self.width, self.n_composites), dtype=np.float32)
        if error is not None:
            error = np.asarray(error)
            if error.shape != self._carry.shape:
                raise ValueError(f"error must have shape {self._carry.shape}; got {error.shape}")
            self._carry[...] = error
        if int(start_row) < 0:
            raise ValueError(f"start_row must be >= 0; got {start_row}")
        # Page row of the next band's first row: it sets the serpentine direction (and the
        # modulation's noise), so a swath starting mid-page scans as that page row would.
        self.row = int(start_row)

    def process(self, band: np.ndarray) -> np.ndarray:
        """Diffuse the next band (h, width, N) of weights; return its indices (h, width).

        Raises ``ValueError`` naming the first bad pixel (page coordinates) and leaves the
        state as it was, so a corrected band can be fed again.
        """
        band = check_shape(band, self.n_composites)
        if band.shape[1] != self.width:
            raise ValueError(f"band must have shape (h, {self.width}, {self.n_composites}); got {band.shape}")
        h = band.shape[0]
        out = np.empty((h, self.width), dtype=self.dtype)
        if h == 0:
            return out
        if band.dtype not in (np.float32, np.float64):
            band = band.astype(np.float64)
        band = np.ascontiguousarray(band)
        saved = self._carry.copy()
        where = np.zeros(2, dtype=np.int64)
        swapped = kernels.diffuse_rows(band, self._carry, self._scratch, out, self.row,
                                       self.method.coefficients, self.method.variable, self.tol,
                                       where, self.method.modulation, self.seed)
        if swapped == kernels.INVALID:
            self._carry = saved
            y, x = int(where[0]), int(where[1])
            code, _, _, ink, value = diagnose_pixel(band[y, x], self.tol, y, x)
            if code == OK:  # at the tolerance's edge, where the two sums round differently
                code, value = NOT_NORMALISED, float(band[y, x].astype(np.float64).sum())
            raise_invalid(code, y, x, ink, value, tol=self.tol, row_offset=self.row,
                          name="weights")
        if swapped:
            self._carry, self._scratch = self._scratch, self._carry
        self.row += band.shape[0]
        return out

    @property
    def error(self) -> np.ndarray:
        """Copy of the error (width, N) that will arrive at the next row."""
        return self._carry.copy()


def diffuse(weights: np.ndarray, method: str = "ostromoukhov", *, band_rows: int = 64,
            tol: float = DEFAULT_TOLERANCE, seed: int = 0, swaths: int = 1) -> np.ndarray:
    """Halftone a whole page of composite weights into one composite index per dot.

    Parameters
    ----------
    weights : ndarray (H, W, N)
        Convex per-pixel weights at printer resolution (>= 0, summing to 1 within ``tol``).
    method : str
        ``"ostromoukhov"`` (default), ``"zhou-fang"`` or ``"floyd-steinberg"``; see
        ``DIFFUSION_METHODS``.
    band_rows : int
        Rows handed to the ``Diffuser`` at a time (bounds the copy made of a
        non-contiguous or non-float input).
    tol : float
        Allowed |sum - 1| and negative excursion per pixel.
    seed : int
        Seed of the threshold modulation (only ``"zhou-fang"`` uses it).
    swaths : int
        Horizontal swaths diffused concurrently, one thread each (the kernel releases the
        GIL). Error diffusion is sequential along a serpentine scan, so a page cannot be
        split without a seam: each swath starts with no incoming error, as the top of a page
        does. The default 1 diffuses the page in one pass, exactly as streaming bands through
        one :class:`Diffuser` does; 2 uses both cores of a two-core machine, at the cost of
        one seam row whose dots are those of a fresh page top (coverage near it stays within
        the same bounds, see the tests).

    Returns
    -------
    ndarray (H, W), uint8 (N <= 256) or uint16
        Index of the composite printed at each dot.

    Raises
    ------
    ValueError
        Unknown method, wrong shape, NaN, negative or non-convex weights (naming the first
        offending pixel).
    """
    weights = np.asarray(weights)
    if weights.ndim != 3:
        raise ValueError(f"weights must have shape (H, W, N); got shape {weights.shape}")
    if band_rows < 1:
        raise ValueError(f"band_rows must be >= 1; got {band_rows}")
    if int(swaths) < 1:
        raise ValueError(f"swaths must be >= 1; got {swaths}")
    h, w, n = weights.shape
    out = np.empty((h, w), dtype=index_dtype(n))
    bounds = np.linspace(0, h, min(int(swaths), max(h, 1)) + 1).round().astype(int)

    def run(top: int, bottom: int) -> None:
        diffuser = Diffuser(n, w, method, tol=tol, seed=seed, start_row=top)
        for y0 in range(top, bottom, band_rows):
            y1 = min(bottom, y0 + band_rows)
            out[y0:y1] = diffuser.process(weights[y0:y1])

    if len(bounds) <= 2:
        run(0, h)
        return out
    with ThreadPoolExecutor(max_workers=len(bounds) - 1) as pool:
        # list() re-raises the first swath's error (a bad pixel names page coordinates)
        list(pool.map(run, bounds[:-1], bounds[1:]))
    return out
