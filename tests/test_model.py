"""The paper's linear model: ring structure, dense equivalence, scaling."""
from __future__ import annotations

import numpy as np
import pytest

from swarm_scenario.schema import SwarmConfig
from swarm_sim.paper_model import build_paper_model, dense_ring, initial_state, spectral_radius


def raw(m, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((m, 9, 9)), rng.standard_normal((m, 9, 9))


@pytest.mark.parametrize("m", [1, 2, 3, 7])
def test_ring_matches_the_printed_structure(m):
    a_raw, b_raw = raw(m)
    model = build_paper_model(SwarmConfig(followers=m), a_raw, b_raw)
    dense = model.dense_a()
    for i in range(m):  # 1-based: block row i+1 holds A_ii at columns i+1 and (i+1 mod M) + 1
        n = ((i + 1) % m) + 1 - 1
        for j in range(m):
            block = dense[9 * i: 9 * i + 9, 9 * j: 9 * j + 9]
            expected = a_raw[i] if j in (i, n) else np.zeros((9, 9))
            np.testing.assert_array_equal(block, expected)
    x = np.random.default_rng(1).standard_normal((m, 9))
    np.testing.assert_allclose(model.a_times(x).ravel(), dense @ x.ravel(), rtol=1e-12, atol=1e-12)


def test_even_ring_is_singular_odd_is_not():
    for m, singular in [(2, True), (4, True), (3, False), (5, False)]:
        a_raw, b_raw = raw(m, 3)
        dense = build_paper_model(SwarmConfig(followers=m), a_raw, b_raw).dense_a()
        smallest = np.linalg.svd(dense, compute_uv=False)[-1]
        assert (smallest < 1e-9) == singular, (m, smallest)


def test_step_is_equation_two():
    m = 3
    a_raw, b_raw = raw(m, 4)
    model = build_paper_model(SwarmConfig(followers=m, plant_noise_var=0.25), a_raw, b_raw)
    rng = np.random.default_rng(9)
    x, u, w = rng.standard_normal((m, 9)), rng.standard_normal((m, 9)), rng.standard_normal((m, 9))
    bhat = sum(model.dense_b_hat(i) @ u[i] for i in range(m))
    expected = model.dense_a() @ x.ravel() + bhat + 0.5 * w.ravel()
    np.testing.assert_allclose(model.step(x, u, w).ravel(), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m", [2, 5, 140])
def test_spectral_radius_scaling(m):
    a_raw, b_raw = raw(m, 5)
    model = build_paper_model(SwarmConfig(followers=m, a_spectral_radius=0.9), a_raw, b_raw)
    assert spectral_radius(model.a_self, model.a_next) == pytest.approx(0.9, rel=1e-8)
    scaled = build_paper_model(SwarmConfig(followers=m, a_scale=0.5), a_raw, b_raw)
    np.testing.assert_array_equal(scaled.a_self, 0.5 * a_raw)


def test_initial_state_broadcasts():
    x0, r0 = initial_state(SwarmConfig(followers=2, x0=1.0, r0=tuple(float(i) for i in range(9))))
    assert x0.shape == (2, 9) and np.all(x0 == 1.0)
    np.testing.assert_array_equal(r0[1], np.arange(9.0))


def test_dense_ring_of_single_follower_is_the_block():
    a = raw(1)[0]
    np.testing.assert_array_equal(dense_ring(a, np.zeros_like(a)), a[0])


def test_matrices_file_replaces_the_random_model(tmp_path):
    from conftest import scenario
    from swarm_sim.paper_model import paper_setup
    from swarm_scenario.validate import ScenarioError

    rng = np.random.default_rng(0)
    a, b = 0.1 * rng.standard_normal((4, 9, 9)), rng.standard_normal((4, 9, 9))
    path = tmp_path / "m.npz"
    np.savez(path, a_self=a, a_next=np.zeros_like(a), b=b)
    ps = paper_setup(scenario({"swarm": {"matrices": str(path)}}))
    np.testing.assert_array_equal(ps.model.a_self, a)
    np.testing.assert_array_equal(ps.model.b, b)
    assert not ps.model.a_next.any()
    np.savez(tmp_path / "bad.npz", a_self=a[:2], a_next=a[:2], b=b[:2])
    for bad in (tmp_path / "bad.npz", tmp_path / "none.npz"):
        with pytest.raises(ScenarioError) as info:
            paper_setup(scenario({"swarm": {"matrices": str(bad)}}))
        assert info.value.problems[0][1] == "swarm.matrices"
