"""``bind_unix_socket``: the API's socket file, on real sockets (no daemon needed)."""

from __future__ import annotations

import grp
import os
import socket
import stat

import pytest

from printerd.fronts.http import bind_unix_socket


def test_mode_is_set_before_anyone_can_connect_and_no_staging_is_left(tmp_path):
    path = tmp_path / "run" / "printerd.sock"  # the parent is created
    sock = bind_unix_socket(path, 0o640)
    try:
        st = path.lstat()
        assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o640
        assert sorted(p.name for p in path.parent.iterdir()) == ["printerd.sock"]
        client = socket.socket(socket.AF_UNIX)
        client.connect(str(path))  # it listens
        client.close()
    finally:
        sock.close()


def test_the_process_umask_is_left_alone(tmp_path):
    old = os.umask(0o022)
    try:
        bind_unix_socket(tmp_path / "s.sock", 0o600).close()
        assert os.umask(0o022) == 0o022
    finally:
        os.umask(old)


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a file another group needs root")
def test_the_group_is_given(tmp_path):
    group = grp.getgrnam("lp")
    sock = bind_unix_socket(tmp_path / "s.sock", 0o660, "lp")
    try:
        assert (tmp_path / "s.sock").lstat().st_gid == group.gr_gid
    finally:
        sock.close()


def test_an_unknown_group_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="socket group 'no-such-group-xyz' does not exist"):
        bind_unix_socket(tmp_path / "s.sock", 0o660, "no-such-group-xyz")
    assert not (tmp_path / "s.sock").exists()


def test_a_stale_socket_is_replaced_but_a_live_one_is_refused(tmp_path):
    path = tmp_path / "s.sock"
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(path))
    stale.close()  # the file stays, nothing listens
    live = bind_unix_socket(path, 0o600)
    try:
        with pytest.raises(FileExistsError, match="already running"):
            bind_unix_socket(path, 0o600)
        assert path.exists()  # the live daemon's socket is untouched
    finally:
        live.close()


def test_a_file_that_is_not_a_socket_is_never_replaced(tmp_path):
    path = tmp_path / "s.sock"
    path.write_text("precious")
    with pytest.raises(FileExistsError, match="not a socket"):
        bind_unix_socket(path, 0o600)
    assert path.read_text() == "precious"


def test_a_path_too_long_for_a_unix_socket_is_refused(tmp_path):
    with pytest.raises(ValueError, match="too long"):
        bind_unix_socket(tmp_path / ("x" * 120), 0o600)
