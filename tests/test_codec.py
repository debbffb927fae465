"""Psi codec: round trip, size, authentication, and strict decoding under fuzzing."""

from __future__ import annotations

import contextlib
import zlib

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmswarm.wire.codec import MAX_PACKET, Codec, PacketError
from lmswarm.wire.packets import Psi

L = 16
C = Codec(L)
KEY = b"swarm key for tests"
CK = Codec(L, key=KEY)

f32 = st.floats(-1000, 1000, width=32)
angle = st.floats(-3.140625, 3.140625, width=32)
outcome = st.integers(0, L * L)
psis = st.builds(
    Psi,
    sender=st.integers(0, 255),
    tick=st.integers(1, 2**31 - 1),
    outcome=st.one_of(st.none(), outcome),
    state=st.tuples(f32, f32, angle, st.floats(0, 200, width=32)),
    plan=st.lists(st.integers(0, 2), max_size=8).map(tuple),
    seq=st.integers(0, 2**32 - 1),
    window=st.lists(
        st.tuples(st.integers(0, 0), outcome, st.tuples(f32, f32, angle)), max_size=4
    ).map(tuple),
)


@settings(max_examples=300, deadline=None)
@given(psis)
def test_round_trip(psi):
    for codec in (C, CK):
        assert codec.decode(codec.encode(psi)) == psi


def test_paper_packet_size_and_plain_msgpack_layout():
    psi = Psi(3, 57, 123, (312.25, -455.5, 1.25, 143.0), (0, 2, 1), seq=57)
    raw = C.encode(psi)
    assert len(raw) < 48
    body = msgpack.unpackb(raw)
    assert body[:5] == [1, 3, 57, 57, 123] and body[6] == [0, 2, 1] and body[7] == []
    assert isinstance(body[8], int)  # CRC-32
    assert len(CK.encode(psi)) <= len(raw) + 5  # bin8 tag instead of a uint32


def test_no_detection_and_no_measurement_encodings():
    nd = Psi(0, 5, L * L, (0.0, 0.0, 0.0, 1.0))
    assert msgpack.unpackb(C.encode(nd))[4] == -1
    none = Psi(0, 5, None, (0.0, 0.0, 0.0, 1.0))
    assert msgpack.unpackb(C.encode(none))[4] is None
    assert C.decode(C.encode(nd)).outcome == L * L


def _valid(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    psi = Psi(
        int(rng.integers(0, 8)),
        int(rng.integers(1, 1000)),
        int(rng.integers(0, L * L)),
        (
            float(rng.uniform(-900, 900)),
            float(rng.uniform(-900, 900)),
            float(rng.uniform(-3, 3)),
            100.0,
        ),
        (0, 1, 2),
        seq=int(rng.integers(0, 1000)),
        window=((0, 17, (1.0, 2.0, 0.5)),),
    )
    return psi


def test_forged_and_tampered_packets_are_rejected():
    psi = _valid(0)
    with pytest.raises(PacketError, match="missing tag"):
        CK.decode(C.encode(psi))  # a CRC, no tag
    with pytest.raises(PacketError, match="wrong tag"):
        Codec(L, key=b"another key").decode(CK.encode(psi)) or None
    forged = msgpack.unpackb(CK.encode(psi))
    forged[2] += 1  # change the tick, keep the old tag
    with pytest.raises(PacketError, match="wrong tag"):
        CK.decode(msgpack.packb(forged))
    with pytest.raises(PacketError):
        C.decode(CK.encode(psi))  # a tag where none is expected


@pytest.mark.parametrize("codec", [C, CK], ids=["crc", "hmac"])
def test_every_bit_flip_is_rejected_or_decodes_to_the_original(codec):
    """Corruption (netem flips one bit): every flipped packet is rejected, or decodes to the
    very same Psi (a flip msgpack does not see)."""
    psi = _valid(1)
    raw = codec.encode(psi)
    rejected = 0
    for i in range(len(raw) * 8):
        b = bytearray(raw)
        b[i // 8] ^= 1 << (i % 8)
        try:
            assert codec.decode(bytes(b)) == psi
        except PacketError:
            rejected += 1
    assert rejected == len(raw) * 8


@settings(max_examples=300, deadline=None)
@given(psis, st.data())
def test_multi_bit_corruption_never_yields_another_packet(psi, data):
    raw = bytearray(C.encode(psi))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) * 8 - 1))
        raw[i // 8] ^= 1 << (i % 8)
    with contextlib.suppress(PacketError):
        assert C.decode(bytes(raw)) == psi


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=600))
def test_random_bytes_never_crash(data):
    for codec in (C, CK):
        with contextlib.suppress(PacketError):
            codec.decode(data)


@pytest.mark.parametrize(
    "body",
    [
        [2, 0, 1, 0, None, b"\0" * 16, [], []],  # version
        [1, 256, 1, 0, None, b"\0" * 16, [], []],  # sender
        [1, -1, 1, 0, None, b"\0" * 16, [], []],
        [1, 0, 1, 0, 256, b"\0" * 16, [], []],  # z = L*L is not a wire value
        [1, 0, 1, 0, -2, b"\0" * 16, [], []],
        [1, 0, 1, 0, True, b"\0" * 16, [], []],  # bool is not int
        [1, 0, 1, 0, None, b"\0" * 15, [], []],  # state length
        [1, 0, 1, 0, None, b"\0" * 16, [3], []],  # action
        [1, 0, 1, 0, None, b"\0" * 16, [0] * 9, []],  # plan length
        [1, 0, 1, 0, None, b"\0" * 16, [], [[1, 0, b"\0" * 12]]],  # window tick == tick
        [1, 0, 1, 0, None, b"\0" * 16, [], [[0, None, b"\0" * 12]]],  # window z nil
        [1, 0, 1, 0, None, b"\0" * 16, [], [[0, 0, b"\0" * 11]]],
        [1, 0, 1, 0, None, "text", [], []],
        {"a": 1},
        [1, 0, 1, 0, None, b"\0" * 16, []],  # too short
    ],
)
def test_malformed_bodies_are_rejected(body):
    """Malformed bodies with a *valid* checksum: the range checks reject them."""
    if isinstance(body, list):
        body = [*body, zlib.crc32(msgpack.packb(body, use_bin_type=True))]
    with pytest.raises(PacketError):
        C.decode(msgpack.packb(body, use_bin_type=True))


def test_nan_state_and_oversize_and_trailing_bytes_are_rejected():
    nan = np.float32(np.nan).tobytes() + b"\0" * 12
    body = [1, 0, 1, 0, None, nan, [], []]
    body.append(zlib.crc32(msgpack.packb(body, use_bin_type=True)))
    with pytest.raises(PacketError, match="not finite"):
        C.decode(msgpack.packb(body, use_bin_type=True))
    with pytest.raises(PacketError, match="oversized"):
        C.decode(b"\x90" * (MAX_PACKET + 1))
    with pytest.raises(PacketError):
        C.decode(C.encode(_valid(2)) + b"\x00")


def test_tick_window_is_checked_before_the_tag_and_the_context_binds_the_run():
    from lmswarm.wire.codec import FutureTick, StaleTick

    a = Codec(L, KEY, context=b"run A")
    psi = Psi(2, 40, 7, (1.0, 2.0, 0.5, 99.0), (0,))
    good = a.encode(psi)
    assert a.decode(good, ticks=(32, 42)) == psi
    forged = Codec(L, b"wrong key", context=b"run A").encode(psi)
    with pytest.raises(FutureTick):
        a.decode(forged, ticks=(30, 38))  # refused before the MAC: a flood costs little
    with pytest.raises(StaleTick):
        a.decode(forged, ticks=(41, 50))
    with pytest.raises(PacketError, match="wrong tag"):
        a.decode(forged, ticks=(30, 42))
    with pytest.raises(PacketError, match="wrong tag"):
        Codec(L, KEY, context=b"run B").decode(good)  # same key, another run
    assert Codec(L, context=b"ignored").encode(psi) == C.encode(psi)  # no key: a plain CRC
    assert Codec(L).decode(good, verify=False) == psi  # an observer without the key
