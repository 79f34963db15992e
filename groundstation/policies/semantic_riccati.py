r"""The ``semantic_riccati`` policy (ours): the semantic policy with the value function of the channel-averaged
Riccati equation as the weight of the next error.

``semantic`` minimises, per follower, :math:`E\|c + F z\|^2 + \lambda\|z\|^2` (the one-step drift).  Here the
next error is weighed by the value function :math:`V(e, r) = e^T P e + 2 e^T S r` of :mod:`.riccati`
(what it will cost in every later slot, the target's drift included), so follower m minimises

.. math::

    J_m(z) = p_d\left((c_m + F_m z)^T P_{mm} (c_m + F_m z) + 2 g (c_m + F_m z)^T [S r]_m
             + \sigma_e^2 w_m \|z\|^2\right) + \text{price}\,\|z\|^2,\qquad w_m = \mathrm{Tr}(B_m^T P_{mm} B_m)

and serves m iff the value reduction beats :math:`P_{on} + [\text{noise only when received}]\,p_d\sigma_v^2 w_m`.

**Per-follower decoupling.**  The ring-coupled A makes P dense across followers (off-diagonal blocks of
about a fifth of the diagonal ones in the feasible scenario).  We keep the diagonal blocks P_mm
(block-diagonal value function, the cross term S r exact since it is linear in the input), so the
problem stays exactly separable per follower.  With the Cholesky factor :math:`P_{mm} = L_m L_m^T` and
:math:`h_m = P_{mm} c_m + g [S r]_m`,

.. math::

    J_m(z) - J_m(0) = p_d\left(\|L_m^{-1} h_m + L_m^T F_m z\|^2 - \|L_m^{-1} h_m\|^2
                      + \sigma_e^2 w_m\|z\|^2\right) + \text{price}\,\|z\|^2

which is the semantic policy's problem for :math:`(\tilde F, \tilde c) = (L_m^T F_m, L_m^{-1} h_m)` with
:math:`w_m` in place of :math:`\|B_m\|_F^2`: the ridge solve, the virtual queue, the exact per-follower
and total caps and the trigger are :class:`~.semantic.SemanticPolicy`'s own code.  With P = I and S = 0
(``leader.riccati.weight = 'identity'``) it is exactly ``semantic``.

**Design price.**  P depends on the price per watt, which the virtual queue sets online.  The design
uses, once, the price at which the channel-averaged closed loop spends the average budget
(:func:`.riccati.budget_price`; gamma without an average budget, or ``leader.riccati.design_price``);
the queue still prices every slot.  With a per-follower budget the design uses their sum (one price).
"""
from __future__ import annotations

import math

import numpy as np

from swarm_scenario.batched import bmv

from .base import Observation, PolicyContext, predicted_error
from .riccati import (Plant, RiccatiSolution, affine_term, averaged_gain2, budget_price, diagonal_blocks,
                      solve_channel_averaged_riccati, trace_weights)
from .semantic import SemanticPolicy


class SemanticRiccatiPolicy(SemanticPolicy):
    """Semantic policy weighing the next error by the channel-averaged value function (module docstring)."""

    name = "semantic_riccati"

    def __init__(self, ctx: PolicyContext):
        super().__init__(ctx)
        cfg = ctx.leader.riccati
        model = ctx.model
        m = ctx.followers
        self.solution: RiccatiSolution | None = None
        self.s: np.ndarray | None = None
        if cfg.weight == "identity":
            blocks = np.broadcast_to(np.eye(9), (m, 9, 9)).copy()
        else:
            plant = Plant(
                a=model.dense_a(),
                b_avg=math.sqrt(averaged_gain2(self.kappa, ctx.csi.kappa, ctx.n_t)) * model.b,
                b=model.b, r=np.asarray(ctx.r0 if ctx.r0 is not None else np.zeros((m, 9))).reshape(-1),
                target_gain=model.target_gain, err_var=self.err_var, p_d=self.p_d, noise_var=ctx.noise_var,
                noise_always=not ctx.noise_only_when_received, plant_noise_var=model.plant_noise_std ** 2)
            floor = float(ctx.leader.gamma)
            if cfg.design_price is not None:
                self.solution = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var,
                                                               cfg.design_price, plant.p_d)
                self.s = affine_term(self.solution, plant.a, plant.target_gain) if cfg.affine else None
            elif self.budget.average_w is not None:
                total = self.budget.average_w * (m if self.budget.scope == "per_follower" else 1)
                self.solution, self.s = budget_price(plant, total, floor, affine=cfg.affine)
            else:
                self.solution = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, floor,
                                                               plant.p_d)
                self.s = affine_term(self.solution, plant.a, plant.target_gain) if cfg.affine else None
            blocks = diagonal_blocks(self.solution.p)
        self.blocks = blocks
        #: the full P for the 'full' coupling ablation (None: block-diagonal, the default)
        self.full_p = self.solution.p if (self.solution is not None and cfg.coupling == "full") else None
        chol = np.linalg.cholesky(blocks)
        self.chol_t = np.swapaxes(chol, 1, 2)
        self.chol_inv = np.linalg.inv(chol)
        self.set_error_weight(trace_weights(model.b, blocks))

    @property
    def design_price(self) -> float | None:
        """The price per watt P was designed for (None with ``weight = 'identity'``)."""
        return None if self.solution is None else self.solution.price

    def problem(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """``(L^T F, L^{-1} h)`` per follower, ``h = P_mm c + g [S r]_m`` (module docstring)."""
        c = predicted_error(self.ctx.model, obs)
        if self.full_p is not None:
            h = (self.full_p @ c.reshape(-1)).reshape(c.shape)
        else:
            h = bmv(self.blocks, c)
        if self.s is not None:
            h = h + self.ctx.model.target_gain * (self.s @ obs.r.reshape(-1)).reshape(c.shape)
        f = self.kappa * (self.ctx.model.b @ obs.hhat)
        return self.chol_t @ f, bmv(self.chol_inv, h)
