"""Who may do what through the API, by the kernel's word (``SO_PEERCRED``), on a real daemon.

Run as root: the test creates throwaway users and groups (``useradd``/``groupadd``, removed
afterwards) and runs each client in a forked child that drops to that user with
``os.setgroups``/``os.setgid``/``os.setuid``, so the daemon sees a real other uid:

- ``alice`` and ``bob``: ordinary users in the socket's group;
- ``op``: in the socket's group and the operator group;
- ``outsider``: in neither, so the socket's permissions keep it out.
"""

from __future__ import annotations

import grp
import json
import os
import pwd
import shutil
import stat
import subprocess
import tempfile
import traceback
from pathlib import Path

import pytest

from printerd.client import ApiError, Client, DaemonUnreachable
from printerd.testing import QUICK_MAPPING, DaemonProcess, small_document

# Made here, in the parent: a child that dropped root may no longer read the interpreter's
# own lazily imported modules (they live under root's home).
DOC = small_document(1)

pytestmark = [
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root: creates users and setuid()s clients to them"),
    pytest.mark.skipif(shutil.which("useradd") is None, reason="needs useradd/groupadd"),
]

TAG = f"pdt{os.getpid() % 100000}"  # unique per test run: names are at most 32 characters


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def accounts():
    """name -> (uid, gid) of the throwaway users; the socket and operator group names."""
    sock_group, ops_group = f"{TAG}sock", f"{TAG}ops"
    users = {"alice": [sock_group], "bob": [sock_group], "op": [sock_group, ops_group], "outsider": []}
    created_groups, created_users = [], []
    try:
        for g in (sock_group, ops_group):
            _run("groupadd", "--system", g)
            created_groups.append(g)
        for short, groups in users.items():
            name = f"{TAG}{short}"
            cmd = ["useradd", "--system", "--no-create-home", "--shell", "/usr/sbin/nologin", "--user-group"]
            if groups:
                cmd += ["--groups", ",".join(groups)]
            _run(*cmd, name)
            created_users.append(name)
        yield {"users": {short: f"{TAG}{short}" for short in users}, "sock_group": sock_group,
               "ops_group": ops_group}
    finally:
        for name in created_users:
            subprocess.run(["userdel", name], capture_output=True, timeout=60)
        for g in created_groups:
            subprocess.run(["groupdel", g], capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def daemon(accounts):
    # Not under pytest's tmp_path: that is 0700 root, and the other users must reach the socket.
    root = Path(tempfile.mkdtemp(prefix="pdsec-", dir="/tmp"))
    root.chmod(0o755)
    d = DaemonProcess(root, extra='socket-mode = "0660"\n' + QUICK_MAPPING, socket_group=accounts["sock_group"],
                      operator_group=accounts["ops_group"])
    with d:
        client = d.client()
        client.pause("sim")  # jobs stay queued: what matters here is who may touch them
        yield d
    shutil.rmtree(root, ignore_errors=True)


def as_user(name: str | None, fn, *, extra_groups: tuple[str, ...] = ()):
    """Run ``fn()`` in a forked child as user ``name`` (None: stay root); its result.

    The child drops to the user's groups (plus ``extra_groups``), gid and uid before calling
    ``fn``; an :class:`ApiError` comes back as ``{"status", "code", "message"}``, an
    unreachable daemon as ``{"unreachable": message}``.
    """
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 0
        try:
            os.close(read_fd)
            if name is not None:
                pw = pwd.getpwnam(name)
                groups = os.getgrouplist(name, pw.pw_gid) + [grp.getgrnam(g).gr_gid for g in extra_groups]
                os.setgroups(groups)
                os.setgid(pw.pw_gid)
                os.setuid(pw.pw_uid)
            try:
                result = {"ok": fn()}
            except ApiError as exc:
                result = {"status": exc.status, "code": exc.code, "message": exc.message}
            except DaemonUnreachable as exc:
                result = {"unreachable": str(exc)}
            data = json.dumps(result).encode()
        except BaseException:  # noqa: BLE001 - reported to the parent
            data = json.dumps({"crash": traceback.format_exc()}).encode()
            code = 1
        with os.fdopen(write_fd, "wb") as out:
            out.write(data)
        os._exit(code)
    os.close(write_fd)
    with os.fdopen(read_fd, "rb") as inp:
        data = inp.read()
    os.waitpid(pid, 0)
    result = json.loads(data)
    assert "crash" not in result, result["crash"]
    return result


def test_the_socket_has_the_configured_mode_and_group(daemon, accounts):
    st = daemon.socket.lstat()
    assert stat.S_ISSOCK(st.st_mode)
    assert stat.S_IMODE(st.st_mode) == 0o660
    assert st.st_gid == grp.getgrnam(accounts["sock_group"]).gr_gid


def test_another_mode_and_no_group_are_as_configured_too(accounts):
    root = Path(tempfile.mkdtemp(prefix="pdsec-", dir="/tmp"))
    root.chmod(0o755)
    try:
        with DaemonProcess(root, extra='socket-mode = "0600"\n', socket_group="") as d:
            st = d.socket.lstat()
            assert stat.S_IMODE(st.st_mode) == 0o600
            assert st.st_gid == os.getgid()  # the daemon's own group
            # 0600 root: even a member of no group in particular is kept out by the kernel
            r = as_user(accounts["users"]["alice"], lambda: Client(d.socket).status())
            assert "unreachable" in r and "permission denied" in r["unreachable"]
    finally:
        shutil.rmtree(root, ignore_errors=True)


def test_a_user_outside_the_socket_group_cannot_connect(daemon, accounts):
    r = as_user(accounts["users"]["outsider"], lambda: Client(daemon.socket).status())
    assert "unreachable" in r, r
    assert "permission denied" in r["unreachable"] and "group" in r["unreachable"]


def test_the_submitter_uid_owns_the_job(daemon, accounts):
    alice = accounts["users"]["alice"]
    r = as_user(alice, lambda: Client(daemon.socket).submit(DOC, title="alice's", hold=True))
    job = r["ok"]
    assert job["owner_uid"] == pwd.getpwnam(alice).pw_uid
    assert job["owner"] == alice and job["requesting_user"] == alice
    # and the journal says so too, to another reader
    assert daemon.client().job(job["id"])["owner_uid"] == pwd.getpwnam(alice).pw_uid


def test_cancel_hold_release_of_another_users_job_is_refused(daemon, accounts):
    u = accounts["users"]
    job = as_user(u["alice"], lambda: Client(daemon.socket).submit(DOC, title="mine", hold=True))["ok"]
    for action in ("cancel", "hold", "release"):
        r = as_user(u["bob"], lambda: getattr(Client(daemon.socket), action)(job["id"]))
        assert r.get("status") == 403 and r["code"] == "forbidden", (action, r)
        assert u["alice"] in r["message"] and u["bob"] in r["message"]
    assert daemon.client().job(job["id"])["state"] == "pending-held"  # untouched


def test_the_operator_group_may_act_on_anyones_job(daemon, accounts):
    u = accounts["users"]
    job = as_user(u["alice"], lambda: Client(daemon.socket).submit(DOC, title="x", hold=True))["ok"]
    r = as_user(u["op"], lambda: Client(daemon.socket).release(job["id"]))
    assert r["ok"]["state"] in ("pending", "processing")  # preparing may start at once
    # hold passes the check too: it holds the job, or finds it already being prepared (409)
    r = as_user(u["op"], lambda: Client(daemon.socket).hold(job["id"]))
    assert r.get("status") == 409 or r["ok"]["state"] == "pending-held", r
    r = as_user(u["op"], lambda: Client(daemon.socket).cancel(job["id"]))
    assert r["ok"]["id"] == job["id"]
    assert daemon.client().wait(job["id"])["state"] == "canceled"


def test_owners_may_act_on_their_own_jobs(daemon, accounts):
    bob = accounts["users"]["bob"]

    def own_job_lifecycle():
        c = Client(daemon.socket)
        job = c.submit(DOC, title="bob's", hold=True)
        held_again = c.hold(job["id"])["state"]
        released = c.release(job["id"])["state"]
        c.cancel(job["id"])
        return [held_again, released, c.wait(job["id"])["state"]]

    held_again, released, final = as_user(bob, own_job_lifecycle)["ok"]
    assert (held_again, final) == ("pending-held", "canceled") and released in ("pending", "processing")


def test_root_may_act_on_anyones_job(daemon, accounts):
    job = as_user(accounts["users"]["bob"], lambda: Client(daemon.socket).submit(DOC, hold=True))["ok"]
    daemon.client().cancel(job["id"])
    assert daemon.client().wait(job["id"])["state"] == "canceled"


def test_pause_and_resume_are_for_operators(daemon, accounts):
    u = accounts["users"]
    for action in ("pause", "resume"):
        r = as_user(u["alice"], lambda: getattr(Client(daemon.socket), action)("sim"))
        assert r.get("status") == 403 and r["code"] == "forbidden", (action, r)
        assert accounts["ops_group"] in r["message"]
    assert daemon.client().printer("sim")["paused"] is True  # as the fixture left it
    r = as_user(u["op"], lambda: Client(daemon.socket).pause("sim"))
    assert r["ok"]["paused"] is True


def test_user_name_is_believed_only_from_root_and_lp(daemon, accounts):
    u = accounts["users"]
    # bob may not claim to be alice ...
    r = as_user(u["bob"], lambda: Client(daemon.socket).submit(DOC, user=u["alice"], hold=True))
    assert r.get("status") == 403 and r["code"] == "forbidden"
    # ... but may name himself
    r = as_user(u["bob"], lambda: Client(daemon.socket).submit(DOC, user=u["bob"], hold=True))
    assert r["ok"]["requesting_user"] == u["bob"]
    # lp (the CUPS backend) may name the user it prints for: both are recorded
    lp = pwd.getpwnam("lp")
    r = as_user("lp", lambda: Client(daemon.socket).submit(DOC, user=u["alice"], origin="cups:57",
                                                           hold=True), extra_groups=(accounts["sock_group"],))
    job = r["ok"]
    assert (job["owner_uid"], job["owner"], job["requesting_user"], job["origin"]) == (
        lp.pw_uid, "lp", u["alice"], "cups:57")
    # the user it was queued for may act on it; another user may not
    r = as_user(u["bob"], lambda: Client(daemon.socket).cancel(job["id"]))
    assert r.get("status") == 403
    r = as_user(u["alice"], lambda: Client(daemon.socket).hold(job["id"]))
    assert r["ok"]["state"] == "pending-held"
    r = as_user(u["alice"], lambda: Client(daemon.socket).cancel(job["id"]))
    assert r["ok"]["state"] == "canceled"
    # root may name anyone
    job = daemon.client().submit(DOC, user="someone-remote", hold=True)
    assert (job["owner_uid"], job["requesting_user"]) == (0, "someone-remote")
