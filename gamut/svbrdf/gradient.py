"""Gradient-based svBRDF mapping [KSES05]: the coupled problem over pixels and 4-neighbours.

``V`` = every pixel, ``E`` = horizontal and vertical neighbours, objective of
:mod:`gamut.svbrdf.coupled` (docs/math.md, section 5) warm-started from clipping. It keeps spatial
differences, but it spreads the error of a strong out-of-gamut edge over the pixels next to it
(halo), and its size grows with the pixel count (Pereira and Rusinkiewicz 2012 report about an
hour for 30 x 30 in MATLAB; here 64 x 64 takes tens of seconds, see ``benchmarks/svbrdf.py``).

References
----------
.. [KSES05] R. Kimmel, D. Shaked, M. Elad, I. Sobel, "Space-dependent color gamut mapping: a
   variational approach", IEEE TIP 14(6), 2005.
.. [PR12] T. Pereira, S. Rusinkiewicz, EGSR 2012, sections 5 and 6.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .base import MappingContext, SvbrdfMapping
from .clip import map_clip
from .coupled import CoupledProblem, solve_coupled

__all__ = ["map_gradient", "grid_edges", "MAX_PIXELS"]

#: Largest image the gradient method accepts (the NLP has H * W * N variables).
MAX_PIXELS = 128 * 128


def grid_edges(height: int, width: int) -> NDArray[np.int64]:
    """4-neighbourhood edges (E, 2) of a row-major ``height x width`` pixel grid."""
    idx = np.arange(height * width).reshape(height, width)
    horizontal = np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], axis=1)
    vertical = np.stack([idx[:-1].ravel(), idx[1:].ravel()], axis=1)
    return np.concatenate([horizontal, vertical]).astype(np.int64)


def map_gradient(ctx: MappingContext, alpha: float = 64.0, max_iter: int = 200,
                 tol: float = 1e-6) -> SvbrdfMapping:
    """Gradient-preserving mapping (see the module docstring).

    Parameters
    ----------
    ctx : MappingContext
    alpha : float
        Weight of the difference term (mean over edges vs mean over pixels), >= 0.
    max_iter, tol
        IPOPT limits.

    Raises
    ------
    ValueError
        ``alpha < 0``, or more than :data:`MAX_PIXELS` pixels (use ``method="cluster"``).
    """
    src = ctx.source
    if src.n_pixels > MAX_PIXELS:
        raise ValueError(f"gradient method: {src.height} x {src.width} = {src.n_pixels} pixels exceeds "
                         f"{MAX_PIXELS}; use method='cluster' for large svBRDFs")
    clip = map_clip(ctx)  # warm start (and the per-pixel reference)
    x0 = np.asarray(clip.weights, dtype=np.float64).reshape(src.n_pixels, -1)
    with ctx.stage("targets", 0.1, 0.15):
        target = ctx.perceptual_band(0, src.height)
    problem = CoupledProblem(ctx.metric, ctx.ink_linear, target, grid_edges(src.height, src.width), alpha)
    with ctx.stage("optimise", 0.15, 1.0):
        sol = solve_coupled(problem, x0, max_iter=max_iter, tol=tol)
    return SvbrdfMapping(
        weights=sol.weights.reshape(src.height, src.width, -1), method="gradient", inkset=ctx.inkset,
        objective={"alpha": float(alpha), "vertex": sol.vertex_term, "edge": sol.edge_term,
                   "total": sol.objective, "start_vertex": sol.diagnostics["start_vertex_term"],
                   "start_edge": sol.diagnostics["start_edge_term"]},
        timings=dict(ctx.timings), iterations={"ipopt": sol.iterations},
        diagnostics={"status": sol.status, **sol.diagnostics},
    )
