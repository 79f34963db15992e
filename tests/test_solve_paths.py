"""Which path of the accurate solves a row takes, and ``semantic``'s settings that pick its problem (found by the
mutation pass of issue 17: stacks whose rows take different paths, the SVD fallback beyond cond 1e8, the burst
allowance of an average budget and ``csi_error = 'ignore'`` had no test).

Oracles: exact rationals (:mod:`exact`), ``numpy.linalg.pinv``, the cap itself, the problem's definition.
"""
from __future__ import annotations

import numpy as np
import pytest

import exact
from groundstation.policies.semantic import SemanticPolicy
from swarm_scenario.batched import ridge_solve
from test_semantic_total_cap import case

EXTENDED = np.finfo(np.longdouble).eps < 1e-17


def relerr(x, ref) -> float:
    return float(np.linalg.norm(x - ref) / np.linalg.norm(ref))


def test_a_stack_mixing_direct_refined_and_unrefined_rows_solves_each_exactly():
    """Two rows whose price makes the Gram matrix well conditioned (solved directly), one with a vanishing price and
    cond(F) = 1e5 (refined), and, without a price, a stack of one well-conditioned row (not refined) and one at
    cond 1e5 (refined): each row within 3e-12 of the exact solution."""
    rng = np.random.default_rng(14)
    cond = 1e5 if EXTENDED else 1e3
    f = np.stack([exact.conditioned((9, 12), 10.0, rng), exact.conditioned((9, 12), 10.0, rng),
                  exact.conditioned((9, 12), cond, rng)])
    c = rng.standard_normal((3, 9))
    for lam in (np.array([1.0, 2.0, 1e-12]), np.zeros(3)):
        u = ridge_solve(f, c, lam)
        for i in range(3):
            assert relerr(u[i], exact.to_float(exact.ridge(f[i], c[i], lam[i]))) < 3e-12, (lam, i)


def test_beyond_cond_1e8_the_solve_is_the_svd_one():
    """cond(F) = 1e9: the Gram matrix's condition bound times eps is above 1/2, so no refinement can converge and
    the row is solved by ``numpy.linalg.pinv`` (measured: both 1.5e-8 and 2.3e-8 from exact, as cond eps says)."""
    rng = np.random.default_rng(3)
    f = np.stack([exact.conditioned((9, 12), 1e9, rng) for _ in range(2)])
    c = rng.standard_normal((2, 9))
    u = ridge_solve(f, c, np.zeros(2))
    for i in range(2):
        np.testing.assert_allclose(u[i], -(np.linalg.pinv(f[i]) @ c[i]), rtol=1e-12, atol=1e-12 * np.abs(u[i]).max())
        assert relerr(u[i], exact.to_float(exact.ridge(f[i], c[i], 0))) < 1e9 * 1e-15


def test_the_burst_allowance_of_an_average_budget_caps_every_slot():
    """Without a warm start the queue starts empty, so slot 0 is priced at gamma alone; the per-slot cap in force is
    then bucket_slots times the average budget (here 2 x -3 dBW): followers whose free solution spends more are
    put on it (here all four), the others would keep their free solution."""
    avg = 10 ** -0.3
    setup_free, obs = case({"scope": "per_follower", "average_dbw": None})
    free = np.sum(SemanticPolicy(setup_free.ctx).decide(obs).u ** 2, 1)
    setup, _ = case({"scope": "per_follower", "average_dbw": -3.0, "queue_warm_start": False, "bucket_slots": 2.0})
    spent = np.sum(SemanticPolicy(setup.ctx).decide(obs).u ** 2, 1)
    binds = free > 2 * avg
    assert binds.any()
    np.testing.assert_allclose(spent[binds], 2 * avg, rtol=1e-9)
    np.testing.assert_allclose(spent[~binds], free[~binds], rtol=1e-9)


def test_ignoring_the_csi_error_takes_the_estimate_as_the_channel():
    """``csi_error = 'ignore'`` with pilot CSI: F = B_m Hhat_m (kappa 1) and no CSI-error price."""
    setup, obs = case({"scope": "per_follower", "average_dbw": None})
    sc = setup.scenario
    import dataclasses

    leader = dataclasses.replace(sc.leader, semantic=dataclasses.replace(sc.leader.semantic, csi_error="ignore"))
    pol = SemanticPolicy(dataclasses.replace(setup.ctx, leader=leader))
    assert setup.ctx.csi.kappa < 1.0
    f, _ = pol.problem(obs)
    np.testing.assert_array_equal(f, setup.model.b @ obs.hhat)
    assert pol.err_var == 0.0
    account = SemanticPolicy(setup.ctx)
    np.testing.assert_allclose(account.problem(obs)[0], setup.ctx.csi.kappa * (setup.model.b @ obs.hhat), rtol=1e-15)


def test_pinv_apply_takes_its_short_path_only_where_it_gives_ridge_solves_result():
    """``pinv_apply`` on a stack of well-conditioned wide matrices (its short path) returns exactly, bit for bit,
    what the general solve returns; a stack with one row at cond(F) = 1e5 (bound above 1e4) or one singular row
    leaves the short path, and each row is still exact (rationals) or the pseudo-inverse's."""
    from swarm_scenario.batched import _wide_well_conditioned, pinv_apply

    rng = np.random.default_rng(5)
    f = rng.standard_normal((20, 9, 12))
    y = rng.standard_normal((20, 9, 2))
    assert _wide_well_conditioned(f, y) is not None
    assert np.array_equal(pinv_apply(f, y), ridge_solve(f, -y, 0.0))
    assert np.array_equal(pinv_apply(f, y[..., 0]), ridge_solve(f, -y[..., 0], 0.0))
    cond = 1e5 if EXTENDED else 1e3
    mixed = np.concatenate([f[:2], exact.conditioned((9, 12), cond, rng)[None]])
    assert _wide_well_conditioned(mixed, y[:3, :, 0]) is None
    x = pinv_apply(mixed, y[:3, :, 0])
    for i in range(3):
        assert relerr(x[i], exact.to_float(exact.ridge(mixed[i], -y[i, :, 0], 0))) < 3e-12, i
    singular = f[:2].copy()
    singular[1, 8] = singular[1, 0]
    assert _wide_well_conditioned(singular, y[:2, :, 0]) is None
    np.testing.assert_allclose(pinv_apply(singular, y[:2, :, 0])[1], np.linalg.pinv(singular[1]) @ y[1, :, 0],
                               rtol=1e-10)


def test_the_eigenbasis_closed_form_serves_only_the_rows_its_bound_trusts():
    """``EigenRidge.u``: where the closed form is trusted (no direction cut, ``eps s_max / (s_min + nu)`` below
    1e-13) it is within 1e-12 of the exact solution; a row at cond(F) = 1e7 with a vanishing price is not trusted
    and comes from the accurate solve, also within 3e-12 of exact (the closed form there is not: measured 8e-2)."""
    from groundstation.policies.semantic import EigenRidge

    rng = np.random.default_rng(8)
    cond = 1e7 if EXTENDED else 1e3
    f = np.stack([rng.standard_normal((9, 12)), rng.standard_normal((9, 12)), exact.conditioned((9, 12), cond, rng)])
    c = rng.standard_normal((3, 9))
    nu = np.array([0.5, 3.0, 1e-12])
    er = EigenRidge(f, c)
    u = er.u(nu)
    for i in range(3):
        assert relerr(u[i], exact.to_float(exact.ridge(f[i], c[i], nu[i]))) < 3e-12, i
    closed = -np.einsum("ij,i->j", f[2], er.q[2] @ (er._ratio(nu)[2] * er.chat[2]))
    if EXTENDED:
        assert relerr(closed, exact.to_float(exact.ridge(f[2], c[2], nu[2]))) > 1e-9  # (why the bound is needed)
    assert np.array_equal(u[:2], EigenRidge(f[:2], c[:2]).u(nu[:2]))  # (each row as it would be alone)


@pytest.mark.skipif(not EXTENDED, reason="the accurate solve needs long double wider than double here")
def test_the_closed_form_is_not_trusted_on_an_uncut_ill_conditioned_row():
    """cond(F) = 1e6 keeps every eigenvalue (1e-12 of the largest, above the cut of 1e-13), so the row is not cut;
    at a vanishing price the closed form's bound ``eps s_max / (s_min + nu)`` is about 2e-4 (its error, measured: 2e-5),
    so ``u`` must come from the accurate solve: within 3e-12 of the exact solution."""
    from groundstation.policies.semantic import EigenRidge

    rng = np.random.default_rng(9)
    f = 1e3 * exact.conditioned((9, 12), 1e6, rng)[None]  # (s_max = 1e6: the bound's eps s_max is not eps / s_max)
    c = rng.standard_normal((1, 9))
    nu = np.array([1e-14])
    er = EigenRidge(f, c)
    assert not er.cut[0]
    assert relerr(er.u(nu)[0], exact.to_float(exact.ridge(f[0], c[0], nu[0]))) < 3e-12


def test_the_closed_forms_of_a_rank_deficient_row_at_price_zero_are_the_pseudo_inverses():
    """A rank-deficient F (two equal rows: one zero eigenvalue of F F^T) at price 0: the closed-form power is
    ``||F^+ c||^2`` and the residual ``||c - F F^+ c||^2``, finite (the zero eigenvalue is left out, never divided
    by)."""
    from groundstation.policies.semantic import EigenRidge

    rng = np.random.default_rng(10)
    f = rng.standard_normal((1, 9, 12))
    f[0, 8] = f[0, 0]
    c = rng.standard_normal((1, 9))
    er = EigenRidge(f, c)
    assert er.cut[0]
    u = np.linalg.pinv(f[0]) @ c[0]
    with np.errstate(all="raise"):
        p, r = er.power(np.zeros(1)), er.residual(np.zeros(1))
    np.testing.assert_allclose(p[0], u @ u, rtol=1e-10)
    np.testing.assert_allclose(r[0], np.sum((c[0] - f[0] @ u) ** 2), rtol=1e-8)

