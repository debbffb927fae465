"""The compiled pose loops (:mod:`lmswarm.model.dynamics_kernel`) against the numpy path, bit
for bit.

Every function that runs compiled where ``_jit.enabled()`` (``dynamics.rollout``, ``step``
of one state, ``rollout_poses``, ``horizon.candidate_plans``, ``search.macro_plans``) is
called on both paths in one process (``_jit.MODE`` monkeypatched) and the results compared
byte for byte, shape and dtype included: random states, and the edges where the two could
part (headings at and beyond +-pi, where the yaw wrap's remainder is zero or its operand
negative; signed zeros; positions on and beyond the area's edge; fuel at zero; starts with
no safe plan, where candidate_plans falls back).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lmswarm import _jit
from lmswarm.config import DynamicsConfig
from lmswarm.model.dynamics import all_sequences, rollout, rollout_poses, step
from lmswarm.planning.horizon import candidate_plans
from lmswarm.planning.search import macro_plans

pytestmark = pytest.mark.skipif(
    not _jit.available(), reason='numba is not installed (pip install "lmswarm[fast]")'
)

CFG = DynamicsConfig()
CFG2 = DynamicsConfig(v=12.0, dt=0.5, omega_deg=20.0, c=0.5, d=-3.0, area=300.0)
PI = math.pi
#: headings where the wrap pi - (pi - a) % 2 pi is at an edge: a remainder of (signed) zero,
#: a negative operand, the largest and smallest values either side of +-pi, far outside
EDGE_PHI = np.array(
    [
        PI,
        -PI,
        np.nextafter(PI, 0.0),
        np.nextafter(PI, 4.0),
        np.nextafter(-PI, 0.0),
        np.nextafter(-PI, -4.0),
        0.0,
        -0.0,
        3 * PI,
        -3 * PI,
        2 * PI,
        -2 * PI,
        PI - math.radians(15.0),  # a left turn lands on pi
        -PI + math.radians(15.0),
        1e-300,
        -1e-300,
        1e6,
        -1e6,
    ]
)


def both(monkeypatch, f, *args):
    """``f(*args)`` on the numpy path, then compiled."""
    out = []
    for mode in ("numpy", "numba"):
        monkeypatch.setattr(_jit, "MODE", mode)
        out.append(f(*args))
    return out


def assert_same_bits(want, got):
    """Equal arrays (or tuples of them): shape, dtype and every byte (signed zeros, NaN)."""
    if isinstance(want, tuple):
        assert isinstance(got, tuple) and len(got) == len(want)
        for w, g in zip(want, got, strict=True):
            assert_same_bits(w, g)
        return
    want, got = np.asarray(want), np.asarray(got)
    assert got.shape == want.shape and got.dtype == want.dtype
    assert got.tobytes() == want.tobytes()


def random_states(rng, n, cfg):
    """``(n, 4)`` states: inside, on and beyond the area's edge, edge headings, low fuel."""
    a = cfg.area
    s = np.column_stack(
        [
            rng.uniform(-1.2 * a, 1.2 * a, n),
            rng.uniform(-1.2 * a, 1.2 * a, n),
            rng.uniform(-PI, PI, n),
            rng.uniform(-2.0, 200.0, n),
        ]
    )
    k = rng.random((n, 4)) < 0.3  # some components at an edge
    s[:, 0] = np.where(k[:, 0], rng.choice([-a, a, -a + 1e-9, 0.0, -0.0], n), s[:, 0])
    s[:, 1] = np.where(k[:, 1], rng.choice([-a, a, a - 30.0, -0.0], n), s[:, 1])
    s[:, 2] = np.where(k[:, 2], rng.choice(EDGE_PHI, n), s[:, 2])
    s[:, 3] = np.where(k[:, 3], rng.choice([0.0, 1.0, 2.0, -0.0, 3.0], n), s[:, 3])
    return s


@pytest.mark.parametrize("cfg", [CFG, CFG2])
def test_rollout_is_the_numpy_paths_bit_for_bit(cfg, monkeypatch):
    """From one start (``(4,)``), one per candidate (``(C, 4)``) and a broadcast ``(1, 4)``,
    with action sequences of every length the planner uses, negative indices included."""
    rng = np.random.default_rng(11)
    for trial in range(400):
        C, T = int(rng.integers(1, 40)), int(rng.integers(1, 13))
        A = rng.integers(-3, 3, (C, T)) if trial % 7 == 0 else rng.integers(0, 3, (C, T))
        S = random_states(rng, C, cfg)
        s = (S[0], S, S[:1])[trial % 3]
        want, got = both(monkeypatch, rollout, s, A, cfg)
        assert_same_bits(want, got)
        assert got.flags.c_contiguous
        want, got = both(monkeypatch, rollout_poses, s, A, cfg)
        assert_same_bits(want, got)
        assert_same_bits(got, rollout(s, A, cfg)[:, :, :3].reshape(-1, 3))
    # one sequence as a 1-D array, a list, a list start
    for A in ([0, 1, 2, 2], np.array([2, 2, 1])):
        assert_same_bits(*both(monkeypatch, rollout, [1.0, 2.0, 3.0, 4.0], A, cfg))


def test_every_edge_heading_and_action(monkeypatch):
    """Each edge heading, each action, many steps: the wrap's zero remainders (+0, also from
    a -0 operand), negative operands and the values next to +-pi give the numpy path's bits."""
    s = np.column_stack(
        [np.zeros(EDGE_PHI.size), np.zeros(EDGE_PHI.size), EDGE_PHI, np.full(EDGE_PHI.size, 5.0)]
    )
    for a in (0, 1, 2):
        A = np.full((EDGE_PHI.size, 30), a)
        want, got = both(monkeypatch, rollout, s, A, CFG)
        assert_same_bits(want, got)
        assert np.all(np.abs(got[..., 2]) <= PI)
        for i in range(EDGE_PHI.size):
            assert_same_bits(*both(monkeypatch, step, s[i], a, CFG))
    # wrap(-0.0 + 0.0) is +0, wrap(pi) is pi, wrap(-pi) is pi: the numpy path's values
    got = rollout(np.array([0.0, 0.0, -0.0, 1.0]), [[0]], CFG)[0, 0, 2]
    assert got == 0.0 and math.copysign(1.0, got) == 1.0
    assert rollout(np.array([0.0, 0.0, -PI, 1.0]), [[0]], CFG)[0, 0, 2] == PI


@pytest.mark.parametrize("cfg", [CFG, CFG2])
def test_step_of_one_state_is_the_numpy_paths(cfg, monkeypatch):
    """``step`` of a ``(4,)`` state and one action (int or numpy integer) runs compiled; the
    batched forms and a bool action stay numpy; all give the numpy path's bits."""
    rng = np.random.default_rng(3)
    S = random_states(rng, 300, cfg)
    for i, s in enumerate(S):
        a = (i % 3, np.int64(i % 3), np.int32(2 - i % 3), -1 - i % 3)[i % 4]
        want, got = both(monkeypatch, step, s, a, cfg)
        assert_same_bits(want, got)
        assert got.shape == (4,)
        assert_same_bits(got, rollout(s, [[a]], cfg)[0, 0])
    A = np.arange(300) % 3
    assert_same_bits(*both(monkeypatch, step, S, A, cfg))
    assert_same_bits(*both(monkeypatch, step, S[0], True, cfg))


def test_an_action_out_of_range_raises_on_both_paths(monkeypatch):
    for mode in ("numpy", "numba"):
        monkeypatch.setattr(_jit, "MODE", mode)
        with pytest.raises(IndexError):
            rollout(np.zeros(4), [[0, 3]], CFG)
        with pytest.raises(IndexError):
            rollout(np.zeros(4), [[-4]], CFG)
        with pytest.raises(IndexError):
            step(np.zeros(4), 3, CFG)


@pytest.mark.parametrize("cfg", [CFG, CFG2])
def test_candidate_plans_are_the_numpy_paths(cfg, monkeypatch):
    """The compiled rollout with feasibility returns the numpy path's plans and states, the
    fallbacks included (no plan safe: those inside; none inside: all)."""
    rng = np.random.default_rng(7)
    seen = {"safe": 0, "inside": 0, "all": 0}
    S = random_states(rng, 600, cfg)
    S[:40, 3] = rng.uniform(-1.0, 3.5, 40)  # fuel for a plan or two, or none
    S[40:80, 0] = cfg.area + rng.uniform(-40.0, 60.0, 40)  # on the east wall and beyond
    S[40:80, 2] = rng.uniform(-0.5, 0.5, 40)  # facing it
    for i, s in enumerate(S):
        T = 1 + i % 6
        want, got = both(monkeypatch, candidate_plans, s, T, cfg)
        assert_same_bits(want, got)
        monkeypatch.setattr(_jit, "MODE", "numpy")
        from lmswarm.model.dynamics import feasible, inside

        states = rollout(s, all_sequences(T), cfg)
        if feasible(states, cfg).any():
            seen["safe"] += 1
        elif inside(states, cfg).all(axis=1).any():
            seen["inside"] += 1
        else:
            seen["all"] += 1
    assert min(seen.values()) > 5, seen


@pytest.mark.parametrize("cfg", [CFG, CFG2])
def test_macro_plans_are_the_numpy_paths(cfg, monkeypatch):
    """The search's macro-actions, states and masks, near walls and with little fuel."""
    rng = np.random.default_rng(9)
    S = random_states(rng, 200, cfg)
    cut = 0
    for i, s in enumerate(S):
        H = (1, 3, 20, 45)[i % 4]
        want, got = both(monkeypatch, macro_plans, s, H, cfg)
        assert_same_bits(want, got)
        assert got[0].flags.writeable  # the caller's own copy of the cached actions
        cut += bool(want[2].any() and not want[2].all())
    assert cut > 20  # masks cut by a wall or the fuel
