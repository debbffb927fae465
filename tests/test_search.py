"""Search objective: macro-actions, the first-detection value in closed form, and spreading."""

from __future__ import annotations

import numpy as np

from lmswarm.config import Scenario
from lmswarm.model.dynamics import inside
from lmswarm.model.seeker import SeekerModel
from lmswarm.planning.horizon import candidate_plans
from lmswarm.planning.search import (
    detection_probability,
    detection_time_value,
    detection_value,
    macro_plans,
    plan_search,
    prefix_keys,
)

SC = Scenario()
DYN = SC.dynamics
MODEL = SeekerModel(SC.seeker, SC.quantizer, SC.prior)


def test_macro_plans_cover_a_half_turn_each_way_and_stop_at_the_wall():
    s = np.array([900.0, 0.0, 0.0, 200.0])  # heading east, 100 units from the wall
    A, states, mask = macro_plans(s, 20, DYN)
    assert A.shape == (25, 20)  # straight, then 1..12 steps of each turn (12 x 15 = 180 deg)
    assert np.all(A[0] == 0)
    np.testing.assert_allclose(states[12, -1, 2] % (2 * np.pi), np.pi, atol=1e-9)  # U-turn
    assert not mask[0].all() and mask[0, 0]  # straight on leaves the area after 3 steps
    assert np.array_equal(mask, np.cumprod(inside(states, DYN), axis=1).astype(bool))


def test_detection_value_closed_form():
    """One particle, one candidate pose: V = pd (1 - pd_fixed) exactly."""
    X = np.array([[100.0, 0.0, 22.3]])
    W = np.ones(1)
    pose = np.array([[[0.0, 0.0, 0.0]]])  # 100 units away, looking at it
    fixed = np.array([[400.0, 300.0, np.pi]])
    pd = detection_probability(MODEL, X, pose[0])[0, 0]
    pf = detection_probability(MODEL, X, fixed)[0, 0]
    assert 0.1 < pd < 1 and 0 < pf < 1
    v = detection_value(MODEL, X, W, fixed, pose, np.ones((1, 1), dtype=bool))
    np.testing.assert_allclose(v, pd * (1 - pf), rtol=1e-6)
    assert detection_value(MODEL, X, W, fixed, pose, np.zeros((1, 1), dtype=bool))[0] == 0.0


def _two_clusters(rng, n=200):
    """Belief mass in two clusters, 750 units east and west of the origin."""
    cx = np.where(np.arange(n) % 2 == 0, 750.0, -750.0)
    X = np.column_stack([cx + rng.normal(0, 40, n), rng.normal(0, 40, n), np.full(n, 22.3)])
    return X, np.full(n, 1.0 / n)


def _heading(A_row, s):
    """Yaw after the first planned action: below the start yaw means a right turn."""
    from lmswarm.model.dynamics import step

    return step(s, A_row[0], DYN)[2]


def test_second_agent_searches_the_mass_the_first_leaves():
    """Two agents at the origin heading north, mass east and west out of their T-step reach:
    the first turns towards one cluster, the second, given the first's macro-action, towards
    the other (a coverage objective, so the swarm spreads instead of flying together)."""
    X, W = _two_clusters(np.random.default_rng(0))
    s = np.array([0.0, 0.0, np.pi / 2, 200.0])
    A, _ = candidate_plans(s, 3, DYN)
    c1 = plan_search(MODEL, X, W, s, A, np.empty((0, 3)), 20, DYN)
    assert c1 is not None and A[c1, 0] != 0  # it turns
    M, Ms, mask = macro_plans(s, 20, DYN)
    # the first agent's macro-action: the one starting with its plan that covers most mass
    v = detection_value(MODEL, X, W, np.empty((0, 3)), Ms[..., :3], mask)
    starts = np.all(M[:, :3] == A[c1], axis=1)
    first = Ms[np.flatnonzero(starts)[np.argmax(v[starts])], :, :3]
    c2 = plan_search(MODEL, X, W, s, A, first, 20, DYN)
    assert c2 is not None
    east1, east2 = (_heading(A[c], s) < np.pi / 2 for c in (c1, c2))
    assert east1 != east2


def test_search_gives_up_when_no_macro_action_reaches_any_mass():
    X = np.array([[900.0, 900.0, 22.3]])
    s = np.array([-900.0, -900.0, np.pi, 200.0])
    A, _ = candidate_plans(s, 3, DYN)
    assert plan_search(MODEL, X, np.ones(1), s, A, np.empty((0, 3)), 5, DYN) is None


def test_detection_time_value_closed_form():
    """One particle, a 2-step candidate and one 2-step fixed plan: V = (1/2) sum_t Q_t (1 - M_t)
    with Q_t, M_t the fixed plan's and the candidate's no-detection probabilities to step t."""
    X = np.array([[100.0, 0.0, 22.3]])
    cand = np.array([[[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]]])
    fixed = np.array([[400.0, 300.0, np.pi], [380.0, 280.0, np.pi]])
    p = detection_probability(MODEL, X, cand[0])[:, 0]
    f = detection_probability(MODEL, X, fixed)[:, 0]
    Q = np.cumprod(1 - f)
    M = np.cumprod(1 - p)
    v = detection_time_value(MODEL, X, np.ones(1), fixed, cand, np.ones((1, 2), dtype=bool), 2)
    np.testing.assert_allclose(v, 0.5 * np.sum(Q * (1 - M)), rtol=1e-6)
    # with a single step it is the detection value
    one = detection_time_value(
        MODEL, X, np.ones(1), fixed[:1], cand[:, :1], np.ones((1, 1), bool), 1
    )
    np.testing.assert_allclose(
        one, detection_value(MODEL, X, np.ones(1), fixed[:1], cand[:, :1], np.ones((1, 1), bool))
    )


def test_soonest_takes_the_nearer_mass_detection_the_larger():
    """Mass 40% 650 units west and 60% 1000 units east of an agent heading north: within 20
    steps both are in reach, so "detection" turns east (more mass), "soonest" west (the
    expected first detection is earlier there)."""
    rng = np.random.default_rng(1)
    n = 200
    west = np.arange(n) < 0.4 * n
    cx = np.where(west, -650.0, 1000.0)
    X = np.column_stack([cx + rng.normal(0, 30, n), rng.normal(0, 30, n), np.full(n, 22.3)])
    W = np.full(n, 1.0 / n)
    s = np.array([0.0, -200.0, np.pi / 2, 200.0])
    dyn = Scenario().replace(dynamics={"area": 1500.0}).dynamics
    A, _ = candidate_plans(s, 3, dyn)
    none = np.empty((0, 3))
    c_det = plan_search(MODEL, X, W, s, A, none, 20, dyn)
    c_soon = plan_search(MODEL, X, W, s, A, none, 20, dyn, objective="soonest")
    assert _heading(A[c_det], s) < np.pi / 2  # right turn: east
    assert _heading(A[c_soon], s) > np.pi / 2  # left turn: west


def test_certain_detection_gives_a_finite_log_miss_without_a_warning():
    """FOV 180: an emitter 10 units ahead is detected for certain in float32 (pd == 1.0, where
    a cap of 1 - 1e-12 is 1.0 again): the log-miss is the float32 cap's, finite, and the values
    stay finite and in [0, 1], with no RuntimeWarning (the test suite turns warnings into errors
    here)."""
    import warnings

    from lmswarm.planning.search import _log_miss

    sc = Scenario().replace(seeker={"fov_deg": 180.0})
    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    X = np.array([[10.0, 0.0, 22.3], [595.0, 0.0, 22.3]])  # certain, and near the range edge
    poses = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    pd = detection_probability(model, X[:1], poses)
    assert pd.dtype == np.float32 and np.all(pd == 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lm = _log_miss(model, X, poses)
        v = detection_value(
            model, X, np.full(2, 0.5), poses[:1], poses[None], np.ones((1, 2), bool)
        )
        vt = detection_time_value(
            model, X, np.full(2, 0.5), poses[:1], poses[None], np.ones((1, 2), bool), 1
        )
    assert np.all(np.isfinite(lm))
    cap = np.log1p(-np.nextafter(np.float32(1), np.float32(0)))
    np.testing.assert_array_equal(lm[:, 0], cap)  # the certain detections: the cap, not -inf
    pd_far = detection_probability(model, X[1:], poses)[:, 0]
    assert np.all(pd_far < 1)
    np.testing.assert_array_equal(lm[:, 1], np.log1p(-pd_far))  # the others as before
    assert np.all(np.isfinite(v)) and np.all((v >= 0) & (v <= 1))
    assert np.all(np.isfinite(vt)) and np.all((vt >= 0) & (vt <= 1))


def test_the_search_computes_each_shared_pose_once_with_the_same_values():
    """Macro-actions turning j steps share their first j poses (:func:`prefix_keys`): equal
    keys are equal poses bit for bit, and both values computed once per distinct pose are the
    values computed at every pose, bit for bit (a cloud partly in reach, a wall cutting some
    macro-actions short, peers' poses fixed)."""
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-1000, 1000, (300, 2)), rng.uniform(5, 100, 300)])
    W = rng.dirichlet(np.ones(300))
    for s in (np.array([700.0, -100.0, 0.3, 200.0]), np.array([-100.0, -800.0, -2.0, 200.0])):
        M, states, mask = macro_plans(s, 20, DYN)
        keys = prefix_keys(M)
        _, first, inv = np.unique(keys.ravel(), return_index=True, return_inverse=True)
        poses = states[..., :3].reshape(-1, 3)
        assert np.array_equal(poses[first][inv.ravel()], poses)
        assert first.size < 0.8 * keys.size
        assert not mask.all()
        fixed = states[3, :, :3]
        args = (MODEL, X, W, fixed, states[..., :3], mask)
        assert np.array_equal(detection_value(*args, keys=keys), detection_value(*args))
        a, b = detection_time_value(*args, 20, keys=keys), detection_time_value(*args, 20)
        assert np.array_equal(a, b)
