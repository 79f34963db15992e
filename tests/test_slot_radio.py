"""link.slot_radio: the real-time path (frames one by one) against the lockstep path (one call per slot).

The emulator in real time calls begin_realtime once per slot and deliver_one per frame as it arrives; the engine
and the lockstep emulator call begin and deliver_u.  Both radiate the leader's transmit vector u itself (eq. 3).  On the same draws they must make the same radio decisions
(docs/protocol.md): the lockstep path is the oracle of the real-time one, and both are checked against eq. (3).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from link.loss import LossProcess
from link.radio import wire_setpoint
from link.slot_radio import SlotRadio
from swarm_scenario.draws import SeededDraws


def channel(extra=None):
    base = {"channel": {"n_t": 12, "noise_var": 0.3, "csi": "pilot", "pilot_power_dbw": 10.0,
                        "noise_only_when_received": False,
                        "loss": {"kind": "gilbert_elliott", "p_good_to_bad": 0.3, "p_bad_to_good": 0.3,
                                 "loss_good": 0.2, "loss_bad": 0.9}}}
    sc = scenario(base if extra is None else {**base, "channel": {**base["channel"], **extra}})
    return sc.channel


@pytest.mark.parametrize("extra", [None, {"loss": {"kind": "snr_outage", "threshold_db": 3.0}},
                                   {"noise_only_when_received": True, "csi": "perfect"}])
def test_realtime_frames_get_what_the_lockstep_slot_gives(extra):
    ch = channel(extra)
    m, slots = 4, 25
    draws = SeededDraws(5, m, ch.n_t)
    lock, rt = SlotRadio(ch, m, LossProcess(ch.loss, m)), SlotRadio(ch, m, LossProcess(ch.loss, m))
    rng = np.random.default_rng(1)
    noise_std = np.sqrt(ch.noise_var)
    for t in range(slots):
        d = draws.slot(t)
        args = (d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
        hhat = lock.begin(*args)
        np.testing.assert_array_equal(rt.begin_realtime(*args), hhat)
        u = 3.0 * rng.standard_normal((m, ch.n_t))
        s = wire_setpoint(hhat, u)
        out = lock.deliver_u(u, np.ones(m, dtype=bool))
        for i in range(m):
            uhat, power, lost = rt.deliver_one(i, s[i], u[i])
            assert power == pytest.approx(float(u[i] @ u[i]), rel=1e-12)  # ||u||^2, not ||Hhat^+ Hhat u||^2
            assert power == pytest.approx(out.power[i], rel=1e-12) and lost == out.lost[i]
            if lost:
                assert uhat is None
            else:  # H u + v (eq. 3)
                np.testing.assert_allclose(uhat, out.uhat[i], rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(uhat, d.fading[i] @ u[i] + noise_std * d.channel_noise[i], rtol=1e-12,
                                           atol=1e-12)
            np.testing.assert_allclose(rt.noise_only(i), noise_std * d.channel_noise[i], rtol=1e-15)
        rt.end_realtime()
        with pytest.raises(RuntimeError, match=r"^deliver_one\(\) before begin_realtime\(\)$"):
            rt.deliver_one(0, s[0])
    assert lock.loss.bad.tolist() == rt.loss.bad.tolist()  # the channel state moved the same way


def test_lockstep_delivery_follows_eq3_and_counts_what_it_sent():
    """delta = 0: nothing radiated (power 0), not lost, not received; the receiver outputs the noise alone as
    printed (noise in every slot), or nothing (noise only when received)."""
    for only, sent_silent in [(False, True), (True, False)]:
        ch = channel({"noise_only_when_received": only, "loss": {"kind": "none"}})
        radio = SlotRadio(ch, 3)
        d = SeededDraws(2, 3, ch.n_t).slot(0)
        radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
        u = np.ones((3, ch.n_t))
        out = radio.deliver_u(u, np.array([True, False, True]))
        assert out.power[1] == 0.0 and out.power[0] > 0 and not out.lost.any()
        assert out.received.tolist() == [True, False, True]
        assert out.sent.tolist() == [True, sent_silent, True]
        expected_silent = np.sqrt(ch.noise_var) * d.channel_noise[1] if sent_silent else np.zeros(9)
        np.testing.assert_allclose(out.uhat[1], expected_silent, rtol=1e-15)
        assert out.power[0] == pytest.approx(ch.n_t)  # ||u||^2
        with pytest.raises(RuntimeError, match=r"^deliver_u\(\) before begin\(\)$"):
            radio.deliver_u(u, np.ones(3, dtype=bool))  # one delivery per begun slot


def test_a_lost_frame_radiates_its_power_and_delivers_nothing():
    ch = channel({"loss": {"kind": "bernoulli", "p": 0.5}, "noise_only_when_received": True})
    radio = SlotRadio(ch, 2)
    d = SeededDraws(3, 2, ch.n_t).slot(0)
    uniforms = np.array([[0.0, 0.1], [0.0, 0.9]])  # follower 1: lost (0.1 < 0.5); follower 2: delivered
    radio.begin(d.fading, d.pilot_noise, d.channel_noise, uniforms)
    out = radio.deliver_u(np.ones((2, ch.n_t)), np.array([True, True]))
    assert out.lost.tolist() == [True, False] and out.received.tolist() == [False, True]
    assert np.all(out.power > 0)  # radiated also when lost
    np.testing.assert_array_equal(out.uhat[0], 0.0)


def test_direct_links_deliver_the_fields_as_sent_and_flying_followers_get_no_noise_only_frames():
    ch = scenario({"channel": {"medium": "direct", "n_t": 9}}).channel
    radio = SlotRadio(ch, 2)
    d = SeededDraws(4, 2, 9).slot(0)
    hhat = radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
    np.testing.assert_array_equal(hhat, np.broadcast_to(np.eye(9), (2, 9, 9)))
    s = np.arange(18.0).reshape(2, 9)
    out = radio.deliver_u(s, np.array([True, False]))  # (N_t = 9 and H = I: u is the fields)
    np.testing.assert_array_equal(out.uhat, [s[0], np.zeros(9)])
    assert out.sent.tolist() == [True, False] and out.power[0] == pytest.approx(s[0] @ s[0])
    held = SlotRadio(channel({"loss": {"kind": "none"}}), 2, hold=True)  # noise in every slot, but they fly
    d = SeededDraws(4, 2, 12).slot(0)
    held.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
    out = held.deliver_u(np.zeros((2, 12)), np.array([False, False]))
    assert not out.sent.any() and not out.uhat.any()


def test_a_setpoint_without_its_transmit_vector_is_radiated_zero_forced():
    """A ground station that is not ours sends only the nine setpoint fields s: the radio radiates Hhat^+ s
    (``numpy.linalg.pinv`` as the oracle), in real time and for the whole slot (zero_forced); with pilot CSI and
    N_t = 12 that is not the u behind s, and the follower gets H Hhat^+ s + v."""
    ch = channel({"loss": {"kind": "none"}})
    m = 3
    d = SeededDraws(8, m, ch.n_t).slot(0)
    rt = SlotRadio(ch, m, LossProcess(ch.loss, m))
    with pytest.raises(RuntimeError, match=r"^zero_forced\(\) before begin\(\)$"):
        rt.zero_forced(np.zeros((m, 9)))
    hhat = rt.begin_realtime(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
    rng = np.random.default_rng(3)
    s = rng.standard_normal((m, 9))
    z = np.stack([np.linalg.pinv(hhat[i]) @ s[i] for i in range(m)])
    np.testing.assert_allclose(rt.zero_forced(s), z, rtol=1e-10, atol=1e-13)
    for i in range(m):
        uhat, power, lost = rt.deliver_one(i, s[i])
        assert not lost and power == pytest.approx(float(z[i] @ z[i]), rel=1e-10)
        np.testing.assert_allclose(uhat, d.fading[i] @ z[i] + np.sqrt(ch.noise_var) * d.channel_noise[i],
                                   rtol=1e-10, atol=1e-12)
