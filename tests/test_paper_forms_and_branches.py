"""Theorem 2's policy: which form ``decide`` runs, the reduced form's two cases of q_m, and Theorem 1's alpha.

Oracles: the module docstring of ``groundstation.policies.paper`` (q_m = 1/M exactly when e has a component
outside range(F_m); q_m = s/(1 + M s), s = ||F_m^T e||^2 / gamma, when e lies in range(F_m)), evaluated here
directly with numpy on F_m = B_m Hhat_m; alpha = 2 max(||A||^2, g^2) worked by hand for a diagonal A; the
form named by the argument or by ``leader.paper.form`` (schema default 'reduced').  Found untested by the
mutation pass of issue 17 (the larger dense/reduced comparisons are out of the mutation selection).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.paper import PaperPolicy, theorem1_alpha


def setup_of(m, n_t, seed, gamma=0.5, form=None):
    leader = {"policy": "paper", "p_on": 0.0, "gamma": gamma}
    if form is not None:
        leader["paper"] = {"form": form}
    sc = scenario({"swarm": {"followers": m, "a_spectral_radius": 1.3}, "channel": {"n_t": n_t, "csi": "perfect"},
                   "leader": leader, "run": {"seed": seed}})
    return prepare(sc)


def observation(setup, e, seed=0):
    rng = np.random.default_rng(seed)
    r = rng.standard_normal(e.shape)
    return Observation(0, r + e, r, setup.draws.slot(0).fading)


def sherman_morrison_q(pol, obs, m):
    f = pol.ctx.model.b[m] @ obs.hhat[m]
    s = float(np.sum((f.T @ (obs.x - obs.r)[m]) ** 2)) / pol.gamma
    return s / (1.0 + pol.ctx.followers * s)


def test_theorem1_alpha_takes_the_target_gain_when_it_is_the_larger():
    """A = diag(0.5, 0.25): ||A||^2 = 0.25 < g^2 = 9, so alpha = 2 * 9 = 18; with g = 0.2 < 0.5, alpha = 0.5."""
    a = np.diag([0.5, 0.25])
    assert theorem1_alpha(a, 3.0) == pytest.approx(18.0, rel=1e-15)
    assert theorem1_alpha(a, 0.2) == pytest.approx(0.5, rel=1e-15)


def test_the_form_is_the_argument_else_the_configured_one():
    reduced_cfg, dense_cfg = setup_of(2, 12, 0), setup_of(2, 12, 0, form="dense")
    assert reduced_cfg.scenario.leader.paper.form == "reduced"  # the schema's default
    assert PaperPolicy(reduced_cfg.ctx).form == "reduced"
    assert PaperPolicy(dense_cfg.ctx).form == "dense"
    assert PaperPolicy(reduced_cfg.ctx, form="dense").form == "dense"
    assert PaperPolicy(dense_cfg.ctx, form="reduced").form == "reduced"


def test_decide_runs_the_named_form():
    """The dense form's decision is decide_dense's, the reduced form's decide_reduced's, to the last bit (the two
    agree only up to rounding: different computations)."""
    setup = setup_of(3, 12, 1)
    obs = observation(setup, np.random.default_rng(5).standard_normal((3, 9)))
    for form, method in (("dense", PaperPolicy.decide_dense), ("reduced", PaperPolicy.decide_reduced)):
        pol = PaperPolicy(setup.ctx, form=form)
        got, want = pol.decide(obs), method(pol, obs)
        assert got.delta.all()
        np.testing.assert_array_equal(got.delta, want.delta)
        np.testing.assert_array_equal(got.u, want.u)


@pytest.mark.parametrize("block", [0, 1, 2])
def test_error_in_one_block_inside_the_range_gives_sherman_morrison(block):
    """M = 3, N_t = 12 (F_m of full row rank: range(F_m) is all of block m): e nonzero in one block only.  That
    follower's e lies in range(F_m): q = s/(1 + M s); every other follower sees e outside its range: q = 1/M."""
    setup = setup_of(3, 12, 2, gamma=200.0)
    e = np.zeros((3, 9))
    e[block] = np.random.default_rng(block).standard_normal(9)
    obs = observation(setup, e)
    pol = PaperPolicy(setup.ctx)
    q, trigger, _ = pol.reduced_terms(obs)
    want = np.full(3, 1.0 / 3.0)
    want[block] = sherman_morrison_q(pol, obs, block)
    assert want[block] < 1.0 / 3.0 - 1e-3
    np.testing.assert_allclose(q, want, rtol=1e-12)
    pe = pol.pi_blocks * e
    np.testing.assert_allclose(trigger, want * np.sum(pe * pe), rtol=1e-12)


def test_fewer_antennas_than_fields_in_range_or_not():
    """N_t = 6 < 9: range(F_m) is 6-dimensional.  e in one block, generic: it has a component outside the range
    (q = 1/M); e = F_m w: inside (q = s/(1 + M s))."""
    setup = setup_of(3, 6, 3, gamma=200.0)
    pol = PaperPolicy(setup.ctx)
    rng = np.random.default_rng(7)
    e = np.zeros((3, 9))
    e[1] = rng.standard_normal(9)
    obs = observation(setup, e)
    q, _, _ = pol.reduced_terms(obs)
    np.testing.assert_allclose(q, 1.0 / 3.0, rtol=1e-14)
    e[1] = setup.ctx.model.b[1] @ obs.hhat[1] @ (0.1 * rng.standard_normal(6))
    obs = Observation(0, obs.r + e, obs.r, obs.hhat)
    q, _, _ = pol.reduced_terms(obs)
    want = np.array([1.0 / 3.0, sherman_morrison_q(pol, obs, 1), 1.0 / 3.0])
    assert want[1] < 1.0 / 3.0 - 1e-3
    np.testing.assert_allclose(q, want, rtol=1e-9)


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_q_is_one_over_m_at_any_scale_of_a_spread_error(scale):
    """Every block of e nonzero: each follower sees e outside its range, q = 1/M exactly, however small or large
    e is (the cut-off is relative to ||e||^2)."""
    setup = setup_of(3, 12, 4)
    e = scale * np.random.default_rng(11).standard_normal((3, 9))
    q, _, _ = PaperPolicy(setup.ctx).reduced_terms(observation(setup, e))
    np.testing.assert_allclose(q, 1.0 / 3.0, rtol=1e-14)


def test_on_target_q_is_zero():
    """e = 0: q_m = e^T S_m^+ e = 0 (e has no component outside range(F_m): the Sherman-Morrison case, s = 0), and
    the trigger and the input are 0."""
    setup = setup_of(3, 12, 5)
    q, trigger, fpe = PaperPolicy(setup.ctx).reduced_terms(observation(setup, np.zeros((3, 9))))
    assert q.tolist() == [0.0, 0.0, 0.0] and trigger.tolist() == [0.0, 0.0, 0.0] and not fpe.any()
