"""Psi packets on the wire: msgpack, array-shaped, versioned, optionally authenticated.

Layout (version 1), one msgpack array, no key names::

    [1, sender, tick, seq, z, state, plan, window, check]

    sender  uint  agent id, 0..255
    tick    uint  k, 0..2^31-1
    seq     uint  sender's packet counter, 0..2^32-1
    z       nil (no measurement this tick) | -1 (no detection) | a*L + b (detection cell)
    state   bin 16: float32 little-endian x, y, phi, gamma of s_k (the measurement pose)
    plan    array of action indices 0|1|2 (0 straight, 1 turn -w, 2 turn +w), at most 8
    window  array of at most 16 earlier measurements [tick, z, pose] with pose = bin 12
            (float32 x, y, phi); z as above but never nil (the redundancy window)
    check   without a swarm key: uint CRC-32 of the msgpack of the first 8 elements (every
            corrupted bit is caught); with a key: bin 8,
            HMAC-SHA256(key, context | same bytes)[:8], where ``context`` binds the run (the
            swarm runtime puts its key-expression prefix and the world's nonce there)

Decoding is strict: anything else (other version, types, lengths, out-of-range values,
truncated or trailing bytes, oversized packets, a wrong check, a missing or wrong tag when a
key is set, a CRC when one is) raises :class:`PacketError`, the one error a receiver counts
and drops. The check is computed over the canonical re-encoding of the decoded elements.
Cheap checks run before the MAC: size, array shape, version, sender, and the tick against an
optional window (:class:`FutureTick`, :class:`StaleTick`), so a flood costs little.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import zlib
from typing import Any, cast

import msgpack

from lmswarm.wire.packets import Psi

VERSION = 1
MAX_PACKET = 512  # bytes
MAX_PLAN = 8
MAX_WINDOW = 16
TAG_LEN = 8
_STATE = struct.Struct("<4f")
_POSE = struct.Struct("<3f")
_COORD_MAX = 1e7  # |x|, |y| bound for a sane pose


class PacketError(ValueError):
    """A packet that must be dropped: malformed, out of range, or not authentic."""


class FutureTick(PacketError):
    """A well-formed packet for a tick after the receiver's window (checked before the MAC)."""


class StaleTick(PacketError):
    """A well-formed packet for a tick before the receiver's window (checked before the MAC)."""


def strict_unpack(data: bytes, error: type[Exception], **limits: int) -> Any:
    """msgpack ``data`` decoded strictly: no maps, no extensions, lists, and the ``max_*_len``
    ``limits``; any failure (msgpack raises several types for bad input) raises ``error``."""
    try:
        return msgpack.unpackb(
            bytes(data),
            raw=False,
            use_list=True,
            strict_map_key=True,
            max_map_len=0,
            max_ext_len=0,
            **limits,
        )
    except Exception as e:
        raise error(f"undecodable: {type(e).__name__}") from None


class Codec:
    """Encoder/decoder for one swarm: quantizer levels ``L``, an optional swarm ``key`` and the
    ``context`` its tags bind (ignored without a key)."""

    def __init__(self, L: int, key: bytes | None = None, context: bytes = b""):
        self.L = int(L)
        self.NO_DET = self.L * self.L
        self.key = key
        self.context = bytes(context)

    # -- encode ----------------------------------------------------------------------------
    def _z_out(self, outcome: int | None) -> int | None:
        if outcome is None:
            return None
        return -1 if outcome == self.NO_DET else int(outcome)

    def encode(self, psi: Psi) -> bytes:
        body = [
            VERSION,
            int(psi.sender),
            int(psi.tick),
            int(psi.seq),
            self._z_out(psi.outcome),
            _STATE.pack(*psi.state),
            [int(a) for a in psi.plan],
            [[int(t), self._z_out(o), _POSE.pack(*pose)] for t, o, pose in psi.window],
        ]
        body.append(self._check(msgpack.packb(body, use_bin_type=True)))
        return msgpack.packb(body, use_bin_type=True)

    def _check(self, raw: bytes) -> bytes | int:
        if self.key is None:
            return zlib.crc32(raw)
        return hmac.new(self.key, self.context + raw, hashlib.sha256).digest()[:TAG_LEN]

    # -- decode ----------------------------------------------------------------------------
    def decode(self, data: bytes, ticks: tuple[int, int] | None = None, verify: bool = True) -> Psi:
        """The Psi in ``data``, or PacketError; ``ticks`` (lo, hi) bounds the packet's tick
        before the MAC is computed; ``verify`` False reads a packet without checking its tag or
        CRC (an observer without the key)."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise PacketError("not bytes")
        if len(data) > MAX_PACKET:
            raise PacketError(f"oversized packet ({len(data)} > {MAX_PACKET} bytes)")
        body = strict_unpack(data, PacketError, max_bin_len=64, max_str_len=0, max_array_len=32)
        if type(body) is not list:
            raise PacketError("not an array")
        if len(body) != 9:
            raise PacketError(f"expected 9 elements, got {len(body)}")
        version, sender, tick = body[:3]
        if type(version) is not int or version != VERSION:
            raise PacketError(f"unknown version {version!r}")
        _uint(sender, 255, "sender")
        _uint(tick, 2**31 - 1, "tick")
        if ticks is not None:
            if tick > ticks[1]:
                raise FutureTick(f"tick {tick} after the window {ticks}")
            if tick < ticks[0]:
                raise StaleTick(f"tick {tick} before the window {ticks}")
        check = body[8]
        try:
            raw = msgpack.packb(body[:8], use_bin_type=True)
        except Exception:  # values msgpack cannot re-encode
            raise PacketError("unencodable body") from None
        expect = self._check(raw) if verify else None
        if not verify:
            if type(check) is not int and (type(check) is not bytes or len(check) != TAG_LEN):
                raise PacketError("neither a checksum nor a tag")
        elif self.key is not None:
            if type(check) is not bytes or len(check) != TAG_LEN:
                raise PacketError("missing tag")
            assert isinstance(expect, bytes)  # a key gives an HMAC tag (_check)
            if not hmac.compare_digest(check, expect):
                raise PacketError("wrong tag")
        elif type(check) is not int or check != expect:
            raise PacketError("bad checksum" if type(check) is int else "missing checksum")
        seq, z, state, plan, window = body[3:8]
        _uint(seq, 2**32 - 1, "seq")
        outcome = None if z is None else self._z_in(z)
        st = cast("tuple[float, float, float, float]", _floats(state, _STATE, "state"))
        _pose_ok(st)
        if not math.isfinite(st[3]) or abs(st[3]) > 1e9:
            raise PacketError("state fuel out of range")
        if type(plan) is not list or len(plan) > MAX_PLAN:
            raise PacketError("plan must be an array of at most 8 actions")
        for a in plan:
            if type(a) is not int or not 0 <= a <= 2:
                raise PacketError("plan action out of range")
        if type(window) is not list or len(window) > MAX_WINDOW:
            raise PacketError("window must be an array of at most 16 entries")
        win: list[tuple[int, int, tuple[float, float, float]]] = []
        for e in window:
            if type(e) is not list or len(e) != 3:
                raise PacketError("window entry must be [tick, z, pose]")
            t, wz, pose = e
            _uint(t, tick, "window tick")  # never after the packet's own tick
            if t == tick:
                raise PacketError("window tick must precede the packet's tick")
            if wz is None:
                raise PacketError("window z must not be nil")
            p = cast("tuple[float, float, float]", _floats(pose, _POSE, "window pose"))
            _pose_ok(p)
            win.append((t, self._z_in(wz), p))
        return Psi(sender, tick, outcome, st, tuple(plan), seq=seq, window=tuple(win))

    def _z_in(self, z: object) -> int:
        if type(z) is not int or not -1 <= z < self.NO_DET:
            raise PacketError("measurement out of range")
        return self.NO_DET if z == -1 else z


def peek(data: bytes) -> tuple[int, int] | None:
    """(sender, tick) read off the first bytes of a canonically encoded packet, or None; a
    few byte reads, for a receiver to drop a flood before it queues or decodes it (the
    encoder writes the shortest msgpack integers, so every real packet peeks)."""
    if len(data) < 4 or data[0] != 0x99 or data[1] != VERSION:
        return None
    i = 2
    b = data[i]
    if b < 0x80:
        sender, i = b, i + 1
    elif b == 0xCC:
        sender, i = data[i + 1], i + 2
    else:
        return None
    if i >= len(data):
        return None
    b = data[i]
    if b < 0x80:
        return sender, b
    n = {0xCC: 1, 0xCD: 2, 0xCE: 4}.get(b)
    if n is None or i + 1 + n > len(data):
        return None
    return sender, int.from_bytes(data[i + 1 : i + 1 + n], "big")


def _uint(v: object, hi: int, what: str) -> None:
    if type(v) is not int or not 0 <= v <= hi:
        raise PacketError(f"{what} out of range")


def _floats(b: object, fmt: struct.Struct, what: str) -> tuple[float, ...]:
    if type(b) is not bytes or len(b) != fmt.size:
        raise PacketError(f"{what} must be {fmt.size} bytes")
    return fmt.unpack(b)


def _pose_ok(p: tuple[float, ...]) -> None:
    x, y, phi = p[0], p[1], p[2]
    if not all(math.isfinite(v) for v in (x, y, phi)):
        raise PacketError("pose not finite")
    if abs(x) > _COORD_MAX or abs(y) > _COORD_MAX or abs(phi) > math.pi + 1e-3:
        raise PacketError("pose out of range")
