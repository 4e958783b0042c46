"""Band sizing for a noisy line: the goodput formula's optimum against a brute-force search,
the loss-rate estimate against simulated frame losses, and the sizer's rules (optimum rows,
line-time cap, a window that losses do not shrink)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.sizing import (
    BAND_OVERHEAD, BandSizer, LossRateEstimator, byte_error_rate, goodput_share, optimal_payload,
)


def brute_force_best(overhead: int, q: float, limit: int = 100_000) -> tuple[int, float]:
    lengths = np.arange(1, limit, dtype=np.float64)
    share = lengths / (lengths + overhead) * (1.0 - q) ** (lengths + overhead)
    i = int(np.argmax(share))
    return int(lengths[i]), float(share[i])


@pytest.mark.parametrize("ber", [1e-6, 1e-5, 1e-4, 1e-3])
@pytest.mark.parametrize("overhead", [16, BAND_OVERHEAD])
def test_optimum_matches_a_brute_force_search(ber, overhead):
    q = 1.0 - (1.0 - ber) ** 8
    best, share = brute_force_best(overhead, q)
    assert optimal_payload(overhead, q) == pytest.approx(best, abs=1.0)
    continuous = goodput_share(optimal_payload(overhead, q), overhead, q)
    assert share <= continuous <= share * (1 + 1e-4)  # the whole-byte best is just below


def test_the_issues_numbers():
    # A 16-byte header, bytes of 10 line bits: about 400 bytes and 92 % at 1e-5, about 120
    # bytes and 77 % at 1e-4.
    for ber, length, share in ((1e-5, 392, 0.922), (1e-4, 119, 0.770)):
        q = byte_error_rate(ber, bits_per_byte=10)
        assert q == pytest.approx(1 - (1 - ber) ** 10)
        assert optimal_payload(16, q) == pytest.approx(length, abs=1.5)
        assert goodput_share(optimal_payload(16, q), 16, q) == pytest.approx(share, abs=0.002)


def test_a_clean_line_has_no_finite_optimum():
    assert optimal_payload(BAND_OVERHEAD, 0.0) == math.inf
    assert goodput_share(4608, BAND_OVERHEAD, 0.0) == pytest.approx(4608 / (4608 + 31))


@pytest.mark.parametrize("ber", [1e-5, 1e-4])
def test_loss_rate_estimate_follows_simulated_losses(ber):
    q = byte_error_rate(ber)
    rng = np.random.default_rng(5)
    estimator = LossRateEstimator(memory_bytes=1e9)  # no fading: the whole sample counts
    retransmissions = sent = wire = 0
    estimator.update(retransmissions, sent, wire)
    for _ in range(30_000):
        n = int(rng.integers(300, 600))
        while True:  # selective repeat: this frame again until it survives
            sent += 1
            wire += n
            if rng.random() < (1 - q) ** n:
                break
            retransmissions += 1
        estimator.update(retransmissions, sent, wire)
    assert estimator.rate == pytest.approx(-math.log1p(-q), rel=0.05)


def test_estimate_forgets_a_line_that_got_better():
    estimator = LossRateEstimator(memory_bytes=64 * 1024)
    estimator.update(0, 0, 0)
    estimator.update(100, 1000, 100_000)      # 100-byte frames, one in ten lost
    assert estimator.rate == pytest.approx(-math.log(0.9) / 100, rel=0.1)
    estimator.update(100, 20_000, 2_000_000)  # then 1.9 MB without a loss
    assert estimator.rate < 1e-8


def test_sizer_picks_the_best_whole_row_count():
    stride = 80
    sizer = BandSizer(max_rows=400, stride=stride, max_in_flight=32)
    sizer.update(0, 0, 0)
    rows = sizer.update(400, 2000, 1_000_000)  # 500-byte frames, one in five lost
    a = sizer.estimator.rate
    q = -math.expm1(-a)
    shares = {r: goodput_share(r * stride, BAND_OVERHEAD, q) for r in range(1, 20)}
    assert rows == max(shares, key=shares.get)
    assert rows * stride <= optimal_payload(BAND_OVERHEAD, q) + stride


def test_sizer_starts_small_and_grows_on_a_clean_line():
    sizer = BandSizer(max_rows=4096, stride=8, max_in_flight=32)
    first = sizer.update(0, 0, 0)
    assert first * 8 < 1024            # the prior: no long frame before the line is known
    assert sizer.in_flight == 3        # and few of them until the rate is measured
    for wire in range(0, 3_000_000, 30_000):
        rows = sizer.update(0, wire // 1000, wire)
    assert rows == 4096                # a clean line: as long as the payload allows


def test_sizer_caps_bands_to_the_line_time_and_sets_the_window_from_the_rate():
    sizer = BandSizer(max_rows=64, stride=512, max_in_flight=32)
    sizer.update(0, 0, 0)
    sizer.update(0, 1000, 10_000_000)  # clean: the payload limit
    assert sizer.update(0, 1000, 10_000_000) == 64
    assert sizer.update(0, 1000, 10_000_000, bytes_per_second=92160) == 9  # 50 ms of 921600 baud
    assert sizer.in_flight == 3                                          # 30 ms of line, at least 3
    assert sizer.update(0, 1000, 10_000_000, bytes_per_second=50e6) == 64  # a pty: no cap
    assert sizer.in_flight == 32                                         # the window is the limit
    assert sizer.update(0, 1000, 10_000_000, bytes_per_second=100) == 1    # never below one row


def test_losses_shrink_bands_towards_the_optimum_but_never_the_window():
    sizer = BandSizer(max_rows=1000, stride=8, max_in_flight=32)
    sizer.update(0, 0, 0)
    sizer.update(0, 2000, 2_000_000, bytes_per_second=60_000)
    clean_rows, clean_window = sizer.rows, sizer.in_flight
    retransmissions, sent, wire = 0, 2000, 2_000_000
    for _ in range(200):  # 250-byte frames, one in five lost
        retransmissions += 1
        sent += 5
        wire += 1250
        sizer.update(retransmissions, sent, wire, bytes_per_second=60_000)
    assert sizer.rows < clean_rows
    assert sizer.rows * 8 == pytest.approx(optimal_payload(BAND_OVERHEAD, -math.expm1(-sizer.estimator.rate)), abs=8)
    assert sizer.in_flight >= clean_window  # smaller frames: as many or more in flight
