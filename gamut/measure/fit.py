"""Fitting an ink set: sparse multi-angle samples -> the theta_h curve of each composite.

Each composite is fitted on its own with a small layered reflectance model, evaluated at the
samples' ``theta_h`` (the project's curves are functions of ``theta_h`` at ``theta_d = 0``,
``docs/reflectance.md``; ``theta_d`` is not used):

``f(theta_h) = A(theta_h) [d / pi + F1 DV(theta_h; r1)] + F2 DV(theta_h; r2)``

- ``d`` (RGB): the diffuse albedo of what lies under any filters;
- ``A = tau ** (2 / cos theta_t - 2)``, ``sin theta_t = sin theta_h / 1.5`` (RGB ``tau`` in
  (0, 1]): the extra Beer-Lambert path of light crossing transparent filters of index 1.5
  at an angle (the filters' normal-incidence colour is in ``d`` and ``F1``);
- ``F1 DV(r1)`` (RGB ``F1``): a GGX / Cook-Torrance lobe with Fresnel reflectance ``F1`` at
  ``theta_d = 0``, the foil's (under the filters); ``F2 DV(r2)`` (grey ``F2``): a second lobe
  over everything, the clear finish's interface;
- ``DV`` is :func:`gamut.reflectance.cook_torrance_ggx`'s ``D V`` (GGX, separable Smith) at
  ``theta_d = 0``, ``alpha = r^2``.

The parameters minimise the squared residuals in a *fit space* (:data:`FIT_SPACES`): ``log``
(relative errors alike at every level: dark filters and bright foil peaks weigh the same) or
``cbrt`` (cube roots, the compression of CIELAB lightness the 1/f metric measures in);
``docs/inks.md`` compares them on held-out angles. The fitted parameters give the 90-bin
curve through :func:`gamut.reflectance.cook_torrance_ggx` and :func:`~gamut.reflectance.lambert`
(bin means, so a narrow lobe is represented as the project's curves are).

Refused (:class:`FitError`): composites of the printer with no samples, samples of unknown
composites, repeated measurements of one composite at one geometry that disagree by more than
``tolerance``, and composites with fewer samples than parameters. Reported, not refused:
composites whose fitted lobe is narrower than the samples' closest approach to the specular
direction (``unconstrained``: the data cannot pin the lobe's height and width separately).

References
----------
.. [WMLT07] B. Walter et al., "Microfacet Models for Refraction through Rough Surfaces",
   EGSR 2007 (GGX).
.. [MAG09] W. Matusik et al., "Printing Spatially-Varying Reflectance", ACM TOG 28(5), 2009
   (measured composite inks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..inks.format import InkSet
from ..reflectance import ALPHA_MIN, N_THETA, cook_torrance_ggx, lambert, theta_h_midpoints
from .samples import MeasurementError, Samples

__all__ = [
    "FIT_SPACES",
    "FitError",
    "CompositeFit",
    "InkSetFit",
    "ggx_dv",
    "model_values",
    "model_curve",
    "fit_composite",
    "fit_inkset",
    "held_out_error",
]

#: Fit spaces: the transform applied to model and data before squared residuals.
FIT_SPACES = {
    "log": lambda v: np.log(np.maximum(v, 1e-5)),
    "cbrt": lambda v: np.cbrt(np.maximum(v, 0.0)),
}

_N_PARAMS = 11  # d (3), tau (3), F1 (3), r1, F2 ... r2 below
_INDEX = 1.5
#: RMS fit-space residual above which a fit is restarted from other lobe widths.
_RETRY_RMS = 0.05


class FitError(MeasurementError):
    """Samples an ink set cannot be fitted from; the message names the composite or sample."""


def ggx_dv(theta_h_deg: NDArray[np.float64], roughness: float) -> NDArray[np.float64]:
    """GGX ``D V`` (separable Smith) at ``theta_d = 0``, point values (1/sr, F = 1)."""
    c = np.cos(np.radians(theta_h_deg))
    a2 = max(roughness**2, ALPHA_MIN) ** 2
    d = a2 / (np.pi * ((a2 - 1.0) * c * c + 1.0) ** 2)
    v = 1.0 / (c + np.sqrt(a2 + (1.0 - a2) * c * c)) ** 2
    return d * v


def _path(theta_h_deg: NDArray[np.float64], tau: NDArray[np.float64]) -> NDArray[np.float64]:
    cos_t = np.sqrt(1.0 - (np.sin(np.radians(theta_h_deg)) / _INDEX) ** 2)
    return tau[None, :] ** (2.0 / cos_t[:, None] - 2.0)


def _unpack(p: NDArray[np.float64]):
    return p[0:3], p[3:6], p[6:9], p[9], p[10], p[11]


def model_values(p: NDArray[np.float64], theta_h_deg: NDArray[np.float64]) -> NDArray[np.float64]:
    """The model's point values ``(n, 3)`` at ``theta_h_deg`` for parameters ``p`` (12)."""
    d, tau, f1, r1, f2, r2 = _unpack(p)
    a = _path(theta_h_deg, tau)
    return a * (d[None, :] / np.pi + f1[None, :] * ggx_dv(theta_h_deg, r1)[:, None]) \
        + f2 * ggx_dv(theta_h_deg, r2)[:, None]


def model_curve(p: NDArray[np.float64], n_theta: int = N_THETA) -> NDArray[np.float64]:
    """The model's curve ``(n_theta, 3)``: bin means of the lobes, path factor at midpoints."""
    d, tau, f1, r1, f2, r2 = _unpack(p)
    mids = np.degrees(theta_h_midpoints(n_theta))
    under = lambert(d, n_theta) + cook_torrance_ggx(np.zeros(3), f1, float(r1), n_theta)
    return _path(mids, tau) * under + cook_torrance_ggx(np.zeros(3), np.full(3, f2), float(r2), n_theta)


_LO = np.array([0, 0, 0, 0.05, 0.05, 0.05, 0, 0, 0, 0.03, 0, 0.03])
_HI = np.array([1.2, 1.2, 1.2, 1, 1, 1, 1, 1, 1, 1, 1, 1])


@dataclass(frozen=True)
class CompositeFit:
    """The fit of one composite.

    Attributes
    ----------
    name : str
    params : ndarray, shape (12,)
        ``d (3), tau (3), F1 (3), r1, F2, r2`` (module docstring).
    curve : ndarray, shape (n_theta, 3)
    residual : float
        RMS residual in the fit space over the samples fitted.
    n_samples : int
    min_theta_h : float
        The samples' smallest ``theta_h`` (degrees).
    unconstrained : str
        Why the data cannot constrain this composite (empty when it can).
    """

    name: str
    params: NDArray[np.float64]
    curve: NDArray[np.float64]
    residual: float
    n_samples: int
    min_theta_h: float
    unconstrained: str = ""


def _lobe_half_width(r: float) -> float:
    # GGX D falls to half its peak at tan(theta_h) = alpha sqrt(sqrt(2) - 1)
    return float(np.degrees(np.arctan(max(r * r, ALPHA_MIN) * np.sqrt(np.sqrt(2.0) - 1.0))))


def fit_composite(name: str, theta_h_deg: NDArray[np.float64], rgb: NDArray[np.float64], space: str = "log",
                  n_theta: int = N_THETA, lobes: tuple[bool, bool] = (True, True)) -> CompositeFit:
    """Fit the module's model to one composite's samples (``rgb`` BRDF values, ``(n, 3)``).

    ``lobes`` says which lobes the stack can have (a foil under the filters, a finish on
    top; :func:`fit_inkset` takes them from the stack's layer kinds); absent lobes are held at
    zero. A bounded trust-region least-squares fit (``scipy.optimize.least_squares``) from a
    guess read off the data: the diffuse level from the samples far from specular, the lobe
    heights from the one closest to it.
    """
    if space not in FIT_SPACES:
        raise ValueError(f"unknown fit space {space!r}; known: {', '.join(FIT_SPACES)}")
    tf = FIT_SPACES[space]
    th = np.asarray(theta_h_deg, dtype=np.float64)
    rgb = np.asarray(rgb, dtype=np.float64)
    y = tf(rgb)
    free = np.ones(12, dtype=bool)
    if not lobes[0]:
        free[6:10] = False
    if not lobes[1]:
        free[10:12] = False
    n_free = int(free.sum())
    if th.size * 3 < 2 * n_free:
        raise FitError(f"composite {name!r}: {th.size} samples cannot constrain {n_free} parameters "
                       f"(at least {-(-2 * n_free // 3)} geometries needed)")
    far = rgb[th >= np.percentile(th, 60)]
    base = np.clip(np.median(far, axis=0) * np.pi, 1e-3, 1.1)
    peak = np.max(rgb[np.argmin(th)], axis=-1)
    p0 = np.r_[base, [0.9] * 3, [0.0] * 3, 0.3, 0.0, 0.2]
    if lobes[0]:
        p0[0:3] *= 0.1  # a foil's diffuse scatter is small
        p0[6:9] = min(0.9, peak / 20)
    if lobes[1]:
        p0[10] = 0.04
    p0 = np.clip(p0, _LO + 1e-6, _HI - 1e-6)
    fixed = np.where(free, 0.0, p0)
    fixed[~free & (np.arange(12) >= 6) & (np.arange(12) != 9) & (np.arange(12) != 11)] = 0.0

    def full(q):
        p = fixed.copy()
        p[free] = q
        return p

    def resid(q):
        return (tf(model_values(full(q), th)) - y).ravel()

    best = least_squares(resid, p0[free], bounds=(_LO[free], _HI[free]), x_scale="jac", max_nfev=200)
    if np.sqrt(np.mean(best.fun**2)) > _RETRY_RMS and (lobes[0] or lobes[1]):
        # a lobe caught in a poor local minimum (a narrow lobe fitted by the wide one):
        # restart with the lobes' widths swapped apart and keep the better
        for r1, r2 in ((0.15, 0.3), (0.5, 0.15)):
            q0 = p0.copy()
            q0[9], q0[11] = r1, r2
            sol = least_squares(resid, q0[free], bounds=(_LO[free], _HI[free]), x_scale="jac", max_nfev=200)
            if sol.cost < best.cost:
                best = sol
    best.x = full(best.x)
    p = best.x
    rms = float(np.sqrt(np.mean(best.fun**2)))
    why = ""
    closest = float(th.min())
    for label, strength, r in (("foil lobe", float(np.max(p[6:9])), p[9]), ("finish lobe", float(p[10]), p[11])):
        if strength > 1e-3 and closest > 2.0 * _lobe_half_width(r):
            why = (f"{label} (roughness {r:.2f}, half width {_lobe_half_width(r):.1f} deg) narrower than the "
                   f"samples' closest approach to specular (theta_h {closest:.1f} deg)")
            break
    return CompositeFit(name, p, model_curve(p, n_theta), rms, int(th.size), closest, why)


@dataclass(frozen=True)
class InkSetFit:
    """A fitted ink set and its per-composite fits (``fits[i]`` for ``inkset.names[i]``)."""

    inkset: InkSet
    fits: tuple[CompositeFit, ...]

    @property
    def unconstrained(self) -> dict[str, str]:
        """Composite -> why the data cannot constrain it."""
        return {f.name: f.unconstrained for f in self.fits if f.unconstrained}


def _check_consistent(samples: Samples, tolerance: float) -> None:
    """Refuse repeated readings of one composite at one geometry that disagree."""
    seen: dict[tuple[str, float], int] = {}
    for i, (c, t) in enumerate(zip(samples.composite, samples.theta_h)):
        key = (c, round(float(t), 2))
        if key in seen:
            j = seen[key]
            a, b = samples.rgb[i], samples.rgb[j]
            spread = np.max(np.abs(a - b) / np.maximum(np.maximum(np.abs(a), np.abs(b)), 1e-4))
            if spread > tolerance:
                raise FitError(f"{samples.where[i]}: composite {c!r} at theta_h {t:.2f} deg differs by "
                               f"{100 * spread:.0f} % from {samples.where[j]} (tolerance {100 * tolerance:.0f} %)")
        else:
            seen[key] = i


def fit_inkset(samples: Samples, like: InkSet, name: str | None = None, space: str = "log",
               tolerance: float = 0.25, provenance: dict | None = None) -> InkSetFit:
    """Fit every composite of ``like`` (the printer's physical inks and composites) to samples.

    Parameters
    ----------
    samples : Samples
        Composite names must be those of ``like``.
    like : InkSet
        The printer's ink set (names, stacks, physical inks); its curves are not used.
    name : str, optional
        Name of the fitted set (default ``"<like.name>-measured"``).
    space : {"log", "cbrt"}
        Fit space (:data:`FIT_SPACES`).
    tolerance : float
        Largest relative disagreement between repeated readings (:class:`FitError` above).
    provenance : dict, optional
        Chart, instrument, date...; merged into the set's ``provenance`` with the fit's
        model, space, per-composite residuals and unconstrained composites.

    Raises
    ------
    FitError
        Unknown composites (naming the sample), composites of ``like`` without samples
        (all listed), inconsistent repeats, too few samples.
    """
    known = set(like.names)
    for c, w in zip(samples.composite, samples.where):
        if c not in known:
            raise FitError(f"{w}: composite {c!r} is not one of the printer's ({like.name})")
    have = set(samples.composite)
    missing = [n for n in like.names if n not in have]
    if missing:
        raise FitError(f"{samples.source}: no samples for {len(missing)} composite(s) of {like.name}: "
                       f"{', '.join(missing)}")
    _check_consistent(samples, tolerance)
    fits = []
    for comp in like.names:
        s = samples.of(comp)
        kinds = [like.kinds[k] for k in like.stacks[like.index(comp)]]
        fits.append(fit_composite(comp, s.theta_h, s.rgb, space, like.n_theta,
                                  lobes=("foil" in kinds, "finish" in kinds)))
    prov = dict(samples.metadata)
    prov.update(provenance or {})
    prov["fit"] = {
        "model": "A(theta_h) [d/pi + F1 GGX(r1)] + F2 GGX(r2), gamut.measure.fit",
        "space": space,
        "residual_rms": {f.name: round(f.residual, 5) for f in fits},
        "unconstrained": {f.name: f.unconstrained for f in fits if f.unconstrained},
    }
    prov["source"] = samples.source
    inkset = InkSet(name=name or f"{like.name}-measured", physical_inks=like.physical_inks, names=like.names,
                    stacks=like.stacks, curves=np.stack([f.curve for f in fits]),
                    description=f"fitted by gamut.measure.fit ({space} space) from {samples.source}",
                    source=name or f"{like.name}-measured", provenance=prov)
    return InkSetFit(inkset, tuple(fits))


def held_out_error(samples: Samples, like: InkSet, space: str = "log", every: int = 3) -> dict[str, float]:
    """Per composite, the RMS relative error (log ratio) at held-out angles.

    Every ``every``-th sample of a composite, in order of ``theta_h`` (the closest to the
    specular direction always kept), is left out of its fit and predicted by it: the common
    yardstick for comparing fit spaces.
    """
    out = {}
    for comp in like.names:
        s = samples.of(comp)
        order = np.argsort(s.theta_h)
        held = order[1::every][: max(1, len(order) // every)]
        keep = np.setdiff1d(order, held)
        kinds = [like.kinds[k] for k in like.stacks[like.index(comp)]]
        f = fit_composite(comp, s.theta_h[keep], s.rgb[keep], space, like.n_theta,
                          lobes=("foil" in kinds, "finish" in kinds))
        pred = model_values(f.params, s.theta_h[held])
        ratio = np.log(np.maximum(pred, 1e-5)) - np.log(np.maximum(s.rgb[held], 1e-5))
        out[comp] = float(np.sqrt(np.mean(ratio**2)))
    return out
