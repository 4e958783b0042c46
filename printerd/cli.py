"""``printerctl``: the operator's command line.

``validate`` and ``proof`` work on files alone; the other commands talk to the daemon over
its socket (:mod:`printerd.client`, ``--socket`` or ``PRINTERD_SOCKET``): ``status``,
``jobs``, ``submit``, ``cancel``, ``hold``, ``release``, ``pause``, ``resume``, ``inks``.
Each prints a table for people, or JSON with ``--json``.

Subcommands are registered in :data:`SUBCOMMANDS` (name -> function adding its parser), so
commands in other modules slot in beside these.

Exit status (:data:`EXIT_OK` ...):

- 0: done (``submit --wait``: the job completed).
- 1: failure: the daemon refused (403 not yours, 409 not in a state for it, 503 shutting
  down), a waited-for job ended aborted or canceled, or an unexpected error (reported in
  one line, never a traceback).
- 2: bad input: usage, a file that cannot be read, a document the daemon refuses as
  malformed or too large (400, 413), no such job or printer (404).
- 69 (``EX_UNAVAILABLE``): the daemon is not reachable; the message says how to start it.
- 130: interrupted (a job already submitted keeps going).
"""

from __future__ import annotations

import signal
import sys


def _interrupted_while_loading(signum: int, frame: object) -> None:
    """Ctrl-C while this module's imports load: exit 130 quietly, not with a traceback."""
    sys.stderr.write("printerctl: interrupted\n")
    sys.stderr.flush()
    import os as _os

    _os._exit(130)


# The imports below take a noticeable part of a second; a Ctrl-C in them would print a
# KeyboardInterrupt traceback from the console script. The handler is Python's own again
# at the end of this module, and main() reports an interrupt itself from its first line.
_LOADING = signal.getsignal(signal.SIGINT) is signal.default_int_handler
if _LOADING:
    signal.signal(signal.SIGINT, _interrupted_while_loading)

import argparse
import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from printerd import __version__
from printerd.daemon.jobs import JobState

__all__ = ["EXIT_OK", "EXIT_FAILURE", "EXIT_BAD_INPUT", "EXIT_UNAVAILABLE", "EXIT_INTERRUPTED",
           "SUBCOMMANDS", "build_parser", "main"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2
EXIT_UNAVAILABLE = 69  # sysexits.h EX_UNAVAILABLE: the daemon is not reachable
EXIT_INTERRUPTED = 130


class CommandError(Exception):
    """Bad input to a subcommand: reported as one line and exit status 2."""


@contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """Silence file descriptor 2 while image decoders run.

    libpng and friends print their own complaints ("libpng error: IHDR: CRC error") straight to
    fd 2; the error that matters comes back as an exception and is reported as one line.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _validate(args: argparse.Namespace) -> int:
    from gamut.document import DocumentError, load

    try:
        with _native_stderr_silenced(), load(args.file) as doc:
            lines, info = doc.summary(), doc.info()
    except DocumentError as exc:
        raise CommandError(str(exc)) from None
    except OSError as exc:
        raise CommandError(f"{args.file}: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        # A file name that is not UTF-8 arrives with surrogate escapes, which a strict UTF-8
        # stdout cannot encode: show them as escapes rather than fail on a good document.
        text = "\n".join(lines + [f"{args.file}: OK"])
        print(text.encode("utf-8", "backslashreplace").decode("utf-8"))
    return EXIT_OK


def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check an svBRDF document and summarise it",
                       description="Read an .svbrdf document, check its manifest, members and every "
                                   "pixel value, and print its size, resolution, form and materials.")
    p.add_argument("file", help="the .svbrdf document")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_validate)


# --------------------------------------------------------------------------- daemon commands
class _Refused(Exception):
    """The daemon refused: reported as one line; exit 2 for bad input (400/404/413), else 1."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.exit = EXIT_BAD_INPUT if status in (400, 404, 413) else EXIT_FAILURE


def _client(args: argparse.Namespace):
    from printerd.client import Client

    return Client(getattr(args, "socket", None))


def _call(fn: Callable, *a, **kw):
    """``fn(*a, **kw)`` with the daemon's refusals as :class:`_Refused`."""
    from printerd.client import ApiError

    try:
        return fn(*a, **kw)
    except ApiError as exc:
        raise _Refused(exc.message or exc.code, exc.status) from None


def _count(n: int, noun: str) -> str:
    """``1 job``, ``2 jobs``."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _print_json(value) -> None:
    print(json.dumps(value, indent=2))


def _table(rows: list[list[object]], header: list[str]) -> str:
    """A plain text table: columns padded to their widest cell, control characters escaped."""
    cells = [header] + [[_one_line("" if c is None else str(c)) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in cells)


def _reasons(obj: dict) -> str:
    reasons = [r for r in obj.get("state_reasons") or [] if r != "none"]
    return ",".join(reasons) or "-"


def _duration(seconds: float) -> str:
    seconds = int(seconds)
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60} min"


def _size(n: int | None) -> str:
    if n is None:
        return "-"
    size: float = n
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1000 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000
    return str(size)


def _printers_table(printers: list[dict]) -> str:
    rows = [[p.get("name"), p.get("state"), _reasons(p), p.get("current_job") or "-", p.get("queued_jobs", 0),
             p.get("inkset"), p.get("dpi"), p.get("state_message") or ""] for p in printers]
    return _table(rows, ["PRINTER", "STATE", "REASONS", "JOB", "QUEUED", "INKSET", "DPI", "MESSAGE"])


def _printer_details(p: dict) -> str:
    def yes(v) -> str:
        return "yes" if v else "no"

    media = p.get("media") or {}
    size = (f", {media['width_mm']:g} x {media['height_mm']:g} mm"
            if media.get("width_mm") and media.get("height_mm") else "")
    lines = [
        f"printer:   {p.get('name')} ({p.get('model', '')})",
        f"device:    {p.get('device', '')}",
        f"state:     {p.get('state')} ({_reasons(p)})" + (f": {p['state_message']}" if p.get("state_message") else ""),
        f"accepting: {yes(p.get('accepting'))}   paused: {yes(p.get('paused'))}   "
        f"connected: {yes(p.get('connected'))}",
        f"inkset:    {p.get('inkset')} at {p.get('dpi')} dpi",
        f"media:     {'ready' if media.get('ready') else 'not ready'}{size}",
        f"job:       {p.get('current_job') or '-'} ({p.get('queued_jobs', 0)} queued)",
    ]
    return "\n".join(_one_line(line) for line in lines) + "\n\n" + _inks_table([p])


def _inks_table(printers: list[dict]) -> str:
    rows = [[p.get("name"), ink.get("name"), f"{ink.get('level')} %" if ink.get("level") is not None else "?",
             ink.get("type", ""), ink.get("color", "")] for p in printers for ink in p.get("inks") or []]
    lines = [_table(rows, ["PRINTER", "INK", "LEVEL", "TYPE", "COLOR"])] if rows else []
    unknown = [str(p.get("name")) for p in printers if not p.get("inks")]
    if unknown:  # a printer still connecting has not reported its ribbons yet
        lines.append(_one_line(f"no ink levels known yet for {', '.join(unknown)} (not connected?)"))
    return "\n".join(lines)


def _job_line(job: dict) -> str:
    text = f"job {job.get('id')} on {job.get('printer')}: {job.get('state')}"
    if _reasons(job) != "-":
        text += f" ({_reasons(job)})"
    if job.get("message"):
        text += f": {job['message']}"
    return _one_line(text)


def _jobs_table(jobs: list[dict]) -> str:
    def title(t: str) -> str:
        return t if len(t) <= 32 else t[:31] + "…"

    rows = [[j.get("id"), j.get("printer"), j.get("owner"), title(j.get("title") or ""), _when(j.get("created")),
             j.get("state"), j.get("stage"), f"{100 * (j.get('progress') or 0):.0f} %", _size(j.get("size")),
             _reasons(j), j.get("message") or ""] for j in jobs]
    return _table(rows, ["ID", "PRINTER", "OWNER", "TITLE", "SUBMITTED", "STATE", "STAGE", "DONE", "SIZE",
                         "REASONS", "MESSAGE"])


def _when(timestamp: float | None) -> str:
    """A job's time in local time: ``HH:MM:SS`` today, else ``YYYY-MM-DD HH:MM``."""
    if not timestamp:
        return "-"
    import time

    moment = time.localtime(timestamp)
    if time.strftime("%Y-%m-%d", moment) == time.strftime("%Y-%m-%d"):
        return time.strftime("%H:%M:%S", moment)
    return time.strftime("%Y-%m-%d %H:%M", moment)


def _status(args: argparse.Namespace) -> int:
    client = _client(args)
    if args.printer:
        printer = _call(client.printer, args.printer)
        if args.json:
            _print_json(printer)
        else:
            print(_printer_details(printer))
        return EXIT_OK
    status = _call(client.status)
    if args.json:
        _print_json(status)
        return EXIT_OK
    print(f"printerd {status.get('version')}, pid {status.get('pid')}, up {_duration(status.get('uptime') or 0)}, "
          f"{_count(status.get('queue_length', 0), 'job')} queued")
    print(_printers_table(status.get("printers") or []))
    if status.get("executor"):
        print(_executor_text(status["executor"]))
    return EXIT_OK


def _executor_text(ex: dict) -> str:
    """Where jobs are prepared: the executor's line and its workers (``GET /v1/status``)."""
    workers = ex.get("workers") or []
    head = f"executor: {ex.get('kind')}"
    if ex.get("address"):
        head += f" {ex['address']}"
    head += f", {ex.get('state')}, {len(workers)} worker{'s' if len(workers) != 1 else ''}"
    if ex.get("fallback"):
        head += f" (fallback: {ex['fallback']})"
    lines = [head]
    if ex.get("message"):
        lines.append(f"  {ex['message']}")
    if workers:
        rows = [[w.get("name"), w.get("pid", ""), w.get("host", ""), w.get("threads", ""),
                 w.get("tasks", "")] for w in workers]
        lines.append(_table(rows, ["WORKER", "PID", "HOST", "THREADS", "TASKS"]))
    return "\n".join(lines)


def _jobs(args: argparse.Namespace) -> int:
    jobs = _call(_client(args).jobs, all=args.all, printer=args.printer)
    if args.json:
        _print_json({"jobs": jobs})  # shaped like GET /v1/jobs
    elif jobs:
        print(_jobs_table(jobs))
    else:
        print("no jobs" if args.all else "no jobs queued (--all shows finished ones)")
    return EXIT_OK


def _inks(args: argparse.Namespace) -> int:
    client = _client(args)
    printers = [_call(client.printer, args.printer)] if args.printer else _call(client.printers)
    if args.json:
        _print_json({p["name"]: p.get("inks") or [] for p in printers})
    else:
        print(_inks_table(printers))
    return EXIT_OK


def _job_action(action: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        job = _call(getattr(_client(args), action), args.id)
        if args.json:
            _print_json(job)
        else:
            print(_job_line(job))
        return EXIT_OK

    return run


def _cancel(args: argparse.Namespace) -> int:
    """``cancel ID...``, ``cancel -a`` (every unfinished job you may cancel), ``--user NAME``.

    Each job is canceled on its own: one refused (not yours, already finished) is reported
    and the others still go; the exit status is that of the worst outcome.
    """
    client = _client(args)
    ids = list(args.ids)
    if args.all or args.user:
        if ids:
            raise CommandError("give job ids, or -a / --user, not both")
        owner = args.user
        if args.all and owner is None:
            import pwd

            try:
                owner = pwd.getpwuid(os.getuid()).pw_name
            except KeyError:
                owner = str(os.getuid())
            if os.getuid() == 0:
                owner = None  # root's -a: every unfinished job, as CUPS's cancel -a
        jobs = _call(client.jobs, all=False, printer=args.printer)
        ids = [j["id"] for j in jobs if owner is None or j.get("owner") == owner]
    elif args.printer:
        raise CommandError("--printer goes with -a or --user")
    if not ids and not (args.all or args.user):
        raise CommandError("which job? give one or more ids, or -a")
    done, worst = [], EXIT_OK
    for job_id in ids:
        try:
            job = _call(client.cancel, job_id)
        except _Refused as exc:
            print(f"printerctl cancel: job {job_id}: {_one_line(str(exc))}", file=sys.stderr)
            worst = max(worst, exc.exit)
            continue
        done.append(job)
        if not args.json:
            print(_job_line(job))
    if args.json:  # one id: the job, as POST /v1/jobs/N/cancel answers; else a list, as GET /v1/jobs
        _print_json(done[0] if len(args.ids) == 1 and done else {"jobs": done})
    elif not ids:
        print("no jobs to cancel")
    return worst


def _printer_action(action: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        printer = _call(getattr(_client(args), action), args.printer)
        if args.json:
            _print_json(printer)
        else:
            paused = " (paused)" if printer.get("paused") else ""
            print(_one_line(f"printer {printer.get('name')}: {printer.get('state')}{paused}"))
        return EXIT_OK

    return run


class _WaitProgress:
    """A rich progress bar for ``submit --wait`` on a terminal; nothing otherwise."""

    def __init__(self, job: dict, show: bool) -> None:
        self.progress = None
        if show:
            from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                                     TimeElapsedColumn(), transient=True)
            self.task = self.progress.add_task(self._describe(job), total=1.0)
            self.progress.start()

    @staticmethod
    def _describe(job: dict) -> str:
        detail = job.get("stage_detail") or ""
        text = f"job {job.get('id')} {job.get('state')}: {job.get('stage') or ''}" + (f", {detail}" if detail else "")
        return _one_line(text).replace("[", "\\[")  # rich markup

    def __call__(self, event: dict) -> None:
        if self.progress is not None:
            job = event["job"]
            self.progress.update(self.task, completed=float(job.get("progress") or 0), description=self._describe(job))

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()


def _submit(args: argparse.Namespace) -> int:
    title = args.title
    if title is not None:
        try:
            title.encode("utf-8")
        except UnicodeEncodeError:  # bytes that are not UTF-8 arrive as surrogate escapes
            raise CommandError(f"--title {_one_line(title)!s} is not valid UTF-8") from None
    if args.file == "-":
        if sys.stdin is None:
            raise CommandError("standard input is closed: nothing to read the document from")
        document, name = sys.stdin.buffer, "stdin"
    else:
        try:
            document = open(args.file, "rb")  # noqa: SIM115 - closed below; streamed to the daemon
        except OSError as exc:
            raise CommandError(f"{args.file}: {exc.strerror or exc}") from None
        # The default title: the file's name, undecodable bytes shown as U+FFFD.
        name = os.path.basename(args.file).encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    client = _client(args)
    try:
        job = _call(client.submit, document, printer=args.printer, title=title or name, hold=args.hold,
                    origin="cli")
    finally:
        if args.file != "-":
            document.close()
    if not args.wait:
        if args.json:
            _print_json(job)
        else:
            print(_job_line(job))
        return EXIT_OK
    bar = None
    try:  # from the moment the job exists, an interrupt says how to cancel it
        bar = _WaitProgress(job, show=sys.stdout.isatty() and not args.json)
        if bar.progress is None and not args.json:
            print(_job_line(job), flush=True)  # accepted: the id, before the wait
        job = _call(client.wait, job["id"], on_event=bar)
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        print(f"printerctl submit: interrupted; job {job['id']} goes on (printerctl cancel {job['id']} "
              f"cancels it)", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        _print_json(job)
    else:
        print(_job_line(job))
    return EXIT_OK if job.get("state") == JobState.COMPLETED else EXIT_FAILURE


def _daemon_parser(sub: argparse._SubParsersAction, name: str, help: str, description: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=description)
    p.add_argument("--json", action="store_true", help="print the answer as JSON")
    p.add_argument("--socket", metavar="PATH", default=argparse.SUPPRESS,
                   help="the daemon's socket (default: $PRINTERD_SOCKET, else the default config's)")
    return p


def _add_status(sub: argparse._SubParsersAction) -> None:
    p = _daemon_parser(sub, "status", "the daemon and its printers",
                       "Show the daemon and a table of its printers, or one printer in detail.")
    p.add_argument("printer", nargs="?", help="show this printer in detail (state, reasons, inks, media)")
    p.set_defaults(func=_status)


def _add_jobs(sub: argparse._SubParsersAction) -> None:
    p = _daemon_parser(sub, "jobs", "the job queue", "List the queued and printing jobs.")
    p.add_argument("--all", action="store_true", help="include finished jobs (completed, canceled, aborted)")
    p.add_argument("--printer", help="only this printer's jobs")
    p.set_defaults(func=_jobs)


def _add_submit(sub: argparse._SubParsersAction) -> None:
    p = _daemon_parser(sub, "submit", "queue a document for printing",
                       "Send an .svbrdf document's bytes to the daemon, which queues it as a job.")
    p.add_argument("file", help="the .svbrdf document ('-': standard input)")
    p.add_argument("--printer", help="the printer (default: the daemon's first)")
    p.add_argument("--title", help="the job's title (default: the file's name)")
    p.add_argument("--hold", action="store_true", help="queue it held, until `printerctl release`")
    p.add_argument("--wait", action="store_true",
                   help="follow the job until it ends (a progress bar on a terminal); exit 1 unless it completed")
    p.set_defaults(func=_submit)


def _add_job_action(name: str, help: str) -> Callable[[argparse._SubParsersAction], None]:
    def add(sub: argparse._SubParsersAction) -> None:
        p = _daemon_parser(sub, name, help, f"{help[0].upper()}{help[1:]} (your own, unless root or an operator).")
        p.add_argument("id", type=int, help="the job's id")
        p.set_defaults(func=_job_action(name))

    return add


def _add_cancel(sub: argparse._SubParsersAction) -> None:
    p = _daemon_parser(sub, "cancel", "cancel jobs",
                       "Cancel jobs by id, or all your unfinished jobs (-a; root: everyone's), or one user's "
                       "(--user; root or an operator).")
    p.add_argument("ids", metavar="ID", type=int, nargs="*", help="the jobs' ids")
    p.add_argument("-a", "--all", action="store_true", help="every unfinished job of yours (root: of everyone)")
    p.add_argument("--user", metavar="NAME", help="every unfinished job of this user")
    p.add_argument("--printer", help="with -a or --user: only this printer's jobs")
    p.set_defaults(func=_cancel)


def _add_printer_action(name: str, help: str) -> Callable[[argparse._SubParsersAction], None]:
    def add(sub: argparse._SubParsersAction) -> None:
        p = _daemon_parser(sub, name, help, f"{help[0].upper()}{help[1:]} (root or the operator group only).")
        p.add_argument("printer", help="the printer's name")
        p.set_defaults(func=_printer_action(name))

    return add


def _add_inks(sub: argparse._SubParsersAction) -> None:
    p = _daemon_parser(sub, "inks", "ink levels", "Show the ink levels of every printer, or of one.")
    p.add_argument("printer", nargs="?", help="only this printer")
    p.set_defaults(func=_inks)


#: Subcommand name -> function registering it on the subparsers object.
SUBCOMMANDS: dict[str, Callable[[argparse._SubParsersAction], None]] = {
    "validate": _add_validate,
    "status": _add_status,
    "jobs": _add_jobs,
    "submit": _add_submit,
    "cancel": _add_cancel,
    "hold": _add_job_action("hold", "hold a pending job"),
    "release": _add_job_action("release", "release a held job"),
    "pause": _add_printer_action("pause", "stop a printer from starting jobs"),
    "resume": _add_printer_action("resume", "let a paused or stopped printer go on"),
    "inks": _add_inks,
    "proof": lambda sub: __import__("printerd.proof", fromlist=["add_parser"]).add_parser(sub),
    "render": lambda sub: __import__("printerd.appearance", fromlist=["add_parser"]).add_parser(sub),
}


def _one_line(text: str) -> str:
    """``text`` with control characters escaped (a file name may hold a newline)."""
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="printerctl", description="Operate printerd: documents, jobs, printers.",
                                     epilog="Exit status: 0 ok, 1 failure, 2 bad input, 69 daemon not reachable, "
                                            "130 interrupted.")
    parser.add_argument("--socket", metavar="PATH",
                        help="the daemon's socket (default: $PRINTERD_SOCKET, else the default config's)")
    parser.add_argument("--version", action="version", version=f"printerctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in SUBCOMMANDS.values():
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point (``printerctl`` in pyproject.toml); returns the exit status."""
    command = "printerctl"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)  # usage errors: argparse prints one line, exits 2
        command = f"printerctl {args.command}"
        from printerd.client import DaemonUnreachable

        try:
            status = args.func(args)
            sys.stdout.flush()  # a reader gone shows here, inside the handlers below
            return status
        except CommandError as exc:
            print(f"{command}: error: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except _Refused as exc:
            print(f"{command}: error: {_one_line(str(exc))}", file=sys.stderr)
            return exc.exit
        except DaemonUnreachable as exc:
            print(f"{command}: {_one_line(str(exc))}", file=sys.stderr)
            return EXIT_UNAVAILABLE
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader stopped reading (`printerctl jobs | head -1`): not an error of ours.
        # Point stdout at /dev/null so that the interpreter's final flush stays quiet.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_OK
    except Exception as exc:  # noqa: BLE001 - the CLI promise: a message, never a traceback
        print(f"{command}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE


if _LOADING and signal.getsignal(signal.SIGINT) is _interrupted_while_loading:
    signal.signal(signal.SIGINT, signal.default_int_handler)

if __name__ == "__main__":
    sys.exit(main())
