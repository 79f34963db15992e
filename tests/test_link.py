"""Channel, pilot estimator, zero-forcing radio and loss models."""
from __future__ import annotations

import numpy as np
import pytest

from link.csi import csi_stats, estimate, pilot_estimate
from link.loss import LossProcess
from link.radio import deliver, pinv_apply, precode, received_snr, transmit_power, wire_setpoint
from swarm_scenario.schema import BernoulliLoss, ChannelConfig, GilbertElliottLoss, NoLoss, SnrOutageLoss


def test_pilot_estimate_statistics():
    rng = np.random.default_rng(0)
    n, p = 200_000, 4.0
    h = rng.standard_normal(n)
    hhat = pilot_estimate(h, rng.standard_normal(n), p)
    err = hhat - h
    assert abs(err.mean()) < 4 * np.sqrt(1 / p / n)
    assert err.var() == pytest.approx(1 / p, rel=0.02)
    stats = csi_stats(ChannelConfig(csi="pilot", pilot_power_dbw=10 * np.log10(p)))
    # E[H | Hhat] = kappa Hhat: the regression slope of h on hhat, and the residual variance
    slope = (h @ hhat) / (hhat @ hhat)
    assert slope == pytest.approx(stats.kappa, rel=0.01)
    assert (h - stats.kappa * hhat).var() == pytest.approx(stats.error_var, rel=0.02)


def test_perfect_csi_is_the_channel():
    rng = np.random.default_rng(1)
    h = rng.standard_normal((3, 9, 4))
    assert estimate(ChannelConfig(csi="perfect"), h, rng.standard_normal(h.shape)) is h
    assert csi_stats(ChannelConfig(csi="perfect")).error_var == 0.0


@pytest.mark.parametrize("n_t", [4, 9, 12, 30])
def test_zero_forcing_identity_with_perfect_csi(n_t):
    """uhat = H Hhat^+ (Hhat u) + v equals H u + v when Hhat = H, for N_t below, equal to and above 9."""
    rng = np.random.default_rng(n_t)
    m = 5
    h = rng.standard_normal((m, 9, n_t))
    u = rng.standard_normal((m, n_t))
    v = rng.standard_normal((m, 9))
    z = precode(h, wire_setpoint(h, u))
    out = deliver(h, z, v, np.ones(m, dtype=bool), noise_always=True)
    np.testing.assert_allclose(out, np.einsum("mij,mj->mi", h, u) + v, rtol=1e-9, atol=1e-9)
    if n_t <= 9:  # the radiated vector is u itself, so its power is ||u||^2
        np.testing.assert_allclose(transmit_power(z), np.sum(u * u, axis=1), rtol=1e-9)
    else:  # it is u projected on Hhat's row space: never more power
        assert np.all(transmit_power(z) <= np.sum(u * u, axis=1) * (1 + 1e-12))


def test_pinv_apply_matches_numpy_pinv():
    rng = np.random.default_rng(3)
    for shape in [(4, 9, 3), (4, 9, 9), (4, 9, 14)]:
        a = rng.standard_normal(shape)
        y = rng.standard_normal(shape[:2])
        np.testing.assert_allclose(pinv_apply(a, y), np.einsum("mij,mj->mi", np.linalg.pinv(a), y), rtol=1e-8,
                                   atol=1e-10)
    singular = np.zeros((2, 9, 9))
    singular[:, 0, 0] = 1.0
    np.testing.assert_allclose(pinv_apply(singular, np.ones((2, 9))), np.linalg.pinv(singular) @ np.ones(9))


def test_deliver_noise_options():
    h = np.ones((2, 9, 3))
    z = np.ones((2, 3))
    v = np.full((2, 9), 0.5)
    rx = np.array([True, False])
    always = deliver(h, z, v, rx, noise_always=True)
    only = deliver(h, z, v, rx, noise_always=False)
    np.testing.assert_array_equal(always[0], 3.5)  # H z + v: 3 + 0.5
    np.testing.assert_array_equal(always[1], 0.5)  # not received: the noise alone, as printed
    np.testing.assert_array_equal(only[0], 3.5)
    np.testing.assert_array_equal(only[1], 0.0)  # not received: nothing


def _rates(cfg, slots=40_000, m=4, seed=0, snr=None):
    rng = np.random.default_rng(seed)
    proc = LossProcess(cfg, m)
    return np.mean([proc.step(rng.random((m, 2)), snr).mean() for _ in range(slots)]), proc


def test_loss_models_hit_their_rates():
    assert _rates(NoLoss(), 100)[0] == 0.0
    rate, proc = _rates(BernoulliLoss(p=0.2))
    assert rate == pytest.approx(0.2, abs=0.01) and proc.mean_delivery() == pytest.approx(0.8)
    ge = GilbertElliottLoss(p_good_to_bad=0.05, p_bad_to_good=0.2, loss_good=0.01, loss_bad=0.9)
    rate, proc = _rates(ge)
    assert rate == pytest.approx(1 - proc.mean_delivery(), abs=0.02)
    assert 1 - proc.mean_delivery() == pytest.approx(0.8 * 0.01 + 0.2 * 0.9)


def test_gilbert_elliott_moves_its_state_before_it_draws_the_loss():
    """Hand-worked slots (module docstring: column 0 drives the transition, then lost iff U1 < loss[state]).

    p_gb = 0.3, p_bg = 0.6, loss_good = 0.1, loss_bad = 0.8; the link starts good."""
    ge = GilbertElliottLoss(p_good_to_bad=0.3, p_bad_to_good=0.6, loss_good=0.1, loss_bad=0.8)
    proc = LossProcess(ge, 1)
    #          (U0,  U1)   state after the transition, lost
    slots = [((0.5, 0.5), False, False),  # stays good (0.5 >= 0.3); 0.5 >= 0.1: delivered
             ((0.2, 0.5), True, True),  # good -> bad (0.2 < 0.3) in this slot; 0.5 < 0.8: lost
             ((0.7, 0.85), True, False),  # stays bad (0.7 >= 0.6); 0.85 >= 0.8: delivered
             ((0.5, 0.5), False, False),  # bad -> good (0.5 < 0.6); 0.5 >= 0.1: delivered (bad would lose it)
             ((0.9, 0.05), False, True),  # stays good; 0.05 < 0.1: lost
             ((0.29, 0.79), True, True)]  # good -> bad; 0.79 < 0.8: lost
    for (u0, u1), bad, lost in slots:
        got = proc.step(np.array([[u0, u1]]))
        assert bool(proc.bad[0]) is bad and bool(got[0]) is lost, (u0, u1)
    # the real-time halves (advance at the slot start, lost per frame) are the same process
    split = LossProcess(ge, 1)
    for (u0, u1), bad, lost in slots:
        split.advance(np.array([[u0, u1]]))
        assert bool(split.lost(np.array([[u0, u1]]))[0]) is lost


def test_gilbert_elliott_losses_come_in_bursts():
    ge = GilbertElliottLoss(p_good_to_bad=0.02, p_bad_to_good=0.1, loss_good=0.0, loss_bad=1.0)
    rng = np.random.default_rng(2)
    proc = LossProcess(ge, 1)
    seq = np.array([proc.step(rng.random((1, 2)))[0] for _ in range(50_000)])
    p_lost_after_lost = np.mean(seq[1:][seq[:-1]])
    assert p_lost_after_lost == pytest.approx(0.9, abs=0.02)  # stays bad with 1 - p_bad_to_good
    assert seq.mean() == pytest.approx(0.02 / 0.12, abs=0.02)


def test_snr_outage():
    h = np.ones((2, 9, 1))
    z = np.array([[1.0], [0.1]])
    snr = received_snr(h, z, noise_var=1.0)
    np.testing.assert_allclose(snr, [1.0, 0.01])
    # per antenna and per unit of noise: ||H z||^2 = 9 z^2 over N_r = 9 antennas and noise_var = 0.5
    np.testing.assert_allclose(received_snr(h, z, noise_var=0.5), [2.0, 0.02])
    proc = LossProcess(SnrOutageLoss(threshold_db=-10.0), 2)
    np.testing.assert_array_equal(proc.step(np.zeros((2, 2)), snr), [False, True])
    assert np.all(np.isinf(received_snr(h, z, 0.0)))
    with pytest.raises(ValueError):
        proc.step(np.zeros((2, 2)), None)


def test_a_waiting_board_publishes_its_last_report_again_until_the_answer_comes():
    """SlotBoard.wait(..., resend=): a sample published before its subscriber was matched is lost for good, so a
    participant that waits sends its last report again every RESEND_S; it stops when the answer is there."""
    import time

    from link.fabric import Missing, SlotBoard

    board = SlotBoard()
    calls = []

    def resend():
        calls.append(time.monotonic())
        if len(calls) == 3:  # the peer finally hears it and answers
            board.put("link", 7, "report")

    t0 = time.monotonic()
    assert board.wait(["link"], 7, 5.0, resend=resend) == {"link": "report"}
    assert len(calls) == 3 and 3 * SlotBoard.RESEND_S * 0.9 <= time.monotonic() - t0 < 3 * SlotBoard.RESEND_S + 1.0
    calls.clear()
    board.put("sim", 8, {0: 1})
    board.wait_until(lambda: board.get("sim", 8) is not None, 5.0, "sim", 8, resend=resend)
    assert calls == []  # there already: nothing sent again
    with pytest.raises(Missing):
        board.wait(["csi"], 9, 1.2, resend=lambda: calls.append(1))
    assert len(calls) == 2  # at 0.5 and 1.0 s, then the timeout
