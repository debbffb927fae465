"""Key expressions and the typed, strictly decoded, authenticated messages of the swarm.

Keys (``<swarm>`` never empty and free of ``/ * $ # ?``, see :func:`check_swarm`)::

    lmswarm/<swarm>/psi/<i>          Psi packets of agent i (lmswarm.wire.codec, the documented
    layout) lmswarm/<swarm>/seeker/<i>       the world's queryable: Join -> Welcome, Measure ->
    Reading lmswarm/<swarm>/tick             the world's clock: Tick
    lmswarm/<swarm>/report/<i>       instrumentation, never impaired: Hello, then Report per tick
                                     (Back when a tick leaves the agent out)
    lmswarm/<swarm>/history/<i>      agent i's queryable: Catchup -> its recent Psi packets
    lmswarm/<swarm>/alive/agent/<i>, lmswarm/<swarm>/alive/world     liveliness tokens (a
        token's loss drops an agent at once; its return is only a hint, see Back)

Every message here is one msgpack array ``[VERSION, KIND, *fields]`` (fields in the order of
the dataclass, types checked exactly, lengths and ranges bounded); with a swarm key it is
followed by a 16-byte tag ``HMAC-SHA256(key, DOMAIN | nonce | key expression | body)[:16]``,
so a message authenticates its run (the world's nonce), its swarm and key (the key expression)
and its bytes. Without a key (``--insecure``) there is no tag. :meth:`Sealer.open` raises
:class:`MessageError` for anything else; receivers count it per key (:class:`Drops`) and drop
it. Cheap checks (size, version, kind) run before the MAC, the MAC before any field is read.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import threading
from dataclasses import astuple, dataclass, fields
from typing import Any, ClassVar

import msgpack

from lmswarm.wire.codec import Codec, strict_unpack

VERSION = 1
TAG_LEN = 16
NONCE_LEN = 16
DOMAIN = b"lmswarm/1\0"
MAX_AGENTS = 256
MAX_MESSAGE = 4096  # bytes, every message but the final Report (which carries the particles)
MAX_REPORT = 1 << 24
BAD_SWARM_CHARS = "/*$#?"


class MessageError(ValueError):
    """A message that must be dropped: malformed, out of range, of the wrong kind, or forged."""


def check_swarm(name: str) -> str:
    """``name`` if it can be a swarm name (one key-expression chunk), else ValueError."""
    if not name or any(c in name for c in BAD_SWARM_CHARS) or name.strip() != name:
        raise ValueError(
            f"swarm name {name!r} must be non-empty, without spaces at its ends and without "
            f"any of {' '.join(BAD_SWARM_CHARS)}"
        )
    return name


def key(swarm: str, *parts: object) -> str:
    return "/".join(["lmswarm", swarm, *(str(p) for p in parts)])


#: distinct spellings of one key expression (`spelled`); agents past this many share them
SPELLINGS = 16


def spelled(swarm: str, *parts: object, way: int = 0) -> str:
    """``key(swarm, *parts)`` (whose last part is ``*``) written in its ``way``-th of
    `SPELLINGS` ways (``way`` modulo `SPELLINGS`): ``**`` inserted before each of its first
    three chunks and after its last as the bits of ``way`` pick (way 0 is ``key`` itself).
    Every spelling matches the keys ``key`` names (and some with more chunks, which the
    subscriber checks away); Zenoh keeps each as a resource of its own. On a multicast
    session Zenoh 1.10 echoes a subscriber declaration back into the group when the receiver
    has a subscriber on the same resource, without end (docs/radio.md, "The multicast
    flood"): each agent subscribing in its own spelling breaks the loop."""
    chunks = ["lmswarm", swarm, *(str(p) for p in parts)]
    way %= SPELLINGS
    out: list[str] = []
    for g, c in enumerate(chunks[:3]):  # before lmswarm, the swarm and the next chunk
        out.extend(["**", c] if way >> g & 1 else [c])
    out.extend(chunks[3:])
    if way >> 3 & 1:
        out.append("**")  # after the last: ``.../*/**`` (Zenoh's canonical ``**/*``)
    return "/".join(out)


def agent_id_from_key(k: str, n: int = MAX_AGENTS) -> int | None:
    """The trailing agent id of a key expression if it is a canonical integer in 0..n-1."""
    tail = str(k).rsplit("/", 1)[-1]
    if not tail.isascii() or not tail.isdigit() or (len(tail) > 1 and tail[0] == "0"):
        return None
    i = int(tail)
    return i if i < n else None


def psi_codec(L: int, mac_key: bytes | None, swarm: str, nonce: bytes) -> Codec:
    """The Psi codec of one run: its tags bind the swarm's psi key prefix and the run nonce."""
    context = b"".join((DOMAIN, nonce, b"\0", key(swarm, "psi").encode(), b"\0"))
    return Codec(L, mac_key, context)


# -- field types: each checks one decoded msgpack value and returns the typed value ------------
def _uint(hi: int):
    def f(v: Any) -> int:
        if type(v) is not int or not 0 <= v <= hi:
            raise MessageError(f"expected an integer in 0..{hi}")
        return v

    return f


def _int(lo: int, hi: int):
    def f(v: Any) -> int:
        if type(v) is not int or not lo <= v <= hi:
            raise MessageError(f"expected an integer in {lo}..{hi}")
        return v

    return f


def _bool(v: Any) -> bool:
    if type(v) is not bool:
        raise MessageError("expected a boolean")
    return v


def _float(v: Any) -> float:
    if type(v) is not float or not math.isfinite(v):
        raise MessageError("expected a finite float")
    return v


def _nan_float(v: Any) -> float:  # timings may be NaN (no such milestone)
    if type(v) is not float:
        raise MessageError("expected a float")
    return v


def _floats(n: int, item=_float):
    def f(v: Any) -> tuple[float, ...]:
        if type(v) is not list or len(v) != n:
            raise MessageError(f"expected {n} floats")
        return tuple(item(x) for x in v)

    return f


def _blob(lo: int, hi: int):
    def f(v: Any) -> bytes:
        if type(v) is not bytes or not lo <= len(v) <= hi:
            raise MessageError(f"expected {lo}..{hi} bytes")
        return v

    return f


def _ids(v: Any) -> tuple[int, ...]:
    if type(v) is not list or len(v) > MAX_AGENTS:
        raise MessageError("expected a list of agent ids")
    ids = tuple(_uint(MAX_AGENTS - 1)(i) for i in v)
    if len(set(ids)) != len(ids):
        raise MessageError("repeated agent id")
    return ids


def _plan(v: Any) -> tuple[int, ...]:
    if type(v) is not list or len(v) > 64:
        raise MessageError("expected a plan")
    return tuple(_uint(2)(a) for a in v)


def _positions(v: Any) -> tuple[tuple[int, float, float], ...]:
    if type(v) is not list or len(v) > MAX_AGENTS:
        raise MessageError("expected a list of [id, x, y]")
    out = []
    for e in v:
        if type(e) is not list or len(e) != 3:
            raise MessageError("expected [id, x, y]")
        out.append((_uint(MAX_AGENTS - 1)(e[0]), _float(e[1]), _float(e[2])))
    return tuple(out)


def _counts(v: Any) -> tuple[tuple[str, int], ...]:
    if type(v) is not list or len(v) > 64:
        raise MessageError("expected a list of [name, count]")
    out = []
    for e in v:
        if type(e) is not list or len(e) != 2 or type(e[0]) is not str or len(e[0]) > 32:
            raise MessageError("expected [name, count]")
        out.append((e[0], _uint(2**53)(e[1])))
    return tuple(out)


_TICK = _uint(2**31 - 1)
_AGENT = _uint(MAX_AGENTS - 1)


# -- messages ----------------------------------------------------------------------------------
class Message:
    """Base of the typed messages: ``KIND`` on the wire, ``SCHEMA`` one type per field."""

    KIND: ClassVar[int]
    SCHEMA: ClassVar[tuple]
    MAX: ClassVar[int] = MAX_MESSAGE

    def body(self) -> list:
        return [VERSION, self.KIND, *(_wire(v) for v in astuple(self))]


def _wire(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_wire(x) for x in v]
    return v


@dataclass(frozen=True, slots=True)
class Tick(Message):
    """The world's clock: tick ``k`` with coordination ``order``; agents' ``positions`` (id, x,
    y) as last reported (one step old); ``stop`` ends the run; ``nonce`` is the run's."""

    k: int
    order: tuple[int, ...]
    positions: tuple[tuple[int, float, float], ...]
    stop: bool
    nonce: bytes

    KIND: ClassVar[int] = 1
    SCHEMA: ClassVar[tuple] = (_TICK, _ids, _positions, _bool, _blob(0, NONCE_LEN))


@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Before the run: agent ``i`` is up and sees ``peers`` other agents."""

    i: int
    peers: int

    KIND: ClassVar[int] = 2
    SCHEMA: ClassVar[tuple] = (_AGENT, _uint(MAX_AGENTS))


@dataclass(frozen=True, slots=True)
class Back(Message):
    """During the run: agent ``i`` is up and saw tick ``k`` without itself in the order (back
    from a stall, or dropped). Presence is this authenticated message, not the liveliness
    token (a token carries no payload, so anyone can declare one): the world puts the agent
    back into the order when a Back names a tick no older than its previous one."""

    i: int
    k: int

    KIND: ClassVar[int] = 9
    SCHEMA: ClassVar[tuple] = (_AGENT, _TICK)


@dataclass(frozen=True, slots=True)
class Exited(Message):
    """From ``lmswarm swarm``'s launcher: agent ``i``'s process exited with ``code`` (its exit
    status, or 128 + the signal that ended it), so the world stops waiting for it (a lost
    token alone cannot tell a killed agent from one cut off by a partition)."""

    i: int
    code: int

    KIND: ClassVar[int] = 10
    SCHEMA: ClassVar[tuple] = (_AGENT, _uint(255))


@dataclass(frozen=True, slots=True)
class Report(Message):
    """Agent ``i`` at the end of tick ``k`` (instrumentation, never impaired).

    state : s_k (4,); outcome : quantized z_k or -1; plan : actions planned (empty on the last
    tick); decision_s, fuse_s (2,) : wall times; timing (6,) : CLOCK_MONOTONIC milestones
    (tick handled, measured, earlier plans in, sent, all in, reported); est (2,), cov (4,) :
    the belief; links, counters : (name, count) pairs; particles, weights : float64 bytes of
    X (N, 3) and W (N,) on the last tick, empty before.
    """

    i: int
    k: int
    state: tuple[float, ...]
    outcome: int
    plan: tuple[int, ...]
    decision_s: float
    fuse_s: tuple[float, ...]
    timing: tuple[float, ...]
    est: tuple[float, ...]
    cov: tuple[float, ...]
    links: tuple[tuple[str, int], ...]
    counters: tuple[tuple[str, int], ...]
    particles: bytes = b""
    weights: bytes = b""

    KIND: ClassVar[int] = 3
    MAX: ClassVar[int] = MAX_REPORT
    SCHEMA: ClassVar[tuple] = (
        _AGENT,
        _TICK,
        _floats(4),
        _int(-1, 2**31 - 1),
        _plan,
        _float,
        _floats(2),
        _floats(6, _nan_float),
        _floats(2, _nan_float),
        _floats(4, _nan_float),
        _counts,
        _counts,
        _blob(0, MAX_REPORT),
        _blob(0, MAX_REPORT),
    )


@dataclass(frozen=True, slots=True)
class Join(Message):
    """An agent asks the world for the run's nonce, with a fresh ``challenge``."""

    challenge: bytes

    KIND: ClassVar[int] = 4
    SCHEMA: ClassVar[tuple] = (_blob(NONCE_LEN, NONCE_LEN),)


@dataclass(frozen=True, slots=True)
class Welcome(Message):
    """The world's answer to a Join: the agent's ``challenge`` back and the run's ``nonce``
    (sealed without a nonce: the fresh challenge is what makes it unreplayable)."""

    challenge: bytes
    nonce: bytes

    KIND: ClassVar[int] = 5
    SCHEMA: ClassVar[tuple] = (_blob(NONCE_LEN, NONCE_LEN), _blob(0, NONCE_LEN))


@dataclass(frozen=True, slots=True)
class Measure(Message):
    """A seeker query: the measurement of tick ``k`` from pose (x, y, phi)."""

    k: int
    pose: tuple[float, ...]

    KIND: ClassVar[int] = 6
    SCHEMA: ClassVar[tuple] = (_TICK, _floats(3))


@dataclass(frozen=True, slots=True)
class Reading(Message):
    """The seeker's answer: detected, RSS (dB) and bearing (rad) for the queried tick."""

    k: int
    detected: bool
    rss: float
    bear: float

    KIND: ClassVar[int] = 7
    SCHEMA: ClassVar[tuple] = (_TICK, _bool, _nan_float, _nan_float)


CATCHUP_TICKS = 256  # ticks of its own packets an agent keeps and serves; replies per peer


@dataclass(frozen=True, slots=True)
class Catchup(Message):
    """Agent ``i`` back from a stall asks its peers (``history/*``) for their Psi packets of
    ticks ``k_from``..``k_to``; each peer answers with one reply per packet it still has (the
    packet's bytes as sent on ``psi/<j>``, authenticated by their own MAC)."""

    i: int
    k_from: int
    k_to: int

    KIND: ClassVar[int] = 8
    SCHEMA: ClassVar[tuple] = (_AGENT, _TICK, _TICK)


# particles per Cloud piece: 32 x (24 + 8) B = 1 KB of cloud, about 1.1 KB on the wire; on a
# 20 kbit/s link with a 4 kB tbf bucket, two agents' pieces in flight fit in the bucket
CLOUD_PIECE = 32
MAX_PIECES = 1 << 16  # 2M particles: more than filter.particles allows


@dataclass(frozen=True, slots=True)
class Cloud(Message):
    """Agent ``i``'s final belief, piece ``piece`` of ``pieces``: the particles
    ``piece * CLOUD_PIECE`` onwards (at most CLOUD_PIECE) as float64 bytes of X (n, 3) and W
    (n,). Sent after the final Report (which no longer carries the cloud) as a query on
    ``seeker/<i>``, one piece at a time, the next once the world's :class:`Got` acknowledges
    the last: a slow link carries at most one piece of each agent at a time (a whole cloud in
    one Report held everything behind it on a 20 kbit/s link until the lease expired)."""

    i: int
    piece: int
    pieces: int
    particles: bytes
    weights: bytes

    KIND: ClassVar[int] = 11
    SCHEMA: ClassVar[tuple] = (
        _AGENT,
        _uint(MAX_PIECES - 1),
        _uint(MAX_PIECES),
        _blob(24, 24 * CLOUD_PIECE),
        _blob(8, 8 * CLOUD_PIECE),
    )


@dataclass(frozen=True, slots=True)
class Got(Message):
    """The world's answer to a Cloud piece: piece ``piece`` of agent ``i`` is in; ``report``
    says whether the world has the agent's final Report (False: the agent sends it again,
    e.g. after a link that dropped it came back)."""

    i: int
    piece: int
    report: bool

    KIND: ClassVar[int] = 12
    SCHEMA: ClassVar[tuple] = (_AGENT, _uint(MAX_PIECES - 1), _bool)


def cloud_pieces(X: bytes, W: bytes) -> list[tuple[bytes, bytes]]:
    """The final cloud's float64 bytes X (N, 3) and W (N,) cut into Cloud pieces (in order)."""
    n = len(W) // 8
    return [
        (X[24 * a : 24 * min(a + CLOUD_PIECE, n)], W[8 * a : 8 * min(a + CLOUD_PIECE, n)])
        for a in range(0, n, CLOUD_PIECE)
    ]


KINDS: dict[int, type[Message]] = {
    m.KIND: m
    for m in (
        Tick,
        Hello,
        Report,
        Join,
        Welcome,
        Measure,
        Reading,
        Catchup,
        Back,
        Exited,
        Cloud,
        Got,
    )
}


class Sealer:
    """Seals and opens the messages of one swarm: ``key`` None is the unauthenticated mode;
    ``nonce`` is the run's (empty until an agent has joined)."""

    def __init__(self, key: bytes | None, nonce: bytes = b""):
        self.key = key
        self.nonce = nonce

    def read(self, data: bytes, kinds: tuple[type[Message], ...]) -> Message:
        """An observer's read (no key): the message, strictly decoded, its tag (if any) not
        checked. It shows what is on the wire; it does not authenticate it."""
        plain = Sealer(None)
        try:
            return plain.open("", data, kinds)
        except MessageError:
            if len(data) <= TAG_LEN:
                raise
            return plain.open("", data[:-TAG_LEN], kinds)

    def _tag(self, keyexpr: str, body: bytes, nonce: bytes) -> bytes:
        msg = b"".join((DOMAIN, nonce, b"\0", keyexpr.encode(), b"\0", body))
        return hmac.new(self.key, msg, hashlib.sha256).digest()[:TAG_LEN]

    def seal(self, keyexpr: str, m: Message, nonce: bytes | None = None) -> bytes:
        body = msgpack.packb(m.body(), use_bin_type=True)
        if self.key is None:
            return body
        return body + self._tag(keyexpr, body, self.nonce if nonce is None else nonce)

    def open(
        self,
        keyexpr: str,
        data: bytes,
        kinds: tuple[type[Message], ...],
        nonce: bytes | None = None,
    ) -> Message:
        """The message in ``data`` if it is one of ``kinds``, authentic for ``keyexpr``."""
        if not isinstance(data, bytes):
            raise MessageError("not bytes")
        limit = max(k.MAX for k in kinds)
        if len(data) > limit + TAG_LEN:
            raise MessageError(f"oversized message ({len(data)} bytes)")
        tag_len = 0 if self.key is None else TAG_LEN
        if len(data) < 3 + tag_len:
            raise MessageError("truncated message")
        body = data[: len(data) - tag_len]
        # cheap checks first: the array header, version and kind (first three bytes)
        if not 0x91 <= body[0] <= 0x9F and body[0] != 0xDC:
            raise MessageError("not a message array")
        off = 3 if body[0] == 0xDC else 1
        if len(body) < off + 2 or body[off] != VERSION:
            raise MessageError("unknown version")
        cls = KINDS.get(body[off + 1])
        if cls is None or cls not in kinds:
            raise MessageError("unexpected message kind")
        if len(body) > cls.MAX:
            raise MessageError(f"oversized {cls.__name__} ({len(body)} bytes)")
        if tag_len:
            expect = self._tag(keyexpr, body, self.nonce if nonce is None else nonce)
            if not hmac.compare_digest(data[len(body) :], expect):
                raise MessageError("wrong tag")
        arr = strict_unpack(body, MessageError, max_str_len=64, max_array_len=4096)
        if type(arr) is not list or len(arr) != 2 + len(cls.SCHEMA):
            raise MessageError(f"{cls.__name__} must have {len(cls.SCHEMA)} fields")
        if arr[0] != VERSION or arr[1] != cls.KIND:
            raise MessageError("unknown version or kind")
        names = [f.name for f in fields(cls)]
        vals = {}
        for name, check, v in zip(names, cls.SCHEMA, arr[2:], strict=True):
            try:
                vals[name] = check(v)
            except MessageError as e:
                raise MessageError(f"{cls.__name__}.{name}: {e}") from None
        return cls(**vals)


class Drops:
    """Messages dropped by one process, counted per key kind (tick, report, seeker, psi, alive)
    and reason class."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()  # Zenoh callbacks of several subscribers count here

    def add(self, what: str) -> None:
        with self._lock:
            self.counts[what] = self.counts.get(what, 0) + 1

    def total(self) -> int:
        return sum(self.counts.values())
