"""The link emulator: packets in with timestamps, deliveries out (sans-IO, see :mod:`netem`).

:class:`Netem` holds, per directed link i -> j, a random stream, the Gilbert-Elliott state,
the AR(1) jitter latent, the last arrival (for ``fifo``) and a :class:`LinkCounters`; per
sender, the radio queue of the rate cap. Nothing here reads a clock: ``t`` is an argument.

Each packet offered on a link consumes exactly one *row* of ten uniforms from that link's
stream, whatever happens to it (queue drop, out of range, loss, duplicate...). Rows are drawn
in blocks and turned into decisions with numpy; the per-packet work is a few float operations.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields
from operator import attrgetter

import numpy as np
from scipy.special import ndtr, ndtri

from netem.config import LinkConfig, NetemConfig
from netem.validation import ConfigError

# columns of a row of uniforms: one packet on one link
_C_GE, _C_LOSS, _C_RANGE, _C_JIT1, _C_JIT2, _C_DUP, _C_COR1, _C_BIT1, _C_COR2, _C_BIT2 = range(10)
_NCOLS = 10
_FIRST_BLOCK, _MAX_BLOCK = 32, 4096  # rows drawn per refill, doubling (memory ~ traffic)
_TINY = 2.0**-54  # ndtri(0) = -inf; a uniform of exactly 0 (p = 2^-53) maps here instead
_by_arrival = attrgetter("t_arrival")


@dataclass(frozen=True, slots=True)
class Delivery:
    """One copy of a packet reaching ``receiver`` at ``t_arrival`` (seconds)."""

    t_arrival: float
    sender: int
    receiver: int
    data: bytes


@dataclass(slots=True)
class LinkCounters:
    """What happened on one directed link.

    ``sent`` counts packets offered; each ends as exactly one of queue_dropped, out_of_range,
    lost or delivered (``delivered`` counts copies, so a duplicate adds one to ``delivered``
    and to ``duplicated``): sent = queue_dropped + out_of_range + lost + delivered - duplicated.
    ``corrupted`` counts delivered copies with a flipped bit; ``late`` counts
    :meth:`Netem.mark_late` reports.
    """

    sent: int = 0
    delivered: int = 0
    lost: int = 0
    duplicated: int = 0
    corrupted: int = 0
    queue_dropped: int = 0
    late: int = 0
    out_of_range: int = 0


COUNTER_NAMES = tuple(f.name for f in fields(LinkCounters))


class _Link:
    """State and pre-drawn decisions of one directed link."""

    __slots__ = ("_block", "bad", "cfg", "counters", "last_arrival", "pos", "rng", "rows", "z")

    def __init__(self, cfg: LinkConfig, rng: np.random.Generator, counters: LinkCounters):
        self.cfg = cfg
        self.rng = rng
        self.counters = counters
        self.rows: list[tuple] = []
        self.pos = 0
        self._block = _FIRST_BLOCK
        self.bad = False  # Gilbert-Elliott state; netem starts GOOD
        self.z: float | None = None  # AR(1) latent of the last packet (None: none yet)
        self.last_arrival = -math.inf

    def next_row(self) -> tuple:
        """(lost, u_range, delay1, dup, delay2, corrupt1, u_bit1, corrupt2, u_bit2)."""
        if self.pos == len(self.rows):
            self._refill()
        row = self.rows[self.pos]
        self.pos += 1
        return row

    def _refill(self) -> None:
        n, self._block = self._block, min(2 * self._block, _MAX_BLOCK)
        # a block of n rows is the same numbers as n draws of one row: chunking never matters
        U = self.rng.random((n, _NCOLS))
        cfg = self.cfg
        if cfg.gemodel is None:
            lost = (U[:, _C_LOSS] < cfg.loss).tolist()  # netem "loss random"
        else:
            lost = self._gilbert_elliott(U[:, _C_GE].tolist(), U[:, _C_LOSS].tolist())
        d1, d2 = self._delays(U[:, _C_JIT1], U[:, _C_JIT2])
        self.rows = list(
            zip(
                lost,
                U[:, _C_RANGE].tolist(),
                d1,
                (U[:, _C_DUP] < cfg.duplicate).tolist(),
                d2,
                (U[:, _C_COR1] < cfg.corrupt).tolist(),
                U[:, _C_BIT1].tolist(),
                (U[:, _C_COR2] < cfg.corrupt).tolist(),
                U[:, _C_BIT2].tolist(),
                strict=True,
            )
        )
        self.pos = 0

    def _gilbert_elliott(self, u_move: list[float], u_loss: list[float]) -> list[bool]:
        """netem's loss_gilb_ell: transition first, then loss in the state entered.

        (The kernel decides with the loss probability of the state *before* the move; the
        two chains differ by one step of their start and have the same stationary law.)
        """
        ge = self.cfg.gemodel
        assert ge is not None and ge.r is not None
        p, r, lb, lg = ge.p, ge.r, ge.one_minus_h, ge.one_minus_k
        bad = self.bad
        out = []
        for um, ul in zip(u_move, u_loss, strict=True):
            if bad:
                if um < r:  # bad -> good with probability r
                    bad = False
            elif um < p:  # good -> bad with probability p
                bad = True
            out.append(ul < (lb if bad else lg))  # loss 1-h in bad, 1-k in good
        self.bad = bad
        return out

    def _delays(self, u1: np.ndarray, u2: np.ndarray) -> tuple[list[float], list[float]]:
        """Delays (before departure is added) of a block's first copies and duplicates."""
        cfg = self.cfg
        n = u1.shape[0]
        if cfg.jitter == 0:
            same = [float(cfg.delay)] * n
            return same, same
        rho = cfg.delay_corr
        if rho == 0:
            d1, d2 = self._marginal_from_uniform(u1), self._marginal_from_uniform(u2)
        else:
            # Gaussian latent, AR(1) per link: z_k = rho z_{k-1} + sqrt(1 - rho^2) e_k,
            # z_1 = e_1 (stationary start). A duplicate is the next step from z_k without
            # moving the chain: z'_k = rho z_k + sqrt(1 - rho^2) e'_k.
            s = math.sqrt(1.0 - rho * rho)
            e1 = ndtri(np.maximum(u1, _TINY)).tolist()
            e2 = ndtri(np.maximum(u2, _TINY)).tolist()
            z1 = [0.0] * n
            z2 = [0.0] * n
            z = self.z
            for k in range(n):
                z = e1[k] if z is None else rho * z + s * e1[k]
                z1[k] = z
                z2[k] = rho * z + s * e2[k]
            self.z = z
            d1 = self._marginal_from_normal(np.asarray(z1))
            d2 = self._marginal_from_normal(np.asarray(z2))
        # a delay below zero is clipped to zero (arrival = departure)
        return np.maximum(d1, 0.0).tolist(), np.maximum(d2, 0.0).tolist()

    def _marginal_from_uniform(self, u: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        if cfg.distribution == "uniform":
            return cfg.delay + cfg.jitter * (2.0 * u - 1.0)  # [delay - jitter, delay + jitter)
        if cfg.distribution == "normal":
            return cfg.delay + cfg.jitter * ndtri(np.maximum(u, _TINY))
        alpha, xm = cfg.pareto_shape_scale
        return xm * (1.0 - u) ** (-1.0 / alpha)  # Pareto I inverse cdf, 1 - u in (0, 1]

    def _marginal_from_normal(self, z: np.ndarray) -> np.ndarray:
        """The same marginals as a function of a standard normal (Gaussian copula)."""
        cfg = self.cfg
        if cfg.distribution == "uniform":
            return cfg.delay + cfg.jitter * (2.0 * ndtr(z) - 1.0)
        if cfg.distribution == "normal":
            return cfg.delay + cfg.jitter * z
        alpha, xm = cfg.pareto_shape_scale
        return xm * ndtr(-z) ** (-1.0 / alpha)  # survival Phi(-z) stays > 0 in the far tail


class Netem:
    """Emulated network among ``n_agents`` agents (sans-IO: the caller owns time and sockets).

    ``net.send(t, i, data)`` returns the :class:`Delivery` list of one broadcast;
    ``net.counters[(i, j)]`` is the :class:`LinkCounters` of link i -> j (links appear when
    first offered a packet or reported late).

    ``seed`` is the root of the link streams: a :class:`numpy.random.SeedSequence` (an int n
    means ``SeedSequence(n)``). Link i -> j draws only from
    ``SeedSequence(seed.entropy, spawn_key=seed.spawn_key + (i, j))``, one stream per directed
    link, so a link's deliveries depend only on the seed and that link's own traffic. A caller
    with its own tree of streams passes the node reserved for the links (lmswarm:
    :func:`lmswarm.model.streams.link_seed`).
    """

    def __init__(self, cfg: NetemConfig, n_agents: int, seed: int | np.random.SeedSequence):
        if not isinstance(cfg, NetemConfig):
            raise TypeError(f"cfg must be a NetemConfig, not {type(cfg).__name__}")
        if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
            raise ValueError(f"n_agents must be an integer >= 1, not {n_agents!r}")
        for (i, j), _ in cfg.links:
            if max(i, j) >= n_agents:
                raise ConfigError(
                    f'netem.links."{i}-{j}" names agent {max(i, j)}, but the run has '
                    f"{n_agents} agents (0..{n_agents - 1})"
                )
        self.cfg = cfg
        self.n_agents = n_agents
        self.seed = (
            seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        )
        self.counters: dict[tuple[int, int], LinkCounters] = {}
        self._links: dict[tuple[int, int], _Link] = {}
        self._overrides = dict(cfg.links)
        self._others = [tuple(j for j in range(n_agents) if j != i) for i in range(n_agents)]
        self._last_t = [-math.inf] * n_agents
        self._queues: list[deque[float]] = [deque() for _ in range(n_agents)]
        self._range = cfg.range_model

    # -- public ----------------------------------------------------------------------------
    def send(
        self,
        t: float,
        sender: int,
        data: bytes,
        receivers: Sequence[int] | None = None,
        positions: np.ndarray | None = None,
    ) -> list[Delivery]:
        """Broadcast ``data`` from ``sender`` at time ``t`` (s) to ``receivers`` (default all
        others); ``positions``: (n_agents, 2) true x, y, required by a range model.

        Returns zero or more deliveries per receiver (loss: 0, duplicate: 2), sorted by
        arrival time (ties keep receiver order, first copy before duplicate). ``t`` must not
        decrease from one call to the next for the same sender.
        """
        t, sender, recv, data = self._checked(t, sender, data, receivers)
        if not recv:
            return []
        rm = self._range
        pos = None if rm is None else self._check_positions(positions)
        departure, dropped = self._depart(sender, t, len(data))

        out: list[Delivery] = []
        nbits = 8 * len(data)
        for j in recv:
            link = self._links.get((sender, j)) or self._new_link(sender, j)
            lost, u_range, d1, dup, d2, c1, b1, c2, b2 = link.next_row()
            c = link.counters
            c.sent += 1
            if dropped:
                c.queue_dropped += 1
                continue
            if pos is not None:
                assert rm is not None
                xi, yi = pos[sender]
                xj, yj = pos[j]
                dist = math.hypot(xj - xi, yj - yi)
                if dist >= rm.max_range:
                    c.out_of_range += 1
                    continue
                if dist > rm.loss_range:
                    # CORE's ramp, drawn independently of the link's own loss
                    p_range = (dist - rm.loss_range) / (rm.max_range - rm.loss_range)
                    lost = lost or u_range < p_range
            if lost:
                c.lost += 1
                continue
            out.append(_copy(link, c, sender, j, data, departure + d1, c1, b1, nbits))
            if dup:
                out.append(_copy(link, c, sender, j, data, departure + d2, c2, b2, nbits))
                c.duplicated += 1
        if len(out) > 1:
            out.sort(key=_by_arrival)  # stable
        return out

    def _checked(
        self, t: float, sender: int, data: bytes, receivers: Sequence[int] | None
    ) -> tuple[float, int, Sequence[int], bytes]:
        """The arguments of :meth:`send`, validated: (t, sender, receivers, data)."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be a finite time in seconds, not {t!r}")
        self._check_agent(sender, "sender")
        sender = int(sender)
        if receivers is None:
            recv: Sequence[int] = self._others[sender]
        else:
            recv = self._check_receivers(sender, receivers)
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"data must be bytes, not {type(data).__name__}")
        if t < self._last_t[sender]:
            raise ValueError(
                f"sender {sender}: t = {t} is earlier than its previous send at "
                f"{self._last_t[sender]} (time must not go backwards)"
            )
        self._last_t[sender] = t
        return t, sender, recv, bytes(data)

    def _depart(self, sender: int, t: float, nbytes: int) -> tuple[float, bool]:
        """(departure time, tail-dropped) of a broadcast at ``t``: one radio shared by all the
        sender's links (netem "rate ... overhead ... limit"); no cap departs at ``t``."""
        rate = self.cfg.rate_bps
        if rate <= 0:
            return t, False
        q = self._queues[sender]
        while q and q[0] <= t:  # transmissions finished by t have left the queue
            q.popleft()
        if len(q) >= self.cfg.limit:
            return t, True  # tail drop, as netem's "limit"
        send_time = (nbytes + self.cfg.overhead_bytes) * 8.0 / rate
        departure = (q[-1] if q else t) + send_time  # max(t, last_departure) + len/rate
        q.append(departure)
        return departure, False

    def mark_late(self, sender: int, receiver: int) -> None:
        """The driver reports that a delivery on sender -> receiver came after its deadline."""
        self._check_agent(sender, "sender")
        self._check_agent(receiver, "receiver")
        self._counters(int(sender), int(receiver)).late += 1

    def totals(self) -> dict[str, int]:
        """Every counter summed over all links."""
        tot = dict.fromkeys(COUNTER_NAMES, 0)
        for c in self.counters.values():
            for k in COUNTER_NAMES:
                tot[k] += getattr(c, k)
        return tot

    def link_config(self, sender: int, receiver: int) -> LinkConfig:
        """The configuration in force on sender -> receiver."""
        return self._overrides.get((sender, receiver), self.cfg.link)

    # -- private ---------------------------------------------------------------------------
    def _counters(self, i: int, j: int) -> LinkCounters:
        c = self.counters.get((i, j))
        if c is None:
            c = self.counters[(i, j)] = LinkCounters()
        return c

    def _new_link(self, i: int, j: int) -> _Link:
        ss = np.random.SeedSequence(self.seed.entropy, spawn_key=(*self.seed.spawn_key, i, j))
        rng = np.random.Generator(np.random.PCG64(ss))
        link = self._links[(i, j)] = _Link(self.link_config(i, j), rng, self._counters(i, j))
        return link

    def _check_agent(self, a: int, role: str) -> None:
        if (
            isinstance(a, bool)
            or not isinstance(a, (int, np.integer))
            or not (0 <= a < self.n_agents)
        ):
            raise ValueError(f"{role} must be an agent index in 0..{self.n_agents - 1}, not {a!r}")

    def _check_receivers(self, sender: int, receivers: Sequence[int]) -> tuple[int, ...]:
        for j in receivers:
            self._check_agent(j, "receiver")
        recv = tuple(int(j) for j in receivers)
        for j in recv:
            if j == sender:
                raise ValueError(f"receiver {j} is the sender: an agent has no link to itself")
        if len(set(recv)) != len(recv):
            raise ValueError(f"receivers list an agent twice: {list(recv)}")
        return recv

    def _check_positions(self, positions: np.ndarray | None) -> list[list[float]]:
        if positions is None:
            raise ValueError(
                "this netem config has a range model: send() needs positions, "
                f"an ({self.n_agents}, 2) array of true x, y"
            )
        P = np.asarray(positions, dtype=float)
        if P.shape != (self.n_agents, 2):
            raise ValueError(f"positions must have shape ({self.n_agents}, 2), not {P.shape}")
        return P.tolist()


def _copy(
    link: _Link,
    c: LinkCounters,
    sender: int,
    j: int,
    data: bytes,
    arrival: float,
    corrupt: bool,
    u_bit: float,
    nbits: int,
) -> Delivery:
    """One delivered copy: FIFO holds it behind the link's last arrival; maybe one bit flipped."""
    if link.cfg.fifo and arrival < link.last_arrival:
        arrival = link.last_arrival  # FIFO child queue: never overtake
    link.last_arrival = max(link.last_arrival, arrival)
    if corrupt and nbits:
        data = _flip(data, u_bit, nbits)
        c.corrupted += 1
    c.delivered += 1
    return Delivery(arrival, sender, j, data)


def _flip(data: bytes, u: float, nbits: int) -> bytes:
    """``data`` with bit floor(u * nbits) flipped (byte k // 8, bit k % 8, as netem)."""
    k = min(int(u * nbits), nbits - 1)
    b = bytearray(data)
    b[k >> 3] ^= 1 << (k & 7)
    return bytes(b)
