"""``printerd install-units``: put the systemd units, sysusers, udev and modules-load files in place.

The files live in the repository's ``systemd/`` folder (installed with the package under
``<prefix>/share/printerd/systemd``). They go to the administrator's directories of the
target root, ``/etc/...`` (the places for locally installed software, which a distribution
package would put under ``/usr/lib``):

======================  ========================================
``printerd.service``    ``etc/systemd/system/printerd.service``
``printerd.socket``     ``etc/systemd/system/printerd.socket``
``printerd.sysusers``   ``etc/sysusers.d/printerd.conf``
``printerd.tmpfiles``   ``etc/tmpfiles.d/printerd.conf`` (if shipped)
``70-printerd.rules``   ``etc/udev/rules.d/70-printerd.rules``
``printerd.modules-load`` ``etc/modules-load.d/printerd.conf``
``printerd.toml``       ``etc/printerd/printerd.toml`` (only if absent)
======================  ========================================

``ExecStart=`` of the service is rewritten to run the ``printerd`` of the Python environment
that runs this command, so that the service uses the installation the administrator made.
Nothing is started: the command prints the lines that apply the files (see docs/deploy.md).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from common import atomic

__all__ = ["UNIT_FILES", "KEEP_IF_PRESENT", "InstallItem", "units_dir", "printerd_command", "exec_start_line", "plan", "add_parser"]

#: source file in ``systemd/`` -> destination relative to the target root
UNIT_FILES: dict[str, str] = {
    "printerd.service": "etc/systemd/system/printerd.service",
    "printerd.socket": "etc/systemd/system/printerd.socket",
    "printerd.sysusers": "etc/sysusers.d/printerd.conf",
    "printerd.tmpfiles": "etc/tmpfiles.d/printerd.conf",
    "70-printerd.rules": "etc/udev/rules.d/70-printerd.rules",
    "printerd.modules-load": "etc/modules-load.d/printerd.conf",
    "printerd.toml": "etc/printerd/printerd.toml",
}

#: files that belong to the administrator once written: never overwritten
KEEP_IF_PRESENT = frozenset({"printerd.toml"})

#: the ExecStart= of the shipped service, whose program is replaced on install
SHIPPED_PROGRAM = "/usr/bin/printerd"

# Directories the service cannot see: ProtectHome=yes hides these, PrivateTmp=yes replaces
# /tmp and /var/tmp with empty ones.
_HIDDEN_FROM_SERVICE = ("/home", "/root", "/run/user", "/tmp", "/var/tmp")


@dataclass(frozen=True)
class InstallItem:
    """One file to write: where it comes from, where it goes, and its content."""

    source: Path
    destination: Path
    text: str


def units_dir() -> Path:
    """The folder holding the shipped files: the source checkout's, else the installed copy.

    Raises
    ------
    FileNotFoundError
        When neither exists (a broken installation).
    """
    candidates = [Path(__file__).resolve().parent.parent / "systemd",
                  Path(sys.prefix) / "share" / "printerd" / "systemd"]
    for c in candidates:
        if (c / "printerd.service").is_file():
            return c
    raise FileNotFoundError("printerd's systemd files not found (looked in "
                            + ", ".join(str(c) for c in candidates) + ")")


def printerd_command() -> list[str]:
    """The command that runs this installation's ``printerd``, as absolute paths.

    The console script beside this Python interpreter (a venv's ``bin/printerd``), else the
    one on ``PATH``, else ``python -m printerd`` with this interpreter.
    """
    beside = Path(sys.executable).absolute().with_name("printerd")
    if beside.is_file() and os.access(beside, os.X_OK):
        return [str(beside)]
    found = shutil.which("printerd")
    if found:
        return [str(Path(found).absolute())]
    return [str(Path(sys.executable).absolute()), "-m", "printerd"]


def _quote(word: str) -> str:
    """One word of a systemd command line: specifiers (%) and variables ($) escaped, quoted if needed."""
    word = word.replace("%", "%%").replace("$", "$$")
    if any(c.isspace() for c in word) or any(c in word for c in "\"'\\;"):
        word = '"' + word.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return word


def exec_start_line(line: str, command: list[str]) -> str:
    """``line`` (``ExecStart=/usr/bin/printerd ARGS``) with the program replaced by ``command``."""
    key, _, rest = line.partition("=")
    program, _, args = rest.partition(" ")
    if key != "ExecStart" or program != SHIPPED_PROGRAM:
        raise ValueError(f"not the shipped ExecStart={SHIPPED_PROGRAM} line: {line!r}")
    return "ExecStart=" + " ".join([_quote(w) for w in command] + ([args] if args else []))


def plan(root: Path, command: list[str] | None = None, source: Path | None = None) -> list[InstallItem]:
    """The files to write under ``root``, with the service's ExecStart= rewritten.

    Parameters
    ----------
    root : Path
        The target root (``/`` to install on this machine, or a staging folder).
    command : list of str, optional
        The program for ExecStart=; default :func:`printerd_command`.
    source : Path, optional
        The folder of shipped files; default :func:`units_dir`.
    """
    source = units_dir() if source is None else source
    command = printerd_command() if command is None else command
    items = []
    for name, dest in UNIT_FILES.items():
        path = source / name
        if not path.is_file():
            if name in ("printerd.service", "printerd.socket"):
                raise FileNotFoundError(f"{path}: missing from the shipped systemd files")
            continue
        text = path.read_text(encoding="utf-8")
        if name == "printerd.service":
            lines = text.splitlines(keepends=True)
            starts = [i for i, ln in enumerate(lines) if ln.startswith("ExecStart=")]
            if len(starts) != 1:
                raise ValueError(f"{path}: expected one ExecStart= line, found {len(starts)}")
            lines[starts[0]] = exec_start_line(lines[starts[0]].rstrip("\n"), command) + "\n"
            text = "".join(lines)
        items.append(InstallItem(path, root / dest, text))
    return items


def _shebang_interpreter(program: str) -> str | None:
    """The interpreter a script's ``#!`` line names (a console script's Python), else None."""
    try:
        with open(program, "rb") as f:
            first = f.readline(4096)
    except OSError:
        return None
    if not first.startswith(b"#!"):
        return None
    words = first[2:].decode("utf-8", "replace").split()
    if not words:
        return None
    if Path(words[0]).name == "env" and len(words) > 1:  # #!/usr/bin/env python3
        return shutil.which(words[1])
    return words[0]


def service_paths(command: list[str]) -> list[str]:
    """Every path the service must reach to start ``command``, symlinks resolved.

    The program, the interpreter its ``#!`` names and the one running now, each as given and
    as its symlinks resolve (a venv's ``bin/python`` links to the Python it was made from,
    often under a home folder: pyenv, a user's build), the standard library and the printerd
    package itself (an editable install runs from its checkout).
    """
    import sysconfig

    import printerd

    candidates = [command[0]]
    interpreter = _shebang_interpreter(command[0])
    if interpreter:
        candidates.append(interpreter)
    candidates += [sys.executable, sysconfig.get_paths()["stdlib"], str(Path(printerd.__file__).parent)]
    found: list[str] = []
    for c in candidates:
        for p in (str(Path(c).absolute()), os.path.realpath(c)):
            if p not in found:
                found.append(p)
    return found


def _hidden_paths(command: list[str], paths: list[str] | None = None) -> list[str]:
    """Paths the service needs that its sandbox hides (ProtectHome=, PrivateTmp=)."""
    needed = service_paths(command) if paths is None else paths
    return [p for p in needed if any(p == h or p.startswith(h + "/") for h in _HIDDEN_FROM_SERVICE)]


def _install_units(args: argparse.Namespace) -> int:
    root = Path(args.prefix)
    try:
        items = plan(root)
    except (OSError, ValueError) as exc:
        print(f"printerd install-units: {exc}", file=sys.stderr)
        return 1
    command = printerd_command()
    hidden = _hidden_paths(command)
    for p in hidden:
        print(f"printerd install-units: {'warning: ' if args.allow_hidden else ''}the service cannot see {p} "
              "(ProtectHome=yes, PrivateTmp=yes): install printerd with a Python outside home and temporary "
              "folders, e.g. python3 -m venv --copies /opt/printerd with the system's /usr/bin/python3",
              file=sys.stderr)
    if hidden and not args.allow_hidden:
        print("printerd install-units: refused: the installed unit would not start (--allow-hidden writes it "
              "anyway, for a staging root)", file=sys.stderr)
        return 1
    for item in items:
        try:  # a device, a FIFO or a folder where a unit goes is never read or replaced
            atomic.check_file_target(item.destination)
        except atomic.OutputError as exc:
            print(f"printerd install-units: {exc.filename}: {exc.strerror}", file=sys.stderr)
            return 1
        old = item.destination.read_text(encoding="utf-8") if item.destination.is_file() else None
        if old is not None and old != item.text and item.source.name in KEEP_IF_PRESENT:
            print(f"kept {item.destination} (yours; the shipped one is {item.source})")
            continue
        verb = "unchanged" if old == item.text else ("would write" if args.dry_run else "wrote")
        if not args.dry_run and old != item.text:
            try:
                item.destination.parent.mkdir(parents=True, exist_ok=True, mode=0o755)
                with atomic.atomic_file(item.destination) as tmp:
                    tmp.write_text(item.text, encoding="utf-8")
                    tmp.chmod(0o644)  # read by systemd whatever the installing shell's umask
            except OSError as exc:
                print(f"printerd install-units: cannot write {item.destination}: {exc.strerror or exc}"
                      + (" (run as root, or pass --prefix DIR)" if isinstance(exc, PermissionError) else ""),
                      file=sys.stderr)
                return 1
        print(f"{verb} {item.destination}")
    service = next(i for i in items if i.source.name == "printerd.service")
    print(next(ln for ln in service.text.splitlines() if ln.startswith("ExecStart=")))
    if root.resolve() == Path("/").resolve() and not args.dry_run:
        print("\nthen apply them:\n"
              "  systemd-sysusers /etc/sysusers.d/printerd.conf\n"
              "  udevadm control --reload && udevadm trigger --subsystem-match=usb --subsystem-match=tty\n"
              "  systemctl restart systemd-modules-load.service\n"
              "  systemctl daemon-reload && systemctl enable --now printerd.socket printerd.service")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``printerd install-units`` on the ``printerd`` command's subparsers."""
    p = sub.add_parser("install-units", help="install the systemd units, sysusers, udev and modules-load files",
                       description="Copy printerd's systemd service and socket, its sysusers.d user, its udev "
                                   "rule and its modules-load.d list under a root (default /), with ExecStart= "
                                   "naming this installation's printerd. Nothing is started; the command "
                                   "prints what applies the files.")
    p.add_argument("--prefix", metavar="DIR", default="/",
                   help="the root to install under (default /; a staging folder for packaging)")
    p.add_argument("--dry-run", action="store_true", help="show what would be written, write nothing")
    p.add_argument("--allow-hidden", action="store_true",
                   help="write the units even when the service's sandbox hides this printerd or its Python "
                        "(a staging root whose ExecStart= a package fixes)")
    p.set_defaults(func=_install_units)
