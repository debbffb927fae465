"""Sans-IO link emulation: Linux netem's vocabulary, for a simulator or a Zenoh relay.

No sockets, threads or clocks: time is a float argument in seconds, packets go in with it and
deliveries come out. Nothing here imports zenoh or agent code::

    from netem import Netem, load_netem
    net = Netem(load_netem("bursty"), n_agents=4, seed=np.random.SeedSequence(7))
    for d in net.send(t, sender, data, receivers=None, positions=None):   # list[Delivery]
        ...                          # d.t_arrival, d.sender, d.receiver, d.data
    net.counters[(0, 2)]             # LinkCounters of link 0 -> 2
    net.mark_late(0, 2); net.totals()

Semantics of one ``send(t, i, data, receivers, positions)``; positions is (n_agents, 2):

1. **Rate cap, per sender** (netem ``rate R overhead O limit N``; the radio is shared by all
   of i's links). ``rate_bps = 0``: no cap, departure = t. Otherwise send time
   s = (len(data) + overhead_bytes) * 8 / rate_bps and departure = max(t, last departure) + s;
   if ``limit`` or more of i's packets are still queued (departure > t), the whole broadcast
   is tail-dropped (``queue_dropped`` on every receiver link).
2. Per receiver j, on link i -> j, in this order: **range** (CORE's linear ramp, when
   ``range_model`` is set): no link at distance d >= max_range (``out_of_range``); loss
   probability (d - loss_range) / (max_range - loss_range) between, 0 below loss_range,
   drawn independently of and combined (either one loses it) with the link's own **loss**:
   Bernoulli ``loss`` or Gilbert-Elliott ``gemodel {p, r, one_minus_h, one_minus_k}``
   (netem ``loss gemodel p r 1-h 1-k``; defaults r = 1 - p, 1-h = 1, 1-k = 0; one state per
   directed link, starting GOOD; the transition is drawn first and the loss decided in the
   state entered). Stationary loss (p (1-h) + r (1-k)) / (p + r); mean bad run 1/r.
3. A packet not lost arrives once, plus a second copy with probability ``duplicate``.
   Each copy arrives at departure + max(0, delay_sample) and, with probability
   ``corrupt``, with one uniformly random bit of its ``data`` flipped (empty data is never
   corrupted). ``fifo = true`` makes arrival = max(arrival, last arrival on the link), so
   a link never reorders; otherwise reordering is only what jitter makes.
4. Delay samples, per copy: ``jitter = 0`` gives exactly ``delay``. Else
   ``uniform``: in [delay - jitter, delay + jitter) (netem's default);
   ``normal``: delay + jitter * N(0, 1) (netem's normal table, without the table);
   ``pareto``: a Pareto I with mean ``delay`` and standard deviation ``jitter``: shape
   alpha = 1 + sqrt(1 + (delay/jitter)^2) > 2, scale x_m = delay (alpha - 1)/alpha, sample
   x_m (1 - u)^(-1/alpha); support [x_m, inf), so never clipped. Negative uniform or normal
   samples are clipped to 0 (which raises the mean when jitter is comparable to delay).
   ``delay_corr = rho`` makes the jitter an AR(1) process per link with the marginal
   unchanged: a latent z_k = rho z_{k-1} + sqrt(1 - rho^2) e_k, e_k ~ N(0, 1), z_1 = e_1,
   mapped through the marginal's quantile function at Phi(z_k) (a Gaussian copula; for
   ``normal`` that is delay + jitter z_k, lag-1 correlation exactly rho; for ``uniform`` the
   lag-1 correlation is (6/pi) asin(rho/2), e.g. 0.786 at rho = 0.8; for ``pareto`` less).
   A duplicate's latent is one step on from its original's, rho z_k + sqrt(1 - rho^2) e'_k,
   without moving the chain.

``perfect`` (the default ``NetemConfig()``) returns exactly one delivery per receiver, at
exactly t, with the data unchanged and in receiver order.

**Randomness.** ``seed`` (a ``numpy.random.SeedSequence``, or an int for one) is the root of
the link streams: link i -> j draws only from ``SeedSequence(seed.entropy,
spawn_key=seed.spawn_key + (i, j))``, and every packet offered to it consumes exactly one row
of ten uniforms, whatever its fate (even a queue drop or out of range; the Gilbert-Elliott and
AR(1) chains step once per offered packet). So a link's outcomes depend only on the seed
and the number of packets offered to it before: not on other links or senders,
nor on the order the caller interleaves senders; and changing a loss rate does not shift
the delays drawn (common random numbers across configs). Sender-level decisions (the rate
queue) are deterministic and draw nothing.

**Where we differ from Linux netem** (kernel ``sch_netem.c`` read for this):

- Correlation: netem's ``delay ... corr`` mixes each uniform with the previous one, which
  distorts the marginal; we use the AR(1) Gaussian copula above. There is no loss,
  duplicate or corrupt correlation: use ``gemodel`` for bursty loss.
- Gilbert-Elliott order: the kernel's ``loss_gilb_ell`` moves the state and then decides
  loss with the loss probability of the state it was in *before* the move; we decide in the
  state entered (so with p = 1 the very first packet is lost). Same stationary loss and
  burst lengths; the chains differ by one step at the start.
- Duplicate and loss: netem draws duplicate first and a loss removes one of the two copies,
  so a duplicated-and-lost packet still arrives once; here a lost packet arrives 0 times and
  only a packet not lost can be duplicated (P(0) = loss, P(2) = (1 - loss) duplicate).
  netem corrupts only the original; we corrupt each copy independently.
- Rate: netem adds the delay before the rate queue (depart = max(now + delay,
  last_depart) + send_time); we model a radio: the queue serializes first and delay/jitter
  are added after departure. ``limit`` counts only the sender's packets still waiting for or
  in transmission, not those in flight, and applies per sender to a whole broadcast. A
  duplicate takes no airtime (it is a channel artefact). No ``cell_size``, no negative
  overhead.
- No ``reorder P gap N``, no ``slot``, no ECN marking, no ``paretonormal``; the range model
  is not netem's (it is CORE's).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from netem.config import (
    DISTRIBUTIONS,
    PRESETS,
    GEModel,
    LinkConfig,
    NetemConfig,
    RangeModel,
    load_netem,
)
from netem.validation import ConfigError

if TYPE_CHECKING:
    from netem.link import COUNTER_NAMES, Delivery, LinkCounters, Netem

# the link model (numpy, scipy.special) is imported on first use: reading or checking a
# configuration (a command line's --help, a scenario's validation) needs neither
_LINK = ("COUNTER_NAMES", "Delivery", "LinkCounters", "Netem")


def __getattr__(name: str) -> Any:
    if name in _LINK:
        from netem import link

        return getattr(link, name)
    raise AttributeError(f"module 'netem' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LINK))


__all__ = [
    "COUNTER_NAMES",
    "DISTRIBUTIONS",
    "PRESETS",
    "ConfigError",
    "Delivery",
    "GEModel",
    "LinkConfig",
    "LinkCounters",
    "Netem",
    "NetemConfig",
    "RangeModel",
    "load_netem",
]
