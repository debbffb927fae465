"""Mutual-information estimators: closed forms, agreement, and ranking power."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.special import xlogy

from lmswarm import _jit
from lmswarm.config import Scenario
from lmswarm.estimation.filter import ParticleFilter
from lmswarm.model.dynamics import all_sequences, rollout
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.information import exact_information, rb_information
from lmswarm.sim.simulator import simulate

SC = Scenario().replace(filter={"particles": 200})
SK = SeekerModel(SC.seeker, SC.quantizer, SC.prior)
NONE = np.empty((0, 3))


def _belief(seed: int, steps: int = 5, sc: Scenario = SC, model: SeekerModel = SK):
    """A partly informed belief and the agent's state, from a few seeded measurements."""
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(model, sc.filter, sc.prior, sc.dynamics.area, rng)
    r = np.array([300.0, 300.0, 22.3])
    s = np.array([rng.uniform(-200, 600), rng.uniform(-200, 600), rng.uniform(-3, 3), 200.0])
    for _ in range(steps):
        s = rollout(s, np.array([[rng.integers(3)]]), sc.dynamics)[0, 0]
        pf.update(s[None, :3], [model.quantize(model.sample(rng, s[:3], r), s[2])])
    return pf.X, pf.W, s


def test_exact_single_symbol_is_entropy_difference():
    X, W, s = _belief(0)
    pose = s[None, None, :3]
    P = SK.outcome_probs(X, s[None, :3])[0]  # (N, O)
    pz = W @ P
    expect = -xlogy(pz, pz).sum() + np.sum(W * xlogy(P, P).sum(-1))
    got = exact_information(SK, X, W, NONE, pose)[0]
    assert got == pytest.approx(expect, abs=1e-10)
    assert got > 0


def test_information_is_zero_for_a_known_emitter():
    X = np.repeat([[300.0, 300.0, 22.3]], 50, axis=0)
    W = np.full(50, 1 / 50)
    A = all_sequences(2)
    S = rollout(np.array([0.0, 0.0, 0.8, 200.0]), A, SC.dynamics)[:, :, :3]
    np.testing.assert_allclose(exact_information(SK, X, W, NONE, S), 0.0, atol=1e-9)
    np.testing.assert_allclose(
        rb_information(SK, X, W, NONE, A, S, 8, np.random.default_rng(0)), 0.0, atol=1e-5
    )


def test_exact_is_subadditive_and_conditioning_reduces_it():
    """Given r the symbols are independent, so I(R; Z1, Z2) <= I(R; Z1) + I(R; Z2) and
    I(R; Z2 | Z1) <= I(R; Z2)."""
    X, W, s = _belief(1)
    S = rollout(s, np.array([[2, 2]]), SC.dynamics)[0, :, :3]
    i1 = exact_information(SK, X, W, NONE, S[None, :1])[0]
    i2 = exact_information(SK, X, W, NONE, S[None, 1:])[0]
    i12 = exact_information(SK, X, W, NONE, S[None])[0]
    i2g1 = exact_information(SK, X, W, S[:1], S[None, 1:])[0]
    assert i12 <= i1 + i2 + 1e-12
    assert i2g1 == pytest.approx(i12 - i1, abs=1e-12)
    assert i2g1 <= i2 + 1e-12


@pytest.mark.parametrize("seed", [2, 3])
def test_rb_agrees_with_exact(seed):
    """Mean of 20 RB estimates (64 samples) within 4 standard errors (+0.002) of exact, for
    every one of the 9 two-step plans, and for one-step plans conditioned on an earlier
    agent's planned pose."""
    X, W, s = _belief(seed)
    other = rollout(s + [60.0, -40.0, 0.5, 0.0], np.array([[0]]), SC.dynamics)[0, :, :3]
    for T, fixed in ((2, NONE), (1, other)):
        A = all_sequences(T)
        S = rollout(s, A, SC.dynamics)[:, :, :3]
        ex = exact_information(SK, X, W, fixed, S)
        reps = np.array(
            [rb_information(SK, X, W, fixed, A, S, 64, np.random.default_rng(q)) for q in range(20)]
        )
        se = reps.std(axis=0, ddof=1) / np.sqrt(len(reps))
        assert np.all(np.abs(reps.mean(axis=0) - ex) < 4 * se + 2e-3), (reps.mean(0), ex)


def test_rb_picks_the_exact_best_plan():
    """Over 8 beliefs x 10 seeds, the default RB (16 samples) picks the exact best of the 9
    plans far more often than chance (1/9), and its regret is small against the gap."""
    picks, regret, gap = [], [], []
    for b in range(8):
        X, W, s = _belief(10 + b)
        A = all_sequences(2)
        S = rollout(s, A, SC.dynamics)[:, :, :3]
        ex = exact_information(SK, X, W, NONE, S)
        for q in range(10):
            c = int(np.argmax(rb_information(SK, X, W, NONE, A, S, 16, np.random.default_rng(q))))
            picks.append(c == int(np.argmax(ex)))
            regret.append(ex.max() - ex[c])
            gap.append(ex.max() - ex.min())
    assert np.mean(picks) >= 0.6, np.mean(picks)
    assert np.mean(regret) < 0.1 * np.mean(gap), (np.mean(regret), np.mean(gap))


def test_exact_refuses_intractable_problems():
    X, W, s = _belief(4)
    S = rollout(s, all_sequences(3)[:1], SC.dynamics)[:, :, :3]
    with pytest.raises(ValueError, match="intractable"):
        exact_information(SK, X, W, NONE, S, max_cells=1e5)


# -- the bounded cell rule, on beliefs from real runs ------------------------------------


@functools.cache
def _run_beliefs(bits: int) -> tuple:
    """Agent 3's belief and state after 6 and 15 steps of the paper scenario at ``bits``."""
    sc = SC.replace(quantizer={"bits": bits})
    out = []
    for steps in (6, 15):
        r = simulate(sc.replace(scenario={"n_steps": steps}), seed=1)
        out.append((r.particles[3], r.weights[3], r.states[-1, 3]))
    return sc, SeekerModel(sc.seeker, sc.quantizer, sc.prior), tuple(out)


@pytest.mark.parametrize("bits", [2, 4, 5, 7, 8])
def test_bounded_rule_agrees_with_every_cell(bits):
    """With the same samples, the bounded cell rule's information is within 1e-3 nat of the
    every-cell sum for every candidate (measured: <= 1.4e-4 at K = 1-8, T = 1-2,
    benchmarks/accuracy_information), for two-step plans (K = 7 is the first rss lattice, every
    2nd cell; one-step plans after an earlier agent's pose at K = 8, where the
    every-cell reference costs 65536 cells a symbol), and picks the same plan."""
    sc, model, beliefs = _run_beliefs(bits)
    T, beliefs, reps = (1, beliefs[1:], 2) if bits == 8 else (2, beliefs, 3)
    A = all_sequences(T)
    for X, W, s in beliefs:
        S = rollout(s, A, sc.dynamics)[:, :, :3]
        fixed = rollout(s + [60.0, -40.0, 0.5, 0.0], np.array([[0]]), sc.dynamics)[0, :, :3]
        for q in range(reps):
            b = rb_information(model, X, W, fixed, A, S, 16, np.random.default_rng(q))
            a = rb_information(model, X, W, fixed, A, S, 16, np.random.default_rng(q), "all")
            assert np.abs(b - a).max() < 1e-3, (b, a)
            assert np.argmax(b) == np.argmax(a) or a.max() - a[np.argmax(b)] < 1e-3


@pytest.mark.parametrize("bits", [1, 4, 6, 7, 8])
def test_one_step_information_matches_exact_enumeration(bits):
    """A single symbol with nothing before it is computed without sampling: within 5e-4
    nat of exact enumeration (measured: <= 1.2e-4 at K = 1-8) on beliefs from real runs."""
    sc, model, beliefs = _run_beliefs(bits)
    A = all_sequences(1)
    for X, W, s in beliefs:
        S = rollout(s, A, sc.dynamics)[:, :, :3]
        ex = exact_information(model, X, W, NONE, S)
        got = rb_information(model, X, W, NONE, A, S, 16, np.random.default_rng(0))
        np.testing.assert_allclose(got, ex, atol=5e-4)


@pytest.mark.parametrize("bits", [2, 4])
def test_rb_picks_the_exact_best_two_step_plan_on_run_beliefs(bits):
    """Over real-run beliefs x 10 seeds, the default estimator (bounded rule, 16 samples)
    picks the exact best of the 9 two-step plans at least 60% of the time (measured 83-88%
    over 9 beliefs), with regret below 10% of the spread between candidates."""
    sc, model, beliefs = _run_beliefs(bits)
    A = all_sequences(2)
    picks, regret, gap = [], [], []
    for X, W, s in beliefs:
        S = rollout(s, A, sc.dynamics)[:, :, :3]
        ex = exact_information(model, X, W, NONE, S)
        for q in range(10):
            c = int(
                np.argmax(rb_information(model, X, W, NONE, A, S, 16, np.random.default_rng(q)))
            )
            picks.append(c == int(np.argmax(ex)))
            regret.append(ex.max() - ex[c])
            gap.append(ex.max() - ex.min())
    assert np.mean(picks) >= 0.6, np.mean(picks)
    assert np.mean(regret) < 0.1 * np.mean(gap), (np.mean(regret), np.mean(gap))


def test_bounded_rule_width_does_not_grow_with_the_bits():
    """The bounded rule sums at most 67 rss x 8 bearing representative cells a symbol for
    every K (every cell up to 32 x 8, then the rss lattice and 6 bearing nodes), so a
    decision's cost is bounded in L; the every-cell rule keeps all L x L."""
    widths = {}
    for bits in range(1, 9):
        sc = SC.replace(quantizer={"bits": bits})
        model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
        tab = model.tables()
        widths[bits] = (tab.Qr, tab.Qb)
        assert tab.wr.sum() == pytest.approx(model.L) and tab.wb.sum() == pytest.approx(model.L)
    assert widths[4] == (16, 6) and widths[5] == (32, 6), widths
    assert all(qr <= 67 and qb <= 8 for qr, qb in widths.values()), widths
    sc = SC.replace(quantizer={"bits": 8})
    full = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables("all")
    assert (full.Qr, full.Qb) == (256, 256)


@pytest.mark.parametrize("joint", [False, True])
def test_prefix_tree_is_np_unique_on_the_rows(joint):
    """The numbered, cached prefix tree gives what np.unique on the prefix rows gives (the
    order, a holder of each node, each candidate's node) and each node's parent."""
    from lmswarm.planning.information import prefix_tree

    rng = np.random.default_rng(3)
    A = all_sequences(3)
    keys = A[rng.random(len(A)) < 0.7]  # a safe subset, as candidate_plans leaves
    if joint:  # two agents' plans side by side, as joint_optimum builds its keys
        keys = np.concatenate([np.repeat(keys, 3, axis=0), np.tile(A[:3], (len(keys), 1))], 1)
    levels = prefix_tree(keys)
    assert len(levels) == keys.shape[1] and prefix_tree(keys.copy()) is levels  # cached
    parent_of = np.zeros(len(keys), dtype=np.int64)
    for j, (n, first, inv, par) in enumerate(levels):
        uniq, f, i = np.unique(keys[:, : j + 1], axis=0, return_index=True, return_inverse=True)
        assert n == len(uniq)
        np.testing.assert_array_equal(first, f)
        np.testing.assert_array_equal(inv, i.reshape(-1))
        np.testing.assert_array_equal(par, parent_of[f])
        parent_of = inv


def _rb_level_by_level(model, X, W, fixed, keys, poses, S, rng, tail=0):
    """rb_information as it was written before its poses were located at once: each level
    located, its rows read and its uniforms broadcast on their own (the reference)."""
    from lmswarm.estimation.resampling import systematic
    from lmswarm.planning.information import (
        TAIL_THIN,
        _information,
        _normalize_rows,
        prefix_tree,
    )

    tab = model.tables("bounded")
    C, M = keys.shape
    anc = systematic(W, rng, S)
    lw = np.log(np.maximum(W, 1e-300))[None, :]
    if fixed.shape[0]:
        lw = np.repeat(lw, S, axis=0)
        loc = tab.locate(X, fixed)
        zf = tab.sample(loc, anc, rng.random((fixed.shape[0], S, 3)))
        with np.errstate(divide="ignore"):
            lw += np.log(tab.lik(loc, zf)).sum(axis=0)
    total, lw_par = np.zeros(C), lw[None]
    W_par = _normalize_rows(lw_par)
    for j, (n_nodes, first, inv, par) in enumerate(prefix_tree(keys)):
        loc = tab.locate(X, poses[first, j])
        cols = tab.reached(loc)
        Pr, Pb, nd, Hc = tab.rows(loc, cols)
        mi = _information(W_par[par], Pr, Pb, nd, Hc, tab.wr[cols], tab.wb)
        total += mi.mean(axis=1)[inv]
        if j + 1 < M:
            if j + 1 == M - tail:
                anc, lw_par = anc[::TAIL_THIN], lw_par[:, ::TAIL_THIN]
            U = rng.random((len(anc), 3))
            z = tab.sample(loc, anc, np.broadcast_to(U, (n_nodes, len(anc), 3)))
            with np.errstate(divide="ignore"):
                lw_par = lw_par[par] + np.log(tab.lik(loc, z, nd))
            W_par = _normalize_rows(lw_par)
    return np.maximum(total, 0.0)


@pytest.mark.parametrize("seed, n_fixed, tail", [(0, 0, 0), (1, 3, 0), (2, 9, 2)])
def test_rb_information_equals_its_level_by_level_form_bit_for_bit(
    seed, n_fixed, tail, monkeypatch
):
    """Every pose of a decision located and its rows read in one call, then sliced per
    level, gives the level-by-level estimate bit for bit (with earlier agents' poses and a
    tail too): a particle's rows depend on its pose only, whichever path locate takes. The
    numpy path (the compiled one is held to its tolerances in test_information_compiled)."""
    monkeypatch.setattr(_jit, "MODE", "numpy")
    X, W, s = _belief(seed)
    A = all_sequences(3)
    keys, states = A, rollout(s, A, SC.dynamics)
    if tail:
        from lmswarm.planning.horizon import with_tail

        keys, states = with_tail(A, states, tail, SC.dynamics)
    rng = np.random.default_rng(seed)
    fixed = np.column_stack([rng.uniform(-200, 600, (n_fixed, 2)), rng.uniform(-3, 3, n_fixed)])
    args = (SK, X, W, fixed, keys, states[..., :3], 16)
    new = rb_information(*args, np.random.default_rng(5), tail=tail)
    ref = _rb_level_by_level(*args, np.random.default_rng(5), tail=tail)
    assert np.all(np.isfinite(new)) and new.max() > 0
    np.testing.assert_array_equal(new, ref)
