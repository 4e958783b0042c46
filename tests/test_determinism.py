"""One document, one ink set, one set of settings: the same dots wherever and however it is
prepared. The daemon's worker processes, a Dask worker, ``printerctl proof`` and a job
prepared again after ``kill -9`` of the daemon, at 1, 2 and 4 threads (numba's and BLAS's),
with a busy process on every core beside them, all make the separations the pipeline
makes in this process, plane for plane, bit for bit (:mod:`gamut.threads` says why the
thread count could change them).

A small page (the card at 10 ppi, the cluster mapping: its weights were the ones that
came out different) keeps each preparation to seconds.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import halftone
from gamut.document import save
from gamut.document.examples import card
from printerd import pipeline
from printerd.testing import DaemonProcess, printer_table, wait_until
from sim.testing import SimProcess

DPI = 100
MAPPING = pipeline.MapSettings(method="cluster", n_clusters=4, seed=0)
CONFIG = '[mapping]\nmethod = "cluster"\nclusters = 4\nseed = 0\n'
TERMINAL = ("completed", "aborted", "canceled")


def threads(n: int) -> dict[str, str]:
    """The environment of a process that computes on ``n`` threads."""
    return {"NUMBA_NUM_THREADS": str(n), "OPENBLAS_NUM_THREADS": str(n), "OMP_NUM_THREADS": str(n)}


@pytest.fixture(scope="module")
def cpu_hog():
    """A busy process on every core while the module's tests run (niced: it takes every
    cycle the tests leave and preempts them, without making them wait for it)."""
    hogs = [subprocess.Popen(["nice", "-n", "10", sys.executable, "-c", "while True: pass"])
            for _ in range(os.cpu_count() or 1)]
    yield
    for hog in hogs:
        hog.kill()
        hog.wait()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The document and its separations made by the pipeline in this process."""
    folder = tmp_path_factory.mktemp("determinism")
    document = folder / "card.svbrdf"
    save(card(ppi=10.0), document)
    mapped = pipeline.map_document(document, "alps-reference", MAPPING)
    expected = pipeline.halftone_to_folder(mapped, "alps-reference", folder / "expected", dpi=DPI)
    return document, halftone.read_separations(expected)


def assert_same(folder: Path, expected, what: str) -> None:
    got = halftone.read_separations(folder)
    assert got.shape == expected.shape and got.print_order == expected.print_order, what
    for ink in expected.print_order:
        differ = int(np.count_nonzero(got.planes[ink] != expected.planes[ink]))
        assert differ == 0, f"{what}: {ink}, {differ} of {got.planes[ink].size} dots differ"


@pytest.mark.slow
def test_printerctl_proof_at_1_2_and_4_threads_makes_the_pipelines_dots(tmp_path, cpu_hog, reference):
    document, expected = reference
    runs = {}
    for n in (1, 2, 4):  # side by side: one more load on the others
        env = {**os.environ, **threads(n), "PYTHONPATH": os.pathsep.join(sys.path)}
        runs[n] = subprocess.Popen([sys.executable, "-m", "printerd.cli", "proof", str(document), "--out",
                                    str(tmp_path / f"proof-{n}"), "--inkset", "alps-reference", "--dpi", str(DPI),
                                    "--method", "cluster", "--clusters", "4", "--seed", "0", "--proof-width", "32"],
                                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for n, proc in runs.items():
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    for n in runs:
        assert_same(tmp_path / f"proof-{n}" / "separations", expected, f"printerctl proof at {n} threads")


def _printing(client, job_id: int):
    job = client.job(job_id)
    assert job["state"] not in TERMINAL, job
    return job if job["stage"] == "printing" else None


@pytest.mark.slow
def test_the_daemons_workers_and_a_job_prepared_again_after_kill_9_make_the_pipelines_dots(tmp_path, cpu_hog,
                                                                                           reference):
    """Prepared at 4 threads, its printing begun, the daemon killed; prepared again at 1
    thread by the next start, and the device continues the sheet from where it was: one
    recording, the pipeline's dots (a difference would be a seam in the sheet)."""
    document, expected = reference
    record = tmp_path / "printed"
    link = tmp_path / "printer-tty"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link),
                    "--row-time", "0.004"):
        daemon = DaemonProcess(tmp_path / "d", extra=CONFIG, printers=printer_table("p", str(link), dpi=DPI),
                               verbose=True, env=threads(4)).start()
        try:
            client = daemon.client()
            job = client.submit(document.read_bytes(), title="card")
            # killed as the first pass goes out: the rest of the sheet is what the next
            # start prepares again
            wait_until(lambda: _printing(client, job["id"]), timeout=300, every=0.01, message="the job printing")
            daemon.kill()
            daemon.env = threads(1)
            daemon.start(connected=False)
            final = daemon.client().wait(job["id"])
        finally:
            daemon.stop()
    assert final["state"] == "completed", (final, daemon.log_text()[-3000:])
    assert sorted(p.name for p in record.iterdir()) == [f"job-{final['printed_job_id']}"]
    assert_same(record / f"job-{final['printed_job_id']}", expected, "the daemon, 4 threads then 1 after kill -9")


@pytest.mark.slow
def test_a_dask_worker_makes_the_pipelines_dots(tmp_path, cpu_hog, reference):
    """The cluster mapping's band tasks on a Dask worker process at 2 threads."""
    dask = pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    document, expected = reference
    record = tmp_path / "printed"
    environ = dict(os.environ)
    try:
        with dask.config.set({"distributed.nanny.pre-spawn-environ": threads(2)}):
            cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, host="127.0.0.1",
                                               protocol="tcp", dashboard_address=None)
    finally:
        # the nanny sets its workers' environment in this process too (os.environ.update):
        # the daemons of later tests must not inherit it
        os.environ.clear()
        os.environ.update(environ)
    with cluster:
        with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI)) as sim:
            workers = f'[workers]\ndask = "{cluster.scheduler_address}"\n'
            with DaemonProcess(tmp_path / "d", extra=CONFIG + workers, printers=printer_table("p", sim.path, dpi=DPI),
                               verbose=True) as daemon:
                client = daemon.client()
                job = client.submit(document.read_bytes(), title="card")
                final = client.wait(job["id"])
                assert final["state"] == "completed", (final, daemon.log_text()[-3000:])
                ran = daemon.client().status()["executor"]
    assert "dask" in str(ran).lower(), ran
    assert_same(record / f"job-{final['printed_job_id']}", expected, "a Dask worker at 2 threads")
