"""link.loss: the loss processes' long-run delivery, their stationary laws and their boundaries, fast.

Oracles: link/loss.py's docstring, worked by hand: Bernoulli(p) loses iff U1 < p (delivery 1 - p); Gilbert-Elliott
is a two-state Markov chain (good -> bad iff U0 < p_gb, bad -> good iff U0 < p_bg, then lost iff
U1 < loss[state]) whose stationary law is pi_bad = p_gb / (p_gb + p_bg), so the delivery is
1 - ((1 - pi_bad) loss_good + pi_bad loss_bad); SNR outage loses iff SNR < 10^(threshold/10); no loss and SNR
outage have delivery 1.  The stationary law is checked on 40,000 independent links after 25 slots (the chain
forgets its start as (1 - p_gb - p_bg)^t), within 5 standard deviations of the binomial count.  These replace,
in the mutation selection, the slow 50,000-slot runs of tests/test_link.py and tests/test_properties.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from link.loss import LossProcess
from swarm_scenario.schema import BernoulliLoss, GilbertElliottLoss, NoLoss, SnrOutageLoss

GE = GilbertElliottLoss(p_good_to_bad=0.1, p_bad_to_good=0.3, loss_good=0.05, loss_bad=0.6)


def test_mean_delivery_by_hand():
    assert LossProcess(NoLoss(), 3).mean_delivery() == 1.0
    assert LossProcess(BernoulliLoss(p=0.2), 3).mean_delivery() == pytest.approx(0.8, rel=1e-15)
    # pi_bad = 0.1 / 0.4 = 0.25: 1 - (0.75 * 0.05 + 0.25 * 0.6) = 0.8125
    assert LossProcess(GE, 3).mean_delivery() == pytest.approx(0.8125, rel=1e-15)
    ge2 = GilbertElliottLoss(p_good_to_bad=0.5, p_bad_to_good=0.5, loss_good=0.2, loss_bad=1.0)
    assert LossProcess(ge2, 1).mean_delivery() == pytest.approx(0.4, rel=1e-15)  # 1 - (0.1 + 0.5)
    assert LossProcess(SnrOutageLoss(threshold_db=3.0), 2).mean_delivery() == 1.0


def test_bernoulli_loses_iff_u1_is_below_p():
    proc = LossProcess(BernoulliLoss(p=0.25), 4)
    u = np.array([[0.9, 0.0], [0.0, 0.2499], [0.1, 0.25], [0.1, 0.9]])
    assert proc.step(u).tolist() == [True, True, False, False]
    assert proc.lost(u, idx=slice(1, 3)).tolist() == [True, False]
    assert not proc.bad.any()


def test_gilbert_elliott_transitions_are_strict_and_from_column_0():
    """U0 exactly p_gb keeps a good link good, exactly p_bg keeps a bad link bad; U1 exactly loss[state] delivers."""
    proc = LossProcess(GE, 6)
    proc.bad[:] = [False, False, True, True, True, False]
    # the last two: U1 below the transition probabilities, U0 above: no transition (column 0 decides)
    u = np.array([[0.1, 0.05], [0.0999, 0.5], [0.3, 0.6], [0.2999, 0.05], [0.9, 0.1], [0.9, 0.01]])
    lost = proc.step(u)
    assert proc.bad.tolist() == [False, True, True, False, True, False]
    assert lost.tolist() == [False, True, False, False, True, True]
    assert proc.lost(u, idx=[1, 3]).tolist() == [True, False]


def test_gilbert_elliott_reaches_its_stationary_law():
    n, slots = 40_000, 25
    proc = LossProcess(GE, n)
    rng = np.random.default_rng(17)
    for _ in range(slots):
        lost = proc.step(rng.random((n, 2)))
    pi_bad = 0.25
    assert abs(proc.bad.mean() - pi_bad) < 5.0 * np.sqrt(pi_bad * (1 - pi_bad) / n)
    rate = 1.0 - proc.mean_delivery()
    assert abs(lost.mean() - rate) < 5.0 * np.sqrt(rate * (1 - rate) / n)
    # loss in each state at its own rate
    assert abs(lost[proc.bad].mean() - 0.6) < 5.0 * np.sqrt(0.24 / proc.bad.sum())
    assert abs(lost[~proc.bad].mean() - 0.05) < 5.0 * np.sqrt(0.0475 / (~proc.bad).sum())


def test_snr_outage_loses_below_its_threshold():
    proc = LossProcess(SnrOutageLoss(threshold_db=10.0), 3)
    u = np.zeros((3, 2))
    assert proc.step(u, np.array([9.999, 10.0, 10.001])).tolist() == [True, False, False]
    with pytest.raises(ValueError, match=r"^snr_outage loss needs the slot's received SNR$"):
        proc.lost(u)


def test_no_loss_loses_nothing_in_the_shape_asked():
    proc = LossProcess(NoLoss(), 3)
    u = np.zeros((3, 2))
    got = proc.step(u)
    assert got.dtype == bool and got.tolist() == [False] * 3
    assert proc.lost(u, idx=slice(0, 1)).shape == (1,)


def test_an_unknown_loss_model_is_refused():
    with pytest.raises(TypeError, match=r"^unknown loss model <object object at"):
        LossProcess(object(), 2).lost(np.zeros((2, 2)))
