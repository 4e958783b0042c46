"""``python -m gamut.compare``: comparison pictures on one material, into a temporary folder."""

from __future__ import annotations

import csv

import numpy as np
import OpenImageIO as oiio
import pytest

from gamut.compare import compare_material, main
from gamut.envmap import downsample, read_envmap


def test_compare_one_material_with_no_foil_subset(data_dir, merl_dir, envmap_dir, tmp_path):
    # The real map area-downsampled to 16 x 8 (energy kept), written as Radiance HDR for the
    # command to read: building the environment row's operator (sphere pixels x texels) at
    # the command's working width of 128 was nearly all of this test's minute; the distances
    # asserted below do not depend on the map.
    small = downsample(read_envmap(envmap_dir / "grace.hdr"), 16)
    env = tmp_path / "grace.hdr"
    h, w, _ = small.radiance.shape
    output = oiio.ImageOutput.create(str(env))
    assert output.open(str(env), oiio.ImageSpec(w, h, 3, oiio.FLOAT)), oiio.geterror()
    assert output.write_image(np.ascontiguousarray(small.radiance, dtype=np.float32)), output.geterror()
    output.close()
    out = tmp_path / "pictures"
    rc = main(["--materials", "aluminium", "--metrics", "1/f,point", "--subsets", "all,no-foil",
               "--env", str(env), "--data", str(data_dir), "--size", "192", "--out", str(out)])
    assert rc == 0
    for name in ("aluminium.png", "aluminium-no-foil.png"):
        buf = oiio.ImageBuf(str(out / name))
        assert not buf.has_error, buf.geterror()
        spec = buf.spec()
        assert spec.width > 3 * 192 and spec.height > 3 * 192 and spec.nchannels >= 3  # 3 x 3 tiles
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert len(rows) == 2 * 2 * 2  # subsets x projected-with x measured-with
    dist = {(r["subset"], r["projected_with"], r["measured_with"]): float(r["distance"]) for r in rows}
    for subset in ("all", "no-foil"):
        # Each metric's own projection is the best one under that metric.
        assert dist[(subset, "1/f", "1/f")] <= dist[(subset, "point", "1/f")] + 1e-9
        assert dist[(subset, "point", "point")] <= dist[(subset, "1/f", "point")] + 1e-9
        # Removing the foils can only move the best reachable BRDF further away.
        assert dist[("no-foil", "1/f", "1/f")] >= dist[("all", "1/f", "1/f")] - 1e-9


def test_compare_reports_a_missing_material(data_dir, tmp_path, capsys):
    rc = main(["--materials", "unobtainium", "--metrics", "1/f", "--data", str(data_dir), "--out", str(tmp_path)])
    assert rc == 2  # bad input
    assert "unobtainium: no MERL slice unobtainium.slice" in capsys.readouterr().err


def test_compare_material_on_an_ink_set_of_45_bins():
    # the metrics follow the ink set's grid (they were built on 90 bins: "grid mismatch")
    from gamut.inks import load_inkset
    from gamut.reflectance import ward

    inks = load_inkset("alps-reference", n_theta=45)
    rho = ward(0.05, 0.4, 0.08, n_theta=45)
    tiles, rows, cols, dist, _ = compare_material(rho, inks, ("1/f", "point"), None, size=16)
    assert len(tiles) == 2 and len(tiles[0]) == 3 and tiles[0][0].shape == (16, 16)
    assert tiles[0][0].image.shape == (16, 16, 3) and tiles[0][1].caption.startswith("\u0394E 1/f")
    # each metric's own projection is the nearest under that metric
    assert dist["1/f"]["1/f"] <= dist["point"]["1/f"] + 1e-6
    assert dist["point"]["point"] <= dist["1/f"]["point"] + 1e-6


def test_compare_out_that_is_a_file_is_an_error_not_a_traceback(data_dir, merl_dir, tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("")
    rc = main(["--materials", "aluminium", "--metrics", "1/f", "--data", str(data_dir), "--size", "192",
               "--out", str(taken)])
    assert rc == 1  # the environment: the output folder cannot be made
    err = capsys.readouterr().err
    assert err.startswith("python -m gamut.compare: ") and "taken" in err and err.count("\n") == 1


def test_compare_refuses_tiles_below_the_proof_sheet_minimum(data_dir, tmp_path, capsys):
    rc = main(["--materials", "aluminium", "--data", str(data_dir), "--size", "24", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m gamut.compare: --size 24") and err.count("\n") == 1


def test_compare_captions_each_row_with_its_own_lights_distance():
    # a small synthetic map: the environment row's caption is that map's metric, not the 1/f one
    from gamut.envmap import EnvMap
    from gamut.inks import load_inkset
    from gamut.metric import EnvironmentMetric, get_metric
    from gamut.reflectance import ward

    inks = load_inkset("alps-reference")
    rng = np.random.default_rng(1)
    env = EnvMap(rng.uniform(0.05, 2.0, (16, 32, 3)), "speckle")
    rho = ward(0.05, 0.6, 0.05)
    tiles, rows, cols, _, under = compare_material(rho, inks, ("1/f", "point"), env, size=192)
    assert rows[-1] == "speckle" and set(under) == set(rows)
    mapped = {name: np.tensordot(project_weights, inks.curves, axes=1)
              for name, project_weights in ((n, _weights(rho, inks, n)) for n in ("1/f", "point"))}
    metrics = [get_metric("1/f"), get_metric("point"), EnvironmentMetric(env, env_width=128)]
    for r, (label, metric) in enumerate(zip(rows, metrics)):
        for j, name in enumerate(("1/f", "point"), start=1):
            expect = float(metric.distance(mapped[name], rho))
            assert under[label][name] == pytest.approx(expect, rel=1e-6)
            assert tiles[r][j].caption.endswith(f"{expect:.2f}")


def _weights(rho, inks, metric):
    from gamut.project import project

    return project(rho, inks, metric, method="batched").weights


#: The MERL metals of the figure-5 crossover: the 1/f projection nearer under the 1/f metric and
#: Uffizi, the point-light projection nearer under the point light and Grace (the paper's
#: figure 5). Chrome and ss440 (mirror-like) reverse both maps' order (docs/projection.md).
FIGURE5_METALS = ("blue-metallic-paint", "gold-metallic-paint", "gold-metallic-paint3", "green-metallic-paint2",
                  "red-metallic-paint", "silver-metallic-paint2", "alum-bronze", "aluminium", "two-layer-gold",
                  "hematite")


@pytest.mark.slow
def test_figure5_crossover_on_the_merl_metals(merl_dir, envmap_dir):
    from gamut.inks import load_inkset
    from gamut.merl import read_merl_slice
    from gamut.metric import EnvironmentMetric, get_metric

    inks = load_inkset("alps-reference")
    one_over_f, point = get_metric("1/f"), get_metric("point")
    env = {n: EnvironmentMetric(read_envmap(envmap_dir / f"{n}.hdr"), env_width=128) for n in ("uffizi", "grace")}
    for material in FIGURE5_METALS:
        rho = read_merl_slice(merl_dir / f"{material}.slice")
        by_f, by_point = (np.tensordot(_weights(rho, inks, m), inks.curves, axes=1) for m in (one_over_f, point))
        lights = {"1/f": one_over_f, "uffizi": env["uffizi"], "point": point, "grace": env["grace"]}
        seen = {name: "1/f" if m.distance(by_f, rho) < m.distance(by_point, rho) else "point"
                for name, m in lights.items()}
        assert seen == {"1/f": "1/f", "uffizi": "1/f", "point": "point", "grace": "point"}, (material, seen)
