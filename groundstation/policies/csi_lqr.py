r"""The CSI-aware LQR baseline (ours, not the paper's): an LQR gain designed on B_m, radiated through Hhat^+.

The paper's baselines are designed on a static channel and are blind to H_m(t) (``docs/policies.md``).
This one is the natural CSI-aware counterpart.  Its input is the 9-vector s_m the follower should
receive; the design model is the nominal system :math:`e(t+1) = A e + D r + B s` with
:math:`B = \mathrm{blockdiag}(B_m)` (9M x 9M), :math:`D = A - gI`, stage cost :math:`\|e\|^2 + R\|s\|^2`,
:math:`R` = ``input_weight``.  With P the stabilising solution of the DARE of (A, B, I, R I) and S the
value's cross term (:func:`.riccati.affine_term`; the DARE is :func:`.riccati.solve_channel_averaged_riccati`
without CSI error, price R, p_d = 1):

.. math::

    s = -(R I + B^T P B)^{-1} B^T (P c + g S r),\qquad c = A x - G r\quad\text{(the exact affine LQR law)}

or, with ``feedforward = false``, :math:`s = -K e`, :math:`K = (R I + B^T P B)^{-1} B^T P A`.  The leader
radiates :math:`z_m = \hat H_m^+ s_m` (so with N_t >= 9 the follower receives
:math:`H_m \hat H_m^+ s_m \approx s_m`; with N_t < 9 the least-squares part of s_m), to every follower in
every slot.  It has no budget of its own: the power limiter holds it to the scenario's.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

from swarm_scenario.batched import pinv_apply

from .base import Decision, Observation, PolicyContext, error, predicted_error
from .riccati import affine_term, solve_channel_averaged_riccati


class CsiLqrPolicy:
    """LQR on the received vector, zero-forced through the CSI estimate (module docstring)."""

    name = "csi_lqr"

    def __init__(self, ctx: PolicyContext):
        self.ctx = ctx
        cfg = ctx.leader.csi_lqr
        model = ctx.model
        a = model.dense_a()
        b = model.b
        self.feedforward = cfg.feedforward
        self.solution = solve_channel_averaged_riccati(a, b, b, 0.0, cfg.input_weight, 1.0)
        bb = scipy.linalg.block_diag(*b)
        gram = cfg.input_weight * np.eye(bb.shape[1]) + bb.T @ self.solution.p @ bb
        #: (R + B^T P B)^{-1} B^T (9M x 9M)
        self.g = np.linalg.solve(gram, bb.T)
        self.gain = self.g @ self.solution.p @ a
        self.s = affine_term(self.solution, a, model.target_gain) if cfg.feedforward else None

    def decide(self, obs: Observation) -> Decision:
        m = self.ctx.followers
        if self.feedforward:
            c = predicted_error(self.ctx.model, obs).reshape(-1)
            h = self.solution.p @ c + self.ctx.model.target_gain * (self.s @ obs.r.reshape(-1))
            s = -(self.g @ h)
        else:
            s = -(self.gain @ error(obs).reshape(-1))
        u = pinv_apply(obs.hhat, s.reshape(m, -1))
        return Decision(np.ones(m, dtype=bool), u)
