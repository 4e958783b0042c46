"""The ``printerd`` CUPS backend (backend(7)): hands a CUPS job to the daemon and follows it.

cupsd runs the backend as ``lp`` (it is installed with mode 0755) in one of two ways:

- with no arguments (``lpinfo -v``, the web UI's "Add Printer"): print one device line per
  printer the daemon has, ``direct printerd:/NAME "MODEL" "printerd NAME" "IEEE-1284 id"``;
- with ``job user title copies options [file]`` and ``DEVICE_URI=printerd:/NAME``: send the
  document (the file, or stdin) to the daemon with ``origin=cups:JOB``, the CUPS user as the
  requesting user and the title, then follow the job's event stream until it ends, relaying
  to cupsd on stderr:

  - ``STATE: +REASON`` / ``STATE: -REASON`` for the printer's conditions (``media-empty`` is
    sent as ``media-empty-error`` while the job is stopped on it, ``-warning`` otherwise),
  - ``ATTR: marker-levels=... marker-names=... marker-colors=... marker-types=...`` for the
    inks,
  - ``INFO:`` for the job's stage and progress, ``PAGE: 1 1`` for each printed copy,
  - ``ERROR:`` with the daemon's one-line reason when the job fails.

Exit status (backend(7)): :data:`CUPS_BACKEND_OK` when the daemon completed the job;
:data:`CUPS_BACKEND_RETRY` when the daemon is not running or went away (CUPS keeps the job and
tries again; a retried job finds its daemon job by origin and is never printed twice);
:data:`CUPS_BACKEND_STOP` when the job stayed stopped on an operator condition longer than the
device URI's ``operator-timeout`` (seconds, default :data:`OPERATOR_TIMEOUT`; checked at each event
and each of the daemon's heartbeats, every 15 s); the queue stops
and resumes the same daemon job when enabled again; :data:`CUPS_BACKEND_FAILED` when the daemon
refused or aborted the job (a bad document), which the queue's ``abort-job`` error policy
turns into an aborted CUPS job; :data:`CUPS_BACKEND_CANCEL` when the job was canceled at the
daemon, or on SIGTERM (the job was canceled in CUPS), after canceling the daemon's job.

This module talks to the daemon only through :mod:`printerd.client`, and imports nothing
outside the standard library besides it: cupsd may run it with the system's Python.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import urllib.parse
from collections.abc import Iterable, Sequence
from typing import IO, Any

__all__ = [
    "CUPS_BACKEND_OK", "CUPS_BACKEND_FAILED", "CUPS_BACKEND_AUTH_REQUIRED", "CUPS_BACKEND_HOLD",
    "CUPS_BACKEND_STOP", "CUPS_BACKEND_CANCEL", "CUPS_BACKEND_RETRY", "CUPS_BACKEND_RETRY_CURRENT",
    "OPERATOR_TIMEOUT", "SCHEME", "device_lines", "parse_device_uri", "main",
]

CUPS_BACKEND_OK = 0
CUPS_BACKEND_FAILED = 1
CUPS_BACKEND_AUTH_REQUIRED = 2
CUPS_BACKEND_HOLD = 3
CUPS_BACKEND_STOP = 4
CUPS_BACKEND_CANCEL = 5
CUPS_BACKEND_RETRY = 6
CUPS_BACKEND_RETRY_CURRENT = 7

#: The device URI scheme, and the backend's file name in ServerBin/backend.
SCHEME = "printerd"

#: Seconds a job may stay stopped on an operator condition (paper out, ...) before the backend
#: gives the job back to CUPS with CUPS_BACKEND_STOP (the queue stops; enabling it resumes).
OPERATOR_TIMEOUT = 3600.0

#: Daemon reasons that are CUPS's own business or no condition at all.
_NOT_RELAYED = {"none", "paused", "moving-to-paused"}


class _Cancelled(BaseException):
    """SIGTERM arrived: the job was canceled in CUPS (or cupsd is stopping)."""


class _Usage(Exception):
    """The device URI or the arguments are not what cupsd passes."""


def _say(kind: str, text: str) -> None:
    """One message to cupsd on stderr (one line: cupsd reads line by line)."""
    line = " ".join(str(text).split())
    sys.stderr.write(f"{kind}: {line}\n")
    sys.stderr.flush()


def _quote(text: str) -> str:
    """A device-line string: double-quoted, with the quote and backslash escaped."""
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _attr_value(values: Iterable[object]) -> str:
    """An ``ATTR:`` list value (cupsParseOptions syntax): comma-separated, each quoted if needed."""
    out = []
    for v in values:
        s = str(v)
        if not s or any(c in s for c in " ,'\"\\\t"):
            s = "'" + s.replace("\\", "\\\\").replace("'", "\\'") + "'"
        out.append(s)
    return ",".join(out)


def parse_device_uri(uri: str) -> dict[str, Any]:
    """``printerd:/NAME[?operator-timeout=SECONDS]`` -> ``{"printer": NAME, "operator_timeout": s}``.

    ``printerd:///NAME`` is accepted as well. Raises :class:`ValueError` naming what is wrong.
    """
    parts = urllib.parse.urlsplit(uri)
    if parts.scheme != SCHEME:
        raise ValueError(f"device URI {uri!r} is not a {SCHEME}: URI")
    if parts.netloc:
        raise ValueError(f"device URI {uri!r}: write {SCHEME}:/NAME (no host)")
    name = urllib.parse.unquote(parts.path.lstrip("/"))
    if not name or "/" in name:
        raise ValueError(f"device URI {uri!r}: expected {SCHEME}:/PRINTER")
    result: dict[str, Any] = {"printer": name, "operator_timeout": OPERATOR_TIMEOUT}
    for key, value in urllib.parse.parse_qsl(parts.query, keep_blank_values=True):
        if key == "operator-timeout":
            try:
                seconds = float(value)
            except ValueError:
                seconds = -1.0
            if not seconds > 0 or seconds != seconds:
                raise ValueError(f"device URI {uri!r}: operator-timeout must be a positive number of seconds")
            result["operator_timeout"] = seconds
        else:
            raise ValueError(f"device URI {uri!r}: unknown option {key!r}")
    return result


def device_uri(printer: str) -> str:
    """The device URI of a daemon printer."""
    return f"{SCHEME}:/" + urllib.parse.quote(printer, safe="")


def device_lines(printers: Sequence[dict]) -> list[str]:
    """The ``lpinfo -v`` lines for the daemon's printers (backend(7) device discovery)."""
    lines = []
    for p in printers:
        name = str(p["name"])
        model = p.get("model") or "printerd printer"
        ident = p.get("ieee1284_id") or f"MFG:printerd;MDL:{name};CMD:PRINTERD;"
        lines.append(f"direct {device_uri(name)} {_quote(model)} {_quote('printerd ' + name)} "
                     f"{_quote(ident)} {_quote('')}")
    return lines


# -- the daemon --------------------------------------------------------------------------

def _client():
    from printerd.client import Client

    return Client(os.environ.get("PRINTERD_SOCKET") or None)


def _unreachable(exc: BaseException) -> bool:
    from printerd.client import DaemonUnreachable

    return isinstance(exc, (DaemonUnreachable, ConnectionError, FileNotFoundError))


def _error_message(exc: BaseException) -> str:
    message = getattr(exc, "message", None) or str(exc) or type(exc).__name__
    return " ".join(str(message).split())


# -- relaying ----------------------------------------------------------------------------

def _marker_level(level: object) -> int:
    """An ink's level for CUPS's marker-levels: percent, or -1 for unknown (the daemon's null)."""
    if isinstance(level, bool) or not isinstance(level, (int, float)) or level != level:
        return -1
    return max(0, min(100, int(level)))


class _Relay:
    """Turns the daemon's job and printer objects into cupsd's stderr messages, once each."""

    def __init__(self) -> None:
        self.reasons: set[str] = set()
        self.markers: str | None = None
        self.info: str | None = None

    def printer(self, printer: dict, stopped: bool) -> None:
        wanted = set()
        for reason in printer.get("state_reasons") or ():
            reason = str(reason)
            if reason in _NOT_RELAYED:
                continue
            if not reason.endswith(("-report", "-warning", "-error")):
                reason += "-error" if stopped else "-warning"
            wanted.add(reason)
        if printer.get("connected") is False:
            wanted.add("offline-report")
        self.set_reasons(wanted)
        inks = printer.get("inks") or []
        if inks:
            markers = " ".join([
                "marker-levels=" + _attr_value(_marker_level(i.get("level")) for i in inks),
                "marker-names=" + _attr_value(i.get("name", "") for i in inks),
                "marker-colors=" + _attr_value(i.get("color", "none") for i in inks),
                "marker-types=" + _attr_value(i.get("type", "ink") for i in inks),
            ])
            if markers != self.markers:
                self.markers = markers
                _say("ATTR", markers)

    def set_reasons(self, wanted: set[str]) -> None:
        changes = [f"-{r}" for r in sorted(self.reasons - wanted)] + [f"+{r}" for r in sorted(wanted - self.reasons)]
        if changes:
            _say("STATE", " ".join(changes))
        self.reasons = wanted

    def job(self, job: dict, copy: int, copies: int) -> None:
        stage = job.get("stage") or job.get("state") or ""
        detail = job.get("stage_detail") or ""
        progress = job.get("progress")
        text = f"printerd job {job.get('id')}: {stage}"
        if detail:
            text += f", {detail}"
        if isinstance(progress, (int, float)):
            text += f" ({100 * float(progress):.0f}%)"
        if copies > 1:
            text += f", copy {copy} of {copies}"
        if job.get("state") in ("processing-stopped", "pending-held") and job.get("message"):
            text += f": {job['message']}"
        if text != self.info:
            self.info = text
            _say("INFO", text)


# -- the job -----------------------------------------------------------------------------

class _Backend:
    def __init__(self, cups_job: str, user: str, title: str, copies: int, options: str,
                 uri: dict[str, Any]) -> None:
        self.cups_job, self.user, self.title = cups_job, user, title
        self.copies, self.options, self.uri = copies, options, uri
        self.printer = uri["printer"]
        self.relay = _Relay()
        self.daemon_job: int | None = None  # the daemon job being followed, to cancel on SIGTERM
        self.created = _option_number(options, "time-at-creation")

    def origin(self, copy: int) -> str:
        return f"cups:{self.cups_job}" if copy == 1 else f"cups:{self.cups_job}:{copy}"

    def existing(self, client, origin: str) -> dict | None:
        """The daemon job an earlier run of this CUPS job submitted (a retry), or None."""
        try:
            jobs = client.jobs(all=True, printer=self.printer)
        except Exception as exc:  # noqa: BLE001 - an old daemon without the filter: resubmit
            if _unreachable(exc):
                raise
            return None
        if isinstance(jobs, dict):
            jobs = jobs.get("jobs", [])
        for job in sorted(jobs, key=lambda j: j.get("id", 0), reverse=True):
            if job.get("origin") != origin:
                continue
            # CUPS job ids restart with a fresh scheduler: a job from before this CUPS job
            # was created is someone else's.
            if self.created is not None and float(job.get("created") or 0) < self.created - 1:
                continue
            if job.get("state") == "aborted" and "document-format-error" not in (job.get("state_reasons") or []):
                return None  # it failed on an earlier attempt (the daemon went away): anew
            return job  # a refused document stays refused: the retry follows it to its end
        return None

    def run(self, document: IO[bytes], seekable: bool) -> int:
        client = _client()
        for copy in range(1, self.copies + 1):
            origin = self.origin(copy)
            job = self.existing(client, origin)
            if job is None:
                if copy > 1 and seekable:
                    document.seek(0)
                # SIGTERM waits until the job's id is known, so that it can be canceled.
                signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
                try:
                    # IPP names stay under the API's limits (255 octets); a title from a
                    # filter chain may not, and a long title must not fail the job.
                    job = client.submit(document, printer=self.printer, title=self.title[:255],
                                        user=self.user, origin=origin)
                    self.daemon_job = int(job["id"])
                except Exception as exc:  # noqa: BLE001 - classified below
                    if _unreachable(exc):
                        raise
                    status = getattr(exc, "status", None)
                    if status == 503:
                        _say("INFO", f"printerd is not accepting jobs: {_error_message(exc)}")
                        return CUPS_BACKEND_RETRY
                    _say("ERROR", f"printerd refused the document: {_error_message(exc)}")
                    return CUPS_BACKEND_FAILED
                finally:
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
                _say("INFO", f"sent to printerd as job {job.get('id')} on {self.printer}")
            else:
                _say("INFO", f"following printerd job {job.get('id')} sent earlier for this job")
            self.daemon_job = int(job["id"])
            status = self.follow(client, job, copy)
            self.daemon_job = None
            if status != CUPS_BACKEND_OK:
                return status
            _say("PAGE", "1 1")
        return CUPS_BACKEND_OK

    def follow(self, client, job: dict, copy: int) -> int:
        """Follow the daemon's job to its end; the exit status for it."""
        from printerd.client import TERMINAL_JOB_STATES

        stopped_since: float | None = None
        printer: dict | None = None
        while True:
            # Heartbeats too: while a job waits for an operator nothing else arrives, and the
            # operator timeout must still be noticed.
            for event in client.events(job=job["id"], printer=self.printer, heartbeats=True):
                if event.get("type") == "printer" and event.get("printer"):
                    printer = event["printer"]
                elif event.get("type") == "job" and event.get("job"):
                    job = event["job"]
                elif event.get("type") != "heartbeat":
                    continue
                state = job.get("state")
                stopped = state == "processing-stopped"
                if printer is not None:
                    self.relay.printer(printer, stopped)
                self.relay.job(job, copy, self.copies)
                if state in TERMINAL_JOB_STATES:
                    return self.ended(job)
                if stopped:
                    stopped_since = stopped_since or time.monotonic()
                    if time.monotonic() - stopped_since > self.uri["operator_timeout"]:
                        _say("ERROR", f"printerd job {job['id']} needs an operator: "
                                      f"{job.get('message') or 'stopped'}; the queue stops until it is enabled")
                        return CUPS_BACKEND_STOP
                else:
                    stopped_since = None
            # The stream ended without a terminal state (the daemon closes it after one,
            # and may close it on its own): look once, then follow again.
            job = client.job(job["id"])
            if job.get("state") in TERMINAL_JOB_STATES:
                self.relay.job(job, copy, self.copies)
                return self.ended(job)

    def ended(self, job: dict) -> int:
        state = job.get("state")
        message = job.get("message") or ", ".join(job.get("state_reasons") or ()) or state
        if state == "completed":
            return CUPS_BACKEND_OK
        if state == "canceled":
            _say("INFO", f"printerd job {job['id']} was canceled at the daemon: {message}")
            return CUPS_BACKEND_CANCEL
        _say("ERROR", f"printerd job {job['id']} aborted: {message}")
        return CUPS_BACKEND_FAILED

    def cancel(self) -> None:
        """SIGTERM: cancel the daemon's job, if one is being followed."""
        if self.daemon_job is None:
            return
        try:
            _client().cancel(self.daemon_job)
            _say("INFO", f"canceled printerd job {self.daemon_job}")
        except Exception as exc:  # noqa: BLE001 - report and exit anyway
            _say("ERROR", f"could not cancel printerd job {self.daemon_job}: {_error_message(exc)}")


def _option_number(options: str, name: str) -> float | None:
    for word in options.split():
        key, _, value = word.partition("=")
        if key == name:
            try:
                return float(value)
            except ValueError:
                return None
    return None


def _on_sigterm(signum, frame) -> None:
    raise _Cancelled()


def _list_devices() -> int:
    try:
        printers = _client().printers()
    except Exception as exc:  # noqa: BLE001 - discovery finds nothing rather than failing
        _say("DEBUG", f"printerd: no devices listed: {_error_message(exc)}")
        return CUPS_BACKEND_OK
    if isinstance(printers, dict):
        printers = printers.get("printers", [])
    for line in device_lines(printers):
        print(line)
    sys.stdout.flush()
    return CUPS_BACKEND_OK


def _check() -> int:
    """``printerd --check``: what ``printerd cups install`` runs as lp to prove it can."""
    import printerd.client  # noqa: F401 - the import is the check

    try:
        printers = _client().printers()
        reach = f"daemon reachable, {len(printers.get('printers', []) if isinstance(printers, dict) else printers)} printer(s)"
    except Exception as exc:  # noqa: BLE001 - --check reports any failure to reach the daemon, in one line
        reach = f"daemon not reachable: {_error_message(exc)}"
    print(f"printerd backend: uid {os.getuid()}, python {sys.version.split()[0]}, {reach}")
    return CUPS_BACKEND_OK


def main(argv: Sequence[str] | None = None) -> int:
    """The backend's entry point; ``argv`` without the program name (cupsd's argv[1:])."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        return _list_devices()
    if args == ["--check"]:
        return _check()
    if len(args) not in (5, 6):
        print(f"Usage: {SCHEME} job-id user title copies options [file]", file=sys.stderr)
        return CUPS_BACKEND_FAILED
    cups_job, user, title, copies_text, options = args[:5]
    try:
        uri = parse_device_uri(os.environ.get("DEVICE_URI", ""))
    except ValueError as exc:
        _say("ERROR", str(exc))
        return CUPS_BACKEND_FAILED
    copies = int(copies_text) if copies_text.isascii() and copies_text.isdigit() else 0
    if copies < 1:
        _say("ERROR", f"copies must be a positive integer, not {copies_text!r}")
        return CUPS_BACKEND_FAILED
    backend = _Backend(cups_job, user, title, copies, options, uri)
    signal.signal(signal.SIGTERM, _on_sigterm)
    # A file written to a closed stderr (cupsd gone) must not turn into a traceback.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    document: IO[bytes]
    try:
        if len(args) == 6:
            try:
                document = open(args[5], "rb")
            except OSError as exc:
                _say("ERROR", f"cannot read the print file: {exc.strerror or exc}")
                return CUPS_BACKEND_FAILED
            seekable = True
        else:
            document, seekable = sys.stdin.buffer, False
            if copies > 1:  # stdin is read once: keep it for the later copies
                import io

                document, seekable = io.BytesIO(document.read()), True
        with document:
            return backend.run(document, seekable)
    except _Cancelled:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        backend.cancel()
        return CUPS_BACKEND_CANCEL
    except Exception as exc:  # noqa: BLE001 - never a traceback in CUPS's log
        if _unreachable(exc):
            where = getattr(exc, "path", None) or os.environ.get("PRINTERD_SOCKET", "its socket")
            why = getattr(exc, "reason", None) or _error_message(exc)
            _say("INFO", f"printerd is not reachable at {where} ({why}): CUPS will retry the job")
            return CUPS_BACKEND_RETRY
        _say("ERROR", f"printerd backend: {type(exc).__name__}: {_error_message(exc)}")
        return CUPS_BACKEND_FAILED
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if backend.relay.reasons:
            backend.relay.set_reasons(set())


if __name__ == "__main__":
    sys.exit(main())
