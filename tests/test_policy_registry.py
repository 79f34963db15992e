"""groundstation.policies.make_policy: which policy a scenario gets and how it is wrapped (survivors of the mutation
pass of issue 17).

Oracles: the docstrings of ``make_policy`` / ``_make`` (``semantic`` for followers that hold is the hold-aware
policy; followers that must hear from the leader every ``leader.flight.max_silence_s``, default 0.5 s for followers
that hold, get a KeepAlive of ``floor(max_silence / slot_s)`` slots; policies without a budget of their own are
wrapped in the power limiter and keep their name), ``ReferencePolicy``'s law (every slot, ``u = Hhat^+ [G r]_m``
with zero acceleration), worked out here with numpy's pseudo-inverse, and the unknown-name error.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Limited, Observation, make_policy
from groundstation.policies.semantic_hold import HoldSemanticPolicy, KeepAlive, ReferencePolicy


def ctx_for(extra=None, hold=False):
    ctx = prepare(scenario({"swarm": {"followers": 2}, **(extra or {})})).ctx
    if hold:
        ctx = dataclasses.replace(ctx, model=dataclasses.replace(ctx.model, hold_input=True))
    return ctx


def obs_for(ctx, seed=1):
    rng = np.random.default_rng(seed)
    m = ctx.followers
    return Observation(0, rng.standard_normal((m, 9)), rng.standard_normal((m, 9)),
                       rng.standard_normal((m, 9, ctx.n_t)))


def test_followers_that_hold_get_the_hold_aware_semantic_policy_behind_a_keep_alive():
    ctx = ctx_for({"run": {"slot_ms": 20.0}}, hold=True)
    assert ctx.slot_s == 0.02 and ctx.leader.flight.max_silence_s is None  # the default: 0.5 s when holding
    pol = make_policy(ctx, "semantic")
    assert isinstance(pol, KeepAlive) and isinstance(pol.inner, HoldSemanticPolicy)
    assert pol.n == math.floor(0.5 / 0.02 + 1e-9) == 25 and pol.hold is True
    plain = make_policy(ctx_for({"run": {"slot_ms": 20.0}}), "semantic")  # followers that do not hold: no keep-alive
    assert not isinstance(plain, KeepAlive) and not isinstance(plain, HoldSemanticPolicy)


def test_the_reference_policy_sends_the_targets_next_state_zero_forced():
    ctx = ctx_for({"leader": {"power": {"average_dbw": None}}})
    pol = make_policy(ctx, "reference")
    assert isinstance(pol, ReferencePolicy) and pol.name == "reference"
    obs = obs_for(ctx)
    d = pol.decide(obs)
    s = ctx.model.target_gain * obs.r  # G r with G = g I (the paper family)
    s[:, 6:] = 0.0
    assert d.delta.all()
    for m in range(ctx.followers):
        np.testing.assert_allclose(d.u[m], np.linalg.pinv(obs.hhat[m]) @ s[m], rtol=1e-9, atol=1e-12)


def test_a_limited_policy_keeps_its_name():
    ctx = ctx_for({"leader": {"power": {"scope": "total", "average_dbw": 0.0}}})
    for name in ("paper", "periodic_pid", "triggered_lqr", "csi_lqr"):
        pol = make_policy(ctx, name)
        assert isinstance(pol, Limited) and pol.name == name


def test_an_unknown_policy_is_named_in_the_error():
    with pytest.raises(ValueError, match=r"^unknown policy 'nope'$"):
        make_policy(ctx_for(), "nope")
