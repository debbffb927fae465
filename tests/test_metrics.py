"""The Fisher information of the quantized measurement (the CRB's input, eq. 21)."""

from __future__ import annotations

import numpy as np
import pytest

from lmswarm.config import Scenario
from lmswarm.estimation import metrics
from lmswarm.model.seeker import SeekerModel


def _fisher_every_outcome(model: SeekerModel, r: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """The definition: sum over all L^2 + 1 outcomes o of dP_o dP_o^T / P_o, ``(M, 3, 3)``."""
    steps = np.array([1e-3, 1e-3, 1e-5 * r[2]])
    Rs = np.repeat(r[None], 7, axis=0)
    for k in range(3):
        Rs[1 + 2 * k, k] += steps[k]
        Rs[2 + 2 * k, k] -= steps[k]
    P = model.outcome_probs(Rs, poses)  # (M, 7, L^2 + 1)
    dP = np.stack([(P[:, 1 + 2 * k] - P[:, 2 + 2 * k]) / (2 * steps[k]) for k in range(3)], -1)
    p = P[:, 0]
    inv = np.where(p > 1e-14, 1.0 / np.where(p > 1e-14, p, 1.0), 0.0)
    return np.einsum("mo,moi,moj->mij", inv, dP, dP)


@pytest.mark.parametrize("bits", [1, 2, 4, 6])
def test_factored_fisher_information_equals_the_sum_over_every_outcome(bits):
    sc = Scenario().replace(quantizer={"bits": bits})
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    r = np.array([*sc.scenario.target, sc.scenario.alpha])
    rng = np.random.default_rng(3)
    # poses around the emitter: in range and in the field of view, at its edge, and beyond
    d = rng.uniform(50.0, 800.0, 60)
    phi = rng.uniform(-np.pi, np.pi, 60)
    yaw = phi + np.pi + rng.normal(0.0, 0.8, 60)  # facing the emitter, give or take
    poses = np.column_stack([r[0] + d * np.cos(phi), r[1] + d * np.sin(phi), yaw])
    J = metrics.fisher_information(model, r, poses)
    ref = _fisher_every_outcome(model, r, poses)
    assert J.shape == (60, 3, 3)
    assert np.abs(ref).max() > 0  # some poses carry information
    np.testing.assert_allclose(J, ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())
    np.testing.assert_allclose(J, J.transpose(0, 2, 1), atol=1e-12 * np.abs(ref).max())
