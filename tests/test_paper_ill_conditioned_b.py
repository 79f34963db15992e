"""Theorem 2's reduced form with ill-conditioned B_m: F_m^+ [Pi e]_m against exact rationals.

Oracle: tests/exact.py (exact rational arithmetic on the very float64 inputs): for N_t >= 9 and Hhat_m of full row
rank, F_m^+ y = F_m^T (F_m F_m^T)^-1 y with F_m = B_m Hhat_m, computed exactly.  The stated accuracy
(``PaperPolicy.reduced_terms``; swarm_scenario.batched: about 1e-12 relative up to cond = 1e7) comes from applying
the accurate solve with B_m first, then the pseudo-inverse of the Gaussian Hhat_m; the pseudo-inverse of the
product F_m alone is about 1e-10 off at cond(B_m) = 1e7.  N_t = 9 is the edge case of ``N_t >= 9``.
Found by the mutation pass of issue 17 (the B_m solve was replaceable by the pseudo-inverse of F_m unnoticed).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import exact
from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.paper import PaperPolicy


@pytest.mark.parametrize("n_t,seed", [(9, 1), (9, 2), (12, 3)])
def test_reduced_form_is_accurate_with_b_of_condition_1e7(n_t, seed):
    m = 2
    sc = scenario({"swarm": {"followers": m}, "channel": {"n_t": n_t, "csi": "perfect"}, "leader": {"policy": "paper"}})
    setup = prepare(sc)
    rng = np.random.default_rng(seed)
    b = np.stack([exact.conditioned((9, 9), 1e7, rng) for _ in range(m)])
    ctx = dataclasses.replace(setup.ctx, model=dataclasses.replace(setup.model, b=b))
    pol = PaperPolicy(ctx)
    x, r = rng.standard_normal((m, 9)), rng.standard_normal((m, 9))
    obs = Observation(0, x, r, setup.draws.slot(0).fading)
    _, _, fpe = pol.reduced_terms(obs)
    pe = pol.pi_blocks * (x - r)
    for k in range(m):
        f = exact.matmul(exact.rational(b[k]), exact.rational(obs.hhat[k]))
        ft = exact.transpose(f)
        want = exact.to_float(exact.matvec(ft, exact.solve(exact.matmul(f, ft), exact.rational(pe[k]))))
        np.testing.assert_allclose(fpe[k], want, rtol=0, atol=1e-12 * np.max(np.abs(want)))
