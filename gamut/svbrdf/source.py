"""The svBRDF to be mapped: a plain curve array or a document, behind one small interface.

A 1024 x 1024 svBRDF of 90-bin RGB curves is 2.3 GiB in float64, so the mapping methods never
ask for all curves at once when they can avoid it: they read bands of rows
(:meth:`SvbrdfSource.band`) and, for documents made of basis materials and weight maps, work
on the basis curves and the weights (:attr:`SvbrdfSource.basis_curves`,
:meth:`gamut.document.Document.basis_weights`), from which every pixel's curve is a convex (or at least
linear) combination.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gamut.reflectance import check_curves

__all__ = ["SvbrdfSource", "as_source"]


def _check_weight_map(weights: NDArray, n_basis: int, name: str) -> NDArray[np.float64]:
    weights = np.asarray(weights)
    if weights.ndim != 3 or weights.shape[-1] != n_basis:
        raise ValueError(f"{name}: expected weight maps of shape (H, W, {n_basis}), got {weights.shape}")
    if weights.shape[0] == 0 or weights.shape[1] == 0:
        raise ValueError(f"{name}: empty image of shape {weights.shape[:2]}")
    weights = weights.astype(np.float64, copy=False)
    if not np.isfinite(weights).all():
        raise ValueError(f"{name}: non-finite basis weights")
    if (weights < 0).any():
        raise ValueError(f"{name}: negative basis weights")
    return weights


@dataclass
class SvbrdfSource:
    """An svBRDF of ``height x width`` pixels, each an RGB theta_h curve of ``n_theta`` bins.

    Exactly one of ``curves`` (an (H, W, n_theta, 3) array), ``basis_curves`` + ``weights``
    (M basis curves and (H, W, M) weight maps: pixel curve = ``weights[y, x] @ basis_curves``)
    or ``reader`` (``reader(row0, row1)`` returns the curves of those rows, a document's
    ``curves_band``) is set; build it with :func:`as_source`.
    """

    height: int
    width: int
    n_theta: int
    curves: NDArray[np.floating] | None = None
    basis_curves: NDArray[np.float64] | None = None
    weights: NDArray[np.float64] | None = None
    reader: Callable[[int, int], NDArray] | None = None
    distinct_reader: Callable[[int, int], tuple[NDArray, NDArray]] | None = None

    @property
    def has_basis(self) -> bool:
        """Whether the pixels are given as weights of basis materials."""
        return self.basis_curves is not None

    @property
    def n_pixels(self) -> int:
        return self.height * self.width

    def band(self, row0: int, row1: int, dtype: Any = np.float64) -> NDArray:
        """Curves of rows ``row0:row1``, shape (row1 - row0, W, n_theta, 3)."""
        if self.curves is not None:
            # always a copy: callers may modify the band in place
            return np.array(self.curves[row0:row1], dtype=dtype, copy=True)
        if self.reader is not None:
            name = f"svBRDF document rows {row0}:{row1}"
            band = check_curves(self.reader(row0, row1), name=name, n_theta=self.n_theta)
            expected = (row1 - row0, self.width, self.n_theta, 3)
            if band.shape != expected:
                raise ValueError(f"{name}: the document returned curves of shape {band.shape}, expected {expected}")
            return band.astype(dtype, copy=False)
        w = self.weights[row0:row1].astype(dtype, copy=False)
        basis = self.basis_curves.reshape(self.basis_curves.shape[0], -1).astype(dtype, copy=False)
        return (w @ basis).reshape(row1 - row0, self.width, self.n_theta, 3)

    def band_distinct(self, row0: int, row1: int, dtype: Any = np.float64) -> tuple[NDArray, NDArray[np.int64]]:
        """The distinct curves (D, n_theta, 3) of rows ``row0:row1`` and each pixel's row in them.

        ``band(row0, row1)`` is ``curves[inverse]``. Only a document that knows its texels
        repeat (``curves_band_distinct``, PBR documents) gives ``D`` below the band's pixel
        count; otherwise ``inverse`` is the identity.
        """
        if self.distinct_reader is None:
            band = self.band(row0, row1, dtype)
            n = band.shape[0] * band.shape[1]
            return band.reshape((n,) + band.shape[2:]), np.arange(n, dtype=np.int64)
        name = f"svBRDF document rows {row0}:{row1}"
        curves, inverse = self.distinct_reader(row0, row1)
        curves = check_curves(curves, name=name, n_theta=self.n_theta)
        inverse = np.asarray(inverse, dtype=np.int64)
        n = (row1 - row0) * self.width
        if curves.ndim != 3 or inverse.shape != (n,) or (n and (inverse.min() < 0 or inverse.max() >= len(curves))):
            raise ValueError(f"{name}: the document returned {curves.shape} distinct curves and an index of "
                             f"shape {inverse.shape}, expected (D, {self.n_theta}, 3) and ({n},) rows of them")
        return curves.astype(dtype, copy=False), inverse

    def iter_bands(self, rows: int, dtype: Any = np.float64) -> Iterator[tuple[int, int, NDArray]]:
        """Yield ``(row0, row1, curves)`` for consecutive bands of at most ``rows`` rows."""
        for row0 in range(0, self.height, rows):
            row1 = min(row0 + rows, self.height)
            yield row0, row1, self.band(row0, row1, dtype)

    def rows_per_band(self, budget_bytes: int = 64 << 20, itemsize: int = 8) -> int:
        """How many rows of curves fit in ``budget_bytes``."""
        per_row = self.width * self.n_theta * 3 * itemsize
        return max(1, min(self.height, budget_bytes // per_row))

    def all_curves(self) -> NDArray[np.float64]:
        """Every pixel's curve, (H, W, n_theta, 3) float64 (only for small images)."""
        return self.band(0, self.height)


def _document_basis(doc: Any) -> tuple[NDArray, NDArray] | None:
    try:
        basis = getattr(doc, "basis_curves", None)
        if basis is None:
            return None
        basis = np.asarray(basis() if callable(basis) else basis)
    except ValueError:  # a document that is not in basis form says so by raising
        return None
    for attr in ("basis_weights", "weight_maps", "weights"):
        w = getattr(doc, attr, None)
        if w is not None:
            w = w() if callable(w) else w
            return basis, np.asarray(w)
    return None


def as_source(svbrdf: Any, n_theta: int | None = None) -> SvbrdfSource:
    """Validate an svBRDF given as an (H, W, n_theta, 3) array or a document.

    Parameters
    ----------
    svbrdf : array_like or document
        A curve array, or a document exposing ``basis_curves`` (M, n_theta, 3) and weight maps
        (H, W, M) (attribute ``weights``, ``weight_maps`` or ``basis_weights``), or any document
        with a ``curves()`` method returning the (H, W, n_theta, 3) array.
    n_theta : int, optional
        Required number of theta_h bins (the ink set's).

    Raises
    ------
    ValueError
        For a wrong shape, an empty image, NaN/inf or negative curves or weights.
    """
    if isinstance(svbrdf, SvbrdfSource):
        return svbrdf
    if not isinstance(svbrdf, np.ndarray):
        basis = _document_basis(svbrdf)
        if basis is not None:
            curves = check_curves(basis[0], name="document basis_curves", n_theta=n_theta)
            if curves.ndim != 3:
                raise ValueError(f"document basis_curves: expected (M, n_theta, 3), got {curves.shape}")
            weights = _check_weight_map(basis[1], curves.shape[0], "document weight maps")
            return SvbrdfSource(weights.shape[0], weights.shape[1], curves.shape[1],
                                basis_curves=curves, weights=weights)
        reader = getattr(svbrdf, "curves_band", None)
        if callable(reader):
            h, w, n = int(svbrdf.height), int(svbrdf.width), int(svbrdf.n_theta)
            if h == 0 or w == 0:
                raise ValueError(f"svBRDF document: empty image of shape {(h, w)}")
            if n_theta is not None and n != n_theta:
                raise ValueError(f"svBRDF document: {n} theta_h bins, expected {n_theta}")
            distinct = getattr(svbrdf, "curves_band_distinct", None)
            return SvbrdfSource(h, w, n, reader=reader, distinct_reader=distinct if callable(distinct) else None)
        if hasattr(svbrdf, "curves") and callable(svbrdf.curves):
            svbrdf = svbrdf.curves()
    arr = np.asarray(svbrdf)
    if arr.ndim != 4:
        raise ValueError(f"svBRDF curves: expected an array of shape (H, W, n_theta, 3), got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"svBRDF curves: empty image of shape {arr.shape[:2]}")
    if arr.dtype == np.float32:
        # keep float32 (memory); validate without a float64 copy
        if not np.isfinite(arr).all():
            raise ValueError(f"svBRDF curves: {int((~np.isfinite(arr)).sum())} non-finite value(s) (NaN or inf)")
        if (arr < 0).any():
            raise ValueError(f"svBRDF curves: {int((arr < 0).sum())} negative value(s)")
        if n_theta is not None and arr.shape[2] != n_theta:
            raise ValueError(f"svBRDF curves: {arr.shape[2]} theta_h bins, expected {n_theta}")
    else:
        arr = check_curves(arr, name="svBRDF curves", n_theta=n_theta)
    return SvbrdfSource(arr.shape[0], arr.shape[1], arr.shape[2], curves=arr)
