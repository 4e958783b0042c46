"""A real, private cupsd (tests/cupsd.py) makes a driverless queue from printerd's IPP
attributes (``lpadmin -m everywhere``), prints a photo and an svBRDF card through it on the
simulator, and shows the simulator's paper-out as ``media-empty`` in ``lpstat -l -p Q`` (``-l`` first: lpstat acts on its options in order)."""

from __future__ import annotations

import os
import signal

import pytest

from gamut.document import save
from gamut.document.examples import card
from printerd.testing import wait_until

from tests.cupsd import Cupsd, PrinterdDaemon, cupsd_missing_reason
from tests.ipp_util import free_port, write_jpeg

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(cupsd_missing_reason() is not None, reason=str(cupsd_missing_reason()))]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    with Cupsd() as cupsd:
        root = cupsd.root / "printerd"
        root.mkdir(mode=0o755)
        # paper runs out once, when the first job's printing reaches pass 1; nobody reloads
        # it until the test sends SIGUSR1
        daemon = PrinterdDaemon(root, {"p": ["--fault", "paper-out@pass=1", "--fault", "reload=never"]})
        port = free_port()
        daemon.config.write_text(daemon.config.read_text() + f'\n[ipp]\nlisten = "127.0.0.1:{port}"\n')
        (cupsd.serverbin / "backend" / "ipp").symlink_to("/usr/lib/cups/backend/ipp")
        with daemon:
            uri = f"ipp://127.0.0.1:{port}/ipp/print/p"
            cupsd.run("lpadmin", "-p", "Q", "-E", "-v", uri, "-m", "everywhere", timeout=120)
            # cupsd writes the queue's PPD (made by lpadmin from our attributes) a moment later
            wait_until(lambda: "PageSize" in cupsd.run("lpoptions", "-p", "Q", "-l").stdout, timeout=30,
                       every=0.2, message="the queue's PPD")
            yield cupsd, daemon, root


def _cups_job(out: str) -> int:
    # "request id is Q-7 (1 file(s))"
    return int(out.split("request id is Q-")[1].split()[0])


def test_lpadmin_everywhere_makes_the_queue_from_the_printers_attributes(setup):
    cupsd, _daemon, _root = setup
    options = cupsd.run("lpoptions", "-p", "Q", "-l").stdout
    # the sizes are the printer's media-supported (borderless: its margins are 0), the
    # types its media-type-supported, the qualities its print-quality-supported
    sizes = options.split("PageSize/Media Size:")[1].splitlines()[0].replace("*", "").split()
    assert sorted(sizes) == ["4x6.Borderless", "A4.Borderless", "A6.Borderless", "Letter.Borderless"], options
    assert "PhotographicGlossy" in options and "cupsPrintQuality" in options and "RGB" in options


def test_paper_out_shows_media_empty_and_photo_and_card_complete(setup, tmp_path):
    cupsd, daemon, root = setup
    photo = write_jpeg(root / "photo.jpg", 32, 24)
    doc = root / "card.svbrdf"
    save(card(ppi=20.0), doc)
    os.chmod(photo, 0o644)
    os.chmod(doc, 0o644)
    first = _cups_job(cupsd.run("lp", "-d", "Q", str(photo)).stdout)
    client = daemon.client()
    wait_until(lambda: any("media-empty" in j["state_reasons"] for j in client.jobs()), timeout=120,
               message="the simulator runs out of paper")

    def lpstat_says_media_empty():
        out = cupsd.run("lpstat", "-l", "-p", "Q").stdout  # -l first: lpstat reads its options in order
        return out if "media-empty" in out else None

    shown = wait_until(lpstat_says_media_empty, timeout=60, every=0.5, message="lpstat -l -p Q: media-empty")
    print(shown)
    os.kill(daemon.sim_pid("p"), signal.SIGUSR1)  # the operator loads paper ...
    wait_until(lambda: "media-empty" not in client.printer("p")["state_reasons"], message="paper loaded")
    client.resume("p")  # ... and resumes the printer
    second = _cups_job(cupsd.run("lp", "-d", "Q", str(doc)).stdout)
    for job in (first, second):
        final = cupsd.wait_job(job, ["completed", "aborted", "canceled"], timeout=240)
        assert final["job-state"] == "completed", (job, final, cupsd.log_tail(20))
    printed = [j for j in client.jobs(all=True) if j["origin"] == "ipp"]
    assert len(printed) == 2 and all(j["state"] == "completed" for j in printed), printed
