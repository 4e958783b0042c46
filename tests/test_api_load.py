"""Load: 200 jobs submitted concurrently by 20 clients to a real daemon with a simulated printer.

Every submission is accepted (201, a distinct id), every job completes, none is lost or
duplicated (the journal lists each title once; the simulator recorded each printed job
once, complete), and ``GET /v1/status`` keeps answering while they run. The documents are
tiny, so the run measures the daemon, not the mapping. Latency targets are measured by the
``daemon`` benchmark, not asserted here.
"""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from printerd.client import Client, ClientError
from printerd.testing import QUICK_MAPPING, DaemonProcess, small_document

CLIENTS, PER_CLIENT = 20, 10

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    # The simulator's paper supply defaults to 100 sheets; give it enough for every job here.
    with DaemonProcess(tmp_path_factory.mktemp("load"), extra=QUICK_MAPPING,
                       sim_options=("--sheets", str(4 * CLIENTS * PER_CLIENT))) as d:
        yield d


def test_200_jobs_from_20_clients_all_accepted_completed_once_while_status_answers(daemon):
    documents = [small_document(seed) for seed in range(4)]
    status_times: list[float] = []
    status_errors: list[str] = []
    done = threading.Event()

    def poll_status() -> None:
        client = Client(daemon.socket, timeout=30)
        while not done.is_set():
            t0 = time.perf_counter()
            try:
                client.status()
            except ClientError as exc:
                status_errors.append(str(exc))
            status_times.append(time.perf_counter() - t0)
            time.sleep(0.05)

    def submit_all(c: int) -> list[dict]:
        client = Client(daemon.socket, timeout=120)  # one client per thread, as documented
        return [client.submit(documents[(c + k) % len(documents)], title=f"load-{c}-{k}", origin="load-test")
                for k in range(PER_CLIENT)]

    poller = threading.Thread(target=poll_status, daemon=True)
    poller.start()
    try:
        with ThreadPoolExecutor(CLIENTS) as pool:
            accepted = [job for jobs in pool.map(submit_all, range(CLIENTS)) for job in jobs]
        assert len(accepted) == CLIENTS * PER_CLIENT
        ids = [job["id"] for job in accepted]
        assert len(set(ids)) == len(ids), "a job id was given twice"
        assert all(job["state"] in ("pending", "processing") for job in accepted)
        statuses_while_submitting = len(status_times)

        client = daemon.client()
        deadline = time.monotonic() + 1800
        while True:
            final = {j["id"]: j for j in client.jobs(all=True) if j["id"] in set(ids)}
            if all(j["state"] in ("completed", "aborted", "canceled") for j in final.values()) and len(final) == len(ids):
                break
            assert time.monotonic() < deadline, "jobs still not finished after 30 min"
            time.sleep(1.0)
    finally:
        done.set()
        poller.join(60)

    states = {job["state"] for job in final.values()}
    assert states == {"completed"}, json.dumps([j for j in final.values() if j["state"] != "completed"][:3])
    # none lost or duplicated in the journal
    listed = [j for j in daemon.client().jobs(all=True) if j["origin"] == "load-test"]
    assert sorted(j["id"] for j in listed) == sorted(ids)
    assert len({j["title"] for j in listed}) == CLIENTS * PER_CLIENT
    # ... nor on paper: the simulator recorded each printed job once, complete
    printed_ids = [j["printed_job_id"] for j in listed]
    assert None not in printed_ids and len(set(printed_ids)) == len(printed_ids)
    recorded = {p.name for p in daemon.printed.iterdir()}
    assert {f"job-{i}" for i in printed_ids} <= recorded
    assert not [name for name in recorded if name.endswith("-failed")]
    # status answered all along, while submitting and while printing
    assert not status_errors, status_errors[:3]
    assert statuses_while_submitting > 0 and len(status_times) > statuses_while_submitting
    print(f"status: {len(status_times)} calls, max {max(status_times) * 1000:.1f} ms")
