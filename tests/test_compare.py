"""``python -m gamut.compare``: comparison pictures on one material, into a temporary folder."""

from __future__ import annotations

import csv

import OpenImageIO as oiio

from gamut.compare import main


def test_compare_one_material_with_no_foil_subset(data_dir, merl_dir, envmap_dir, tmp_path):
    out = tmp_path / "pictures"
    rc = main(["--materials", "aluminium", "--metrics", "1/f,point", "--subsets", "all,no-foil",
               "--env", str(envmap_dir / "grace.hdr"), "--data", str(data_dir), "--size", "24", "--out", str(out)])
    assert rc == 0
    for name in ("aluminium.png", "aluminium-no-foil.png"):
        buf = oiio.ImageBuf(str(out / name))
        assert not buf.has_error, buf.geterror()
        spec = buf.spec()
        assert spec.width > 100 and spec.height > 100 and spec.nchannels >= 3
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
    assert rc == 1
    assert "unobtainium: no MERL slice unobtainium.slice" in capsys.readouterr().err
