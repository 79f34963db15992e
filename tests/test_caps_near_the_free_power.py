"""Caps just below what the policy would spend without them (small prices), and budgets that do not bind: the
cases where the searches for a price start next to their answer (found by the mutation pass of issue 17: mutants
that mishandle a common price below 1, or a warm start whose budget does not bind, survived the other tests).

Oracles as in ``test_semantic_total_cap.py`` (stationarity, the cap itself) and ``test_numerics_edges.py`` (exact
rationals).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.policies.semantic import SemanticPolicy
from test_numerics_edges import assert_capped_price_polished
from test_semantic_total_cap import case, direct_ridge, prices


def free_total(obs):
    setup, _ = case({"scope": "total", "average_dbw": None})
    return float(np.sum(SemanticPolicy(setup.ctx).decide(obs).u ** 2))


def test_a_total_cap_just_below_the_free_power_has_a_common_price_below_one():
    """Cap = 0.9 x the uncapped total: the extra price mu is small (below 1 per W here), the total is on the cap and
    mu is the smallest (1e-6 lower spends more)."""
    _, obs = case({"scope": "total", "average_dbw": None})
    cap = 0.9 * free_total(obs)
    setup, _ = case({"scope": "total", "average_dbw": None, "peak_dbw": 10 * math.log10(cap)})
    pol = SemanticPolicy(setup.ctx)
    f, c = pol.problem(obs)
    lam = pol.err_var * pol.err_weight + pol.price() / pol.p_d
    d = pol.decide(obs)
    assert d.delta.all()
    assert np.sum(d.u ** 2) == pytest.approx(cap, rel=1e-9)
    extra = prices(f, c, d.u) - lam
    np.testing.assert_allclose(extra, extra[0], rtol=1e-6)
    assert 0 < extra[0] * pol.p_d < 1.0
    below = direct_ridge(f, c, lam + extra[0] * (1 - 1e-6))
    assert np.sum(below * below) > cap


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_a_warm_start_whose_budget_does_not_bind_starts_with_an_empty_queue(scope):
    """An average budget above what slot 0 would spend: the queue starts empty, so slot 0 is the free decision and
    the price is gamma until the queue is charged."""
    _, obs = case({"scope": scope, "average_dbw": None})
    setup_free, _ = case({"scope": scope, "average_dbw": None})
    free = SemanticPolicy(setup_free.ctx).decide(obs)
    generous = 10 * math.log10(2.0 * float(np.sum(free.u ** 2)))
    setup, _ = case({"scope": scope, "average_dbw": generous})
    pol = SemanticPolicy(setup.ctx)
    d = pol.decide(obs)
    np.testing.assert_allclose(d.u, free.u, rtol=1e-9, atol=1e-12)
    assert np.all(pol.queue == 0.0) and np.all(pol.price() == 0.05)


def test_the_capped_price_is_polished_at_any_scale_of_f():
    """As ``test_numerics_edges.py``'s polished case with F scaled by 1e3 (s_max = 1e6): whether the closed form is
    accurate enough is judged relative to s_max, and the polished price meets the cap to 1e-10 of the exact power
    (the closed form alone is off by about 1e-6..1e-4 here, as at scale 1)."""
    assert_capped_price_polished(f_scale=1e3, c_scale=1e-4, lam=1e-8)
