"""The planner's tables (:class:`~lmswarm.model.seeker.CellTables`) on the paths that skip work:
the same values bit for bit as the dense form they replace."""

from __future__ import annotations

import numpy as np
import pytest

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
