"""One thread per printer: it owns the :class:`devices.driver.Printer`, prints one job at a time.

The thread connects (starting the simulated printer first for ``device = "sim"``), takes
the next job whose separations are ready, or growing (its worker still halftones it: the
first pass follows the halftoning, ``docs/daemon.md``, "Streaming"), from the engine,
prints it with :func:`printerd.pipeline.print_folder`, and reports every change back to
the engine. Device
conditions become IPP keywords (:data:`CONDITION_REASONS`, :data:`ERROR_REASONS`):

=====================  ===========================  =====================================
device                 job                          what happens next
=====================  ===========================  =====================================
paper out, door open   processing-stopped           the device holds the job; ``resume``
                       (``media-empty``, ...)       (or the condition clearing, with
                                                    ``auto-resume``) continues it
ribbon out, jam        processing-stopped           the sheet is lost: ``resume`` prints
                       (``marker-supply-empty``,    the job again, as a new device job
                       ``media-jam``)
disconnect             processing-stopped           the thread reconnects on its own and
                       (``printer-stopped``)        continues where the device says
device restarted       (stays processing)           printed again from the start (the
                                                    device printed nothing of it)
=====================  ===========================  =====================================
"""

from __future__ import annotations

import logging
import os
import secrets
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any, Protocol

from .config import PrinterConfig
from .identity import DEVICE_MISMATCH, identity_mismatch
from .jobs import OPERATOR_REASONS, JobStatus, waits_for_operator
from .spool import Spool

__all__ = ["PrinterRunner", "PrinterHost", "CONDITION_REASONS", "ERROR_REASONS", "OPERATOR_REASONS", "SimChild"]

log = logging.getLogger("printerd.printers")

#: Device condition name -> IPP keyword (job-state-reasons and printer-state-reasons).
CONDITION_REASONS = {
    "PAPER_OUT": "media-empty",
    "RIBBON_OUT": "marker-supply-empty",
    "RIBBON_LOW": "marker-supply-low",
    "JAM": "media-jam",
    "COVER_OPEN": "door-open",
}
#: JOB_FAILED error codes that are a device condition the operator fixes.
ERROR_REASONS = {
    "PAPER_OUT": "media-empty",
    "RIBBON_OUT": "marker-supply-empty",
    "JAM": "media-jam",
    "COVER_OPEN": "door-open",
}
#: Times a job may be lost by the device (it restarted) before the job is aborted: a
#: printer that restarts on every attempt at one job is not going to print it.
_MAX_LOST = 10
#: Times a job the device failed for a reason of the transfer is printed again.
_MAX_FAILED = 2
_STOPPING = {"media-empty", "marker-supply-empty", "media-jam", "door-open"}
#: Seconds between looks at the identity of a device that does not match the config (an
#: operator may load the missing ribbon, or connect the right device, at any time).
_MISMATCH_RECHECK = 5.0
_INK_COLOURS = {"silver": "#c0c0c0", "gold": "#d4af37", "white": "#ffffff", "cyan": "#00ffff",
                "magenta": "#ff00ff", "yellow": "#ffff00", "black": "#000000", "finish": "#f0f0f0"}


def condition_reasons(conditions: int) -> list[str]:
    """IPP keywords of a STATUS ``conditions`` bit set."""
    from devices.messages import Condition

    present = Condition(conditions)
    return [CONDITION_REASONS[c.name] for c in Condition if c and c in present and c.name in CONDITION_REASONS]


class SimChild:
    """``python -m sim serve --pty OPTIONS`` as a child of the daemon (``device = "sim"``).

    The child gets SIGKILL when the daemon dies (``PR_SET_PDEATHSIG``), so a ``kill -9``
    of the daemon leaves no simulator behind.
    """

    def __init__(self, options: tuple[str, ...], dpi: int, log_path: Path) -> None:
        self.args = list(options)
        if "--dpi" not in self.args:
            self.args += ["--dpi", str(dpi), str(dpi)]
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None
        self.path = ""

    def start(self, timeout: float = 30.0) -> str:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        with open(self.log_path, "ab") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "sim", "serve", "--pty", *self.args],
                                         stdout=subprocess.PIPE, stderr=err, env=env, stdin=subprocess.DEVNULL,
                                         preexec_fn=_pdeathsig)
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline().decode().strip() if ready else ""
        if not line:
            self.stop()
            raise RuntimeError(f"the simulated printer did not start within {timeout:g} s "
                               f"(see {self.log_path})")
        self.path = line
        return line

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        if proc.stdout is not None:
            proc.stdout.close()


class PrinterHost(Protocol):
    """What a printer thread asks of the engine: every job move it reports, and its queue.

    :class:`~printerd.daemon.engine.Engine` is one; each method is quick and safe from any
    thread. A job is a row of the journal (a dict with the API's Job fields, ``prepared``
    and ``settings``).
    """

    spool: Spool

    def claim(self, printer: str) -> dict[str, Any] | None:
        """The next job ready to print on ``printer``: prepared, or its separations growing."""

    def streamable(self, job_id: int) -> bool:
        """Whether the job is being prepared and its printer may follow its growing folder."""

    def start_printing(self, job_id: int, device_id: int) -> dict[str, Any] | None:
        """The job is sent (again) as device job ``device_id``; its row, or None if it ended."""

    def print_progress(self, job_id: int, fraction: float, detail: str) -> None:
        """Progress of the printing stage (``fraction`` of the job's passes)."""

    def job_stopped(self, job_id: int, reasons: list[str], message: str, *,
                    clear_device_job: bool = False) -> None:
        """The device stopped the job (``processing-stopped [reasons]``)."""

    def job_resumed(self, job_id: int) -> None:
        """The device continues a stopped job."""

    def job_lost(self, job_id: int, message: str) -> None:
        """The device lost the job: it is printed again from the start, as a new device job."""

    def separations_missing(self, job_id: int) -> None:
        """The job's separations are gone: it goes back to the queue to be prepared again."""

    def finish(self, job_id: int, status: JobStatus, message: str, *, result: Any = None) -> None:
        """End the job in the terminal ``status`` (``result``: the driver's, when completed)."""

    def device_job_known(self, device_id: int) -> bool:
        """Whether an active job has ``device_id`` as its device job id."""

    def device_job_of(self, job_id: int) -> int | None:
        """The device job id the journal has for ``job_id`` (None: none, or no such job)."""

    def device_job_owner(self, device_id: int) -> dict[str, Any] | None:
        """The journal's latest job, in any state, whose device job id is ``device_id`` (None:
        another host's, or an earlier journal's)."""

    def preparation_abandoned(self, job_id: int) -> bool:
        """Whether the daemon stops and the job's unfinished preparation will not go on."""

    def printer_changed(self, name: str) -> None:
        """The printer's description changed (an event for the API's subscribers)."""


class _Stopping(Exception):
    """The daemon stops while a streamed job waits for rows its stopped worker will not write."""


def _pdeathsig() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


class PrinterRunner:
    """The thread owning one printer (see the module docstring)."""

    def __init__(self, engine: PrinterHost, config: PrinterConfig) -> None:
        self.engine = engine
        self.config = config
        self.name = config.name
        self.device: Any = None
        self.sim: SimChild | None = None
        self.connected = False
        self.identity: Any = None
        self.conditions: list[str] = []     # IPP keywords of the device's conditions
        self.state_message = "starting"
        self.current_job: int | None = None
        self.stopped_reason: list[str] = []  # why the printer waits for the operator
        self.mismatch = ""  # how the connected device differs from the config (identity.py)
        self.paused = False
        self.accepting = True
        self._resume_wanted = threading.Event()
        self._cancel_current = threading.Event()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"printer-{self.name}", daemon=True)
        self.device_paused = False

    # --- control (any thread) ---------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def wake(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        """Stop after the job printing now (if any); the device keeps nothing half-sent
        that it cannot resume."""
        self._stop.set()
        self._wake.set()

    def join(self, timeout: float | None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def close_child(self) -> None:
        if self.sim is not None:
            self.sim.stop()

    def cancel_current(self) -> None:
        """Stop the job this printer runs: abort it on the device (any thread may ask)."""
        self._cancel_current.set()
        dev = self.device
        if dev is not None and self.current_job is not None:
            dev.abort()  # noticed even while the device is paused and sends nothing
        self._wake.set()

    def resume(self) -> None:
        """The operator: continue a stopped job (now, or when the condition clears)."""
        self.paused = False
        self._resume_wanted.set()
        dev = self.device
        if dev is not None and self.device_paused and not (set(self.conditions) & _STOPPING):
            dev.resume()
        self._wake.set()

    # --- the thread -------------------------------------------------------------------------

    def _changed(self) -> None:
        self.engine.printer_changed(self.name)

    def _connect(self) -> bool:
        from devices.driver import Printer, PrinterError

        url = self.config.url
        try:
            if self.config.device == "sim":
                if self.sim is None or not self.sim.alive():
                    if self.sim is not None:
                        self.sim.stop()
                    self.sim = SimChild(self.config.sim_options, self.config.dpi,
                                        self.engine.spool.root / f"sim-{self.name}.log")
                    self.sim.start()
                url = self.sim.path
            self.device = Printer.connect(url, reconnect_timeout=self.config.reconnect_timeout)
        except (PrinterError, OSError, RuntimeError, ValueError) as exc:
            self.device = None
            was = self.connected
            self.connected = False
            self.state_message = f"cannot reach the printer at {self.config.device}: {exc}"
            if was or self.current_job is None:
                self._changed()
            log.info("%s: %s", self.name, self.state_message)
            return False
        self.connected = True
        self.identity = self.device.identity
        self.conditions = []
        try:
            status = self.device.status()
            self.conditions = condition_reasons(status.conditions)
        except PrinterError:
            pass
        self.state_message = f"connected to {self.identity.model} {self.identity.serial}"
        self._check_identity()
        self._changed()
        return True

    def _check_identity(self) -> bool:
        """Compare the device's identity with the config; True if it suits it."""
        was, self.mismatch = self.mismatch, identity_mismatch(self.config, self.identity) or ""
        if self.mismatch and self.mismatch != was:
            log.warning("%s: %s; no job is prepared or printed for it until it does", self.name, self.mismatch)
        elif was and not self.mismatch:
            log.info("%s: the device matches the config now", self.name)
            self.state_message = f"connected to {self.identity.model} {self.identity.serial}"
        return not self.mismatch

    def _wait_for_matching_device(self) -> None:
        """While the device does not match: ask its identity again now and then."""
        from devices.driver import PrinterError

        self._wake.wait(_MISMATCH_RECHECK)
        self._wake.clear()
        if self._stop.is_set() or self.device is None:
            return
        try:
            self.device.ink_levels()  # IDENTIFY again: the slots and resolution as they are now
        except (PrinterError, OSError):
            self._drop()
            return
        self.identity = self.device.identity
        if self._check_identity():
            self._changed()

    def _drop(self) -> None:
        dev, self.device = self.device, None
        self.connected = False
        if dev is not None:
            try:
                dev.close()
            except Exception:
                pass

    def _run(self) -> None:
        backoff = 0.5
        while not self._stop.is_set():
            if self.device is None:
                if not self._connect():
                    self._wake.wait(backoff)
                    self._wake.clear()
                    backoff = min(backoff * 2, 5.0)
                    continue
                backoff = 0.5
            if self.mismatch:
                self._wait_for_matching_device()
                continue
            if self.paused or self.stopped_reason:
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            job = self.engine.claim(self.name)
            if job is None:
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            try:
                self._print(job)
            except Exception as exc:  # noqa: BLE001 - a bug must cost one job, not the printer
                log.exception("%s: job %d", self.name, job["id"])
                self.engine.finish(job["id"], JobStatus.aborted(),
                                    f"internal error: {type(exc).__name__}: {exc}")
                self._drop_abandoned(job["id"])
        self._drop()

    def _wait_resume(self) -> bool:
        """Wait for the operator's resume (True) or the daemon's stop (False)."""
        while not self._stop.is_set():
            if self._resume_wanted.is_set() or self._cancel_current.is_set():
                return True
            self._wake.wait(1.0)
            self._wake.clear()
        return False

    def _print(self, job: dict) -> None:
        from devices.driver import (ConnectionLostError, DeviceProtocolError, JobFailedError, JobLostError,
                                    JobRejectedError)
        from printerd import pipeline

        job_id = job["id"]
        self.current_job = job_id
        self._cancel_current.clear()
        self._resume_wanted.clear()
        eng = self.engine
        folder = eng.spool.separation(job_id)
        lost = failures = 0
        try:
            if waits_for_operator(job):
                # Stopped on a failed sheet before a restart: the operator's resume first.
                self.stopped_reason = sorted(set(job["state_reasons"]) & OPERATOR_REASONS)
                self._changed()
                if not self._wait_resume():
                    return
                self.stopped_reason = []
            while not self._stop.is_set():
                if self._cancel_current.is_set():
                    eng.finish(job_id, JobStatus.canceled(), "canceled while stopped")
                    return
                if not eng.spool.separations_complete(job_id):
                    if not eng.streamable(job_id):
                        eng.separations_missing(job_id)  # its separations are gone: prepare it again
                        return
                    if not eng.spool.separations_growing(job_id):  # being prepared again
                        self._wake.wait(0.2)
                        self._wake.clear()
                        continue
                if self.device is None and not self._connect():
                    self._wake.wait(1.0)
                    self._wake.clear()
                    continue
                if self.mismatch:  # reconnected to another device: the job waits for the right one
                    eng.job_stopped(job_id, [DEVICE_MISMATCH], self.mismatch)
                    self._wait_for_matching_device()
                    continue
                device_id = job.get("printed_job_id") or (secrets.randbits(32) or 1)
                claimed = eng.start_printing(job_id, device_id)
                if claimed is None:  # canceled meanwhile
                    return
                job = claimed
                self.device_paused = False
                self.stopped_reason = []
                self._changed()
                try:
                    result = pipeline.print_folder(
                        folder, self.device, progress=lambda s, f, d: self._progress(job_id, f, d),
                        cancel=self._cancel_current, on_pause=lambda status: self._on_pause(job_id, status),
                        on_event=lambda p: self._on_event(job_id, p), job_id=device_id,
                        waiting=self._check_stopping,
                        abort_on_give_up=False)  # the job stays resumable: the journal has its device id
                except _Stopping:
                    log.info("%s: job %d left on the device for the next start (its preparation "
                             "stopped with the daemon)", self.name, job_id)
                    return
                except pipeline.Cancelled:
                    eng.finish(job_id, JobStatus.canceled(), "canceled; the printer dropped it")
                    return
                except JobFailedError as exc:
                    code = exc.code.name
                    if self._cancel_current.is_set():
                        eng.finish(job_id, JobStatus.canceled(), "canceled")
                        return
                    if code in ERROR_REASONS:
                        # The sheet is lost: after the operator's resume the job prints
                        # again from the start, as a new device job.
                        reason = ERROR_REASONS[code]
                        self.stopped_reason = [reason]
                        self.conditions = sorted(set(self.conditions) | {reason})
                        eng.job_stopped(job_id, [reason], str(exc), clear_device_job=True)
                        job["printed_job_id"] = None
                        self._changed()
                        self._resume_wanted.clear()
                        if not self._wait_resume():
                            return
                        self.stopped_reason = []
                        self.conditions = [c for c in self.conditions if c not in _STOPPING]
                        continue
                    if code != "ABORTED" and failures < _MAX_FAILED:
                        # The device failed the sheet for a reason of the transfer (CRC,
                        # incomplete pass, ...): print it again as a new device job.
                        failures += 1
                        job["printed_job_id"] = None
                        eng.job_lost(job_id, str(exc))
                        continue
                    eng.finish(job_id, JobStatus.aborted(), str(exc))
                    return
                except JobLostError as exc:
                    lost += 1
                    job["printed_job_id"] = None
                    eng.job_lost(job_id, str(exc))
                    if lost >= _MAX_LOST:
                        eng.finish(job_id, JobStatus.aborted(), str(exc))
                        return
                    continue
                except JobRejectedError as exc:
                    if exc.code.name == "BUSY":
                        # Another job is on the device. Left behind by a host that went away
                        # and unknown to the journal: drop it. One of ours: wait for it.
                        if self._drop_left_behind():
                            continue
                        eng.job_stopped(job_id, ["printer-stopped"], str(exc))
                        self._wake.wait(2.0)
                        self._wake.clear()
                        continue
                    eng.finish(job_id, JobStatus.aborted(), str(exc))
                    return
                except (ConnectionLostError, DeviceProtocolError, OSError) as exc:
                    self._drop()
                    self.state_message = f"lost the printer: {exc}"
                    eng.job_stopped(job_id, ["printer-stopped"], f"the printer is unreachable; reconnecting ({exc})")
                    self._changed()
                    self._wake.wait(0.5)
                    self._wake.clear()
                    continue
                except ValueError as exc:  # the separations do not suit this printer (ink, dpi, width)
                    eng.finish(job_id, JobStatus.aborted(), str(exc))
                    return
                levels = result.ink_levels
                if levels and self.identity is not None:
                    self.identity = self.device.identity
                eng.finish(job_id, JobStatus.completed(), "", result=result)
                return
        finally:
            self.current_job = None
            self.device_paused = False
            self._changed()

    def _check_stopping(self) -> None:
        """While a streamed job waits for rows: once the daemon stopped its worker (the drain
        timed out), end the wait; the device keeps the job, continued at the next start."""
        job_id = self.current_job
        if job_id is not None and self.engine.preparation_abandoned(job_id):
            raise _Stopping("the daemon is stopping")

    def _drop_abandoned(self, job_id: int) -> None:
        """After the daemon gave up on ``job_id`` (an internal error): abort its device job,
        which the driver left on the printer (``abort_on_give_up=False``), saying whose it is.
        If the printer is unreachable, :meth:`_drop_left_behind` drops it later."""
        from devices.driver import PrinterError

        device_id = self.engine.device_job_of(job_id)
        if device_id is None or self.device is None:
            return
        try:
            current = self.device.current_job()
            if current is not None and current.job_id == device_id:
                log.warning("%s: aborting device job %d of job %d, which this daemon abandoned", self.name,
                            device_id, job_id)
                self.device.abort_job(device_id)
        except (PrinterError, OSError) as exc:
            log.info("%s: cannot abort device job %d of abandoned job %d now: %s", self.name, device_id, job_id, exc)

    def _drop_left_behind(self) -> bool:
        """Abort the device's current job if no active job of the journal is it; True if dropped.

        The log names whose it was: a job of the journal that has ended (this daemon gave it
        up), or, when the journal knows no job of that device id, another host's.
        """
        from devices.driver import PrinterError

        try:
            current = self.device.current_job()
            if current is None or self.engine.device_job_known(current.job_id):
                return False
            owner = self.engine.device_job_owner(current.job_id)
            if owner is not None:
                log.warning("%s: aborting device job %d of job %d (%s), which this daemon abandoned", self.name,
                            current.job_id, owner["id"], owner["state"])
            else:
                log.warning("%s: aborting device job %d, left behind by another host", self.name, current.job_id)
            self.device.abort_job(current.job_id)
            return True
        except (PrinterError, OSError) as exc:
            log.info("%s: cannot drop the job left on the device: %s", self.name, exc)
            return False

    def _progress(self, job_id: int, fraction: float, detail: str) -> None:
        self.engine.print_progress(job_id, fraction, detail)

    def _on_event(self, job_id: int, p: Any) -> None:
        """Device events of the running job (driver thread)."""
        if p.event == "resumed":
            self.device_paused = False
            self.conditions = [c for c in self.conditions if c not in _STOPPING]
            self.engine.job_resumed(job_id)
            self._changed()
        elif p.event == "reconnecting":
            self.connected = False
            self.state_message = p.message
            self.engine.job_stopped(job_id, ["printer-stopped"], f"the printer went away; {p.message}")
            self._changed()
        elif p.event == "reconnected":
            self.connected = True
            self.state_message = "reconnected"
            if not self.device_paused:
                self.engine.job_resumed(job_id)
            self._changed()

    def _on_pause(self, job_id: int, status: Any) -> bool:
        """The device paused the job or its status changed while paused (driver thread)."""
        self.device_paused = True
        reasons = condition_reasons(status.conditions)
        self.conditions = reasons
        stopping = [r for r in reasons if r in _STOPPING]
        if stopping:
            self.engine.job_stopped(job_id, stopping, f"the printer stopped: {', '.join(stopping)}")
            self._changed()
            return False
        # The condition has cleared.
        if self.config.auto_resume or self._resume_wanted.is_set():
            self._resume_wanted.clear()
            self.device_paused = False
            self.engine.job_resumed(job_id)
            self._changed()
            return True
        self.engine.job_stopped(job_id, ["printer-stopped"], "the condition has cleared; waiting for resume")
        self._changed()
        return False

    # --- the Printer object (docs/api.md) ---------------------------------------------------

    def describe(self, queued: int) -> dict:
        ident = self.identity
        inks = []
        if ident is not None:
            for slot in ident.inks:
                inks.append({"name": slot.name, "level": None if slot.level == 255 else slot.level,
                             "color": _INK_COLOURS.get(slot.name, "#808080"), "type": "ribbon"})
        reasons: list[str] = []
        if self.paused:
            reasons.append("paused")
        if not self.connected:
            reasons.append("offline-report")
        elif self.mismatch:
            reasons.append(DEVICE_MISMATCH)
        reasons += [r for r in self.conditions if r not in reasons]
        reasons += [r for r in self.stopped_reason if r not in reasons]
        if not self.connected or self.paused or self.stopped_reason or self.mismatch \
                or set(self.conditions) & _STOPPING:
            state = "stopped"
        elif self.current_job is not None:
            state = "processing"
        else:
            state = "idle"
        model = ident.model if ident is not None else ("printerd simulated printer" if self.config.device == "sim"
                                                        else "unknown")
        dpi_x = ident.dpi_x if ident is not None else self.config.dpi
        return {
            "name": self.name,
            "model": model,
            "device": self.config.device,
            "ieee1284_id": f"MFG:printerd;MDL:{model};CMD:PRINTERD;"
                           + (f"SN:{ident.serial};" if ident is not None and ident.serial else ""),
            "state": state,
            "state_reasons": reasons or ["none"],
            "state_message": ("paused by the operator" if self.paused
                              else self.mismatch if self.connected and self.mismatch else self.state_message),
            "accepting": self.accepting,
            "paused": self.paused,
            "connected": self.connected,
            "inkset": self.config.inkset,
            "dpi": self.config.dpi,
            "inks": inks,
            "media": {"ready": "media-empty" not in self.conditions and "media-jam" not in self.conditions,
                      "width_mm": round(ident.max_width / dpi_x * 25.4, 1) if ident is not None and dpi_x else None,
                      "height_mm": None},
            "current_job": self.current_job,
            "queued_jobs": queued,
        }
