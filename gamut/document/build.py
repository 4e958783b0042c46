"""Building documents from arrays: the two forms with conventional member names.

:func:`basis_document` and :func:`pbr_document` write the manifest for you; for anything
else, build a :class:`~gamut.document.manifest.Manifest` and a
:class:`~gamut.document.model.Document` directly.

Member naming: curve tables ``curves/<material>.npy``; images under ``maps/``, ``.exr`` for
float pixels, ``.png`` for integer pixels with at most 4 channels, ``.tif`` otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gamut.reflectance import N_THETA

from .manifest import parse_manifest
from .schema import DEFAULT_WEIGHT_TOLERANCE, Manifest, MapRef, MetallicRoughness, Page
from .model import Document

__all__ = ["image_member", "basis_document", "pbr_document"]


def image_member(stem: str, pixels: NDArray) -> str:
    """``maps/<stem>.<ext>`` with the extension that holds ``pixels`` exactly."""
    pixels = np.asarray(pixels)
    channels = 1 if pixels.ndim == 2 else pixels.shape[-1]
    if pixels.dtype.kind == "f":
        return f"maps/{stem}.exr"
    return f"maps/{stem}.png" if channels <= 4 else f"maps/{stem}.tif"


def _as_hwc(pixels: NDArray) -> NDArray:
    pixels = np.asarray(pixels)
    return pixels[:, :, None] if pixels.ndim == 2 else pixels


def basis_document(page: Page, materials: Mapping[str, NDArray | tuple[str, Mapping[str, Any]]],
                   weights: NDArray, *, n_theta: int = N_THETA,
                   weight_tolerance: float = DEFAULT_WEIGHT_TOLERANCE, description: str = "",
                   table_format: str = "npy") -> Document:
    """A basis-form document: named materials blended by one multi-channel weight map.

    Parameters
    ----------
    page : Page
    materials : mapping name -> curves (n_theta, 3) or (model, params)
        In weight-channel order; e.g. ``{"paper": ("lambert", {"albedo": 0.8}), "gold": curves}``.
    weights : ndarray (H, W, M)
        uint8, uint16, float16 or float32 weights, channel ``i`` for the ``i``-th material.
    table_format : {"npy", "csv"}
        Encoding of the curve-table members.

    Raises
    ------
    DocumentError
        When the parts do not make a valid document (checked as :func:`load` would).
    """
    weights = _as_hwc(weights)
    mats: list[dict[str, Any]] = []
    tables: dict[str, NDArray] = {}
    for name, spec in materials.items():
        if isinstance(spec, tuple):
            model, params = spec
            mats.append({"name": name, "model": model,
                         "params": {k: (list(v) if isinstance(v, (tuple, list, np.ndarray)) else v)
                                    for k, v in params.items()}})
        else:
            member = f"curves/{name}.{table_format}"
            mats.append({"name": name, "table": member})
            tables[member] = np.asarray(spec, dtype=np.float64)
    member = image_member("weights", weights)
    manifest = parse_manifest({
        "format": "printerd-svbrdf", "version": 1, "page": page.to_dict(), "n_theta": n_theta,
        "form": "basis", "description": description, "materials": _json_floats(mats),
        "weights": [{"member": member, "colorspace": "linear", "materials": list(materials)}],
        "weight_tolerance": weight_tolerance,
    })
    return Document(manifest, {member: weights}, tables)


def pbr_document(page: Page, *, base_color: NDArray | None = None, metallic_roughness: NDArray | None = None,
                 metallic: NDArray | None = None, roughness: NDArray | None = None,
                 base_color_factor: tuple[float, float, float] = (1.0, 1.0, 1.0),
                 metallic_factor: float = 1.0, roughness_factor: float = 1.0,
                 base_color_colorspace: str | None = None, n_theta: int = N_THETA,
                 description: str = "") -> Document:
    """A glTF metallic-roughness document from its maps.

    ``base_color_colorspace`` defaults to ``"srgb"`` for integer pixels (glTF's convention)
    and ``"linear"`` for float pixels. Data maps are always linear.
    """
    images: dict[str, NDArray] = {}

    def ref(stem: str, pixels: NDArray | None, colorspace: str = "linear") -> MapRef | None:
        if pixels is None:
            return None
        pixels = _as_hwc(pixels)
        member = image_member(stem, pixels)
        images[member] = pixels
        return MapRef(member, colorspace)

    if base_color is not None and base_color_colorspace is None:
        base_color_colorspace = "srgb" if np.asarray(base_color).dtype.kind == "u" else "linear"
    spec = MetallicRoughness(
        base_color=ref("base_color", base_color, base_color_colorspace or "linear"),
        base_color_factor=tuple(float(v) for v in base_color_factor),
        metallic_roughness=ref("metallic_roughness", metallic_roughness),
        metallic=ref("metallic", metallic), roughness=ref("roughness", roughness),
        metallic_factor=float(metallic_factor), roughness_factor=float(roughness_factor))
    # Through the parser, so a built document obeys exactly the rules a loaded one does.
    manifest = parse_manifest(Manifest(page, n_theta, "pbr", pbr=spec, description=description).to_dict())
    return Document(manifest, images)


def _json_floats(value: Any) -> Any:
    """numpy scalars to Python numbers, recursively (the parser wants JSON types)."""
    if isinstance(value, dict):
        return {k: _json_floats(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_floats(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value

