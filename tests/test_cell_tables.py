"""The planner's tables (:class:`~lmswarm.model.seeker.CellTables`) on the paths that skip work:
the same values bit for bit as the dense form they replace."""

from __future__ import annotations

import numpy as np
import pytest

from lmswarm.config import Scenario
from lmswarm.model import seeker
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.information import _information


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
    anc, U = rng.integers(0, 200, 16), rng.random((27, 16, 3))
    out = []
    for sparse in (False, True):
        monkeypatch.setattr(seeker, "_SPARSE_MIN", 0 if sparse else 10**12)
        loc = tab.locate(X, poses)
        z = tab.sample(loc, anc, U)
        out.append(
            (loc, tab.rows(loc, tab.reached(loc)), tab.no_detection(loc), z, tab.lik(loc, z))
        )
    (dense, *rest_d), (sparse, *rest_s) = out
    np.testing.assert_array_equal(sparse.i, dense.i)
    inr = dense.i < tab._zero
    assert 0.8 < inr.mean() < 1.0
    np.testing.assert_array_equal(sparse.j[inr], dense.j[inr])
    (rows_d, nd_d, z_d, lik_d), (rows_s, nd_s, z_s, lik_s) = rest_d, rest_s
    np.testing.assert_array_equal(rows_s[1][inr], rows_d[1][inr])  # Pb, read only in range
    for x, y in zip(
        (rows_d[0], *rows_d[2:], nd_d, z_d, lik_d),
        (rows_s[0], *rows_s[2:], nd_s, z_s, lik_s),
        strict=True,
    ):
        np.testing.assert_array_equal(x, y)
    W = rng.random((27, 16, 200)).astype(np.float32)
    cols = tab.reached(dense)
    info = [_information(W, *r, tab.wr[cols], tab.wb) for r in (rows_d, rows_s)]
    np.testing.assert_array_equal(info[0], info[1])
