"""Band length for a noisy line: the goodput formula, its optimum, and a sizer that follows
the loss rate the link measures (``docs/protocol.md`` 2.5).

A band of ``L`` data bytes travels with ``H`` bytes of overhead (18 of framing, 13 of BAND
header: :data:`BAND_OVERHEAD`). If each byte on the line is hit with probability ``q``, the
frame survives with probability ``(1 - q) ** (L + H)``, and selective repeat resends exactly
the frames that did not, so the share of the line that carries band data is

    S(L) = L / (L + H) * (1 - q) ** (L + H).

With ``a = -ln(1 - q)``, ``d ln S / dL = 1/L - 1/(L + H) - a`` vanishes at

    L* = (sqrt(H**2 + 4 H / a) - H) / 2    (about sqrt(H / a) when a H << 1).

At a bit error rate of 1e-4 (``q`` = 8e-4, eight data bits a byte) that is 182 bytes and a
share of 72 %; at 1e-5, 607 bytes and 90 %; on a clean line ``L*`` is unbounded and the
payload limit, the window and the line time a band may take (:class:`BandSizer`) decide.

References
----------
W. Stallings, *Data and Computer Communications*, "Performance of error control" (the
throughput of selective-repeat ARQ as frame efficiency times frame success probability).
"""

from __future__ import annotations

import math

from .frame import OVERHEAD

__all__ = ["BAND_HEADER_SIZE", "BAND_OVERHEAD", "byte_error_rate", "goodput_share", "optimal_payload",
           "LossRateEstimator", "BandSizer"]

BAND_HEADER_SIZE = 13
"""Bytes of a BAND message before its data (type, job_id, pass_index, first_row, row_count,
compression)."""
BAND_OVERHEAD = OVERHEAD + BAND_HEADER_SIZE
"""Bytes on the line per band beside its data: frame header and CRCs, BAND header (31)."""


def byte_error_rate(bit_error_rate: float, bits_per_byte: int = 8) -> float:
    """Chance that a byte is hit when each of its ``bits_per_byte`` bits flips with ``bit_error_rate``.

    Eight for the data bits a bit flipper corrupts (the simulator's line); ten for every bit
    of an 8N1 character, start and stop bits included.
    """
    if not 0.0 <= bit_error_rate < 1.0:
        raise ValueError(f"bit_error_rate: {bit_error_rate} not in [0, 1)")
    return -math.expm1(bits_per_byte * math.log1p(-bit_error_rate))


def goodput_share(payload: float, overhead: float, byte_error_rate: float) -> float:
    """``L / (L + H) * (1 - q) ** (L + H)``: the share of the line selective repeat turns into data."""
    n = payload + overhead
    return payload / n * math.exp(n * math.log1p(-byte_error_rate))


def optimal_payload(overhead: float, byte_error_rate: float) -> float:
    """The payload length ``L*`` that maximises :func:`goodput_share` (``inf`` on a clean line)."""
    if byte_error_rate <= 0.0:
        return math.inf
    a = -math.log1p(-byte_error_rate)
    h = float(overhead)
    return (math.sqrt(h * h + 4.0 * h / a) - h) / 2.0


class LossRateEstimator:
    """The line's loss rate ``a = -ln(1 - q)`` per byte, from the link's counters, with a
    prior and a fading memory.

    Of ``T`` frame transmissions of ``B`` bytes in all, ``R`` were lost (each loss is one
    retransmission). For frames of one length ``n = B / T`` the maximum-likelihood estimate
    is ``a = -ln(1 - R / T) / n``; frames of mixed lengths near the mean give nearly the same.
    (Losses per byte, ``R / B``, would be biased low by about ``a n / 2``: 15 % for 400-byte
    frames at a bit error rate of 1e-4.) Each count fades by ``exp(-b / memory_bytes)`` as
    ``b`` more bytes are sent, the prior's pseudo-counts with them, so a clean line forgets
    the prior and a line that changes is followed.

    Threads: not locked. It belongs to one :class:`devices.driver.Printer` and is used only
    by the thread running that printer's job, under the printer's request lock.

    Parameters
    ----------
    prior_rate : float
        ``a`` assumed before anything was sent (1e-4: bands of about 540 bytes until the
        line has shown what it is, so that no long frame is sent into a bad line).
    prior_bytes : float
        Weight of the prior, in bytes sent (as frames of 512 bytes).
    memory_bytes : float
        Bytes over which an observation fades to 1/e.
    """

    _PRIOR_FRAME = 512.0

    def __init__(self, prior_rate: float = 1e-4, prior_bytes: float = 8192.0,
                 memory_bytes: float = 256 * 1024.0) -> None:
        if not prior_rate >= 0 or not prior_bytes > 0 or not memory_bytes > 0:
            raise ValueError("loss rate estimator: prior_rate >= 0, prior_bytes > 0 and memory_bytes > 0 needed")
        self.memory_bytes = memory_bytes
        self.exposure = float(prior_bytes)
        self.transmissions = prior_bytes / self._PRIOR_FRAME
        self.losses = self.transmissions * -math.expm1(-prior_rate * self._PRIOR_FRAME)
        self._last: tuple[int, int, int] | None = None

    @property
    def rate(self) -> float:
        """Estimated ``a = -ln(1 - q)`` per byte (about the byte error rate ``q``)."""
        lost = min(self.losses / self.transmissions, 1.0 - 1e-9)
        return -math.log1p(-lost) * self.transmissions / self.exposure

    def update(self, retransmissions: int, transmissions: int, wire_bytes: int) -> float:
        """Feed the link's cumulative counters; return the new :attr:`rate`.

        Parameters
        ----------
        retransmissions : int
            :attr:`devices.link.LinkStats.retransmissions` (each one a transmission lost).
        transmissions : int
            :attr:`devices.link.LinkStats.data_transmissions` (first and repeated).
        wire_bytes : int
            :attr:`devices.link.LinkStats.data_wire_bytes` (bytes of those transmissions).
        """
        if self._last is not None:
            lost = max(0, retransmissions - self._last[0])
            sent = max(0, transmissions - self._last[1])
            size = max(0, wire_bytes - self._last[2])
            fade = math.exp(-size / self.memory_bytes)
            self.losses = self.losses * fade + lost
            self.transmissions = self.transmissions * fade + sent
            self.exposure = self.exposure * fade + size
        self._last = (retransmissions, transmissions, wire_bytes)
        return self.rate


class BandSizer:
    """Rows per band and frames in flight for the line the link measures.

    Each band gets the row count whose data length comes nearest the optimum
    :func:`optimal_payload` for the loss rate :class:`LossRateEstimator` measures, within
    ``max_rows`` (the printer's payload) and, once the rate of band data is known, within
    ``frame_seconds`` of line time (4.6 KB at 921600 baud: a control message waits behind
    a band no longer than that, and a band lost to a spurious timeout costs 50 ms). Losses
    never shrink the window: frames in flight behind a lost one are what lets the printer
    report the gap at once. The window in flight is ``flight_seconds`` of the measured rate
    (at least ``min_in_flight`` frames, at most ``max_in_flight``; ``min_in_flight`` until the
    rate is known), so that band data queued in the operating system's buffers, which
    nothing can overtake (neither a repeat nor a control message), stays short.

    Threads: not locked, confined to one thread. The driver makes one per job in the thread
    that sends the job's bands (and that alone reads it, in its waits on the link) and feeds
    it :meth:`devices.link.Link.stats_snapshot` counters, which agree with each other.

    Parameters
    ----------
    max_rows : int
        Largest band (what fits the printer's payload, or the caller's limit).
    stride : int
        Bytes per row.
    max_in_flight : int
        Largest number of unacknowledged frames (the peer's window).
    overhead : int
        Bytes per band beside its data (:data:`BAND_OVERHEAD`).
    frame_seconds : float
        Line time a band may take at the measured rate.
    flight_seconds : float
        Line time of the band data in flight at the measured rate.
    min_in_flight : int
        Fewest frames in flight.
    estimator : LossRateEstimator, optional
        The loss-rate estimate (default: a fresh one).
    """

    def __init__(self, max_rows: int, stride: int = 1, max_in_flight: int = 32, *,
                 overhead: int = BAND_OVERHEAD, frame_seconds: float = 0.05,
                 flight_seconds: float = 0.03, min_in_flight: int = 3,
                 estimator: LossRateEstimator | None = None) -> None:
        self.max_rows = max(1, max_rows)
        self.stride = max(1, stride)
        self.max_in_flight = max(1, max_in_flight)
        self.min_in_flight = max(1, min(self.max_in_flight, min_in_flight))
        self.overhead = overhead
        self.frame_seconds = frame_seconds
        self.flight_seconds = flight_seconds
        self.estimator = estimator or LossRateEstimator()
        # Until the rate is measured, few frames: a burst written into the operating
        # system's buffers before any acknowledgement came back would queue every repeat
        # behind it (and its timeouts would fire on queueing, not loss).
        self.in_flight = self.min_in_flight
        self.rows = self._best_rows(self.max_rows)

    def _best_rows(self, limit: int) -> int:
        a = self.estimator.rate
        q = -math.expm1(-a)
        best = optimal_payload(self.overhead, q)
        if best == math.inf or best >= limit * self.stride:
            return limit
        # The optimum lies between two whole row counts: take the better of the two.
        low = max(1, min(limit, int(best // self.stride)))
        high = min(limit, low + 1)
        share = lambda rows: goodput_share(rows * self.stride, self.overhead, q)  # noqa: E731
        return high if share(high) > share(low) else low

    def update(self, retransmissions: int, transmissions: int, wire_bytes: int,
               bytes_per_second: float | None = None) -> int:
        """Feed the link's counters before a band; return that band's rows.

        Parameters
        ----------
        retransmissions, transmissions, wire_bytes : int
            The link's cumulative ``retransmissions``, ``data_transmissions`` and
            ``data_wire_bytes`` (:class:`LossRateEstimator`).
        bytes_per_second : float, optional
            Measured rate of band data through the link, once known.
        """
        self.estimator.update(retransmissions, transmissions, wire_bytes)
        limit = self.max_rows
        if bytes_per_second:
            limit = max(1, min(limit, int(bytes_per_second * self.frame_seconds) // self.stride))
        self.rows = self._best_rows(limit)
        if bytes_per_second:
            frame = self.rows * self.stride + self.overhead
            frames = math.ceil(bytes_per_second * self.flight_seconds / frame)
            self.in_flight = max(self.min_in_flight, min(self.max_in_flight, frames))
        return self.rows
