"""printerd.daemon.config: the issue's example config as written, defaults, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from printerd.daemon.config import ConfigError, default_config, load_config, parse_config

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
        "socket-mode": "0640", "socket-group": "", "operator-group": "wheel", "max-document-size": "10M",
        "retention": "2h", "workers": 2, "prepare-ahead": 0,
        "mapping": {"method": "clip", "clusters": 8, "seed": 7},
        "halftone": {"method": "floyd-steinberg", "band-rows": 16, "limits": {"black": 0.5}},
        "printers": {"a": {"device": "usb:1209:0001:SN9"}, "b": {"device": "/dev/ttyUSB0", "dpi": 300,
                                                                 "mapping": {"seed": 3}}},
    }, "t.toml")
    assert cfg.socket_mode == 0o640 and cfg.socket_group is None and cfg.operator_group == "wheel"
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
])
def test_bad_config_is_one_line_naming_file_and_key(tmp_path, text, needle):
    path = tmp_path / "printerd.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message and needle in message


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
