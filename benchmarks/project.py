"""Projection onto the 57-ink reference gamut: single-solve latency, batch throughput, objective gap.

Rows (1/f metric, 90 samples, ``alps-reference`` ink set):

- ``single casadi``: median wall time of one IPOPT projection (CasADi), over MERL materials;
- ``throughput casadi-loop`` / ``throughput batched``: projections per second on random
  targets (MERL curves times random per-channel gains and a random diffuse offset);
- ``gap vs SLSQP``: relative objective gap ``D_ours / D_best - 1`` against the best of
  several SciPy SLSQP starts (finite differences, objective written independently in numpy);
  max and median over the materials (a negative gap: ours is lower);
- ``gap batched vs casadi``: the two solvers against each other on every material.

MERL slices are read from ``$PRINTERD_DATA/merl`` or ``../shared/data/merl`` beside the
checkout; without them, targets are perturbed ink curves (stated in the ``targets`` column).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from benchmarks import median_time
from gamut.colour import linear_srgb_to_lab
from gamut.inks import load_inkset
from gamut.metric import OneOverFMetric
from gamut.project import project

__all__ = ["run"]


def _merl_dir() -> Path | None:
    env = os.environ.get("PRINTERD_DATA")
    for base in ([Path(env)] if env else []) + [Path(__file__).resolve().parents[2] / "shared" / "data"]:
        if (base / "merl").is_dir():
            return base / "merl"
    return None


def _targets(inks) -> tuple[list[str], np.ndarray, str]:
    d = _merl_dir()
    if d is None:
        rng = np.random.default_rng(0)
        ys = inks.curves * rng.uniform(0.3, 1.5, (len(inks), 1, 3))
        return list(inks.names), ys, "perturbed inks"
    from gamut.merl import read_merl_slice

    paths = sorted(d.glob("*.slice"))
    return [p.stem for p in paths], np.stack([read_merl_slice(p, 90) for p in paths]), "MERL"


def _random_targets(base: np.ndarray, count: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pick = base[rng.integers(0, len(base), count)]
    gain = np.exp(rng.normal(0.0, 0.4, (count, 1, 3)))
    offset = rng.uniform(0.0, 0.05, (count, 1, 1))
    return pick * gain + offset


def _slsqp_best(metric, inks, y, starts: int = 3, seed: int = 0) -> float:
    images = metric.image(inks.curves)
    target = linear_srgb_to_lab(metric.image(y))
    flat = images.reshape(len(inks), -1).T
    w, p, n = metric.sample_weights, metric.p, len(inks)

    def D(x):
        lab = linear_srgb_to_lab((flat @ x).reshape(-1, 3))
        return float(w @ np.sum((lab - target) ** 2, axis=1) ** (p / 2))

    rng = np.random.default_rng(seed)
    vertex = np.array([D(np.eye(n)[i]) for i in range(n)])
    near = np.full(n, 0.05 / n)
    near[np.argmin(vertex)] += 0.95
    best = np.inf
    for x0 in [np.full(n, 1.0 / n), near] + [rng.dirichlet(np.ones(n)) for _ in range(starts - 2)]:
        scale = D(x0)
        res = minimize(lambda x: D(x) / scale, x0, method="SLSQP", bounds=[(0, 1)] * n,
                       constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1, "jac": lambda x: np.ones(n)}],
                       options={"maxiter": 300, "ftol": 1e-12})
        x = np.clip(res.x, 0, None)
        best = min(best, D(x / x.sum()))
    return best


def run(quick: bool = False) -> list[dict]:
    inks = load_inkset("alps-reference")
    metric = OneOverFMetric()
    names, ys, kind = _targets(inks)
    rows: list[dict] = []
    n_single = 4 if quick else 20
    project(ys[:2], inks, metric, method="batched")  # compile / load the numba cache
    project(ys[0], inks, metric, method="casadi")  # build the IPOPT solver once

    times, cpu = [], []
    for y in ys[:n_single]:
        times.append(median_time(lambda: project(y, inks, metric, method="casadi"), repeats=3, warmup=0))
        c0 = time.process_time()
        project(y, inks, metric, method="casadi")
        cpu.append(time.process_time() - c0)
    rows.append({"row": "single casadi", "targets": f"{kind} x{n_single}", "inks": len(inks), "samples": metric.n_samples,
                 "value": float(np.median(times) * 1e3), "unit": "ms (median wall)"})
    # The machine is shared: CPU time of this process is the less noisy figure.
    rows.append({"row": "single casadi (cpu)", "targets": f"{kind} x{n_single}", "inks": len(inks),
                 "samples": metric.n_samples, "value": float(np.median(cpu) * 1e3), "unit": "ms (median cpu)"})

    n_loop = 20 if quick else 200
    n_batch = 100 if quick else 2000
    loop_targets = _random_targets(ys, n_loop)
    t0 = time.perf_counter()
    project(loop_targets, inks, metric, method="casadi")
    dt = time.perf_counter() - t0
    rows.append({"row": "throughput casadi-loop", "targets": f"random x{n_loop}", "inks": len(inks),
                 "samples": metric.n_samples, "value": n_loop / dt, "unit": "projections/s"})
    batch_targets = _random_targets(ys, n_batch)
    dt = median_time(lambda: project(batch_targets, inks, metric, method="batched"), repeats=3, warmup=0)
    rows.append({"row": "throughput batched", "targets": f"random x{n_batch}", "inks": len(inks),
                 "samples": metric.n_samples, "value": n_batch / dt, "unit": "projections/s"})
    c0 = time.process_time()
    project(batch_targets, inks, metric, method="batched")
    rows.append({"row": "throughput batched (per cpu-s)", "targets": f"random x{n_batch}", "inks": len(inks),
                 "samples": metric.n_samples, "value": n_batch / (time.process_time() - c0),
                 "unit": "projections per cpu-second"})

    n_gap = 1 if quick else 8
    step = max(1, len(ys) // n_gap)
    subset = list(range(0, len(ys), step))[:n_gap]
    rb = project(ys, inks, metric, method="batched")
    rc = project(ys, inks, metric, method="casadi")
    best = {i: _slsqp_best(metric, inks, ys[i]) for i in subset}
    for label, res in (("casadi", rc), ("batched", rb)):
        gaps = [float(res.distance[i]) ** 4 / best[i] - 1.0 for i in subset]
        rows.append({"row": f"gap {label} vs SLSQP max", "targets": f"{kind} x{len(subset)}", "inks": len(inks),
                     "samples": metric.n_samples, "value": max(gaps), "unit": "relative D"})
        rows.append({"row": f"gap {label} vs SLSQP median", "targets": f"{kind} x{len(subset)}", "inks": len(inks),
                     "samples": metric.n_samples, "value": float(np.median(gaps)), "unit": "relative D"})
    rel = rb.distance**4 / rc.distance**4 - 1.0
    rows.append({"row": "gap batched vs casadi max |.|", "targets": f"{kind} x{len(ys)}", "inks": len(inks),
                 "samples": metric.n_samples, "value": float(np.abs(rel).max()), "unit": "relative D"})
    rows.append({"row": "batched not converged", "targets": f"random x{n_batch}", "inks": len(inks),
                 "samples": metric.n_samples,
                 "value": int(np.sum(project(batch_targets, inks, metric, method="batched").status != 0)),
                 "unit": "count"})
    return rows
