"""Measured samples: what every instrument reader returns.

A reader turns a file into :class:`Samples`: one row per (patch, geometry) with the patch's
id and composite name, the geometry's ``theta_h`` and ``theta_d`` (degrees,
:mod:`.geometry`) and the value as a linear sRGB BRDF (1/sr, :mod:`.colorimetry`), plus where
in the file it came from, for messages. Bad input raises :class:`MeasurementError`, a
``ValueError`` whose message is one line naming the file and the line or element.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_FILE_BYTES", "MeasurementError", "Samples", "read_bounded", "concatenate"]

#: Largest instrument file read (a 57-patch, 12-angle spectral export is about 200 KiB).
MAX_FILE_BYTES = 16 << 20


class MeasurementError(ValueError):
    """An instrument file that cannot be used; the message names file and line or element."""


def read_bounded(path: str | Path, limit: int = MAX_FILE_BYTES) -> tuple[str, str]:
    """``(name, text)`` of a UTF-8 file no larger than ``limit`` bytes."""
    path = Path(path)
    src = path.name
    try:
        with path.open("rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise MeasurementError(f"{src}: cannot read: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise MeasurementError(f"{src}: larger than {limit} bytes")
    try:
        return src, data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MeasurementError(f"{src}: byte {exc.start}: not UTF-8") from None


@dataclass(frozen=True, eq=False)
class Samples:
    """Measured BRDF samples of printed patches.

    Attributes
    ----------
    source : str
        The file (or files) read.
    patch : tuple of str
        Patch id per sample.
    composite : tuple of str
        Composite name per sample (the file's sample name, else the patch id).
    geometry : tuple of str
        Geometry label per sample (``"45as15"``, or the gonio angles).
    theta_h, theta_d : ndarray, shape (n,)
        Degrees.
    rgb : ndarray, shape (n, 3)
        Linear sRGB BRDF values (1/sr).
    where : tuple of str
        ``"<file>: line 12"`` or ``"<file>: Object[3] (p003)"`` per sample.
    metadata : dict
        ``instrument``, ``date``, ``illuminant``, ``observer``, ``format`` as the file states.
    """

    source: str
    patch: tuple[str, ...]
    composite: tuple[str, ...]
    geometry: tuple[str, ...]
    theta_h: NDArray[np.float64]
    theta_d: NDArray[np.float64]
    rgb: NDArray[np.float64]
    where: tuple[str, ...]
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.patch)

    def composites(self) -> list[str]:
        """Composite names in order of first appearance."""
        return list(dict.fromkeys(self.composite))

    def of(self, composite: str) -> "Samples":
        """The samples of one composite."""
        keep = [i for i, c in enumerate(self.composite) if c == composite]
        return self.take(keep)

    def take(self, keep: list[int]) -> "Samples":
        """The samples at positions ``keep``."""
        return Samples(self.source, tuple(self.patch[i] for i in keep), tuple(self.composite[i] for i in keep),
                       tuple(self.geometry[i] for i in keep), self.theta_h[keep], self.theta_d[keep],
                       self.rgb[keep], tuple(self.where[i] for i in keep), dict(self.metadata))


def concatenate(parts: list[Samples]) -> Samples:
    """Samples of several files as one (metadata of the first; sources joined)."""
    if not parts:
        raise MeasurementError("no measurement files")
    return Samples(
        " + ".join(p.source for p in parts),
        sum((p.patch for p in parts), ()), sum((p.composite for p in parts), ()),
        sum((p.geometry for p in parts), ()),
        np.concatenate([p.theta_h for p in parts]), np.concatenate([p.theta_d for p in parts]),
        np.concatenate([p.rgb for p in parts]), sum((p.where for p in parts), ()), dict(parts[0].metadata),
    )
