"""The trigger of ``semantic`` for followers that hold, to 1e-6 of the expected saving, and the edges of the
keep-alive and the reference policy (found by the mutation pass of issue 17: mutants of the saving's reference
terms, of the keep-alive's plumbing and of the reference policy's defaults passed ``test_semantic_hold.py``).

Oracle: :class:`test_semantic_hold.Oracle` (the expected cost J evaluated directly).
"""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from groundstation.policies import Decision
from groundstation.policies.semantic_hold import HoldSemanticPolicy, KeepAlive, ReferencePolicy
from test_semantic_hold import Oracle, hold_context, observation


@pytest.mark.parametrize("setpoint", ["position", "free"])
def test_each_follower_is_served_exactly_when_its_saving_beats_p_on(setpoint):
    """P_on 1e-6 below follower k's saving J_0 - J(u*) (computed with P_on = 0) serves it, 1e-6 above does not."""
    ctx = hold_context(setpoint)
    obs = observation(ctx, 0, 1)
    held = np.zeros((3, 9))
    held[:, :3] = obs.x[:, :3]
    oracle = Oracle(ctx, obs, held, np.full(3, 0.3), setpoint)
    saving = np.array([oracle.j0(k) - oracle.cost(k, oracle.best(k)) for k in range(3)])
    assert np.all(saving > 0)
    for k in range(3):
        for factor, served in ((1 - 1e-6, True), (1 + 1e-6, False)):
            dec = HoldSemanticPolicy(hold_context(setpoint, p_on=factor * saving[k])).decide(obs)
            assert bool(dec.delta[k]) is served, (k, factor)
            assert dec.delta.dtype == bool


def test_two_followers_with_their_own_budgets_have_a_queue_each():
    """Per follower with M = 2: each queue is charged with its own follower's power."""
    ctx = hold_context(power={"scope": "per_follower", "average_dbw": -3.0, "queue_v": 4.0}, followers=2)
    pol = HoldSemanticPolicy(ctx)
    d = pol.decide(observation(ctx, 0, 2))
    spent = np.sum(d.u ** 2, 1)
    np.testing.assert_allclose(pol.queue, np.maximum(spent - 10 ** -0.3, 0.0), rtol=1e-12)
    assert pol.queue.shape == (2,) and pol.queue[0] != pol.queue[1]


def test_the_keep_alive_passes_the_inner_decision_through_and_can_be_copied():
    """Before any follower is due, KeepAlive's decision is the inner policy's; it shows the inner name; restart
    before the first decision leaves a policy that holds nothing yet alone; a copy works (no recursion into inner)."""
    ctx = hold_context()
    obs = observation(ctx, 0, 3)
    ka = KeepAlive(HoldSemanticPolicy(ctx), 50, True, 3)
    assert ka.name == "semantic"
    ka.restart(0, np.zeros(9), 0)
    assert ka.inner.held is None
    d, ref = ka.decide(obs), HoldSemanticPolicy(ctx).decide(obs)
    np.testing.assert_array_equal(d.delta, ref.delta)
    np.testing.assert_array_equal(d.u, ref.u)
    twin = copy.copy(ka)
    assert twin.inner is ka.inner and twin.keepalives == 0


class Once:
    """Transmits u to every follower in slot 0, then never."""

    name = "once"

    def __init__(self, u):
        self.u = u

    def decide(self, obs):
        m = self.u.shape[0]
        if obs.slot == 0:
            return Decision(np.ones(m, dtype=bool), self.u.copy())
        return Decision(np.zeros(m, dtype=bool), np.zeros_like(self.u))


def test_a_keep_alive_for_followers_that_do_not_hold_is_zero_even_after_a_transmission():
    """Followers that do not hold take silence as zero input: the keep-alive after slot 0's transmission sends 0."""
    ctx = hold_context()
    u0 = np.random.default_rng(4).standard_normal((3, ctx.n_t))
    ka = KeepAlive(Once(u0), 2, False, 3)
    assert ka.decide(observation(ctx, 0, 5)).delta.all()
    assert not ka.decide(observation(ctx, 1, 6)).delta.any()
    d = ka.decide(observation(ctx, 2, 7))
    assert d.delta.all() and np.all(d.u == 0.0)


def test_the_reference_policy_sends_every_slot_by_default_with_boolean_deltas():
    ctx = hold_context()
    assert ctx.leader.baselines.period is None
    pol = ReferencePolicy(ctx)
    for t in range(3):
        d = pol.decide(observation(ctx, t, 30 + t))
        assert d.delta.dtype == bool and d.delta.all()
    ctx2 = dataclasses.replace(ctx, leader=dataclasses.replace(
        ctx.leader, baselines=dataclasses.replace(ctx.leader.baselines, period=2)))
    silent = ReferencePolicy(ctx2).decide(observation(ctx2, 1, 40))
    assert silent.delta.dtype == bool and not silent.delta.any()


def test_the_default_horizon_is_two_seconds_of_slots_and_the_settings_pick_the_problem():
    """``hold_horizon`` unset: ceil(2 s / slot) slots, at least 1, at most 1000, 40 without a slot length; and
    ``csi_error = 'ignore'`` / ``loss_aware = false`` make kappa 1, the CSI error 0, p_d 1."""
    from groundstation.policies.semantic_hold import horizon_slots

    ctx = hold_context()
    sem = dataclasses.replace(ctx.leader.semantic, hold_horizon=None)
    base = dataclasses.replace(ctx, leader=dataclasses.replace(ctx.leader, semantic=sem))
    for slot_s, slots in ((0.02, 100), (0.05, 40), (0.3, 7), (2.0, 1), (5.0, 1), (0.001, 1000), (0.0, 40)):
        assert horizon_slots(dataclasses.replace(base, slot_s=slot_s)) == slots, slot_s
    assert HoldSemanticPolicy(ctx).kappa == ctx.csi.kappa < 1.0 and HoldSemanticPolicy(ctx).p_d < 1.0
    sem2 = dataclasses.replace(ctx.leader.semantic, csi_error="ignore", loss_aware=False)
    pol = HoldSemanticPolicy(dataclasses.replace(ctx, leader=dataclasses.replace(ctx.leader, semantic=sem2)))
    assert (pol.kappa, pol.err_var, pol.p_d) == (1.0, 0.0, 1.0)
