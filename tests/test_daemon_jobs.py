"""The job model (printerd.daemon.jobs): states, the transition table, the preparation rule."""

from __future__ import annotations

import pytest

from printerd.daemon.jobs import (ACTIVE_STATES, MAX_WORKER_DEATHS, TERMINAL_STATES, TRANSITIONS,
                                  IllegalTransition, JobState, JobStatus, Next, Preparation,
                                  after_preparation, check_transition, waits_for_operator)


def test_terminal_states_are_the_rfc_8011_ones_and_compare_as_keywords():
    assert TERMINAL_STATES == {"canceled", "aborted", "completed"}
    assert ACTIVE_STATES == {"pending", "pending-held", "processing", "processing-stopped"}
    assert JobState.PENDING == "pending" and "completed" in TERMINAL_STATES
    assert [s.ipp_enum for s in JobState] == [3, 4, 5, 6, 7, 8, 9]  # RFC 8011 5.3.7
    assert all(JobState(s).terminal for s in TERMINAL_STATES)


@pytest.mark.parametrize("state", sorted(TERMINAL_STATES))
def test_a_terminal_job_never_moves(state):
    for new in JobState:
        with pytest.raises(IllegalTransition, match=f"a {state} job cannot become {new}"):
            check_transition(state, new)


@pytest.mark.parametrize("old, new", [
    ("pending-held", "processing"),           # a held job is released first
    ("pending-held", "completed"),
    ("pending", "completed"),                  # never printed
    ("pending", "processing-stopped"),         # a condition stops only a job being worked on
    ("pending-held", "processing-stopped"),
])
def test_moves_that_skip_the_model_are_refused(old, new):
    with pytest.raises(IllegalTransition):
        check_transition(old, new)


def test_unknown_states_are_refused():
    with pytest.raises(IllegalTransition, match="not a job state"):
        check_transition("pending", "printing")
    with pytest.raises(IllegalTransition, match="not a job state"):
        check_transition("done", "pending")


@pytest.mark.parametrize("old, new", [
    ("pending-held", "pending"), ("pending", "pending-held"), ("pending", "processing"),
    ("processing", "processing-stopped"), ("processing-stopped", "processing"),
    ("processing", "pending"), ("processing", "completed"), ("processing-stopped", "canceled"),
    ("pending", "canceled"), ("pending-held", "canceled"), ("processing", "aborted"),
    ("processing", "pending-held"), ("processing-stopped", "pending-held"),  # its printer removed
])
def test_the_moves_the_daemon_makes_are_allowed(old, new):
    assert check_transition(old, new) == new


def test_every_active_state_can_end_canceled_or_aborted_and_stay_put():
    for state in ACTIVE_STATES:
        allowed = TRANSITIONS[JobState(state)]
        assert {JobState.CANCELED, JobState.ABORTED, JobState(state)} <= allowed


def test_named_constructors_give_the_journal_columns():
    assert JobStatus.queued().fields() == {"state": "pending", "state_reasons": ["job-queued"]}
    assert JobStatus.held().fields() == {"state": "pending-held", "state_reasons": ["job-hold-until-specified"]}
    assert JobStatus.aborted(["document-format-error"]).reasons == ("document-format-error",)
    assert JobStatus.of({"state": "pending-held", "state_reasons": ["job-incoming"]}) == JobStatus.incoming()
    assert JobStatus.of({"state": "pending-held", "state_reasons": ["job-hold-until-specified"]}) \
        != JobStatus.incoming()


def test_waits_for_operator_only_on_a_lost_sheet():
    assert waits_for_operator({"state": "processing-stopped", "state_reasons": ["media-jam"]})
    assert not waits_for_operator({"state": "processing-stopped", "state_reasons": ["media-empty"]})
    assert not waits_for_operator({"state": "processing", "state_reasons": ["media-jam"]})


def test_after_preparation():
    P = Preparation
    assert after_preparation(P.DONE, streaming=False) is Next.READY
    assert after_preparation(P.DONE, streaming=True) is Next.STREAMED
    assert after_preparation(P.BAD_DOCUMENT, streaming=False) is Next.ABORT
    assert after_preparation(P.FAILED, streaming=True) is Next.ABORT
    # a lost worker: again, until the document has killed MAX_WORKER_DEATHS of them
    assert after_preparation(P.WORKER_LOST, streaming=False, deaths=1) is Next.REQUEUE
    assert after_preparation(P.WORKER_LOST, streaming=True, deaths=1) is Next.PREPARE_AGAIN
    assert after_preparation(P.WORKER_LOST, streaming=True, deaths=MAX_WORKER_DEATHS) is Next.ABORT
    # not the job's fault: never aborted, whatever its deaths
    assert after_preparation(P.UNAVAILABLE, streaming=False, deaths=5) is Next.REQUEUE
    assert after_preparation(P.CANCELLED, streaming=True) is Next.PREPARE_AGAIN
    assert after_preparation(P.SPOOL_FULL, streaming=False) is Next.WAIT_FOR_SPACE
    # the daemon stopping took the worker: the journal keeps the job as it is
    assert after_preparation(P.WORKER_LOST, streaming=False, deaths=5, stopping=True) is Next.LEAVE
    assert after_preparation(P.UNAVAILABLE, streaming=True, stopping=True) is Next.LEAVE
    assert after_preparation(P.DONE, streaming=False, stopping=True) is Next.READY
