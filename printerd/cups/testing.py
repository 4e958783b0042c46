"""A real, private cupsd for tests and benchmarks (``tests/test_cups_*``, the ``soak`` benchmark).

:class:`Cupsd` writes its own ``cupsd.conf`` and ``cups-files.conf`` into a temporary folder
(ServerRoot, ServerBin, RequestRoot, CacheDir, StateDir, logs all inside it), starts Debian's
``cupsd -f -c cupsd.conf -s cups-files.conf`` listening on a Unix socket in that folder and on
a free loopback port, and stops it when the ``with`` block ends. Clients reach it through
``CUPS_SERVER`` (:attr:`Cupsd.env`); nothing touches the system's CUPS.

cupsd must run as root so that it runs a backend of mode 0755 as ``User lp`` (as a system's
cupsd does); the folder is made traversable by ``lp`` for that reason. The ServerBin is a tree
of symlinks to the system's filters and helper programs, with a ``backend/`` folder of its own
that holds only what a test installs (so ``lpinfo -v`` does not wait on network backends).
:func:`python_for` finds an interpreter ``lp`` can run the backend with.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["Cupsd", "CupsdUnavailable", "SYSTEM_SERVERBIN", "cupsd_missing_reason", "python_for"]

SYSTEM_SERVERBIN = Path("/usr/lib/cups")
_CUPSD = shutil.which("cupsd", path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin")


class CupsdUnavailable(RuntimeError):
    """cupsd cannot run here (not installed, not root, or it did not start)."""


def cupsd_missing_reason() -> str | None:
    """Why a private cupsd cannot run here, or None when it can."""
    if _CUPSD is None:
        return "cupsd is not installed (Debian package cups)"
    for tool in ("lpadmin", "lp", "lpstat", "cancel", "lpinfo"):
        if shutil.which(tool, path=os.environ.get("PATH", "") + ":/usr/sbin") is None:
            return f"{tool} is not installed (Debian packages cups, cups-client)"
    if os.geteuid() != 0:
        return "the CUPS tests run cupsd as root (so that it runs the backend as lp)"
    if not SYSTEM_SERVERBIN.is_dir():
        return f"no CUPS server folder at {SYSTEM_SERVERBIN}"
    return None


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cupsd:
    """A private cupsd in a temporary folder.

    Parameters
    ----------
    set_env : dict, optional
        ``SetEnv`` lines for cupsd.conf: environment every filter and backend gets (the tests
        pass ``PRINTERD_SOCKET`` this way only when a test wants it; the installed backend
        carries its own socket path).
    system_group : str
        cups-files.conf ``SystemGroup``: who may administer it (``root``; a group root is not
        in makes even root a plain user, for the "may not administer" case).
    startup_timeout : float
        Seconds to wait for the scheduler to answer.

    Attributes
    ----------
    root : Path
        The temporary folder; ``serverroot``, ``serverbin``, ``logdir`` are inside it.
    env : dict
        ``os.environ`` plus ``CUPS_SERVER`` (the Unix socket) for client commands.
    """

    def __init__(self, set_env: dict[str, str] | None = None, system_group: str = "root",
                 startup_timeout: float = 20.0) -> None:
        self.set_env = dict(set_env or {})
        self.system_group = system_group
        self.startup_timeout = startup_timeout
        self.proc: subprocess.Popen | None = None
        self.root = Path()
        self.port = 0

    # -- paths ---------------------------------------------------------------------------
    @property
    def serverroot(self) -> Path:
        return self.root / "etc"

    @property
    def serverbin(self) -> Path:
        return self.root / "lib"

    @property
    def logdir(self) -> Path:
        return self.root / "log"

    @property
    def socket_path(self) -> Path:
        return self.root / "cups.sock"

    @property
    def cupsd_conf(self) -> Path:
        return self.serverroot / "cupsd.conf"

    @property
    def cups_files_conf(self) -> Path:
        return self.serverroot / "cups-files.conf"

    @property
    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["CUPS_SERVER"] = str(self.socket_path)
        env["CUPS_SERVERROOT"] = str(self.serverroot)
        env.pop("LANG", None)
        env["LC_ALL"] = "C"
        return env

    # -- lifecycle -----------------------------------------------------------------------
    def __enter__(self) -> "Cupsd":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> "Cupsd":
        reason = cupsd_missing_reason()
        if reason:
            raise CupsdUnavailable(reason)
        # /tmp, not pytest's tmp_path: that is 0700 under root's folder, and lp must reach
        # the spool and the ServerBin; and a Unix socket path must stay under 108 bytes.
        self.root = Path(tempfile.mkdtemp(prefix="printerd-cupsd-"))
        self.root.chmod(0o755)
        self.port = _free_port()
        self._write_tree()
        self._launch()
        return self

    def restart(self) -> None:
        """Stop cupsd and start it again on the same folder (it reads MIME files at start)."""
        self._terminate()
        self._launch()

    def _launch(self) -> None:
        if _CUPSD is None:
            raise CupsdUnavailable("cupsd not found (Debian package cups)")
        self.proc = subprocess.Popen(
            [_CUPSD, "-f", "-c", str(self.cupsd_conf), "-s", str(self.cups_files_conf)],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=open(self.logdir / "cupsd.stderr", "wb"), env=self.env, start_new_session=True)
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise CupsdUnavailable(f"cupsd exited with status {self.proc.returncode}: {self.log_tail()}")
            if self.socket_path.exists():
                r = self.run("lpstat", "-r", check=False)
                if r.returncode == 0 and "is running" in r.stdout:
                    return
            time.sleep(0.05)
        self.stop()
        raise CupsdUnavailable(f"cupsd did not answer within {self.startup_timeout} s: {self.log_tail()}")

    def stop(self) -> None:
        self._terminate()
        if self.root != Path() and self.root.is_dir() and not os.environ.get("PRINTERD_KEEP_CUPSD"):
            shutil.rmtree(self.root, ignore_errors=True)

    def _terminate(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None
        if self.socket_path.exists():
            self.socket_path.unlink()

    def _write_tree(self) -> None:
        for d in ("etc", "etc/ppd", "etc/ssl", "lib", "lib/backend", "spool", "spool/tmp",
                  "cache", "state", "state/certs", "log"):
            (self.root / d).mkdir(mode=0o755, exist_ok=True)
            (self.root / d).chmod(0o755)
        for entry in SYSTEM_SERVERBIN.iterdir():
            if entry.name != "backend":
                (self.serverbin / entry.name).symlink_to(entry)
        env_lines = "".join(f"SetEnv {k} {v}\n" for k, v in self.set_env.items())
        self.cupsd_conf.write_text(f"""\
LogLevel debug
MaxLogSize 0
Listen {self.socket_path}
Listen 127.0.0.1:{self.port}
Browsing No
BrowseLocalProtocols none
DefaultShared No
WebInterface No
PreserveJobHistory Yes
PreserveJobFiles No
MaxJobs 500
MaxJobsPerPrinter 0
JobRetryInterval 1
JobRetryLimit 1000
Timeout 60
{env_lines}<Location />
  Order allow,deny
  Allow localhost
</Location>
<Policy default>
  JobPrivateAccess default
  JobPrivateValues none
  SubscriptionPrivateAccess default
  SubscriptionPrivateValues none
  <Limit Create-Job Print-Job Print-URI Validate-Job Send-Document Cancel-Job Get-Job-Attributes Get-Jobs Get-Printer-Attributes>
    Order deny,allow
  </Limit>
  <Limit CUPS-Add-Modify-Printer CUPS-Delete-Printer CUPS-Add-Modify-Class CUPS-Delete-Class CUPS-Set-Default CUPS-Get-Devices Pause-Printer Resume-Printer Enable-Printer Disable-Printer CUPS-Accept-Jobs CUPS-Reject-Jobs Purge-Jobs>
    AuthType Default
    Require user @SYSTEM
    Order deny,allow
  </Limit>
  <Limit All>
    Order deny,allow
  </Limit>
</Policy>
""")
        self.cups_files_conf.write_text(f"""\
ServerRoot {self.serverroot}
ServerBin {self.serverbin}
DataDir /usr/share/cups
RequestRoot {self.root / 'spool'}
TempDir {self.root / 'spool' / 'tmp'}
CacheDir {self.root / 'cache'}
StateDir {self.root / 'state'}
ErrorLog {self.logdir / 'error_log'}
AccessLog {self.logdir / 'access_log'}
PageLog {self.logdir / 'page_log'}
User lp
Group lp
SystemGroup {self.system_group}
FileDevice No
""")
        self.cupsd_conf.chmod(0o640)
        self.cups_files_conf.chmod(0o640)

    # -- helpers -------------------------------------------------------------------------
    def run(self, *cmd: str, check: bool = True, timeout: float = 60,
            input: bytes | None = None) -> subprocess.CompletedProcess:
        """Run a CUPS client command against this cupsd (text output)."""
        r = subprocess.run(list(cmd), env=self.env, capture_output=True, timeout=timeout,
                           input=input)
        out = subprocess.CompletedProcess(r.args, r.returncode, r.stdout.decode(errors="replace"),
                                          r.stderr.decode(errors="replace"))
        if check and out.returncode != 0:
            raise AssertionError(f"{' '.join(cmd)} failed ({out.returncode}): {out.stderr.strip()}")
        return out

    def error_log(self) -> str:
        path = self.logdir / "error_log"
        return path.read_text(errors="replace") if path.exists() else ""

    def log_tail(self, n: int = 30) -> str:
        text = self.error_log()
        stderr = self.logdir / "cupsd.stderr"
        if stderr.exists():
            text += stderr.read_text(errors="replace")
        return "\n".join(text.splitlines()[-n:])

    def ipp(self, resource: str, operation: str, attributes: Sequence[str],
            extra: str = "") -> dict[str, str]:
        """``ipptool`` one ``operation`` on ``resource`` (``/printers/Q``, ``/jobs/7``): the
        named attributes' values as ipptool displays them (absent ones are missing)."""
        uri = f"ipp://127.0.0.1:{self.port}{resource}"
        target = "job-uri" if resource.startswith("/jobs/") else "printer-uri"
        test = (f"{{\n OPERATION {operation}\n GROUP operation-attributes-tag\n"
                f" ATTR charset attributes-charset utf-8\n ATTR naturalLanguage attributes-natural-language en\n"
                f" ATTR uri {target} $uri\n ATTR name requesting-user-name root\n"
                f" ATTR keyword requested-attributes {','.join(attributes)}\n{extra}"
                + "".join(f" DISPLAY {a}\n" for a in attributes) + "}\n")
        path = self.root / f"ipp-{operation}.test"
        path.write_text(test)
        r = self.run("ipptool", "-tv", uri, str(path), check=False)
        values = {}
        received = False
        for line in r.stdout.splitlines():
            received = received or "RECEIVED:" in line
            name, sep, value = line.strip().partition(" = ")
            if received and sep and name.split(" ")[0] in attributes:
                values[name.split(" ")[0]] = value
        return values

    def job_state(self, job_id: int) -> dict[str, str]:
        """job-state, job-state-reasons, job-printer-state-message of CUPS job ``job_id``."""
        return self.ipp(f"/jobs/{job_id}", "Get-Job-Attributes",
                        ["job-state", "job-state-reasons", "job-printer-state-message",
                         "document-format-detected", "document-format"])

    def wait_job(self, job_id: int, states: Sequence[str], timeout: float = 60) -> dict[str, str]:
        """Poll CUPS job ``job_id`` until its job-state is one of ``states``; its attributes."""
        deadline = time.monotonic() + timeout
        while True:
            attrs = self.job_state(job_id)
            if attrs.get("job-state") in states:
                return attrs
            if time.monotonic() > deadline:
                raise AssertionError(f"CUPS job {job_id} is {attrs}, not {list(states)} after {timeout} s; "
                                     f"log: {self.log_tail(15)}")
            time.sleep(0.1)


def python_for(user: str = "lp") -> str:
    """An interpreter ``user`` can run for the backend: this one, else the system's python3.

    The backend needs only the standard library and printerd's sources; a virtualenv under a
    private home (0700) is out of ``lp``'s reach while ``/usr/bin/python3`` is not.
    """
    import pwd

    gid = pwd.getpwnam(user).pw_gid
    for candidate in (sys.executable, "/usr/bin/python3"):
        try:
            r = subprocess.run([candidate, "-I", "-c", "import sys; assert sys.version_info >= (3, 11)"],
                               user=user, group=gid, extra_groups=[], cwd="/", capture_output=True, timeout=30)
        except OSError:
            continue
        if r.returncode == 0:
            return candidate
    raise CupsdUnavailable(f"no Python >= 3.11 that {user} can run")
