"""Worker processes: validate -> map -> halftone, one job at a time per process.

The pool is a :class:`concurrent.futures.ProcessPoolExecutor` started with ``forkserver``
(never ``fork``: the daemon has threads and open sockets), kept warm across jobs, so numba's
kernels and CasADi load once per worker. A job's GIL time and memory stay in its worker;
the daemon's threads (API, printers) keep answering.

Workers report progress on one pipe, read by a thread of the engine:
``(job_id, stage, fraction, detail)``. A job is asked to stop by the existence of its cancel
flag file in the spool (no shared state to lose when a process dies). A worker that dies
(OOM killer, ``kill -9``) breaks the pool; :class:`WorkerPool` then starts a new one and the
jobs it held are retried by the engine.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from .jobs import PrepareRequest

__all__ = ["WorkerPool", "PrepareResult", "BadDocument", "prepare_job"]

_progress_queue: Any = None


class BadDocument(Exception):
    """The document failed validation; ``str()`` is the validator's one line."""


class PrepareResult(dict):
    """What a worker returns: ``shape`` (height, width) in dots and ``passes``."""


def _init_worker(progress_queue: Any, daemon_pid: int) -> None:
    global _progress_queue
    _progress_queue = progress_queue
    # A worker must not outlive the daemon (kill -9 of the daemon: no one reads its results).
    # Its parent is the forkserver, not the daemon, and the forkserver lives as long as any
    # worker does (each holds its "alive" pipe), so a worker watches the daemon itself.
    _die_with_parent()
    _exit_when_gone(daemon_pid)
    _thread_lock_for_numba_start()
    # Import the heavy parts once, at start, not inside the first job.
    import halftone.pipeline  # noqa: F401  (halftone's package import is light; this loads the kernels)
    import halftone.resample  # noqa: F401
    import gamut.svbrdf  # noqa: F401


def _thread_lock_for_numba_start() -> None:
    """Give numba a thread lock for starting its threading layer, before it makes its own.

    numba takes any start method with "fork" in its name, "forkserver" too, for ``fork``
    and guards that start with a multiprocessing RLock: in a forkserver worker a named
    POSIX semaphore, which a worker ended by :meth:`WorkerPool.close` (SIGKILL) never
    unlinks, so the resource tracker warned of "leaked semaphore objects" at every daemon
    exit. Only this process could ever hold that lock (it is made after the worker starts,
    and a worker forks no process that runs numba), so a thread lock guards the same thing.
    """
    try:
        from numba.np.ufunc import parallel
    except ImportError:
        return
    if getattr(parallel, "_backend_init_process_lock", None) is None:  # numba's own is made lazily
        parallel._backend_init_process_lock = threading.RLock()  # type: ignore[assignment] # numba's stub says None until it makes one


def _exit_when_gone(pid: int) -> None:
    """End this process as soon as process ``pid`` exits (a thread waiting on a pidfd)."""
    import select
    import time

    def watch() -> None:
        try:
            fd = os.pidfd_open(pid)
        except (AttributeError, OSError):
            fd = None
        if fd is not None:
            select.select([fd], [], [])
        else:  # no pidfd: poll
            while True:
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                except PermissionError:
                    pass
                time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="printerd-daemon-watch", daemon=True).start()


def _die_with_parent() -> None:
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the pool's pipes end it instead
        pass


@functools.lru_cache(maxsize=8)
def _inkset(name: str) -> Any:
    from printerd.pipeline import load_inkset

    return load_inkset(name)


def prepare_job(request: PrepareRequest) -> PrepareResult:
    """Validate, map and halftone one job into ``request.out_dir`` (in a worker process).

    Raises
    ------
    BadDocument
        The document is invalid (message: the validator's line).
    printerd.pipeline.Cancelled
        The cancel flag appeared.
    """
    from gamut.document import DocumentError
    from printerd import pipeline

    job_id, document, title = request.job_id, request.document, request.title
    settings = request.settings
    flag = Path(request.cancel_flag)
    last: dict[str, float] = {}

    def progress(stage: str, fraction: float, detail: str) -> None:
        if _progress_queue is None:
            return
        # At most ~20 reports a second per stage, and always the first and last of a stage.
        import time

        now = time.monotonic()
        if fraction not in (0.0, 1.0) and now - last.get(stage, 0.0) < 0.05:
            return
        last[stage] = now
        _progress_queue.send((job_id, stage, float(fraction), detail[:200]))

    ink = _inkset(settings.inkset)
    map_settings = pipeline.MapSettings.from_dict(dict(settings.mapping))
    half = pipeline.HalftoneSettings.from_dict(dict(settings.halftone))
    out = Path(request.out_dir)
    try:
        # The weights are mapped band by band as the halftoner reads them, into a growing
        # folder (halftone.folder.GrowingWriter) whose first pass the job's printer may send
        # while the rest is made (docs/daemon.md, "Streaming"). A folder left by an earlier
        # attempt is replaced; the dots are the same (same settings, same seed).
        with pipeline.streamed_mapping(document, ink, map_settings, progress=progress, cancel=flag.exists,
                                       source=title or os.path.basename(document)) as mapped:
            pipeline.halftone_to_folder(mapped, ink, out, dpi=settings.dpi, settings=half, progress=progress,
                                        cancel=flag.exists, metadata={"printerd_job": job_id, "title": title},
                                        overwrite=True, growing=True)
    except DocumentError as exc:  # also one found reading a band while halftoning
        raise BadDocument(str(exc)) from None
    from halftone.folder import read_job

    info = read_job(out)
    return PrepareResult(shape=[info.height, info.width], passes=list(info.print_order))


class WorkerPool:
    """A warm pool of worker processes that restarts itself when a worker dies.

    Parameters
    ----------
    workers : int
        Processes.
    on_progress : callable
        ``on_progress(job_id, stage, fraction, detail)``, called from a reader thread.
    """

    def __init__(self, workers: int, on_progress: Callable[[int, str, float, str], None]) -> None:
        self.workers = workers
        self.on_progress = on_progress
        self._ctx = multiprocessing.get_context("forkserver")
        # A pipe, not a multiprocessing.Queue: no semaphore to leak when the daemon is killed;
        # each report is one small write (< PIPE_BUF), atomic among the writers.
        self._reports, self._writer = self._ctx.Pipe(duplex=False)
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._closed = False
        self._reader = threading.Thread(target=self._read, name="printerd-progress", daemon=True)
        self._reader.start()

    def _executor(self) -> ProcessPoolExecutor:
        """The current pool, started if there is none (the lock held)."""
        if self._closed:
            raise RuntimeError("worker pool closed")
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=self._ctx, initializer=_init_worker,
                                             initargs=(self._writer, os.getpid()))
        return self._pool

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` in a worker; a broken pool is replaced once and the call retried.

        Under the lock, so that a :meth:`reset` in another thread (a worker died) cannot
        shut the pool down between choosing it and submitting to it ("cannot schedule new
        futures after shutdown").
        """
        for attempt in (0, 1):
            with self._lock:
                pool = self._executor()
                try:
                    return pool.submit(fn, *args)
                except BrokenProcessPool:
                    pass
            self.reset(pool)
        raise BrokenProcessPool("worker processes keep dying")

    def warm(self) -> None:
        """Start the worker processes now (they import numba and friends once)."""
        for _ in range(self.workers):
            self.submit(os.getpid)

    def reset(self, broken: ProcessPoolExecutor | None = None) -> None:
        """Drop a broken pool (the next :meth:`submit` starts a new one)."""
        with self._lock:
            if broken is None or self._pool is broken:
                pool, self._pool = self._pool, None
            else:
                return
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def _read(self) -> None:
        while True:
            try:
                item = self._reports.recv()
            except (EOFError, OSError, ValueError):
                return
            if item is None:
                return
            try:
                self.on_progress(*item)
            except Exception:  # a progress report must never kill the reader
                pass

    def close(self) -> None:
        """Stop the workers (jobs they hold are abandoned; the engine restarts them later)."""
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for p in processes:  # a worker deep in a mapping would finish it first: end it now
                try:
                    p.kill()
                except (OSError, AttributeError):
                    pass
            pool.shutdown(wait=True)  # reaps the processes and the pool's queues
        try:
            self._writer.send(None)
        except (OSError, ValueError):
            pass
        self._reader.join(2.0)
        for end in (self._writer, self._reports):
            try:
                end.close()
            except OSError:
                pass
