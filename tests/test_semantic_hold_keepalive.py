"""What ``semantic`` for followers that hold believes they hold after the leader's keep-alive
(``HoldSemanticPolicy.sent``; found untested by the mutation pass of issue 17; the policy's decisions are in
``test_semantic_hold.py``)."""
from __future__ import annotations

import numpy as np

from groundstation.policies.semantic_hold import HoldSemanticPolicy
from test_semantic_hold import hold_context, observation


def test_a_keep_alive_sent_by_the_leader_is_what_the_policy_then_assumes_held():
    """``sent(k, s)``: followers k got the wire setpoints s again; the policy believes they hold kappa s (as received
    without error); the others keep what they held."""
    ctx = hold_context()
    pol = HoldSemanticPolicy(ctx)
    pol.decide(observation(ctx, 0, 8))
    before = pol.held.copy()
    s = np.arange(9.0)
    pol.sent(np.array([1]), s[None, :])
    np.testing.assert_allclose(pol.held[1], ctx.csi.kappa * s, rtol=1e-15)
    np.testing.assert_array_equal(pol.held[[0, 2]], before[[0, 2]])
