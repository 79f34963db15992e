"""``semantic``'s power caps where F is so ill-conditioned (cond 1e7, 1e8) that the eigenbasis of F F^T loses
directions: ``EigenRidge`` sets eigenvalues below 1e-13 of the largest to zero, and at cond(F) = 1e7 the smallest
ones (1e-14) are real.  Without those directions the closed-form power at a small price was 0.13-0.40 of the
cap while the exact power was above it, so the price stayed where it was: the exact power of the "capped"
solution was 1.001, 1.11 and 2.0 times the cap (the peak cap exceeded; docs/mutation-survivors.md, found in
the mutation pass of issue 17).

Oracle: the exact rational ridge solution (tests/exact.py) at the returned price.
"""
from __future__ import annotations

import numpy as np
import pytest

import exact
from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies.semantic import EigenRidge, SemanticPolicy
from swarm_scenario.batched import ridge_solve, rowdot

EXTENDED = np.finfo(np.longdouble).eps < 1e-17
pytestmark = pytest.mark.skipif(not EXTENDED, reason="the accurate solve needs long double wider than double here")


def exact_power(f, c, nu) -> float:
    u = exact.ridge(f, c, nu)
    return float(exact.dot(u, u))


def rows(cond: float, seed: int, n: int = 3):
    rng = np.random.default_rng(seed)
    f = np.stack([exact.conditioned((9, 12), cond, rng) for _ in range(n)])
    return f, rng.standard_normal((n, 9))


@pytest.mark.parametrize("cond", [1e7, 1e8])
@pytest.mark.parametrize("told", [True, False])
@pytest.mark.parametrize("watts", ["many", "below_one"])
def test_the_capped_price_meets_the_cap_where_the_closed_form_loses_directions(cond, told, watts):
    """Caps at 0.999, 0.9 and 0.5 of the exact free power at price 1e-14: the returned price meets each cap to
    1e-10 of the exact power and is the smallest that does (1e-9 below it, the exact power is above the cap),
    whether the caller says which rows are over (``over``, as ``decide`` does) or not; with caps of many watts and
    with caps below 1 W (c scaled down: nothing in the search may treat 1 W as special)."""
    f, c = rows(cond, 5)
    lam = np.full(3, 1e-14)
    if watts == "below_one":  # (free powers of 6e11-5e13 W at this price, measured: scaled to at most 1e-2 W)
        c = c / (10.0 * np.sqrt(max(exact_power(f[i], c[i], lam[i]) for i in range(3))))
    free = np.array([exact_power(f[i], c[i], lam[i]) for i in range(3)])
    assert (free.max() < 1.0) == (watts == "below_one")
    cap = free * np.array([0.999, 0.9, 0.5])
    er = EigenRidge(f, c)
    assert er.cut.all() and np.all(er.power(lam) < cap)  # the case: the closed form sees no excess at all
    u = ridge_solve(f, c, lam)
    nu = er.nu_for_cap(lam, cap, over=rowdot(u, u) > cap) if told else er.nu_for_cap(lam, cap)
    for i in range(3):
        assert abs(exact_power(f[i], c[i], nu[i]) / cap[i] - 1.0) < 1e-10, (i, nu[i])
        assert exact_power(f[i], c[i], nu[i] * (1.0 - 1e-9)) > cap[i], i


def test_a_row_under_its_cap_keeps_its_price_beside_ill_conditioned_ones():
    """A well-conditioned row under its cap keeps nu0 exactly; an ill-conditioned one over it is searched."""
    f1, c1 = rows(1e7, 6, 1)
    f2, c2 = rows(10.0, 7, 1)
    f, c = np.concatenate([f1, f2]), np.concatenate([c1, c2])
    lam = np.full(2, 1e-14)
    free = np.array([exact_power(f[i], c[i], lam[i]) for i in range(2)])
    cap = free * np.array([0.5, 2.0])
    nu = EigenRidge(f, c).nu_for_cap(lam, cap)
    assert nu[1] == lam[1]
    assert nu[0] > lam[0] and abs(exact_power(f[0], c[0], nu[0]) / cap[0] - 1.0) < 1e-10


def test_the_total_cap_is_met_where_the_closed_form_loses_directions():
    """The total cap (one extra price for every follower, ``_total_cap``) on three rows of cond 1e7, cap at half
    the exact free total: the exact total of the served rows is on the cap to 1e-9 (before: the closed-form
    bisection stopped where the closed form, not the power, met the cap)."""
    sc = scenario({"swarm": {"followers": 3}, "leader": {"p_on": 0.0, "gamma": 0.0,
                                                          "power": {"scope": "total", "average_dbw": None,
                                                                    "peak_dbw": 0.0}}})
    pol = SemanticPolicy(prepare(sc).ctx)
    f, c = rows(1e7, 8)
    lam = np.full(3, 1e-14)
    free = sum(exact_power(f[i], c[i], lam[i]) for i in range(3))
    cap = 0.5 * free
    d, u, mu = pol._total_cap(f, c, lam, cap)
    assert d.all() and mu > 0
    nu = lam + mu / pol.p_d
    total = sum(exact_power(f[i], c[i], nu[i]) for i in range(3))
    assert abs(total / cap - 1.0) < 1e-9, total / cap
    np.testing.assert_allclose(rowdot(u, u).sum(), total, rtol=1e-9)


@pytest.mark.parametrize("told", [True, False])
def test_a_cut_row_whose_root_the_closed_form_trusts_is_still_checked_and_moved_onto_the_cap(told):
    """cond(F) = 1e7 (the smallest eigenvalue, 1e-14 of the largest, is cut) and a cap whose root price is 5e-3 of
    the largest eigenvalue: there the closed form's error bound trusts it (no Newton polish on the accurate power),
    yet the cut direction holds about 1e-11 of the power, so at the closed form's root the exact power is above the
    cap.  The check after Newton must see it and move the price onto the cap: the exact power at the returned price
    is at most the cap (to 1e-13) and within 1e-10 of it; caps below 1 W."""
    f, c = rows(1e7, 11, 1)
    c = 1e-2 * c
    lam = np.full(1, 1e-14)
    nu_star = 5e-3
    cap = np.array([exact_power(f[0], c[0], nu_star)])
    assert cap[0] < 1.0
    er = EigenRidge(f, c)
    assert er.cut[0] and np.finfo(float).eps * er.s_max[0] / (er.s_min[0] + nu_star) < 1e-13
    lo, hi = 1e-6, 1.0  # the closed form's own root, by bisection: its exact power is above the cap (the case)
    for _ in range(200):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if er.power(np.array([mid]))[0] > cap[0] else (lo, mid)
    assert exact_power(f[0], c[0], hi) > cap[0] * (1 + 1e-12)
    u = ridge_solve(f, c, lam)
    nu = er.nu_for_cap(lam, cap, over=rowdot(u, u) > cap) if told else er.nu_for_cap(lam, cap)
    p = exact_power(f[0], c[0], nu[0])
    assert p <= cap[0] * (1 + 1e-13), p / cap[0] - 1
    assert abs(p / cap[0] - 1.0) < 1e-10
