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
    """The compiled locate (eq. 4's m and eq. 6's delta read at their grid rows) and sample
    (the conditioning outcomes' elementwise steps) give the numpy path's rows and outcomes
    bit for bit: a belief partly in range, headings at and about +-pi (delta's wrap), the
    uniforms per pose or shared by every pose."""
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
        out[mode] = (loc, [tab.sample(loc, anc, U) for U in Us])
    (loc_n, z_n), (loc_c, z_c) = out["numpy"], out["numba"]
    assert 0.2 < (loc_n.i < tab._zero).mean() < 0.8
    for a, b in [(loc_n.i, loc_c.i), (loc_n.j, loc_c.j), *zip(z_n, z_c, strict=True)]:
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert (z_n[0] < tab.L * tab.L).mean() > 0.1  # detections drawn, not only misses
