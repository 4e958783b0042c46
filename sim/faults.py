"""Faults the simulated printer can inject, and the fault-spec mini language of ``--fault``.

Line faults (bit errors, dropped and duplicated bytes, slow acknowledgements) act on the bytes
between the printer and the host, in both directions; device faults (paper out, jam, cover
open, disconnect) fire once, at a given pass and row, so a job that survives them completes.

Fault specs (``python -m sim serve --fault SPEC``, repeatable)::

    ber=1e-4                bit error rate on both directions
    drop=1e-4  dup=1e-4     byte drop / duplication rates on both directions
    seed=7                  seed of the line fault generators
    slow-ack=0.2            the printer's replies (acknowledgements included) arrive 0.2 s late
    paper-out@pass=1        paper runs out when printing reaches pass 1 (0-based; row= too)
    jam@pass=2,row=40       the sheet jams at row 40 of pass 2: the job fails (the sheet is lost)
    cover-open@pass=1       the cover is opened when printing reaches pass 1: the head stops, the
                            job pauses with its sheet kept (closed again as paper is reloaded)
    disconnect@pass=1,row=64  the cable is pulled right after the band holding row 64 of pass 1 arrives
    restart@pass=1,row=64   as disconnect, and the printer restarts, forgetting the job
    ribbon=cyan:5000        the cyan ribbon holds 5000 dots (runs out mid-job when small)
    reload=0.5              paper is reloaded, jams cleared and the cover closed 0.5 s after
                            (``reload=never``: only on SIGUSR1 / ``SimPrinter.service()``)
"""

from __future__ import annotations

import heapq
import threading
import time
from dataclasses import dataclass, field, replace

from devices.transport import FaultyTransport, Transport, TransportClosed

__all__ = ["FaultAt", "Faults", "parse_fault", "parse_faults", "LineFaultTransport",
           "DelayedTransport"]


@dataclass(frozen=True)
class FaultAt:
    """Where a one-shot device fault fires: pass index (0-based) and row within the pass."""

    pass_index: int
    row: int = 0


@dataclass(frozen=True)
class Faults:
    """Everything that can go wrong, as configured for one simulator run.

    Attributes
    ----------
    bit_error_rate, drop_rate, duplicate_rate : float
        Line faults, applied to the bytes in each direction independently.
    seed : int
        Seed of the line fault generators.
    slow_ack : float
        Seconds every byte the printer sends is delayed (acknowledgements arrive late).
    paper_out, jam, cover_open, disconnect, restart : FaultAt or None
        One-shot device faults.
    ribbon_dots : dict
        Ink -> ribbon capacity in dots, overriding the printer's default.
    reload_after : float or None
        Seconds until the simulated operator reloads paper, clears a jam and closes the
        cover; ``None``: never by itself.
    """

    bit_error_rate: float = 0.0
    drop_rate: float = 0.0
    duplicate_rate: float = 0.0
    seed: int = 0
    slow_ack: float = 0.0
    paper_out: FaultAt | None = None
    jam: FaultAt | None = None
    cover_open: FaultAt | None = None
    disconnect: FaultAt | None = None
    restart: FaultAt | None = None
    ribbon_dots: dict[str, int] = field(default_factory=dict)
    reload_after: float | None = 0.5

    @property
    def line_faults(self) -> bool:
        """Whether any byte-level fault is configured."""
        return bool(self.bit_error_rate or self.drop_rate or self.duplicate_rate)


def _rate(spec: str, value: str) -> float:
    try:
        rate = float(value)
    except ValueError:
        raise ValueError(f"fault {spec!r}: {value!r} is not a number") from None
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"fault {spec!r}: rate {rate} is not in [0, 1]")
    return rate


def _where(spec: str, text: str) -> FaultAt:
    fields: dict[str, int] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or key.strip() not in ("pass", "row"):
            raise ValueError(f"fault {spec!r}: expected @pass=K[,row=R], got {text!r}")
        try:
            fields[key.strip()] = int(value)
        except ValueError:
            raise ValueError(f"fault {spec!r}: {key.strip()}={value!r} is not an integer") from None
        if fields[key.strip()] < 0:
            raise ValueError(f"fault {spec!r}: {key.strip()} must not be negative")
    if "pass" not in fields:
        raise ValueError(f"fault {spec!r}: @ needs pass=K")
    return FaultAt(fields["pass"], fields.get("row", 0))


def parse_fault(spec: str, faults: Faults = Faults()) -> Faults:
    """Add one fault spec (see the module docstring) to ``faults``; ``ValueError`` if malformed."""
    text = spec.strip()
    head, at, where = text.partition("@")
    name, eq, value = head.partition("=")
    name = name.strip().lower()
    if name in ("paper-out", "jam", "cover-open", "disconnect", "restart"):
        if not at or eq:
            raise ValueError(f"fault {spec!r}: write {name}@pass=K[,row=R]")
        return replace(faults, **{name.replace("-", "_"): _where(spec, where)})
    if at:
        raise ValueError(f"fault {spec!r}: {name!r} takes no @pass=")
    if not eq:
        raise ValueError(f"fault {spec!r}: {name!r} needs a value ({name}=...)")
    value = value.strip()
    if name in ("ber", "bit-error-rate"):
        return replace(faults, bit_error_rate=_rate(spec, value))
    if name == "drop":
        return replace(faults, drop_rate=_rate(spec, value))
    if name in ("dup", "duplicate"):
        return replace(faults, duplicate_rate=_rate(spec, value))
    if name == "seed":
        try:
            return replace(faults, seed=int(value))
        except ValueError:
            raise ValueError(f"fault {spec!r}: seed {value!r} is not an integer") from None
    if name in ("slow-ack", "reload"):
        if name == "reload" and value.lower() == "never":
            return replace(faults, reload_after=None)
        try:
            seconds = float(value)
        except ValueError:
            raise ValueError(f"fault {spec!r}: {value!r} is not a number of seconds") from None
        if not 0.0 <= seconds <= 60.0:
            raise ValueError(f"fault {spec!r}: {seconds} s is not in 0..60")
        return replace(faults, **{"slow_ack" if name == "slow-ack" else "reload_after": seconds})
    if name == "ribbon":
        ink, colon, dots = value.partition(":")
        try:
            capacity = int(dots)
        except ValueError:
            capacity = -1
        if not colon or not ink or capacity < 0:
            raise ValueError(f"fault {spec!r}: write ribbon=INK:DOTS, e.g. ribbon=cyan:5000")
        return replace(faults, ribbon_dots={**faults.ribbon_dots, ink: capacity})
    raise ValueError(f"fault {spec!r}: unknown fault {name!r}; known: ber, drop, dup, seed, "
                     "slow-ack, reload, ribbon, paper-out@, jam@, cover-open@, disconnect@, restart@")


def parse_faults(specs: list[str] | tuple[str, ...], faults: Faults = Faults()) -> Faults:
    """Apply every spec of ``specs`` in order."""
    for spec in specs:
        faults = parse_fault(spec, faults)
    return faults


class LineFaultTransport(Transport):
    """Corrupt the bytes a device transport sends *and* receives.

    Writes go through a :class:`~devices.transport.FaultyTransport`; reads are corrupted by a
    second, independently seeded one, so both directions of the line suffer.
    """

    def __init__(self, inner: Transport, faults: Faults) -> None:
        kwargs = dict(bit_error_rate=faults.bit_error_rate, drop_rate=faults.drop_rate,
                      duplicate_rate=faults.duplicate_rate)
        self.inner = inner
        self.url = inner.url
        self._tx = FaultyTransport(inner, seed=faults.seed, **kwargs)
        self._rx = FaultyTransport(inner, seed=faults.seed + 1, **kwargs)

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self._tx.write(data)

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        data = self.inner.read(max_bytes, timeout)
        return self._rx.corrupt(data) if data else data

    def close(self) -> None:
        self.inner.close()

    @property
    def closed(self) -> bool:
        return self.inner.closed


class DelayedTransport(Transport):
    """Deliver every written byte ``delay`` seconds late (a slow reply path); reads pass through.

    A background thread writes each piece to ``inner`` when its time comes, so the writer
    never blocks on the delay.
    """

    def __init__(self, inner: Transport, delay: float) -> None:
        self.inner = inner
        self.url = inner.url
        self.delay = delay
        self._heap: list[tuple[float, int, bytes]] = []
        self._count = 0
        self._cond = threading.Condition()
        self._closed = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="sim-delay", daemon=True)
        self._thread.start()

    def write(self, data: bytes | bytearray | memoryview) -> None:
        with self._cond:
            if self._closed or self._error is not None:
                raise TransportClosed(f"{self.url}: closed")
            self._count += 1
            heapq.heappush(self._heap, (time.monotonic() + self.delay, self._count, bytes(data)))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic()):
                    wait = self._heap[0][0] - time.monotonic() if self._heap else None
                    self._cond.wait(wait)
                if self._closed:
                    return
                _, _, data = heapq.heappop(self._heap)
            try:
                self.inner.write(data)
            except Exception as exc:  # the peer went away: later writes report it
                with self._cond:
                    self._error = exc
                return

    def read(self, max_bytes: int, timeout: float | None) -> bytes:
        return self.inner.read(max_bytes, timeout)

    def stop(self) -> None:
        """Stop the delivery thread (bytes still in flight are lost); ``inner`` stays open."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def close(self) -> None:
        self.stop()
        self.inner.close()

    @property
    def closed(self) -> bool:
        return self._closed
