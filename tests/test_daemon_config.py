"""printerd.daemon.config: the issue's example config as written, defaults, one-line errors."""

from __future__ import annotations

import grp
import os
from pathlib import Path

import pytest

from printerd.daemon.config import ConfigError, check_settings, default_config, load_config, parse_config

EXAMPLE = '''
spool = "/var/spool/printerd"
socket = "/run/printerd/printerd.sock"
[printers.sim]
device = "sim"                       # or "/dev/ttyUSB0", "usb:VID:PID"
inkset = "alps-reference"
dpi = 150
sim-options = ["--record", "/var/spool/printerd/printed"]  # for `python -m sim serve`
'''


def test_the_example_config_works_as_written(tmp_path):
    path = tmp_path / "printerd.toml"
    path.write_text(EXAMPLE)
    cfg = load_config(path)
    assert cfg.spool == Path("/var/spool/printerd") and cfg.socket == Path("/run/printerd/printerd.sock")
    assert cfg.journal == Path("/var/spool/printerd/journal.sqlite")
    (p,) = cfg.printers
    assert (p.name, p.device, p.inkset, p.dpi) == ("sim", "sim", "alps-reference", 150)
    assert p.sim_options == ("--record", "/var/spool/printerd/printed")
    assert cfg.socket_mode == 0o660 and cfg.max_document_bytes == 256 << 20
    assert cfg.mapping.method == "cluster" and cfg.mapping.metric == "1/f" and cfg.mapping.seed == 0


def test_keys_types_and_units(tmp_path):
    cfg = parse_config({
        "socket-mode": "0640", "socket-group": "", "operator-group": grp.getgrgid(os.getgid()).gr_name, "max-document-size": "10M",
        "retention": "2h", "workers": 2, "prepare-ahead": 0,
        "mapping": {"method": "clip", "clusters": 8, "seed": 7},
        "halftone": {"method": "floyd-steinberg", "band-rows": 16, "limits": {"black": 0.5}},
        "printers": {"a": {"device": "usb:1209:0001:SN9"}, "b": {"device": "/dev/ttyUSB0", "dpi": 300,
                                                                 "mapping": {"seed": 3}}},
    }, "t.toml")
    assert cfg.socket_mode == 0o640 and cfg.socket_group is None and cfg.operator_group == grp.getgrgid(os.getgid()).gr_name
    assert cfg.max_document_bytes == 10 << 20 and cfg.retention == 7200.0
    assert (cfg.workers, cfg.prepare_ahead) == (2, 0)
    assert (cfg.mapping.method, cfg.mapping.n_clusters, cfg.mapping.seed) == ("clip", 8, 7)
    assert cfg.halftone.band_rows == 16 and dict(cfg.halftone.limits) == {"black": 0.5}
    a, b = cfg.printers
    assert a.url == "usb://1209:0001?serial=SN9" and b.url == "/dev/ttyUSB0"
    # a printer's own mapping table starts from the global one
    assert cfg.mapping_for(b).seed == 3 and cfg.mapping_for(b).method == "clip"
    assert cfg.mapping_for(a) == cfg.mapping


@pytest.mark.parametrize("text, needle", [
    ('spool = 3', "spool: must be string"),
    ('sockt = "/x"', "sockt: unknown key"),
    ('[printers.p]\ndpi = "150"', "printers.p.dpi: must be integer"),
    ('[printers.p]\ndevize = "sim"', "printers.p.devize: unknown key"),
    ('[printers.p]\ndevice = "/dev/ttyS0"\nsim-options = ["--x"]', "printers.p.sim-options: only for"),
    ('[printers.p]\ndevice = "usb:zz:1"', "printers.p.device"),
    ('socket-mode = "rw"', "socket-mode"),
    ('max-document-size = "lots"', "max-document-size"),
    ('[mapping]\nclusters = 0', "mapping.clusters"),
    ('[halftone]\nlimits = {black = 2}', "halftone.limits.black"),
    ('[printers."a b"]', "printer name"),
    ('spool = ', "printerd.toml"),
    # values no job could use: refused when the config is read, not when a job first uses them
    ('[mapping]\nmethod = "bogus"', "mapping.method: unknown svBRDF mapping method 'bogus'"),
    ('[mapping]\nmetric = "2/f"', "mapping.metric: unknown metric '2/f'"),
    ('[mapping]\nmethod = "clip"\nparams = {sharpness = 3}', "mapping.params: svBRDF mapping method 'clip'"),
    ('[mapping]\nparams = {alpha = -1}', "mapping.params: alpha must be"),
    ('[mapping]\nseed = -1', "mapping.seed: must be an integer in 0.."),
    ('[halftone]\nmethod = "bogus"', "halftone.method: unknown method 'bogus'"),
    ('[halftone]\nresample = "cubic"', "halftone.resample"),
    ('[halftone]\nlimits = {blak = 0.5}', "halftone.limits.blak: not a physical ink of the ink set 'alps-reference'"),
    ('[printers.p]\n[printers.p.halftone]\nlimits = {blak = 0.5}', "printers.p.halftone.limits.blak"),
    ('[printers.p]\n[printers.p.mapping]\nmethod = "bogus"', "printers.p.mapping.method"),
    ('[printers.p]\ninkset = "no-such-inks"', "printers.p.inkset: no-such-inks"),
    ('[printers.p]\ninkset = "inks/missing.json"', "printers.p.inkset"),
    ('[printers.p]\nreconnect-timeout = nan', "printers.p.reconnect-timeout: must be a finite"),
    ('[printers.p]\nreconnect-timeout = -inf', "printers.p.reconnect-timeout"),
    ('operator-group = "no-such-group-p29"', "operator-group: no group 'no-such-group-p29'"),
    ('socket-group = "no-such-group-p29"', "socket-group: no group"),
])
def test_bad_config_is_one_line_naming_file_and_key(tmp_path, text, needle):
    path = tmp_path / "printerd.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        check_settings(load_config(path))  # the daemon runs both before it accepts a config
    message = str(info.value)
    assert "\n" not in message and str(path) in message and needle in message


def test_the_config_is_read_bounded(tmp_path):
    zero = tmp_path / "printerd.toml"
    zero.symlink_to("/dev/zero")
    with pytest.raises(ConfigError) as info:
        load_config(zero)
    assert str(zero) in str(info.value) and "/dev/zero" in str(info.value) and "not a regular file" in str(info.value)
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (1 << 20) + "\n")  # a valid TOML comment, over the limit
    with pytest.raises(ConfigError, match=r"big.toml: larger than 1048576 bytes"):
        load_config(big)


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="printerd.toml"):
        load_config(tmp_path / "printerd.toml")


def test_default_config_runs_one_sim_printer_under_the_runtime_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    cfg = default_config()
    assert [p.device for p in cfg.printers] == ["sim"]
    assert cfg.spool.parent == tmp_path / "printerd" and cfg.socket.parent == tmp_path / "printerd"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    cfg = default_config()
    assert cfg.socket.parent.name.startswith("printerd-")
    assert load_config(None).printers == cfg.printers


def test_the_daemon_refuses_a_bad_value_at_start_and_keeps_its_config_on_sighup(tmp_path):
    import signal
    import subprocess
    import sys

    from printerd.testing import QUICK_MAPPING, SOURCE_ROOT, DaemonProcess, small_document, wait_until

    daemon = DaemonProcess(tmp_path / "d", extra=QUICK_MAPPING, verbose=True)
    good = daemon.config.read_text()
    daemon.config.write_text(good.replace('method = "clip"', 'method = "bogus"'))
    done = subprocess.run([sys.executable, "-m", "printerd", "serve", "--config", str(daemon.config)],
                          env={**os.environ, "PYTHONPATH": str(SOURCE_ROOT)}, capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)
    assert done.returncode == 2
    (line,) = done.stderr.splitlines()
    assert str(daemon.config) in line and "mapping.method: unknown svBRDF mapping method 'bogus'" in line, line
    daemon.config.write_text(good)
    with daemon.start(connected=False):
        client = daemon.client()
        for n, bad in enumerate((good.replace('method = "clip"', 'method = "bogus"'), None), 1):
            if bad is None:  # a config symlinked to /dev/zero: refused at once, memory untouched
                daemon.config.unlink()
                daemon.config.symlink_to("/dev/zero")
            else:
                daemon.config.write_text(bad)
            daemon.process.send_signal(signal.SIGHUP)
            wait_until(lambda: daemon.log_text().count("reload failed") == n, message="reload refused")
        log = daemon.log_text()
        assert "mapping.method" in log and "not a regular file" in log
        # still the old config: a job maps with clip and prints
        job = client.submit(small_document())
        assert client.wait(job["id"])["state"] == "completed"


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "soon"])
def test_drain_timeout_must_be_finite_seconds(value, capsys):
    from printerd.daemon.serve import run

    with pytest.raises(SystemExit) as info:
        run(["--drain-timeout", value])
    assert info.value.code == 2
    assert f"--drain-timeout: {value!r} is not a number of seconds >= 0" in capsys.readouterr().err
