"""semantic_riccati's design on each of its paths: a fixed design price, the average budget, neither; with and
without the affine term; the identity weight; under losses.

Oracles: groundstation/policies/semantic_riccati.py's module docstring and ``[leader.riccati]``'s schema text:
the design solves the channel-averaged Riccati equation at the delivery probability p_d = 1 - p of the
scenario's Bernoulli losses (checked by ``riccati_residual`` at that p_d, whose map
tests/test_riccati_losses_and_noise.py checks against an enumeration of the delivery patterns); with
``affine = true`` S is ``affine_term`` of that solution (S = (I - g A^T L)^-1 A^T Pi (A - g I)), with
``affine = false`` there is no S; the design's plant carries the scenario's noises (receiver noise in every
slot iff not noise_only_when_received, plant noise variance ``swarm.plant_noise_var``); ``weight = 'identity'``
has no design (design price None).  Found untested by the mutation pass of issue 17.
"""
from __future__ import annotations

import numpy as np
import pytest

import groundstation.policies.semantic_riccati as semantic_riccati_mod
from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies.riccati import affine_term, riccati_residual
from groundstation.policies.semantic_riccati import SemanticRiccatiPolicy

P_LOSS = 0.25


def policy(riccati=None, average_dbw=None, only_when_received=True, plant_noise_var=None):
    swarm = {"followers": 2}
    if plant_noise_var is not None:
        swarm["plant_noise_var"] = plant_noise_var
    sc = scenario({"swarm": swarm,
                   "channel": {"loss": {"kind": "bernoulli", "p": P_LOSS}, "noise_only_when_received": only_when_received},
                   "leader": {"policy": "semantic_riccati", "riccati": riccati or {},
                              "power": {"scope": "total", "average_dbw": average_dbw}}})
    setup = prepare(sc)
    return SemanticRiccatiPolicy(setup.ctx), setup


def residual_at(pol, p_d):
    model = pol.ctx.model
    plant_b = model.b
    beta = np.sqrt(pol.ctx.n_t * pol.kappa ** 2 / pol.ctx.csi.kappa)
    return riccati_residual(pol.solution, model.dense_a(), beta * plant_b, plant_b, pol.err_var, pol.solution.price,
                            p_d)


@pytest.mark.parametrize("riccati", [{"design_price": 0.5}, {}], ids=["design price", "gamma"])
@pytest.mark.parametrize("affine", [True, False])
def test_a_design_without_a_budget_is_at_the_delivery_probability(riccati, affine):
    pol, setup = policy({**riccati, "affine": affine})
    p_d = 1.0 - P_LOSS
    assert pol.p_d == pytest.approx(p_d, rel=1e-15)
    want_price = riccati.get("design_price", setup.scenario.leader.gamma)
    assert pol.design_price == pytest.approx(want_price, rel=1e-15)
    assert residual_at(pol, p_d) < 1e-9
    assert residual_at(pol, 1.0) > 1e-4  # the equation without losses is another one
    if affine:
        np.testing.assert_allclose(pol.s, affine_term(pol.solution, pol.ctx.model.dense_a(), pol.ctx.model.target_gain),
                                   rtol=1e-12, atol=1e-12)
        assert np.max(np.abs(pol.s)) > 0.0
    else:
        assert pol.s is None


@pytest.mark.parametrize("only_when_received", [True, False])
def test_the_budget_design_has_no_affine_term_when_asked_and_the_scenarios_noises(monkeypatch, only_when_received):
    seen = []
    real = semantic_riccati_mod.budget_price

    def spy(plant, *args, **kwargs):
        seen.append(plant)
        return real(plant, *args, **kwargs)

    monkeypatch.setattr(semantic_riccati_mod, "budget_price", spy)
    pol, _ = policy({"affine": False}, average_dbw=5.0, only_when_received=only_when_received, plant_noise_var=0.09)
    assert pol.s is None and pol.solution is not None
    (plant,) = seen
    assert plant.noise_always is (not only_when_received)
    assert plant.plant_noise_var == pytest.approx(0.09, rel=1e-12)
    assert plant.p_d == pytest.approx(1.0 - P_LOSS, rel=1e-15)


def test_the_identity_weight_has_no_design():
    pol, _ = policy({"weight": "identity"})
    assert pol.solution is None and pol.design_price is None and pol.s is None
    np.testing.assert_array_equal(pol.blocks, np.broadcast_to(np.eye(9), (2, 9, 9)))
