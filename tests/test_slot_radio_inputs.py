"""link.slot_radio.SlotRadio.deliver_u: the loss process it is given, a direct medium, delta given as numbers.

Oracles, worked by hand: a Gilbert-Elliott link in its bad state with loss_bad = 1 loses every frame, in its
good state with loss_good = 0 none (link/loss.py's docstring: the transition from column 0, then lost iff
U1 < loss[state]); a direct medium (real MAVLink links) loses nothing whatever the loss model (the policies'
mean delivery is 1 there, ``groundstation.policies.context.policy_context``) and delivers the fields as sent; the
``Delivery`` fields are boolean flags.  Found untested by the mutation pass of issue 17.
"""
from __future__ import annotations

import numpy as np

from conftest import scenario
from link.loss import LossProcess
from link.slot_radio import SlotRadio

M = 3


def channel(**over):
    return scenario({"channel": {"n_t": 9, "csi": "perfect", "noise_var": 0.0, **over}}).channel


def draws(n_t=9, u0=0.99, u1=0.5):
    rng = np.random.default_rng(3)
    fading = rng.standard_normal((M, 9, n_t))
    uniforms = np.column_stack([np.full(M, u0), np.full(M, u1)])
    return fading, np.zeros((M, 9, n_t)), np.zeros((M, 9)), uniforms


def test_the_radio_steps_the_loss_process_it_is_given():
    """U0 = 0.99 keeps every link in its state (p_bad_to_good = p_good_to_bad = 0.5); U1 = 0.5: the links given in
    the bad state lose every frame; a fresh process (all good) would lose none."""
    ch = channel(loss={"kind": "gilbert_elliott", "p_good_to_bad": 0.5, "p_bad_to_good": 0.5,
                       "loss_good": 0.0, "loss_bad": 1.0})
    loss = LossProcess(ch.loss, M)
    loss.bad[:] = [True, False, True]
    radio = SlotRadio(ch, M, loss)
    assert radio.loss is loss
    radio.begin(*draws())
    out = radio.deliver_u(np.ones((M, 9)), np.ones(M, dtype=bool))
    assert out.lost.tolist() == [True, False, True] and out.received.tolist() == [False, True, False]
    assert loss.bad.tolist() == [True, False, True]


def test_a_direct_medium_loses_nothing_and_delivers_the_fields_as_sent():
    ch = channel(medium="direct", loss={"kind": "bernoulli", "p": 0.9})
    radio = SlotRadio(ch, M)
    u = np.arange(M * 9, dtype=float).reshape(M, 9) + 1.0
    radio.begin(*draws(u1=0.0))  # U1 = 0 < p: a mimo link would lose every frame
    out = radio.deliver_u(u, np.array([True, False, True]))
    assert out.lost.dtype == bool and out.received.dtype == bool
    assert out.lost.tolist() == [False, False, False]
    assert out.received.tolist() == [True, False, True]
    np.testing.assert_array_equal(out.uhat[[0, 2]], u[[0, 2]])


def test_delta_given_as_numbers_is_read_as_flags():
    """delta as 0.0/1.0 (or 0/1) gives the Delivery of the same booleans, with boolean fields."""
    ch = channel(loss={"kind": "bernoulli", "p": 0.3})
    u = np.ones((M, 9))
    want = None
    for delta in (np.array([True, False, True]), np.array([1.0, 0.0, 1.0]), [1, 0, 1]):
        radio = SlotRadio(ch, M)
        radio.begin(*draws(u1=0.1))  # U1 = 0.1 < p: every frame sent is lost
        out = radio.deliver_u(u, delta)
        for name in ("received", "sent", "lost"):
            assert getattr(out, name).dtype == bool, name
        assert out.lost.tolist() == [True, False, True] and not out.received.any()
        np.testing.assert_array_equal(out.power, [9.0, 0.0, 9.0])
        if want is not None:
            np.testing.assert_array_equal(out.uhat, want.uhat)
        want = out
