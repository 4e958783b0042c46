"""``printerd cups install`` / ``printerd cups uninstall``: the backend, the MIME files, a queue.

``install`` writes a self-contained executable ``printerd`` into CUPS's ``ServerBin/backend``
(a zipapp of the backend and the client, needing only the standard library; mode 0755,
owned by root, so cupsd runs it as its unprivileged ``User``, ``lp``), copies
``printerd.types`` and ``printerd.convs`` into the ``ServerRoot``, checks that the backend
runs as that user, and creates or updates the queue with
``lpadmin -p QUEUE -E -v printerd:/PRINTER -o printer-error-policy=abort-job`` (no PPD, no
``-m raw``): enabled and accepting, and a bad document aborts its own job instead of stopping
the queue. Running it again brings everything up to date. ``uninstall`` removes the queue(s)
and, when no printerd queue is left, the backend and the MIME files.

Which cupsd: the client commands follow ``CUPS_SERVER`` as usual; the folders are
``--serverbin`` / ``--serverroot``, else ``CUPS_SERVERBIN`` / ``CUPS_SERVERROOT``, else
``cups-config --serverbin`` and ``/etc/cups``. See ``docs/cups.md``.
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from common import atomic
from printerd.cups.backend import SCHEME, device_uri

__all__ = ["BACKEND_MODULES", "InstallError", "MIME_FILES", "backend_script", "default_serverbin", "default_serverroot",
           "install", "uninstall", "printerd_queues", "add_parser"]

#: The MIME files, shipped beside this module and copied into the ServerRoot.
MIME_FILES = ("printerd.types", "printerd.convs")
_HERE = Path(__file__).resolve().parent
_PACKAGE_ROOT = _HERE.parent.parent  # the folder holding the printerd package


class InstallError(Exception):
    """Installing or uninstalling cannot go on; the message says why, in one line."""


# -- where ---------------------------------------------------------------------------------

def default_serverbin() -> Path:
    """CUPS's ServerBin: ``CUPS_SERVERBIN``, else ``cups-config --serverbin``, else the usual folder."""
    if os.environ.get("CUPS_SERVERBIN"):
        return Path(os.environ["CUPS_SERVERBIN"])
    if shutil.which("cups-config"):
        r = subprocess.run(["cups-config", "--serverbin"], capture_output=True, text=True)
        if r.returncode == 0 and r.stdout.strip():
            return Path(r.stdout.strip())
    for candidate in ("/usr/lib/cups", "/usr/libexec/cups"):
        if Path(candidate, "backend").is_dir():
            return Path(candidate)
    return Path("/usr/lib/cups")


def default_serverroot() -> Path:
    """CUPS's ServerRoot: ``CUPS_SERVERROOT``, else ``/etc/cups``."""
    return Path(os.environ.get("CUPS_SERVERROOT") or "/etc/cups")


def _cups_user(serverroot: Path) -> tuple[str, str | None]:
    """The ``User`` and ``Group`` cupsd runs backends as (cups-files.conf; ``lp`` and the
    user's own group by default)."""
    found: dict[str, str | None] = {"User": "lp", "Group": None}
    try:
        for line in (serverroot / "cups-files.conf").read_text().splitlines():
            words = line.split()
            if len(words) == 2 and words[0] in found:
                found[words[0]] = words[1]
    except OSError:
        pass
    return found["User"] or "lp", found["Group"]


# -- the backend file ------------------------------------------------------------------------

#: The modules the backend runs from, copied into it (the standard library does the rest).
#: The backend must not depend on the printerd sources it was installed from: cupsd runs it
#: as ``lp`` with no supplementary groups, which cannot read a checkout under a private
#: (0700) home, and a later ``git checkout`` there must not change what cupsd runs.
BACKEND_MODULES = ("printerd/__init__.py", "printerd/client.py", "printerd/cups/__init__.py",
                   "printerd/cups/backend.py",
                   # the job model's states (the client's terminal states); standard library only
                   "printerd/daemon/__init__.py", "printerd/daemon/jobs.py")
# A fixed timestamp for the members, so that installing the same printerd twice writes the
# same bytes (install reports "unchanged" then).
_MEMBER_TIME = (2024, 1, 1, 0, 0, 0)


def backend_script(python: str, socket: str | None) -> bytes:
    """The executable installed as ``ServerBin/backend/printerd``: a self-contained zipapp.

    A shebang to ``python`` in isolated mode (``-I``: no PYTHONPATH, no user site from
    cupsd's environment), then a zip archive (:mod:`zipapp`'s layout) holding
    :data:`BACKEND_MODULES` and a ``__main__`` that sets the daemon's socket and runs
    :func:`printerd.cups.backend.main`. It needs nothing but the standard library.
    """
    main = [
        "# The printerd CUPS backend (backend(7)), written by `printerd cups install`.",
        "# cupsd runs it as its User (lp): keep it mode 0755, owned by root.",
        "import os, sys",
    ]
    if socket:
        main.append(f"os.environ.setdefault('PRINTERD_SOCKET', {socket!r})")
    main += ["from printerd.cups.backend import main", "sys.exit(main())", ""]
    members = {"__main__.py": "\n".join(main).encode()}
    for name in BACKEND_MODULES:
        members[name] = (_PACKAGE_ROOT / name).read_bytes()
    buffer = io.BytesIO()
    buffer.write(f"#!{python} -I\n".encode())
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, date_time=_MEMBER_TIME)
            info.external_attr = 0o644 << 16
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, data)
    return buffer.getvalue()


def _write_file(path: Path, data: bytes, mode: int) -> bool:
    """Write ``path`` atomically with ``mode`` (owned by root when we are); False if unchanged.

    A destination that is not a regular file (a device, a FIFO, a folder) is refused, never
    read or replaced (:func:`common.atomic.check_file_target`)."""
    try:
        atomic.check_file_target(path)
    except atomic.OutputError as exc:
        raise InstallError(f"{exc.filename}: {exc.strerror}") from None
    try:
        if path.read_bytes() == data and (path.stat().st_mode & 0o7777) == mode:
            return False
    except OSError:
        pass
    if not path.parent.is_dir():
        raise InstallError(f"{path.parent} is not a folder: is CUPS installed there? (see --serverbin, --serverroot)")
    try:
        with atomic.atomic_file(path) as tmp:
            tmp.write_bytes(data)
            os.chmod(tmp, mode)  # the file's own mode (a backend is 0700 or 0755), not the umask's
            if os.geteuid() == 0:
                os.chown(tmp, 0, 0)
    except atomic.OutputError as exc:
        raise InstallError(f"cannot write in {path.parent}: {exc.strerror} (run as root)") from None
    return True


def _remove(path: Path) -> bool:
    try:
        path.unlink()
        return True
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise InstallError(f"cannot remove {path}: {exc.strerror} (run as root)") from None


def _check_as(user: str, group: str | None, backend: Path) -> str:
    """Run ``backend --check`` as ``user`` and ``group`` (as cupsd will, with no other
    groups): its report, or InstallError."""
    if os.geteuid() != 0:
        return f"not checked as {user} (not root)"
    try:
        import pwd

        gid = group if group is not None else pwd.getpwnam(user).pw_gid
        r = subprocess.run([str(backend), "--check"], user=user, group=gid, extra_groups=[],
                           capture_output=True, text=True, timeout=60, cwd="/",
                           env={"PATH": "/usr/bin:/bin", "LC_ALL": "C"})
    except (OSError, KeyError) as exc:
        raise InstallError(f"{user} cannot run {backend}: {exc}; pass --python with an interpreter "
                           f"{user} can run (e.g. /usr/bin/python3)") from None
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise InstallError(f"{user} cannot run {backend} (exit {r.returncode}: {last}); "
                           f"pass --python with an interpreter {user} can run (e.g. /usr/bin/python3)")
    return r.stdout.strip()


# -- cupsd -------------------------------------------------------------------------------------

def _cups(*cmd: str) -> subprocess.CompletedProcess:
    tool = shutil.which(cmd[0]) or shutil.which(cmd[0], path="/usr/sbin:/sbin")
    if tool is None:
        raise InstallError(f"{cmd[0]} is not installed (Debian package cups-client)")
    env = dict(os.environ, LC_ALL="C")
    env.pop("LANG", None)
    return subprocess.run([tool, *cmd[1:]], capture_output=True, text=True, env=env, timeout=120)


def _cups_failure(r: subprocess.CompletedProcess) -> InstallError:
    text = " ".join((r.stderr or r.stdout).split()) or f"exit status {r.returncode}"
    low = text.lower()
    if any(k in low for k in ("forbidden", "unauthorized", "not authorized", "not allowed")):
        return InstallError(f"you may not administer cupsd ({text}): run as root or as a member "
                            f"of its SystemGroup (lpadmin)")
    if any(k in low for k in ("unable to connect", "connection refused", "no such file",
                              "not running", "bad file descriptor")):
        return InstallError(f"cupsd is not running or not reachable ({text})")
    return InstallError(text)


def _check_scheduler() -> None:
    r = _cups("lpstat", "-r")
    if r.returncode != 0 or "is running" not in r.stdout:
        server = os.environ.get("CUPS_SERVER", "the default server")
        raise InstallError(f"cupsd is not running or not reachable at {server} "
                           f"({' '.join((r.stdout + r.stderr).split())})")


def printerd_queues() -> dict[str, str]:
    """Queue -> device URI of every queue whose device is a printerd: URI."""
    r = _cups("lpstat", "-v")
    queues = {}
    for line in r.stdout.splitlines():
        # "device for QUEUE: URI"
        if line.startswith("device for ") and ": " in line:
            name, _, uri = line[len("device for "):].partition(": ")
            if uri.strip().startswith(f"{SCHEME}:"):
                queues[name.strip()] = uri.strip()
    return queues


# -- the commands -------------------------------------------------------------------------------

def install(queue: str | None = None, printer: str | None = None, *, serverbin: Path | None = None,
            serverroot: Path | None = None, socket: str | None = None, python: str | None = None,
            operator_timeout: float | None = None) -> list[str]:
    """Install the backend and MIME files and create or update the queue; what was done.

    Parameters
    ----------
    queue : str, optional
        The CUPS queue's name; default: the printer's name.
    printer : str, optional
        The daemon's printer; default: its first printer (asks the daemon).
    serverbin, serverroot : Path, optional
        CUPS's folders (:func:`default_serverbin`, :func:`default_serverroot`).
    socket : str, optional
        The daemon's socket, written into the backend; default ``PRINTERD_SOCKET`` if set,
        else the daemon's default (:func:`printerd.client.socket_path`).
    python : str, optional
        The interpreter the backend runs with; default this one. It must be executable by
        cupsd's User.
    operator_timeout : float, optional
        Seconds a job may wait for an operator before the queue stops (the device URI's
        ``operator-timeout``).

    Raises
    ------
    InstallError
        cupsd not running, not allowed to administer it, a folder not writable, the backend
        not runnable as cupsd's User, the daemon's printer unknown.
    """
    serverbin = Path(serverbin or default_serverbin())
    serverroot = Path(serverroot or default_serverroot())
    socket = socket or _default_socket()
    python = python or sys.executable
    _check_scheduler()
    done = []

    if printer is None:
        printer = _first_printer(socket)
    if not printer or "/" in printer:
        raise InstallError(f"bad printer name {printer!r}")
    queue = queue or printer

    backend = serverbin / "backend" / SCHEME
    if _write_file(backend, backend_script(python, socket), 0o755):
        done.append(f"installed the backend {backend}")
    user, group = _cups_user(serverroot)
    report = _check_as(user, group, backend)
    if "permission denied" in report.lower():
        # The daemon runs but refuses cupsd's user: every job would sit held, retrying.
        raise InstallError(f"{user} cannot connect to the daemon's socket {socket}: permission denied; "
                           f"cupsd runs backends as {user} with no other group, so the socket's own group "
                           f"must be {group or user}: set socket-group = \"{group or user}\" in the daemon's "
                           f"config (SocketGroup={group or user} in printerd.socket) and restart it")
    done.append(f"backend as {user}: {report}")

    mime_changed = False
    for name in MIME_FILES:
        if _write_file(serverroot / name, (_HERE / name).read_bytes(), 0o644):
            done.append(f"installed {serverroot / name}")
            mime_changed = True
    if mime_changed:
        done.append("cupsd reads MIME types when it starts: restart it (e.g. systemctl restart cups) "
                    "so that lp types .svbrdf files; printing works before that")

    uri = device_uri(printer)
    if operator_timeout is not None:
        uri += f"?operator-timeout={operator_timeout:g}"
    r = _cups("lpadmin", "-p", queue, "-E", "-v", uri, "-D", f"printerd {printer}",
              "-o", "printer-error-policy=abort-job")
    if r.returncode != 0:
        raise _cups_failure(r)
    # -E on lpadmin enables and accepts; said again so that a queue rejecting jobs from an
    # earlier life is brought back too.
    for tool in ("cupsaccept", "cupsenable"):
        r = _cups(tool, queue)
        if r.returncode != 0:
            raise _cups_failure(r)
    done.append(f"queue {queue} -> {uri}, enabled and accepting")
    return done


def _default_socket() -> str | None:
    """The socket the client would use here (``PRINTERD_SOCKET`` or the daemon's default).

    Written into the backend, which may run under an interpreter that cannot load the
    daemon's config (the system's Python, without the daemon's dependencies).
    """
    try:
        from printerd.client import socket_path

        return str(socket_path())
    except Exception:  # noqa: BLE001 - then the backend finds it itself, as the client does
        return None


def _first_printer(socket: str | None) -> str:
    try:
        from printerd.client import Client

        printers = Client(socket).printers()
    except Exception as exc:  # noqa: BLE001 - one line, and what to do
        raise InstallError(f"cannot ask printerd for its printers ({exc}): start it or pass --printer") from None
    if isinstance(printers, dict):
        printers = printers.get("printers", [])
    if not printers:
        raise InstallError("printerd has no printers: configure one or pass --printer")
    return str(printers[0]["name"])


def uninstall(queue: str | None = None, *, serverbin: Path | None = None,
              serverroot: Path | None = None) -> list[str]:
    """Remove the queue (default: every printerd queue) and, when none is left, the files."""
    serverbin = Path(serverbin or default_serverbin())
    serverroot = Path(serverroot or default_serverroot())
    _check_scheduler()
    done = []
    queues = printerd_queues()
    targets = [queue] if queue else sorted(queues)
    for name in targets:
        if name not in queues:
            done.append(f"no printerd queue {name}")
            continue
        r = _cups("lpadmin", "-x", name)
        if r.returncode != 0:
            raise _cups_failure(r)
        done.append(f"removed queue {name}")
        del queues[name]
    if queues:
        done.append(f"kept the backend and MIME files: still used by {', '.join(sorted(queues))}")
        return done
    for path in [serverbin / "backend" / SCHEME] + [serverroot / n for n in MIME_FILES]:
        if _remove(path):
            done.append(f"removed {path}")
    return done


# -- command line ---------------------------------------------------------------------------------

def _run(args: argparse.Namespace) -> int:
    try:
        if args.cups_command == "install":
            done = install(args.queue, args.printer, serverbin=args.serverbin, serverroot=args.serverroot,
                           socket=args.socket, python=args.python, operator_timeout=args.operator_timeout)
        else:
            done = uninstall(args.queue, serverbin=args.serverbin, serverroot=args.serverroot)
    except InstallError as exc:
        print(f"printerd cups {args.cups_command}: error: {exc}", file=sys.stderr)
        return 1
    for line in done:
        print(line)
    return 0


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError("must be a positive number of seconds")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``printerd cups install|uninstall`` to the ``printerd`` command."""
    p = sub.add_parser("cups", help="install or remove the CUPS backend and queue",
                       description="Connect CUPS to printerd: the backend, the MIME type, a queue (docs/cups.md).")
    cups = p.add_subparsers(dest="cups_command", metavar="ACTION", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--queue", help="the CUPS queue (install: default the printer's name; "
                                        "uninstall: default every printerd queue)")
    common.add_argument("--serverbin", type=Path, help="CUPS's ServerBin folder (default: CUPS_SERVERBIN, "
                                                       "cups-config --serverbin)")
    common.add_argument("--serverroot", type=Path, help="CUPS's ServerRoot folder (default: CUPS_SERVERROOT, /etc/cups)")
    i = cups.add_parser("install", parents=[common], help="install the backend and MIME files, create the queue")
    i.add_argument("--printer", help="the daemon's printer (default: its first)")
    i.add_argument("--socket", help="the daemon's socket, written into the backend (default: PRINTERD_SOCKET)")
    i.add_argument("--python", help="the interpreter the backend runs with; cupsd's User (lp) must "
                                    "be able to run it (default: this one)")
    i.add_argument("--operator-timeout", type=_positive, metavar="SECONDS",
                   help="stop the queue when a job waits this long for an operator (default: 3600)")
    cups.add_parser("uninstall", parents=[common], help="remove the queue(s), then the backend and MIME files")
    p.set_defaults(func=_run)
