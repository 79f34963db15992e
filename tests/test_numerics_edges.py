"""Edges of the accurate solves that the mutation pass (issue 17) found untested: a zero cap, the capped price where
only the accurate solve gets it right, the SVD fallback of a ridge problem with a vanishing price.

Oracles: exact rational arithmetic (:mod:`exact`) and ``numpy.linalg.pinv``; bounds as in ``test_numerics.py``.
"""
from __future__ import annotations

import numpy as np

import exact
from groundstation.policies.semantic import EigenRidge, SemanticPolicy
from swarm_scenario.batched import SquareSolver, ridge_solve

EXTENDED = np.finfo(np.longdouble).eps < 1e-17


def relerr(x, ref) -> float:
    return float(np.linalg.norm(x - ref) / np.linalg.norm(ref))


def test_a_zero_cap_is_met_only_at_an_infinite_price():
    """``nu_for_cap``: the smallest nu with ||u(nu)||^2 <= 0 is infinite (u = 0); a positive cap beside it is met."""
    rng = np.random.default_rng(2)
    f = rng.standard_normal((2, 9, 12))
    c = rng.standard_normal((2, 9))
    er = EigenRidge(f, c)
    free = er.power(np.zeros(2))
    nu = er.nu_for_cap(np.full(2, 0.1), np.array([0.0, 0.5 * free[1]]))
    assert nu[0] == np.inf
    assert np.isfinite(nu[1]) and nu[1] > 0.1
    assert abs(er.power(np.array([0.0, nu[1]]))[1] / (0.5 * free[1]) - 1.0) < 1e-12


def test_the_capped_price_below_one_watt_is_polished_where_the_closed_form_is_not_accurate():
    """cond(F) = 1e6 (1e3 where long double is double), caps between half and all of the free power, all below 1 W:
    the eigenbasis closed form alone is off by about 1e-6..1e-4 in power here (measured: 4.9e-5, 1.1e-5, 1.3e-6),
    the polished price meets the cap to 1e-10 of the exact power."""
    assert_capped_price_polished(f_scale=1.0, c_scale=1e-7, lam=1e-14)  # free power about 1e-2 W


def assert_capped_price_polished(f_scale: float, c_scale: float, lam: float) -> None:
    """Three rows, F (9 x 12) of cond 1e6 (1e3 where long double is double) times ``f_scale``, c of size
    ``c_scale``, caps of 0.999, 0.9 and 0.5 of the exact free power (all below 1 W): the capped price of
    ``EigenRidge.nu_for_cap`` meets each cap to 1e-10 of the exact power."""
    rng = np.random.default_rng(11)
    cond = 1e6 if EXTENDED else 1e3
    f = np.stack([exact.conditioned((9, 12), cond, rng, scale=f_scale) for _ in range(3)])
    c = rng.standard_normal((3, 9)) * c_scale
    lams = np.full(3, lam)
    free = np.array([float(exact.dot(*(2 * [exact.ridge(f[i], c[i], lams[i])]))) for i in range(3)])
    cap = free * np.array([0.999, 0.9, 0.5])
    assert np.all(cap < 1.0)
    nu = EigenRidge(f, c).nu_for_cap(lams, cap)
    for i in range(3):
        ue = exact.ridge(f[i], c[i], nu[i])
        assert abs(float(exact.dot(ue, ue)) / cap[i] - 1.0) < 1e-10, i


def test_a_vanishing_price_on_a_rank_deficient_problem_is_the_minimum_norm_solution():
    """F of rank 3 (six rows exactly zero) and lam = 1e-200 (> 0, so not the pseudo-inverse path): G = F F^T + lam I
    is numerically singular and the row falls back to the SVD, whose ridge formula gives the minimum-norm
    least-squares solution -F^+ c (to 1e-200 relative: u = -F^T (F F^T + lam I)^-1 c ignores c's zero rows)."""
    rng = np.random.default_rng(4)
    f = np.zeros((2, 9, 12))
    f[:, :3, :] = rng.standard_normal((2, 3, 12))
    c = rng.standard_normal((2, 9))
    u = ridge_solve(f, c, np.full(2, 1e-200))
    for k in range(2):
        ref = -(np.linalg.pinv(f[k], rtol=1e-10) @ c[k])
        np.testing.assert_allclose(u[k], ref, rtol=1e-9, atol=1e-12)


def test_the_square_solver_refines_ill_conditioned_matrices_and_takes_vectors():
    """``SquareSolver`` (B_m once per run): a stack with one well and one ill-conditioned matrix (cond 1e6, 1e3 where
    long double is double; the second is refined in long double), vectors (K, n) and stacks of columns (K, n, r),
    each against the exact rational solution."""
    rng = np.random.default_rng(9)
    cond = 1e6 if EXTENDED else 1e3
    a = np.stack([exact.conditioned((9, 9), 10.0, rng), exact.conditioned((9, 9), cond, rng)])
    solver = SquareSolver(a)
    assert solver.refined.tolist() == ([1] if EXTENDED else [])
    y = rng.standard_normal((2, 9))
    x = solver.solve(y)
    cols = solver.solve(np.stack([y, 2.0 * y], axis=-1))
    assert x.shape == (2, 9) and cols.shape == (2, 9, 2)
    for k in range(2):
        ref = exact.to_float(exact.solve(exact.rational(a[k]), exact.rational(y[k])))
        assert relerr(x[k], ref) < 3e-12, k
        assert relerr(cols[k, :, 1], 2.0 * ref) < 3e-12, k


def test_the_warm_start_per_follower_under_loss_spends_each_binding_budget_in_the_first_slot():
    """Per follower with p_d = 0.8: each follower whose free solution spends more than the budget starts with the
    backlog V p_d (nu - lam) that makes it spend exactly the budget in slot 0 (the price per watt is gamma + Q / V,
    divided by p_d in lam)."""
    from test_semantic_total_cap import case

    setup, obs = case({"scope": "per_follower", "average_dbw": -3.0})
    setup_free, _ = case({"scope": "per_follower", "average_dbw": None})
    free = np.sum(SemanticPolicy(setup_free.ctx).decide(obs).u ** 2, 1)
    binds = free > 10 ** -0.3
    assert binds.any()
    pol = SemanticPolicy(setup.ctx)
    assert abs(pol.p_d - 0.8) < 1e-12
    spent = np.sum(pol.decide(obs).u ** 2, 1)
    np.testing.assert_allclose(spent[binds], 10 ** -0.3, rtol=1e-6)
    np.testing.assert_allclose(spent[~binds], free[~binds], rtol=1e-9)


def test_a_square_matrix_singular_to_working_precision_is_solved_with_the_pseudo_inverse():
    """cond 1e17 (kappa eps >= 1/2: no inverse can be refined) and an exactly singular matrix: ``pinv(a) y``, as the
    class docstring says; a well-conditioned matrix beside them is solved as usual."""
    rng = np.random.default_rng(12)
    singular = np.zeros((9, 9))
    singular[:4, :4] = rng.standard_normal((4, 4))
    a = np.stack([exact.conditioned((9, 9), 1e17, rng), singular, exact.conditioned((9, 9), 10.0, rng)])
    y = rng.standard_normal((3, 9))
    x = SquareSolver(a).solve(y)
    for k in range(2):
        np.testing.assert_allclose(x[k], np.linalg.pinv(a[k]) @ y[k], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(x[2], np.linalg.solve(a[2], y[2]), rtol=1e-12)


def test_the_capped_price_of_a_tall_problem_from_a_zero_price():
    """N_t = 6 < 9: F F^T has three zero eigenvalues (dropped), and the search starts at nu0 = 0 (no price, no CSI
    error): the capped price meets half the free power to 1e-10 of the exact power."""
    rng = np.random.default_rng(21)
    f = rng.standard_normal((2, 9, 6)) * 100.0
    c = rng.standard_normal((2, 9))
    free = np.array([float(exact.dot(*(2 * [exact.ridge(f[i], c[i], 0)]))) for i in range(2)])
    nu = EigenRidge(f, c).nu_for_cap(np.zeros(2), 0.5 * free)
    assert np.all(nu > 0)
    for i in range(2):
        ue = exact.ridge(f[i], c[i], nu[i])
        assert abs(float(exact.dot(ue, ue)) / (0.5 * free[i]) - 1.0) < 1e-10, i
