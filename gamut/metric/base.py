"""The linear image metric: curves -> image samples (linear) -> colour -> weighted L_p.

Every BRDF metric of this package has the same structure (Pereira and Rusinkiewicz 2012,
section 4, equation 1): a *linear* operator renders an image of a sphere (or any set of
samples) from the theta_h curves, each sample's colour is mapped to a perceptual space, and the
distance is a weighted L_p norm of the per-sample colour differences:

    image[..., s, c] = sum_t operator[c or 0, s, t] * rho[..., t, c]
    d(rho1, rho2) = ( sum_s w_s * dE(P(image1[s]), P(image2[s]))^p )^(1/p)

with P = CIELAB (D50) or the identity (``colour_space="rgb"``), dE the Euclidean distance in
that space (CIE76 for CIELAB). Because the image is linear in rho, the image of a convex
combination of inks is the same combination of the inks' images: callers (projection,
svBRDF mapping) may precompute images and call :meth:`LinearImageMetric.distance_images`.

References
----------
.. [PR12] T. Pereira and S. Rusinkiewicz, Gamut mapping spatially varying reflectance with an
   improved BRDF similarity metric, Computer Graphics Forum 31(4), 2012, section 4.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gamut.colour import XYZN_D50_FROM_LINEAR_SRGB, lab_from_xyzn
from gamut.metric import _pairs
from gamut.reflectance import check_curves

__all__ = ["COLOUR_SPACES", "LinearImageMetric", "lab_from_xyzn"]

#: Perceptual spaces a metric can compare samples in.
COLOUR_SPACES = ("lab", "rgb")

# Samples (pairs x image samples) processed at once by distance(): bounds memory and keeps
# the temporaries cache-sized (2048 pairs of a 90-sample image).
_CHUNK_SAMPLES = 2048 * 90


_IDENTITY3 = np.eye(3)


class LinearImageMetric:
    """A BRDF metric given by a linear image operator, a colour space, weights and p.

    Parameters
    ----------
    operator : array_like, shape (C, S, n_theta), C in {1, 3}
        ``image[..., s, c] = sum_t operator[c if C == 3 else 0, s, t] * rho[..., t, c]``.
    sample_weights : array_like, shape (S,)
        Non-negative quadrature weights of the samples (e.g. projected area).
    p : float
        Exponent of the L_p norm over samples, ``p >= 1``.
    colour_space : {"lab", "rgb"}
        Where sample colours are compared: CIELAB (D50) with CIE76, or linear sRGB.
    name : str
        Registry name, for messages and tables.

    Attributes
    ----------
    operator, sample_weights, p, colour_space, name
        As given (arrays read-only, float64).
    n_theta : int
        Number of theta_h bins the metric accepts.
    n_samples : int
        S.
    """

    def __init__(
        self,
        operator: ArrayLike,
        sample_weights: ArrayLike,
        p: float,
        colour_space: str = "lab",
        name: str = "",
    ) -> None:
        op = np.array(operator, dtype=np.float64)
        if op.ndim != 3 or op.shape[0] not in (1, 3):
            raise ValueError(f"operator: expected shape (C, S, n_theta) with C in (1, 3), got {op.shape}")
        if not np.all(np.isfinite(op)):
            raise ValueError("operator: contains NaN or infinite values")
        w = np.array(sample_weights, dtype=np.float64)
        if w.shape != (op.shape[1],):
            raise ValueError(f"sample_weights: expected shape ({op.shape[1]},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("sample_weights: must be finite and non-negative")
        p = float(p)
        if not (np.isfinite(p) and p >= 1.0):
            raise ValueError(f"p: expected a finite exponent >= 1, got {p}")
        if colour_space not in COLOUR_SPACES:
            raise ValueError(f"colour_space: expected one of {COLOUR_SPACES}, got {colour_space!r}")
        op.setflags(write=False)
        w.setflags(write=False)
        self.operator: NDArray[np.float64] = op
        self.sample_weights: NDArray[np.float64] = w
        self.p: float = p
        self.colour_space: str = colour_space
        self.name: str = name
        # Transposed copies for the batched products: rho (B, n) @ op.T (n, S).
        self._op_t = np.ascontiguousarray(np.swapaxes(op, 1, 2))
        # A square diagonal channel-shared operator is applied elementwise.
        self._diag: NDArray[np.float64] | None = None
        if op.shape[0] == 1 and op.shape[1] == op.shape[2]:
            d = np.diag(op[0])
            if np.array_equal(op[0], np.diag(d)):
                self._diag = d.copy()

    # ------------------------------------------------------------------ properties
    @property
    def n_theta(self) -> int:
        """Number of theta_h bins of the curves this metric accepts."""
        return int(self.operator.shape[2])

    @property
    def n_samples(self) -> int:
        """Number of image samples S."""
        return int(self.operator.shape[1])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, n_theta={self.n_theta}, S={self.n_samples}, "
            f"C={self.operator.shape[0]}, p={self.p:g}, colour_space={self.colour_space!r})"
        )

    # ------------------------------------------------------------------ evaluation
    def _curves(self, rho: ArrayLike, name: str) -> NDArray[np.float64]:
        return check_curves(rho, name=name, n_theta=self.n_theta)

    def _image_cs(self, rho: NDArray[np.float64]) -> NDArray[np.float64]:
        """Image of validated curves (B, n, 3) -> (B, S, 3) by one matrix product per channel."""
        op_t = self._op_t
        if op_t.shape[0] == 1:
            # (B, 3, n) @ (n, S) -> (B, 3, S): one GEMM over all rows and channels.
            img = np.matmul(np.swapaxes(rho, -1, -2), op_t[0])
            return np.swapaxes(img, -1, -2)
        out = np.empty(rho.shape[:-2] + (op_t.shape[2], 3))
        for c in range(3):
            out[..., c] = rho[..., c] @ op_t[c]
        return out

    def image(self, rho: ArrayLike) -> NDArray[np.float64]:
        """Image samples (linear sRGB) of curves ``rho``.

        Parameters
        ----------
        rho : array_like, shape (..., n_theta, 3)

        Returns
        -------
        ndarray, shape (..., S, 3)
        """
        arr = self._curves(rho, "rho")
        lead = arr.shape[:-2]
        flat = arr.reshape((-1,) + arr.shape[-2:])
        return self._image_cs(flat).reshape(lead + (self.n_samples, 3))

    def perceptual_from_image(self, image: ArrayLike) -> NDArray[np.float64]:
        """Perceptual coordinates of image samples (..., S, 3): CIELAB (D50) or RGB itself."""
        img = np.asarray(image, dtype=np.float64)
        if img.ndim < 1 or img.shape[-1] != 3:
            raise ValueError(f"image: expected shape (..., 3), got {img.shape}")
        if self.colour_space == "rgb":
            return img
        # einsum's own loop rather than a tall-skinny BLAS call (slow when threads contend)
        return lab_from_xyzn(np.einsum("...c,kc->...k", img, XYZN_D50_FROM_LINEAR_SRGB))

    def perceptual(self, rho: ArrayLike) -> NDArray[np.float64]:
        """Perceptual image (..., S, 3) of curves ``rho``: CIELAB, or linear sRGB for "rgb"."""
        return self.perceptual_from_image(self.image(rho))

    def _reduce(self, d2: NDArray[np.float64]) -> NDArray[np.float64]:
        """(sum_s w_s * d2_s^(p/2))^(1/p) over the last axis, d2 = squared colour differences."""
        p = self.p
        if p == 2.0:
            return np.sqrt(d2 @ self.sample_weights)
        if p == 4.0:
            return np.sqrt(np.sqrt(np.square(d2) @ self.sample_weights))
        return (d2 ** (0.5 * p) @ self.sample_weights) ** (1.0 / p)

    def distance_perceptual(self, per1: ArrayLike, per2: ArrayLike) -> NDArray[np.float64]:
        """Distance between perceptual images (..., S, 3), broadcasting over leading axes."""
        a = np.asarray(per1, dtype=np.float64)
        b = np.asarray(per2, dtype=np.float64)
        for nm, x in (("per1", a), ("per2", b)):
            if x.ndim < 2 or x.shape[-2:] != (self.n_samples, 3):
                raise ValueError(f"{nm}: expected shape (..., {self.n_samples}, 3), got {x.shape}")
        diff = a - b
        return self._reduce(np.einsum("...sc,...sc->...s", diff, diff))

    def distance_images(self, image1: ArrayLike, image2: ArrayLike) -> NDArray[np.float64]:
        """Distance between linear images (..., S, 3) (e.g. convex combinations of ink images)."""
        return self.distance_perceptual(self.perceptual_from_image(image1), self.perceptual_from_image(image2))

    def _op_as(self, dtype) -> NDArray:
        """The operator (C, S, n) in ``dtype`` (the float32 copy is made once)."""
        if dtype == np.float64:
            return self.operator
        cached = self.__dict__.get("_op32")
        if cached is None:
            cached = self.operator.astype(np.float32)
            self.__dict__["_op32"] = cached
        return cached

    @property
    def _row_ranges(self) -> tuple[NDArray[np.uint64], NDArray[np.uint64]]:
        """Non-zero column range (C, S) of each operator row (computed once)."""
        cached = self.__dict__.get("_ranges")
        if cached is None:
            cached = _pairs.row_ranges(self.operator)
            self.__dict__["_ranges"] = cached
        return cached

    def _op_t_as(self, dtype) -> NDArray:
        """The transposed operator in ``dtype`` (the float32 copy is made once)."""
        if dtype == np.float64:
            return self._op_t
        cached = self.__dict__.get("_op_t32")
        if cached is None:
            cached = self._op_t.astype(np.float32)
            self.__dict__["_op_t32"] = cached
        return cached

    def _xyzn_cf(self, rho: NDArray[np.float64], dtype=np.float64) -> NDArray:
        """Validated curves (B, n, 3) -> white-normalised XYZ images, channel-first (3, B, S).

        One GEMM (3 B, n) @ (n, S) renders all channels of a channel-shared operator (a
        per-channel one takes three); the colour matrix is then applied elementwise.
        """
        b, n = rho.shape[0], rho.shape[1]
        op_t = self._op_t_as(dtype)
        m = XYZN_D50_FROM_LINEAR_SRGB.astype(dtype)
        x = np.ascontiguousarray(np.moveaxis(rho, 2, 0), dtype=dtype)  # (3, B, n)
        if op_t.shape[0] == 1:
            if self._diag is not None:  # diagonal operator (point light, theta_h metrics)
                img = x * self._diag.astype(dtype)
            else:
                img = (x.reshape(3 * b, n) @ op_t[0]).reshape(3, b, -1)
        else:
            img = np.stack([x[c] @ op_t[c] for c in range(3)])
        # colour mixing as in-place elementwise passes, not BLAS: a 3x3 product is
        # memory-bound, and threaded BLAS on tiny or very thin matrices is slow on a busy machine
        out = np.empty_like(img)
        for k in range(3):
            np.multiply(img[0], m[k, 0], out=out[k])
            out[k] += m[k, 1] * img[1]
            out[k] += m[k, 2] * img[2]
        return out

    def _perceptual_cs(self, rho: NDArray[np.float64]) -> NDArray[np.float64]:
        """Validated curves (B, n, 3) -> perceptual samples, channel-first (3, B, S)."""
        if self.colour_space == "rgb":
            return np.moveaxis(self._image_cs(rho), 2, 0)
        return lab_from_xyzn(self._xyzn_cf(rho), axis=0)

    def _pair_d2(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Squared RGB differences (B, S) of two equally long batches of curves."""
        diff = self._image_cs(a) - self._image_cs(b)
        return np.einsum("bsc,bsc->bs", diff, diff)

    def _lab_pair_distances(self, a: NDArray[np.float64], b: NDArray[np.float64], dtype, out: NDArray) -> None:
        """CIELAB distances of pairs ``(a[i], b[i])`` (B, n, 3) into ``out`` (B,), chunk by chunk.

        Both sides share one buffer of curves and one of images, allocated once and reused:
        see :mod:`gamut.metric._pairs` for the passes.
        """
        n_pairs, n, s_n = a.shape[0], self.n_theta, self.n_samples
        op = self._op_as(dtype)
        t_lo, t_hi = self._row_ranges
        zero = op.dtype.type(0)
        shared = op.shape[0] == 1
        step = max(1, min(n_pairs, _CHUNK_SAMPLES // s_n))
        x_buf = np.empty(3 * 2 * step * n, dtype=dtype)
        img_buf = x_buf if self._diag is not None else np.empty(3 * 2 * step * s_n, dtype=dtype)
        # a channel-shared operator commutes with the colour matrix: mix the curves, and the
        # product gives white-normalised XYZ directly; per-channel operators mix afterwards.
        mix_first = XYZN_D50_FROM_LINEAR_SRGB if shared else _IDENTITY3
        diag = None if self._diag is None else self._diag.astype(dtype)
        for i in range(0, n_pairs, step):
            k = min(step, n_pairs - i)
            x = x_buf[: 3 * 2 * k * n].reshape(3, 2 * k, n)
            _pairs.stack_channels(a[i : i + k], b[i : i + k], mix_first, x)
            if diag is not None:  # diagonal operator (point light, theta_h metrics): in place
                img = x
                np.multiply(img, diag, out=img)
            else:
                img = img_buf[: 3 * 2 * k * s_n].reshape(3, 2 * k, s_n)
                if shared:
                    _pairs.image_rows(x.reshape(3 * 2 * k, n), op[0], t_lo[0], t_hi[0], zero, img.reshape(3 * 2 * k, s_n))
                else:
                    for c in range(3):
                        _pairs.image_rows(x[c], op[c], t_lo[c], t_hi[c], zero, img[c])
                    _pairs.mix_channels(img, XYZN_D50_FROM_LINEAR_SRGB)
            np.cbrt(img, out=img)
            _pairs.lab_lp(img, k, self.sample_weights, self.p, out[i : i + k])

    def distance(self, rho1: ArrayLike, rho2: ArrayLike, dtype: type = np.float64) -> NDArray[np.float64]:
        """Distance between curves, broadcasting over leading axes.

        Parameters
        ----------
        rho1, rho2 : array_like, shape (..., n_theta, 3)
            Curves; leading shapes broadcast against each other.
        dtype : numpy float type
            Precision of the rendering and colour steps (the weighted sum is float64).
            ``np.float32`` is about twice as fast; its distances carry a relative error of
            order 1e-6 (worse for nearly identical pairs, whose CIELAB differences are
            dominated by float32 rounding of L* ~ 100).

        Returns
        -------
        ndarray, shape (...)
            ``(sum_s w_s * dE_s^p)^(1/p)``; a 0-d array for two single curves.
        """
        if dtype not in (np.float64, np.float32):
            raise ValueError(f"dtype: expected numpy.float64 or numpy.float32, got {dtype!r}")
        a = self._curves(rho1, "rho1")
        b = self._curves(rho2, "rho2")
        la, lb = a.shape[:-2], b.shape[:-2]
        lead = np.broadcast_shapes(la, lb)
        if la == lb:
            fa = a.reshape((-1,) + a.shape[-2:])
            fb = b.reshape((-1,) + b.shape[-2:])
            out = np.empty(fa.shape[0])
            if self.colour_space == "lab":
                self._lab_pair_distances(fa, fb, dtype, out)
            else:
                step = max(1, _CHUNK_SAMPLES // self.n_samples)
                for i in range(0, fa.shape[0], step):
                    out[i : i + step] = self._reduce(self._pair_d2(fa[i : i + step], fb[i : i + step]))
            return out.reshape(lead)
        # Different leading shapes: perceptual images of each once, then broadcast.
        pa = np.moveaxis(self._perceptual_cs(a.reshape((-1,) + a.shape[-2:])), 0, -1).reshape(la + (self.n_samples, 3))
        pb = np.moveaxis(self._perceptual_cs(b.reshape((-1,) + b.shape[-2:])), 0, -1).reshape(lb + (self.n_samples, 3))
        diff = pa - pb
        return self._reduce(np.einsum("...sc,...sc->...s", diff, diff))
