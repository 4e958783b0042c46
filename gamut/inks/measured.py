"""Import of measured composite inks: a real printer's characterisation replaces the model.

Two inputs are accepted, both resampled to the uniform theta_h grid:

- the ink-set manifest itself (:func:`gamut.inks.format.read_inkset`) with a ``samples``
  grid (``"grid": {"kind": "samples", "theta_h_deg": [...]}``), or
- a CSV table with one row per composite and measured angle (``docs/inks.md``)::

      composite,stack,theta_h_deg,r,g,b
      paper,,0.5,0.2601,0.2570,0.2411
      silver+cyan+finish,silver+cyan+finish,0.5,3.91,14.0,16.6
      ...

  ``stack`` lists the physical inks in print order joined by ``+`` (empty for bare paper);
  ``theta_h_deg`` is the half angle in degrees; ``r, g, b`` are BRDF values (1/sr, linear
  sRGB). Rows of one composite may come in any order and need not share angles with other
  composites; lines starting with ``#`` are comments. The physical inks and their kinds come
  from the ``physical`` argument (default: the reference printer's
  :data:`gamut.inks.model.PHYSICAL_INKS`).

References
----------
.. [MAG09] W. Matusik et al., "Printing Spatially-Varying Reflectance", ACM TOG 28(5), 2009
   (composite inks measured as theta_h curves).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.atomic import atomic_file
from ..reflectance import N_THETA
from .format import InkSet, InkSetError, PhysicalInk, read_inkset_text, resample_samples
from .model import PHYSICAL_INKS

__all__ = ["CSV_COLUMNS", "read_measured_csv", "write_measured_csv"]

#: The CSV header, in this order.
CSV_COLUMNS = ("composite", "stack", "theta_h_deg", "r", "g", "b")


def read_measured_csv(
    path: str | Path,
    physical: Sequence[PhysicalInk] = PHYSICAL_INKS,
    n_theta: int = N_THETA,
    name: str | None = None,
) -> InkSet:
    """Read measured composite curves from a CSV table (see the module docstring).

    Parameters
    ----------
    path : str or Path
    physical : sequence of PhysicalInk
        The printer's physical inks in print order.
    n_theta : int
        Bins of the uniform grid the curves are interpolated to (linearly, at the midpoints).
    name : str, optional
        Name of the ink set (default: the file's stem).

    Returns
    -------
    InkSet
        Composites in order of first appearance in the file.

    Raises
    ------
    InkSetError
        ``"<file>: line <k>: <column>: <problem>"`` for a wrong header, a non-numeric,
        NaN or negative value, a composite whose stack differs between rows, a repeated angle;
        ``"<file>: composites[i]..."`` for unknown physical inks, print order, or angles that do
        not cover the grid.
    """
    path = Path(path)
    src, text = read_inkset_text(path)
    lines = [(k + 1, ln) for k, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InkSetError(f"{src}: empty table (expected header {','.join(CSV_COLUMNS)})")
    reader = csv.reader([ln for _, ln in lines])
    header = [h.strip() for h in next(reader)]
    if tuple(header) != CSV_COLUMNS:
        raise InkSetError(f"{src}: line {lines[0][0]}: header: expected {','.join(CSV_COLUMNS)}, got {','.join(header)}")
    order: list[str] = []
    stacks: dict[str, tuple[str, ...]] = {}
    samples: dict[str, list[tuple[float, float, float, float]]] = {}
    for (lineno, _), row in zip(lines[1:], reader):
        if len(row) != len(CSV_COLUMNS):
            raise InkSetError(f"{src}: line {lineno}: expected {len(CSV_COLUMNS)} columns, got {len(row)}")
        comp = row[0].strip()
        if not comp:
            raise InkSetError(f"{src}: line {lineno}: composite: empty name")
        stack = tuple(s.strip() for s in row[1].split("+") if s.strip())
        values = []
        for col, cell in zip(CSV_COLUMNS[2:], row[2:]):
            try:
                v = float(cell)
            except ValueError:
                raise InkSetError(f"{src}: line {lineno}: {col}: not a number: {cell.strip()!r}") from None
            if not np.isfinite(v):
                raise InkSetError(f"{src}: line {lineno}: {col}: non-finite value {cell.strip()!r}")
            if col != "theta_h_deg" and v < 0:
                raise InkSetError(f"{src}: line {lineno}: {col}: negative value {v:g}")
            values.append(v)
        if comp not in stacks:
            order.append(comp)
            stacks[comp] = stack
            samples[comp] = []
        elif stacks[comp] != stack:
            raise InkSetError(f"{src}: line {lineno}: stack: {'+'.join(stack)!r} differs from "
                              f"{'+'.join(stacks[comp])!r} given earlier for {comp!r}")
        samples[comp].append(tuple(values))  # type: ignore[arg-type]
    if not order:
        raise InkSetError(f"{src}: no data rows")
    curves = []
    for i, comp in enumerate(order):
        data = np.array(sorted(samples[comp]), dtype=np.float64)
        angles, rgb = data[:, 0], data[:, 1:]
        if np.any(np.diff(angles) == 0):
            raise InkSetError(f"{src}: composites[{i}] ({comp!r}): theta_h_deg: an angle is repeated")
        curves.append(resample_samples(angles, rgb, n_theta, src, f"composites[{i}] ({comp!r}).theta_h_deg"))
    return InkSet(
        name=name or path.stem,
        physical_inks=tuple(physical),
        names=tuple(order),
        stacks=tuple(stacks[c] for c in order),
        curves=np.stack(curves),
        description=f"measured, imported from {src}",
        source=src,
    )


def write_measured_csv(inkset: InkSet, path: str | Path, theta_h_deg: Sequence[float] | None = None) -> Path:
    """Write ``inkset`` as a measurement CSV (rows at the bin midpoints, or at given angles).

    Mainly for round trips and for preparing a template a characterisation fills in.
    """
    from ..reflectance import theta_h_midpoints

    path = Path(path)
    mids = np.degrees(theta_h_midpoints(inkset.n_theta))
    angles = mids if theta_h_deg is None else np.asarray(theta_h_deg, dtype=np.float64)
    with atomic_file(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        for name, stack, curve in zip(inkset.names, inkset.stacks, inkset.curves):
            vals = np.stack([np.interp(angles, mids, curve[:, c]) for c in range(3)], axis=-1)
            for a, (r, g, b) in zip(angles, vals):
                w.writerow([name, "+".join(stack), f"{a:.10g}", f"{r:.10g}", f"{g:.10g}", f"{b:.10g}"])
    return path
