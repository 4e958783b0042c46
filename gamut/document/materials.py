"""Basis materials to theta_h curves: curve-table members and the analytic model registry.

A table member holds one material's curves, ``n_theta`` rows (theta_h bins, bin ``i``
covering ``[i, i + 1] * pi / (2 n_theta)``) by 3 columns (linear sRGB, BRDF values in 1/sr):

- ``.npy``: a NumPy array of dtype float64 (or float32), shape ``(n_theta, 3)``, little-endian,
  no pickled objects;
- ``.csv``: a header line ``r,g,b`` then ``n_theta`` lines of three decimal numbers.

Analytic materials name a model of :data:`MATERIAL_MODELS`; the curves come from
:mod:`gamut.reflectance`, never from a model written here.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gamut import reflectance

from .errors import DocumentError
from .schema import Material

__all__ = ["MATERIAL_MODELS", "table_budget", "parse_table", "format_table", "material_curves"]

#: Model name (as in the manifest) -> function of (params, n_theta) giving (n_theta, 3) curves.
MATERIAL_MODELS: dict[str, Callable[[Mapping[str, Any], int], NDArray[np.float64]]] = {
    "lambert": lambda p, n: reflectance.lambert(p["albedo"], n),
    "ward": lambda p, n: reflectance.ward(p["rho_d"], p["rho_s"], p["alpha"], n),
    "ggx": lambda p, n: reflectance.cook_torrance_ggx(p["diffuse"], p["f0"], p["roughness"], n),
    "gltf": lambda p, n: reflectance.gltf_metallic_roughness(p["base_color"], p["metallic"], p["roughness"], n),
}


def table_budget(member: str, n_theta: int) -> int:
    """Most bytes a valid table member of ``n_theta`` rows can take (decompression bound)."""
    per_row = 3 * 8 if member.lower().endswith(".npy") else 3 * 40
    return n_theta * per_row + 4096


def parse_table(data: bytes, member: str, n_theta: int, source: str) -> NDArray[np.float64]:
    """Decode and validate a table member; ``DocumentError`` naming the member on any problem."""
    if member.lower().endswith(".npy"):
        try:
            arr = np.load(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise DocumentError(source, member, f"not a readable .npy array: {exc}") from None
        # float64 or float32 in either byte order (NPY records it; only the writer is fixed to "<f8").
        if (not isinstance(arr, np.ndarray) or arr.dtype.kind != "f" or arr.dtype.itemsize not in (4, 8)
                or arr.dtype.fields is not None):
            raise DocumentError(source, member, f"expected a float64 or float32 array, got {getattr(arr, 'dtype', arr)}")
        arr = arr.astype(np.float64)
    else:
        arr = _parse_csv(data, member, source)
    if arr.shape != (n_theta, 3):
        raise DocumentError(source, member, f"shape {arr.shape}, expected ({n_theta}, 3) (n_theta rows of r, g, b)")
    try:
        return np.array(reflectance.check_curves(arr, name="curves", n_theta=n_theta), dtype=np.float64)
    except ValueError as exc:
        raise DocumentError(source, member, str(exc)) from None


_DECIMAL = re.compile(r"\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\s*\Z")


def _parse_csv(data: bytes, member: str, source: str) -> NDArray[np.float64]:
    try:
        lines = data.decode("ascii").splitlines()
    except UnicodeDecodeError as exc:
        raise DocumentError(source, member, f"not ASCII text (byte {exc.start})") from None
    if not lines or [c.strip().lower() for c in lines[0].split(",")] != ["r", "g", "b"]:
        raise DocumentError(source, member, "line 1: expected the header 'r,g,b'")
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != 3:
            raise DocumentError(source, member, f"line {i}: {len(cells)} values, expected 3")
        # float() alone would also take "1_0" (as 10), "infinity" and "nan": decimal numbers only.
        if not all(_DECIMAL.match(c) for c in cells):
            raise DocumentError(source, member, f"line {i}: not three decimal numbers")
        rows.append([float(c) for c in cells])
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def format_table(curves: NDArray[np.float64], member: str) -> bytes:
    """Encode curves (n_theta, 3) as a table member, exactly (NPY float64, or CSV with repr)."""
    curves = np.asarray(curves, dtype=np.float64)
    if member.lower().endswith(".npy"):
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(curves, dtype="<f8"), allow_pickle=False)
        return buf.getvalue()
    lines = ["r,g,b"] + [",".join(repr(float(v)) for v in row) for row in curves]
    return ("\n".join(lines) + "\n").encode("ascii")


def material_curves(material: Material, n_theta: int, tables: Mapping[str, NDArray[np.float64]]
                    ) -> NDArray[np.float64]:
    """A basis material's curves, shape ``(n_theta, 3)``."""
    if material.table is not None:
        return tables[material.table]
    return MATERIAL_MODELS[material.model](material.params, n_theta)
