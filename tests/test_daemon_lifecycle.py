"""printerd serve's lifecycle: SIGTERM drains the job printing and keeps the queue, SIGHUP
reloads the config without losing a job, and preparation stays bounded however many jobs
wait."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from gamut.document import save
from gamut.document.examples import card
from printerd.client import ApiError
from printerd.daemon.config import load_config
from printerd.daemon.engine import Engine
from printerd.testing import QUICK_MAPPING, DaemonProcess, printer_table, wait_until
from sim.testing import SimProcess

DPI = 100


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("doc") / "card.svbrdf"
    save(card(ppi=20.0), path)
    return path.read_bytes()


def test_sigterm_finishes_the_printing_job_keeps_the_queue_and_exits_0(tmp_path, data):
    record, link = tmp_path / "printed", tmp_path / "tty"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link),
                    "--row-time", "0.002"):
        daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", str(link), dpi=DPI), verbose=True).start()
        client = daemon.client()
        first = client.submit(data)["id"]
        second = client.submit(data)["id"]
        # printing, and (its halftoning done: the first pass follows it) the second preparing
        wait_until(lambda: client.job(first)["stage"] == "printing" and client.job(second)["started"] is not None,
                   message="first job printing, second preparing")
        assert daemon.stop() == 0
        # restart: the first job completed before the exit, the second is still there and prints
        with daemon.start():
            client = daemon.client()
            done = client.job(first)
            assert done["state"] == "completed"
            assert client.job(second)["state"] in ("pending", "processing")
            # the second job's preparation began while the first was printing (overlap)
            assert client.job(second)["started"] < done["completed"]
            assert client.wait(second)["state"] == "completed"
    assert len(list(record.iterdir())) == 2


def test_sigterm_does_not_wait_for_a_stopped_job_and_the_next_start_resumes_it(tmp_path, data):
    record, link = tmp_path / "printed", tmp_path / "tty"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link),
                    "--fault", "paper-out@pass=2,row=5", "--fault", "reload=never") as sim:
        daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", str(link), dpi=DPI), verbose=True).start()
        client = daemon.client()
        job = client.submit(data)["id"]
        wait_until(lambda: "media-empty" in client.job(job)["state_reasons"], message="paper out")
        device_job = client.job(job)["printed_job_id"]
        # the drain timeout is 60 s: exit 0 well before it (stop() would SIGKILL after 30)
        assert daemon.stop(timeout=30) == 0
        with daemon.start():
            client = daemon.client()
            # the device still holds the paused job: the daemon finds it stopped again
            wait_until(lambda: "media-empty" in client.job(job)["state_reasons"], message="still paper out")
            sim.signal(signal.SIGUSR1)
            wait_until(lambda: "media-empty" not in client.job(job)["state_reasons"], message="paper loaded")
            client.resume("p")
            final = client.wait(job)
    assert final["state"] == "completed"
    assert final["printed_job_id"] == device_job  # continued on the device, not printed anew
    assert [p.name for p in record.iterdir()] == [f"job-{device_job}"]


def test_a_job_stopped_on_a_jam_still_waits_for_resume_after_a_restart(tmp_path, data):
    record, link = tmp_path / "printed", tmp_path / "tty"
    with SimProcess("--record", str(record), "--dpi", str(DPI), str(DPI), "--link", str(link),
                    "--fault", "jam@pass=1,row=5", "--fault", "reload=0.1"):
        daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", str(link), dpi=DPI), verbose=True).start()
        client = daemon.client()
        job = client.submit(data)["id"]
        wait_until(lambda: "media-jam" in client.job(job)["state_reasons"], message="jam")
        daemon.kill()
        with daemon.start():
            client = daemon.client()
            stopped = client.job(job)
            assert stopped["state"] == "processing-stopped" and stopped["state_reasons"] == ["media-jam"]
            wait_until(lambda: "media-jam" in client.printer("p")["state_reasons"], message="printer stopped")
            assert client.printer("p")["state"] == "stopped"
            assert all(p.name.endswith("-failed") for p in record.iterdir())  # nothing printed meanwhile
            client.resume("p")
            final = client.wait(job)
    assert final["state"] == "completed"
    assert [p.name for p in record.iterdir() if not p.name.endswith("-failed")] == [f"job-{final['printed_job_id']}"]


def test_sigterm_after_jobs_leaves_no_resource_tracker_warning(tmp_path, data):
    # Each worker that halftoned a job has started numba's threading layer, which used to
    # leave a named semaphore behind when the pool was stopped: the resource tracker then
    # printed "leaked semaphore objects" on the daemon's stderr at every exit.
    with DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, verbose=True) as daemon:
        client = daemon.client()
        jobs = [client.submit(data)["id"] for _ in range(2)]
        assert [client.wait(j)["state"] for j in jobs] == ["completed"] * 2
        helpers = _children(daemon.process.pid)  # the resource tracker and the forkserver
        assert daemon.stop() == 0
    # the tracker writes its warning when the last process holding it ends: wait for it
    wait_until(lambda: not any(_running(pid) for pid in helpers), message="the daemon's helper processes ended")
    log = daemon.log_text()
    assert "engine stopped" in log  # the log is the daemon's stderr
    assert "resource_tracker" not in log and "leaked" not in log, log[-2000:]


def _stat(pid: int) -> list[str]:
    """Fields of ``/proc/PID/stat`` after the command name (state, ppid, ...); [] if gone."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def _children(pid: int) -> list[int]:
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit() and _stat(int(p.name))[1:2] == [str(pid)]]


def _running(pid: int) -> bool:
    return _stat(pid)[:1] not in ([], ["Z"])  # a zombie has closed its files


def test_sighup_adds_a_printer_without_losing_a_job(tmp_path, data):
    link_a, link_b = tmp_path / "tty-a", tmp_path / "tty-b"
    with SimProcess("--dpi", str(DPI), str(DPI), "--link", str(link_a)), \
            SimProcess("--dpi", str(DPI), str(DPI), "--link", str(link_b)):
        daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", str(link_a), dpi=DPI),
                               verbose=True)
        config = daemon.config
        with daemon:
            client = daemon.client()
            held = client.submit(data, hold=True)["id"]
            config.write_text(config.read_text() + f'\n[printers.q]\ndevice = "{link_b}"\ndpi = {DPI}\n')
            daemon.process.send_signal(signal.SIGHUP)
            wait_until(lambda: [p["name"] for p in client.printers()] == ["p", "q"], message="q added")
            on_q = client.submit(data, printer="q")["id"]
            assert client.wait(on_q)["state"] == "completed"
            assert client.job(held)["state"] == "pending-held"  # untouched by the reload
            config.write_text("this is = not TOML [")
            daemon.process.send_signal(signal.SIGHUP)  # a broken config is refused, the old one kept
            wait_until(lambda: "reload failed" in daemon.log_text(), message="reload refused")
            client.release(held)
            assert client.wait(held)["state"] == "completed"
            assert [p["name"] for p in client.printers()] == ["p", "q"]


def test_preparation_is_bounded_by_prepare_ahead_however_many_jobs_wait(tmp_path, data):
    with SimProcess("--dpi", str(DPI), str(DPI)) as sim:
        config = DaemonProcess(tmp_path / "d", extra="prepare-ahead = 1\n" + QUICK_MAPPING,
                               printers=printer_table("p", sim.path, dpi=DPI)).config
        engine = Engine(load_config(config))
        engine.start()
        try:
            engine.pause("p")
            ids = [engine.submit(data, owner_uid=1000, owner="alice")["id"] for _ in range(6)]
            ready = lambda: [j["id"] for j in engine.jobs() if "job-queued-for-marker" in j["state_reasons"]]  # noqa: E731
            wait_until(lambda: len(ready()) == 2, message="two jobs prepared")
            engine.scheduler.dispatch()  # one more scheduler pass: it starts nothing
            assert ready() == ids[:2]
            assert [j["state"] for j in engine.jobs()][2:] == ["pending"] * 4
            engine.resume("p")
            wait_until(lambda: all(j["state"] == "completed" for j in engine.jobs(all=True)), timeout=120,
                       message="all printed")
            order = sorted(engine.jobs(all=True), key=lambda j: j["completed"])
            assert [j["id"] for j in order] == ids  # first come, first printed
        finally:
            engine.stop()


def test_reload_replaces_a_changed_printer_and_new_jobs_take_the_new_defaults(tmp_path, data):
    with SimProcess("--dpi", str(DPI), str(DPI)) as sim:
        path = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING + "seed = 0\n",
                             printers=printer_table("p", sim.path, dpi=DPI)).config
        engine = Engine(load_config(path))
        engine.start()
        try:
            before = engine.submit(data, owner_uid=1000, owner="alice", hold=True)
            old_runner = engine._runners["p"]
            path.write_text(path.read_text().replace("seed = 0", "seed = 5") + "auto-resume = true\n")
            engine.reload(load_config(path))
            wait_until(lambda: engine._runners.get("p") not in (None, old_runner), message="printer replaced")
            assert engine._runners["p"].config.auto_resume is True
            after = engine.submit(data, owner_uid=1000, owner="alice")
            # accepted jobs keep the settings they were accepted with
            assert engine.journal.get(before["id"])["settings"]["mapping"]["seed"] == 0
            assert engine.journal.get(after["id"])["settings"]["mapping"]["seed"] == 5
            engine.release(before["id"])
            wait_until(lambda: all(j["state"] == "completed" for j in engine.jobs(all=True)), timeout=120,
                       message="both printed")
        finally:
            engine.stop()


def test_a_worker_process_killed_mid_job_is_replaced_and_the_job_prepared_again(tmp_path, data):
    with SimProcess("--dpi", str(DPI), str(DPI)) as sim:
        config = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, printers=printer_table("p", sim.path, dpi=DPI)).config
        engine = Engine(load_config(config))
        engine.start()
        try:
            engine.pause("p")
            states: list[str] = []
            engine.subscribe(lambda e: states.append(e["job"]["state"]) if e["type"] == "job" else None)
            job = engine.submit(data, owner_uid=1000, owner="alice")
            wait_until(lambda: engine.job(job["id"])["stage"] in ("validating", "mapping"), every=0.005,
                       message="preparing")
            workers = engine.executor.processes()
            for w in workers:
                w.kill()  # as the OOM killer would
            engine.resume("p")
            final = wait_until(lambda: (lambda j: j if j["state"] in ("completed", "aborted") else None)(
                engine.job(job["id"])), timeout=120, message="job finished")
            assert final["state"] == "completed", final
            # it went back to the queue when its worker died, and was prepared again
            first = states.index("processing")
            assert "pending" in states[first:], states
            assert all(not w.is_alive() for w in workers)
            assert engine.executor.processes() and not set(engine.executor.processes()) & set(workers)
        finally:
            engine.stop()


def test_sighup_removing_a_printer_holds_its_jobs_until_it_is_back(tmp_path, data):
    with SimProcess("--dpi", str(DPI), str(DPI)) as sim_p, SimProcess("--dpi", str(DPI), str(DPI)) as sim_q:
        table_q = printer_table("q", sim_q.path, dpi=DPI)
        daemon = DaemonProcess(tmp_path / "d", extra="prepare-ahead = 1\n" + QUICK_MAPPING, verbose=True,
                               printers=printer_table("p", sim_p.path, dpi=DPI) + table_q)
        config = daemon.config
        with daemon:
            client = daemon.client()
            client.pause("q")
            queued = [client.submit(data, printer="q")["id"] for _ in range(3)]  # 2 prepared, 1 pending
            held = client.submit(data, printer="q", hold=True)["id"]
            wait_until(lambda: sum("job-queued-for-marker" in client.job(j)["state_reasons"] for j in queued) == 2,
                       message="two jobs prepared for q")
            config.write_text(config.read_text().replace(table_q, ""))
            daemon.process.send_signal(signal.SIGHUP)
            # none stranded (processing or pending forever): held, saying why
            for j in queued:
                job = wait_until(lambda j=j: (lambda job: job if job["state_reasons"] == ["printer-removed"] else None)(
                    client.job(j)), message=f"job {j} held")
                assert job["state"] == "pending-held" and "'q'" in job["message"], job
            assert client.job(held)["state_reasons"] == ["job-hold-until-specified"]  # the owner's hold stays
            with pytest.raises(ApiError) as refused:
                client.release(queued[0])
            assert refused.value.status == 409 and "'q'" in refused.value.message
            config.write_text(config.read_text() + table_q)  # q is back: its jobs print
            daemon.process.send_signal(signal.SIGHUP)
            wait_until(lambda: [p["name"] for p in client.printers()] == ["p", "q"], message="q back")
            client.release(held)
            assert [client.wait(j)["state"] for j in [*queued, held]] == ["completed"] * 4
