"""groundstation.policies.power.PowerLimiter, slot by slot (survivors of the mutation pass of issue 17; the peak cap
and the long-run average are in test_baselines.py).

Oracles: the module docstring, worked out by hand: the token bucket holds ``average_w * bucket_slots``, starts full
and gains ``average_w`` per slot (capped at its depth) before the slot spends; a transmission is scaled to the tokens
present.  Followers without a transmission (delta = 0) radiate nothing and take no tokens, whatever u the policy
left in their row (Decision: u is zero where delta is 0), and dividing by their zero demand raises no warning.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from groundstation.policies.base import Budget, Decision
from groundstation.policies.power import PowerLimiter


@pytest.mark.parametrize("scope", ["per_follower", "total"])
def test_the_bucket_is_bucket_slots_deep_and_starts_full(scope):
    """1 W average, 3 slots deep, 9 W demanded: 3 W in slot 0 (the full bucket), then the 1 W that comes in each
    slot; after 4 silent slots the bucket is full again (3 W), then 1 W."""
    lim = PowerLimiter(Budget(scope, average_w=1.0, peak_w=None), followers=1, bucket_slots=3)
    u = np.array([[3.0, 0.0]])
    spent = []
    for send in [True, True, True, False, False, False, False, True, True]:
        d = lim.apply(Decision(np.array([send]), u if send else np.zeros_like(u)))
        spent.append(float(np.sum(d.u ** 2)))
    np.testing.assert_allclose(spent, [3.0, 1.0, 1.0, 0, 0, 0, 0, 3.0, 1.0], rtol=1e-12)


@pytest.mark.parametrize("scope", ["per_follower", "total"])
def test_a_follower_without_a_transmission_radiates_nothing_and_takes_no_power(scope):
    """Peak 1 W; follower 0 sends 0.25 W (under the cap: untouched), follower 1 is silent with a non-zero row left
    in u: its row comes out zero and it adds nothing to the total the cap sees."""
    lim = PowerLimiter(Budget(scope, average_w=None, peak_w=1.0), followers=2, bucket_slots=1)
    u = np.array([[0.5, 0.0], [2.0, 2.0]])
    d = lim.apply(Decision(np.array([True, False]), u))
    np.testing.assert_array_equal(d.u, [[0.5, 0.0], [0.0, 0.0]])


def test_zero_demand_raises_no_floating_point_warning():
    """Silent followers demand 0 W: allowed / 0 is computed and discarded, without a RuntimeWarning."""
    lim = PowerLimiter(Budget("per_follower", average_w=1.0, peak_w=2.0), followers=3, bucket_slots=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = lim.apply(Decision(np.array([True, False, False]), np.array([[3.0], [0.0], [0.0]])))
    np.testing.assert_allclose(np.sum(d.u ** 2, axis=1), [2.0, 0.0, 0.0], rtol=1e-12)  # bucket 2 W, peak 2 W
