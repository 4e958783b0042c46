"""Hypothesis fuzz of the frame parser: garbage, truncation, bit flips, arbitrary chunking.

Properties: ``feed`` never raises and never returns a frame that was not sent; every intact
frame is recovered whatever surrounds it; the buffer stays bounded.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from devices.frame import MAX_PAYLOAD, OVERHEAD, SYNC, Frame, FrameKind, FrameParser

frames_st = st.builds(
    Frame,
    kind=st.sampled_from(list(FrameKind)),
    seq=st.integers(0, 0xFFFF),
    ack=st.integers(0, 0xFFFF),
    window=st.integers(0, 0xFFFF),
    payload=st.binary(max_size=300),
    flags=st.sampled_from([0, 1]),
)
# Garbage rich in sync bytes, so false frame starts are common.
garbage_st = st.lists(st.one_of(st.binary(max_size=40), st.just(SYNC), st.just(SYNC[:1])), max_size=6).map(b"".join)

# Enough zero bytes to complete any false candidate frame the garbage may have opened.
DRAIN = bytes(MAX_PAYLOAD + OVERHEAD)


def feed_in_chunks(parser: FrameParser, data: bytes, cuts: list[int]) -> list[Frame]:
    out: list[Frame] = []
    points = sorted({c % (len(data) + 1) for c in cuts})
    prev = 0
    for p in points + [len(data)]:
        out += parser.feed(data[prev:p])
        prev = p
    return out


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(0, 4000), max_size=8))
def test_random_bytes_never_crash(data, cuts):
    parser = FrameParser()
    feed_in_chunks(parser, data, cuts)  # no exception, terminates
    assert parser.buffered <= len(data)
    assert parser.buffered < MAX_PAYLOAD + OVERHEAD


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(garbage_st, frames_st), min_size=1, max_size=6), garbage_st,
       st.lists(st.integers(0, 10_000), max_size=6))
def test_every_frame_recovered_through_garbage(pairs, tail, cuts):
    stream = b"".join(g + f.encode() for g, f in pairs) + tail
    parser = FrameParser()
    got = feed_in_chunks(parser, stream, cuts) + parser.feed(DRAIN)
    assert got == [f for _, f in pairs]


@settings(max_examples=150, deadline=None)
@given(st.lists(frames_st, min_size=2, max_size=6), st.data())
def test_truncated_frame_does_not_hide_the_next(frames, data):
    wires = [f.encode() for f in frames]
    victim = data.draw(st.integers(0, len(frames) - 2))
    cut = data.draw(st.integers(0, len(wires[victim]) - 1))
    wires[victim] = wires[victim][:cut]
    parser = FrameParser()
    got = parser.feed(b"".join(wires)) + parser.feed(DRAIN)
    assert got == [f for i, f in enumerate(frames) if i != victim]


@settings(max_examples=150, deadline=None)
@given(st.lists(frames_st, min_size=1, max_size=5), st.lists(st.integers(0, 1 << 20), min_size=1, max_size=4))
def test_bit_flips_never_yield_a_forged_frame(frames, flips):
    wire = bytearray(b"".join(f.encode() for f in frames))
    for bit in flips:
        bit %= len(wire) * 8
        wire[bit >> 3] ^= 1 << (bit & 7)
    parser = FrameParser()
    got = parser.feed(bytes(wire)) + parser.feed(DRAIN)
    # Only untouched frames come out (each flipped one is dropped), in order.
    it = iter(frames)
    assert all(any(g == f for f in it) for g in got)
    stats = parser.stats
    assert stats.frames == len(got)
    if len(got) < len(frames):
        assert stats.bytes_discarded > 0


@settings(max_examples=200, deadline=None)
@given(st.lists(frames_st, max_size=5), st.binary(min_size=1, max_size=50), st.integers(0, 200))
def test_insertions_and_deletions_resynchronise(frames, junk, at):
    wire = b"".join(f.encode() for f in frames)
    at %= len(wire) + 1
    follow = Frame(FrameKind.ACK, ack=4242)
    parser = FrameParser()
    # Junk inserted anywhere, and a deleted byte: the frame after the damage still comes out.
    damaged = wire[:at] + junk + wire[at + 1 :] + follow.encode()
    got = parser.feed(damaged) + parser.feed(DRAIN)
    assert got and got[-1] == follow
