"""Numerical accuracy (issue 13): gains that do not cancel, and batched solves checked against exact rationals.

Every float64 number is an exact rational, so :mod:`exact` gives the exact answer for the very inputs the
solvers see.  Bounds and why:

- solves: about 1e-12 relative up to cond(F) = 1e7 (``swarm_scenario.batched``: eps + cond(F) eps_long with
  long-double residuals, eps_long = 1.1e-19 on x86-64); the bound used is 3e-12;
- gains: relative 1e-10 against the exact gain at the exact solution (the computed u is within ~1e-12; the
  gain is stationary in u, so the gain's error is of the order of u's plus rounding).
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

import exact
from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.paper import PaperPolicy
from groundstation.policies.semantic import EigenRidge, SemanticPolicy, ridge_gain
from groundstation.policies.semantic_hold import silence_saving
from swarm_scenario.batched import pinv_apply, ridge_solve

EXTENDED = np.finfo(np.longdouble).eps < 1e-17  # long double wider than double (x86-64 Linux: 80-bit)
SOLVE_RTOL = 3e-12


def relerr(x, ref) -> float:
    return float(np.linalg.norm(x - ref) / np.linalg.norm(ref))


def normal_equations(f, c, lam):
    """The former solve (the Gram matrix, solved directly), for contrast."""
    ft = np.swapaxes(f, 1, 2)
    if f.shape[2] > f.shape[1]:
        return -(ft @ np.linalg.solve(f @ ft + lam[:, None, None] * np.eye(f.shape[1]), c[..., None]))[..., 0]
    return -np.linalg.solve(ft @ f + lam[:, None, None] * np.eye(f.shape[2]), (ft @ c[..., None]))[..., 0]


@pytest.mark.parametrize("shape", [(9, 12), (9, 9), (9, 20), (9, 6)])
@pytest.mark.parametrize("cond", [1e2, 1e5, 1e7])
@pytest.mark.parametrize("price", [0.0, 1e-10, 1e-2])
def test_ridge_solve_is_exact_to_1e12_up_to_cond_1e7(shape, cond, price):
    if cond > 1e5 and not EXTENDED:
        pytest.skip("long double is double here: the refinement reaches cond(F) eps (docs/performance.md)")
    rng = np.random.default_rng(int(np.log10(cond)) * 100 + shape[1] + int(price * 1e3))
    f = np.stack([exact.conditioned(shape, cond, rng, scale=10.0 ** rng.uniform(-3, 3)) for _ in range(4)])
    c = rng.standard_normal((4, 9)) * 10.0 ** rng.uniform(-5, 30, (4, 1))
    lam = price * np.linalg.norm(f, 2, axis=(1, 2)) ** 2
    u = ridge_solve(f, c, lam)
    for i in range(4):
        ref = exact.to_float(exact.ridge(f[i], c[i], lam[i]))
        assert relerr(u[i], ref) < SOLVE_RTOL, (i, relerr(u[i], ref))


def test_the_normal_equations_miss_the_bound_the_refined_solve_meets():
    """The accuracy test can fail: the former solve, on the same kind of problem, is off by orders of magnitude."""
    rng = np.random.default_rng(5)
    f = np.stack([exact.conditioned((9, 12), 1e5, rng) for _ in range(4)])
    c = rng.standard_normal((4, 9))
    lam = np.zeros(4)
    ref = [exact.to_float(exact.ridge(f[i], c[i], 0.0)) for i in range(4)]
    old, new = normal_equations(f, c, lam), ridge_solve(f, c, lam)
    assert max(relerr(old[i], ref[i]) for i in range(4)) > 1e-8
    assert max(relerr(new[i], ref[i]) for i in range(4)) < SOLVE_RTOL


@pytest.mark.parametrize("shape", [(9, 12), (9, 9), (9, 6)])
def test_pinv_apply_with_several_right_hand_sides_is_exact(shape):
    rng = np.random.default_rng(shape[1])
    cond = 1e7 if EXTENDED else 1e4
    a = np.stack([exact.conditioned(shape, cond, rng) for _ in range(3)])
    y = rng.standard_normal((3, 9, 2))
    x = pinv_apply(a, y)
    assert x.shape == (3, shape[1], 2)
    for i in range(3):
        for j in range(2):
            ref = -exact.to_float(exact.ridge(a[i], y[i, :, j], 0.0))  # a^+ y = -argmin ||y + a x||
            assert relerr(x[i, :, j], ref) < SOLVE_RTOL


def test_pinv_apply_rank_deficient_and_empty_stacks():
    singular = np.zeros((2, 9, 9))
    singular[:, 0, 0] = 1.0
    np.testing.assert_allclose(pinv_apply(singular, np.ones((2, 9))), np.linalg.pinv(singular) @ np.ones(9))
    wide = np.zeros((2, 9, 12))
    wide[:, :3, :3] = np.eye(3)
    np.testing.assert_allclose(pinv_apply(wide, np.ones((2, 9))), np.linalg.pinv(wide) @ np.ones(9), atol=1e-15)
    assert pinv_apply(np.zeros((0, 9, 12)), np.zeros((0, 9))).shape == (0, 12)
    assert ridge_solve(np.zeros((0, 9, 4)), np.zeros((0, 9, 2)), np.zeros(0)).shape == (0, 4, 2)


@pytest.mark.parametrize("path", ["configs/paper/fig3_printed.toml", "configs/paper/fig3_feasible.toml"])
def test_the_policies_solves_on_scenario_data_are_exact(path):
    """F = kappa B_m Hhat_m of the figures' draws, N_t = 9 (square: the worst conditioned) and 12, seed 4
    (cond(B_9) = 3654): the semantic ridge solve and Theorem 2's pseudo-inverse within 1e-12 of exact."""
    from swarm_scenario.load import load_scenario

    for n_t in (9, 12):
        sc = load_scenario(path, ["run.seed=4", "swarm.followers=12", f"channel.n_t={n_t}", "run.slots=5",
                                  "leader.policy=paper"])
        setup = prepare(sc)
        paper = PaperPolicy(setup.ctx)
        rng = np.random.default_rng(n_t)
        for t in range(3):
            d = setup.draws.slot(t)
            from link.csi import estimate

            hhat = estimate(sc.channel, d.fading, d.pilot_noise)
            f = setup.ctx.csi.kappa * (setup.model.b @ hhat)
            c = rng.standard_normal((12, 9)) * 100.0
            lam = np.full(12, 0.05)
            u = ridge_solve(f, c, lam)
            obs = Observation(t, setup.r0 + rng.standard_normal((12, 9)), setup.r0, hhat)
            _, _, fpe = paper.reduced_terms(obs)
            pe = paper.pi_blocks * (obs.x - obs.r)
            for m in range(12):
                assert relerr(u[m], exact.to_float(exact.ridge(f[m], c[m], lam[m]))) < SOLVE_RTOL
                product = exact.matmul(exact.rational(setup.model.b[m]), exact.rational(hhat[m]))  # B_m Hhat_m exactly
                ref = -exact.to_float(exact.ridge(product, exact.rational(pe[m]), 0.0))
                assert relerr(fpe[m], ref) < SOLVE_RTOL, (n_t, t, m, relerr(fpe[m], ref))


def test_eigen_ridge_solution_and_capped_price_are_exact():
    """u(nu) against exact; the capped price: the exact power of the exact solution at that price is the cap,
    also where the closed forms alone are not accurate (ill-conditioned F, a cap that barely binds)."""
    rng = np.random.default_rng(11)
    cond = 1e6 if EXTENDED else 1e3
    f = np.stack([exact.conditioned((9, 12), cond, rng) for _ in range(3)])
    c = rng.standard_normal((3, 9))
    lam = np.full(3, 1e-14)
    er = EigenRidge(f, c)
    nu = np.array([1e-3, 1e-6, 0.5])
    u = er.u(nu)
    for i in range(3):
        assert relerr(u[i], exact.to_float(exact.ridge(f[i], c[i], nu[i]))) < SOLVE_RTOL
    free = np.array([float(exact.dot(*(2 * [exact.ridge(f[i], c[i], lam[i])]))) for i in range(3)])
    cap = free * np.array([0.999, 0.5, 1e-6])
    nu = er.nu_for_cap(lam, cap)
    for i in range(3):
        ue = exact.ridge(f[i], c[i], nu[i])
        assert abs(float(exact.dot(ue, ue)) / cap[i] - 1.0) < 1e-10, i


# -- cancellation (issue 13, item 1) ---------------------------------------------------------------------------

@pytest.mark.parametrize("scale", [1.0, 1e10, 1e20, 1e30])
@pytest.mark.parametrize("price", [0.5, 1e20, 1e40])
def test_ridge_gain_does_not_cancel_up_to_norm_c_squared_1e60(scale, price):
    rng = np.random.default_rng(int(np.log10(scale)) + 7 * int(np.log10(price) + 1))
    f = rng.standard_normal((3, 9, 12)) * 3.0
    c = rng.standard_normal((3, 9)) * scale
    lam = np.full(3, price)
    u = ridge_solve(f, c, lam)
    gain = ridge_gain(np.einsum("kij,kj->ki", f, u), np.sum(u * u, axis=1), lam, lam)
    for i in range(3):
        ue = exact.ridge(f[i], c[i], lam[i])
        true = exact.ridge_gain(f[i], c[i], lam[i], ue)
        assert true > 0
        assert abs(gain[i] / float(true) - 1.0) < 1e-10, (gain[i], float(true))


def test_the_written_out_difference_cancels_where_the_gain_does_not():
    """The test above can fail: the gain as the difference it is defined by evaluates to -lam ||u||^2 (delta = 0)
    at ||c||^2 = 1e60, where the true gain is above 1e19."""
    rng = np.random.default_rng(3)
    f = rng.standard_normal((1, 9, 12)) * 3.0
    c = rng.standard_normal((1, 9)) * 1e30
    lam = np.full(1, 1e40)
    u = ridge_solve(f, c, lam)
    resid = c + np.einsum("kij,kj->ki", f, u)
    written_out = np.sum(c * c) - np.sum(resid * resid) - lam[0] * np.sum(u * u)
    true = float(exact.ridge_gain(f[0], c[0], lam[0], exact.ridge(f[0], c[0], lam[0])))
    assert true > 1e19
    assert written_out <= 0.0
    gain = ridge_gain(np.einsum("kij,kj->ki", f, u), np.sum(u * u, axis=1), lam, lam)[0]
    assert gain == pytest.approx(true, rel=1e-10)


def huge_state_case(scale, power):
    import dataclasses

    sc = scenario({"swarm": {"followers": 4}, "leader": {"p_on": 1.0, "power": power}, "run": {"seed": 2}})
    # a price of 1e31 per W, as the virtual queue reaches on the printed scenario's late slots (a scenario's own
    # gamma is bounded at 1e12: the price here is the state the policy gets to, not a configuration)
    sc = dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, gamma=1e31))
    setup = prepare(sc)
    rng = np.random.default_rng(9)
    x = setup.r0 + scale * rng.standard_normal((4, 9))
    d = setup.draws.slot(0)
    from link.csi import estimate

    return setup, Observation(0, x, setup.r0, estimate(sc.channel, d.fading, d.pilot_noise))


@pytest.mark.parametrize("power", [{"average_dbw": None}, {"average_dbw": None, "peak_dbw": -100.0},
                                   {"scope": "per_follower", "average_dbw": None, "peak_dbw": -100.0}],
                         ids=["no cap", "total cap", "per-follower cap"])
def test_semantic_serves_a_diverging_swarm_whose_gain_is_huge(power):
    """||c||^2 about 1e60 at a price of 1e31 per W (the printed scenario's late slots): the exact gain of every
    follower is above 1e20, far above P_on = 1, so every follower is served, with or without a cap."""
    setup, obs = huge_state_case(1e29, power)
    policy = SemanticPolicy(setup.ctx)
    f, c = policy.problem(obs)
    assert np.sum(c * c, axis=1).min() > 1e58
    lam = policy.err_var * policy.err_weight + policy.price() / policy.p_d
    for m in range(4):  # the exact gain of the uncapped solution: the capped one is below it, but above P_on
        ue = exact.ridge(f[m], c[m], lam[m])
        assert float(exact.ridge_gain(f[m], c[m], lam[m], ue)) > 1e20
    decision = policy.decide(obs)
    assert decision.delta.all()
    assert np.all(np.sum(decision.u ** 2, axis=1) > 0)


def test_hold_saving_does_not_cancel():
    """The hold-aware policy's saving of a transmission against the exact J_0 - J(u*): ||f||^2 ~ 1e41 (a vehicle far
    off) and a setpoint that moves it by ~1e-10 per unit, so the saving (~1e22) is 1e-19 of either cost."""
    rng = np.random.default_rng(4)
    m, rows, n_t = 2, 18, 12
    f = rng.standard_normal((m, rows)) * 1e20
    m_stack = rng.standard_normal((m, rows, 9)) * 1e-10
    held, s_ref = rng.standard_normal((m, 9)) * 3.0, rng.standard_normal((m, 9))
    hhat = rng.standard_normal((m, 9, n_t))
    hinv = np.linalg.pinv(hhat)
    kappa, rho, lam = 0.99, 0.3, np.array([0.7, 2.0])
    e = np.eye(9)
    for k in range(m):
        a = np.concatenate([kappa * m_stack[k], np.sqrt(rho) * kappa * e, np.sqrt(lam[k]) * hinv[k]])
        b = np.concatenate([f[k] - m_stack[k] @ held[k] + kappa * m_stack[k] @ s_ref[k],
                            np.sqrt(rho) * (kappa - 1.0) * s_ref[k], np.sqrt(lam[k]) * hinv[k] @ s_ref[k]])
        d = ridge_solve(a[None], b[None], np.zeros(1))[0]
        fast = silence_saving(f[k:k + 1], m_stack[k:k + 1], held[k:k + 1], s_ref[k:k + 1], hinv[k:k + 1], kappa,
                              rho, lam[k:k + 1], (a @ d)[None])[0]
        # exact: J_0 - min_d ||b + A d||^2, b from the inputs in rationals (in float its first block, f + 1e-9,
        # is f: the policy never forms it for the saving), A as the policy forms it
        fr, mr = exact.rational(f[k]), exact.rational(m_stack[k])
        hr, sr = exact.rational(held[k]), exact.rational(s_ref[k])
        kr = Fraction(kappa)
        b1 = [fi - mh + kr * ms for fi, mh, ms in zip(fr, exact.matvec(mr, hr), exact.matvec(mr, sr))]
        br = b1 + exact.rational(b[rows:])
        ar = exact.rational(a)
        de = exact.ridge(ar, br, 0.0)
        resid = [bi + ri for bi, ri in zip(br, exact.matvec(ar, de))]
        dev = [h - s for h, s in zip(hr, sr)]
        j0 = exact.dot(fr, fr) + Fraction(rho) * exact.dot(dev, dev)
        true = float(j0 - exact.dot(resid, resid))
        assert abs(fast / true - 1.0) < 1e-6, (fast, true)
        written_out = float(np.dot(f[k], f[k]) + rho * np.dot(held[k] - s_ref[k], held[k] - s_ref[k])
                            - np.sum((b + a @ d) ** 2))
        assert abs(written_out / true - 1.0) > 1e-3  # the plain difference is wrong here: the test can fail


class Recording:
    def __init__(self, inner):
        self.inner, self.name, self.obs = inner, inner.name, []

    def decide(self, obs):
        self.obs.append(obs)
        return self.inner.decide(obs)


@pytest.mark.parametrize("gamma", [0.0, 1.0])
def test_theorem_2_reduced_form_is_exact_on_printed_scenario_states(gamma):
    """Theorem 2 on the states of a printed-scenario run (diverging at +13 dB/slot: ||e|| from 1e3 to 1e20 in
    15 slots), against the exact formula ``u_m = -(1/M) (B_m Hhat_m)^+ [Pi e]_m`` in rationals (q_m = 1/M exactly
    for M >= 2).  The dense 9M x 9M oracle is not the reference here: it is 6e-7 off at gamma = 1 on these
    states (docs/policies.md)."""
    from groundstation.lab.engine import run
    from swarm_scenario.load import load_scenario

    sc = load_scenario("configs/paper/fig2_printed.toml", ["swarm.followers=3", "run.slots=16", "leader.policy=paper",
                                                           "run.seed=1", f"leader.gamma={gamma}"])
    setup = prepare(sc)
    policy = PaperPolicy(setup.ctx)
    rec = Recording(policy)
    run(sc, setup=setup, policy=rec)
    for t in (1, 8, 15):
        obs = rec.obs[t]
        pe = policy.pi_blocks * (obs.x - obs.r)
        ref = np.array([exact.to_float(exact.ridge(exact.matmul(exact.rational(setup.model.b[m]),
                                                                exact.rational(obs.hhat[m])),
                                                   exact.rational(pe[m]), 0.0)) / 3 for m in range(3)])
        u = policy.decide_reduced(obs).u
        assert np.linalg.norm(u - ref) < SOLVE_RTOL * np.linalg.norm(ref), t
