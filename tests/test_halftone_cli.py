"""``python -m halftone``: a weights file to a separation folder, and clear errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

import halftone


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "halftone", *args], capture_output=True, text=True)


def test_weights_file_to_separation_folder(tmp_path):
    from gamut.inks import load_inkset

    inkset = load_inkset("alps-reference")
    n = len(inkset.names)
    weights = np.random.default_rng(0).dirichlet(np.ones(n), size=(6, 5))
    np.save(tmp_path / "w.npy", weights)
    proc = run(str(tmp_path / "w.npy"), str(tmp_path / "job"), "--limit", "white=0.5")
    assert proc.returncode == 0, proc.stderr
    job = halftone.read_separations(tmp_path / "job")
    assert job.shape == (24, 20) and job.print_order == tuple(inkset.physical)
    page = np.concatenate(list(halftone.resample_bands(weights, (24, 20))))
    expected = halftone.separations(
        halftone.diffuse(halftone.apply_ink_limits(page, inkset, {"white": 0.5})), inkset)
    for ink in inkset.physical:
        np.testing.assert_array_equal(job.planes[ink], expected[ink])


def test_errors_are_messages_not_tracebacks(tmp_path):
    np.save(tmp_path / "w.npy", np.full((3, 3, 4), 0.25))
    proc = run(str(tmp_path / "w.npy"), str(tmp_path / "job"))
    assert proc.returncode == 2
    assert "4 inks on its last axis; the ink set has 57" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = run(str(tmp_path / "missing.npy"), str(tmp_path / "job"))
    assert proc.returncode == 2 and "cannot read as .npy" in proc.stderr


def test_non_finite_resolutions_are_messages(tmp_path):
    from gamut.inks import load_inkset

    n = len(load_inkset("alps-reference").names)
    np.save(tmp_path / "w.npy", np.full((3, 3, n), 1.0 / n))
    for option in ("--dpi=inf", "--document-ppi=nan", "--dpi=-inf"):
        proc = run(str(tmp_path / "w.npy"), str(tmp_path / "job"), option)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert proc.stderr.strip().count("\n") == 0, proc.stderr
        assert "must be finite and > 0" in proc.stderr, proc.stderr
