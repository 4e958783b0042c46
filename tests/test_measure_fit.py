"""Fitting ink sets to instrument samples, and the loop closed on the virtual instrument.

The loop: perturbed true inks (gamut.measure.truth) -> virtual instrument -> CxF3 / CGATS
file -> reader -> fit -> compared with the true curves by the project's 1/f Delta E.
"""

from __future__ import annotations

import numpy as np
import pytest

from gamut.inks import load_inkset, read_inkset, save_inkset
from gamut.inks.model import REFERENCE_MODEL, composite_curve
from gamut.measure import Samples, read_measurements
from gamut.measure.__main__ import main
from gamut.measure.fit import FitError, fit_composite, fit_inkset, ggx_dv, held_out_error, model_curve
from gamut.measure.geometry import aspecular
from gamut.measure.instrument import INSTRUMENTS, measure_inkset, write_measurement
from gamut.measure.truth import PERTURBATION, perturbed_model, true_inkset
from gamut.metric import resolve_metric
from gamut.reflectance import cook_torrance_ggx, theta_h_edges


@pytest.fixture(scope="module")
def shipped():
    return load_inkset("alps-reference")


@pytest.fixture(scope="module")
def metric():
    return resolve_metric()  # the projection's default: the 1/f metric, p = 4


def _samples(inks, instrument, noise, seed):
    v = measure_inkset(inks, instrument, noise, np.random.default_rng(seed))
    g, k = v.shape[:2]
    th = np.array([aspecular(i, a).half_difference()[0] for i, a in INSTRUMENTS[instrument]])
    comp = tuple(n for _ in range(g) for n in inks.names)
    return Samples("virtual", comp, comp, ("g",) * (g * k), np.repeat(th, k), np.zeros(g * k),
                   v.reshape(-1, 3), tuple(f"virtual: {i}" for i in range(g * k)))


def test_ggx_point_values_average_to_the_bin_means():
    # independent: trapezoid means of the point values over each bin against the library's
    # Gauss-Legendre bin means in the lobe variable
    edges = np.degrees(theta_h_edges(90))
    for r in (0.2, 0.5):
        means = [np.mean(ggx_dv(np.linspace(lo, hi, 2001), r)) for lo, hi in zip(edges[:-1], edges[1:])]
        np.testing.assert_allclose(means, cook_torrance_ggx(0.0, 1.0, r)[:, 0], rtol=2e-3)


def test_model_curve_is_the_layer_model_of_a_foil():
    m = REFERENCE_MODEL
    p = np.r_[m.foil_diffuse["gold"], [1, 1, 1], m.foil_f0["gold"], m.foil_roughness["gold"], 0.0, 0.2]
    np.testing.assert_allclose(model_curve(p), composite_curve(("gold",)), rtol=1e-12)


def test_fit_recovers_a_glossy_composite_from_noise_free_samples():
    truth = composite_curve(("silver", "cyan", "finish"), n_theta=720)
    mids = (np.arange(720) + 0.5) / 8
    th = np.array([aspecular(i, a).half_difference()[0] for i, a in INSTRUMENTS["gonio"]])
    y = np.stack([np.interp(th, mids, truth[:, c]) for c in range(3)], -1)
    f = fit_composite("silver+cyan+finish", th, y, lobes=(True, True))
    assert f.residual < 0.01 and not f.unconstrained
    ref = composite_curve(("silver", "cyan", "finish"))
    assert np.max(np.abs(f.curve - ref) / ref) < 0.03


def test_multi_angle_instrument_cannot_constrain_gloss(shipped):
    s = _samples(shipped.subset(names=["paper", "paper+finish", "silver"]), "ma12", 0.0, 0)
    result = fit_inkset(s, shipped.subset(names=["paper", "paper+finish", "silver"]))
    assert set(result.unconstrained) == {"paper+finish", "silver"}
    assert "closest approach to specular (theta_h 7.5 deg)" in result.unconstrained["silver"]
    assert result.inkset.provenance["fit"]["unconstrained"] == result.unconstrained


def test_refusals(shipped):
    two = shipped.subset(names=["paper", "white"])
    s = _samples(two, "gonio", 0.0, 0)
    with pytest.raises(FitError, match=r"virtual: no samples for 1 composite\(s\) of .*: gold"):
        fit_inkset(s, shipped.subset(names=["paper", "white", "gold"]))
    with pytest.raises(FitError, match=r"virtual: \d+: composite 'white' is not one of the printer's"):
        fit_inkset(s, shipped.subset(names=["paper"]))
    # a repeated reading 40 % off its first
    bad = Samples(s.source, s.patch + s.patch[:1], s.composite + s.composite[:1], s.geometry + s.geometry[:1],
                  np.r_[s.theta_h, s.theta_h[:1]], np.r_[s.theta_d, s.theta_d[:1]],
                  np.r_[s.rgb, s.rgb[:1] * 1.4], s.where + ("again.cxf: Object[9]",))
    with pytest.raises(FitError, match=r"again.cxf: Object\[9\]: composite 'paper' at theta_h 0.00 deg differs by 29 %"):
        fit_inkset(bad, two)
    few = s.of("paper").take([0, 1, 2])
    with pytest.raises(FitError, match=r"composite 'paper': 3 samples cannot constrain 6 parameters"):
        fit_inkset(few, shipped.subset(names=["paper"]))


def test_log_and_cbrt_spaces_on_held_out_angles(shipped):
    # 1 % instrument noise: both spaces predict held-out angles at the noise level
    names = ["paper+cyan", "white+finish", "silver+magenta", "gold+yellow+finish", "paper+black"]
    like = shipped.subset(names=names)
    s = _samples(true_inkset(7, n_theta=720).subset(names=names), "gonio", 0.01, 7)
    for space in ("log", "cbrt"):
        err = np.array(list(held_out_error(s, like, space).values()))
        assert err.mean() < 0.02 and err.max() < 0.03, (space, err)


def test_perturbation_stays_in_range():
    m = perturbed_model(4)
    lo, hi = PERTURBATION["roughness"]
    assert lo * 0.2 <= m.finish_roughness <= hi * 0.2 and m.finish_roughness != 0.2
    assert perturbed_model(4) == m and perturbed_model(5) != m


@pytest.mark.slow
def test_loop_closed_on_the_virtual_instrument(tmp_path, shipped, metric):
    """5 seeds: fitted within 2 Delta E (1/f) of the true inks, the shipped model several off."""
    rows = []
    for seed in range(5):
        fine, true = true_inkset(seed, n_theta=720), true_inkset(seed)
        values = measure_inkset(fine, "gonio", 0.01, np.random.default_rng(seed))
        path = write_measurement(tmp_path / (f"s{seed}.cxf" if seed % 2 == 0 else f"s{seed}.txt"), fine, "gonio",
                                 values, "2026-12-25T15:00:00Z")
        fitted = fit_inkset(read_measurements(path), shipped).inkset
        d_fit = metric.distance(fitted.curves, true.curves)
        d_ship = metric.distance(shipped.curves, true.curves)
        rows.append((seed, d_fit.mean(), d_fit.max(), d_ship.mean(), d_ship.max()))
    print("\nseed  fitted mean  worst  shipped mean  worst")
    for r in rows:
        print("%4d  %11.3f  %5.3f  %12.2f  %5.2f" % r)
    a = np.array(rows)
    assert np.all(a[:, 1] < 2.0) and np.all(a[:, 2] < 2.0)
    assert np.all(a[:, 3] > 4.0)  # the shipped model is measurably off these inks


def test_command_line_measure_and_fit(tmp_path, capsys):
    out = tmp_path / "m.txt"
    assert main(["measure", "--true-seed", "1", "--instrument", "ma12", "--noise", "0", "--out", str(out)]) == 0
    assert main(["fit", str(out), "--out", str(tmp_path / "set.json"), "--chart", "chart-1"]) == 0
    err = capsys.readouterr().err
    assert "paper+finish: not constrained by the data" in err
    inks = read_inkset(tmp_path / "set.json")
    assert inks.provenance["chart"] == "chart-1" and inks.provenance["fit"]["space"] == "log"
    assert inks.provenance["instrument"].startswith("printerd virtual ma12")
    save_inkset(inks, tmp_path / "again.json")
    assert read_inkset(tmp_path / "again.json").provenance == inks.provenance
    (tmp_path / "bad.txt").write_text(out.read_text().replace("45as110", "45as150", 1))
    assert main(["fit", str(tmp_path / "bad.txt"), "--out", str(tmp_path / "x.json")]) == 2
    assert "bad.txt: line" in capsys.readouterr().err
