"""The daemon's TOML config (``printerd serve --config FILE``) and its embedded default.

Every key, its type and its default is listed in ``docs/daemon.md``; :func:`load_config`
refuses unknown keys, wrong types and values out of range with one line naming the file and
the key, so a typo never silently falls back to a default. :func:`check_settings` is the
second half, the checks that need the pipeline's libraries (numba, CasADi): an unknown
mapping or halftone method, metric or resampling, a keyword the method does not take, a
negative seed, a missing ink set, a limit on an ink the printer does not have. The daemon
runs it in a worker process at start (they load those libraries anyway; its own process
stays without them) and in its reload thread on SIGHUP, so no value that would fail every
job is accepted. The file is read bounded (:data:`MAX_CONFIG_BYTES`). Without a file, :func:`default_config` runs one
simulated printer with the spool and socket under ``$XDG_RUNTIME_DIR/printerd`` (or a
per-user folder in the temporary directory when that is unset).
"""

from __future__ import annotations

import grp
import math
import os
import stat
import re
import tempfile
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from printerd.pipeline import HalftoneSettings, MapSettings, load_inkset

__all__ = ["Config", "PrinterConfig", "ConfigError", "load_config", "default_config", "parse_config",
           "runtime_dir", "check_settings", "MAX_CONFIG_BYTES"]

#: The largest config file read (a config is a few kilobytes; this bounds a wrong path such
#: as a symlink to ``/dev/zero``).
MAX_CONFIG_BYTES = 1 << 20

#: Printer names: what fits an URL path segment and an IPP printer-name.
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kKmMgG]?)i?[bB]?\s*$")
_DURATION = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([smhd]?)\s*$")
_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30}
_SECONDS = {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400}


class ConfigError(ValueError):
    """A config file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class PrinterConfig:
    """One ``[printers.NAME]`` table.

    Attributes
    ----------
    name : str
    device : str
        ``"sim"`` (start ``python -m sim serve --pty`` as a child), a serial path or
        transport URL (``/dev/ttyUSB0``, ``serial:///dev/ttyS0?baud=921600``), or USB as
        ``usb:VID:PID[:SERIAL]`` (or ``usb://VID:PID?serial=...``).
    inkset : str
        Shipped ink-set name or ink-set file.
    dpi : int
        The printer's resolution; separations are made at it.
    sim_options : tuple of str
        Extra arguments of ``python -m sim serve`` (``device = "sim"`` only).
    reconnect_timeout : float
        Seconds the driver keeps reconnecting within a job before the job is stopped
        (the printer thread then keeps trying on its own).
    auto_resume : bool
        Resume a job stopped by a device condition as soon as the condition clears,
        without the operator's ``resume``.
    mapping, halftone : settings, optional
        Per-printer overrides of the global defaults.
    """

    name: str
    device: str = "sim"
    inkset: str = "alps-reference"
    dpi: int = 150
    sim_options: tuple[str, ...] = ()
    reconnect_timeout: float = 15.0
    auto_resume: bool = False
    mapping: MapSettings | None = None
    halftone: HalftoneSettings | None = None

    @property
    def url(self) -> str:
        """The transport URL of ``device`` (``usb:VID:PID:SERIAL`` -> ``usb://VID:PID?serial=SERIAL``)."""
        d = self.device
        if d.startswith("usb:") and not d.startswith("usb://"):
            parts = d[4:].split(":")
            url = "usb://" + ":".join(parts[:2])
            return url + (f"?serial={parts[2]}" if len(parts) > 2 and parts[2] else "")
        return d


@dataclass(frozen=True)
class Config:
    """The daemon's whole configuration (see ``docs/daemon.md``).

    Attributes
    ----------
    printers : tuple of PrinterConfig
        In file order; the first is the default printer.
    spool : Path
        Documents, separations and the journal (``journal.sqlite``).
    socket : Path
        The API's Unix socket.
    socket_mode : int
        Its permission bits (default ``0o660``).
    socket_group : str or None
        Its group (default ``"printerd"`` if that group exists).
    operator_group : str or None
        Members may cancel, hold and release anyone's jobs and pause/resume printers
        (default ``"lpadmin"`` if that group exists).
    max_document_bytes : int
        Largest document accepted (413 above it).
    workers : int
        Local worker processes for validating, mapping and halftoning (``workers = N``, or
        ``[workers] processes``); with Dask, the fallback's processes.
    dask : str or None
        ``[workers] dask``: the Dask scheduler, ``"tcp://HOST:PORT"``, or ``"local:N"`` for a
        ``LocalCluster`` of N worker processes the daemon starts (``docs/scale-out.md``).
    dask_fallback : str
        ``[workers] fallback``: ``"local"`` (prepare on local workers while the scheduler is
        unreachable) or ``"wait"`` (keep the jobs pending until it is back).
    swath_rows : int
        ``[workers] swath-rows``: printer rows per halftone task on Dask (rounded up to a
        multiple of the halftone's ``band-rows``).
    prepare_ahead : int
        Jobs per printer prepared (mapped and halftoned) ahead of the one printing.
    retention : float
        Seconds a finished job is kept in the journal.
    mapping, halftone
        Default settings of new jobs.
    source : str
        The file read, or ``"<default>"``.
    ipp_listen : tuple of (host, port)
        ``[ipp] listen``: the TCP addresses of the IPP Everywhere front (``docs/ipp.md``);
        empty (the default) means no IPP front.
    """

    printers: tuple[PrinterConfig, ...]
    spool: Path
    socket: Path
    socket_mode: int = 0o660
    socket_group: str | None = None
    operator_group: str | None = None
    max_document_bytes: int = 256 << 20
    workers: int = 1
    dask: str | None = None
    dask_fallback: str = "local"
    swath_rows: int = 512
    prepare_ahead: int = 1
    retention: float = 86400.0
    mapping: MapSettings = field(default_factory=MapSettings)
    halftone: HalftoneSettings = field(default_factory=HalftoneSettings)
    source: str = "<default>"
    ipp_listen: tuple[tuple[str, int], ...] = ()

    @property
    def journal(self) -> Path:
        """The SQLite job journal."""
        return self.spool / "journal.sqlite"

    def printer(self, name: str) -> PrinterConfig:
        for p in self.printers:
            if p.name == name:
                return p
        raise KeyError(name)

    def mapping_for(self, printer: PrinterConfig) -> MapSettings:
        return printer.mapping or self.mapping

    def halftone_for(self, printer: PrinterConfig) -> HalftoneSettings:
        return printer.halftone or self.halftone


def runtime_dir() -> Path:
    """``$XDG_RUNTIME_DIR/printerd``, or ``<tmp>/printerd-<uid>`` when that is unset."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "printerd"
    return Path(tempfile.gettempdir()) / f"printerd-{os.getuid()}"


def _group_if_exists(name: str) -> str | None:
    try:
        grp.getgrnam(name)
    except KeyError:
        return None
    return name


def default_config() -> Config:
    """The embedded default: one simulated printer, spool and socket under :func:`runtime_dir`."""
    base = runtime_dir()
    return Config(printers=(PrinterConfig("sim"),), spool=base / "spool", socket=base / "printerd.sock",
                  socket_group=_group_if_exists("lp") or _group_if_exists("printerd"),
                  operator_group=_group_if_exists("lpadmin"))


class _Table:
    """Typed access to one TOML table, refusing unknown keys (messages name file and key)."""

    def __init__(self, data: Any, where: str, source: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: {where or 'the file'} must be a table")
        self.used: set[str] = set()
        self.data, self.where, self.source = data, where, source

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def error(self, name: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(name)}: {problem}")

    def get(self, name: str, kinds: type | tuple[type, ...], default: Any) -> Any:
        self.used.add(name)
        if name not in self.data:
            return default
        value = self.data[name]
        kinds = kinds if isinstance(kinds, tuple) else (kinds,)
        if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
            names = " or ".join(k.__name__.replace("str", "string").replace("int", "integer")
                                .replace("float", "number").replace("list", "array")
                                .replace("dict", "table").replace("bool", "boolean") for k in kinds)
            raise self.error(name, f"must be {names}, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(unknown[0], "unknown key (see docs/daemon.md)")


def _size(t: _Table, name: str, default: int) -> int:
    value = t.get(name, (int, str), default)
    if isinstance(value, str):
        m = _SIZE.match(value)
        if not m:
            raise t.error(name, f"{value!r} is not a size (bytes, or e.g. \"256M\")")
        value = int(float(m.group(1)) * _UNITS[m.group(2).lower()])
    if value <= 0:
        raise t.error(name, "must be positive")
    return value


def _duration(t: _Table, name: str, default: float) -> float:
    value = t.get(name, (int, float, str), default)
    if isinstance(value, str):
        m = _DURATION.match(value)
        if not m:
            raise t.error(name, f"{value!r} is not a duration (seconds, or e.g. \"7d\", \"12h\")")
        value = float(m.group(1)) * _SECONDS[m.group(2)]
    if value < 0:
        raise t.error(name, "must not be negative")
    return float(value)


def _mode(t: _Table, name: str, default: int) -> int:
    value = t.get(name, (int, str), default)
    if isinstance(value, str):
        try:
            value = int(value, 8)
        except ValueError:
            raise t.error(name, f"{value!r} is not an octal mode like \"0660\"") from None
    if not 0 <= value <= 0o777:
        raise t.error(name, f"{value:o} is not a permission mode 0..777")
    return value


def _group(t: _Table, name: str, default: str | None) -> str | None:
    value = t.get(name, str, default) or None
    if value is not None and name in t.data:
        try:
            grp.getgrnam(value)
        except KeyError:
            raise t.error(name, f"no group {value!r} on this system") from None
    return value


def _settings_check(t: _Table, check: Any, *args: Any) -> None:
    """Run a settings ``check`` (raising ``ValueError(field, problem)``) as a ConfigError."""
    try:
        check(*args)
    except ValueError as exc:
        field, problem = exc.args if len(exc.args) == 2 else ("", str(exc))
        raise t.error(field, problem) from None


def _mapping(t: _Table, base: MapSettings) -> MapSettings:
    method = t.get("method", str, base.method)
    metric = t.get("metric", str, base.metric)
    clusters = t.get("clusters", int, base.n_clusters)
    seed = t.get("seed", int, base.seed)
    params = t.get("params", dict, dict(base.params))
    if clusters < 1:
        raise t.error("clusters", "must be a positive integer")
    t.finish()
    return MapSettings(method, metric, clusters, seed, tuple(sorted(params.items())))


def _halftone(t: _Table, base: HalftoneSettings) -> HalftoneSettings:
    method = t.get("method", str, base.method)
    band_rows = t.get("band-rows", int, base.band_rows)
    resample = t.get("resample", str, base.resample)
    limits = t.get("limits", dict, dict(base.limits))
    if band_rows < 1:
        raise t.error("band-rows", "must be a positive integer")
    for ink, cap in limits.items():
        if isinstance(cap, bool) or not isinstance(cap, (int, float)) or not 0 < cap <= 1:
            raise t.error(f"limits.{ink}", f"must be a coverage in (0, 1], got {cap!r}")
    t.finish()
    return HalftoneSettings(method, band_rows, resample, tuple(sorted((k, float(v)) for k, v in limits.items())))


def _listen(t: _Table, name: str) -> tuple[tuple[str, int], ...]:
    """``"HOST:PORT"`` or an array of them (``[::1]:8632`` for IPv6) as (host, port) pairs."""
    value = t.get(name, (str, list), [])
    out = []
    for item in [value] if isinstance(value, str) else value:
        m = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\]:(\d{1,5})|([^:\s\[\]]+):(\d{1,5})", item) \
            if isinstance(item, str) else None
        port = int(m.group(2) or m.group(4)) if m else 0
        if not m or not 0 < port < 65536:
            raise t.error(name, f"{item!r} is not HOST:PORT (e.g. \"127.0.0.1:8632\" or \"[::1]:8632\")")
        out.append((m.group(1) or m.group(3), port))
    t.finish()
    return tuple(out)


_DASK = re.compile(r"^(?:tcp://(?:\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):\d{1,5}|local:\d{1,3})$")


def _workers(top: _Table) -> tuple[int, str | None, str, int]:
    """``workers = N`` or the ``[workers]`` table: (processes, dask, fallback, swath-rows)."""
    value = top.get("workers", (int, dict), 1)
    if isinstance(value, int):
        if value < 1:
            raise top.error("workers", "must be a positive integer")
        return value, None, "local", 512
    t = _Table(value, "workers", top.source)
    processes = t.get("processes", int, 1)
    dask = t.get("dask", str, None)
    fallback = t.get("fallback", str, "local")
    swath_rows = t.get("swath-rows", int, 512)
    t.finish()
    if processes < 1:
        raise t.error("processes", "must be a positive integer")
    if dask is not None:
        if not _DASK.match(dask):
            raise t.error("dask", f"{dask!r} is not \"tcp://HOST:PORT\" (a Dask scheduler) or \"local:N\" "
                                  "(a LocalCluster of N worker processes)")
        if dask.startswith("local:") and not 1 <= int(dask[6:]) <= 256:
            raise t.error("dask", f"{dask!r}: N must be in 1..256")
        if dask.startswith("tcp://") and not 0 < int(dask.rsplit(":", 1)[1]) < 65536:
            raise t.error("dask", f"{dask!r}: the port must be in 1..65535")
    if fallback not in ("local", "wait"):
        raise t.error("fallback", f"{fallback!r}: must be \"local\" or \"wait\"")
    if swath_rows < 1:
        raise t.error("swath-rows", "must be a positive integer")
    return processes, dask, fallback, swath_rows


def check_settings(config: Config) -> None:
    """The checks of a config that need the pipeline's libraries (see the module docstring).

    Raises
    ------
    ConfigError
        One line naming the file and the key (``mapping.method``,
        ``printers.NAME.halftone.limits.INK``, ``printers.NAME.inkset``, ...).
    """
    source = config.source
    _settings_check(_Table({}, "mapping", source), config.mapping.check)
    _settings_check(_Table({}, "halftone", source), config.halftone.check)
    for pc in config.printers:
        if pc.mapping is not None:
            _settings_check(_Table({}, f"printers.{pc.name}.mapping", source), pc.mapping.check)
        t = _Table({}, f"printers.{pc.name}", source)
        try:
            inks = load_inkset(pc.inkset)
        except KeyError as exc:
            raise t.error("inkset", str(exc.args[0]) if exc.args else repr(pc.inkset)) from None
        except (OSError, ValueError) as exc:
            raise t.error("inkset", " ".join(str(exc).split())) from None
        # the limits apply to this printer's inks
        where = _Table({}, f"printers.{pc.name}.halftone" if pc.halftone is not None else "halftone", source)
        _settings_check(where, config.halftone_for(pc).check, inks)


def parse_config(data: dict[str, Any], source: str = "<config>", base_dir: Path | None = None) -> Config:
    """Build a :class:`Config` from parsed TOML ``data``; relative paths are taken from ``base_dir``."""
    default = default_config()
    top = _Table(data, "", source)

    def path(name: str, fallback: Path) -> Path:
        value = top.get(name, str, None)
        if value is None:
            return fallback
        p = Path(os.path.expanduser(value))
        return p if p.is_absolute() or base_dir is None else base_dir / p

    spool = path("spool", default.spool)
    socket = path("socket", default.socket)
    mapping, halftone = default.mapping, default.halftone
    if "mapping" in data:
        mapping = _mapping(_Table(top.get("mapping", dict, {}), "mapping", source), mapping)
    if "halftone" in data:
        halftone = _halftone(_Table(top.get("halftone", dict, {}), "halftone", source), halftone)
    printers_table = _Table(top.get("printers", dict, {}), "printers", source)
    printers = []
    for name in printers_table.data:
        if not _NAME.match(name):
            raise printers_table.error(name, "a printer name is 1-64 letters, digits, '_', '.', '-'")
        t = _Table(printers_table.get(name, dict, {}), f"printers.{name}", source)
        device = t.get("device", str, "sim")
        inkset = t.get("inkset", str, "alps-reference")
        if inkset.endswith((".json", ".csv")) and not os.path.isabs(inkset) and base_dir is not None:
            inkset = str(base_dir / inkset)
        dpi = t.get("dpi", int, 150)
        if not 1 <= dpi <= 65535:
            raise t.error("dpi", f"{dpi} is not in 1..65535")
        options = t.get("sim-options", list, [])
        if not all(isinstance(o, str) for o in options):
            raise t.error("sim-options", "must be an array of strings")
        if options and device != "sim":
            raise t.error("sim-options", f"only for device = \"sim\" (device is {device!r})")
        reconnect = t.get("reconnect-timeout", (int, float), 15.0)
        if not math.isfinite(reconnect) or reconnect < 0:
            raise t.error("reconnect-timeout", f"must be a finite number of seconds >= 0, got {reconnect!r}")
        auto_resume = t.get("auto-resume", bool, False)
        pm = ph = None
        if "mapping" in t.data:
            pm = _mapping(_Table(t.get("mapping", dict, {}), f"printers.{name}.mapping", source), mapping)
        if "halftone" in t.data:
            ph = _halftone(_Table(t.get("halftone", dict, {}), f"printers.{name}.halftone", source), halftone)
        t.finish()
        if device.startswith("usb:") and not device.startswith("usb://"):
            parts = device[4:].split(":")
            if len(parts) not in (2, 3) or not all(re.fullmatch(r"[0-9A-Fa-f]{1,4}", p) for p in parts[:2]):
                raise t.error("device", f"{device!r}: write usb:VID:PID[:SERIAL] with hexadecimal ids")
        printers.append(PrinterConfig(name, device, inkset, dpi, tuple(options), float(reconnect),
                                      auto_resume, pm, ph))
    if not printers:
        printers = list(default.printers)
    workers, dask, fallback, swath_rows = _workers(top)
    cfg = Config(
        printers=tuple(printers), spool=spool, socket=socket,
        socket_mode=_mode(top, "socket-mode", 0o660),
        socket_group=_group(top, "socket-group", default.socket_group),
        operator_group=_group(top, "operator-group", default.operator_group),
        max_document_bytes=_size(top, "max-document-size", 256 << 20),
        workers=workers, dask=dask, dask_fallback=fallback, swath_rows=swath_rows,
        prepare_ahead=top.get("prepare-ahead", int, 1),
        retention=_duration(top, "retention", 86400.0),
        mapping=mapping, halftone=halftone, source=source,
        ipp_listen=_listen(_Table(top.get("ipp", dict, {}), "ipp", source), "listen"),
    )
    top.finish()
    if cfg.prepare_ahead < 0:
        raise top.error("prepare-ahead", "must not be negative")
    return cfg


def load_config(path: str | os.PathLike | None) -> Config:
    """Read the config at ``path`` (``None``: :func:`default_config`).

    Raises
    ------
    ConfigError
        Unreadable file, TOML syntax error, unknown key or wrong type: one line naming the
        file and the key.
    """
    if path is None:
        return default_config()
    p = Path(path)
    try:
        mode = os.stat(p).st_mode
        if not (stat.S_ISREG(mode) or stat.S_ISFIFO(mode)):  # a pipe: --config <(...)
            target = f" ({os.path.realpath(p)})" if p.is_symlink() else ""
            raise ConfigError(f"{p}{target}: not a regular file")
        with open(p, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
        if len(raw) > MAX_CONFIG_BYTES:
            raise ConfigError(f"{p}: larger than {MAX_CONFIG_BYTES} bytes, the most a config file may be")
        data = tomllib.loads(raw.decode("utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    return parse_config(data, str(p), p.resolve().parent)


def with_spool(config: Config, spool: Path, socket: Path | None = None) -> Config:
    """``config`` with another spool (and socket): for tests and ``printerd demo``."""
    return replace(config, spool=spool, socket=socket if socket is not None else config.socket)
