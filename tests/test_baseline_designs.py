"""The baselines' design inputs: the static channel H_s and the CSI-aware LQR without feed-forward (survivors of the
mutation pass of issue 17).

Oracles: ``baselines.static_channel``'s docstring (the rectangular identity or the all-ones matrix, 9 x N_t) and
``csi_lqr``'s module docstring: with ``feedforward = false`` the law is ``s = -K e``, ``K = (R I + B^T P B)^{-1}
B^T P A`` with P from scipy's DARE of (A, blockdiag(B_m), I, R I), which needs no cross term S, so a target that
grows faster than the closed loop contracts (where the feed-forward design must refuse) is no obstacle.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.baselines import static_channel
from groundstation.policies.csi_lqr import CsiLqrPolicy
from groundstation.policies.riccati import RiccatiDesignError


@pytest.mark.parametrize("n_t", [4, 9, 12])
def test_the_static_channels(n_t):
    np.testing.assert_array_equal(static_channel("ones", n_t), np.ones((9, n_t)))
    eye = static_channel("identity", n_t)
    assert eye.shape == (9, n_t)
    np.testing.assert_array_equal(eye, [[float(i == j) for j in range(n_t)] for i in range(9)])


def test_csi_lqr_without_feedforward_needs_no_cross_term():
    """R = 100 and g = 5: g rho(A_cl) > 1, the feed-forward design refuses; the plain gain is built and is the DARE's."""
    def ctx(feedforward):
        return prepare(scenario({"swarm": {"followers": 2, "target_gain": 5.0},
                                 "leader": {"policy": "csi_lqr", "power": {"average_dbw": None},
                                            "csi_lqr": {"feedforward": feedforward, "input_weight": 100.0}}})).ctx

    with pytest.raises(RiccatiDesignError, match="the target grows faster"):
        CsiLqrPolicy(ctx(True))
    c = ctx(False)
    pol = CsiLqrPolicy(c)
    a = c.model.dense_a()
    bb = scipy.linalg.block_diag(*c.model.b)
    n = a.shape[0]
    p = scipy.linalg.solve_discrete_are(a, bb, np.eye(n), 100.0 * np.eye(n))
    k = np.linalg.solve(100.0 * np.eye(n) + bb.T @ p @ bb, bb.T @ p @ a)
    rng = np.random.default_rng(3)
    x, r = rng.standard_normal((2, 9)), rng.standard_normal((2, 9))
    h = rng.standard_normal((2, 9, c.n_t))  # N_t = 12 >= 9: H Hhat^+ = I, the follower receives s itself
    d = pol.decide(Observation(0, x, r, h))
    assert d.delta.all()
    np.testing.assert_allclose(np.einsum("mij,mj->mi", h, d.u).reshape(-1), -k @ (x - r).reshape(-1),
                               rtol=1e-6, atol=1e-9)
