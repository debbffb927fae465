"""The swarm's typed messages: round trips, and strict decoding under fuzzing (only
MessageError, never another exception; nothing forged or altered accepted)."""

from __future__ import annotations

import contextlib

import msgpack
import numpy as np
import pytest

from agents import protocol as P

KEY = b"protocol test key 0123456789abcdef"
NONCE = b"n" * P.NONCE_LEN
S = P.Sealer(KEY, NONCE)
KE = "lmswarm/s/report/1"
nan = float("nan")
MESSAGES = [
    P.Tick(3, (0, 2, 1), ((0, 1.5, -2.0), (2, 3.0, 4.0)), False, NONCE),
    P.Tick(9, (), (), True, b""),
    P.Hello(1, 3),
    P.Exited(2, 137),
    P.Report(
        1,
        4,
        (1.0, 2.0, 0.5, 100.0),
        -1,
        (0, 2),
        0.01,
        (0.001, 0.002),
        (nan,) * 6,
        (3.0, 4.0),
        (9.0, 0.0, 0.0, 9.0),
        (("sent", 5),),
        (("fused", 12), ("rejected", 0)),
    ),
    P.Report(
        0,
        8,
        (1.0, 2.0, 0.5, 90.0),
        17,
        (),
        0.0,
        (0.0, 0.0),
        (1.0,) * 6,
        (3.0, 4.0),
        (1.0, 0.0, 0.0, 1.0),
        (),
        (),
        b"\0" * 48,
        b"\0" * 16,
    ),
    P.Join(b"c" * P.NONCE_LEN),
    P.Welcome(b"c" * P.NONCE_LEN, NONCE),
    P.Measure(5, (1.0, -2.0, 0.25)),
    P.Reading(5, True, -60.5, 0.125),
    P.Catchup(2, 5, 40),
    P.Back(3, 41),
]


def _same(a, b) -> bool:  # NaN-aware equality of two messages
    return msgpack.packb(a.body()) == msgpack.packb(b.body())


@pytest.mark.parametrize("m", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_with_and_without_a_key(m):
    for s in (S, P.Sealer(None)):
        got = s.open(KE, s.seal(KE, m), (type(m),))
        assert type(got) is type(m) and _same(got, m)
    assert _same(S.read(S.seal(KE, m), (type(m),)), m)  # an observer without the key


@pytest.mark.parametrize("m", MESSAGES, ids=lambda m: type(m).__name__)
def test_the_tag_binds_key_expression_nonce_key_and_kind(m):
    data = S.seal(KE, m)
    for opener, ke, kinds in (
        (S, "lmswarm/s/report/2", (type(m),)),  # another key expression
        (S, "lmswarm/t/report/1", (type(m),)),  # another swarm
        (P.Sealer(KEY, b"m" * P.NONCE_LEN), KE, (type(m),)),  # another run
        (P.Sealer(b"another key of the same length.....", NONCE), KE, (type(m),)),
        (P.Sealer(None), KE, (type(m),)),  # a tag where none is expected
        (S, KE, tuple(k for k in P.KINDS.values() if k is not type(m))),  # another kind
    ):
        with pytest.raises(P.MessageError):
            opener.open(ke, data, kinds)
    with pytest.raises(P.MessageError):
        S.open(KE, P.Sealer(None).seal(KE, m), (type(m),))  # no tag where one is expected


def test_fuzzed_bytes_raise_only_message_error_and_alterations_never_pass():
    rng = np.random.default_rng(11)
    kinds = tuple(P.KINDS.values())
    sealed = [(S.seal(KE, m), P.Sealer(None).seal(KE, m)) for m in MESSAGES]
    accepted = 0
    for n in range(30000):
        tagged, plain = sealed[n % len(sealed)]
        base = plain if n % 2 else tagged
        op = n % 4
        if op == 0:
            data = rng.bytes(int(rng.integers(0, 120)))
        elif op == 1:
            data = base[: int(rng.integers(0, len(base)))]
        elif op == 2:
            b = bytearray(base)
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            data = bytes(b)
        else:
            data = base + rng.bytes(int(rng.integers(1, 8)))
        if data == tagged:  # two flips of the same bit
            continue
        for s in (S, P.Sealer(None)):
            try:
                s.open(KE, data, kinds)
                accepted += s is S  # a keyed open must never accept an altered message
            except P.MessageError:
                pass
        with contextlib.suppress(P.MessageError):
            P.Sealer(None).read(data, kinds)
    assert accepted == 0


@pytest.mark.parametrize(
    "fields",
    [
        [P.VERSION, P.Tick.KIND, -1, [], [], False, b""],  # negative tick
        [P.VERSION, P.Tick.KIND, 1, [0, 0], [], False, b""],  # repeated id
        [P.VERSION, P.Tick.KIND, 1, [300], [], False, b""],  # id out of range
        [P.VERSION, P.Tick.KIND, 1, [], [[0, float("inf"), 0.0]], False, b""],
        [P.VERSION, P.Tick.KIND, 1, [], [], 1, b""],  # int for bool
        [P.VERSION, P.Tick.KIND, 1.0, [], [], False, b""],  # float for int
        [P.VERSION, P.Tick.KIND, 1, [], [], False],  # a field short
        [P.VERSION, P.Hello.KIND, 1, 2, 3],  # a field too many
        [2, P.Hello.KIND, 1, 2],  # another version
        [P.VERSION, 99, 1, 2],  # unknown kind
        [P.VERSION, P.Measure.KIND, 1, [0.0, 0.0]],  # a short pose
        [P.VERSION, P.Reading.KIND, 1, True, "x", 0.0],  # a string for a float
    ],
)
def test_wrong_types_and_ranges_are_refused(fields):
    data = msgpack.packb(fields, use_bin_type=True)
    with pytest.raises(P.MessageError):
        P.Sealer(None).open(KE, data, tuple(P.KINDS.values()))


def test_swarm_names_and_agent_keys():
    for bad in ("", "a/b", "*", "a$", "#", "q?", " x"):
        with pytest.raises(ValueError):
            P.check_swarm(bad)
    assert P.check_swarm("run-42_b") == "run-42_b"
    assert P.agent_id_from_key("lmswarm/s/psi/3", 4) == 3
    for k in ("lmswarm/s/psi/4", "lmswarm/s/psi/03", "lmswarm/s/psi/x", "lmswarm/s/psi/-1"):
        assert P.agent_id_from_key(k, 4) is None


def test_each_spelling_of_a_subscription_names_the_same_keys():
    """The multicast radio plane's subscriptions: every agent's spelling is its own resource
    (a distinct canonical key expression) and matches exactly the swarm's keys of that kind
    among the ones agents put (the subscriber checks the rest away)."""
    import zenoh

    from agents.protocol import SPELLINGS, key, spelled

    for parts in (("psi", "*"), ("alive", "radio", "*")):
        ways = [spelled("s", *parts, way=w) for w in range(SPELLINGS)]
        assert ways[0] == key("s", *parts)
        assert len(set(ways)) == SPELLINGS
        assert spelled("s", *parts, way=SPELLINGS + 3) == ways[3]
        head = parts[:-1]
        for w in ways:
            ke = zenoh.KeyExpr(w)
            assert str(ke) == w  # already canonical
            for j in (0, 7, 255):
                assert ke.intersects(zenoh.KeyExpr(key("s", *head, j)))
                assert not ke.intersects(zenoh.KeyExpr(key("t", *head, j)))  # another swarm
            assert not ke.intersects(zenoh.KeyExpr(key("s", "report", 1)))
