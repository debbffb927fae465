"""Tests of the sans-IO link emulator: statistics against netem's models, determinism, TOML.

Statistical tests use fixed seeds and state their tolerance next to the standard error it is
derived from (tolerances are >= 4 standard errors, so a correct model fails with probability
well below 1e-4 per check; with fixed seeds the outcome is deterministic anyway).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from netem import (
    PRESETS,
    ConfigError,
    Delivery,
    GEModel,
    LinkConfig,
    Netem,
    NetemConfig,
    RangeModel,
    load_netem,
)


def one_link(link: LinkConfig, n: int, seed: int = 1, **cfg) -> list[list[Delivery]]:
    """n packets on link 0 -> 1, one per second (no queueing): the deliveries of each."""
    net = Netem(NetemConfig(link=link, **cfg), 2, seed)
    return [net.send(float(k), 0, b"payload!", [1]) for k in range(n)]


def delays(link: LinkConfig, n: int, seed: int = 1) -> np.ndarray:
    """Delay of the single copy of each of n packets (no loss, no duplicates configured)."""
    out = one_link(link, n, seed)
    assert all(len(d) == 1 for d in out)
    return np.array([d[0].t_arrival - k for k, d in enumerate(out)])


def runs_of(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive True in a boolean array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(m))
    return edges[1::2] - edges[0::2]


# -- loss ------------------------------------------------------------------------------------
def test_gilbert_elliott_bursty_preset_stationary_loss_and_burst_length():
    ge = PRESETS["bursty"].link.gemodel
    assert ge is not None
    # p/(p+r) with 1-h = 1, 1-k = 0: the general formula reduces to it
    assert ge.stationary_loss == pytest.approx(ge.p / (ge.p + ge.r)) == pytest.approx(0.10)
    assert ge.mean_bad_run == pytest.approx(4.0)
    n = 100_000
    lost = np.array([not d for d in one_link(PRESETS["bursty"].link, n, seed=3)])
    # loss: SE = sqrt(L(1-L)/n * (1+lam)/(1-lam)), lam = 1-p-r = 0.722 -> 0.0024; tol 0.01
    assert lost.mean() == pytest.approx(0.10, abs=0.01)
    # ~2500 bursts, geometric with sd sqrt(1-r)/r = 3.5: SE of the mean 0.07; tol 0.3
    runs = runs_of(lost)
    assert runs.mean() == pytest.approx(4.0, abs=0.3)
    # bursts are geometric: P(run = 1) = r
    assert np.mean(runs == 1) == pytest.approx(0.25, abs=0.04)


def test_gilbert_elliott_general_formula_with_partial_losses():
    ge = GEModel(p=0.05, r=0.3, one_minus_h=0.8, one_minus_k=0.02)
    expect = (0.05 * 0.8 + 0.3 * 0.02) / (0.05 + 0.3)  # 0.1314
    assert ge.stationary_loss == pytest.approx(expect)
    lost = np.array([not d for d in one_link(LinkConfig(gemodel=ge), 60_000, seed=4)])
    # SE ~ 0.003 with the chain's correlation; tol 0.012
    assert lost.mean() == pytest.approx(expect, abs=0.012)


def test_gilbert_elliott_defaults_and_transition_before_loss():
    assert GEModel(p=0.2).r == pytest.approx(0.8)  # netem: r defaults to 1 - p
    g = GEModel(p=0.2)
    assert (g.one_minus_h, g.one_minus_k) == (1.0, 0.0)
    # p = 1, r = 0: the first move enters BAD and loss is decided there: every packet lost
    out = one_link(LinkConfig(gemodel=GEModel(p=1.0, r=0.0)), 20)
    assert all(d == [] for d in out)


def test_bernoulli_loss_rates_of_the_lossy_presets():
    n = 30_000
    for name, rate in (("lossy-10", 0.1), ("lossy-30", 0.3), ("lossy-50", 0.5)):
        lost = np.array([not d for d in one_link(PRESETS[name].link, n, seed=5)])
        # SE <= sqrt(0.25/n) = 0.0029; tol 0.012
        assert lost.mean() == pytest.approx(rate, abs=0.012), name
        # independent: mean run length 1/(1 - rate), SE a few %
        assert runs_of(lost).mean() == pytest.approx(1 / (1 - rate), rel=0.06), name


# -- delay -----------------------------------------------------------------------------------
def test_uniform_delay_bounds_and_mean():
    d = delays(LinkConfig(delay=0.05, jitter=0.02), 50_000)
    assert d.min() >= 0.03 and d.max() < 0.07
    # sd = 0.02/sqrt(3) = 0.0115, SE of the mean 5e-5; tol 3e-4
    assert d.mean() == pytest.approx(0.05, abs=3e-4)
    assert d.std() == pytest.approx(0.02 / math.sqrt(3), rel=0.02)


def test_normal_delay_mean_and_sd():
    d = delays(LinkConfig(delay=0.1, jitter=0.01, distribution="normal"), 50_000)
    # SE of the mean 4.5e-5 (tol 2e-4); of the sd 0.3 % (tol 2 %)
    assert d.mean() == pytest.approx(0.1, abs=2e-4)
    assert d.std() == pytest.approx(0.01, rel=0.02)


def test_normal_delay_is_clipped_at_zero():
    d = delays(LinkConfig(delay=0.01, jitter=0.02, distribution="normal"), 5_000)
    assert d.min() == 0.0 and np.mean(d == 0) == pytest.approx(0.31, abs=0.03)  # Phi(-0.5)


def test_pareto_delay_mean_sd_and_support():
    link = LinkConfig(delay=0.05, jitter=0.01, distribution="pareto")
    alpha, xm = link.pareto_shape_scale
    assert alpha == pytest.approx(1 + math.sqrt(26))
    d = delays(link, 50_000)
    assert d.min() >= xm
    # shape 6.1: finite 4th moment; SE of the mean 4.5e-5 (tol 3e-4), of the sd ~1 % (tol 5 %)
    assert d.mean() == pytest.approx(0.05, abs=3e-4)
    assert d.std() == pytest.approx(0.01, rel=0.05)


def lag1(x: np.ndarray) -> float:
    return float(np.corrcoef(x[:-1], x[1:])[0, 1])


def test_ar1_delay_correlation_keeps_the_marginal():
    rho = 0.8
    d = delays(LinkConfig(delay=0.1, jitter=0.01, distribution="normal", delay_corr=rho), 50_000)
    # SE of the lag-1 acf sqrt((1-rho^2)/n) = 0.003; tol 0.02
    assert lag1(d) == pytest.approx(rho, abs=0.02)
    # sd: effective n = n (1-rho^2)/(1+rho^2) ~ 11k, SE 0.7 %; tol 3 %
    assert d.std() == pytest.approx(0.01, rel=0.03)
    # mean: SE = sd sqrt((1+rho)/(1-rho)/n) = 1.3e-4; tol 6e-4
    assert d.mean() == pytest.approx(0.1, abs=6e-4)
    # uncorrelated by default: SE 1/sqrt(n) = 0.007; tol 0.03
    d0 = delays(LinkConfig(delay=0.1, jitter=0.01, distribution="normal"), 20_000)
    assert abs(lag1(d0)) < 0.03


def test_ar1_uniform_copula_stays_uniform():
    rho = 0.8
    d = delays(LinkConfig(delay=0.05, jitter=0.02, delay_corr=rho), 50_000)
    assert d.min() >= 0.03 and d.max() < 0.07
    assert d.std() == pytest.approx(0.02 / math.sqrt(3), rel=0.03)
    # Pearson correlation of Phi(z) for a Gaussian pair with correlation rho
    assert lag1(d) == pytest.approx(6 / math.pi * math.asin(rho / 2), abs=0.02)
    # the marginal is uniform: each tenth of [0.03, 0.07) holds ~10 % (SE ~0.3 %, tol 1.5 %)
    hist, _ = np.histogram(d, bins=10, range=(0.03, 0.07))
    assert np.all(np.abs(hist / d.size - 0.1) < 0.015)


def test_ar1_pareto_copula_keeps_the_mean():
    link = LinkConfig(delay=0.05, jitter=0.01, distribution="pareto", delay_corr=0.5)
    d = delays(link, 30_000)
    assert d.min() >= link.pareto_shape_scale[1]
    assert d.mean() == pytest.approx(0.05, abs=5e-4)
    assert 0.2 < lag1(d) < 0.5


# -- rate cap --------------------------------------------------------------------------------
def test_rate_cap_departure_spacing_equals_send_time():
    cfg = NetemConfig(rate_bps=8_000.0, overhead_bytes=28, limit=10_000)
    net = Netem(cfg, 3, seed=1)
    send_time = (72 + 28) * 8 / 8_000.0  # 0.1 s
    arr = [net.send(0.0, 0, bytes(72), [1])[0].t_arrival for _ in range(50)]
    np.testing.assert_allclose(np.diff(arr), send_time, rtol=1e-9)
    assert arr[0] == pytest.approx(send_time)


def test_rate_cap_throughput_of_a_saturating_sender():
    rate, size, overhead = 20_000.0, 72, 28
    cfg = NetemConfig(rate_bps=rate, overhead_bytes=overhead, limit=4)
    net = Netem(cfg, 4, seed=2)
    deliveries = []
    for k in range(5_000):  # offered every 20 ms: twice what 40 ms per packet allows
        deliveries += net.send(0.02 * k, 0, bytes(size))
    last = max(d.t_arrival for d in deliveries)
    per_receiver = len(deliveries) / 3
    throughput = per_receiver * (size + overhead) * 8 / last
    assert throughput == pytest.approx(rate, rel=0.01)
    tot = net.totals()
    assert tot["queue_dropped"] > 0.4 * tot["sent"]
    # a broadcast is dropped whole: every receiver link counts it
    assert len({net.counters[(0, j)].queue_dropped for j in (1, 2, 3)}) == 1


def test_rate_cap_tail_drops_beyond_limit_and_recovers():
    cfg = NetemConfig(rate_bps=8_000.0, overhead_bytes=0, limit=4)
    net = Netem(cfg, 4, seed=1)
    out = [net.send(0.0, 0, bytes(100)) for _ in range(10)]  # 0.1 s each
    assert [len(o) for o in out] == [3] * 4 + [0] * 6
    for j in (1, 2, 3):
        c = net.counters[(0, j)]
        assert (c.sent, c.delivered, c.queue_dropped) == (10, 4, 6)
    # at t = 0.15 one transmission is done, one is in the air: 3 queued, one more fits
    assert len(net.send(0.15, 0, bytes(100))) == 3
    assert net.send(0.15, 0, bytes(100)) == []
    # another sender's radio is independent
    assert len(net.send(0.15, 1, bytes(100))) == 3


# -- ordering --------------------------------------------------------------------------------
def test_fifo_never_reorders_even_with_huge_jitter():
    link = LinkConfig(delay=0.05, jitter=1.0, distribution="normal", fifo=True, duplicate=0.2)
    net = Netem(NetemConfig(link=link), 2, seed=9)
    arr = [d.t_arrival for k in range(3_000) for d in net.send(0.001 * k, 0, b"x", [1])]
    assert np.all(np.diff(arr) >= 0)
    link = LinkConfig(delay=0.05, jitter=1.0, distribution="normal")
    net = Netem(NetemConfig(link=link), 2, seed=9)
    arr = [d.t_arrival for k in range(3_000) for d in net.send(0.001 * k, 0, b"x", [1])]
    assert np.mean(np.diff(arr) < 0) > 0.3


def test_deliveries_are_sorted_by_arrival():
    net = Netem(load_netem("delayed"), 6, seed=3)
    for k in range(200):
        out = net.send(0.01 * k, k % 6, b"x")
        assert [d.t_arrival for d in out] == sorted(d.t_arrival for d in out)


# -- duplicate and corrupt -------------------------------------------------------------------
def test_duplicate_and_corrupt_rates_and_single_bit_flips():
    link = LinkConfig(duplicate=0.2, corrupt=0.1, loss=0.1, delay=0.01, jitter=0.005)
    net = Netem(NetemConfig(link=link), 2, seed=11)
    data = bytes(range(32))
    n, flipped, lens = 30_000, 0, []
    for k in range(n):
        out = net.send(float(k), 0, data, [1])
        lens.append(len(out))
        for d in out:
            if d.data != data:
                x = int.from_bytes(d.data, "big") ^ int.from_bytes(data, "big")
                assert x.bit_count() == 1 and len(d.data) == len(data)
                flipped += 1
    c = net.counters[(0, 1)]
    assert flipped == c.corrupted
    lens = np.array(lens)
    # P(0) = 0.1, P(2) = 0.9 * 0.2 = 0.18; SE <= 0.0023, tol 0.01
    assert np.mean(lens == 0) == pytest.approx(0.1, abs=0.01)
    assert np.mean(lens == 2) == pytest.approx(0.18, abs=0.01)
    assert c.corrupted / c.delivered == pytest.approx(0.1, abs=0.008)
    assert c.sent == c.queue_dropped + c.out_of_range + c.lost + c.delivered - c.duplicated


def test_corrupted_bit_position_is_uniform():
    net = Netem(NetemConfig(link=LinkConfig(corrupt=1.0)), 2, seed=12)
    data = bytes(4)
    pos = [
        int.from_bytes(net.send(0.0, 0, data, [1])[0].data, "little").bit_length() - 1
        for _ in range(6_400)
    ]
    counts = np.bincount(pos, minlength=32)
    assert counts.size == 32 and np.all(np.abs(counts - 200) < 70)  # sd 14
    assert net.send(0.0, 0, b"", [1])[0].data == b""  # nothing to corrupt


# -- range model -----------------------------------------------------------------------------
def test_range_model_cutoff_and_linear_ramp():
    rm = RangeModel(loss_range=100.0, max_range=200.0)
    cfg = NetemConfig(range_model=rm)
    dist = [0.0, 50.0, 150.0, 190.0, 200.0, 250.0]  # agent 0 at the origin
    P = np.array([[d, 0.0] for d in dist])
    net = Netem(cfg, len(dist), seed=13)
    n = 20_000
    for k in range(n):
        net.send(float(k), 0, b"x", positions=P)
    got = {j: net.counters[(0, j)] for j in range(1, 6)}
    assert got[1].lost == 0 and got[1].delivered == n
    # SE <= 0.0035; tol 0.015
    assert got[2].lost / n == pytest.approx(0.5, abs=0.015)
    assert got[3].lost / n == pytest.approx(0.9, abs=0.015)
    for j in (4, 5):  # d >= max_range: no link at all
        assert (got[j].out_of_range, got[j].delivered, got[j].lost) == (n, 0, 0)
    assert [rm.loss(d) for d in (0, 100, 150, 200, 300)] == [0, 0, 0.5, 1, 1]


def test_range_loss_combines_with_link_loss():
    cfg = NetemConfig(link=LinkConfig(loss=0.2), range_model=RangeModel(0.0, 100.0))
    P = np.array([[0.0, 0.0], [50.0, 0.0]])
    net = Netem(cfg, 2, seed=14)
    lost = [not net.send(float(k), 0, b"x", positions=P) for k in range(20_000)]
    assert np.mean(lost) == pytest.approx(1 - 0.8 * 0.5, abs=0.015)


def test_range_model_needs_positions():
    net = Netem(NetemConfig(range_model=RangeModel(10.0, 20.0)), 3, seed=1)
    with pytest.raises(ValueError, match="positions"):
        net.send(0.0, 0, b"x")
    with pytest.raises(ValueError, match="shape"):
        net.send(0.0, 0, b"x", positions=np.zeros((2, 2)))


# -- determinism -----------------------------------------------------------------------------
MIXED = NetemConfig(
    link=LinkConfig(
        gemodel=GEModel(p=0.05, r=0.3),
        delay=0.02,
        jitter=0.01,
        distribution="pareto",
        delay_corr=0.5,
        duplicate=0.1,
        corrupt=0.05,
    ),
    links={(0, 2): LinkConfig(loss=0.5, delay=0.1, jitter=0.05, fifo=True)},
    range_model=RangeModel(150.0, 400.0),
    rate_bps=50_000.0,
    overhead_bytes=28,
    limit=3,
)
POS = np.array([[0.0, 0.0], [100.0, 50.0], [-200.0, 100.0], [300.0, 200.0]])


def traffic(seed: int, run: int = 0, order: str = "interleaved") -> list[Delivery]:
    net = Netem(MIXED, 4, np.random.SeedSequence(seed, spawn_key=(run,)))
    plan = [(0.01 * k, k % 4) for k in range(400)]
    if order == "by_sender":
        plan.sort(key=lambda ts: ts[1])
    out = []
    for t, i in plan:
        out += net.send(t, i, bytes([i, int(100 * t) % 256]) * 10, positions=POS)
    return out


def test_same_seed_same_deliveries_different_seed_or_run_different():
    a, b = traffic(7), traffic(7)
    assert a == b and len(a) > 100
    assert traffic(8) != a
    assert traffic(7, run=1) != a


def test_outcomes_do_not_depend_on_how_senders_are_interleaved():
    def per_link(ds):
        return sorted(ds, key=lambda d: (d.sender, d.receiver, d.t_arrival, d.data))

    assert per_link(traffic(7)) == per_link(traffic(7, order="by_sender"))


def test_block_size_of_the_pre_drawn_rows_never_matters(monkeypatch):
    import netem.link

    a = traffic(7)
    monkeypatch.setattr(netem.link, "_FIRST_BLOCK", 1)
    monkeypatch.setattr(netem.link, "_MAX_BLOCK", 3)
    assert traffic(7) == a


def test_numpy_indices_are_accepted_and_normalized():
    net = Netem(NetemConfig(), 3, seed=1)
    out = net.send(0.0, np.int64(1), b"x", receivers=np.array([0, 2]))
    assert [(type(d.sender), type(d.receiver)) for d in out] == [(int, int)] * 2
    with pytest.raises(ValueError, match="receiver"):
        net.send(0.0, 1, b"x", receivers=[0.5])


def test_loss_rate_change_does_not_shift_delays():
    # common random numbers: each packet consumes one fixed row, lost or not
    d_lo = one_link(LinkConfig(loss=0.1, delay=0.05, jitter=0.02), 2_000, seed=5)
    d_hi = one_link(LinkConfig(loss=0.5, delay=0.05, jitter=0.02), 2_000, seed=5)
    for a, b in zip(d_lo, d_hi, strict=True):
        if a and b:
            assert a == b


# -- perfect ---------------------------------------------------------------------------------
def test_perfect_is_exactly_perfect_communication():
    net = Netem(load_netem("perfect"), 5, seed=1)
    rng = np.random.default_rng(0)
    for k in range(300):
        t = float(k) * 0.37 + 1e-3
        i = k % 5
        data = rng.bytes(int(rng.integers(0, 64)))
        out = net.send(t, i, data)
        assert out == [Delivery(t, i, j, data) for j in range(5) if j != i]
        assert all(d.t_arrival == t for d in out)
        assert net.send(t, i, data, receivers=[4 - i if i != 2 else 0]) == [
            Delivery(t, i, 4 - i if i != 2 else 0, data)
        ]
    tot = net.totals()
    assert tot["sent"] == tot["delivered"] == 300 * 4 + 300
    assert tot["lost"] == tot["duplicated"] == tot["corrupted"] == tot["queue_dropped"] == 0


def test_counters_mark_late_and_totals():
    net = Netem(load_netem("lossy-30"), 3, seed=1)
    for k in range(100):
        net.send(float(k), 0, b"x")
    net.mark_late(0, 1)
    net.mark_late(0, 1)
    net.mark_late(2, 1)  # a link that carried nothing yet
    assert net.counters[(0, 1)].late == 2 and net.counters[(2, 1)].late == 1
    tot = net.totals()
    assert tot["late"] == 3 and tot["sent"] == 200
    assert tot["sent"] == tot["lost"] + tot["delivered"]


def test_send_rejects_misuse():
    net = Netem(NetemConfig(), 3, seed=1)
    net.send(1.0, 0, b"x")
    with pytest.raises(ValueError, match="backwards"):
        net.send(0.5, 0, b"x")
    net.send(0.5, 1, b"x")  # other senders keep their own time
    with pytest.raises(ValueError, match="itself"):
        net.send(2.0, 0, b"x", [0])
    with pytest.raises(ValueError, match="receiver"):
        net.send(2.0, 0, b"x", [3])
    with pytest.raises(ValueError, match="twice"):
        net.send(2.0, 0, b"x", [1, 1])
    with pytest.raises(ValueError, match="sender"):
        net.send(2.0, 5, b"x")
    with pytest.raises(TypeError, match="bytes"):
        net.send(2.0, 0, 5)  # type: ignore[arg-type]  # bytes(5) would be five zero bytes
    with pytest.raises(ConfigError, match=re.escape('links."0-4"')):
        Netem(NetemConfig(links={(0, 4): LinkConfig()}), 3, seed=1)


# -- configuration and TOML ------------------------------------------------------------------
def write(tmp_path: Path, text: str, name: str = "n.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_toml_round_trip_of_a_full_config_and_of_every_preset(tmp_path):
    p = write(tmp_path, MIXED.to_toml())
    assert load_netem(p) == MIXED
    assert load_netem(str(p)) == MIXED
    for name, cfg in PRESETS.items():
        assert load_netem(write(tmp_path, cfg.to_toml(), f"{name}.toml")) == cfg, name


def test_toml_hand_written_with_overrides(tmp_path):
    p = write(
        tmp_path,
        """
[netem]
rate_bps = 20000
limit = 4

[netem.link]
delay = 0.02
[netem.link.gemodel]
p = 0.1

[netem.links."0-2"]
loss = 0.5

[netem.links."2-0"]
jitter = 0.01
""",
    )
    cfg = load_netem(p)
    assert cfg.rate_bps == 20000.0 and cfg.limit == 4 and cfg.overhead_bytes == 0
    assert cfg.link.gemodel == GEModel(p=0.1, r=0.9)
    a, b = cfg.link_for(0, 2), cfg.link_for(2, 0)
    assert (a.loss, a.gemodel, a.delay) == (0.5, None, 0.02)  # loss replaces the gemodel
    assert (b.gemodel, b.jitter, b.delay) == (cfg.link.gemodel, 0.01, 0.02)
    assert cfg.link_for(1, 0) == cfg.link
    # the same keys at the top level of a file of its own
    q = write(tmp_path, "rate_bps = 20000\nlimit = 4\n[link]\ndelay = 0.02\n", "top.toml")
    assert load_netem(q) == NetemConfig(rate_bps=20000.0, limit=4, link=LinkConfig(delay=0.02))


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[netem.link]\nfoo = 1\n", "netem.link.foo"),
        ("[netem]\nrate = 1\n", "netem.rate"),
        ("[netem.link.gemodel]\nq = 0.1\n", "netem.link.gemodel.q"),
        ('[netem.links."0-2"]\nbar = 1\n', 'netem.links."0-2".bar'),
        ("[netem.range_model]\nloss_range = 1\nmax_range = 2\nmin = 0\n", "netem.range_model.min"),
    ],
)
def test_toml_unknown_key_is_named(tmp_path, text, key):
    with pytest.raises(ConfigError, match=re.escape(f"unknown key {key};")):
        load_netem(write(tmp_path, text))


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[netem.link]\nloss = 1.5\n", "netem.link.loss"),
        ("[netem.link]\ndistribution = 'cauchy'\n", "netem.link.distribution"),
        ("[netem.link]\nfifo = 1\n", "netem.link.fifo"),
        ("[netem.link]\ndelay_corr = 1.0\n", "netem.link.delay_corr"),
        ("[netem.link.gemodel]\np = 2.0\n", "netem.link.gemodel.p"),
        ('[netem.links."0-2".gemodel]\nr = -1\n', 'netem.links."0-2".gemodel.r'),
        ('[netem.links."0-0"]\nloss = 0.1\n', 'netem.links."0-0"'),
        ('[netem.links."a-b"]\nloss = 0.1\n', 'netem.links."a-b"'),
        ("[netem]\nlimit = 0\n", "netem.limit"),
        ("[netem]\nlimit = 2.5\n", "netem.limit"),
        ("[netem]\nrate_bps = -1\n", "netem.rate_bps"),
        ("[netem.range_model]\nmax_range = 10\n", "netem.range_model.loss_range"),
        ("[netem.range_model]\nloss_range = 20\nmax_range = 10\n", "netem.range_model"),
        ("[netem.link]\nloss = 0.1\n[netem.link.gemodel]\np = 0.1\n", "netem.link.loss"),
        ("[netem.link]\ndistribution = 'pareto'\njitter = 0.1\n", "netem.link.delay"),
    ],
)
def test_toml_bad_value_is_named(tmp_path, text, key):
    with pytest.raises(ConfigError) as e:
        load_netem(write(tmp_path, text))
    assert key in str(e.value)


def test_bad_file_and_bad_preset_name(tmp_path):
    with pytest.raises(ConfigError, match=r"valid presets: perfect, lossy-10.*congested"):
        load_netem("lossy-20")
    with pytest.raises(ConfigError, match="cannot read"):
        load_netem(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_netem(write(tmp_path, "[netem\n"))
    with pytest.raises(ConfigError, match=r"unknown section \[scenario\]"):
        load_netem(write(tmp_path, "[netem]\nlimit = 3\n[scenario]\nagents = 2\n"))


def test_presets_are_what_their_names_say():
    assert PRESETS["perfect"] == NetemConfig()
    assert [PRESETS[f"lossy-{k}"].link.loss for k in (10, 30, 50)] == [0.1, 0.3, 0.5]
    d = PRESETS["delayed"].link
    assert (d.delay, d.jitter, d.distribution) == (0.020, 0.010, "normal")
    c = PRESETS["congested"]
    assert (c.rate_bps, c.overhead_bytes, c.limit) == (20_000.0, 28, 4)
    assert isinstance(load_netem(c), NetemConfig) and load_netem(c) is c
    with pytest.raises(TypeError):
        PRESETS["mine"] = NetemConfig()  # type: ignore[index]


def test_config_validation_in_python():
    with pytest.raises(ConfigError, match="loss must be in"):
        LinkConfig(loss=-0.1)
    with pytest.raises(ConfigError, match="itself"):
        NetemConfig(links={(1, 1): LinkConfig()})
    cfg = NetemConfig(links={(1, 0): LinkConfig(loss=0.1), (0, 1): LinkConfig(loss=0.2)})
    assert [k for k, _ in cfg.links] == [(0, 1), (1, 0)]
    assert hash(cfg) == hash(NetemConfig(links=dict(cfg.links)))


def test_netem_is_standalone():
    """netem imports no lmswarm module (lmswarm adapts to netem, never the other way)."""
    code = "import sys, netem; print(sorted(m for m in sys.modules if m.startswith('lmswarm')))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_link_streams_spawn_from_the_given_seed_sequence():
    """Link i -> j draws from the seed's node extended by (i, j): lmswarm's link_seed(s, r) is
    the node (r, LINK) of the run's tree, and an int seed n is SeedSequence(n)."""
    from lmswarm.model.streams import LINK, link_seed

    cfg = NetemConfig(link=LinkConfig(loss=0.5, delay=0.1, jitter=0.05))

    def run(seed):
        net = Netem(cfg, 3, seed)
        return [(d.t_arrival, d.receiver) for k in range(50) for d in net.send(k, k % 3, b"x")]

    assert run(link_seed(5, 2)) == run(np.random.SeedSequence(5, spawn_key=(2, LINK)))
    assert run(7) == run(np.random.SeedSequence(7))
    assert run(link_seed(5, 2)) != run(link_seed(5, 3))
