"""The job model: a job's states, its reasons and the moves between them, in one place.

A printerd job follows the IPP job model (RFC 8011 section 5.3.7, ``job-state`` and
``job-state-reasons``): a :class:`JobState` and a list of reason keywords. The engine, the
printer threads, the journal, the IPP front, the CLI and the CUPS backend all name states
through this module, so that "which states are final" and "what a queued job looks like"
have one answer. Standard library only: the client side (``printerctl``, the CUPS backend)
imports it without the daemon's dependencies.

The moves a job may make (:data:`TRANSITIONS`; ``docs/daemon.md``, "Jobs")::

    (IPP Create-Job) pending-held [job-incoming] --document--> pending [job-queued]
    pending [job-queued] --hold--> pending-held [job-hold-until-specified] --release--> pending
    pending --worker--> processing [job-transforming]   stage validating, mapping, halftoning
            --> processing [job-queued-for-marker]      separations ready, waiting for the printer
            --> processing [job-printing]               stage printing
            --> completed [job-completed-successfully]
    device condition --> processing-stopped [media-empty | marker-supply-empty | media-jam
                                             | door-open | printer-stopped]  --resume--> processing
    processing, processing-stopped --> pending [job-queued]   worker lost, separations missing
    spool full while preparing --> pending [spool-full]       prepared again once space is freed
    its printer gone from the config --> pending-held [printer-removed]   queued when it is back
    bad document --> aborted [document-format-error], message = the validator's one line
    cancel --> canceled [job-canceled-by-user]; any other failure --> aborted [aborted-by-system]

A terminal state (:data:`TERMINAL_STATES`) never changes again; :func:`check_transition`
refuses any move the table does not have (:class:`IllegalTransition`, a bug of the caller).

:func:`after_preparation` is the rule for what becomes of a job when its worker returns,
from the outcome of the preparation (:class:`Preparation`) and whether its printer is
already printing it (streaming).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import Enum, StrEnum
from typing import Any

__all__ = ["STAGE_SPANS", "JobState", "TERMINAL_STATES", "ACTIVE_STATES", "TRANSITIONS", "IllegalTransition",
           "check_transition", "JobStatus", "OPERATOR_REASONS", "PROCESSING_TO_STOP_POINT",
           "waits_for_operator", "is_terminal", "JobSettings", "PrepareRequest", "Preparation", "Next",
           "after_preparation", "MAX_WORKER_DEATHS"]


class JobState(StrEnum):
    """``job-state`` (RFC 8011 section 5.3.7); a ``str``, so it compares equal to its keyword."""

    PENDING = "pending"
    PENDING_HELD = "pending-held"
    PROCESSING = "processing"
    PROCESSING_STOPPED = "processing-stopped"
    CANCELED = "canceled"
    ABORTED = "aborted"
    COMPLETED = "completed"

    @property
    def ipp_enum(self) -> int:
        """The state's IPP enum value (3 ``pending`` ... 9 ``completed``)."""
        return _IPP_ENUMS[self]

    @property
    def terminal(self) -> bool:
        return self in TERMINAL_STATES


_IPP_ENUMS = {s: i for i, s in enumerate(JobState, start=3)}

#: States after which a job never changes again (plain strings: rows hold keywords).
TERMINAL_STATES: frozenset[str] = frozenset({JobState.CANCELED.value, JobState.ABORTED.value,
                                             JobState.COMPLETED.value})
#: States of a job that is not finished.
ACTIVE_STATES: frozenset[str] = frozenset(s.value for s in JobState) - TERMINAL_STATES

_S = JobState
#: state -> the states a job in it may move to (staying in an active state, with other
#: reasons, is a move too).
TRANSITIONS: Mapping[JobState, frozenset[JobState]] = {
    _S.PENDING: frozenset({_S.PENDING, _S.PENDING_HELD, _S.PROCESSING, _S.CANCELED, _S.ABORTED}),
    _S.PENDING_HELD: frozenset({_S.PENDING_HELD, _S.PENDING, _S.CANCELED, _S.ABORTED}),
    _S.PROCESSING: frozenset({_S.PROCESSING, _S.PROCESSING_STOPPED, _S.PENDING, _S.PENDING_HELD,
                              _S.COMPLETED, _S.CANCELED, _S.ABORTED}),
    _S.PROCESSING_STOPPED: frozenset({_S.PROCESSING_STOPPED, _S.PROCESSING, _S.PENDING, _S.PENDING_HELD,
                                      _S.COMPLETED, _S.CANCELED, _S.ABORTED}),
    _S.CANCELED: frozenset(),
    _S.ABORTED: frozenset(),
    _S.COMPLETED: frozenset(),
}
del _S


class IllegalTransition(ValueError):
    """A move the job model does not have (from a terminal state, or skipping a stage)."""


def check_transition(old: str, new: str) -> JobState:
    """The state ``new``, if a job in ``old`` may move to it.

    Raises
    ------
    IllegalTransition
        The move is not in :data:`TRANSITIONS`, or a state is not a job state.
    """
    try:
        before, after = JobState(old), JobState(new)
    except ValueError:
        raise IllegalTransition(f"not a job state: {old!r} -> {new!r}") from None
    if after not in TRANSITIONS[before]:
        raise IllegalTransition(f"a {before} job cannot become {after}")
    return after


def is_terminal(state: str) -> bool:
    return state in TERMINAL_STATES


#: Reasons of a job whose sheet the device failed (ribbon out, jam): it prints again only
#: after the operator's ``resume``.
OPERATOR_REASONS = frozenset({"marker-supply-empty", "media-jam"})
#: Added to a job's reasons while a cancel waits for its printer to drop it.
PROCESSING_TO_STOP_POINT = "processing-to-stop-point"


def waits_for_operator(row: Mapping[str, Any]) -> bool:
    """Whether the job ``row`` is stopped on a failed sheet, waiting for ``resume``."""
    return row["state"] == JobState.PROCESSING_STOPPED and bool(set(row["state_reasons"]) & OPERATOR_REASONS)


@dataclass(frozen=True)
class JobStatus:
    """A job's state with its reasons: what the journal's ``state``/``state_reasons`` hold.

    The named constructors are the pairs the daemon uses; :meth:`fields` gives the
    journal's columns.
    """

    state: JobState
    reasons: tuple[str, ...]

    def fields(self) -> dict[str, Any]:
        """``{"state": ..., "state_reasons": [...]}`` for :meth:`printerd.daemon.journal.Journal.update`."""
        return {"state": self.state.value, "state_reasons": list(self.reasons)}

    @classmethod
    def of(cls, row: Mapping[str, Any]) -> JobStatus:
        return cls(JobState(row["state"]), tuple(row["state_reasons"]))

    # pending
    @classmethod
    def queued(cls) -> JobStatus:
        """``pending [job-queued]``: waits for a worker."""
        return cls(JobState.PENDING, ("job-queued",))

    @classmethod
    def held(cls) -> JobStatus:
        """``pending-held [job-hold-until-specified]``: waits for ``release``."""
        return cls(JobState.PENDING_HELD, ("job-hold-until-specified",))

    @classmethod
    def waiting_for_space(cls) -> JobStatus:
        """``pending [spool-full]``: the spool's filesystem is full; prepared once space is freed."""
        return cls(JobState.PENDING, ("spool-full",))

    @classmethod
    def printer_removed(cls) -> JobStatus:
        """``pending-held [printer-removed]``: its printer is no longer in the config."""
        return cls(JobState.PENDING_HELD, ("printer-removed",))

    @classmethod
    def incoming(cls) -> JobStatus:
        """``pending-held [job-incoming]``: an IPP Create-Job job waiting for its document."""
        return cls(JobState.PENDING_HELD, ("job-incoming",))

    # processing
    @classmethod
    def transforming(cls) -> JobStatus:
        """``processing [job-transforming]``: validated, mapped and halftoned by a worker."""
        return cls(JobState.PROCESSING, ("job-transforming",))

    @classmethod
    def ready(cls) -> JobStatus:
        """``processing [job-queued-for-marker]``: separations ready, waiting for the printer."""
        return cls(JobState.PROCESSING, ("job-queued-for-marker",))

    @classmethod
    def printing(cls) -> JobStatus:
        """``processing [job-printing]``: its printer sends it."""
        return cls(JobState.PROCESSING, ("job-printing",))

    @classmethod
    def stopped(cls, reasons: Iterable[str]) -> JobStatus:
        """``processing-stopped [reasons]``: a device condition (``media-empty``, ...)."""
        return cls(JobState.PROCESSING_STOPPED, tuple(reasons))

    # terminal
    @classmethod
    def completed(cls) -> JobStatus:
        return cls(JobState.COMPLETED, ("job-completed-successfully",))

    @classmethod
    def canceled(cls) -> JobStatus:
        return cls(JobState.CANCELED, ("job-canceled-by-user",))

    @classmethod
    def aborted(cls, reasons: Iterable[str] = ("aborted-by-system",)) -> JobStatus:
        """``aborted [aborted-by-system]``, or ``[document-format-error]`` for a bad document."""
        return cls(JobState.ABORTED, tuple(reasons))


# --- a job's preparation ---------------------------------------------------------------------

#: Share of a job's whole progress each stage spans (``stage`` of the Job object).
STAGE_SPANS = {"queued": (0.0, 0.0), "validating": (0.0, 0.05), "mapping": (0.05, 0.45),
               "halftoning": (0.45, 0.6), "printing": (0.6, 1.0), "done": (1.0, 1.0)}


@dataclass(frozen=True)
class JobSettings:
    """What a job is prepared with, frozen from the config when it is accepted (a reload
    does not change a queued job; a restarted one prints the same dots).

    Attributes
    ----------
    inkset : str
        Ink-set name or file.
    dpi : int
        The printer's resolution.
    mapping, halftone : Mapping
        ``MapSettings.as_dict()`` and ``HalftoneSettings.as_dict()`` (``printerd.pipeline``).
    """

    inkset: str
    dpi: int
    mapping: Mapping[str, Any]
    halftone: Mapping[str, Any]

    def as_dict(self) -> dict[str, Any]:
        """The journal's ``settings`` column."""
        return {"inkset": self.inkset, "dpi": self.dpi, "mapping": dict(self.mapping),
                "halftone": dict(self.halftone)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> JobSettings:
        return cls(inkset=str(d["inkset"]), dpi=int(d["dpi"]), mapping=dict(d["mapping"]),
                   halftone=dict(d["halftone"]))


@dataclass(frozen=True)
class PrepareRequest:
    """Everything a job's preparation needs, as the journal and spool have it (what the
    engine hands an executor, ``printerd.daemon.executor``).

    Attributes
    ----------
    job_id : int
    document : str
        The document's path in the spool.
    title : str
        The job's title (names the document in messages).
    settings : JobSettings
    out_dir : str
        The separation folder to make (``spool/separations/<id>``).
    cancel_flag : str
        The file whose existence asks the job to stop.
    printing : bool
        The job's printer is printing it already (it follows the growing folder): it is being
        prepared again after its worker was lost, and must not wait for a cluster to return.
    """

    job_id: int
    document: str
    title: str
    settings: JobSettings
    out_dir: str
    cancel_flag: str
    printing: bool = False


# --- what becomes of a job when its worker returns -------------------------------------------

class Preparation(Enum):
    """How a job's preparation ended (the outcomes of ``printerd.daemon.executor``)."""

    DONE = "done"                    # the separation folder is complete
    BAD_DOCUMENT = "bad-document"    # the document (or a band of it) is invalid
    WORKER_LOST = "worker-lost"      # the worker process died under it
    UNAVAILABLE = "unavailable"      # the executor cannot run jobs now (not the job's fault)
    CANCELLED = "cancelled"          # its cancel flag appeared (the job was not canceled: requeued)
    SPOOL_FULL = "spool-full"        # the spool's filesystem is full: a condition to wait out
    FAILED = "failed"                # any other exception


class Next(Enum):
    """What the engine does with a job after its preparation (:func:`after_preparation`)."""

    READY = "ready"                  # processing [job-queued-for-marker]: its printer takes it
    STREAMED = "streamed"            # prepared; its printer, printing it already, goes on
    REQUEUE = "requeue"              # back to pending [job-queued]
    PREPARE_AGAIN = "prepare-again"  # streamed: prepared again (same bits); the print goes on
    WAIT_FOR_SPACE = "wait-for-space"  # pending [spool-full], or (streamed) prepared again once
                                       # space is freed while its print waits for the rows
    ABORT = "abort"                  # aborted (and dropped by its printer if it prints it)
    LEAVE = "leave"                  # the daemon stops: the journal keeps it for the next start


#: A document that kills its worker this often is aborted.
MAX_WORKER_DEATHS = 2

_AFTER: Mapping[tuple[Preparation, bool], Next] = {
    (Preparation.DONE, False): Next.READY,
    (Preparation.DONE, True): Next.STREAMED,
    (Preparation.BAD_DOCUMENT, False): Next.ABORT,
    (Preparation.BAD_DOCUMENT, True): Next.ABORT,
    (Preparation.WORKER_LOST, False): Next.REQUEUE,
    (Preparation.WORKER_LOST, True): Next.PREPARE_AGAIN,
    (Preparation.UNAVAILABLE, False): Next.REQUEUE,
    (Preparation.UNAVAILABLE, True): Next.PREPARE_AGAIN,
    (Preparation.CANCELLED, False): Next.REQUEUE,
    (Preparation.CANCELLED, True): Next.PREPARE_AGAIN,
    (Preparation.SPOOL_FULL, False): Next.WAIT_FOR_SPACE,
    (Preparation.SPOOL_FULL, True): Next.WAIT_FOR_SPACE,
    (Preparation.FAILED, False): Next.ABORT,
    (Preparation.FAILED, True): Next.ABORT,
}


def after_preparation(outcome: Preparation, *, streaming: bool, deaths: int = 0,
                      stopping: bool = False) -> Next:
    """What becomes of a job whose preparation ended with ``outcome``.

    Parameters
    ----------
    outcome : Preparation
    streaming : bool
        Its printer follows the growing folder already (or, after a restart, it waits for
        the operator's resume): the job keeps its state and only its folder is redone.
    deaths : int
        Worker deaths of this job so far, this one included (:data:`MAX_WORKER_DEATHS`).
    stopping : bool
        The daemon is stopping: a lost worker or executor is the stop's doing, not the job's.
    """
    if stopping and outcome in (Preparation.WORKER_LOST, Preparation.UNAVAILABLE):
        return Next.LEAVE
    if outcome is Preparation.WORKER_LOST and deaths >= MAX_WORKER_DEATHS:
        return Next.ABORT
    return _AFTER[outcome, streaming]
