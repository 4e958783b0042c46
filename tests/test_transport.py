"""Transports: loopback pair semantics, pacing, fault injection, URL dispatch."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from devices.transport import (
    TRANSPORTS,
    FaultyTransport,
    TransportClosed,
    loopback_pair,
    open_transport,
    url_scheme,
)


def test_loopback_moves_bytes_both_ways_in_order():
    a, b = loopback_pair("t")
    assert a.url == "loop://t#a" and b.url == "loop://t#b"
    a.write(b"hello ")
    a.write(b"world")
    assert b.read(100, timeout=1.0) == b"hello world"
    b.write(b"x" * 10)
    assert a.read(4, timeout=1.0) == b"xxxx"
    assert a.read(100, timeout=1.0) == b"x" * 6
    assert a.read(100, timeout=0.01) == b""


def test_loopback_close_reaches_the_peer_after_pending_bytes():
    a, b = loopback_pair()
    a.write(b"last words")
    a.close()
    assert b.read(100, timeout=1.0) == b"last words"
    with pytest.raises(TransportClosed):
        b.read(100, timeout=1.0)
    with pytest.raises(TransportClosed):
        b.write(b"anyone?")
    with pytest.raises(TransportClosed):
        a.write(b"x")
    a.close()  # idempotent


def test_blocked_reader_wakes_on_peer_close():
    a, b = loopback_pair()
    errors = []

    def reader():
        try:
            b.read(10, timeout=5.0)
        except TransportClosed as exc:
            errors.append(exc)

    t = threading.Thread(target=reader)
    t.start()
    # Close only once the reader is blocked in read (waiting on the pipe's condition), or
    # the test could pass with a read that began after the close.
    deadline = time.monotonic() + 5
    while not b._rx.cond._waiters:  # noqa: SLF001  (the state the test is about)
        assert time.monotonic() < deadline and t.is_alive(), "the reader never blocked"
        threading.Event().wait(0.001)
    a.close()
    t.join(timeout=5.0)
    assert not t.is_alive() and len(errors) == 1


def test_paced_loopback_delivers_no_faster_than_the_baud_rate():
    a, b = loopback_pair(baudrate=100_000)  # 10 kB/s
    data = bytes(range(256)) * 4
    start = time.monotonic()
    a.write(data)
    got = bytearray()
    while len(got) < len(data):
        got += b.read(4096, timeout=2.0)
    # A lower bound only (a correctness property of pacing, not a speed test).
    assert time.monotonic() - start >= len(data) * 10 / 100_000 * 0.9
    assert bytes(got) == data


def test_faulty_transport_is_deterministic_and_counts_faults():
    data = bytes(range(256)) * 40
    outs = []
    for _ in range(2):
        a, b = loopback_pair()
        f = FaultyTransport(a, bit_error_rate=1e-3, drop_rate=0.01, duplicate_rate=0.01, seed=42)
        f.write(data)
        outs.append(b.read(1 << 20, timeout=1.0))
    assert outs[0] == outs[1] != data
    s = f.stats
    assert s.bytes_written == len(data)
    assert len(outs[0]) == len(data) - s.bytes_dropped + s.bytes_duplicated
    assert 0 < s.bytes_dropped and 0 < s.bytes_duplicated and 0 < s.bits_flipped


def test_faulty_bit_flips_only():
    a, b = loopback_pair()
    f = FaultyTransport(a, bit_error_rate=0.01, seed=1)
    data = bytes(5000)
    f.write(data)
    out = np.frombuffer(b.read(1 << 20, timeout=1.0), dtype=np.uint8)
    assert out.size == len(data)
    ones = int(np.unpackbits(out).sum())
    # Binomial(40000, 0.01): mean 400, sd ~20; flips of one bit twice cancel.
    assert 300 < ones <= f.stats.bits_flipped
    with pytest.raises(ValueError, match="drop_rate"):
        FaultyTransport(a, drop_rate=1.5)


def test_open_transport_dispatch():
    assert url_scheme("/dev/ttyUSB0") == "serial"
    assert url_scheme("USB://04b8:0202") == "usb"
    assert "loop" in TRANSPORTS
    a = open_transport("loop://dispatch-test")
    b = open_transport("loop://dispatch-test")
    a.write(b"ping")
    assert b.read(10, timeout=1.0) == b"ping"
    with pytest.raises(ValueError, match="no transport for scheme 'nosuch'"):
        open_transport("nosuch://x")
    with pytest.raises(ValueError, match="needs a name"):
        open_transport("loop://")


def test_open_transport_imports_the_backends_it_needs():
    # A fresh interpreter that never imported devices.serial_port still opens serial URLs.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from devices.transport import open_transport, TRANSPORTS\n"
        "assert 'devices.serial_port' not in sys.modules\n"
        "try:\n"
        "    open_transport('serial:///nonexistent/tty-printerd-test')\n"
        "except ValueError as exc:\n"
        "    assert 'no transport for scheme' not in str(exc), exc\n"
        "except OSError:\n"
        "    pass\n"
        "assert 'serial' in TRANSPORTS\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_pyusb_is_optional():
    # pyusb is imported only for usb:// and USB discovery. A fresh interpreter where it
    # cannot be imported still loads the driver and the CLI, opens serial URLs, lists no
    # USB printers, and says what is missing for usb://.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "class NoUsb:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'usb' or name.startswith('usb.'):\n"
        "            raise ImportError('No module named usb (blocked by the test)')\n"
        "sys.meta_path.insert(0, NoUsb())\n"
        "import devices.driver, devices.cli, devices.discovery\n"
        "from devices.transport import open_transport\n"
        "from devices.errors import TransportError\n"
        "assert devices.discovery.list_usb_printers() == []\n"
        "try:\n"
        "    open_transport('usb://1209:0001')\n"
        "except TransportError as exc:\n"
        "    assert 'pyusb' in str(exc), exc\n"
        "else:\n"
        "    raise AssertionError('usb:// opened without pyusb')\n"
        "try:\n"
        "    open_transport('/nonexistent/tty-printerd-test')\n"
        "except TransportError as exc:\n"
        "    assert 'tty-printerd-test' in str(exc)\n"
        "print('ok')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout == "ok\n", proc.stderr


def test_the_driver_does_not_import_pyusb():
    import subprocess
    import sys

    code = ("import sys, devices.driver, devices.cli, devices.discovery, sim.pty_server\n"
            "assert 'usb' not in sys.modules, 'usb imported'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
