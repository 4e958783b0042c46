"""gamut.validate on a small subset of the real data: files, correlations, CLI errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import pearsonr, spearmanr

from gamut.validate import main, run_validation


@pytest.fixture(scope="module")
def small_run(data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("validation")
    res = run_validation(data_dir, out, max_materials=4, max_maps=2, size=16, env_width=64, log=lambda *_: None)
    return res, out


def test_outputs_written(small_run):
    res, out = small_run
    md = out / "validation.md"
    png = out / "figures" / "validation-scatter.png"
    assert md.is_file() and png.is_file()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size < 300_000
    text = md.read_text()
    assert "## Pearson correlation" in text and "## Spearman correlation" in text
    for name in res.metrics:
        assert name.removeprefix("env:") in text


def test_correlations(small_run):
    res, _ = small_run
    assert len(res.materials) == 4 and res.pairs.shape == (6, 2)
    assert len(res.environments) == 2
    assert res.distances.shape == (len(res.metrics), 6)
    assert np.all(res.distances > 0)
    np.testing.assert_allclose(np.diag(res.pearson), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.diag(res.spearman), 1.0, rtol=1e-12)
    np.testing.assert_allclose(res.pearson, res.pearson.T, rtol=1e-12)
    # against scipy for one pair of metrics
    k, e = res.metrics.index("1/f"), res.metrics.index(res.environments[0])
    assert res.pearson[k, e] == pytest.approx(pearsonr(res.distances[k], res.distances[e])[0], rel=1e-10)
    assert res.spearman[k, e] == pytest.approx(spearmanr(res.distances[k], res.distances[e])[0], rel=1e-10)


def test_distances_are_the_metrics(small_run, merl_dir):
    from gamut.merl import read_merl_slice
    from gamut.metric import OneOverFMetric

    res, _ = small_run
    rho = np.stack([read_merl_slice(merl_dir / f"{n}.slice") for n in res.materials])
    i, j = res.pairs.T
    k = res.metrics.index("1/f")
    np.testing.assert_allclose(res.distances[k], OneOverFMetric().distance(rho[i], rho[j]), rtol=1e-10)


def test_cli_missing_data_is_a_clear_error(tmp_path, capsys):
    assert main(["--data", str(tmp_path / "absent"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "merl/" in err and "absent" in err
