"""The Dask executor: jobs prepared on a ``dask.distributed`` cluster (``docs/scale-out.md``).

``[workers] dask = "tcp://HOST:PORT"`` connects to a running scheduler; ``dask = "local:N"``
starts a ``LocalCluster`` of N worker processes (one thread each, TCP on loopback) that
lives as long as the daemon. Each job is driven by a thread of the daemon, which

1. reads the document from the spool and sends its bytes to the cluster, inside the
   mapping task (so the scheduler can run it again if the worker dies with its inputs);
2. submits :func:`~printerd.daemon.tasks.map_task` (validate and map; the weights stay on
   the worker), :func:`~printerd.daemon.tasks.page_task` (the page's size in dots), then
   the page's chain of :func:`~printerd.daemon.tasks.halftone_swath_task`, each carrying the
   error rows of the one before, so the dots are those of the local path. The cluster
   mapping (quantised clip) is split further, so a large page uses several workers: the
   fit, a task per band of its pass (spread over the workers), the reduce with the
   coupled solve, and swaths that make their weights from the cell table and their bands'
   cells (:mod:`~printerd.daemon.tasks`);
3. writes the packed planes into the job's separation folder in the spool as they arrive,
   as a growing folder (``halftone.folder.GrowingWriter``, what the local workers write):
   the printer may send the first swaths while the cluster halftones the rest.

Failures: a worker process lost mid-task is Dask's to handle (the scheduler runs the task
again elsewhere, recomputing lost inputs from their lineage); a task that keeps killing
workers ends as ``KilledWorker`` -> :class:`~printerd.daemon.executor.WorkerLost`. When the
scheduler goes away, every job it held ends with
:class:`~printerd.daemon.executor.ExecutorUnavailable` (the engine puts it back to pending
with the reason), a monitor thread reconnects every few seconds, and meanwhile new jobs
go to local worker processes (``fallback = "local"``) or wait (``fallback = "wait"``; a
job its printer is printing waits too, keeping its sheet and device job in the printer:
the engine submits it again until the cluster is back). A
job's folder is written only by the thread driving its current attempt and is complete
only with its ``job.json``, written after the last swath, so no attempt can leave a second
copy or a half folder taken for whole.
"""

from __future__ import annotations

import itertools
import logging
import shutil
import threading
import time
from concurrent.futures import CancelledError, Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

from .executor import Executor, ExecutorUnavailable, LocalExecutor, PrepareRequest, ProgressSink, WorkerLost
from .workers import PrepareResult

__all__ = ["DaskExecutor", "transfer_counters"]

log = logging.getLogger("printerd.dask")

_POLL = 0.2            # seconds between cancel checks while waiting for a task
_MONITOR_EVERY = 0.5   # seconds between checks of the scheduler connection
_RECONNECT_EVERY = 3.0  # seconds between attempts to reach a lost scheduler
_CONNECT_TIMEOUT = 5.0


def transfer_counters(dask_worker: Any) -> dict[str, int]:
    """Bytes a worker sent to and received from other workers (for ``client.run``)."""
    return {"outgoing": int(getattr(dask_worker, "transfer_outgoing_bytes_total", 0)),
            "incoming": int(getattr(dask_worker, "transfer_incoming_bytes_total", 0))}


def _warm() -> int:
    """Import the heavy parts in a worker once (numba kernels, the mapping)."""
    import os

    import gamut.svbrdf  # noqa: F401
    import halftone.pipeline  # noqa: F401
    import halftone.resample  # noqa: F401

    return os.getpid()


class _Stop(Exception):
    """Internal: the executor is closing."""


class DaskExecutor(Executor):
    """Prepare jobs on a Dask cluster (see the module docstring).

    Parameters
    ----------
    config : Config
        Uses ``dask``, ``dask_fallback``, ``swath_rows`` and ``workers`` (the fallback's
        local processes).
    on_progress : callable
        ``on_progress(job_id, stage, fraction, detail)``.
    """

    kind = "dask"

    def __init__(self, config: Any, on_progress: ProgressSink) -> None:
        self.address: str = config.dask
        self.fallback: str = config.dask_fallback
        self.swath_rows: int = config.swath_rows
        self.on_progress = on_progress
        self._local_workers = config.workers
        self._local: LocalExecutor | None = None
        self._lock = threading.Lock()
        self._client: Any = None
        self._cluster: Any = None
        self._state = "connecting"
        self._message = ""
        self._info: dict[str, Any] = {}
        self._pids: dict[str, int] = {}
        self._closed = threading.Event()
        self._drivers = ThreadPoolExecutor(64, thread_name_prefix="printerd-dask-job")
        self._attempts = itertools.count(1)
        self._monitor: threading.Thread | None = None
        #: bytes moved, summed over jobs: daemon -> cluster (documents), cluster -> daemon (planes)
        self.bytes_sent = 0
        self.bytes_received = 0
        #: bytes the workers sent one another (Dask moving task inputs), as last polled
        self.bytes_between_workers = 0
        #: band tasks of the cluster mapping's pass, by the worker that ran them (summed over jobs)
        self.band_tasks: dict[str, int] = {}

    # --- connection ----------------------------------------------------------------------

    def _connect(self) -> None:
        """Connect (or start the LocalCluster); raises on failure."""
        from distributed import Client

        # The scheduler's and workers' INFO lines would drown the daemon's own log.
        logging.getLogger("distributed").setLevel(logging.WARNING)
        if self.address.startswith("local:"):
            from distributed import LocalCluster

            if self._cluster is None:
                self._cluster = LocalCluster(n_workers=int(self.address[6:]), threads_per_worker=1, processes=True,
                                             host="127.0.0.1", protocol="tcp", dashboard_address=None,
                                             silence_logs=logging.WARNING,
                                             # a daemon killed with SIGKILL takes the scheduler with it:
                                             # its workers then end on their own instead of waiting forever
                                             death_timeout=30)
            client = Client(self._cluster, timeout=_CONNECT_TIMEOUT, set_as_default=False)
        else:
            client = Client(self.address, timeout=_CONNECT_TIMEOUT, set_as_default=False)
        with self._lock:
            self._client = client
            self._state, self._message = "connected", ""
        self._refresh()
        log.info("connected to the Dask scheduler at %s (%d workers)", self.where, len(self._info))
        threading.Thread(target=self._warm, args=(client,), name="printerd-dask-warm", daemon=True).start()

    @property
    def where(self) -> str:
        """The scheduler's address (the LocalCluster's, for ``local:N``)."""
        client = self._client
        try:
            return client.scheduler.address if client is not None else self.address
        except Exception:  # noqa: BLE001 - a client losing its scheduler raises anything; the configured address then
            return self.address

    def _warm(self, client: Any, workers: list[str] | None = None) -> None:
        try:
            self._pids.update(client.run(_warm, workers=workers))
        except Exception:  # noqa: BLE001 - only an optimisation (and the pids shown)
            pass

    def _refresh(self) -> None:
        client = self._client
        if client is None:
            return
        try:
            workers = client.scheduler_info(n_workers=-1)["workers"]
        except TypeError:  # older distributed: no n_workers
            workers = client.scheduler_info()["workers"]
        except Exception:  # noqa: BLE001 - judged by the monitor from the client's status
            return
        self._info = dict(workers)
        new = [a for a in workers if a not in self._pids]
        if new and self._pids:  # a worker (re)started since: warm it, learn its pid
            threading.Thread(target=self._warm, args=(client, new), name="printerd-dask-warm", daemon=True).start()
            self._pids.update({a: 0 for a in new})

    def _lost(self, client: Any, why: str) -> None:
        with self._lock:
            if self._client is not client or self._state == "lost":
                return
            self._state = "lost"
            self._message = f"lost the Dask scheduler at {self.address}: {why}"
            self._info = {}
        log.warning("%s; %s", self._message,
                    "preparing on local worker processes until it is back" if self.fallback == "local"
                    else "jobs wait until it is back")
        try:
            client.close(timeout=2)
        except Exception:  # noqa: BLE001 - closing a client whose scheduler is gone: nothing left to do
            pass

    def _transfers(self, client: Any) -> None:
        try:
            counters = client.run(transfer_counters)
        except Exception:  # noqa: BLE001 - a statistic only
            return
        self.bytes_between_workers = sum(c["outgoing"] for c in counters.values())

    def _watch(self) -> None:
        last_try = 0.0
        for tick in itertools.count():
            if self._closed.wait(_MONITOR_EVERY):
                return
            client, state = self._client, self._state
            if state == "connected":
                if getattr(client, "status", "closed") != "running":
                    self._lost(client, "the connection closed")
                else:
                    self._refresh()
                    if tick % 10 == 0:
                        self._transfers(client)
            elif time.monotonic() - last_try >= _RECONNECT_EVERY:
                last_try = time.monotonic()
                try:
                    self._connect()
                except Exception as exc:  # noqa: BLE001 - keep trying
                    with self._lock:
                        if self._state != "lost":
                            self._state = "lost"
                        self._message = f"cannot reach the Dask scheduler at {self.address}: " \
                                        f"{type(exc).__name__}: {exc}"[:300]

    # --- Executor ------------------------------------------------------------------------

    def start(self) -> None:
        try:
            self._connect()
        except Exception as exc:  # noqa: BLE001 - the daemon starts anyway; the monitor retries
            self._state = "lost"
            self._message = f"cannot reach the Dask scheduler at {self.address}: {type(exc).__name__}: {exc}"[:300]
            log.warning("%s", self._message)
        self._monitor = threading.Thread(target=self._watch, name="printerd-dask-monitor", daemon=True)
        self._monitor.start()

    def _local_executor(self) -> LocalExecutor:
        with self._lock:
            if self._local is None:
                self._local = LocalExecutor(self._local_workers, self.on_progress)
            return self._local

    def _threads(self) -> int:
        return sum(int(w.get("nthreads", 1)) for w in self._info.values())

    @property
    def capacity(self) -> int:
        if self._state == "connected" and self._threads():
            return self._threads()
        # unreachable, or a scheduler without workers: the fallback's
        return self._local_workers if self.fallback == "local" else 0

    def submit(self, request: PrepareRequest) -> Future:
        if self._closed.is_set():
            raise ExecutorUnavailable("the executor is closed")
        with self._lock:
            client, state, message = self._client, self._state, self._message
        if state != "connected" or not self._threads():
            # with fallback = "wait" a job its printer is printing (streamed) waits too: its
            # print waits for the rows not sent yet, and the engine submits it again
            if self.fallback == "local":
                return self._local_executor().submit(request)
            raise ExecutorUnavailable(f"waiting for the Dask scheduler at {self.address}: "
                                      f"{message or 'it has no workers'}")
        out: Future = Future()
        out.set_running_or_notify_cancel()
        self._drivers.submit(self._drive, request, client, out)
        return out

    def describe(self) -> dict[str, Any]:
        workers = []
        for address, w in sorted(self._info.items()):
            metrics = w.get("metrics") or {}
            workers.append({"name": str(w.get("name", address)), "address": address, "host": w.get("host", ""),
                            "pid": self._pids.get(address) or "", "threads": w.get("nthreads", 1),
                            "tasks": metrics.get("executing", "")})
        local = self._local
        out = {"kind": self.kind, "address": self.where, "state": self._state, "fallback": self.fallback,
               "workers": workers, "message": self._message, "bytes_sent": self.bytes_sent,
               "bytes_received": self.bytes_received, "bytes_between_workers": self.bytes_between_workers,
               "band_tasks": dict(self.band_tasks)}
        if local is not None:
            out["local"] = local.describe()
        return out

    def close(self) -> None:
        self._closed.set()
        if self._monitor is not None:
            self._monitor.join(5.0)
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        self._state = "closed"
        if client is not None:
            try:
                client.close(timeout=5)
            except Exception:  # noqa: BLE001 - shutting down: a failed close must not stop the rest
                pass
        if cluster is not None:
            try:
                cluster.close(timeout=10)
            except Exception:  # noqa: BLE001 - shutting down: a failed close must not stop the rest
                pass
        self._drivers.shutdown(wait=False, cancel_futures=True)
        if self._local is not None:
            self._local.close()

    # --- one job -------------------------------------------------------------------------

    def _drive(self, request: PrepareRequest, client: Any, out: Future) -> None:
        futures: list[Any] = []
        try:
            out.set_result(self._run(request, client, futures))
        except BaseException as exc:  # noqa: BLE001 - every outcome goes to the engine
            out.set_exception(exc)
        finally:
            for f in futures:
                try:
                    f.release()
                except Exception:  # noqa: BLE001 - a future of a lost client: releasing it is best effort
                    pass

    def _wait(self, future: Any, request: PrepareRequest, client: Any, futures: list[Any],
              progress: Any = None) -> Any:
        """``future``'s result, watching the cancel flag, the scheduler and shutdown
        (``progress()`` called at each look)."""
        from distributed import KilledWorker

        from printerd.pipeline import Cancelled

        flag = Path(request.cancel_flag)
        # Poll the future's local state, not result(timeout=...): distributed's sync() loses
        # the outcome when its own timeout and the task's end race (UnboundLocalError). The
        # done callback wakes the wait at once (a page's chain of waits adds no polling delay).
        ended = threading.Event()
        future.add_done_callback(lambda _f: ended.set())
        while not future.done():
            if flag.exists():
                client.cancel(futures)
                raise Cancelled("cancelled")
            if self._closed.is_set():
                raise ExecutorUnavailable("the daemon is stopping")
            ended.wait(_POLL)
            if self._client is not client or self._state != "connected":
                raise ExecutorUnavailable(f"lost the Dask scheduler at {self.address}")
            if progress is not None:
                progress()
        try:
            return future.result()
        except KilledWorker as exc:
            raise WorkerLost(f"Dask gave up on a task after its workers died: {exc}") from None
        except CancelledError as exc:
            if flag.exists():
                raise Cancelled("cancelled") from None
            if self._closed.is_set():
                raise ExecutorUnavailable("the daemon is stopping") from None
            if getattr(client, "status", "closed") != "running":
                self._lost(client, "the connection closed")
                raise ExecutorUnavailable(f"lost the Dask scheduler at {self.address}") from None
            # the scheduler is there but dropped the task (inputs lost beyond recomputing)
            raise WorkerLost(f"the cluster dropped a task of the job: {exc}") from None
        except (OSError, EOFError) as exc:  # CommClosedError is an OSError
            self._lost(client, f"{type(exc).__name__}: {exc}")
            raise ExecutorUnavailable(f"lost the Dask scheduler at {self.address}: {exc}") from None

    def _map_whole(self, request: PrepareRequest, client: Any, futures: list[Any], tag: str,
                   document: bytes) -> tuple[dict, Any]:
        """The mapping as one task; the page's planes as its swaths' chain."""
        from .tasks import halftone_swath_task, map_task, page_task

        job, report, priority = request.job_id, self.on_progress, -request.job_id  # older jobs first
        # The bytes go inside the task, not scattered: the scheduler keeps them until the
        # mapping is done, so a worker lost with its inputs can be recomputed from them.
        mapped = client.submit(map_task, document, request.title, request.settings.inkset, request.settings.mapping,
                               key=f"{tag}-map", priority=priority)
        futures.append(mapped)
        self.bytes_sent += len(document)
        page_f = client.submit(page_task, mapped, request.settings.inkset, request.settings.dpi, request.settings.halftone,
                               {"printerd_job": job, "title": request.title}, key=f"{tag}-page", priority=priority)
        futures.append(page_f)
        report(job, "validating", 1.0, "on the cluster")
        report(job, "mapping", 0.0, request.settings.mapping.get("method", ""))
        page = self._wait(page_f, request, client, futures)
        report(job, "mapping", 1.0, "done")

        def swath(i: int, rows: tuple[int, int], previous: Any) -> Any:
            return client.submit(halftone_swath_task, mapped, request.settings.inkset, request.settings.dpi, request.settings.halftone, rows,
                                 previous, key=f"{tag}-swath{i}", priority=priority)

        return page, swath

    def _map_by_bands(self, request: PrepareRequest, client: Any, futures: list[Any], tag: str,
                      document: bytes) -> tuple[dict, Any]:
        """The cluster mapping as the map/reduce of its pass over the bands: the fit as one
        task, a task per band (the pass's own bands: ``band_rows`` of the mapping), the
        reduce and the coupled solve as one task; each swath makes its weights from the cell
        table and the cells of its bands (which stay where their band ran until then)."""
        from .tasks import (band_cells, band_partial, band_task, cells_swath_task, document_task, fit_task,
                            page_task, plan_task, solve_task, swath_bands)

        job, report, priority = request.job_id, self.on_progress, -request.job_id
        args = (request.title, request.settings.inkset, request.settings.mapping)
        doc_f = client.submit(document_task, document, key=f"{tag}-document", priority=priority)
        futures.append(doc_f)
        self.bytes_sent += len(document)
        fit_f = client.submit(fit_task, doc_f, *args, key=f"{tag}-fit", priority=priority)
        plan_f = client.submit(plan_task, fit_f, key=f"{tag}-plan", priority=priority)
        page_f = client.submit(page_task, fit_f, request.settings.inkset, request.settings.dpi, request.settings.halftone,
                               {"printerd_job": job, "title": request.title}, key=f"{tag}-page", priority=priority)
        futures.extend([fit_f, plan_f, page_f])
        report(job, "validating", 1.0, "on the cluster")
        report(job, "mapping", 0.0, "cluster: features, k-means and cells fitted on a sample")
        plan = self._wait(plan_f, request, client, futures)
        bands = [tuple(b) for b in plan["bands"]]
        # Spread over the workers in turn (a loose restriction: a worker gone, another runs
        # it): left to itself the scheduler may keep a short page's bands beside the document.
        workers: list[str | None] = [*sorted(self._info)] or [None]
        parts = [client.submit(band_task, doc_f, fit_f, *args, b, key=f"{tag}-band{i}", priority=priority,
                               workers=workers[i % len(workers)], allow_other_workers=True)
                 for i, b in enumerate(bands)]
        partials = [client.submit(band_partial, p, key=f"{tag}-band{i}-sums", priority=priority)
                    for i, p in enumerate(parts)]
        cells = [client.submit(band_cells, p, key=f"{tag}-band{i}-cells", priority=priority)
                 for i, p in enumerate(parts)]
        solve_f = client.submit(solve_task, doc_f, fit_f, *args, *partials, key=f"{tag}-solve",
                                priority=priority)
        futures.extend(parts + partials + cells + [solve_f])

        def progress() -> None:
            done = sum(p.done() for p in parts)
            report(job, "mapping", 0.1 + 0.8 * done / len(parts), f"band {done} of {len(parts)} of the pass")

        page = self._wait(page_f, request, client, futures)
        self._wait(solve_f, request, client, futures, progress)
        self._count_band_workers(client, parts)
        for f in parts + partials:  # the sums are reduced; the cells stay for the swaths
            f.release()
        report(job, "mapping", 1.0, f"done: {len(bands)} band tasks")
        in_height = plan["shape"][0]
        out_height = page["shape"][0]

        def swath(i: int, rows: tuple[int, int], previous: Any) -> Any:
            mine, span = swath_bands(bands, rows, out_height, in_height)
            return client.submit(cells_swath_task, solve_f, fit_f, request.settings.inkset, request.settings.dpi, request.settings.halftone,
                                 rows, previous, span, *[cells[k] for k in mine], key=f"{tag}-swath{i}",
                                 priority=priority)

        return page, swath

    def _count_band_workers(self, client: Any, parts: list[Any]) -> None:
        """Add to :attr:`band_tasks` the worker that holds each band's result (where it ran)."""
        try:
            where = client.who_has(parts)
        except Exception:  # noqa: BLE001 - a statistic only
            return
        for addresses in where.values():
            for address in list(addresses)[:1]:
                self.band_tasks[address] = self.band_tasks.get(address, 0) + 1

    def _run(self, request: PrepareRequest, client: Any, futures: list[Any]) -> PrepareResult:
        from halftone.folder import GrowingWriter, read_job

        from .tasks import unpack_planes, uses_band_tasks

        job = request.job_id
        report = self.on_progress
        tag = f"printerd-job{job}-{next(self._attempts)}"
        document = Path(request.document).read_bytes()
        report(job, "validating", 0.0, f"sending {len(document)} bytes to the cluster")
        try:
            plan = self._map_by_bands if uses_band_tasks(request.settings.mapping) else self._map_whole
            page, submit_swath = plan(request, client, futures, tag, document)
        except (OSError, CancelledError, TimeoutError) as exc:
            self._lost(client, f"{type(exc).__name__}: {exc}")
            raise ExecutorUnavailable(f"lost the Dask scheduler at {self.address}: {exc}") from None
        height, width = page["shape"]
        band_rows = int(request.settings.halftone.get("band_rows", 32))
        step = max(band_rows, -(-self.swath_rows // band_rows) * band_rows)
        swaths = []
        previous = None
        for i, y0 in enumerate(range(0, height, step)):
            previous = submit_swath(i, (y0, min(height, y0 + step)), previous)
            swaths.append(previous)
        futures.extend(swaths)
        n = len(swaths)
        out = Path(request.out_dir)
        if out.exists():  # a folder from before a crash or an attempt cut short: same bits, made again
            shutil.rmtree(out)
        # A growing folder in place (docs/daemon.md, "Streaming"): once its header is there and
        # the stage is halftoning, the printer may follow it as the swaths arrive; job.json,
        # written last, makes it complete. Nothing half-written is left for a reader.
        try:
            with GrowingWriter(out, page["print_order"], width, height, dpi=float(request.settings.dpi),
                               metadata=page["metadata"]) as writer:
                report(job, "halftoning", 0.0, f"{width}x{height} dots, {n} swaths")
                for k, f in enumerate(swaths, 1):
                    swath = self._wait(f, request, client, futures)
                    self.bytes_received += swath.nbytes
                    writer.write_band(unpack_planes(swath))
                    f.release()  # its planes are written; the next swath has its error rows
                    report(job, "halftoning", k / n, f"swath {k} of {n}")
        except BaseException:
            shutil.rmtree(out, ignore_errors=True)
            raise
        info = read_job(out)
        return PrepareResult(shape=[info.height, info.width], passes=list(info.print_order))
