"""The Riccati design under losses (p_d < 1) and the fluctuation part of its stationary power, against oracles.

Oracles (groundstation/policies/riccati.py's module docstring, implemented independently here):

- N(P) as the expectation over independent Bernoulli(p_d) deliveries, by enumerating the 2^M delivery patterns
  Delta: N = E[(Delta B)^T P (Delta B)] + blockdiag(p_d lambda_m I), lambda_m = sigma_e^2 Tr(B_m^T P_mm B_m) +
  price/p_d (a loop over followers); Pi(P) = P - p_d^2 P B N^-1 B^T P (the minimum over u of the expected
  cost-to-go) and L = I - p_d^2 P B N^-1 B^T;
- the fluctuation power Tr(K Sigma K^T), Sigma the solution of Sigma = A_cl Sigma A_cl^T + W by
  scipy.linalg.solve_discrete_lyapunov, W assembled source by source from the docstring of stationary_power:
  plant noise, receiver noise through B_m (every slot, or when delivered), CSI error sigma_e^2 p_d ||u_m||^2
  B_m B_m^T, losses p_d (1 - p_d) (beta B_m u_m)(beta B_m u_m)^T;
- g rho(A_cl) < 1 for the affine term, at a closed loop built by hand (rho exactly 1 must raise).

Found untested by the mutation pass of issue 17 (the DARE comparison is at p_d = 1 only).
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg

from groundstation.policies.riccati import (Plant, RiccatiDesignError, RiccatiSolution, affine_term, riccati_map,
                                            solve_channel_averaged_riccati, stationary_power)

M, D9 = 2, 9
BETA = 1.5


def system(seed=0):
    rng = np.random.default_rng(seed)
    n = M * D9
    a = rng.standard_normal((n, n))
    a *= 0.9 / np.max(np.abs(np.linalg.eigvals(a)))
    b = rng.standard_normal((M, D9, D9)) + 2.0 * np.eye(D9)
    return a, BETA * b, b


def oracle_terms(p, b_avg, b, err_var, price, p_d):
    """N, Pi and L by enumeration of the delivery patterns."""
    n = p.shape[0]
    bb = scipy.linalg.block_diag(*b_avg)
    lam = np.array([err_var * np.trace(b[m].T @ p[m * D9:(m + 1) * D9, m * D9:(m + 1) * D9] @ b[m])
                    + price / p_d for m in range(M)])
    expected = np.zeros((n, n))
    for pattern in itertools.product([0, 1], repeat=M):
        prob = np.prod([p_d if d else 1.0 - p_d for d in pattern])
        delta = np.kron(np.diag(pattern).astype(float), np.eye(D9))
        expected += prob * (delta @ bb).T @ p @ (delta @ bb)
    nmat = expected + np.kron(np.diag(p_d * lam), np.eye(D9))
    gain = np.linalg.solve(nmat, bb.T @ p)
    post = p - p_d ** 2 * p @ bb @ gain
    closed = np.eye(n) - p_d ** 2 * p @ bb @ np.linalg.solve(nmat, bb.T)
    return nmat, post, closed


@pytest.mark.parametrize("p_d", [0.6, 0.9])
def test_riccati_map_is_the_expected_cost_over_delivery_patterns(p_d):
    a, b_avg, b = system(1)
    rng = np.random.default_rng(2)
    x = rng.standard_normal((M * D9, M * D9))
    p = np.eye(M * D9) + 0.3 * x @ x.T  # any P > 0
    _, post, _ = oracle_terms(p, b_avg, b, 0.05, 0.7, p_d)
    want = np.eye(M * D9) + a.T @ post @ a
    np.testing.assert_allclose(riccati_map(p, a, b_avg, b, 0.05, 0.7, p_d), want, rtol=1e-10,
                               atol=1e-10 * np.max(np.abs(want)))


@pytest.mark.parametrize("p_d", [0.6, 0.9])
def test_the_solution_under_losses_is_the_fixed_point_of_the_oracle_map(p_d):
    a, b_avg, b = system(3)
    sol = solve_channel_averaged_riccati(a, b_avg, b, 0.05, 0.7, p_d)
    _, post, closed = oracle_terms(sol.p, b_avg, b, 0.05, 0.7, p_d)
    scale = np.max(np.abs(sol.p))
    np.testing.assert_allclose(np.eye(M * D9) + a.T @ post @ a, sol.p, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(sol.post, post, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(sol.closed, closed, rtol=0, atol=1e-9)


def hand_solution(closed_scale, n=D9):
    eye = np.eye(n)
    return RiccatiSolution(p=2.0 * eye, post=2.0 * eye, closed=closed_scale * eye, lam=np.ones(1), iterations=1,
                           price=1.0)


def test_affine_term_checks_that_the_target_grows_slower_than_the_loop_contracts():
    """A = I, A_cl = L^T A = 0.5 I: g rho = g / 2.  g = 2 is exactly 1 and g = 3 is 1.5: both raise (by default);
    g = 1: S = (I - 0.5 I)^-1 * 2 * (1 - 1) I = 0; A = 0.5 I, g = 1: S = (0.75)^-1 * 0.5 * 2 * (-0.5) I = -2/3 I."""
    eye = np.eye(D9)
    for g in (2.0, 3.0):
        with pytest.raises(RiccatiDesignError, match="grows faster"):
            affine_term(hand_solution(0.5), eye, g)
    # unchecked, g = 3: S = (I - 1.5 I)^-1 * 2 * (1 - 3) I = 8 I
    np.testing.assert_allclose(affine_term(hand_solution(0.5), eye, 3.0, check=False), 8.0 * eye, rtol=1e-15)
    np.testing.assert_array_equal(affine_term(hand_solution(0.5), eye, 1.0), np.zeros((D9, D9)))
    np.testing.assert_allclose(affine_term(hand_solution(0.5), 0.5 * eye, 1.0), -2.0 / 3.0 * eye, rtol=1e-15)


def oracle_power(sol, s_mat, plant):
    nmat, _, _ = oracle_terms(sol.p, plant.b_avg, plant.b, plant.err_var, sol.price, plant.p_d)
    n = plant.a.shape[0]
    eye = np.eye(n)
    bb = scipy.linalg.block_diag(*plant.b_avg)
    g, p_d = plant.target_gain, plant.p_d
    gmat = p_d * np.linalg.solve(nmat, bb.T)
    keep = eye - p_d * bb @ gmat @ sol.p
    d = plant.a - g * eye
    e_bar = np.linalg.solve(eye - keep @ plant.a, keep @ d @ plant.r - g * p_d * bb @ gmat @ s_mat @ plant.r)
    u_bar = -gmat @ (sol.p @ (plant.a @ e_bar + d @ plant.r) + g * s_mat @ plant.r)
    w = plant.plant_noise_var * eye
    for m in range(M):
        blk = slice(m * D9, (m + 1) * D9)
        um = u_bar[blk]
        bm = plant.b[m]
        w[blk, blk] += plant.noise_var * (1.0 if plant.noise_always else p_d) * bm @ bm.T
        w[blk, blk] += plant.err_var * p_d * float(um @ um) * bm @ bm.T
        v = plant.b_avg[m] @ um
        w[blk, blk] += p_d * (1.0 - p_d) * np.outer(v, v)
    sigma = scipy.linalg.solve_discrete_lyapunov(keep @ plant.a, w)
    k = gmat @ sol.p @ plant.a
    return float(u_bar @ u_bar), float(np.trace(k @ sigma @ k.T))


SOURCES = {  # (err_var, p_d, noise_var, noise_always, plant_noise_var)
    "receiver noise when delivered": (0.0, 0.7, 0.3, False, 0.0),
    "receiver noise every slot": (0.0, 0.7, 0.3, True, 0.0),
    "CSI error": (0.08, 0.7, 0.0, False, 0.0),
    "losses": (0.0, 0.7, 0.0, False, 0.0),
    "plant noise": (0.0, 1.0, 0.0, False, 0.2),
    "all": (0.08, 0.8, 0.3, True, 0.2),
}


@pytest.mark.parametrize("source", list(SOURCES))
def test_stationary_power_source_by_source(source):
    err_var, p_d, noise_var, always, plant_noise = SOURCES[source]
    a, b_avg, b = system(4)
    g = 1.0
    r = np.random.default_rng(5).standard_normal(M * D9)
    plant = Plant(a, b_avg, b, r, g, err_var, p_d, noise_var, always, plant_noise)
    sol = solve_channel_averaged_riccati(a, b_avg, b, err_var, 0.5, p_d)
    s_mat = affine_term(sol, a, g)
    mean, fluct = stationary_power(sol, s_mat, plant)
    want_mean, want_fluct = oracle_power(sol, s_mat, plant)
    assert want_mean > 0.0 and want_fluct > 0.0
    assert mean == pytest.approx(want_mean, rel=1e-8)
    assert fluct == pytest.approx(want_fluct, rel=1e-8)
