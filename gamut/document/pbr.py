"""PBR texture sets to per-pixel theta_h curves: the documented rule.

**Metallic-roughness** (glTF 2.0, section 3.9.2 [glTF]): per pixel

- ``base_color = base_color_factor * base_color_map.rgb`` (the map decoded to linear; its
  alpha, an opacity, is ignored: the printer has no transparency),
- ``metallic = metallic_factor * M``, ``roughness = roughness_factor * R`` where ``M, R`` are
  the packed map's B and G channels, or the separate maps' values; an absent map counts as 1,
- ``curves = gltf_metallic_roughness(base_color, metallic, roughness, n_theta)``
  (:mod:`gamut.reflectance`, the glTF Appendix B BRDF reduced at theta_d = 0).

**Specular-glossiness** (KHR_materials_pbrSpecularGlossiness [KHRsg]): per pixel
``diffuse = diffuse_factor * diffuse_map.rgb``, ``specular = specular_factor *
specular_glossiness_map.rgb``, ``glossiness = glossiness_factor * specular_glossiness_map.a``,
then, as the extension defines its BRDF (``c_diff = diffuse (1 - max(specular))``,
``F0 = specular``, ``alpha = (1 - glossiness)^2``),
``curves = cook_torrance_ggx(diffuse * (1 - max(specular)), specular, 1 - glossiness)``.

Every input must be finite and in [0, 1]; otherwise :class:`DocumentError` names the
member and the first bad pixel. Texel tuples repeat a lot in real texture sets (8-bit maps,
constant factors), so each band evaluates the model once per distinct tuple and gathers;
the result is identical to evaluating every pixel.

References
----------
.. [glTF] The Khronos Group, "glTF 2.0 Specification", 3.9 Materials and Appendix B.
.. [KHRsg] The Khronos Group, "KHR_materials_pbrSpecularGlossiness" (archived extension).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from numpy.typing import NDArray

from gamut import reflectance

from .errors import DocumentError
from .schema import MapRef, MetallicRoughness, SpecularGlossiness

__all__ = ["PBR_ROLE_CHANNELS", "check_unit_range", "pbr_inputs", "pbr_curves", "pbr_curves_distinct",
           "evaluate_distinct", "distinct_curves"]

#: Role -> allowed channel counts of its image (scalar roles: any, with ``channel`` picking).
PBR_ROLE_CHANNELS: dict[str, tuple[int, ...]] = {
    "base_color": (3, 4),
    "metallic_roughness": (3, 4),
    "diffuse": (3, 4),
    "specular_glossiness": (4,),
    "metallic": (),
    "roughness": (),
}


def check_unit_range(values: NDArray[np.float64], source: str, member: str, what: str, y0: int) -> None:
    """Refuse non-finite values or values outside [0, 1], naming the first bad pixel."""
    bad = ~((values >= 0.0) & (values <= 1.0))  # NaN compares false: caught here too
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), bad.shape)
        v = float(values[idx])
        kind = "not finite" if not np.isfinite(v) else "outside [0, 1]"
        raise DocumentError(source, member, f"{what} at pixel (x={idx[1]}, y={y0 + idx[0]}) is {v!r}: {kind}")


def _scalar(band: NDArray[np.float64], ref: MapRef) -> NDArray[np.float64]:
    return band[..., 0 if ref.channel is None else ref.channel]


def pbr_inputs(spec: MetallicRoughness | SpecularGlossiness, bands: Mapping[str, NDArray[np.float64]],
               shape: tuple[int, int], source: str, y0: int
               ) -> tuple[str, tuple[NDArray[np.float64], ...]]:
    """The per-pixel model inputs of one band.

    Parameters
    ----------
    spec : MetallicRoughness or SpecularGlossiness
    bands : mapping role -> ndarray (rows, W, C)
        Decoded (linear) map bands of the present roles.
    shape : (rows, W)
    source : str
        Document name for messages; ``y0`` is the band's first row.

    Returns
    -------
    model : {"gltf", "ggx"}
    inputs : tuple of arrays
        ``(base_color (rows, W, 3), metallic (rows, W), roughness (rows, W))`` for ``"gltf"``,
        ``(diffuse (rows, W, 3), f0 (rows, W, 3), roughness (rows, W))`` for ``"ggx"``.
    """
    maps = spec.maps()

    def colour(role: str, factor: tuple[float, float, float]) -> NDArray[np.float64]:
        if role not in bands:
            return np.broadcast_to(np.asarray(factor, dtype=np.float64), shape + (3,))
        rgb = bands[role][..., :3]
        check_unit_range(rgb, source, maps[role].member, role.replace("_", " "), y0)
        return rgb * np.asarray(factor, dtype=np.float64)

    def scalar(role: str, values: NDArray[np.float64] | None, factor: float, member: str) -> NDArray[np.float64]:
        if values is None:
            return np.full(shape, factor)
        check_unit_range(values, source, member, role, y0)
        return values * factor

    if isinstance(spec, MetallicRoughness):
        base = colour("base_color", spec.base_color_factor)
        if spec.metallic_roughness is not None:
            packed = bands["metallic_roughness"]
            m_src = r_src = spec.metallic_roughness.member
            m_raw, r_raw = packed[..., 2], packed[..., 1]
        else:
            m_raw = _scalar(bands["metallic"], spec.metallic) if spec.metallic is not None else None
            r_raw = _scalar(bands["roughness"], spec.roughness) if spec.roughness is not None else None
            m_src = spec.metallic.member if spec.metallic is not None else ""
            r_src = spec.roughness.member if spec.roughness is not None else ""
        metallic = scalar("metallic", m_raw, spec.metallic_factor, m_src)
        roughness = scalar("roughness", r_raw, spec.roughness_factor, r_src)
        return "gltf", (base, metallic, roughness)
    diffuse = colour("diffuse", spec.diffuse_factor)
    if spec.specular_glossiness is not None:
        sg = bands["specular_glossiness"]
        member = spec.specular_glossiness.member
        check_unit_range(sg, source, member, "specular/glossiness", y0)
        specular = sg[..., :3] * np.asarray(spec.specular_factor)
        glossiness = sg[..., 3] * spec.glossiness_factor
    else:
        specular = np.broadcast_to(np.asarray(spec.specular_factor, dtype=np.float64), shape + (3,))
        glossiness = np.full(shape, spec.glossiness_factor)
    c_diff = diffuse * (1.0 - specular.max(axis=-1, keepdims=True))
    return "ggx", (c_diff, specular, 1.0 - glossiness)


_MODELS: dict[str, Callable[..., NDArray[np.float64]]] = {
    "gltf": reflectance.gltf_metallic_roughness,
    "ggx": reflectance.cook_torrance_ggx,
}


def distinct_curves(model: Callable[..., NDArray[np.float64]], inputs: tuple[NDArray[np.float64], ...],
                    n_theta: int, dtype: type = np.float64) -> tuple[NDArray[np.floating], NDArray[np.int64]]:
    """``model(*inputs, n_theta)`` once per distinct per-pixel input tuple, and where each pixel's is.

    Parameters
    ----------
    model : callable
        A :mod:`gamut.reflectance` model taking per-pixel arrays with the same leading shape
        (RGB inputs with a trailing axis of 3).
    inputs : tuple of ndarray
        Leading shape ``(rows, W)``.
    dtype : float64 or float32
        Of the result (the model is evaluated in float64).

    Returns
    -------
    curves : ndarray, shape (D, n_theta, 3)
        The distinct curves (for mostly distinct texels, noise: every pixel's, D = rows * W).
    inverse : ndarray of int, shape (rows * W,)
        Row of ``curves`` of each pixel, row-major.
    """
    lead = inputs[0].shape[:2]
    n = lead[0] * lead[1]
    cols = [np.asarray(a, dtype=np.float64).reshape(n, -1) for a in inputs]
    widths = [c.shape[1] for c in cols]
    keys = np.ascontiguousarray(np.concatenate(cols, axis=1))
    # Byte-wise identity of the float64 tuple: equal keys give bit-identical curves.
    voids = keys.view(np.dtype((np.void, keys.dtype.itemsize * keys.shape[1]))).ravel()
    _, first, inverse = np.unique(voids, return_index=True, return_inverse=True)
    if 2 * len(first) > len(voids):
        # Mostly distinct texels (noise): a gather would only add a copy of the whole band.
        curves = model(*inputs, n_theta).astype(dtype, copy=False)
        return curves.reshape((n,) + curves.shape[2:]), np.arange(n, dtype=np.int64)
    distinct = keys[first]
    args = []
    start = 0
    for w, a in zip(widths, inputs):
        part = distinct[:, start:start + w]
        args.append(part if np.ndim(a) == 3 else part[:, 0])
        start += w
    return model(*args, n_theta).astype(dtype, copy=False), inverse.ravel().astype(np.int64)


def evaluate_distinct(model: Callable[..., NDArray[np.float64]], inputs: tuple[NDArray[np.float64], ...],
                      n_theta: int, dtype: type = np.float64) -> NDArray[np.floating]:
    """:func:`distinct_curves` gathered to every pixel: shape (rows, W, n_theta, 3)."""
    lead = inputs[0].shape[:2]
    curves, inverse = distinct_curves(model, inputs, n_theta, dtype)
    if len(curves) == lead[0] * lead[1]:  # every texel distinct: inverse is the identity
        return curves.reshape(lead + curves.shape[1:])
    return curves[inverse].reshape(lead + curves.shape[1:])


def pbr_curves(spec: MetallicRoughness | SpecularGlossiness, bands: Mapping[str, NDArray[np.float64]],
               shape: tuple[int, int], n_theta: int, source: str, y0: int,
               dtype: type = np.float64) -> NDArray[np.floating]:
    """Curves (rows, W, n_theta, 3) of one band of a PBR document (the rule above)."""
    model, inputs = pbr_inputs(spec, bands, shape, source, y0)
    return evaluate_distinct(_MODELS[model], inputs, n_theta, dtype)


def pbr_curves_distinct(spec: MetallicRoughness | SpecularGlossiness, bands: Mapping[str, NDArray[np.float64]],
                        shape: tuple[int, int], n_theta: int, source: str, y0: int,
                        dtype: type = np.float64) -> tuple[NDArray[np.floating], NDArray[np.int64]]:
    """The distinct curves (D, n_theta, 3) of one band and each pixel's row in them (see
    :func:`distinct_curves`)."""
    model, inputs = pbr_inputs(spec, bands, shape, source, y0)
    return distinct_curves(_MODELS[model], inputs, n_theta, dtype)
