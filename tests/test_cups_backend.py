"""The printerd CUPS backend run as cupsd runs it (a process, arguments, DEVICE_URI, stderr
messages, exit codes), without cupsd; and its device-URI and device-line formats.

The printing paths (a daemon, the simulator, a real cupsd) are in tests/test_cups_print.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from printerd.cups import backend as b

REPO = Path(__file__).resolve().parent.parent


def run_backend(*args: str, uri: str | None = "printerd:/sim", socket: str = "/nonexistent/printerd.sock",
                stdin: bytes = b"") -> subprocess.CompletedProcess:
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": str(REPO), "PRINTERD_SOCKET": socket}
    if uri is not None:
        env["DEVICE_URI"] = uri
    return subprocess.run([sys.executable, "-m", "printerd.cups.backend", *args], env=env, input=stdin,
                          capture_output=True, timeout=60)


def test_exit_codes_are_backend7s():
    assert (b.CUPS_BACKEND_OK, b.CUPS_BACKEND_FAILED, b.CUPS_BACKEND_AUTH_REQUIRED, b.CUPS_BACKEND_HOLD,
            b.CUPS_BACKEND_STOP, b.CUPS_BACKEND_CANCEL, b.CUPS_BACKEND_RETRY,
            b.CUPS_BACKEND_RETRY_CURRENT) == (0, 1, 2, 3, 4, 5, 6, 7)


def test_discovery_without_a_daemon_lists_nothing_and_succeeds():
    r = run_backend(uri=None)
    assert r.returncode == b.CUPS_BACKEND_OK
    assert r.stdout == b""
    assert r.stderr.decode().startswith("DEBUG: printerd: no devices listed: printerd is not reachable at "
                                        "/nonexistent/printerd.sock (no such socket)")


@pytest.mark.parametrize("args", [("1",), ("1", "alice", "t", "1"), ("1", "a", "t", "1", "", "f", "extra")])
def test_wrong_argument_count_is_usage_and_failed(args):
    r = run_backend(*args)
    assert r.returncode == b.CUPS_BACKEND_FAILED
    assert r.stderr.decode() == "Usage: printerd job-id user title copies options [file]\n"


def test_a_job_with_the_daemon_down_exits_retry(tmp_path):
    doc = tmp_path / "card.svbrdf"
    doc.write_bytes(b"PK\x03\x04whatever")
    r = run_backend("7", "alice", "card", "1", "", str(doc))
    assert r.returncode == b.CUPS_BACKEND_RETRY
    assert r.stderr.decode() == ("INFO: printerd is not reachable at /nonexistent/printerd.sock (no such socket): "
                                 "CUPS will retry the job\n")


def test_a_job_from_stdin_with_the_daemon_down_exits_retry():
    r = run_backend("7", "alice", "card", "1", "", stdin=b"PK\x03\x04")
    assert r.returncode == b.CUPS_BACKEND_RETRY


@pytest.mark.parametrize("uri, words", [
    ("socket://127.0.0.1:9100", "is not a printerd: URI"),
    ("printerd://host/sim", "no host"),
    ("printerd:/", "expected printerd:/PRINTER"),
    ("printerd:/sim?operator-timeout=-3", "operator-timeout must be a positive number"),
    ("printerd:/sim?operator-timeout=nan", "operator-timeout must be a positive number"),
    ("printerd:/sim?colour=1", "unknown option 'colour'"),
])
def test_a_bad_device_uri_fails_the_job_naming_it(uri, words, tmp_path):
    r = run_backend("7", "alice", "card", "1", "", str(tmp_path / "x"), uri=uri)
    assert r.returncode == b.CUPS_BACKEND_FAILED
    err = r.stderr.decode()
    assert err.startswith("ERROR: device URI ") and words in err and len(err.splitlines()) == 1


def test_no_device_uri_fails_the_job():
    r = run_backend("7", "alice", "card", "1", "", uri=None)
    assert r.returncode == b.CUPS_BACKEND_FAILED
    assert r.stderr.decode().startswith("ERROR: device URI '' is not a printerd: URI")


@pytest.mark.parametrize("copies", ["0", "-1", "two"])
def test_bad_copies_fail_the_job(copies, tmp_path):
    r = run_backend("7", "alice", "card", copies, "", str(tmp_path / "x"))
    assert r.returncode == b.CUPS_BACKEND_FAILED
    assert r.stderr.decode() == f"ERROR: copies must be a positive integer, not {copies!r}\n"


def test_an_unreadable_print_file_fails_the_job(tmp_path):
    r = run_backend("7", "alice", "card", "1", "", str(tmp_path / "missing"))
    assert r.returncode == b.CUPS_BACKEND_FAILED
    assert r.stderr.decode() == "ERROR: cannot read the print file: No such file or directory\n"


def test_device_uri_round_trip():
    assert b.parse_device_uri("printerd:/sim") == {"printer": "sim", "operator_timeout": b.OPERATOR_TIMEOUT}
    assert b.parse_device_uri("printerd:///sim") == {"printer": "sim", "operator_timeout": b.OPERATOR_TIMEOUT}
    assert b.parse_device_uri("printerd:/sim?operator-timeout=2.5")["operator_timeout"] == 2.5
    for name in ("sim", "big printer", "a%b", "ünï"):
        assert b.parse_device_uri(b.device_uri(name))["printer"] == name
    assert b.device_uri("big printer") == "printerd:/big%20printer"


def test_device_lines_quote_what_they_carry():
    lines = b.device_lines([
        {"name": "sim", "model": "printerd simulated printer", "ieee1284_id": "MFG:printerd;MDL:sim;CMD:PRINTERD;"},
        {"name": "odd one", "model": 'say "hi" \\ bye'},
    ])
    assert lines[0] == ('direct printerd:/sim "printerd simulated printer" "printerd sim" '
                        '"MFG:printerd;MDL:sim;CMD:PRINTERD;" ""')
    assert lines[1] == ('direct printerd:/odd%20one "say \\"hi\\" \\\\ bye" "printerd odd one" '
                        '"MFG:printerd;MDL:odd one;CMD:PRINTERD;" ""')


def test_relay_sends_state_changes_once_and_marker_attributes(capsys):
    relay = b._Relay()
    printer = {"state_reasons": ["media-empty"], "connected": True,
               "inks": [{"name": "silver", "level": 80, "color": "#c0c0c0", "type": "toner"},
                        {"name": "clear gloss", "level": 5, "color": "none", "type": "ink"}]}
    relay.printer(printer, stopped=True)
    relay.printer(printer, stopped=True)  # no change: nothing said
    relay.printer({"state_reasons": ["none"], "inks": printer["inks"]}, stopped=False)
    relay.printer({"state_reasons": ["marker-supply-low"], "connected": False, "inks": []}, stopped=False)
    assert capsys.readouterr().err.splitlines() == [
        "STATE: +media-empty-error",
        "ATTR: marker-levels=80,5 marker-names=silver,'clear gloss' marker-colors=#c0c0c0,none marker-types=toner,ink",
        "STATE: -media-empty-error",
        "STATE: +marker-supply-low-warning +offline-report",
    ]


def test_relay_info_carries_stage_detail_progress_and_copy(capsys):
    relay = b._Relay()
    job = {"id": 4, "state": "processing", "stage": "halftoning", "stage_detail": "band 2 of 5", "progress": 0.25}
    relay.job(job, 1, 1)
    relay.job(job, 1, 1)
    relay.job({**job, "state": "processing-stopped", "message": "paper out"}, 2, 3)
    assert capsys.readouterr().err.splitlines() == [
        "INFO: printerd job 4: halftoning, band 2 of 5 (25%)",
        "INFO: printerd job 4: halftoning, band 2 of 5 (25%), copy 2 of 3: paper out",
    ]


def test_an_unknown_ink_level_is_minus_one_for_cups(capsys):
    relay = b._Relay()
    relay.printer({"state_reasons": ["none"], "inks": [{"name": "silver", "level": None, "color": "#c0c0c0",
                                                        "type": "ribbon"},
                                                       {"name": "gold", "level": 101, "color": "#d4af37",
                                                        "type": "ribbon"}]}, stopped=False)
    assert capsys.readouterr().err == ("ATTR: marker-levels=-1,100 marker-names=silver,gold "
                                       "marker-colors=#c0c0c0,#d4af37 marker-types=ribbon,ribbon\n")


def test_a_retried_job_whose_document_was_refused_is_not_submitted_again(tmp_path):
    """A retry (the daemon went away while the backend followed the job) of a CUPS job whose
    daemon job aborted on its document follows that job: it fails, it is not sent again (the
    soak saw one truncated document become daemon jobs 84 and 91)."""
    from printerd.testing import QUICK_MAPPING, DaemonProcess, wait_until

    with DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING) as daemon:
        client = daemon.client()
        first = client.submit(b"not a zip", printer="sim", title="t", origin="cups:7")
        wait_until(lambda: client.job(first["id"])["state"] == "aborted", message="the bad document aborted")
        r = run_backend("7", "alice", "t", "1", "", stdin=b"not a zip", socket=str(daemon.socket))
        assert r.returncode == b.CUPS_BACKEND_FAILED, r.stderr
        assert [j["id"] for j in client.jobs(all=True) if j["origin"] == "cups:7"] == [first["id"]]
