"""The page pipeline in bands, with the preparation of the next band overlapped.

Error diffusion is sequential (with a serpentine scan not even a wavefront of rows can run in
parallel), but the stages before it are not: while the main thread diffuses band k, a worker
thread resamples and ink-limits band k + 1. The numba kernels release the GIL, so on two
cores the two stages overlap. The output is identical to running the stages one after the
other (the diffusion itself is untouched).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from .diffuse import Diffuser
from .inkstacks import InkStacks, check_inkset
from .limits import InkLimiter
from .separate import separations
from .validate import DEFAULT_TOLERANCE

__all__ = ["HalftoneBand", "stream_halftone"]

_DONE = object()


@dataclass(frozen=True)
class HalftoneBand:
    """One halftoned row band of a page.

    Attributes
    ----------
    row : int
        Page row of the band's first row.
    indices : ndarray (h, W)
        Composite index per dot.
    planes : dict of str to ndarray (h, W) of bool
        Separation of each physical ink, in print order.
    """

    row: int
    indices: np.ndarray
    planes: dict[str, np.ndarray]


def stream_halftone(weight_bands: Iterable[np.ndarray], inkset: InkStacks, *,
                    method: str = "ostromoukhov", limits: Mapping[str, float] | None = None,
                    prefetch: int = 1, tol: float = DEFAULT_TOLERANCE) -> Iterator[HalftoneBand]:
    """Halftone a page given as consecutive weight bands; yield its halftoned bands.

    Parameters
    ----------
    weight_bands : iterable of ndarray (h, W, N)
        Consecutive row bands of composite weights at printer resolution, e.g.
        ``resample_bands(document, shape)``. Pulled from a worker thread.
    inkset : InkStacks
        The ink set of the weights.
    method : str
        Diffusion method (``DIFFUSION_METHODS``).
    limits : mapping of str to float, optional
        Coverage caps per physical ink (``InkLimiter``), applied in the worker thread.
    prefetch : int
        Bands prepared ahead (each costs one band of memory); 0 runs everything in the
        calling thread.
    tol : float
        Tolerance of the weight checks.

    Yields
    ------
    HalftoneBand
        In page order. An error in preparing a band (e.g. a bad weight) is raised here, in
        the caller's thread, when that band is reached.
    """
    check_inkset(inkset)
    n = len(inkset.names)
    limiter = InkLimiter(inkset, limits) if limits else None

    def prepare(band: np.ndarray, row: int) -> np.ndarray:
        return limiter(band, tol=tol, row_offset=row) if limiter is not None else band

    def prepared() -> Iterator[np.ndarray]:
        row = 0
        for band in weight_bands:
            out = prepare(band, row)
            row += np.shape(band)[0]
            yield out

    bands = prepared() if prefetch < 1 else _prefetched(prepared(), prefetch)
    diffuser: Diffuser | None = None
    for band in bands:
        if diffuser is None:
            diffuser = Diffuser(n, np.shape(band)[1], method, tol=tol)
        row = diffuser.row
        indices = diffuser.process(band)
        yield HalftoneBand(row, indices, separations(indices, inkset))


def _prefetched(items: Iterator[np.ndarray], depth: int) -> Iterator[np.ndarray]:
    """Pull ``items`` in a worker thread, ``depth`` ahead; re-raise its errors here."""
    slots: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def offer(item: object) -> bool:
        while not stop.is_set():
            try:
                slots.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False  # the consumer has gone

    def work() -> None:
        try:
            for item in items:
                if not offer(item):
                    return
            offer(_DONE)
        except BaseException as exc:  # handed to the consumer, raised there
            offer(exc)

    worker = threading.Thread(target=work, name="halftone-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = slots.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()
