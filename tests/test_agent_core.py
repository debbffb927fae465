"""AgentCore's phases: each call in its phases only (UsageError otherwise), ticks increase,
the legal sequence runs; the packet comes with its wire bytes; a core from a given belief."""

from __future__ import annotations

import numpy as np
import pytest

from lmswarm.config import Scenario
from lmswarm.core.agent import AgentCore, Outgoing, Phase, UsageError
from lmswarm.estimation.filter import ParticleFilter
from lmswarm.wire.packets import Psi

K = 4
SMALL = Scenario().replace(
    filter={"particles": 60}, planner={"plan_particles": 30}, scenario={"n_steps": K}
)
S0 = {0: np.array([0.0, 0.0, 0.0, 200.0]), 1: np.array([100.0, 50.0, 1.0, 200.0])}


def _core(i: int = 0, sc: Scenario = SMALL, **kw) -> AgentCore:
    return AgentCore(i, sc, S0[i], 0, [0, 1], 0, S0, **kw)


def _to(phase: Phase) -> AgentCore:
    """A core brought to ``phase`` by legal calls."""
    ag = _core()
    steps = {
        Phase.IDLE: [],
        Phase.PLANNING: [lambda: ag.start_tick(0, None)],
        Phase.SENT: [lambda: ag.start_tick(0, None), ag.decide],
        Phase.BETWEEN: [lambda: ag.start_tick(0, None), ag.decide, ag.end_tick],
        Phase.REPORTING: [lambda: ag.start_tick(K, None)],
        Phase.DONE: [lambda: ag.start_tick(K, None), ag.report, ag.end_tick],
    }[phase]
    for f in steps:
        f()
    assert ag.phase is phase
    return ag


ILLEGAL = [
    (Phase.IDLE, "decide"),
    (Phase.IDLE, "propose"),
    (Phase.IDLE, "report"),
    (Phase.IDLE, "end_tick"),
    (Phase.IDLE, "waits_for"),
    (Phase.IDLE, "round"),
    (Phase.PLANNING, "start_tick"),
    (Phase.PLANNING, "report"),  # a planning tick sends a plan
    (Phase.PLANNING, "end_tick"),  # nothing sent yet
    (Phase.SENT, "decide"),  # one packet per tick
    (Phase.SENT, "propose"),
    (Phase.SENT, "start_tick"),
    (Phase.BETWEEN, "decide"),
    (Phase.BETWEEN, "end_tick"),
    (Phase.BETWEEN, "waits_for"),
    (Phase.REPORTING, "decide"),  # the final tick reports, it plans nothing
    (Phase.REPORTING, "propose"),
    (Phase.REPORTING, "end_tick"),
    (Phase.DONE, "start_tick"),
    (Phase.DONE, "report"),
    (Phase.DONE, "end_tick"),
]


@pytest.mark.parametrize(("phase", "call"), ILLEGAL, ids=[f"{p.name}-{c}" for p, c in ILLEGAL])
def test_each_illegal_call_raises_a_usage_error_naming_phase_and_call(phase, call):
    ag = _to(phase)
    args = (ag.k + 1, None) if call == "start_tick" else ()
    with pytest.raises(UsageError, match=rf"AgentCore\.{call}\(.*\) in phase {phase.name}"):
        getattr(ag, call)(*args)
    assert ag.phase is phase  # a refused call changes nothing


@pytest.mark.parametrize("k", [-1, 0, 3])
def test_ticks_must_increase(k):
    ag = _to(Phase.BETWEEN)  # tick 0 done
    ag.start_tick(3, None)
    ag.decide()
    ag.end_tick()
    with pytest.raises(UsageError, match=rf"start_tick\({k}\) after tick 3: ticks increase"):
        ag.start_tick(k, None)
    assert ag.k == 3 and ag.phase is Phase.BETWEEN


def test_no_tick_after_the_final_one():
    with pytest.raises(UsageError, match=rf"start_tick\({K + 1}\) after tick -1.*up to K = {K}"):
        _core().start_tick(K + 1, None)
    with pytest.raises(UsageError, match="ticks increase"):
        _core().start_tick(-1, None)


def test_legal_sequence_runs_and_packets_come_with_their_bytes():
    """Two cores in lockstep through every tick; receive is legal in every phase."""
    a, b = _core(0), _core(1)
    b.receive(Psi(0, 0, None, tuple(S0[0])))  # IDLE: an early packet is kept
    for k in range(K + 1):
        for ag in (a, b):
            ag.start_tick(k, None)
        out = []
        for ag in (a, b):
            o = ag.decide() if k < K else ag.report()
            assert isinstance(o, Outgoing) and o.psi.tick == k and o.psi.sender == ag.id
            assert o.data == ag.codec.encode(o.psi)  # the wire form of that very packet
            back = ag.codec.decode(o.data)  # (its state travels as float32)
            assert (back.tick, back.plan, back.seq) == (k, o.psi.plan, o.psi.seq)
            assert (len(o.psi.plan) == SMALL.planner.horizon) == (k < K)
            out.append(o)
        a.receive_bytes(out[1].data)
        b.receive_bytes(out[0].data)
        for ag in (a, b):
            ag.end_tick()
    assert a.phase is b.phase is Phase.DONE
    b.receive_bytes(out[0].data)  # DONE: a late duplicate is still counted, not an error
    assert b.duplicates == 2 and a.rejected == b.rejected == 0  # and a's tick 0, seen in IDLE
    assert [o.psi.seq for o in out] == [K, K]


def test_an_agent_may_join_at_a_later_tick():
    ag = _core(1)
    ag.start_tick(2, None)
    assert ag.decide().psi.tick == 2


def test_the_report_tick_waits_for_the_agents_before_it_in_order():
    """Whatever the coordination mode, the final tick's schedule is the chain of order."""
    s0 = {**S0, 2: np.array([-80.0, 20.0, 0.0, 200.0])}
    sc = SMALL.replace(planner={"coordination": "independent"})
    cores = {i: AgentCore(i, sc, s0[i], 0, [2, 0, 1], 0, s0) for i in s0}
    for c in cores.values():
        c.start_tick(K - 1, None)
    assert [c.waits_for() for c in cores.values()] == [set(), set(), set()]
    for c in cores.values():
        c.decide()
        c.end_tick()
        c.start_tick(K, None)
    assert {i: c.waits_for() for i, c in cores.items()} == {0: {2}, 1: {2, 0}, 2: set()}
    assert {i: c.round() for i, c in cores.items()} == {0: 1, 1: 2, 2: 0}


def test_a_core_from_a_given_belief_plans_on_it():
    sc = SMALL
    rng = np.random.default_rng(5)
    X = np.c_[rng.normal([300.0, 40.0], 20.0, (60, 2)), rng.uniform(5, 50, 60)]
    W = np.full(60, 1 / 60)
    ag0 = _core()

    def belief():
        return ParticleFilter.from_cloud(
            ag0.model, sc.filter, sc.prior, sc.dynamics.area, np.random.default_rng(0), X, W
        )

    a, b = _core(belief=belief()), _core(belief=belief())
    np.testing.assert_allclose(a.estimate()[0], W @ X[:, :2], rtol=1e-12)
    assert not np.allclose(a.estimate()[0], ag0.estimate()[0])  # not the default prior
    for ag in (a, b):
        ag.start_tick(1, None)
    plans = [a.propose() for _ in range(3)]  # repeatable within the tick
    assert a.phase is Phase.PLANNING and plans[0] == b.propose()
    assert len(plans[0]) == sc.planner.horizon


def _jacobi_run(early: bool) -> list[AgentCore]:
    """Three cores under jacobi, driven for K + 1 ticks; ``early``: agent 2 gets this tick's
    packets of 0 and 1 (in reverse order) before it plans, as a slower process would."""
    from lmswarm.model.world import World

    sc = SMALL.replace(scenario={"agents": 3}, planner={"coordination": "jacobi"})
    s0 = {0: S0[0], 1: S0[1], 2: np.array([-80.0, 40.0, 2.0, 200.0])}
    world = World(sc, 0, 0)
    cores = [AgentCore(i, sc, s0[i], 0, [0, 1, 2], 0, s0) for i in range(3)]
    for k in range(K + 1):
        for c in cores:
            c.start_tick(k, world.measure(c.id, k, c.s) if k else None)
        if k < K:
            out = [cores[0].decide(), cores[1].decide()]
            if early:
                for o in reversed(out):
                    cores[2].receive(o.psi)
            out.append(cores[2].decide())
        else:  # the report: the chain of order
            out = []
            for c in cores:
                for o in out:
                    c.receive(o.psi)
                out.append(c.report())
        for c in cores:
            for o in out:
                c.receive(o.psi)  # the rest (duplicates of what came early are counted)
            c.end_tick()
    return cores


def test_what_is_fused_when_does_not_depend_on_arrival_time():
    """Under jacobi nobody waits for this tick's plans: a peer's packet that came before an
    agent planned is held to the tick's end, so the batches, the plans and every float of
    the belief are those of a run where it came after."""
    late, early = _jacobi_run(False), _jacobi_run(True)
    assert early[2].duplicates - late[2].duplicates == 2 * K  # the early ones, again
    for a, b in zip(late, early, strict=True):
        assert a.fused == b.fused
        np.testing.assert_array_equal(a.s, b.s)
        Xa, Wa = a.belief.particles()
        Xb, Wb = b.belief.particles()
        np.testing.assert_array_equal(Xa, Xb)
        np.testing.assert_array_equal(Wa, Wb)
