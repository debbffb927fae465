"""Mutual information between planned quantized measurements and the emitter (eqs. 9, 12, 15).

The planning objective of agent i is the information its plan adds given the plans of the
agents before it (chain rule as `docs/model.md`, "Information", corrects eq. 12):

    I(R; Z^i | Z^1..Z^{i-1}) = I(R; Z^1..Z^i) - I(R; Z^1..Z^{i-1}),

where each Z is a horizon of quantized measurements (``L*L + 1`` outcomes each) taken at
poses known from the plans. Both estimators take a particle belief ``X : (N, 3)``,
``W : (N,)``, the *fixed* poses of the earlier agents' plans ``(F, 3)`` and candidate pose
sequences ``(C, M, 3)``, and return the added information for each candidate, in nats.

* :func:`exact_information` enumerates every joint outcome: exact for the particle belief,
  tractable only for one or two symbols.
* :func:`rb_information` is the Rao-Blackwellized estimator: the chain rule over the
  candidate's symbols, I = sum_j E[I(R; Z_j | Z_<j)], each symbol's conditional information
  computed by summing over its outcomes, only the conditioning symbols sampled (``S`` draws
  from the belief's predictive), with common random numbers across candidates and the sums
  shared along the prefix tree of the candidates' action sequences.

The sum over a symbol's L*L outcomes is the one cost that grew with L (4^K). It is taken
over the cell rule of :class:`~lmswarm.model.seeker.CellTables`: every cell (``rule="all"``, the
reference) or (``"bounded"``, the default) every cell up to L = 32 rss x 8 bearing levels
and beyond that representative cells - a lattice of every g-th rss cell, g cells about
0.7 sigma_rss wide, with Gregory end corrections, and 6 Gauss-Legendre bearing cells - at
most 67 x 6 whatever K. H(Z) and E[H(Z | R)] are summed by the same rule, so I stays the
information of the K-bit measurements (measured at K = 1-8 within 1.4e-4 nat of the
every-cell sum and, for one symbol, 1.2e-4 nat of exact enumeration,
``benchmarks/accuracy_information.py``); the conditioning symbols are drawn and weighed
cell by cell at K bits, at O(1) cost each.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.special import xlogy

from lmswarm import _jit
from lmswarm.estimation.resampling import systematic
from lmswarm.model.seeker import CellTables, Located, SeekerModel

#: the last ``tail`` symbols of a candidate (``planner.tail``) are estimated on every
#: TAIL_THIN-th conditioning sample: S / TAIL_THIN draws
TAIL_THIN = 4


def _information(
    W: np.ndarray, Pr: np.ndarray, Pb: np.ndarray, nd: np.ndarray, Hc: np.ndarray, wr, wb
) -> np.ndarray:
    """I(R; Z) = H(Z) - E[H(Z | R)] under weight rows ``W : (P, S, N)``: ``(P, S)``.

    The outcome marginal p(q, r) = sum_n W_n Pr[n, q] Pb[n, r] over the cell rule's
    representative cells (``Pr : (P, N, Qr)``, ``Pb : (P, N, Qb)``, weights ``wr``, ``wb``)
    is one batched matrix product per pose, (W x Pb) @ Pr, in float32 (probabilities need no
    more); H(Z) = -sum_qr wr_q wb_r p log p - p_nd log p_nd, the no-detection mass
    p_nd = W @ nd exact; E[H(Z | R)] = W @ Hc (``nd, Hc : (P, N)``).
    """
    P, S, N = W.shape
    Qb = Pb.shape[-1]
    PbT = np.ascontiguousarray(Pb.transpose(0, 2, 1))
    T = (W[:, :, None, :] * PbT[:, None, :, :]).reshape(P, S * Qb, N)
    M = np.matmul(T, Pr).reshape(P, S, Qb * Pr.shape[-1])  # p(r, q) for each sample
    mlogm = np.maximum(M, np.float32(1e-30))
    np.log(mlogm, out=mlogm)
    mlogm *= M
    w = np.outer(wb, wr).ravel()
    NH = np.empty((*nd.shape, 2), dtype=np.result_type(nd, Hc))  # np.stack([nd, Hc], -1)
    NH[..., 0], NH[..., 1] = nd, Hc
    # (P, S, 2): p_nd, E[H(Z | R)]. The float32 weights are widened first (exactly) and the
    # product taken in NH's type: what matmul's mixed-type call computes, without its
    # casting buffers (W64 may be passed, the weights already widened)
    side = np.matmul(W if W.dtype == NH.dtype else W.astype(NH.dtype), NH)
    pnd = np.clip(side[..., 0], 0.0, 1.0).astype(float)
    return -(np.matmul(mlogm, w).astype(float) + xlogy(pnd, pnd)) - side[..., 1]


def _normalize_rows(lw: np.ndarray) -> np.ndarray:
    """Rows of weights from log-weights, float32 (what the products need); weights below
    1e-12 are set to 0 (as float32 their products would be slow subnormal numbers)."""
    w = np.subtract(lw, np.maximum.reduce(lw, axis=-1, keepdims=True))
    np.exp(w, out=w)
    w /= np.add.reduce(w, axis=-1, keepdims=True)
    np.copyto(w, 0.0, where=w < 1e-12)
    return w.astype(np.float32)


class _Tree(NamedTuple):
    """A candidate set's prefix tree (:func:`prefix_tree`'s ``levels``) and what the compiled
    path reads of it, flat: ``n`` nodes per level, ``start : (M + 1,)`` the levels' node
    offsets, ``par`` each node's parent at the level before and ``inv : (M, C)`` each
    candidate's node at each level, and ``rows, cols`` the pose of each node,
    ``poses[rows, cols]`` (the nodes level by level). Read-only, cached with the tree."""

    levels: tuple[tuple[int, np.ndarray, np.ndarray, np.ndarray], ...]
    n: tuple[int, ...]
    start: np.ndarray
    par: np.ndarray
    inv: np.ndarray
    rows: np.ndarray
    cols: np.ndarray


def prefix_tree(keys: np.ndarray) -> tuple[tuple[int, np.ndarray, np.ndarray, np.ndarray], ...]:
    """The prefix tree of candidates ``keys : (C, M)``, one level per symbol j: the number of
    nodes (distinct prefixes ``keys[:, :j + 1]``, in lexicographic order), ``first`` (a
    candidate holding each node), ``inv : (C,)`` (each candidate's node) and ``par`` (each
    node's parent at level j - 1; zeros at level 0), as ``np.unique(keys[:, :j + 1], axis=0,
    return_index=True, return_inverse=True)`` gives them. Cached by the keys' values: a run
    plans over a few candidate sets only (the safe subsets of the 3^T sequences)."""
    return _tree(keys).levels


def _tree(keys: np.ndarray) -> _Tree:
    """:func:`prefix_tree` of ``keys`` with its flat layout (:class:`_Tree`), cached."""
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    return _prefix_tree(keys.shape, keys.tobytes())


@lru_cache(maxsize=256)
def _prefix_tree(shape: tuple[int, int], data: bytes) -> _Tree:
    keys = np.frombuffer(data, dtype=np.int64).reshape(shape)
    C, M = shape
    base = int(keys.max()) - min(int(keys.min()), 0) + 1 if keys.size else 1
    code = np.zeros(C, dtype=np.int64)  # the prefix as a number, most significant first:
    parent_of = np.zeros(C, dtype=np.int64)  # numbers sort as the rows do
    levels = []
    for j in range(M):
        if base ** (j + 1) < 2**62:
            code = code * base + (keys[:, j] - min(int(keys.min()), 0))
            _, first, inv = np.unique(code, return_index=True, return_inverse=True)
        else:  # too long to number: the rows themselves
            _, first, inv = np.unique(
                keys[:, : j + 1], axis=0, return_index=True, return_inverse=True
            )
        inv = inv.reshape(-1)
        par = parent_of[first]
        for a in (first, inv, par):
            a.setflags(write=False)
        levels.append((int(first.size), first, inv, par))
        parent_of = inv
    n = tuple(lv[0] for lv in levels)
    none = np.zeros(0, dtype=np.int64)
    flat = (
        np.cumsum([0, *n], dtype=np.int64),
        np.concatenate([none, *(p for *_, p in levels)]).astype(np.int64),
        np.array([i for _, _, i, _ in levels], dtype=np.int64).reshape(M, C),
        np.concatenate([none, *(f for _, f, _, _ in levels)]).astype(np.int64),
        np.repeat(np.arange(M, dtype=np.int64), n),
    )
    for a in flat:
        a.setflags(write=False)
    return _Tree(tuple(levels), n, *flat)


def rb_information(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    fixed: np.ndarray,
    keys: np.ndarray,
    poses: np.ndarray,
    S: int,
    rng: np.random.Generator,
    rule: str = "bounded",
    tail: int = 0,
) -> np.ndarray:
    """Rao-Blackwellized estimate of I(R; Z_cand | Z_fixed) for each candidate, ``(C,)``.

    X : (N, 3) particles, W : (N,) weights, fixed : (F, 3) poses of earlier agents' plans,
    keys : (C, M) action indices identifying each candidate's prefixes (equal prefixes must
    have equal poses), poses : (C, M, 3) the candidate's measurement poses, S samples.
    ``rule`` is the cell rule of each symbol's sum over outcomes (:data:`seeker.RULES`):
    ``"bounded"`` (cost independent of L) or ``"all"`` (every cell, the reference). The
    conditioning outcomes are always drawn and weighed cell by cell, so either way the
    estimate is of the information of the K-bit measurements.
    """
    tab = model.tables(rule)
    C, M = keys.shape
    anc = systematic(W, rng, S)  # particles the conditioning symbols are drawn from
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    tr = _tree(keys)
    F = fixed.shape[0]
    # every pose of the decision located at once, the fixed ones first, then each level's
    # nodes (one row per distinct prefix): a particle's rows depend on its pose only
    loc_all = tab.locate(X, np.concatenate([fixed, poses[tr.rows, tr.cols]]))  # (F + nodes, N)
    if _jit.enabled():
        return _rb_compiled(tab, W, F, tr, loc_all, S, anc, rng, tail)
    tree, start = tr.levels, F + tr.start
    # conditioning log-weights, one row per sample; with nothing fixed the rows are equal
    lw = np.log(np.maximum(W, 1e-300))[None, :]
    if F:
        lw = np.repeat(lw, S, axis=0)
        loc = loc_all.take(slice(0, F))  # (F, N)
        nd = tab.no_detection(loc)
        zf = tab.sample(loc, anc, rng.random((F, S, 3)), nd)
        with np.errstate(divide="ignore"):
            lw += np.log(tab.lik(loc, zf, nd)).sum(axis=0)
    # the rows of every node, each level's rss nodes sliced from them below
    Pr_all, Pb_all, nd_all, Hc_all = tab.rows(loc_all.take(slice(F, None)))
    # prefix tree over the candidates. A node's weights p(r | z_<j) depend only on its
    # parent's path, so they are formed once per parent: lw_par, W_par : (n_par, S, N)
    total = np.zeros(C)
    lw_par = lw[None]
    W_par = _normalize_rows(lw_par)
    wb = tab.wb
    with np.errstate(divide="ignore"):  # log 0 = -inf: a weight of 0
        for j, (_, _, inv, par) in enumerate(tree):
            at = slice(start[j] - F, start[j + 1] - F)
            loc = loc_all.take(slice(start[j], start[j + 1]))  # (n, N)
            cols = tab.reached(loc)
            Pr, Pb, nd, Hc = Pr_all[at, :, cols], Pb_all[at], nd_all[at], Hc_all[at]
            # I(R; Z_j | z_<j) = H(Z_j | z_<j) - E[H(Z_j | R) | z_<j], both under the rule
            mi = _information(W_par[par], Pr, Pb, nd, Hc, tab.wr[cols], wb)
            total += (np.add.reduce(mi, axis=1) / mi.shape[1])[inv]  # mi.mean(axis=1)
            if j + 1 < M:
                if j + 1 == M - tail:
                    # the tail's symbols are conditioned on every TAIL_THIN-th sample (anc is
                    # systematic, so a stride of it is a systematic subsample: unbiased)
                    anc, lw_par = anc[::TAIL_THIN], lw_par[:, ::TAIL_THIN]
                # common random numbers across the nodes of step j (broadcast over them)
                U = rng.random((len(anc), 3))[None]
                z = tab.sample(loc, anc, U, nd)
                lw_par = lw_par[par] + np.log(tab.lik(loc, z, nd))  # p(r | z_<=j), unnormalized
                W_par = _normalize_rows(lw_par)
    return np.maximum(total, 0.0)


_warm: list[bool] = []


def warm_kernels(model: SeekerModel) -> None:
    """Compile the compiled kernels now (or load them from numba's disk cache), when they
    are enabled, with one small call: a swarm agent plans on a deadline, so its first decision
    should cost what the others do (the model builds the planner's tables for the same
    reason). Once per process; draws from a generator of its own. A decision's pose and
    tie-break kernels (:mod:`~lmswarm.model.dynamics_kernel`, :mod:`.tie_kernel`) too."""
    if _warm or not _jit.enabled():
        return
    X = np.array([[0.0, 0.0, 22.0], [50.0, 0.0, 22.0]])
    keys = np.array([[0, 0], [0, 1]])
    poses = np.array([[[10.0, 0.0, 0.0], [20.0, 0.0, 0.0]], [[10.0, 0.0, 0.0], [20.0, 0.0, 0.1]]])
    fixed = np.array([[5.0, 0.0, 0.0]])
    rb_information(model, X, np.full(2, 0.5), fixed, keys, poses, 2, np.random.default_rng(0))
    tab = model.tables()  # and locate's kernels for as many pairs as a decision has
    tab.no_detection(tab.locate(np.tile(X, (1024, 1)), poses[0]))
    from lmswarm.model import dynamics_kernel  # the decision's poses and its tie-break
    from lmswarm.planning import tie_kernel

    dynamics_kernel.warm()
    tie_kernel.warm()
    _warm.append(True)


# -- the compiled path (lmswarm._jit: numba installed and LMSWARM_KERNELS != numpy) ---------
def _bands(RX: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each row of ``RX`` (:attr:`CellTables.RX`) the first and last rss node with nonzero
    mass, ``(Gm + 1,)`` each (an empty band, first > last, for the zero row): the masses are 0
    elsewhere."""
    has = RX[:, 3:] > 0
    any_ = has.any(axis=1)
    lo = np.where(any_, has.argmax(axis=1), 1)
    hi = np.where(any_, has.shape[1] - 1 - has[:, ::-1].argmax(axis=1), 0)
    return lo.astype(np.int64), hi.astype(np.int64)


def _band_table(RX: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """``RX`` as the kernel reads it: ``RH : (Gm + 1, 3)``, each row's S~, H~ and detection
    factor, and the rss masses of each row's band (``lo, hi``: :func:`_bands`) only, one after
    the other in ``RB`` (row i's mass at node q at ``RB[boff[i] + q]``). The same float32
    values; 0.4 of the table's bytes at K = 4 (0.3 at K = 8), so more of what a decision reads
    stays in the core's cache (the rows are read at scattered m)."""
    q = np.arange(RX.shape[1] - 3)
    inband = (q >= lo[:, None]) & (q <= hi[:, None])
    RB = np.ascontiguousarray(RX[:, 3:][inband])  # row by row, each band in node order
    first = np.concatenate([[0], np.cumsum(inband.sum(axis=1))[:-1]])
    return np.ascontiguousarray(RX[:, :3]), RB, (first - lo).astype(np.int64)


_KERNEL_TABLES: dict[int, tuple] = {}


def _kernel_tables(tab: CellTables) -> tuple[np.ndarray, ...]:
    """What the kernels read of ``tab``'s tables besides the tables: the bands ``lo, hi``
    (:func:`_bands`), ``RH, RB, boff`` (:func:`_band_table`) and the rule's weight of each
    outcome cell ``wq : (Qb, Qr)`` (wb_r wr_q in float64).

    Cached by the identity of the arrays they are computed from (``RX``, ``wr``, ``wb``), and
    only while those are read-only: equal models share one set of tables (``seeker._tables``),
    so this runs once per process and set of parameters, not once per model (1.6 ms at K = 4,
    3.7 ms at K = 8, for each agent of each replicate), and a lookup is a dict probe and three
    identity tests. A table replaced or made writable (at any time) is computed afresh."""
    RX, wr, wb = tab.RX, tab.wr, tab.wb
    hit = _KERNEL_TABLES.get(id(RX))
    if hit is not None and hit[0] is RX and hit[1] is wr and hit[2] is wb:
        if not (RX.flags.writeable or wr.flags.writeable or wb.flags.writeable):
            return hit[3]
        del _KERNEL_TABLES[id(RX)]  # made writable since: it may have changed
    lo, hi = _bands(RX)
    out = (lo, hi, *_band_table(RX, lo, hi), np.outer(wb.astype(float), wr.astype(float)))
    if not (RX.flags.writeable or wr.flags.writeable or wb.flags.writeable):
        for a in out:
            a.setflags(write=False)
        while len(_KERNEL_TABLES) >= 8:  # the entries hold their tables: ids stay unique
            del _KERNEL_TABLES[next(iter(_KERNEL_TABLES))]
        _KERNEL_TABLES[id(RX)] = (RX, wr, wb, out)
    return out


@lru_cache(maxsize=64)
def _draw_plan(F: int, S: int, tail: int, n: tuple[int, ...]):
    """Where the conditioning outcomes of a decision are drawn, as :meth:`CellTables.draws`
    reads it (``segs : (G, 6)``, the number of uniforms, of draws), with the kernel's weight
    rows per level ``srows`` and their stride ``stride`` (``(M,)`` each), for ``F`` fixed poses,
    ``S`` samples, the tail ``tail`` and ``n`` nodes per level.

    The numpy path's order: the fixed poses' uniforms ``(F, S, 3)`` first (S draws at each,
    from the ancestors), then level j's ``(S_j, 3)`` for each level that has children, the same
    at each of its nodes, from every ``th``-th ancestor (``th = TAIL_THIN`` from the tail on:
    ``anc[::TAIL_THIN]``)."""
    M = len(n)
    start = np.cumsum([0, *n])
    segs = [(0, F, S, 1, 0, 3 * S)] if F else []
    ub, th, ns = 3 * F * S, 1, []
    for j in range(M - 1):
        if j + 1 == M - tail:
            th = TAIL_THIN
        ns.append(len(range(0, S, th)))  # len(anc[::th])
        segs.append((F + int(start[j]), F + int(start[j + 1]), ns[-1], th, ub, 0))
        ub += 3 * ns[-1]
    D = sum((r1 - r0) * k for r0, r1, k, *_ in segs)
    out = (
        np.array(segs, dtype=np.int64).reshape(-1, 6),
        np.array([S if F else 1, *ns], dtype=np.int64),
        np.array([TAIL_THIN if j + 1 == M - tail else 1 for j in range(M)], dtype=np.int64),
    )
    for a in out:
        a.setflags(write=False)
    return ub, D, *out


def _rb_draws(tab: CellTables, loc_all: Located, F: int, tr: _Tree, S, anc, rng, tail):
    """The conditioning outcomes of every located pose, ``(F + nodes, S)`` (the fixed poses'
    first, then each node's; a level without children and the samples a tail's level does not
    draw are 0), and the kernel's ``srows``, ``stride`` (:func:`_draw_plan`).

    Drawn by :meth:`CellTables.draws` in one pass from the same uniforms in the same order as
    the numpy path (one ``rng.random`` call for them all: a generator's doubles come one after
    the other whatever the calls' shapes, so the same values and the generator left in the same
    state); elementwise, so the outcomes of a pose do not depend on the poses drawn beside it,
    and the no-detection probabilities are taken at the ancestors only."""
    n_u, D, segs, srows, stride = _draw_plan(F, S, tail, tr.n)
    u = rng.random(n_u) if n_u else np.zeros(0)
    return tab.draws(loc_all, anc, u, segs, D, S), srows, stride


def _rb_compiled(
    tab: CellTables,
    W: np.ndarray,
    F: int,
    tr: _Tree,
    loc_all: Located,
    S: int,
    anc: np.ndarray,
    rng: np.random.Generator,
    tail: int,
) -> np.ndarray:
    """:func:`rb_information` by the compiled kernels :func:`_rb_marginals` and
    :func:`_rb_total`, from the located poses (the fixed ones first, then each level's nodes)
    and the conditioning ancestors ``anc``.

    The conditioning outcomes are drawn here (:func:`_rb_draws`) from the same uniforms in the
    same order as the numpy path (so the same outcomes and the generator left in the same
    state); the kernel evaluates eqs. 12-15 in float64 (``docs/performance.md``)."""
    Zall, srows, stride = _rb_draws(tab, loc_all, F, tr, S, anc, rng, tail)
    lo, hi, RH, RB, boff, wq = _kernel_tables(tab)
    i, jj = loc_all.i, loc_all.j  # (C-ordered: the rows' slices are too)
    buf, off, qa, qw, nw, side, roff, wcls, woff, nrow = _rb_marginals(
        np.ascontiguousarray(W, dtype=float),
        i[:F],
        jj[:F],
        Zall[:F],
        i[F:],
        jj[F:],
        Zall[F:],
        RH,
        RB,
        boff,
        tab.Qr,
        tab.BX,
        tab._Rf,
        tab._Bf,
        lo,
        hi,
        tab.L,
        tab._zero,
        tr.start,
        tr.par,
        srows,
        stride,
    )
    logbuf = np.maximum(buf, _TINY32)  # the floor _information puts under p before its log
    np.log(logbuf, out=logbuf)
    return _rb_total(
        buf, logbuf, off, qa, qw, nw, side, roff, wcls, woff, nrow, wq, tr.start, tr.inv
    )


_TINY32 = float(np.float32(1e-30))


@_jit.njit
def _rb_marginals(  # noqa: PLR0912, PLR0915 (one compiled loop: a kernel calls no lazy kernel)
    W, If, Jf, Zf, I, J, Z, RH, RB, boff, Qr, BX, Rf, Bf, lo, hi, L, zero, start, par, srows, stride
):
    """The level loop of :func:`rb_information` in float64 but for the logs of the marginals
    (numpy takes those, vectorized): over the table rows ``I, J : (nodes, N)`` (``If, Jf :
    (F, N)``: the fixed poses') and the drawn outcomes ``Z : (nodes, S)`` (``Zf : (F, S)``),
    ``RX`` read as :func:`_band_table` stores it (``RH``, ``RB``, ``boff``; ``Qr`` nodes).
    Level j's nodes are ``start[j]:start[j + 1]``, their parents ``par``, their weight rows
    ``srows[j]`` (a child's row s reads its parent's row ``s * stride[j]``, or row 0 of a
    parent with one row).

    A weight row is p(r | the outcomes drawn on its path), so rows whose drawn outcomes are
    equal at every pose of the path are equal, bit for bit: each node computes one *class* of
    equal rows once (in a paper run 58% of the rows are distinct). Returns, for every node,
    the outcome marginals p(r, q) of each class (eq. 15; flat, node p's block ``(qw[p], Qb,
    nw[p])`` at ``off[p]``, rss nodes ``qa[p]:qa[p] + qw[p]``), per class the no-detection
    mass and E[H(Z | R)] (``side : (classes of every node, 2)`` from ``roff[p]``), and the
    class of each of node p's ``nrow[p]`` rows (``wcls[woff[p]:woff[p] + nrow[p]]``).

    These are :func:`_information`'s, :meth:`CellTables.rows`'s and ``lik``'s formulas
    summed in another order: a marginal over the in-range particles only and, for each, over
    the rss nodes where its row has mass (:func:`_bands`; the terms left out are 0), and the
    conditioning weights carried as normalized products (eq. 19) rather than as logs. The
    marginal is summed grouped by bearing row, p(q, r) = sum_j Pb[j, r] T_j[q] with T_j[q] =
    sum over the particles n of row j of Pr[i_n, q] w_n: a particle costs band x rows
    multiply-adds instead of band x Qb x rows, and each bearing row of a node its particles'
    bands' union x Qb x rows (a paper run's node has ~150 particles in range on ~50 rows:
    0.42-0.44 of the multiply-adds; ``docs/performance.md``, "Sixth round").
    """
    N = W.size
    Qb = BX.shape[1] - 3
    F, P, Mlev = If.shape[0], I.shape[0], start.size - 1
    # -- the classes of equal rows, from the drawn outcomes alone ---------------------------
    S0 = srows[0]
    ru = np.empty(S0, dtype=np.int64)  # the root's rows: equal outcomes at every fixed pose
    rrep = np.empty(S0, dtype=np.int64)  # (a class's first row)
    nr = 0
    for s in range(S0):
        c = -1
        for u in range(nr):
            same = True
            for f in range(F):
                if Zf[f, s] != Zf[f, rrep[u]]:
                    same = False
                    break
            if same:
                c = u
                break
        if c < 0:
            rrep[nr] = s
            c = nr
            nr += 1
        ru[s] = c
    nrow = np.empty(P, dtype=np.int64)
    woff = np.zeros(P + 1, dtype=np.int64)
    coff = np.zeros(P + 1, dtype=np.int64)
    for lev in range(Mlev):
        for p in range(start[lev], start[lev + 1]):
            nrow[p] = srows[lev]
            woff[p + 1] = woff[p] + srows[lev]
            coff[p + 1] = coff[p] + (srows[lev + 1] if lev + 1 < Mlev else 0)
    wcls = np.empty(woff[P], dtype=np.int64)  # each node's weight rows' classes
    nw = np.empty(P, dtype=np.int64)  # and their number
    ccls = np.empty(coff[P], dtype=np.int64)  # each node's children's rows' classes
    crep = np.empty(coff[P], dtype=np.int64)  # (a class's first row)
    nc = np.zeros(P, dtype=np.int64)
    for lev in range(Mlev):
        for p in range(start[lev], start[lev + 1]):
            if lev == 0:
                wcls[woff[p] : woff[p + 1]] = ru
                nw[p] = nr
            else:
                q = start[lev - 1] + par[p]
                wcls[woff[p] : woff[p + 1]] = ccls[coff[q] : coff[q + 1]]
                nw[p] = nc[q]
            if lev + 1 < Mlev:  # a child's row: its parent's row class and the outcome
                for s in range(srows[lev + 1]):
                    sp = 0 if srows[lev] == 1 else s * stride[lev]
                    key = wcls[woff[p] + sp]
                    c = -1
                    for u in range(nc[p]):
                        r = crep[coff[p] + u]
                        rp = 0 if srows[lev] == 1 else r * stride[lev]
                        if Z[p, r] == Z[p, s] and wcls[woff[p] + rp] == key:
                            c = u
                            break
                    if c < 0:
                        c = nc[p]
                        crep[coff[p] + c] = s
                        nc[p] += 1
                    ccls[coff[p] + s] = c
    # -- the blocks' sizes: each node's band (the rss nodes some particle in range has mass at)
    qa = np.full(P, Qr, dtype=np.int64)
    qe = np.zeros(P, dtype=np.int64)
    for p in range(P):
        for n in range(N):
            i = I[p, n]
            if i != zero:
                qa[p] = min(qa[p], lo[i])
                qe[p] = max(qe[p], hi[i] + 1)
    qw = np.maximum(qe - qa, 0)
    off = np.zeros(P + 1, dtype=np.int64)
    roff = np.zeros(P + 1, dtype=np.int64)
    for p in range(P):
        off[p + 1] = off[p] + Qb * qw[p] * nw[p]
        roff[p + 1] = roff[p] + nw[p]
    buf = np.empty(off[P])  # every block written whole (from its accumulator, below)
    side = np.zeros((roff[P], 2))
    # the root's weights: W times the fixed poses' likelihoods of each class's outcomes
    V = np.empty((1, nr, N))
    for u in range(nr):
        for n in range(N):
            V[0, u, n] = max(W[n], 1e-300)
    for f in range(F):
        for u in range(nr):
            o = Zf[f, rrep[u]]
            a, b = o // L, o % L
            det = o < L * L
            mx = 0.0
            for n in range(N):
                i, j = If[f, n], Jf[f, n]
                # out of range (the zero row): a detection has likelihood 0, no detection 1
                if i == zero:
                    if det:
                        V[0, u, n] = 0.0
                elif det:
                    V[0, u, n] *= np.float64(Rf[i * L + a]) * Bf[j * L + b]
                else:
                    V[0, u, n] *= min(max(1.0 - np.float64(RH[i, 2]) * BX[j, 2], 0.0), 1.0)
                mx = max(mx, V[0, u, n])
            if mx > 0:  # rescaled (a row's scale cancels): no underflow over many poses
                rm = 1.0 / mx
                for n in range(N):
                    V[0, u, n] *= rm
    nd = np.empty(N)
    hc = np.empty(N)
    # eq. 15 grouped by bearing row: the in-range particles of a node sorted by their row j
    # (a counting sort, index order kept within a row), per row the rss-weight products
    # T[q, s] = sum_n Pr[i_n, q] w_n[s] over the rows' bands, then p(q, r) += Pb[j, r] T[q, s]
    gid = np.full(BX.shape[0], -1, dtype=np.int64)  # a row's group at this node, or -1
    gj = np.empty(N, dtype=np.int64)  # each group's bearing row
    gcnt = np.empty(N + 1, dtype=np.int64)  # its particles (then the groups' offsets)
    glo = np.empty(N, dtype=np.int64)  # its band: the union of its particles' bands
    ghi = np.empty(N, dtype=np.int64)
    gof = np.empty(N, dtype=np.int64)  # each in-range particle's group
    order = np.empty(N, dtype=np.int64)  # the in-range particles, group by group
    T = np.empty(Qr * srows.max())
    acc = np.empty(Qb * Qr * srows.max())  # a node's marginal, (Qb, qw, rows)
    sd0 = np.empty(srows.max())  # a node's side sums: no-detection mass, E[H(Z | R)]
    sd1 = np.empty(srows.max())
    for lev in range(Mlev):
        # the parents' normalized weights, particle-major, one row per class; below 1e-12
        # set to 0 (_normalize_rows)
        npar = V.shape[0]
        Wt = np.empty((npar, N, V.shape[1]))
        for k in range(npar):
            ncls = nr if lev == 0 else nc[start[lev - 1] + k]
            for u in range(ncls):
                tot = 0.0
                for n in range(N):
                    tot += V[k, u, n]
                # (by the reciprocal: numba's division tests for 0 at every element; a row of
                # zeros gives NaN, as the numpy path's log-weights of -inf do)
                rt = 1.0 / tot if tot > 0 else np.nan
                for n in range(N):
                    w = V[k, u, n] * rt
                    Wt[k, n, u] = 0.0 if w < 1e-12 else w
        last = lev == Mlev - 1
        cmax = 1
        for p in range(start[lev], start[lev + 1]):
            cmax = max(cmax, nc[p])
        Vc = np.empty((0 if last else start[lev + 1] - start[lev], cmax, N))
        for p in range(start[lev], start[lev + 1]):
            k = p - start[lev]
            pp = par[p] if lev > 0 else 0
            rows = nw[p]
            # the side sums in contiguous rows (side's (rows, 2) block strides by 2), the same
            # sums in the same order
            for s in range(rows):
                sd0[s] = 0.0
                sd1[s] = 0.0
            ng = 0
            for n in range(N):
                i, j = I[p, n], J[p, n]
                w = Wt[pp, n]
                if i == zero:  # out of range: no detection for certain (nd 1, Hc 0)
                    nd[n], hc[n] = 1.0, 0.0
                    for s in range(rows):
                        sd0[s] += w[s]
                    continue
                r2, b2 = np.float64(RH[i, 2]), np.float64(BX[j, 2])
                d = min(max(1.0 - r2 * b2, 0.0), 1.0)  # CellTables.rows: nd, Hc
                h = np.float64(RH[i, 1]) * BX[j, 0] + np.float64(BX[j, 1]) * RH[i, 0]
                h -= d * np.log(d) if d > 0 else 0.0
                nd[n], hc[n] = d, h
                for s in range(rows):
                    sd0[s] += w[s] * d
                    sd1[s] += w[s] * h
                g = gid[j]
                if g < 0:
                    g = ng
                    gid[j], gj[g], gcnt[g], glo[g], ghi[g] = g, j, 0, lo[i], hi[i]
                    ng += 1
                gcnt[g] += 1
                glo[g] = min(glo[g], lo[i])
                ghi[g] = max(ghi[g], hi[i])
                gof[n] = g
            # the counting sort: group g's particles at order[gcnt[g]:gcnt[g + 1]]
            cum = 0
            for g in range(ng):
                c = gcnt[g]
                gcnt[g] = cum
                cum += c
                gid[gj[g]] = -1
            gcnt[ng] = cum
            for n in range(N):
                if I[p, n] != zero:
                    g = gof[n]
                    order[gcnt[g]] = n
                    gcnt[g] += 1
            for g in range(ng - 1, 0, -1):
                gcnt[g] = gcnt[g - 1]
            gcnt[0] = 0
            wq_ = qw[p] * rows  # one bearing node's run of the accumulator
            a_ = acc[: Qb * wq_]
            for e in range(Qb * wq_):
                a_[e] = 0.0
            for g in range(ng):
                u0, uw = glo[g], (ghi[g] - glo[g] + 1) * rows
                tg = T[:uw]
                for e in range(uw):
                    tg[e] = 0.0
                for m in range(gcnt[g], gcnt[g + 1]):
                    n = order[m]
                    i = I[p, n]
                    w = Wt[pp, n]
                    for q in range(lo[i], hi[i] + 1):
                        pr = np.float64(RB[boff[i] + q])
                        tq = T[(q - u0) * rows : (q - u0 + 1) * rows]
                        for s in range(rows):
                            tq[s] += pr * w[s]
                # p(q, r) += Pb[j, r] T[q, s]: per bearing node one contiguous run
                j = gj[g]
                for r in range(Qb):
                    pb = np.float64(BX[j, 3 + r])
                    seg = acc[r * wq_ + (u0 - qa[p]) * rows : r * wq_ + (u0 - qa[p]) * rows + uw]
                    for e in range(uw):
                        seg[e] += pb * tg[e]
            for s in range(rows):
                side[roff[p] + s, 0] = sd0[s]
                side[roff[p] + s, 1] = sd1[s]
            # the block of node p is (qw, Qb, rows): the accumulator's runs put in place
            for q in range(qw[p]):
                for r in range(Qb):
                    at = off[p] + (q * Qb + r) * rows
                    dst = buf[at : at + rows]
                    src = acc[r * wq_ + q * rows : r * wq_ + (q + 1) * rows]
                    for s in range(rows):
                        dst[s] = src[s]
            if not last:  # the children's weights: the parent's times lik of each outcome
                for u in range(nc[p]):
                    s = crep[coff[p] + u]
                    sp = wcls[woff[p] + (0 if nrow[p] == 1 else s * stride[lev])]
                    o = Z[p, s]
                    a, b = o // L, o % L
                    det = o < L * L
                    mx = 0.0
                    for n in range(N):
                        v = V[pp, sp, n]
                        if not det:
                            v *= nd[n]
                        elif v != 0.0:  # (a weight of 0 stays 0: the tables are finite)
                            i = I[p, n]
                            # out of range (the zero row): a detection has likelihood 0
                            if i == zero:
                                v = 0.0
                            else:
                                v *= np.float64(Rf[i * L + a]) * Bf[J[p, n] * L + b]
                        Vc[k, u, n] = v
                        mx = max(mx, v)
                    if mx > 0:
                        rm = 1.0 / mx
                        for n in range(N):
                            Vc[k, u, n] *= rm
        V = Vc
    return buf, off, qa, qw, nw, side, roff, wcls, woff, nrow


@_jit.njit
def _rb_total(buf, logbuf, off, qa, qw, nw, side, roff, wcls, woff, nrow, wq, start, inv):
    """The candidates' information from :func:`_rb_marginals`'s marginals and their logs
    (``logbuf``: log max(p, 1e-30 as float32), as :func:`_information` floors p): each
    node's I = mean over its rows of H(Z) - E[H(Z | R)] (each row's value its class's, summed
    in row order), summed along each candidate's path (``inv[j]``: its node at level j).
    ``(C,)``."""
    Qb, P = wq.shape[0], qa.size
    info = np.empty(P)
    for p in range(P):
        ncls = nw[p]
        H = np.zeros(ncls)
        Mb = buf[off[p] : off[p + 1]].reshape((qw[p], Qb, ncls))
        Lb = logbuf[off[p] : off[p + 1]].reshape((qw[p], Qb, ncls))
        for q in range(qw[p]):
            for r in range(Qb):
                w = wq[r, qa[p] + q]
                for s in range(ncls):
                    H[s] += w * (Mb[q, r, s] * Lb[q, r, s])
        val = np.empty(ncls)
        for s in range(ncls):
            pnd = min(max(side[roff[p] + s, 0], 0.0), 1.0)
            val[s] = -(H[s] + (pnd * np.log(pnd) if pnd > 0 else 0.0)) - side[roff[p] + s, 1]
        acc = 0.0
        for s in range(nrow[p]):
            acc += val[wcls[woff[p] + s]]
        info[p] = acc / nrow[p]
    total = np.zeros(inv.shape[1])
    for lev in range(start.size - 1):
        for c in range(inv.shape[1]):
            total[c] += info[start[lev] + inv[lev, c]]
    return np.maximum(total, 0.0)


def exact_information(
    model: SeekerModel,
    X: np.ndarray,
    W: np.ndarray,
    fixed: np.ndarray,
    poses: np.ndarray,
    max_cells: float = 3e7,
) -> np.ndarray:
    """I(R; Z_cand | Z_fixed) by enumerating all joint outcomes, ``(C,)``.

    Exact for the particle belief. Outcomes impossible under every particle are pruned;
    raises ValueError when N times the joint outcome count exceeds ``max_cells``.
    """
    fixed = np.asarray(fixed, dtype=float).reshape(-1, 3)
    poses = np.asarray(poses, dtype=float)
    base = _joint_information(model, X, W, fixed, max_cells) if fixed.shape[0] else 0.0
    out = np.empty(poses.shape[0])
    for c in range(poses.shape[0]):
        out[c] = (
            _joint_information(model, X, W, np.concatenate([fixed, poses[c]]), max_cells) - base
        )
    return out


def _joint_information(
    model: SeekerModel, X: np.ndarray, W: np.ndarray, poses: np.ndarray, max_cells: float
) -> float:
    """I(R; Z_1..Z_m) = H(Z_1..Z_m) - sum_j H(Z_j | R) (measurements independent given r)."""
    P = model.outcome_probs(X, poses)  # (m, N, O)
    Hcond = float(np.sum(W * -xlogy(P, P).sum(-1)))
    J = W[:, None]
    for j in range(P.shape[0]):
        Pj = P[j][:, P[j].max(axis=0) > 1e-15]  # prune impossible outcomes
        if J.shape[1] * Pj.shape[1] * X.shape[0] > max_cells:
            raise ValueError("exact information is intractable here; use the rb estimator")
        J = (J[:, :, None] * Pj[:, None, :]).reshape(X.shape[0], -1)
    pz = J.sum(axis=0)
    return float(-xlogy(pz, pz).sum() - Hcond)
