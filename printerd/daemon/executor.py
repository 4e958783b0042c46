"""Where jobs are prepared: one interface, local worker processes or a Dask cluster.

The engine hands each job's preparation (validate, map, halftone into the job's separation
folder in the spool) to an :class:`Executor` and learns the outcome from the returned
:class:`concurrent.futures.Future`:

==============================  ==========================================================
result                          a :class:`~printerd.daemon.workers.PrepareResult`; the
                                separation folder is complete in the spool
``BadDocument``                 the document is invalid: the job is aborted
``printerd.pipeline.Cancelled`` the job's cancel flag appeared
:class:`WorkerLost`             the process preparing the job died (OOM killer, SIGKILL):
                                the job is prepared again, and aborted if it keeps killing
                                its worker
:class:`ExecutorUnavailable`    the executor cannot run jobs now (the Dask scheduler went
                                away): the job goes back to pending with the reason; no
                                worker death is counted
any other exception             the job is aborted with its one line
==============================  ==========================================================

Two implementations: :class:`LocalExecutor` here (the default: the warm forkserver pool of
:mod:`.workers`) and :class:`~printerd.daemon.dask_executor.DaskExecutor` (``[workers] dask``
in the config); :func:`printerd.daemon.executors.make_executor` picks one from the config.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Callable
from concurrent.futures import CancelledError, Future
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .jobs import PrepareRequest
from .workers import WorkerPool, prepare_job

__all__ = ["Executor", "LocalExecutor", "PrepareRequest", "WorkerLost", "ExecutorUnavailable", "ProgressSink"]

log = logging.getLogger("printerd.executor")

#: ``on_progress(job_id, stage, fraction, detail)``
ProgressSink = Callable[[int, str, float, str], None]


class WorkerLost(Exception):
    """The worker process preparing the job died under it."""


class ExecutorUnavailable(Exception):
    """The executor cannot prepare jobs now; ``str()`` says why (one line)."""


class Executor(abc.ABC):
    """Prepares jobs somewhere; see the module docstring for the outcomes of a job.

    Attributes
    ----------
    kind : str
        ``"local"`` or ``"dask"`` (shown by ``printerctl status``).
    """

    kind: str = ""

    @property
    @abc.abstractmethod
    def capacity(self) -> int:
        """Jobs prepared at a time (the engine starts no more than this)."""

    @abc.abstractmethod
    def start(self) -> None:
        """Start the workers (or connect to them) now, so the first job does not wait."""

    @abc.abstractmethod
    def submit(self, request: PrepareRequest) -> Future:
        """Start preparing a job; the future's outcomes are in the module docstring.

        Raises
        ------
        ExecutorUnavailable
            Nothing can run now (the job stays pending, with the reason).
        """

    def check_settings(self, config: Any) -> None:
        """Check ``config``'s settings (:func:`printerd.daemon.config.check_settings`, raising
        its ConfigError) where the pipeline's libraries are loaded; by default here."""
        from .config import check_settings

        check_settings(config)

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """``{"kind", "state", "workers": [...], "message", ...}`` for ``GET /v1/status``."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop; jobs being prepared are abandoned (the next start prepares them again)."""


def _relay(inner: Future, on_lost: Callable[[], None]) -> Future:
    """A future with ``inner``'s outcome, a broken pool turned into :class:`WorkerLost`."""
    outer: Future = Future()
    outer.set_running_or_notify_cancel()

    def done(f: Future) -> None:
        try:
            outer.set_result(f.result())
        except (BrokenProcessPool, CancelledError) as exc:
            on_lost()
            outer.set_exception(WorkerLost(f"the worker process died ({type(exc).__name__})"))
        except BaseException as exc:  # noqa: BLE001 - handed on, judged by the engine
            outer.set_exception(exc)

    inner.add_done_callback(done)
    return outer


class LocalExecutor(Executor):
    """The warm forkserver pool of :class:`~printerd.daemon.workers.WorkerPool`.

    Parameters
    ----------
    workers : int
        Worker processes (each prepares one job at a time).
    on_progress : callable
        ``on_progress(job_id, stage, fraction, detail)`` (from a reader thread).
    """

    kind = "local"

    def __init__(self, workers: int, on_progress: ProgressSink) -> None:
        self.workers = int(workers)
        self.pool = WorkerPool(self.workers, on_progress)
        self.note = ""  # why this executor runs instead of the one configured, if it does

    @property
    def capacity(self) -> int:
        return self.workers

    def start(self) -> None:
        self.pool.warm()

    def submit(self, request: PrepareRequest) -> Future:
        try:
            inner = self.pool.submit(prepare_job, request)
        except (BrokenProcessPool, RuntimeError) as exc:
            raise ExecutorUnavailable(f"no worker process: {exc}") from None
        return _relay(inner, self.pool.reset)

    def check_settings(self, config: Any) -> None:
        """In a worker process (it has imported the pipeline already; the daemon has not)."""
        from .config import check_settings

        try:
            future = self.pool.submit(check_settings, config)
            future.result(timeout=600)
        except (BrokenProcessPool, CancelledError, RuntimeError, TimeoutError):
            super().check_settings(config)  # no worker to ask: here

    def processes(self) -> list[Any]:
        """The live worker processes (``multiprocessing.Process``)."""
        pool = self.pool._pool
        return list((getattr(pool, "_processes", None) or {}).values()) if pool is not None else []

    def describe(self) -> dict[str, Any]:
        workers = [{"name": f"local-{i}", "pid": p.pid, "alive": p.is_alive()}
                   for i, p in enumerate(self.processes())]
        return {"kind": self.kind, "state": "running", "processes": self.workers, "workers": workers,
                "message": self.note}

    def close(self) -> None:
        self.pool.close()
