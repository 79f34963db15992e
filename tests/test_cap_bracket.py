"""``EigenRidge._bracket``: the bisection on the accurate power that the capped price falls back on where the closed
form leaves directions out (the cap fix of 710fe5f).  The whole make mutate of 2026-12-25 showed its first loop,
which grows an unknown upper end by x16 until the power is below the cap, never ran in a test (every mutant of it
survived: docs/mutation-survivors.md, "Not judged yet").

Oracle: the power is ``||u(nu)||^2`` of the ridge solution, which falls strictly with the price; the cap is the power
at a price ``nu_star`` chosen beforehand, so the smallest price meeting it is ``nu_star`` itself.  Well-conditioned
rows (cond(F) about 10), where the accurate solve is exact to about 1e-15, so the root is known to about 1e-13.
"""
from __future__ import annotations

import numpy as np
import pytest

from groundstation.policies.semantic import EigenRidge
from swarm_scenario.batched import ridge_solve, rowdot


def problem(seed: int, n: int = 3):
    rng = np.random.default_rng(seed)
    f = rng.standard_normal((n, 9, 12))
    c = 10.0 * rng.standard_normal((n, 9))
    return f, c


def power(f, c, nu) -> np.ndarray:
    u = ridge_solve(f, c, nu)
    return rowdot(u, u)


@pytest.mark.parametrize("lo_kind", ["zero", "positive"])
def test_an_unknown_upper_end_is_found_by_growing_and_the_root_by_bisection(lo_kind):
    """hi unknown (NaN): from lo (0, or a tenth of the root: the geometric bisection) the bracket grows to a price
    whose power is below the cap, then closes on the root: the returned price is within 1e-12 of nu_star (relative)
    and its accurate power is at most the cap, while 1e-9 below it the power is above the cap."""
    f, c = problem(1)
    nu_star = np.array([0.37, 41.0, 2.5e4])  # far above the start: several x16 steps to bracket
    cap = power(f, c, nu_star)
    er = EigenRidge(f, c)
    i = np.arange(3)
    lo = np.zeros(3) if lo_kind == "zero" else 0.1 * nu_star
    assert np.all(power(f, c, np.maximum(lo, 1e-300)) > cap)  # (what _bracket is told of lo)
    hi = er._bracket(i, lo, cap, np.full(3, np.nan))
    np.testing.assert_allclose(hi, nu_star, rtol=1e-12)
    assert np.all(power(f, c, hi) <= cap)
    assert np.all(power(f, c, hi * (1 - 1e-9)) > cap)


def test_a_known_upper_end_is_kept_as_the_bracket_and_only_the_rows_asked_for_are_solved():
    """hi given (a price known to meet the cap, 8 times the root): no growing, bisection between lo and hi; rows i
    pick the problems (here the last two of three, in reverse), so the result is theirs, not the first rows'."""
    f, c = problem(2)
    nu_star = np.array([3.0, 0.05, 700.0])
    cap = power(f, c, nu_star)
    er = EigenRidge(f, c)
    i = np.array([2, 1])
    hi = er._bracket(i, np.array([0.5 * nu_star[2], 0.0]), cap[i], 8.0 * nu_star[i])
    np.testing.assert_allclose(hi, nu_star[i], rtol=1e-12)
    assert np.all(power(f[i], c[i], hi) <= cap[i])


def test_a_cap_met_at_the_start_of_the_growth_returns_at_once_above_lo():
    """A cap the power meets at the first candidate (16 x max(lo, eps s_max)): the answer is between lo and that
    candidate and meets the cap; with lo a hair below the root it is the root."""
    f, c = problem(3, 1)
    nu_star = np.array([5.0])
    cap = power(f, c, nu_star)
    er = EigenRidge(f, c)
    hi = er._bracket(np.array([0]), nu_star * (1 - 1e-6), cap, np.array([np.nan]))
    np.testing.assert_allclose(hi, nu_star, rtol=1e-12)
    assert power(f, c, hi)[0] <= cap[0]


def test_a_capped_followers_trigger_weighs_the_gain_of_the_capped_input():
    """Per-follower peak cap binding for every follower: each is served exactly when
    ``p_d (||c||^2 - ||c + F u||^2 - lam ||u||^2)`` at its capped u beats the activation cost (the gain the trigger
    must use: its own definition, written out; the closed form of ``ridge_gain`` at the capped price nu is the same
    number).  With the activation cost set halfway between that gain and the gain the free price lam would give the
    same u (``||F u||^2 + lam ||u||^2``, below it since nu > lam), every follower is served."""
    from test_semantic_total_cap import case

    from groundstation.policies.semantic import SemanticPolicy

    setup, obs = case({"scope": "per_follower", "average_dbw": None, "peak_dbw": -20.0})
    pol = SemanticPolicy(setup.ctx)
    pol.tx_cost = np.zeros(4)
    u = pol.decide(obs).u
    f, c = pol.problem(obs)
    lam = pol.err_var * pol.err_weight + pol.price() / pol.p_d
    p = rowdot(u, u)
    assert np.allclose(p, 0.01, rtol=1e-9)  # (every follower on its cap: -20 dBW)
    r = c + np.einsum("kij,kj->ki", f, u)
    gain = pol.p_d * (rowdot(c, c) - rowdot(r, r) - lam * p)
    fu = np.einsum("kij,kj->ki", f, u)
    at_free_price = pol.p_d * (rowdot(fu, fu) + lam * p)
    assert np.all(gain > 1.01 * at_free_price)
    pol2 = SemanticPolicy(setup.ctx)
    pol2.tx_cost = 0.5 * (gain + at_free_price)
    assert pol2.decide(obs).delta.all()
    pol3 = SemanticPolicy(setup.ctx)
    pol3.tx_cost = 1.001 * gain
    assert not pol3.decide(obs).delta.any()


def test_the_total_caps_multiplier_is_the_price_times_the_delivery_probability():
    """Total cap binding with losses (p_d = 0.8): each served follower's u is the ridge solution at
    ``lam_m + mu / p_d`` for the multiplier mu that ``_total_cap`` returns (its definition: the multiplier prices the
    expected power, the price per radiated watt is mu / p_d), read back from u by stationarity."""
    from test_semantic_total_cap import case, prices

    from groundstation.policies.semantic import SemanticPolicy

    setup, obs = case({"scope": "total", "average_dbw": None, "peak_dbw": -6.0})
    pol = SemanticPolicy(setup.ctx)
    assert pol.p_d == pytest.approx(0.8)
    f, c = pol.problem(obs)
    lam = pol.err_var * pol.err_weight + pol.price() / pol.p_d
    d, u, mu = pol._total_cap(f, c, lam, 10 ** -0.6)
    assert d.any() and mu > 0
    np.testing.assert_allclose(prices(f[d], c[d], u[d]) - lam[d], mu / pol.p_d, rtol=1e-6)
