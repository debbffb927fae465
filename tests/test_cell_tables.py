"""The planner's tables (:class:`~lmswarm.model.seeker.CellTables`) on the paths that skip work:
the same values bit for bit as the dense form they replace."""

from __future__ import annotations

import numpy as np
import pytest

from lmswarm import _jit
from lmswarm.config import Scenario
from lmswarm.model.seeker import SeekerModel
from tests.test_seeker import assert_locate_paths_agree


@pytest.mark.parametrize("bits", [4, 8])
def test_locate_of_a_belief_mostly_in_range_reads_what_the_dense_form_reads(bits, monkeypatch):
    """Most pairs in range (a belief wholly within reach): locate still computes the pairs in
    range only, once their squared distances are known, and gives the rows, no-detection
    probabilities, draws, likelihoods and information of the dense form, bit for bit."""
    sc = Scenario().replace(quantizer={"bits": bits})
    tab = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    rng = np.random.default_rng(11)
    X = np.column_stack([rng.uniform(-150, 150, (200, 2)), rng.uniform(5, 100, 200)])
    poses = np.column_stack([rng.uniform(-450, 450, (27, 2)), rng.uniform(-np.pi, np.pi, 27)])
    assert_locate_paths_agree(tab, X, poses, rng, monkeypatch, share=(0.8, 1.0))


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
@pytest.mark.parametrize("bits", [1, 4, 8])
def test_compiled_locate_and_sample_are_the_numpy_paths_bit_for_bit(bits, monkeypatch):
    """The compiled locate (eq. 4's m and eq. 6's delta read at their grid rows), sample
    (the conditioning outcomes' elementwise steps) and no_detection give the numpy path's
    rows, outcomes and float32 probabilities bit for bit: a belief partly in range, headings
    at and about +-pi (delta's wrap), the uniforms per pose or shared by every pose."""
    sc = Scenario().replace(quantizer={"bits": bits})
    tab = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    rng = np.random.default_rng(bits)
    X = np.column_stack([rng.uniform(-400, 400, (200, 2)), rng.uniform(5, 100, 200)])
    poses = np.column_stack([rng.uniform(-450, 450, (40, 2)), rng.uniform(-np.pi, np.pi, 40)])
    poses[:8, 2] = [np.pi, -np.pi, np.nextafter(np.pi, 0), 3.0, -3.0, 0.0, 1e-17, -1e-17]
    anc, Us = np.sort(rng.integers(0, 200, 16)), (rng.random((40, 16, 3)), rng.random((1, 16, 3)))
    out = {}
    for mode in ("numpy", "numba"):
        monkeypatch.setattr(_jit, "MODE", mode)
        loc = tab.locate(X, poses)
        out[mode] = (loc, [tab.sample(loc, anc, U) for U in Us], tab.no_detection(loc))
    (loc_n, z_n, nd_n), (loc_c, z_c, nd_c) = out["numpy"], out["numba"]
    assert 0.2 < (loc_n.i < tab._zero).mean() < 0.8 and 0 < nd_n.min() < 0.5
    pairs = [(loc_n.i, loc_c.i), (loc_n.j, loc_c.j), (nd_n, nd_c), *zip(z_n, z_c, strict=True)]
    for a, b in pairs:
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert (z_n[0] < tab.L * tab.L).mean() > 0.1  # detections drawn, not only misses


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
def test_compiled_pairs_in_range_are_in_range_s(monkeypatch):
    """locate's one pass over the pairs (cell_kernels.near_gain) finds the pairs
    SeekerModel.in_range finds, in its order, with its dx, dy bit for bit (pairs within
    1e-10 of the range's edge included, where it takes hypot), and eq. 4's g / alpha from the
    root of the squared distance, within locate_rows' bound of the one from in_range's."""
    from lmswarm.model import cell_kernels as ck

    sc = Scenario()
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    rng = np.random.default_rng(5)
    X = np.column_stack([rng.uniform(-700, 700, (300, 2)), rng.uniform(5, 100, 300)])
    R = float(sc.seeker.range_max)
    X[:4, :2] = [[R, 0.0], [0.0, -R], [np.nextafter(R, 0), 0.0], [R * 0.6, R * 0.8]]
    theta = rng.uniform(-np.pi, np.pi, 40)  # 40 more within 1e-10 of the edge
    X[4:44, :2] = (R + rng.uniform(-1e-10, 1e-10, 40))[:, None] * np.column_stack(
        [np.cos(theta), np.sin(theta)]
    )
    poses = np.column_stack([rng.uniform(-300, 300, (30, 2)), rng.uniform(-np.pi, np.pi, 30)])
    poses[0] = 0.0
    monkeypatch.setattr(_jit, "MODE", "numpy")
    k, dist, dx, dy = model.in_range(X, poses)
    kc, u, dxc, dyc = ck.near_gain(X, poses, R, (R * R) * (1.0 + 1e-9))
    assert 0.2 < k.size / (300 * 30) < 0.8 and 2 in k and 0 not in k
    assert 5 <= np.isin(np.arange(4, 44), k).sum() <= 35  # edge pairs either side
    for a, b in [(kc, k), (dxc, dx), (dyc, dy)]:
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    alpha = X[k % 300, 2]
    exact = (R - dist) / alpha
    # the root within 4 ulp of hypot's distance (at most 600), so g / alpha within
    # 2^-51 R / alpha of the exact one, and its own roundings
    assert np.all(np.abs(u - exact) <= 2.0**-51 * R / alpha + 2 * np.spacing(exact))
    assert (u != exact).any()  # the root is not hypot (so the next test's margin is needed)


def _at_grid_edges(tab, R, rng, n, spread=3e-11):
    """``n`` particles seen from the pose 0 whose exact grid position t = m inv_hm + 1/2
    (hypot's distance, numpy's log1p) lies within about ``spread`` of an integer: m chosen
    at a grid edge, the distance that gives it, a random bearing and alpha."""
    c = tab.model.cfg
    alpha = rng.uniform(5, 100, n)
    reach = c.mu * np.log10(1 + R / alpha) * tab._inv_hm  # m's grid position at d = 0
    t = np.floor(rng.uniform(1, reach - 1) + 0.5) + rng.uniform(-spread, spread, n)
    m = (t - 0.5) / tab._inv_hm
    d = R - alpha * np.expm1(m * np.log(10.0) / c.mu)  # eq. 4 inverted, d = R - g
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([d * np.cos(theta), d * np.sin(theta), alpha])


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
@pytest.mark.parametrize("bits", [4, 8])
def test_compiled_locate_at_the_grid_edges_is_the_numpy_path(bits, monkeypatch):
    """Particles whose m lies within about 3e-11 or 1e-6 of a grid row's edge: the compiled
    locate (g / alpha from the root of the squared distance) gives numpy's rows bit for bit,
    those within its bound of an edge taken from hypot's distance (all of the first, some of
    the second); so does it with every pair so taken (the margin made huge), and without any
    so taken some rows differ (the margin is what keeps them equal)."""
    from lmswarm.model import cell_kernels as ck

    sc = Scenario().replace(quantizer={"bits": bits})
    tab = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    R = float(sc.seeker.range_max)
    rng = np.random.default_rng(bits + 3)
    X = np.concatenate([_at_grid_edges(tab, R, rng, 10_000, s) for s in (3e-11, 1e-6)])
    poses = np.zeros((1, 3))
    monkeypatch.setattr(_jit, "MODE", "numpy")
    ref = tab.locate(X, poses)
    assert (ref.i < tab._zero - 1).all()
    monkeypatch.setattr(_jit, "MODE", "numba")
    for margin in (ck.MARGIN, 1e12):
        monkeypatch.setattr(ck, "MARGIN", margin)
        loc = tab.locate(X, poses)
        np.testing.assert_array_equal(loc.i, ref.i)
        np.testing.assert_array_equal(loc.j, ref.j)
    monkeypatch.setattr(ck, "MARGIN", 0.0)
    assert (tab.locate(X, poses).i != ref.i).sum() >= 1


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
@pytest.mark.parametrize("bits", [1, 4, 8])
def test_draws_of_many_groups_at_once_are_sample_s_of_each(bits, monkeypatch):
    """CellTables.draws (groups of poses, each with its uniforms and every th-th ancestor,
    drawn in one pass) gives, group by group, the outcomes of the numpy path's sample of that
    group, bit for bit: uniforms per pose or shared by a group's poses, ancestors thinned,
    rows drawing fewer outcomes than others (0 past theirs) and rows drawing none."""
    sc = Scenario().replace(quantizer={"bits": bits})
    tab = SeekerModel(sc.seeker, sc.quantizer, sc.prior).tables()
    rng = np.random.default_rng(bits + 10)
    X = np.column_stack([rng.uniform(-400, 400, (200, 2)), rng.uniform(5, 100, 200)])
    poses = np.column_stack([rng.uniform(-450, 450, (30, 2)), rng.uniform(-np.pi, np.pi, 30)])
    loc = tab.locate(X, poses)
    S, anc = 16, np.sort(rng.integers(0, 200, 16))
    # (r0, r1, ns, th, ub, us): 4 poses with uniforms each, 6 sharing theirs, 8 thinned by 4
    # sharing theirs, 2 thinned by 3 with uniforms each; rows 20-29 draw nothing
    segs = np.array(
        [
            [0, 4, 16, 1, 0, 48],
            [4, 10, 16, 1, 192, 0],
            [10, 18, 4, 4, 240, 0],
            [18, 20, 6, 3, 252, 18],
        ]
    )
    u = rng.random(252 + 2 * 18)
    D = int(((segs[:, 1] - segs[:, 0]) * segs[:, 2]).sum())
    Z = tab.draws(loc, anc, u, segs, D, S)
    assert Z.shape == (30, S) and Z.dtype == np.int64
    monkeypatch.setattr(_jit, "MODE", "numpy")
    for r0, r1, ns, th, ub, us in segs:
        a = anc[::th][:ns]
        U = u[ub : ub + (us if us else 3 * ns) * (r1 - r0 if us else 1)].reshape(-1, ns, 3)
        expect = tab.sample(loc.take(slice(r0, r1)), a, U)
        np.testing.assert_array_equal(Z[r0:r1, :ns], expect)
        assert not Z[r0:r1, ns:].any()
    assert not Z[20:].any() and (Z[:20] < tab.L * tab.L).any()


@pytest.mark.skipif(not _jit.available(), reason="numba is not installed")
@pytest.mark.parametrize("fov_deg, t_df", [(60.0, 3.0), (180.0, 1.5)])
def test_compiled_G_inverse_is_np_interp_bit_for_bit(fov_deg, t_df, monkeypatch):
    """SeekerModel.G_inverse compiled (cell_kernels.inverse_interp: a bisection within the
    bucket of y) is np.interp(y, Gx, Gx_grid) bit for bit: on 10^6 uniform values over and
    beyond G's range, at every table point, its neighbours either side and the midpoints,
    at the ends, +-0, +-inf and NaN, and on the draws' own arguments (G0 + u (G1 - G0))."""
    sc = Scenario().replace(seeker={"fov_deg": fov_deg, "t_df": t_df})
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    xp = model._Gx
    assert model._G_index is not None  # the table does not descend
    rng = np.random.default_rng(17)
    tab = model.tables()
    at = rng.integers(0, tab._delta_row[0].size, 50_000)  # rows of delta, G(-+fov - delta)
    G0, G1 = tab._delta_row[1][at], tab._delta_row[2][at]
    specials = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1.0, 2.0, -1.0, xp[0], xp[-1], 0.5]
    ys = [
        rng.uniform(-1.3, 2.3, 1_000_000),
        xp,
        np.nextafter(xp, np.inf),
        np.nextafter(xp, -np.inf),
        (xp[1:] + xp[:-1]) / 2,
        np.array(specials),
        G0 + rng.random(G0.size) * (G1 - G0),
    ]
    monkeypatch.setattr(_jit, "MODE", "numba")
    for y in ys:
        got, expect = model.G_inverse(y), np.interp(y, xp, model._Gx_grid)
        assert got.dtype == expect.dtype and got.shape == expect.shape
        np.testing.assert_array_equal(got, expect)  # NaN where NaN
        same = np.isnan(expect) | (got.view(np.int64) == expect.view(np.int64))
        assert same.all()  # the sign of a zero too
    y2 = ys[-1][:600].reshape(20, 30)  # any shape
    np.testing.assert_array_equal(model.G_inverse(y2), np.interp(y2, xp, model._Gx_grid))


@pytest.mark.parametrize("bits", [4, 8])
def test_equal_models_share_their_derived_arrays_read_only(bits):
    """Equal models share G's extended table, the outcomes' cells and the tables' rows for
    sample (one read-only copy each, made once); a model of other parameters has its own. The
    shared arrays are what each model's own construction makes, value for value."""
    sc = Scenario().replace(quantizer={"bits": bits})
    m1, m2 = (SeekerModel(sc.seeker, sc.quantizer, sc.prior) for _ in range(2))
    t1, t2 = m1.tables(), m2.tables()
    shared = [
        (m1._Gx, m2._Gx),
        (m1._Gx_grid, m2._Gx_grid),
        *zip(m1._cells, m2._cells, strict=True),
        (t1._m_row, t2._m_row),
        (t1._lo_row, t2._lo_row),
        (t1._Rd, t2._Rd),
        *zip(t1._delta_row, t2._delta_row, strict=True),
    ]
    for a, b in shared:
        assert a is b and not a.flags.writeable
    for a, b in zip(m1._cells, m2._outcome_cells(), strict=True):
        np.testing.assert_array_equal(a, b)
    made = t2._sample_rows()
    for a, b in zip((t1._Rd, t1._Bd, t1._m_row, t1._lo_row), made[:4], strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    for a, b in zip(t1._delta_row, made[4], strict=True):
        np.testing.assert_array_equal(a, b)
    other = sc.replace(seeker={"fov_deg": 45.0})
    m3 = SeekerModel(other.seeker, other.quantizer, other.prior)
    assert m3._cells[2] is not m1._cells[2] and m3.tables()._delta_row[1] is not t1._delta_row[1]
