"""The device's identity against the printer's config, checked when the printer connects.

A printer whose device prints at another resolution, or lacks an ink of the configured ink
set, would take each job through mapping and halftoning only for the driver to refuse it
(``devices.driver``: "separation dpi ... differs from the printer's"). Checked at connect
instead, the mismatch stops the printer (``device-mismatch``, the message naming the config's
value and the device's) before any job is prepared for it; its jobs wait, pending, until a
device that matches is connected (``docs/daemon.md``, "Printers").

What is compared: the config's ``dpi`` with the device's ``dpi_x`` and ``dpi_y``, and the
physical inks of the config's ``inkset`` with the ink slots the device reports. The ink
set's physical inks are read from its JSON manifest (``physical_inks``) without loading its
curves (that would import the numerical stack into the daemon's process); a measured CSV
ink set names no physical inks of its own, so its inks are checked by the driver when a job
is sent, as before.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

from .config import PrinterConfig

__all__ = ["DEVICE_MISMATCH", "identity_mismatch", "physical_inks"]

#: The printer-state-reason of a printer whose device does not match its config.
DEVICE_MISMATCH = "device-mismatch"


def _shipped_inkset(name: str) -> Path | None:
    """The shipped manifest of ink set ``name`` (``gamut/inks/NAME.json``), found without
    importing gamut."""
    spec = importlib.util.find_spec("gamut")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(list(spec.submodule_search_locations)[0]) / "inks" / f"{name}.json"
    return path if path.is_file() else None


def physical_inks(inkset: str) -> tuple[str, ...] | None:
    """The physical inks of ink set ``inkset`` (shipped name or manifest file), in print
    order; None when they cannot be read this way (a CSV, a missing or bad file: the ink
    set's own loader reports those when a job is prepared)."""
    path = _shipped_inkset(inkset) if not Path(inkset).suffix else None
    if path is None:
        path = Path(inkset)
        if path.suffix.lower() != ".json":
            return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        return tuple(str(ink["name"]) for ink in manifest["physical_inks"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def identity_mismatch(config: PrinterConfig, identity: Any) -> str | None:
    """One line saying how the device (``IDENTIFY_REPLY``) differs from the printer's config,
    or None if it suits it.

    Parameters
    ----------
    config : PrinterConfig
    identity : devices.messages.IdentifyReply
    """
    problems = []
    if (identity.dpi_x, identity.dpi_y) != (config.dpi, config.dpi):
        problems.append(f"dpi = {config.dpi} in the config, but the device prints at "
                        f"{identity.dpi_x}x{identity.dpi_y} dpi")
    needed = physical_inks(config.inkset)
    if needed is not None:
        loaded = [slot.name for slot in identity.inks]
        missing = [ink for ink in needed if ink not in loaded]
        if missing:
            problems.append(f"inkset = {config.inkset!r} in the config needs {', '.join(missing)}, "
                            f"which the device does not have (its inks: {', '.join(loaded) or 'none'})")
    if not problems:
        return None
    return (f"the device ({identity.model} {identity.serial}) does not match printer "
            f"{config.name!r}: " + "; ".join(problems))
