"""The systemd files in systemd/ and ``printerd install-units``, checked by systemd's own tools.

No systemd runs: ``systemd-analyze verify`` and ``systemd-analyze security --offline=yes``
read unit files, ``systemd-sysusers --root`` applies sysusers.d to a scratch root. They come
with Debian's ``systemd`` package (installed by .ci/run); the tests skip without them.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from printerd import install

REPO = Path(__file__).resolve().parent.parent
UNITS = REPO / "systemd"

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze not installed (Debian package systemd)")


def run_install_units(*argv: str, allow_hidden: bool = True) -> subprocess.CompletedProcess:
    """``python -m printerd install-units ARGV`` (this interpreter, so ExecStart names its printerd).

    ``--allow-hidden`` by default: a checkout or a Python under a home folder (this one may be)
    is refused otherwise, which the tests of that refusal check."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    extra = ["--allow-hidden"] if allow_hidden else []
    return subprocess.run([sys.executable, "-m", "printerd", "install-units", *argv, *extra], capture_output=True,
                          text=True, env=env, timeout=120)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("root")
    done = run_install_units("--prefix", str(root))
    assert done.returncode == 0, done.stderr
    return root


def service_of(root: Path) -> Path:
    return root / "etc/systemd/system/printerd.service"


def analyze(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(["systemd-analyze", *argv], capture_output=True, text=True, timeout=120)


# -- install-units -----------------------------------------------------------------------------

def test_install_units_puts_every_file_in_its_place(installed):
    for name, dest in install.UNIT_FILES.items():
        if (UNITS / name).exists():
            assert (installed / dest).read_text() != "", dest
            assert (installed / dest).stat().st_mode & 0o777 == 0o644
        else:
            assert not (installed / dest).exists()
    assert (installed / "etc/systemd/system/printerd.socket").read_text() == (UNITS / "printerd.socket").read_text()
    assert (installed / "etc/sysusers.d/printerd.conf").read_text() == (UNITS / "printerd.sysusers").read_text()


def test_install_units_runs_this_installations_printerd(installed):
    shipped = (UNITS / "printerd.service").read_text().splitlines()
    written = service_of(installed).read_text().splitlines()
    assert len(shipped) == len(written)
    changed = [(a, b) for a, b in zip(shipped, written) if a != b]
    assert changed == [("ExecStart=/usr/bin/printerd serve --config /etc/printerd/printerd.toml", changed[0][1])]
    program, *args = changed[0][1].removeprefix("ExecStart=").split()
    assert args == ["serve", "--config", "/etc/printerd/printerd.toml"]
    assert program == install.printerd_command()[0]
    assert os.access(program, os.X_OK)


def test_install_units_dry_run_writes_nothing_and_a_rerun_changes_nothing(tmp_path, installed):
    dry = run_install_units("--prefix", str(tmp_path / "dry"), "--dry-run")
    assert dry.returncode == 0, dry.stderr
    assert "would write" in dry.stdout and not (tmp_path / "dry").exists()
    again = run_install_units("--prefix", str(installed))
    assert again.returncode == 0
    assert again.stdout.count("unchanged") == sum(p.is_file() for p in installed.rglob("*")) >= 5
    assert "wrote" not in again.stdout


def test_install_units_keeps_the_administrators_config(tmp_path):
    config = tmp_path / "etc/printerd/printerd.toml"
    config.parent.mkdir(parents=True)
    config.write_text('spool = "/srv/printerd"\n')
    done = run_install_units("--prefix", str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert f"kept {config}" in done.stdout
    assert config.read_text() == 'spool = "/srv/printerd"\n'
    assert (tmp_path / "etc/systemd/system/printerd.service").is_file()


def test_install_units_reports_a_root_it_cannot_write(tmp_path):
    blocked = tmp_path / "blocked"
    blocked.write_text("a file, not a folder")
    done = run_install_units("--prefix", str(blocked))
    assert done.returncode == 1
    assert "Traceback" not in done.stderr
    # A checkout under /tmp or a home folder adds a warning that the service cannot see it;
    # where the checkout lives is not what this test is about.
    errors = [line for line in done.stderr.splitlines() if ": warning: " not in line]
    assert len(errors) == 1 and errors[0].startswith("printerd install-units: cannot write "), done.stderr


def test_exec_start_is_quoted_for_systemd():
    line = "ExecStart=/usr/bin/printerd serve"
    assert install.exec_start_line(line, ["/opt/p d/bin/printerd"]) == 'ExecStart="/opt/p d/bin/printerd" serve'
    assert install.exec_start_line(line, ["/opt/100%/python", "-m", "printerd"]) == \
        "ExecStart=/opt/100%%/python -m printerd serve"
    with pytest.raises(ValueError, match="not the shipped"):
        install.exec_start_line("ExecStart=/bin/true serve", ["/x"])


def test_install_units_sees_the_python_behind_a_venvs_symlink(tmp_path):
    """A venv in /opt whose python links to a Python under /root: the service cannot start."""
    hidden_python = tmp_path / "root-python"  # stands for /root/.pyenv/.../python3.11
    hidden_python.write_text("")
    venv = tmp_path / "opt-venv" / "bin"
    venv.mkdir(parents=True)
    (venv / "python").symlink_to(hidden_python)
    script = venv / "printerd"
    script.write_text(f"#!{venv / 'python'}\nimport sys\n")
    paths = install.service_paths([str(script)])
    assert str(venv / "python") in paths and str(hidden_python) in paths
    # under the sandbox's rules, with tmp_path standing for a hidden folder
    hidden = [p for p in paths if p.startswith(str(tmp_path / "root-python"))]
    assert hidden == [str(hidden_python)]


def test_install_units_refuses_a_printerd_the_unit_cannot_reach(tmp_path):
    """Without --allow-hidden, a hidden program or Python is refused (exit 1), nothing written."""
    hidden = install._hidden_paths([sys.executable])
    done = run_install_units("--prefix", str(tmp_path / "r"), allow_hidden=False)
    if hidden:
        assert done.returncode == 1 and "refused" in done.stderr and hidden[0] in done.stderr, done.stderr
        assert not (tmp_path / "r").exists()
    else:  # this Python and checkout are outside the hidden folders: installed as usual
        assert done.returncode == 0, done.stderr


def test_install_units_warns_when_the_sandbox_would_hide_printerd():
    def hidden(path: str) -> list[str]:
        return install._hidden_paths([path], paths=[path])

    assert hidden("/home/alice/venv/bin/printerd") == ["/home/alice/venv/bin/printerd"]
    assert hidden("/tmp/venv/bin/printerd") == ["/tmp/venv/bin/printerd"]
    assert hidden("/root/.pyenv/versions/3.11.7/bin/python3.11") == ["/root/.pyenv/versions/3.11.7/bin/python3.11"]
    assert hidden("/opt/printerd/bin/printerd") == []
    assert hidden("/homestead/bin/printerd") == []


# -- systemd-analyze ---------------------------------------------------------------------------

@needs_analyze
def test_systemd_analyze_verify_passes_on_the_installed_units(installed):
    units = [service_of(installed), installed / "etc/systemd/system/printerd.socket"]
    done = analyze("verify", *map(str, units))
    # verify exits 0 on mere warnings (an unknown key, a bad value): any output is a failure.
    assert done.returncode == 0 and done.stdout.strip() == "" and done.stderr.strip() == "", done.stderr


@needs_analyze
def test_systemd_analyze_verify_would_catch_a_broken_unit(tmp_path, installed):
    broken = tmp_path / "printerd.service"
    text = service_of(installed).read_text()
    program = install.printerd_command()[0]
    broken.write_text(text.replace(program, str(tmp_path / "no-such-printerd"))
                      .replace("NoNewPrivileges=yes", "NoNewPriviledges=yes"))
    shutil.copy(installed / "etc/systemd/system/printerd.socket", tmp_path)
    done = analyze("verify", str(broken), str(tmp_path / "printerd.socket"))
    assert done.returncode != 0
    assert "no-such-printerd" in done.stderr and "Unknown key 'NoNewPriviledges'" in done.stderr


@needs_analyze
def test_systemd_analyze_security_exposure_is_at_most_2(installed):
    done = analyze("security", "--offline=yes", "--no-pager", str(service_of(installed)))
    m = re.search(r"Overall exposure level for printerd\.service: (\d+\.\d+)", done.stdout)
    assert m, done.stdout[-2000:] + done.stderr
    assert float(m.group(1)) <= 2.0, done.stdout
    # What stays open is what the printer and numba need, and nothing else:
    open_checks = {line.split()[1].split("=")[0] for line in done.stdout.splitlines() if line.startswith("✗")}
    assert "MemoryDenyWriteExecute" in open_checks       # numba's JIT, see below
    assert "PrivateDevices" in open_checks               # the printer's device nodes
    assert not open_checks & {"NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp", "User",
                              "CapabilityBoundingSet", "SystemCallFilter", "RestrictNamespaces"}


def test_the_unit_keeps_memory_deny_write_execute_off_because_numba_needs_it(tmp_path):
    """PR_SET_MDWE is the kernel's form of MemoryDenyWriteExecute=yes: numba then cannot start."""
    assert re.search(r"^MemoryDenyWriteExecute=no$", (UNITS / "printerd.service").read_text(), re.M)
    if sys.platform != "linux" or tuple(map(int, os.uname().release.split(".")[:2])) < (6, 3):
        pytest.skip("PR_SET_MDWE needs Linux 6.3")
    script = tmp_path / "jit.py"
    script.write_text(
        "import ctypes, sys\n"
        "if sys.argv[1] == 'mdwe':\n"
        "    libc = ctypes.CDLL(None, use_errno=True)\n"
        "    assert libc.prctl(65, 1, 0, 0, 0) == 0, ctypes.get_errno()  # PR_SET_MDWE, REFUSE_EXEC_GAIN\n"
        "import numba\n"
        "print(numba.njit(lambda x: x + 1)(41))\n")
    free = subprocess.run([sys.executable, str(script), "free"], capture_output=True, text=True, timeout=300)
    assert free.returncode == 0 and free.stdout.strip() == "42", free.stderr
    denied = subprocess.run([sys.executable, str(script), "mdwe"], capture_output=True, text=True, timeout=300)
    assert denied.returncode != 0 and "executable memory" in denied.stderr


# -- sysusers, udev ----------------------------------------------------------------------------

@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers not installed")
def test_sysusers_creates_the_user_and_the_memberships(tmp_path, installed):
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    for name in ("passwd", "group"):  # the host's lp and dialout already exist, as on Debian
        shutil.copy(f"/etc/{name}", root / "etc" / name)
    done = subprocess.run(["systemd-sysusers", f"--root={root}",
                           str(installed / "etc/sysusers.d/printerd.conf")], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    users = {f[0]: f for f in (ln.split(":") for ln in (root / "etc/passwd").read_text().splitlines())}
    groups = {f[0]: f for f in (ln.split(":") for ln in (root / "etc/group").read_text().splitlines())}
    user = users["printerd"]
    assert int(user[2]) < 1000 and user[5] == "/var/lib/printerd" and user[6].endswith("nologin")
    assert user[3] == groups["printerd"][2]
    assert "printerd" in groups["dialout"][3].split(",") and "printerd" in groups["lp"][3].split(",")


def test_the_api_socket_lets_cupsds_lp_in_without_supplementary_groups():
    """cupsd runs backends with its Group only: the socket's own group must be lp, in the
    socket unit and in the shipped config (a daemon started by hand), and the default."""
    from printerd.daemon.config import load_config

    socket_unit = (UNITS / "printerd.socket").read_text()
    assert re.search(r"^SocketGroup=lp$", socket_unit, re.M) and re.search(r"^SocketMode=0660$", socket_unit, re.M)
    shipped = load_config(UNITS / "printerd.toml")
    assert shipped.socket_group == "lp" and shipped.socket_mode == 0o660


def test_udev_rule_matches_what_the_unit_allows():
    rules = [ln for ln in (UNITS / "70-printerd.rules").read_text().splitlines() if ln and not ln.startswith("#")]
    service = (UNITS / "printerd.service").read_text()
    groups = set(re.search(r"^SupplementaryGroups=(.*)$", service, re.M).group(1).split())
    for rule in rules:
        pairs = [p.strip() for p in rule.split(", ")]
        for p in pairs:
            assert re.fullmatch(r'(SUBSYSTEM|KERNEL|ENV\{\w+\})=="[^"]+"|(GROUP|MODE)="[^"]+"', p), p
        group = re.search(r'GROUP="(\w+)"', rule).group(1)
        assert group in groups, f"{rule}: group {group} is not one of the service's {groups}"
    # The USB printer match is the one systemd's own rules use for printer.target.
    assert any('ENV{DEVTYPE}=="usb_device", ENV{ID_USB_INTERFACES}=="*:0701??:*"' in r for r in rules)
    allowed = set(re.findall(r"^DeviceAllow=char-(\S+) rw$", service, re.M))
    assert allowed == {"usb_device", "usb", "ttyUSB", "ttyACM", "ttyS", "pts"}
