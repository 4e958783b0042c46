"""Retransmission timeout estimator: Jacobson/Karels smoothing, RFC 6298 rules, bounded back-off.

References
----------
V. Jacobson, "Congestion avoidance and control", SIGCOMM 1988.
RFC 6298, "Computing TCP's retransmission timer" (2011), sections 2 and 5.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["RtoEstimator", "CLOCK_GRANULARITY"]

CLOCK_GRANULARITY = 0.001
"""Timer granularity G of RFC 6298, seconds: the floor of the variance term."""


@dataclass
class RtoEstimator:
    """SRTT/RTTVAR estimator with back-off, clamped to ``[min_rto, max_rto]``.

    Feed it only unambiguous samples (Karn's rule is the caller's job: it knows which
    frames were retransmitted).

    Parameters
    ----------
    initial_rto, min_rto, max_rto : float
        RTO before any sample, and its bounds, in seconds.
    """

    initial_rto: float = 0.5
    min_rto: float = 0.02
    max_rto: float = 4.0
    srtt: float | None = field(default=None, init=False)
    rttvar: float = field(default=0.0, init=False)
    samples: int = field(default=0, init=False)
    rto: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        if not 0 < self.min_rto <= self.initial_rto <= self.max_rto:
            raise ValueError(
                f"rto bounds: need 0 < min_rto <= initial_rto <= max_rto, "
                f"got {self.min_rto}, {self.initial_rto}, {self.max_rto}"
            )
        self.rto = self.initial_rto

    def sample(self, r: float) -> float:
        """Take one round-trip sample ``r`` (seconds); return the new RTO."""
        if r < 0:
            raise ValueError(f"rtt sample: {r} is negative")
        if self.srtt is None:
            self.srtt = r
            self.rttvar = r / 2
        else:
            # RFC 6298 (2.3): RTTVAR first, using the SRTT before this sample.
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - r)
            self.srtt = 0.875 * self.srtt + 0.125 * r
        self.samples += 1
        return self.reset_backoff()

    def reset_backoff(self) -> float:
        """Recompute RTO from SRTT/RTTVAR (an acknowledgement arrived); return it."""
        if self.srtt is None:
            self.rto = self.initial_rto
        else:
            rto = self.srtt + max(CLOCK_GRANULARITY, 4 * self.rttvar)
            self.rto = min(self.max_rto, max(self.min_rto, rto))
        return self.rto

    def backoff(self) -> float:
        """Double RTO after a timeout (RFC 6298 5.5), up to ``max_rto``; return it."""
        self.rto = min(self.max_rto, 2 * self.rto)
        return self.rto

    def reset(self) -> None:
        """Forget all samples (a new session)."""
        self.srtt = None
        self.rttvar = 0.0
        self.samples = 0
        self.rto = self.initial_rto
