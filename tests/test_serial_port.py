"""The serial transport over a real pseudo-terminal (the slave is a tty pyserial opens)."""

from __future__ import annotations

import os
import threading
import tty

import pytest

from devices.serial_port import SerialOptions, open_serial, parse_serial_url
from devices.transport import TransportClosed, open_transport


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    state = {"master": master}
    yield state, path
    for fd in (state["master"], slave):
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def _read_exactly(fd: int, n: int) -> bytes:
    out = b""
    while len(out) < n:
        out += os.read(fd, n - len(out))
    return out


def test_bytes_cross_the_pty_both_ways(pty_pair):
    state, path = pty_pair
    with open_transport(f"serial://{path}?baud=921600") as port:
        assert port.port.baudrate == 921600
        payload = bytes(range(256)) * 64  # every byte value, including XON/XOFF and CR/LF
        received: list[bytes] = []
        # The pty buffers only a few KiB: drain the master while writing.
        reader = threading.Thread(target=lambda: received.append(
            _read_exactly(state["master"], len(payload))), daemon=True)
        reader.start()
        port.write(payload)
        reader.join(timeout=10)
        assert not reader.is_alive() and received == [payload]
        os.write(state["master"], payload[:4000])
        got = b""
        while len(got) < 4000:
            chunk = port.read(4000 - len(got), 1.0)
            assert chunk, "timed out with data pending"
            got += chunk
        assert got == payload[:4000]


def test_read_returns_empty_on_timeout_and_at_most_max_bytes(pty_pair):
    state, path = pty_pair
    with open_serial(path) as port:
        assert port.read(10, 0.01) == b""
        os.write(state["master"], b"0123456789")
        assert port.read(4, 1.0) == b"0123"
        assert port.read(100, 1.0) == b"456789"


def test_master_closing_is_transport_closed(pty_pair):
    state, path = pty_pair
    port = open_serial(path)
    os.close(state["master"])
    state["master"] = None
    with pytest.raises(TransportClosed, match="disconnected|read failed"):
        port.read(10, 1.0)
    port.close()
    with pytest.raises(TransportClosed, match="closed"):
        port.write(b"x")


def test_exclusive_open_refuses_a_second_process_handle(pty_pair):
    _, path = pty_pair
    with open_serial(path):
        with pytest.raises(TransportClosed, match="cannot open serial port"):
            open_serial(path)
        with open_serial(path, exclusive=False):
            pass


def test_missing_port_is_a_clear_error(tmp_path):
    with pytest.raises(TransportClosed, match="no-such-tty"):
        open_transport(str(tmp_path / "no-such-tty"))


def test_pyserial_urls_pass_through():
    with open_serial("loop://") as port:
        port.write(b"echo")
        assert port.read(10, 1.0) == b"echo"
    # loop:// in TRANSPORTS is the in-memory loopback; serial://loop:// reaches pyserial's.
    with open_transport("serial://loop://") as port:
        port.write(b"again")
        assert port.read(10, 1.0) == b"again"


def test_url_parsing_and_options():
    assert parse_serial_url("serial:///dev/ttyS0?baud=9600&rtscts=1") == (
        "/dev/ttyS0", {"baud": "9600", "rtscts": "1"})
    assert parse_serial_url("/dev/ttyUSB0") == ("/dev/ttyUSB0", {})
    assert parse_serial_url("spy:///dev/ttyUSB0") == ("spy:///dev/ttyUSB0", {})
    opts = SerialOptions.from_mapping({"baud": "921600", "xonxoff": "yes", "dsrdtr": "false"})
    assert (opts.baudrate, opts.xonxoff, opts.dsrdtr, opts.rtscts) == (921600, True, False, False)


@pytest.mark.parametrize("options, field", [
    ({"baud": "fast"}, "baud"),
    ({"baud": "-5"}, "baud"),
    ({"rtscts": "maybe"}, "rtscts"),
    ({"parity": "E"}, "parity"),
])
def test_bad_options_name_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        SerialOptions.from_mapping(options)


def test_bad_urls_are_refused():
    with pytest.raises(ValueError, match="names no device path"):
        parse_serial_url("serial://")
    with pytest.raises(ValueError, match="not a serial URL"):
        parse_serial_url("usb://1209:0001")


def test_a_device_that_stops_reading_fails_the_write_instead_of_hanging(pty_pair):
    # Nobody reads the master (a hung device, a stopped simulator): the pty buffer fills.
    # The write must end in TransportClosed within its bound, not block forever (it holds
    # the link's lock, so the link's timers and close() would hang behind it).
    _, path = pty_pair
    port = open_serial(f"{path}?baud=921600")
    outcome: list[BaseException] = []

    def write() -> None:
        try:
            port.write(b"\x55" * (1 << 20))
        except BaseException as exc:  # noqa: BLE001 - reported below
            outcome.append(exc)

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    writer.join(timeout=30)
    stuck = writer.is_alive()
    port.close()  # unblocks a stuck writer (EBADF), so the thread never outlives the test
    writer.join(timeout=10)
    assert not stuck, "write blocked on a device that stopped reading"
    assert len(outcome) == 1 and isinstance(outcome[0], TransportClosed), outcome
    assert "write" in str(outcome[0]).lower()
