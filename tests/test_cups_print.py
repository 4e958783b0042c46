"""Printing through a real cupsd into a real printerd daemon and its simulated printers.

One private cupsd (tests/cupsd.py) with the backend installed by ``printerd cups install``,
one ``printerd serve`` with four simulated printers over ptys (``sim``; ``slow``, whose head
takes a while, for cancelling mid-print; ``tray`` and ``tray2``, whose paper runs out in
the second pass until the operator reloads it), one CUPS queue per printer. cupsd runs the
backend as ``lp``; the daemon's socket lets ``lp`` in by its group, as an installation does.
"""

from __future__ import annotations

import os
import pwd
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from tests.cupsd import Cupsd, CupsdUnavailable, PrinterdDaemon, cupsd_missing_reason, python_for

REPO = Path(__file__).resolve().parent.parent
MIME_TYPE = "application/vnd.printerd.svbrdf+zip"
LP_UID = pwd.getpwnam("lp").pw_uid if cupsd_missing_reason() is None else -1
PAPER_OUT = ["--fault", "paper-out@pass=2", "--fault", "reload=never"]

pytestmark = pytest.mark.skipif(cupsd_missing_reason() is not None, reason=str(cupsd_missing_reason()))


@pytest.fixture(scope="module")
def folder():
    d = Path(tempfile.mkdtemp(prefix="printerd-cupsprint-"))
    d.chmod(0o755)
    yield d
    if not os.environ.get("PRINTERD_KEEP_CUPSD"):
        subprocess.run(["rm", "-rf", str(d)])


@pytest.fixture(scope="module")
def documents(folder) -> dict[str, Path]:
    from gamut.document import Page, save
    from gamut.document.build import basis_document
    from gamut.document.examples import card

    docs = folder / "docs"
    docs.mkdir(mode=0o755)
    save(card(ppi=8.0), docs / "card.svbrdf")
    # A small page: two materials, 12 x 12 pixels (75 x 75 dots at 150 dpi), for many jobs.
    weights = np.zeros((12, 12, 2), dtype=np.uint8)
    weights[:, :6, 0] = weights[:, 6:, 1] = 255
    save(basis_document(Page.from_pixels(12, 12, 24.0), {
        "paper": ("lambert", {"albedo": [0.86, 0.85, 0.82]}),
        "gold_foil": ("gltf", {"base_color": [1.0, 0.766, 0.336], "metallic": 1.0, "roughness": 0.18}),
    }, weights), docs / "tiny.svbrdf")
    with zipfile.ZipFile(docs / "bad.svbrdf", "w") as z:  # typed as ours: manifest first
        z.writestr("manifest.json", '{"format": "printerd-svbrdf", "version": 7}')
    for p in docs.iterdir():
        p.chmod(0o644)
    return {p.name: p for p in docs.iterdir()}


@pytest.fixture(scope="module")
def daemon(folder, documents):
    # sim's tray holds more than the 100 sheets a simulator has by default: the module prints
    # more pages than that on it.
    with PrinterdDaemon(folder / "daemon", {"sim": ["--sheets", "100000"], "slow": ["--row-time", "0.003"],
                                            "tray": PAPER_OUT, "tray2": PAPER_OUT}) as d:
        warm_up(d, documents)
        yield d


def warm_up(daemon: PrinterdDaemon, documents: dict[str, Path]) -> None:
    """One job straight to the daemon, so that its workers have compiled their numba
    kernels (minutes on a loaded machine without a cache) before CUPS's timeouts matter."""
    client = daemon.client()
    job = client.submit(documents["card.svbrdf"].read_bytes(), printer="sim", title="warm-up", origin="test-warm-up")
    wait_for("the warm-up job", lambda: client.job(job["id"])["state"] in ("completed", "aborted", "canceled"),
             timeout=600, interval=0.5)
    assert client.job(job["id"])["state"] == "completed", client.job(job["id"])


@pytest.fixture(scope="module")
def cupsd(daemon):
    try:
        c = Cupsd().start()
    except CupsdUnavailable as exc:
        pytest.skip(str(exc))
    try:
        for printer in ("sim", "slow", "tray"):
            r = printerd_cmd(c, "cups", "install", "--printer", printer, "--serverbin", str(c.serverbin),
                             "--serverroot", str(c.serverroot), "--python", python_for("lp"),
                             "--socket", str(daemon.socket))
            assert r.returncode == 0, r.stderr
        r = printerd_cmd(c, "cups", "install", "--printer", "tray2", "--operator-timeout", "2",
                         "--serverbin", str(c.serverbin), "--serverroot", str(c.serverroot),
                         "--python", python_for("lp"), "--socket", str(daemon.socket))
        assert r.returncode == 0, r.stderr
        c.restart()  # load the MIME files
        yield c
    finally:
        c.stop()


def printerd_cmd(cupsd: Cupsd, *args: str) -> subprocess.CompletedProcess:
    env = dict(cupsd.env, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "printerd", *args], env=env, capture_output=True, text=True,
                          timeout=120, cwd=REPO)


def lp(cupsd: Cupsd, queue: str, path: Path, *options: str) -> int:
    """``lp -d queue path``; the CUPS job id."""
    out = cupsd.run("lp", "-d", queue, *options, str(path)).stdout
    assert out.startswith(f"request id is {queue}-"), out
    return int(out.split()[3].rsplit("-", 1)[1])


def daemon_jobs_for(daemon: PrinterdDaemon, cups_job: int) -> list[dict]:
    return [j for j in daemon.client().jobs(all=True) if j.get("origin") == f"cups:{cups_job}"]


def wait_for(what, predicate, timeout: float = 120.0, interval: float = 0.05, state=None):
    """Poll ``predicate`` until true; on timeout, fail saying ``what`` and ``state()``."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}"
                                 + (f"; {state()}" if state is not None else ""))
        time.sleep(interval)


def proof_planes(daemon: PrinterdDaemon, printer: str, document: Path, tmp: Path) -> dict[str, np.ndarray]:
    """What ``printerctl proof`` computes for ``document`` with ``printer``'s settings from the
    daemon's config: its separation folder, the dots a printer is sent."""
    import halftone

    r = subprocess.run([sys.executable, "-m", "printerd.cli", "proof", str(document), "--out", str(tmp / "proof"),
                        "--config", str(daemon.config), "--printer", printer],
                       capture_output=True, text=True, timeout=600, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert r.returncode == 0, r.stderr
    job = halftone.read_separations(tmp / "proof" / "separations")
    return {ink: job.planes[ink] for ink in job.print_order}


def printed_planes(daemon: PrinterdDaemon, printer: str, job: dict) -> dict[str, np.ndarray]:
    import halftone

    printed = halftone.read_separations(daemon.record(printer) / f"job-{job['printed_job_id']}")
    return {ink: printed.planes[ink] for ink in printed.print_order}


def recordings(daemon: PrinterdDaemon, printer: str) -> set[str]:
    folder = daemon.record(printer)
    return {p.name for p in folder.iterdir() if p.name.startswith("job-")} if folder.exists() else set()


# -- the tests -------------------------------------------------------------------------------

def test_lpinfo_lists_the_daemons_printers(cupsd):
    out = cupsd.run("lpinfo", "-v").stdout.split("\n")
    assert sorted(line for line in out if "printerd:" in line) == [
        "direct printerd:/sim", "direct printerd:/slow", "direct printerd:/tray", "direct printerd:/tray2"]
    detail = cupsd.run("lpinfo", "-l", "-v").stdout
    assert "make-and-model = printerd-sim" in detail and "info = printerd tray2" in detail


def test_lp_prints_bit_exact_and_lpstat_lists_the_completed_job(cupsd, daemon, documents, tmp_path):
    before = recordings(daemon, "sim")
    job_id = lp(cupsd, "sim", documents["card.svbrdf"], "-U", "alice")
    attrs = cupsd.wait_job(job_id, ["completed", "aborted", "canceled"], timeout=120)
    assert attrs["job-state"] == "completed", (attrs, cupsd.log_tail())
    assert attrs["document-format-detected"] == MIME_TYPE
    (job,) = daemon_jobs_for(daemon, job_id)
    assert job["state"] == "completed" and job["title"] == "card.svbrdf" and job["printer"] == "sim"
    # The backend ran as lp (the daemon read it from the socket), and the daemon believed the
    # CUPS user it passed.
    assert (job["owner_uid"], job["owner"], job["requesting_user"]) == (LP_UID, "lp", "alice")
    assert recordings(daemon, "sim") - before == {f"job-{job['printed_job_id']}"}
    expected = proof_planes(daemon, "sim", documents["card.svbrdf"], tmp_path)
    printed = printed_planes(daemon, "sim", job)
    assert list(printed) == list(expected)
    for ink in expected:
        assert printed[ink].shape == expected[ink].shape and np.array_equal(printed[ink], expected[ink]), ink
    assert any(expected[ink].any() for ink in expected)  # not a blank page compared with a blank page
    completed = cupsd.run("lpstat", "-W", "completed", "-o", "sim").stdout
    assert f"sim-{job_id} " in completed
    assert f"sim-{job_id} " not in cupsd.run("lpstat", "-o", "sim").stdout
    # What the backend told cupsd on the way: stage and progress, the inks, the page.
    log = [line for line in cupsd.error_log().splitlines() if f"[Job {job_id}]" in line]
    assert any("printerd job" in line and "printing" in line for line in log)
    assert any("ATTR: marker-levels=" in line and "marker-names=silver,gold,white,cyan,magenta,yellow,black,finish"
               in line for line in log)
    assert any("PAGE: 1 1" in line for line in log)
    markers = cupsd.ipp("/printers/sim", "Get-Printer-Attributes", ["marker-names", "marker-levels"])
    assert markers["marker-names"] == "silver,gold,white,cyan,magenta,yellow,black,finish"


def test_the_daemon_believes_a_user_name_only_from_lp_or_root(daemon, documents):
    """The same request the backend makes, from another uid that may use the socket.

    The client comes from the backend's own archive (what ``cups install`` writes), which
    nobody can read wherever this checkout is."""
    from printerd.cups.install import backend_script

    folder = Path(tempfile.mkdtemp(prefix="printerd-client-"))
    folder.chmod(0o755)
    archive = folder / "printerd-backend.pyz"
    archive.write_bytes(backend_script(python_for("nobody"), None))
    archive.chmod(0o644)
    code = ("import sys; from printerd.client import Client, ApiError\n"
            "c = Client(sys.argv[1])\n"
            "try:\n    c.submit(open(sys.argv[2], 'rb').read(), printer='sim', user='alice', origin='cups:999999')\n"
            "except ApiError as e:\n    print(e.status, e.code)\n")
    try:
        r = subprocess.run([python_for("nobody"), "-I", "-c", f"import sys; sys.path.insert(0, {str(archive)!r})\n" + code,
                            str(daemon.socket), str(documents["card.svbrdf"])], user="nobody", group="lp",
                           extra_groups=[], capture_output=True, text=True, timeout=60, cwd="/")
    finally:
        archive.unlink()
        folder.rmdir()
    assert r.stdout.strip() == "403 forbidden", r.stderr
    assert not [j for j in daemon.client().jobs(all=True) if j.get("origin") == "cups:999999"]


def test_cancel_in_cups_cancels_the_daemon_job_and_the_next_job_prints(cupsd, daemon, documents):
    job_id = lp(cupsd, "slow", documents["card.svbrdf"])
    job = wait_for("the daemon job to print",
                   lambda: next((j for j in daemon_jobs_for(daemon, job_id) if j.get("stage") == "printing"), None))
    cupsd.run("cancel", f"slow-{job_id}")
    assert cupsd.wait_job(job_id, ["canceled", "completed", "aborted"])["job-state"] == "canceled"
    wait_for("the daemon job to be canceled", lambda: daemon.client().job(job["id"])["state"] == "canceled")
    wait_for("the printer to be idle", lambda: daemon.client().printer("slow")["state"] == "idle")
    assert f"canceled printerd job {job['id']}" in cupsd.error_log()
    next_id = lp(cupsd, "slow", documents["card.svbrdf"])
    assert cupsd.wait_job(next_id, ["completed", "aborted", "canceled"], timeout=120)["job-state"] == "completed"
    (done,) = daemon_jobs_for(daemon, next_id)
    assert done["state"] == "completed"


def test_daemon_down_the_backend_retries_and_the_job_completes_when_it_is_back(cupsd, daemon, documents):
    daemon.stop()
    try:
        job_id = lp(cupsd, "sim", documents["card.svbrdf"])
        wait_for("the backend's retry", lambda: f"[Job {job_id}] Backend returned status 6 (retry job later)"
                 in cupsd.error_log())
        state = cupsd.job_state(job_id)["job-state"]
        assert state in ("pending", "pending-held", "processing"), state  # kept, not aborted
    finally:
        daemon.start()
    # A new daemon starts new worker processes (which load their compiled kernels again).
    assert cupsd.wait_job(job_id, ["completed", "aborted", "canceled"], timeout=300)["job-state"] == "completed"
    (job,) = daemon_jobs_for(daemon, job_id)  # submitted once, once the daemon was back
    assert job["state"] == "completed"


def _reasons(cupsd: Cupsd, queue: str) -> str:
    """The ``Alerts:`` line of ``lpstat -l -p QUEUE`` (the printer-state-reasons), or ''."""
    out = cupsd.run("lpstat", "-l", "-p", queue).stdout  # -l first: lpstat applies options in order
    return next((line.strip() for line in out.splitlines() if line.strip().startswith("Alerts:")), "")


def test_paper_out_shows_in_lpstat_and_the_job_completes_after_printerctl_resume(cupsd, daemon, documents):
    before = recordings(daemon, "tray")
    job_id = lp(cupsd, "tray", documents["card.svbrdf"])
    shown = wait_for("media-empty in lpstat -l -p tray", lambda: "media-empty" in _reasons(cupsd, "tray") and
                     _reasons(cupsd, "tray"),
                     state=lambda: (cupsd.job_state(job_id), daemon_jobs_for(daemon, job_id),
                                    daemon.client().printer("tray")))
    assert "media-empty-error" in shown.split()
    (job,) = daemon_jobs_for(daemon, job_id)
    assert job["state"] == "processing-stopped"
    time.sleep(0.5)  # it lasts: still shown, the CUPS job still processing
    assert "media-empty" in _reasons(cupsd, "tray")
    assert cupsd.job_state(job_id)["job-state"] == "processing"
    os.kill(daemon.sim_pid("tray"), signal.SIGUSR1)  # the operator reloads the paper
    wait_for("the daemon to see the paper", lambda: "media-empty" not in daemon.client().printer("tray")["state_reasons"],
             state=lambda: daemon.client().printer("tray"))
    r = subprocess.run([sys.executable, "-m", "printerd.cli", "resume", "tray"], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO), PRINTERD_SOCKET=str(daemon.socket)), timeout=60)
    assert r.returncode == 0, r.stderr
    assert cupsd.wait_job(job_id, ["completed", "aborted", "canceled"], timeout=120)["job-state"] == "completed"
    assert "media-empty" not in _reasons(cupsd, "tray")
    (job,) = daemon_jobs_for(daemon, job_id)
    assert recordings(daemon, "tray") - before == {f"job-{job['printed_job_id']}"}


def test_an_operator_condition_that_lasts_stops_the_queue_and_enabling_it_does_not_reprint(cupsd, daemon, documents):
    # tray2's queue has operator-timeout=2: the backend gives the job back with STOP.
    before = recordings(daemon, "tray2")
    job_id = lp(cupsd, "tray2", documents["card.svbrdf"])
    wait_for("the backend's stop", lambda: f"[Job {job_id}] Backend returned status 4" in cupsd.error_log(), timeout=90)
    attrs = cupsd.ipp("/printers/tray2", "Get-Printer-Attributes", ["printer-state"])
    assert attrs["printer-state"] == "stopped"
    assert cupsd.job_state(job_id)["job-state"] in ("pending", "pending-held")
    (job,) = daemon_jobs_for(daemon, job_id)
    assert job["state"] == "processing-stopped"  # the daemon still holds the job
    os.kill(daemon.sim_pid("tray2"), signal.SIGUSR1)
    wait_for("the daemon to see the paper", lambda: "media-empty" not in daemon.client().printer("tray2")["state_reasons"])
    daemon.client().resume("tray2")
    wait_for("the daemon job to complete", lambda: daemon.client().job(job["id"])["state"] == "completed")
    cupsd.run("cupsenable", "tray2")
    assert cupsd.wait_job(job_id, ["completed", "aborted", "canceled"], timeout=60)["job-state"] == "completed"
    assert [j["id"] for j in daemon_jobs_for(daemon, job_id)] == [job["id"]]  # followed again, not resubmitted
    assert len(recordings(daemon, "tray2") - before) == 1


def test_a_bad_document_aborts_its_cups_job_with_the_reason_and_the_queue_goes_on(cupsd, daemon, documents):
    job_id = lp(cupsd, "sim", documents["bad.svbrdf"])
    attrs = cupsd.wait_job(job_id, ["completed", "aborted", "canceled"])
    assert attrs["job-state"] == "aborted"
    assert attrs["document-format-detected"] == MIME_TYPE
    (job,) = daemon_jobs_for(daemon, job_id)
    assert job["state"] == "aborted" and job["message"]
    # cupsd's log escapes quotes
    errors = [line.replace("\\'", "'") for line in cupsd.error_log().splitlines()
              if line.startswith("E ") and f"[Job {job_id}]" in line]
    assert any(f"printerd job {job['id']} aborted: {job['message']}" in line for line in errors), errors
    assert "manifest" in job["message"]  # the validator's reason, naming what is wrong
    printer = cupsd.ipp("/printers/sim", "Get-Printer-Attributes", ["printer-state", "printer-is-accepting-jobs"])
    assert printer == {"printer-state": "idle", "printer-is-accepting-jobs": "true"}
    next_id = lp(cupsd, "sim", documents["card.svbrdf"])
    assert cupsd.wait_job(next_id, ["completed", "aborted", "canceled"])["job-state"] == "completed"


@pytest.mark.slow
def test_fifty_through_lp_and_fifty_direct_at_once_all_complete_once(cupsd, daemon, documents):
    before = recordings(daemon, "sim")
    client = daemon.client()
    tiny = documents["tiny.svbrdf"]
    data = tiny.read_bytes()
    known = {j["id"] for j in client.jobs(all=True)}
    with ThreadPoolExecutor(16) as pool:
        cups_ids = pool.map(lambda i: lp(cupsd, "sim", tiny, "-t", f"lp-{i}"), range(50))
        direct = pool.map(lambda i: client.submit(data, printer="sim", title=f"direct-{i}", origin="test-direct"),
                          range(50))
        cups_ids, direct = list(cups_ids), list(direct)
    assert len(set(cups_ids)) == 50 and len({j["id"] for j in direct}) == 50

    # Wait on progress, not on a clock: fail only when nothing finishes for two minutes.
    def finished() -> int:
        jobs = [j for j in client.jobs(all=True) if j["id"] not in known]
        cups_done = cupsd.run("lpstat", "-W", "completed", "-o", "sim").stdout
        return (sum(j["state"] in ("completed", "aborted", "canceled") for j in jobs)
                + sum(f"sim-{i} " in cups_done for i in cups_ids))
    done, last_change = finished(), time.monotonic()
    while done < 150:
        time.sleep(1)
        now = finished()
        if now != done:
            done, last_change = now, time.monotonic()
        if time.monotonic() - last_change > 120:
            open_cups = {i: cupsd.job_state(i) for i in cups_ids if f"sim-{i} " not in
                         cupsd.run("lpstat", "-W", "completed", "-o", "sim").stdout}
            open_daemon = [j for j in client.jobs(all=True) if j["id"] not in known
                           and j["state"] not in ("completed", "aborted", "canceled")]
            raise AssertionError(f"stuck at {done} of 150 finished: CUPS {open_cups}; daemon {open_daemon}")
    for job_id in cups_ids:
        assert cupsd.job_state(job_id)["job-state"] == "completed", job_id
    new = [j for j in client.jobs(all=True) if j["id"] not in known]
    origins = sorted(j["origin"] for j in new)
    assert origins == sorted([f"cups:{i}" for i in cups_ids] + ["test-direct"] * 50)  # none lost, none twice
    assert all(j["state"] == "completed" for j in new)
    assert {j["title"] for j in new if j["origin"].startswith("cups:")} == {f"lp-{i}" for i in range(50)}
    printed = recordings(daemon, "sim") - before
    assert printed == {f"job-{j['printed_job_id']}" for j in new} and len(printed) == 100


def test_copies_print_as_one_daemon_job_each(cupsd, daemon, documents):
    before = recordings(daemon, "sim")
    job_id = lp(cupsd, "sim", documents["tiny.svbrdf"], "-n", "2")
    assert cupsd.wait_job(job_id, ["completed", "aborted", "canceled"], timeout=120)["job-state"] == "completed"
    jobs = [j for j in daemon.client().jobs(all=True) if j["origin"] in (f"cups:{job_id}", f"cups:{job_id}:2")]
    assert sorted(j["origin"] for j in jobs) == [f"cups:{job_id}", f"cups:{job_id}:2"]
    assert all(j["state"] == "completed" for j in jobs)
    assert recordings(daemon, "sim") - before == {f"job-{j['printed_job_id']}" for j in jobs}
    pages = [line for line in cupsd.error_log().splitlines() if f"[Job {job_id}] PAGE: 1 1" in line]
    assert len(pages) == 2


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (not gone, not a zombie: those have no cmdline)."""
    try:
        return bool(Path(f"/proc/{pid}/cmdline").read_bytes())
    except OSError:
        return False


def test_daemon_killed_mid_job_the_retried_backend_follows_the_same_daemon_job(cupsd, daemon, documents):
    job_id = lp(cupsd, "slow", documents["card.svbrdf"])
    job = wait_for("the daemon job to print",
                   lambda: next((j for j in daemon_jobs_for(daemon, job_id) if j.get("stage") == "printing"), None))
    orphans = daemon.descendants()  # its simulators and worker pool, which a crash leaves behind
    daemon.process.kill()  # a crash: no draining
    daemon.process.wait()
    try:
        wait_for("the backend's retry", lambda: f"[Job {job_id}] Backend returned status 6 (retry job later)"
                 in cupsd.error_log())
    finally:
        for pid in orphans:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        wait_for("the crashed daemon's processes to go", lambda: not any(map(_running, orphans)), timeout=30)
        daemon.start()
    assert cupsd.wait_job(job_id, ["completed", "aborted", "canceled"], timeout=300)["job-state"] == "completed"
    # The journal kept the job; the retried backend found it by origin and did not submit again.
    assert [j["id"] for j in daemon_jobs_for(daemon, job_id)] == [job["id"]]
    assert daemon.client().job(job["id"])["state"] == "completed"
    assert f"following printerd job {job['id']} sent earlier for this job" in cupsd.error_log()
