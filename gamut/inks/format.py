"""The ink-set file format: a versioned JSON manifest of composite inks and their curves.

An ink set describes a printer's gamut: its *physical* inks (foils, white, C, M, Y, K, a gloss
finish) in print order, and its *composite* inks, each a stack of physical layers at one dot
with a theta_h BRDF curve of shape ``(n_theta, 3)`` (1/sr, linear sRGB). Halftoning mixes the
composites, so the gamut is their convex hull (Pereira & Rusinkiewicz 2012, section 3;
Matusik et al. 2009).

The manifest (format ``printerd-inkset``, version 1; ``docs/inks.md`` is the full reference)::

    {
      "format": "printerd-inkset",
      "version": 1,
      "name": "alps-reference",
      "description": "...",
      "grid": {"kind": "uniform-theta-h", "n_theta": 90},
      "physical_inks": [{"name": "silver", "kind": "foil"}, ...],   # print order
      "composites": [
        {"name": "silver+cyan+finish", "stack": ["silver", "cyan", "finish"],
         "curve": [[r, g, b], ...]},                                  # n_theta rows, inline
        ...
      ]
    }

Curves are either inline in each composite (``"curve"``) or, for all composites at once, in a
companion NPZ file named by the top-level ``"curves": {"file": "x.npz", "array": "curves"}``
(path relative to the manifest, array of shape ``(N, n, 3)`` in composite order); never both.
The grid is either ``uniform-theta-h`` (``n_theta`` bins uniform on [0, 90] degrees, values
are bin means located at the midpoints, as everywhere in :mod:`gamut.reflectance`) or
``samples`` (``"theta_h_deg": [...]``, strictly increasing measurement angles; curves have
one row per angle), the form measured data comes in; ``samples`` curves are resampled to a
uniform grid when loaded.

References
----------
.. [PR12] T. Pereira, S. Rusinkiewicz, "Gamut Mapping Spatially Varying Reflectance with an
   Improved BRDF Similarity Metric", EGSR 2012, sections 3 and 4.4.
.. [MAG09] W. Matusik, B. Ajdin, J. Gu, J. Lawrence, H. Lensch, F. Pellacini,
   S. Rusinkiewicz, "Printing Spatially-Varying Reflectance", ACM TOG 28(5), 2009.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.atomic import atomic_file, check_file_target
from ..reflectance import N_THETA, _check_n_theta, theta_h_midpoints

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PHYSICAL_KINDS",
    "InkSetError",
    "PhysicalInk",
    "Composite",
    "InkSet",
    "PREDICATES",
    "read_inkset",
    "write_inkset",
    "resample_uniform",
    "resample_samples",
    "check_curve_values",
]

FORMAT_NAME = "printerd-inkset"
FORMAT_VERSION = 1

#: What a physical ink does optically; predicates such as "diffuse-only" read it.
#: ``foil``: a metallic, mirror-like base; ``opaque``: a diffuse opaque base (white);
#: ``filter``: a transparent coloured layer (C, M, Y, K); ``finish``: a clear gloss overcoat.
PHYSICAL_KINDS = ("foil", "opaque", "filter", "finish")


class InkSetError(ValueError):
    """An ink set (file or object) that cannot be used; the message names file and field."""


@dataclass(frozen=True)
class PhysicalInk:
    """One physical ink of the printer (a layer the printer lays down in one pass).

    Attributes
    ----------
    name : str
        Its name in stacks and separations, e.g. ``"silver"``, ``"cyan"``.
    kind : str
        One of :data:`PHYSICAL_KINDS`.
    """

    name: str
    kind: str


@dataclass(frozen=True)
class Composite:
    """One composite ink as seen by a predicate: name, stack, layer kinds and curve.

    Attributes
    ----------
    name : str
    stack : tuple of str
        Physical inks in print order; ``()`` is the bare substrate (paper).
    kinds : tuple of str
        The :data:`PHYSICAL_KINDS` entry of each layer of ``stack``.
    curve : ndarray, shape (n_theta, 3)
    """

    name: str
    stack: tuple[str, ...]
    kinds: tuple[str, ...]
    curve: NDArray[np.float64]


def _no_foil(c: Composite) -> bool:
    return "foil" not in c.kinds


def _no_finish(c: Composite) -> bool:
    return "finish" not in c.kinds


def _diffuse_only(c: Composite) -> bool:
    # Neither a mirror-like foil base nor a glossy overcoat: what is left scatters diffusely
    # (the paper's figure 12, last column).
    return _no_foil(c) and _no_finish(c)


def _foil(c: Composite) -> bool:
    return "foil" in c.kinds


#: Named composite predicates for :meth:`InkSet.subset` (the paper's restricted gamuts,
#: figures 6, 7 and 12).
PREDICATES: dict[str, Callable[[Composite], bool]] = {
    "all": lambda c: True,
    "no-foil": _no_foil,
    "no-finish": _no_finish,
    "diffuse-only": _diffuse_only,
    "foil-only": _foil,
}


def _fail(source: str, field_name: str, problem: str) -> InkSetError:
    return InkSetError(f"{source}: {field_name}: {problem}")


def check_curve_values(curves: NDArray[np.float64], source: str, field_of: Callable[[int], str]) -> None:
    """Refuse NaN, infinite and negative curve values, naming the composite's field."""
    for i in range(curves.shape[0]):
        c = curves[i]
        if not np.all(np.isfinite(c)):
            j = tuple(int(v) for v in np.argwhere(~np.isfinite(c))[0])
            raise _fail(source, field_of(i), f"non-finite value (NaN or inf) at [{j[0]}][{j[1]}]")
        if np.any(c < 0):
            j = tuple(int(v) for v in np.argwhere(c < 0)[0])
            raise _fail(source, field_of(i), f"negative value {c[j]:.6g} at [{j[0]}][{j[1]}]")


@dataclass(frozen=True, eq=False)
class InkSet:
    """A printer gamut: composite inks (stacks of physical inks) and their theta_h curves.

    Attributes
    ----------
    name : str
    physical_inks : tuple of PhysicalInk
        In print order.
    names : tuple of str
        The N composites, in weight order (the last axis of projection weights).
    stacks : tuple of tuple of str
        Per composite, its physical inks in print order (``()``: bare paper).
    curves : ndarray, shape (N, n_theta, 3)
        Read-only BRDF curves (1/sr, linear sRGB) on the uniform theta_h grid.
    description : str
    source : str
        Where it came from (a file name, or ``"InkSet"``), used in error messages.
    provenance : dict, optional
        For measured sets: chart, instrument, date, fit and residuals (JSON values);
        written and read as the manifest's ``provenance`` object.

    Raises
    ------
    InkSetError
        On construction, if any field is inconsistent (see :meth:`validate`).
    """

    name: str
    physical_inks: tuple[PhysicalInk, ...]
    names: tuple[str, ...]
    stacks: tuple[tuple[str, ...], ...]
    curves: NDArray[np.float64]
    description: str = ""
    source: str = field(default="InkSet", compare=False)
    provenance: Mapping[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "physical_inks", tuple(self.physical_inks))
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "stacks", tuple(tuple(str(s) for s in st) for st in self.stacks))
        curves = np.array(self.curves, dtype=np.float64, copy=True)
        curves.setflags(write=False)
        object.__setattr__(self, "curves", curves)
        self.validate()

    # -- the interface halftone and projection need -------------------------------------------
    @property
    def physical(self) -> tuple[str, ...]:
        """Physical ink names in print order."""
        return tuple(p.name for p in self.physical_inks)

    @property
    def kinds(self) -> dict[str, str]:
        """Physical ink name -> kind."""
        return {p.name: p.kind for p in self.physical_inks}

    @property
    def n_theta(self) -> int:
        """Number of theta_h bins of the curves."""
        return int(self.curves.shape[1])

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of composite ``name``; ``KeyError`` naming the set if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"{self.source}: no composite named {name!r}") from None

    def composites(self) -> list[Composite]:
        """The composites as :class:`Composite` records (what predicates receive)."""
        kinds = self.kinds
        return [
            Composite(n, st, tuple(kinds[s] for s in st), self.curves[i])
            for i, (n, st) in enumerate(zip(self.names, self.stacks))
        ]

    # -- validation -----------------------------------------------------------------------------
    def validate(self) -> None:
        """Check names, stacks, print order and curves; raise :class:`InkSetError` if wrong."""
        src = self.source
        seen: set[str] = set()
        for k, p in enumerate(self.physical_inks):
            if not isinstance(p, PhysicalInk):
                raise _fail(src, f"physical_inks[{k}]", f"expected a PhysicalInk, got {type(p).__name__}")
            if not p.name:
                raise _fail(src, f"physical_inks[{k}].name", "empty name")
            if p.name in seen:
                raise _fail(src, f"physical_inks[{k}].name", f"duplicate physical ink {p.name!r}")
            if p.kind not in PHYSICAL_KINDS:
                raise _fail(src, f"physical_inks[{k}].kind",
                            f"unknown kind {p.kind!r} (known: {', '.join(PHYSICAL_KINDS)})")
            seen.add(p.name)
        order = {name: k for k, name in enumerate(self.physical)}
        if not self.names:
            raise _fail(src, "composites", "no composite inks")
        if len(self.stacks) != len(self.names):
            raise _fail(src, "composites", f"{len(self.stacks)} stacks for {len(self.names)} names")
        names_seen: dict[str, int] = {}
        for i, (name, stack) in enumerate(zip(self.names, self.stacks)):
            if not name:
                raise _fail(src, f"composites[{i}].name", "empty name")
            if name in names_seen:
                raise _fail(src, f"composites[{i}].name",
                            f"duplicate composite name {name!r} (also composites[{names_seen[name]}])")
            names_seen[name] = i
            for j, ink in enumerate(stack):
                if ink not in order:
                    raise _fail(src, f"composites[{i}].stack",
                                f"unknown physical ink {ink!r} (known: {', '.join(self.physical)})")
            ranks = [order[ink] for ink in stack]
            if len(set(ranks)) != len(ranks):
                raise _fail(src, f"composites[{i}].stack", f"a physical ink appears twice in {list(stack)}")
            if ranks != sorted(ranks):
                raise _fail(src, f"composites[{i}].stack",
                            f"{list(stack)} is not in print order ({', '.join(self.physical)})")
        c = self.curves
        if c.ndim != 3 or c.shape[0] != len(self.names) or c.shape[2] != 3 or c.shape[1] < 1:
            raise _fail(src, "curves", f"expected shape ({len(self.names)}, n_theta, 3), got {c.shape}")
        check_curve_values(c, src, lambda i: f"composites[{i}].curve")

    # -- subsets ----------------------------------------------------------------------------------
    def subset(
        self,
        names: Iterable[str] | None = None,
        predicate: str | Callable[[Composite], bool] | None = None,
        name: str | None = None,
    ) -> "InkSet":
        """The ink set restricted to some composites (order kept).

        Parameters
        ----------
        names : iterable of str, optional
            Composites to keep; each must exist.
        predicate : str or callable, optional
            A name in :data:`PREDICATES` (``"diffuse-only"``, ``"no-foil"``, ``"no-finish"``,
            ``"foil-only"``, ``"all"``) or a function of a :class:`Composite` returning bool.
            Applied after ``names``.
        name : str, optional
            Name of the new set (default: derived from this one).

        Returns
        -------
        InkSet
            Same physical inks (the printer is the same), fewer composites.

        Raises
        ------
        KeyError
            An unknown composite or predicate name.
        InkSetError
            If nothing is left.
        """
        keep = list(range(len(self.names)))
        if names is not None:
            wanted = list(names)
            keep = [self.index(n) for n in wanted]
        if predicate is not None:
            if isinstance(predicate, str):
                if predicate not in PREDICATES:
                    raise KeyError(f"unknown ink predicate {predicate!r}; known: {', '.join(PREDICATES)}")
                fn = PREDICATES[predicate]
            else:
                fn = predicate
            comps = self.composites()
            keep = [i for i in keep if fn(comps[i])]
        if not keep:
            raise _fail(self.source, "subset", "no composite is left")
        label = name or f"{self.name}[{predicate if isinstance(predicate, str) else 'subset'}]"
        return InkSet(
            name=label,
            physical_inks=self.physical_inks,
            names=tuple(self.names[i] for i in keep),
            stacks=tuple(self.stacks[i] for i in keep),
            curves=self.curves[keep],
            description=self.description,
            source=self.source,
        )

    def without(self, *physical: str) -> "InkSet":
        """The composites whose stacks use none of the given physical inks.

        ``inkset.without("silver", "gold")`` is the no-foil gamut of the paper's figure 7.
        """
        unknown = [p for p in physical if p not in self.physical]
        if unknown:
            raise KeyError(f"{self.source}: unknown physical ink(s) {unknown}; known: {list(self.physical)}")
        banned = set(physical)
        return self.subset(
            predicate=lambda c: not banned.intersection(c.stack),
            name=f"{self.name}-without-{'-'.join(physical)}",
        )


# ---------------------------------------------------------------------------------------------
# resampling


def resample_uniform(curves: ArrayLike, n_theta: int) -> NDArray[np.float64]:
    """Resample piecewise-constant curves (..., m, 3) on a uniform grid to ``n_theta`` bins.

    Each new bin gets the exact mean of the old piecewise-constant function over it (the
    integral is conserved), so a refinement by an integer factor repeats values and a
    coarsening by one averages them.
    """
    c = np.asarray(curves, dtype=np.float64)
    m = c.shape[-2]
    if m == n_theta:
        return c.copy()
    old = np.linspace(0.0, 1.0, m + 1)
    new = np.linspace(0.0, 1.0, n_theta + 1)
    cum = np.concatenate([np.zeros(c.shape[:-2] + (1, 3)), np.cumsum(c, axis=-2) / m], axis=-2)
    # The cumulative integral is piecewise linear: interpolate it at the new edges.
    moved = np.moveaxis(cum, -2, -1)
    at = np.apply_along_axis(lambda v: np.interp(new, old, v), -1, moved)
    return np.moveaxis(np.diff(at, axis=-1) * n_theta, -1, -2)


def resample_samples(theta_h_deg: ArrayLike, values: ArrayLike, n_theta: int,
                     source: str = "curves", field_name: str = "theta_h_deg") -> NDArray[np.float64]:
    """Interpolate curves measured at angles ``theta_h_deg`` (m,) to the uniform grid.

    Linear interpolation at the bin midpoints; beyond the first or last measured angle the
    end value is held, which is refused when the gap exceeds one bin (the data does not cover
    the grid).

    Parameters
    ----------
    theta_h_deg : array_like, shape (m,)
        Strictly increasing angles in degrees, within [0, 90].
    values : array_like, shape (..., m, 3)
    n_theta : int
    source, field_name : str
        For error messages.
    """
    t = np.asarray(theta_h_deg, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise _fail(source, field_name, f"need at least 2 angles, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or t[0] < 0 or t[-1] > 90:
        raise _fail(source, field_name, "angles must be finite and within [0, 90] degrees")
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise _fail(source, field_name, f"angles not strictly increasing at [{k + 1}] ({t[k + 1]:g} after {t[k]:g})")
    if v.shape[-2] != t.size or v.shape[-1] != 3:
        raise _fail(source, "curve", f"{v.shape[-2]} rows for {t.size} angles")
    mid = np.degrees(theta_h_midpoints(n_theta))
    step = 90.0 / n_theta
    if t[0] > mid[0] + step or t[-1] < mid[-1] - step:
        raise _fail(source, field_name,
                    f"angles {t[0]:g}..{t[-1]:g} deg do not cover the grid {mid[0]:g}..{mid[-1]:g} deg")
    moved = np.moveaxis(v, -2, -1)
    out = np.apply_along_axis(lambda col: np.interp(mid, t, col), -1, moved)
    return np.moveaxis(out, -1, -2)


# ---------------------------------------------------------------------------------------------
# reading


def _require(obj: Mapping[str, Any], key: str, source: str, where: str, kind: type | tuple[type, ...]) -> Any:
    if not isinstance(obj, Mapping) or key not in obj:
        raise _fail(source, f"{where}{key}" if where else key, "missing field")
    value = obj[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise _fail(source, f"{where}{key}", f"expected {names}, got {type(value).__name__}")
    return value


def _curve_array(value: Any, source: str, field_name: str, rows: int) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(source, field_name, "not a list of [r, g, b] numbers") from None
    if arr.shape != (rows, 3):
        raise _fail(source, field_name, f"expected {rows} rows of [r, g, b] (the grid), got shape {arr.shape}")
    return arr


def read_inkset_text(path: Path) -> tuple[str, str]:
    """``(file name, UTF-8 text)`` of an ink-set file; ``InkSetError`` naming it if unreadable."""
    try:
        return path.name, path.read_text(encoding="utf-8-sig")  # a BOM (spreadsheets write one) is not data
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise InkSetError(f"{path.name}: cannot read: {reason}") from None


def read_inkset(path: str | Path, n_theta: int | None = None) -> InkSet:
    """Read an ink-set manifest (and its companion NPZ, if it names one).

    Parameters
    ----------
    path : str or Path
        The JSON manifest.
    n_theta : int, optional
        Resample the curves to this many uniform bins (default: the file's own uniform grid,
        or :data:`gamut.reflectance.N_THETA` for a ``samples`` grid).

    Returns
    -------
    InkSet

    Raises
    ------
    InkSetError
        A message ``"<file>: <field>: <problem>"`` for unreadable JSON, a wrong format or
        version, missing fields, a grid the curves do not match, NaN/infinite/negative
        values, duplicate names, or a stack naming an unknown physical ink or out of print
        order.
    ValueError
        An ``n_theta`` that is not a positive integer.
    """
    if n_theta is not None:
        n_theta = _check_n_theta(n_theta)
    path = Path(path)
    src, text = read_inkset_text(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InkSetError(f"{src}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise InkSetError(f"{src}: JSON nested too deeply to be an ink set") from None
    if not isinstance(doc, dict):
        raise _fail(src, "(top level)", "expected a JSON object")
    fmt = _require(doc, "format", src, "", str)
    if fmt != FORMAT_NAME:
        raise _fail(src, "format", f"expected {FORMAT_NAME!r}, got {fmt!r}")
    version = _require(doc, "version", src, "", int)
    if version != FORMAT_VERSION:
        raise _fail(src, "version", f"unsupported version {version} (this reader knows {FORMAT_VERSION})")
    name = _require(doc, "name", src, "", str)
    description = doc.get("description", "")
    provenance = doc.get("provenance")
    if provenance is not None and not isinstance(provenance, dict):
        raise _fail(src, "provenance", f"expected an object, got {type(provenance).__name__}")

    grid = _require(doc, "grid", src, "", dict)
    gkind = _require(grid, "kind", src, "grid.", str)
    if gkind == "uniform-theta-h":
        n_file = _require(grid, "n_theta", src, "grid.", int)
        if n_file < 1:
            raise _fail(src, "grid.n_theta", f"must be positive, got {n_file}")
        angles = None
        rows = n_file
    elif gkind == "samples":
        angles = _require(grid, "theta_h_deg", src, "grid.", list)
        rows = len(angles)
    else:
        raise _fail(src, "grid.kind", f"unknown grid kind {gkind!r} (known: uniform-theta-h, samples)")

    phys_list = _require(doc, "physical_inks", src, "", list)
    physical = []
    for k, p in enumerate(phys_list):
        pname = _require(p, "name", src, f"physical_inks[{k}].", str)
        pkind = _require(p, "kind", src, f"physical_inks[{k}].", str)
        physical.append(PhysicalInk(pname, pkind))

    comps = _require(doc, "composites", src, "", list)
    companion = doc.get("curves")
    names, stacks, curves = [], [], []
    for i, c in enumerate(comps):
        where = f"composites[{i}]."
        names.append(_require(c, "name", src, where, str))
        stack = _require(c, "stack", src, where, list)
        if not all(isinstance(s, str) for s in stack):
            raise _fail(src, f"composites[{i}].stack", "expected a list of physical ink names")
        stacks.append(tuple(stack))
        if companion is None:
            curves.append(_curve_array(_require(c, "curve", src, where, list), src, f"composites[{i}].curve", rows))
        elif "curve" in c:
            raise _fail(src, f"composites[{i}].curve", "inline curve given although 'curves' names a companion file")

    if companion is not None:
        cfile = _require(companion, "file", src, "curves.", str)
        carray = companion.get("array", "curves")
        cpath = path.parent / cfile
        try:
            z = np.load(cpath, allow_pickle=False)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            # not an NPZ at all (garbage, a pickle), truncated, or unreadable
            raise _fail(src, "curves.file", f"cannot read {cfile} as an NPZ archive: {exc}") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise _fail(src, "curves.file", f"{cfile} is a single .npy array, expected an NPZ archive")
        try:
            with z:
                if carray not in z:
                    raise _fail(src, "curves.array", f"{cfile} has no array {carray!r} (has {sorted(z.files)})")
                arr = np.asarray(z[carray], dtype=np.float64)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, InkSetError):
                raise
            raise _fail(src, "curves.file", f"cannot read {cfile}:{carray}: {exc}") from None
        if arr.shape != (len(comps), rows, 3):
            raise _fail(src, "curves", f"{cfile}:{carray} has shape {arr.shape}, expected ({len(comps)}, {rows}, 3)")
        curve_arr = arr
    else:
        curve_arr = np.stack(curves) if curves else np.zeros((0, rows, 3))

    # Values are checked before resampling so the message points at the file's own rows.
    check_curve_values(curve_arr, src, lambda i: f"composites[{i}].curve")
    if angles is not None:
        try:
            ang = np.array(angles, dtype=np.float64)
        except (TypeError, ValueError):
            raise _fail(src, "grid.theta_h_deg", "expected a list of numbers") from None
        curve_arr = resample_samples(ang, curve_arr, n_theta or N_THETA, src, "grid.theta_h_deg")
    elif n_theta is not None and n_theta != rows:
        curve_arr = resample_uniform(curve_arr, n_theta)
    return InkSet(name=name, physical_inks=tuple(physical), names=tuple(names), stacks=tuple(stacks),
                  curves=curve_arr, description=str(description), source=src, provenance=provenance)


# ---------------------------------------------------------------------------------------------
# writing


def _fmt(v: float) -> str:
    # 10 significant digits: far below any measurement's precision, and stable text for the
    # shipped-file regeneration check.
    s = f"{v:.10g}"
    return s if math.isfinite(v) else "null"


def write_inkset(inkset: InkSet, path: str | Path, curves: str = "inline") -> Path:
    """Write ``inkset`` as a version-1 manifest.

    Parameters
    ----------
    inkset : InkSet
    path : str or Path
        The JSON manifest to write.
    curves : {"inline", "npz"}
        Curves inline in each composite (one line per composite), or in a companion
        ``<stem>.npz`` beside the manifest (array ``curves``).

    Returns
    -------
    Path
        The manifest written.
    """
    path = Path(path)
    if curves not in ("inline", "npz"):
        raise ValueError(f"curves must be 'inline' or 'npz', got {curves!r}")
    check_file_target(path)  # before the companion: both are written or neither
    if curves == "npz":
        check_file_target(path.with_suffix(".npz"))
    head = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "name": inkset.name,
        "description": inkset.description,
        "grid": {"kind": "uniform-theta-h", "n_theta": inkset.n_theta},
        "units": "BRDF 1/sr, linear sRGB (D65), bin means on the theta_h grid",
    }
    if inkset.provenance is not None:
        head["provenance"] = inkset.provenance
    lines = ["{"]
    for k, v in head.items():
        lines.append(f"  {json.dumps(k)}: {json.dumps(v)},")
    if curves == "npz":
        npz = path.with_suffix(".npz")
        with atomic_file(npz) as tmp:  # the name keeps .npz: savez adds none
            np.savez_compressed(tmp, curves=inkset.curves)
        lines.append(f'  "curves": {json.dumps({"file": npz.name, "array": "curves"})},')
    lines.append('  "physical_inks": [')
    phys = [json.dumps({"name": p.name, "kind": p.kind}) for p in inkset.physical_inks]
    lines.append(",\n".join(f"    {p}" for p in phys))
    lines.append("  ],")
    lines.append('  "composites": [')
    entries = []
    for i, (name, stack) in enumerate(zip(inkset.names, inkset.stacks)):
        e = f'    {{"name": {json.dumps(name)}, "stack": {json.dumps(list(stack))}'
        if curves == "inline":
            rows = ", ".join("[" + ", ".join(_fmt(float(x)) for x in row) + "]" for row in inkset.curves[i])
            e += f',\n     "curve": [{rows}]'
        entries.append(e + "}")
    lines.append(",\n".join(entries))
    lines.append("  ]")
    lines.append("}")
    with atomic_file(path) as tmp:  # a failure leaves a previous manifest as it was
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
