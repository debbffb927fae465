"""The compiled information kernel (``lmswarm._jit``) against the formulas it evaluates.

The compiled path of :func:`~lmswarm.planning.information.rb_information` sums eqs. 12-15 in
another order than the numpy path and in float64 where the numpy path takes its products in
float32. So it is held to the two bounds ``docs/performance.md`` states:

* within 1e-12 of a float64 evaluation of the numpy path's formulas (the same tables, the
  same conditioning outcomes, every product and log in float64), relative to max(|I|, 1 nat):
  the information is a difference of entropies of a few nats, so below 1 nat its rounding is
  absolute (measured: 1.5e-14 nat at most, 7e-14 relative above 0.1 nat);
* within 2e-5 nat of the float32 numpy path (measured: 6.8e-6), and 1e-4 relative above 0.1
  nat (measured: 4.7e-5): the numpy path's own float32 rounding.

Both paths draw the same conditioning outcomes from the same uniforms and leave the
generator in the same state, so a run's later draws do not depend on the path.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from lmswarm import _jit
from lmswarm.config import Scenario
from lmswarm.model.dynamics import all_sequences, rollout
from lmswarm.model.seeker import CellTables, SeekerModel
from lmswarm.planning import information
from lmswarm.planning.horizon import with_tail
from lmswarm.planning.information import rb_information
from tests.test_information import _belief

needs_numba = pytest.mark.skipif(
    not _jit.available(), reason='numba is not installed (pip install "lmswarm[fast]")'
)


def _scenario(bits: int) -> Scenario:
    return Scenario().replace(filter={"particles": 200}, quantizer={"bits": bits})


class _Float64Tables(CellTables):
    """The planner's tables with every value widened to float64 (the same values), so the
    numpy path computes its products and logs in float64; the conditioning outcomes are
    still drawn with the float32 no-detection probabilities, as both paths draw them."""

    _nd32: object

    def sample(self, loc, anc, U, nd=None):
        return CellTables.sample(self, loc, anc, U, self._nd32(loc))  # type: ignore[operator]


def _float64_model(sc: Scenario) -> SeekerModel:
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    tab = model.tables()
    ref = copy.copy(tab)
    ref.__class__ = _Float64Tables
    ref._nd32 = tab.no_detection  # type: ignore[attr-defined]
    for name in ("R", "B", "RX", "BX", "wr", "wb", "_Rd", "_Bd"):
        setattr(ref, name, getattr(tab, name).astype(float))
    ref._Rf, ref._Bf = ref.R.ravel(), ref.B.ravel()
    model._tables = {"bounded": ref}
    return model


def _normalize_rows64(lw: np.ndarray) -> np.ndarray:
    """information._normalize_rows without its cast to float32."""
    w = np.exp(lw - lw.max(axis=-1, keepdims=True))
    w /= w.sum(axis=-1, keepdims=True)
    w[w < 1e-12] = 0.0
    return w


def _case(bits: int, seed: int, n_fixed: int, tail: int):
    sc = _scenario(bits)
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    X, W, s = _belief(seed, sc=sc, model=model)
    A = all_sequences(3)
    keys, states = with_tail(A, rollout(s, A, sc.dynamics), tail, sc.dynamics)
    rng = np.random.default_rng(seed)
    # earlier agents' poses near this one's (within the seeker's reach of the belief)
    fixed = np.column_stack(
        [s[:2] + rng.uniform(-150, 150, (n_fixed, 2)), rng.uniform(-3, 3, n_fixed)]
    )
    return sc, model, (X, W, fixed, keys, states[..., :3], 16)


def _run(model, args, mode, monkeypatch, tail, seed=7):
    monkeypatch.setattr(_jit, "MODE", mode)
    rng = np.random.default_rng(seed)
    out = rb_information(model, *args, rng, tail=tail)
    return out, rng.bit_generator.state


CASES = [(4, 0, 0, 0), (4, 1, 3, 0), (4, 2, 9, 2), (4, 3, 3, 1), (6, 4, 3, 0), (8, 5, 6, 0)]


@needs_numba
@pytest.mark.parametrize("bits, seed, n_fixed, tail", CASES)
def test_compiled_information_is_the_float64_formulas(bits, seed, n_fixed, tail, monkeypatch):
    sc, model, args = _case(bits, seed, n_fixed, tail)
    compiled, state = _run(model, args, "numba", monkeypatch, tail)
    monkeypatch.setattr(information, "_normalize_rows", _normalize_rows64)
    ref, ref_state = _run(_float64_model(sc), args, "numpy", monkeypatch, tail)
    assert state == ref_state  # the same draws, the generator left where the numpy path leaves it
    assert ref.max() > 0.05  # an informative case
    err = np.abs(compiled - ref) / np.maximum(np.abs(ref), 1.0)
    assert err.max() <= 1e-12, err.max()


@needs_numba
@pytest.mark.parametrize("bits, seed, n_fixed, tail", CASES)
def test_compiled_information_is_the_float32_path_to_its_precision(
    bits, seed, n_fixed, tail, monkeypatch
):
    _, model, args = _case(bits, seed, n_fixed, tail)
    compiled, state = _run(model, args, "numba", monkeypatch, tail)
    numpy_path, numpy_state = _run(model, args, "numpy", monkeypatch, tail)
    assert state == numpy_state
    d = np.abs(compiled - numpy_path)
    assert d.max() <= 2e-5, d.max()
    big = numpy_path > 0.1
    assert np.all(d[big] <= 1e-4 * numpy_path[big])


@needs_numba
def test_compiled_information_ranks_the_plans_as_the_numpy_path(monkeypatch):
    """The plan chosen (the argmax) is the same wherever the best two are not within the
    float32 path's precision of each other."""
    for bits, seed, n_fixed, tail in CASES:
        _, model, args = _case(bits, seed, n_fixed, tail)
        a, _ = _run(model, args, "numba", monkeypatch, tail)
        b, _ = _run(model, args, "numpy", monkeypatch, tail)
        top = np.sort(b)[-2:]
        if top[1] - top[0] > 4e-5:
            assert np.argmax(a) == np.argmax(b)


def test_numpy_kernels_mode_takes_the_numpy_path(monkeypatch):
    """LMSWARM_KERNELS=numpy never calls the compiled kernels (and needs no numba)."""
    monkeypatch.setattr(_jit, "MODE", "numpy")

    def fail(*a):
        raise AssertionError("compiled kernel called")

    monkeypatch.setattr(information, "_rb_marginals", fail)
    _, model, args = _case(4, 0, 3, 0)
    assert rb_information(model, *args, np.random.default_rng(0)).max() > 0


def test_a_bad_kernels_value_is_one_line_and_exit_2(monkeypatch, capsys):
    from lmswarm.cli.app import main

    monkeypatch.setattr(_jit, "MODE", "fast")
    assert main(["simulate", "--steps", "1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["lmswarm: error: LMSWARM_KERNELS='fast': expected one of auto, numba, numpy"]


@needs_numba
@pytest.mark.parametrize("bits", [4, 8])
def test_rows_of_equal_outcomes_are_computed_once_to_the_float64_formulas(bits, monkeypatch):
    """A weight row is p(r | the outcomes drawn on its path): the kernel computes each class of
    equal rows once. With earlier agents' poses out of everyone's reach (every drawn outcome
    there a no detection) the root has one class for its 16 rows; the information stays
    within the float64 formulas' bound, and the classes are those of the drawn outcomes."""
    sc, model, (X, W, fixed, keys, poses, S) = _case(bits, 1, 3, 0)
    far = np.array([[5000.0, 5000.0, 0.0], [-5000.0, 5000.0, 1.0], [5000.0, -5000.0, 2.0]])
    args = (X, W, np.concatenate([far, fixed]), keys, poses, S)
    seen = []

    def recording(*a):
        out = kernel(*a)
        seen.append((a[3], out))  # Zf and the kernel's classes
        return out

    kernel = information._rb_marginals
    monkeypatch.setattr(information, "_rb_marginals", recording)
    compiled, state = _run(model, args, "numba", monkeypatch, 0)
    monkeypatch.setattr(information, "_rb_marginals", kernel)
    monkeypatch.setattr(information, "_normalize_rows", _normalize_rows64)
    ref, ref_state = _run(_float64_model(sc), args, "numpy", monkeypatch, 0)
    assert state == ref_state
    err = np.abs(compiled - ref) / np.maximum(np.abs(ref), 1.0)
    assert err.max() <= 1e-12, err.max()
    ((Zf, (*_, nw, _side, _roff, wcls, woff, nrow)),) = seen
    root = Zf.T  # the root's rows: the fixed poses' outcomes, sample by sample
    n_root = len({tuple(r) for r in root})
    assert nw[0] == n_root < nrow[0]  # fewer classes than rows
    for s in range(nrow[0]):  # rows with equal outcomes share a class, others do not
        for t in range(nrow[0]):
            same = bool(np.array_equal(root[s], root[t]))
            assert (wcls[woff[0] + s] == wcls[woff[0] + t]) == same
    assert nw.sum() < nrow.sum()


def _run_decisions(sc: Scenario, seed: int, monkeypatch, every: int):
    """The inputs of every ``every``-th information call of a paper run's planners (its
    beliefs, the peers' fixed poses, the candidates), recorded as they are made."""
    from lmswarm.planning import horizon
    from lmswarm.sim.simulator import simulate

    seen = []

    def recording(model, X, W, fixed, keys, poses, S, rng, rule="bounded", tail=0):
        seen.append(tuple(np.array(a) for a in (X, W, fixed, keys, poses)) + (S, tail))
        return rb_information(model, X, W, fixed, keys, poses, S, rng, rule, tail)

    monkeypatch.setattr(horizon, "rb_information", recording)
    simulate(sc, seed=seed)
    monkeypatch.setattr(horizon, "rb_information", rb_information)
    return seen[::every]


@needs_numba
@pytest.mark.parametrize("bits", [1, 4, 8])
def test_compiled_information_on_a_paper_runs_decisions_is_the_float64_formulas(bits, monkeypatch):
    """The kernel sums eq. 15's marginal grouped by bearing row (per row the rss masses
    times the weights, then times Pb: not the numpy path's order). On a paper run's own
    decisions (4 agents, every 4th information call of the first 10 steps, seed 1: beliefs,
    peers' plans and candidates as the planner passes them) the information stays within
    the compiled path's bound of the float64 formulas, 1e-12 x max(|I|, 1 nat), and within
    2e-11 relative where I > 1e-3 nat (measured: 1.1e-14 and 4.7e-12, the same as main's
    order; the two orders differ by at most 3.7e-15 nat on 401 decisions at K = 1, 4, 8)."""
    sc = Scenario().replace(quantizer={"bits": bits}, scenario={"n_steps": 10})
    monkeypatch.setattr(_jit, "MODE", "numba")
    decisions = _run_decisions(sc, 1, monkeypatch, every=4)
    assert len(decisions) >= 8
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    ref_model = _float64_model(sc)
    informative = 0
    for X, W, fixed, keys, poses, S, tail in decisions:
        args = (X, W, fixed, keys, poses, S)
        compiled, state = _run(model, args, "numba", monkeypatch, tail)
        with monkeypatch.context() as m:
            m.setattr(information, "_normalize_rows", _normalize_rows64)
            ref, ref_state = _run(ref_model, args, "numpy", monkeypatch, tail)
        assert state == ref_state
        err = np.abs(compiled - ref)
        assert np.all(err <= 1e-12 * np.maximum(np.abs(ref), 1.0)), err.max()
        big = ref > 1e-3
        assert np.all(err[big] <= 2e-11 * ref[big]), (err[big] / ref[big]).max()
        informative += int(ref.max() > 0.05)
    assert informative >= len(decisions) // 2  # mostly informative decisions


def _draws_one_level_at_a_time(tab, loc_all, F, tree, S, anc, rng, tail):
    """The conditioning outcomes as the compiled path drew them before one pass drew them
    all: the fixed poses' uniforms, then one block per level that has children, each level's
    broadcast to its nodes, sampled by the numpy path (the reference)."""
    M, n = len(tree), [lv[0] for lv in tree]
    start = np.cumsum([0, *n])
    Uf = rng.random((F, S, 3)) if F else None
    anc0, ancs, Us = anc, [], []
    for j in range(M - 1):
        if j + 1 == M - tail:
            anc = anc[:: information.TAIL_THIN]
        ancs.append(anc)
        Us.append(rng.random((len(anc), 3)))
    Z = np.zeros((int(start[-1]), S), dtype=np.int64)
    Zf = np.zeros((0, S), dtype=np.int64)
    h = M - 1 if tail == 0 else max(M - 1 - tail, 0)
    if F or h:
        U = ([Uf] if F else []) + [np.broadcast_to(Us[j][None], (n[j], S, 3)) for j in range(h)]
        z = tab.sample(loc_all.take(slice(0, F + start[h])), anc0, np.concatenate(U))
        Zf, Z[: start[h]] = z[:F], z[F:]
    if h < M - 1:
        a = ancs[h]
        U = [np.broadcast_to(Us[j][None], (n[j], len(a), 3)) for j in range(h, M - 1)]
        z = tab.sample(loc_all.take(slice(F + start[h], F + start[M - 1])), a, np.concatenate(U))
        Z[start[h] : start[M - 1], : len(a)] = z
    srows = [S if F else 1, *(len(a) for a in ancs)]
    stride = [information.TAIL_THIN if j + 1 == M - tail else 1 for j in range(M)]
    return Zf, Z, srows, stride


@needs_numba
@pytest.mark.parametrize(
    "n_fixed, tail, horizon",
    [
        (0, 0, 3),
        (3, 0, 3),
        (9, 2, 3),
        (3, 1, 2),
        (0, 2, 2),
        (2, 6, 2),
        (3, 0, 1),
        (0, 0, 1),
        (2, 3, 1),
    ],
)
def test_one_pass_draws_are_the_level_by_level_draws(n_fixed, tail, horizon, monkeypatch):
    """_rb_draws (one generator call for every uniform, every pose's outcomes in one compiled
    pass) gives the outcomes, the kernel's row counts and strides of the level-by-level draws
    and leaves the generator in the same state: with and without fixed poses, tails shorter
    than, as long as and longer than the plan, horizon 1 with and without a tail (thinned
    from the first level on)."""
    sc, model, (X, W, fixed, _, _, S) = _case(4, 2, n_fixed, 0)
    A = all_sequences(horizon)
    keys, states = with_tail(
        A, rollout(_belief(2, sc=sc, model=model)[2], A, sc.dynamics), tail, sc.dynamics
    )
    tab, tr = model.tables(), information._tree(keys)
    loc_all = tab.locate(X, np.concatenate([fixed, states[..., :3][tr.rows, tr.cols]]))
    anc = information.systematic(W, np.random.default_rng(1), S)
    g_new, g_ref = np.random.default_rng(4), np.random.default_rng(4)
    Z, srows, stride = information._rb_draws(tab, loc_all, n_fixed, tr, S, anc, g_new, tail)
    monkeypatch.setattr(_jit, "MODE", "numpy")
    ref = _draws_one_level_at_a_time(tab, loc_all, n_fixed, tr.levels, S, anc, g_ref, tail)
    np.testing.assert_array_equal(Z[:n_fixed], ref[0])
    np.testing.assert_array_equal(Z[n_fixed:], ref[1])
    assert list(srows) == ref[2] and list(stride) == ref[3]
    assert g_new.bit_generator.state == g_ref.bit_generator.state
    assert Z.shape == (n_fixed + int(tr.start[-1]), S)
    if n_fixed or horizon > 1:  # detections in cells other than 0 drawn, and misses
        assert ((Z > 0) & (Z < tab.L * tab.L)).any() and (Z == tab.L * tab.L).any()


def test_the_flat_prefix_tree_is_its_levels():
    """_tree's flat layout says what its levels say: node offsets, each node's parent and
    pose holder, each candidate's node, all read-only; the same object for equal keys."""
    A = all_sequences(3)
    keys = A[np.random.default_rng(2).random(len(A)) < 0.6]
    tr = information._tree(keys)
    assert information._tree(keys.copy()) is tr and information.prefix_tree(keys) is tr.levels
    assert tr.n == tuple(lv[0] for lv in tr.levels)
    np.testing.assert_array_equal(tr.start, np.cumsum([0, *tr.n]))
    for j, (n, first, inv, par) in enumerate(tr.levels):
        at = slice(tr.start[j], tr.start[j + 1])
        np.testing.assert_array_equal(tr.par[at], par)
        np.testing.assert_array_equal(tr.rows[at], first)
        assert (tr.cols[at] == j).all() and tr.cols[at].size == n
        np.testing.assert_array_equal(tr.inv[j], inv)
    assert not any(a.flags.writeable for a in (tr.start, tr.par, tr.inv, tr.rows, tr.cols))


def test_the_kernels_band_tables_are_computed_once_per_set_of_tables():
    """_kernel_tables is keyed by the identity of the read-only tables it reads: equal models
    (which share their tables) get one computation, a table replaced by a copy gets its own
    (the same values), a writable one is never cached. The bands are each row's first and last
    rss node with mass, RB those masses row after row."""
    sc = _scenario(4)
    t1 = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    t2 = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    assert t1 is not t2 and t1.RX is t2.RX
    k1 = information._kernel_tables(t1)
    assert information._kernel_tables(t2) is k1
    lo, hi, RH, RB, boff, wq = k1
    for i in (0, 100, 5000, t1._zero):
        nz = np.flatnonzero(t1.RX[i, 3:])
        assert (lo[i], hi[i]) == ((nz[0], nz[-1]) if nz.size else (1, 0))
        band = RB[boff[i] + lo[i] : boff[i] + hi[i] + 1]
        np.testing.assert_array_equal(band, t1.RX[i, 3 + lo[i] : 4 + hi[i]])
    np.testing.assert_array_equal(RH, t1.RX[:, :3])
    np.testing.assert_array_equal(wq, np.outer(t1.wb.astype(float), t1.wr.astype(float)))
    ref = copy.copy(t1)
    ref.RX = t1.RX.copy()  # writable: computed afresh, each time
    k3 = information._kernel_tables(ref)
    assert k3 is not k1 and information._kernel_tables(ref) is not k3
    for a, b in zip(k1, k3, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_cached_band_table_made_writable_again_is_computed_afresh():
    """The cache holds a set of tables only while they stay read-only: one made writable after
    it was cached (and perhaps changed) is looked up afresh, not served the old bands."""
    sc = _scenario(4)
    t1 = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    ref = copy.copy(t1)
    ref.RX = t1.RX.copy()
    ref.RX.setflags(write=False)
    k1 = information._kernel_tables(ref)
    assert information._kernel_tables(ref) is k1  # read-only: cached
    ref.RX.setflags(write=True)
    ref.RX[100, 3:] = 0.0  # row 100 loses its mass: an empty band
    k2 = information._kernel_tables(ref)
    assert k2 is not k1
    assert (k2[0][100], k2[1][100]) == (1, 0) != (k1[0][100], k1[1][100])
