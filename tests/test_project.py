"""Projection onto the ink gamut: both solvers against SciPy SLSQP, in-gamut recovery, errors."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import minimize

from gamut.colour import XYZN_D50_FROM_LINEAR_SRGB, linear_srgb_to_lab
from gamut.inks import load_inkset
from gamut.merl import read_merl_slice
from gamut.metric import get_metric
from gamut.project import InkImages, ProjectionError, Projector, project
from gamut.symbolic import weights_objective

MATERIALS = ["chrome", "gold-metallic-paint", "blue-acrylic", "white-fabric", "aluminium"]
SLSQP_MATERIALS = ["chrome", "blue-acrylic"]


@pytest.fixture(scope="module")
def inks():
    return load_inkset("alps-reference")


@pytest.fixture(scope="module")
def one_over_f():
    return get_metric("1/f")


@pytest.fixture(scope="module")
def merl(merl_dir):
    return {name: read_merl_slice(merl_dir / f"{name}.slice", 90) for name in MATERIALS}


def _reference_objective(metric, inks, y):
    """D(x) and its gradient, written here in plain numpy (independent of gamut.project).

    The ink images come from the metric's own ``image`` (linearity), CIELAB from
    :func:`gamut.colour.linear_srgb_to_lab`, the gradient by the chain rule through the CIE f.
    """
    A = np.transpose(metric.image(inks.curves), (1, 2, 0))  # (S, 3, N)
    target_lab = linear_srgb_to_lab(metric.image(y))
    w, p = metric.sample_weights, metric.p
    lab_rows = np.array([[0.0, 116.0, 0.0], [500.0, -500.0, 0.0], [0.0, 200.0, -200.0]])

    def D(x):
        lab = linear_srgb_to_lab(A @ x)
        return float(w @ np.sum((lab - target_lab) ** 2, axis=1) ** (p / 2))

    def grad(x):
        rgb = A @ x  # (S, 3)
        r = linear_srgb_to_lab(rgb) - target_lab
        t = rgb @ XYZN_D50_FROM_LINEAR_SRGB.T
        fprime = np.where(t > (6 / 29) ** 3, np.cbrt(np.maximum(t, 1e-300)) ** -2 / 3, (29 / 6) ** 2 / 3)
        jac = lab_rows[None] * fprime[:, None, :] @ XYZN_D50_FROM_LINEAR_SRGB  # dLab/drgb (S, 3, 3)
        coef = w * p * np.sum(r * r, axis=1) ** (p / 2 - 1)
        u = np.einsum("sa,sab->sb", coef[:, None] * r, jac)
        return np.einsum("sb,sbn->n", u, A)

    return D, grad


def _slsqp_best(metric, inks, y, starts=3, seed=0):
    """Best D over several SLSQP starts (uniform, nearest ink, random) on D / D(start)."""
    D, grad = _reference_objective(metric, inks, y)
    n = len(inks)
    rng = np.random.default_rng(seed)
    vertex = np.array([D(np.eye(n)[i]) for i in range(n)])
    x_near = np.full(n, 0.05 / n)
    x_near[np.argmin(vertex)] += 0.95
    candidates = [np.full(n, 1.0 / n), x_near] + [rng.dirichlet(np.ones(n)) for _ in range(starts - 2)]
    best = np.inf
    for x0 in candidates:
        scale = D(x0)
        res = minimize(lambda x: D(x) / scale, x0, jac=lambda x: grad(x) / scale, method="SLSQP",
                       bounds=[(0, 1)] * n,
                       constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1, "jac": lambda x: np.ones(n)}],
                       options={"maxiter": 500, "ftol": 1e-14})
        x = np.clip(res.x, 0, None)
        best = min(best, D(x / x.sum()))
    return best


def test_reference_gradient_matches_central_differences(inks, one_over_f, merl):
    D, grad = _reference_objective(one_over_f, inks, merl["blue-acrylic"])
    x = np.random.default_rng(5).dirichlet(np.ones(len(inks)))
    h = 1e-7
    fd = np.array([(D(x + h * e) - D(x - h * e)) / (2 * h) for e in np.eye(len(inks))[:10]])
    np.testing.assert_allclose(grad(x)[:10], fd, rtol=1e-5)


@pytest.fixture(scope="module")
def slsqp(inks, one_over_f, merl):
    return {name: _slsqp_best(one_over_f, inks, merl[name]) for name in SLSQP_MATERIALS}


@pytest.mark.parametrize("method", ["casadi", "batched"])
def test_merl_objective_within_0p1_percent_of_slsqp_multistart(inks, one_over_f, merl, slsqp, method):
    for name in SLSQP_MATERIALS:
        y = merl[name]
        r = project(y, inks, one_over_f, method=method)
        assert r.status == 0, name
        ours = float(r.distance) ** 4
        best = slsqp[name]
        assert ours <= best * 1.001, f"{name}: D {ours:.6g} vs SLSQP best {best:.6g}"
        # The reported distance is the metric's own distance of the mixed curve.
        assert float(r.distance) == pytest.approx(float(one_over_f.distance(r.mixed_curves(inks), y)), rel=1e-9)
        w = r.weights
        assert np.all(w >= 0) and w.sum() == pytest.approx(1.0, abs=1e-12)


def test_both_methods_agree_on_a_batch(inks, one_over_f, merl):
    ys = np.stack(list(merl.values()))
    rb = project(ys, inks, one_over_f, method="batched")
    rc = project(ys, inks, one_over_f, method="casadi")
    np.testing.assert_allclose(rb.distance, rc.distance, rtol=2e-4)
    assert rb.weights.shape == (len(ys), len(inks))


def test_in_gamut_targets_are_recovered(inks, one_over_f):
    rng = np.random.default_rng(7)
    for _ in range(3):
        pick = rng.choice(len(inks), size=3, replace=False)
        x = np.zeros(len(inks))
        x[pick] = rng.dirichlet(np.ones(3))
        y = np.tensordot(x, inks.curves, 1)
        for method in ("casadi", "batched"):
            r = project(y, inks, one_over_f, method=method)
            assert float(r.distance) < 0.1, (method, pick)
    # A single ink is its own projection.
    r = project(inks.curves[inks.index("silver+cyan")], inks, one_over_f)
    assert int(np.argmax(r.weights)) == inks.index("silver+cyan") and float(r.distance) < 1e-3


@pytest.mark.parametrize("name", ["point", "theta-h-l2", "cosine"])
def test_baseline_metrics(inks, merl, name):
    metric = get_metric(name)
    y = merl["gold-metallic-paint"]
    rb = project(y, inks, metric, method="batched")
    rc = project(y, inks, metric, method="casadi")
    assert float(rb.distance) ** metric.p == pytest.approx(float(rc.distance) ** metric.p, rel=1e-3)
    assert float(rb.distance) == pytest.approx(float(metric.distance(rb.mixed_curves(inks), y)), rel=1e-9)


def test_cosine_metric_is_a_qp_solved_exactly(inks, merl):
    # RGB metric: D = sum_s w_s |A_s x - t_s|^2 is a convex QP. Independent solution: SLSQP with
    # the exact gradient written here; the optimum is unique in D.
    metric = get_metric("cosine")
    y = merl["blue-acrylic"]
    images = metric.image(inks.curves)  # (N, S, 3)
    t = metric.image(y)
    w = metric.sample_weights
    A = images.transpose(1, 2, 0)  # (S, 3, N)

    def D(x):
        r = A @ x - t
        return float(np.sum(w * np.sum(r * r, axis=1)))

    def grad(x):
        r = A @ x - t
        return 2 * np.einsum("s,sc,scn->n", w, r, A)

    n = len(inks)
    scale = D(np.full(n, 1 / n))
    res = minimize(lambda x: D(x) / scale, np.full(n, 1 / n), jac=lambda x: grad(x) / scale, method="SLSQP",
                   bounds=[(0, 1)] * n, constraints=[{"type": "eq", "fun": lambda x: x.sum() - 1,
                                                      "jac": lambda x: np.ones(n)}],
                   options={"maxiter": 1000, "ftol": 1e-16})
    qp = D(np.clip(res.x, 0, None) / np.clip(res.x, 0, None).sum())
    for method in ("casadi", "batched"):
        ours = float(project(y, inks, metric, method=method).distance) ** 2
        assert ours == pytest.approx(qp, rel=1e-4), method


def test_objective_derivatives_match_casadi_ad(inks, merl):
    # The numpy gradient and exact Hessian behind both solvers against CasADi's automatic
    # differentiation of the symbolic twin.
    small = inks.subset(names=list(inks.names[::6]))
    for name in ("1/f", "cosine"):
        metric = get_metric(name)
        img = InkImages.build(small, metric)
        F = weights_objective(metric, small.curves)
        x = ca.SX.sym("x", len(small))
        t = ca.SX.sym("t", metric.n_samples, 3)
        H, g = ca.hessian(F(x, t), x)
        ad = ca.Function("ad", [x, t], [F(x, t), g, H])
        target = metric.perceptual(merl["gold-metallic-paint"])
        xv = np.random.default_rng(0).dirichlet(np.ones(len(small)))
        Da, ga, ha = (np.array(v) for v in ad(xv, target))
        Da = Da.item()
        for evaluate in (img.evaluate, img.evaluate_numpy):
            D, gn, hn = evaluate(xv, target, 2)
            assert D == pytest.approx(Da, rel=1e-12)
            np.testing.assert_allclose(gn, ga.ravel(), rtol=1e-9, atol=1e-9 * np.abs(ga).max())
            np.testing.assert_allclose(hn, ha, rtol=1e-8, atol=1e-9 * np.abs(ha).max())


def test_batch_shapes_and_subsets(inks, one_over_f):
    no_foil = inks.without("silver", "gold")
    ys = inks.curves[[28, 42, 0, 14, 56, 3]].reshape(2, 3, 90, 3)
    r = project(ys, no_foil, one_over_f)
    assert r.method == "batched"
    assert r.weights.shape == (2, 3, len(no_foil)) and r.distance.shape == (2, 3)
    assert r.names == no_foil.names
    # Foil inks are out of the no-foil gamut; paper (index 0 of ys[1]) is in it.
    assert r.distance[0, 0] > 5 and r.distance[1, 0] < 1e-3


def test_bad_input(inks, one_over_f):
    y = inks.curves[0]
    with pytest.raises(ProjectionError, match=r"rho: expected an array of shape \(\.\.\., n_theta, 3\)"):
        project(y[:, :2], inks, one_over_f)
    bad = y.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ProjectionError, match="rho: 1 non-finite value"):
        project(bad, inks, one_over_f)
    bad[3, 1] = -1.0
    with pytest.raises(ProjectionError, match="rho: 1 negative value"):
        project(bad, inks, one_over_f)
    with pytest.raises(ProjectionError, match="rho: 45 theta_h bins"):
        project(y[::2], inks, one_over_f)
    coarse = load_inkset("alps-reference", n_theta=45)
    with pytest.raises(ProjectionError, match="grid mismatch: ink set 'alps-reference' has 45 theta_h bins, metric '1/f' expects 90"):
        project(y, coarse, one_over_f)
    with pytest.raises(ProjectionError, match="unknown projection method 'magic'"):
        project(y, inks, one_over_f, method="magic")
    with pytest.raises(ProjectionError, match="x0: expected non-negative finite weights"):
        project(y, inks, one_over_f, method="batched", x0=-np.ones(len(inks)))
    with pytest.raises(ProjectionError, match="x0: 3 start"):
        project(np.stack([y] * 5), inks, one_over_f, method="batched", x0=np.full((3, len(inks)), 1.0 / len(inks)))
    assert issubclass(ProjectionError, ValueError)


def test_batched_in_gamut_targets_stop_early(inks, one_over_f):
    # The optimum of an in-gamut target has D = 0; a tolerance relative to D alone is never
    # met there, so every such pixel ran to max_iter. The absolute floor (distance_tol)
    # stops it once the target is reached to an imperceptible distance.
    rng = np.random.default_rng(11)
    x = np.zeros((40, len(inks)))
    for row in x:
        pick = rng.choice(len(inks), size=3, replace=False)
        row[pick] = rng.dirichlet(np.ones(3))
    y = np.tensordot(x, inks.curves, 1)
    r = project(y, inks, one_over_f, method="batched", max_iter=300)
    assert np.all(np.asarray(r.distance) < 1e-6)
    assert np.all(np.asarray(r.status) == 0)
    assert int(np.max(r.iterations)) < 300
    relative_only = project(y, inks, one_over_f, method="batched", distance_tol=0.0, max_iter=300)
    assert np.mean(np.asarray(relative_only.iterations) == 300) > 0.5


def test_one_projector_shared_by_threads_matches_serial(inks, one_over_f, merl):
    # Four threads project the same targets through one Projector, in different orders and at
    # the same time (a barrier lines them up); each must get exactly the serial results. With
    # a shared IPOPT solver the callbacks' memo of the last iterate and the work buffers would
    # be overwritten by the other threads' iterates.
    projector = Projector(inks, one_over_f)
    rng = np.random.default_rng(3)
    x = rng.dirichlet(np.ones(len(inks)), size=4)
    ys = np.concatenate([np.stack(list(merl.values())), np.tensordot(x, inks.curves, 1)])
    serial_c = [projector.casadi(y) for y in ys]
    serial_b = projector.batched(ys)
    n_threads = 4
    barrier = threading.Barrier(n_threads)

    def work(k):
        order = np.roll(np.arange(len(ys)), 2 * k)
        barrier.wait(timeout=60)
        out_c = {int(i): projector.casadi(ys[i]) for i in order}
        out_b = projector.batched(ys[order])
        return order, out_c, out_b

    with ThreadPoolExecutor(n_threads) as pool:
        results = list(pool.map(work, range(n_threads)))
    for order, out_c, out_b in results:
        for i, r in out_c.items():
            np.testing.assert_allclose(r.weights, serial_c[i].weights, rtol=0, atol=1e-13)
            assert float(r.distance) == pytest.approx(float(serial_c[i].distance), rel=1e-12)
            assert int(r.iterations) == int(serial_c[i].iterations)
        np.testing.assert_allclose(out_b.weights, serial_b.weights[order], rtol=0, atol=1e-13)
        np.testing.assert_allclose(out_b.distance, serial_b.distance[order], rtol=1e-12)


def test_metric_by_name_is_resolved_once(inks):
    # A name resolves to one metric per Projector (and per one-call cache entry), so IPOPT is
    # built once, not per call; the default rule is the svBRDF mapping's: 1/f on the ink set's grid.
    projector = Projector(inks, "1/f")
    assert projector.metric.name == "1/f" and projector.metric.n_theta == inks.n_theta
    first = projector._casadi_solver(1e-10, 200)
    projector.casadi(inks.curves[3])
    assert projector._casadi_solver(1e-10, 200) is first
    from gamut.project import _shared_projector

    assert _shared_projector(inks, "1/f") is _shared_projector(inks, "1/f")
    coarse = load_inkset("alps-reference", n_theta=45)
    assert Projector(coarse).metric.n_theta == 45
    assert float(project(coarse.curves[7], coarse).distance) < 1e-3
