r"""Theorem 2 of the paper, exactly as printed, in its literal dense form and an exact reduced form.

With :math:`e = x - r` (9M), :math:`\Sigma = e e^T`, :math:`\Pi` the diagonal of Theorem 1
(:math:`\pi_i` = the smaller of the i-th singular values of A and G, sorted descending, placed on
the diagonal in the standard basis) and, for follower m, :math:`F_m = \hat B_m \hat H_m`
(9M x N_t, zero outside block row m; the leader uses its CSI estimate):

.. math::

    \zeta_m = (F_m F_m^T)^+,\quad S_m = M\Sigma + \gamma\zeta_m,\quad
    \hat K_m = \Pi\Sigma S_m^+,\quad K_m = F_m^+ \hat K_m,\quad u_m = -K_m e

    \delta_m = 1 \iff P_{on} < \operatorname{Tr}(\Pi\Sigma S_m^+ \Sigma\Pi)   \quad\text{(eq. 23)}

Reduced form.  :math:`\operatorname{Tr}(\Pi\Sigma S^+\Sigma\Pi) = q_m \|\Pi e\|^2` and
:math:`K_m e = q_m F_m^+ \Pi e` with :math:`q_m = e^T S_m^+ e`.  When e has a component outside
range(F_m) (always, for M >= 2, unless every other block of e is zero), :math:`q_m = 1/M`
exactly; otherwise (Sherman-Morrison on range(F_m)) :math:`q_m = s/(1 + M s)` with
:math:`s = \|F_m^T e\|^2/\gamma` (and 1/M for gamma = 0).  So
:math:`u_m = -q_m (B_m \hat H_m)^+ [\Pi e]_m`, O(M) per slot instead of O(M^4).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from swarm_scenario.batched import SquareSolver, bmtv, bmv, pinv_apply, rowdot, run_rows

from .base import Decision, Observation, PolicyContext, error, stacked_copy

#: Relative singular-value cut-off of the dense oracle's pseudo-inverses.
DENSE_RTOL = 1e-10
#: Relative size below which e's component outside range(F_m) counts as zero (reduced form).
OUTSIDE_RTOL = 1e-12


def theorem1_pi(a_dense: np.ndarray, target_gain: float) -> np.ndarray:
    """Diagonal of Pi (9M,): pi_i = sigma_i(G) if |sigma_i(A)| > |sigma_i(G)|, sigma_i(A) if smaller.

    Literal: a tie gives 0 (neither indicator holds); G = target_gain * I.
    """
    s_a = np.linalg.svd(a_dense, compute_uv=False)
    s_g = np.full_like(s_a, abs(target_gain))
    return np.where(np.abs(s_a) > np.abs(s_g), s_g, np.where(np.abs(s_g) > np.abs(s_a), s_a, 0.0))


def theorem1_alpha(a_dense: np.ndarray, target_gain: float) -> float:
    """alpha = 2 max(||A||^2, ||G||^2) (spectral norms)."""
    return 2.0 * max(float(np.linalg.norm(a_dense, 2)) ** 2, target_gain ** 2)


class PaperPolicy:
    """Theorem 2 as printed; ``form = 'reduced'`` (default) or ``'dense'`` (the oracle)."""

    name = "paper"

    def __init__(self, ctx: PolicyContext, form: str | None = None):
        self.ctx = ctx
        self.form = form or ctx.leader.paper.form
        model = ctx.model
        self.pi = theorem1_pi(model.dense_a(), model.target_gain)
        self.pi_blocks = self.pi.reshape(model.followers, -1)
        self.p_on = ctx.leader.p_on
        self.gamma = ctx.leader.gamma
        #: accurate solves with the B_m when the reduced form may use them (see :meth:`reduced_terms`), else None
        self.b_solver = SquareSolver(model.b) if ctx.n_t >= model.b.shape[1] else None
        #: Stacked runs (:meth:`stacked`): the rows are that many runs of M followers each.
        self.runs = 1

    @classmethod
    def stacked(cls, policies: list["PaperPolicy"], model) -> "PaperPolicy":
        """The reduced form for the stacked rows of several runs' policies (``model``: their stacked model); each
        run keeps its own design (Pi, the solver of its B_m)."""
        first = policies[0]
        out = stacked_copy(policies, model)
        out.pi = None  # (only the dense form, which is not stacked, reads it)
        out.pi_blocks = np.concatenate([p.pi_blocks for p in policies])
        out.solvers = [p.b_solver for p in policies]
        out.b_solver = None if first.b_solver is None else SquareSolver.stacked(out.solvers)
        out.runs = len(policies)
        return out

    def keep(self, runs: np.ndarray, model) -> None:
        """Go on with the runs ``runs`` of the stack only (``model``: their stacked model)."""
        m = self.ctx.followers // self.runs
        rows = run_rows(runs, m)
        self.ctx = dataclasses.replace(self.ctx, model=model)
        self.pi_blocks = self.pi_blocks[rows]
        self.solvers = [self.solvers[i] for i in runs]
        if self.b_solver is not None:
            self.b_solver = SquareSolver.stacked(self.solvers)
        self.runs = len(runs)

    def decide(self, obs: Observation) -> Decision:
        if self.form == "dense":
            return self.decide_dense(obs)
        return self.decide_reduced(obs)

    def reduced_terms(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q_m = e^T S_m^+ e`` (M,), ``Tr(Pi Sigma S_m^+ Sigma Pi)`` (M,) and ``F_m^+ [Pi e]_m`` (M, N_t).

        For N_t >= 9 (Hhat_m of full row rank) ``F_m^+ = Hhat_m^+ B_m^{-1}`` exactly: applied in that order,
        the solve with B_m (whose condition number reaches thousands on the seeds of docs/results.md) uses an
        inverse computed once per run, and the pseudo-inverse is of the random Hhat_m alone, whose conditioning
        is that of a Gaussian matrix: both accurate (:mod:`swarm_scenario.batched`) at little more than the
        cost of the Gram matrix of F.
        """
        runs = self.runs
        m_count = self.ctx.followers // runs
        e = error(obs)
        f = self.ctx.model.b @ obs.hhat  # B_m Hhat_m (M, 9, N_t)
        rhs = np.empty(e.shape + (2,))
        pe = np.multiply(self.pi_blocks, e, out=rhs[..., 0])
        rhs[..., 1] = e
        both = pinv_apply(obs.hhat, self.b_solver.solve(rhs)) if self.b_solver is not None else pinv_apply(f, rhs)
        fpe, fe = both[..., 0], both[..., 1]
        e_sq = rowdot(e, e).reshape(runs, m_count)  # (one row per run)
        total = e_sq.sum(axis=1)
        in_block_residual = e - bmv(f, fe)
        # the other blocks' share of ||e||^2, summed directly (total - e_sq would cancel where one block dominates)
        outside = np.zeros((runs, m_count))  # before block m, then after it (each a plain running sum)
        np.cumsum(e_sq[:, :-1], axis=1, out=outside[:, 1:])
        after = np.zeros((runs, m_count))
        np.cumsum(e_sq[:, :0:-1], axis=1, out=after[:, -2::-1])
        outside += after
        outside = outside.reshape(-1) + rowdot(in_block_residual, in_block_residual)
        q = np.full(len(e), 1.0 / m_count)
        inside = ~(outside > OUTSIDE_RTOL * np.repeat(total, m_count))
        if np.any(inside) and self.gamma > 0.0:
            fte = bmtv(f, e)
            s = rowdot(fte, fte) / self.gamma
            q = np.where(inside, s / (1.0 + m_count * s), q)
        return q, q * np.repeat((pe * pe).reshape(runs, -1).sum(axis=1), m_count), fpe

    def decide_reduced(self, obs: Observation) -> Decision:
        q, trigger, fpe = self.reduced_terms(obs)
        delta = self.p_on < trigger
        u = np.where(delta[:, None], -q[:, None] * fpe, 0.0)
        return Decision(delta, u)

    def decide_dense(self, obs: Observation, followers=None) -> Decision:
        """The printed 9M x 9M formulas, literally (test oracle; O(M^4) per slot).

        ``followers`` restricts the work to some followers (the others stay silent); the
        benchmark uses it to time the dense form at large M.
        """
        model = self.ctx.model
        m_count = model.followers
        e = error(obs).reshape(-1)
        sigma = np.outer(e, e)
        pi = np.diag(self.pi)
        delta = np.zeros(m_count, dtype=bool)
        u = np.zeros((m_count, self.ctx.n_t))
        for m in range(m_count) if followers is None else followers:
            f = model.dense_b_hat(m) @ obs.hhat[m]  # (9M, N_t)
            zeta = np.linalg.pinv(f @ f.T, rtol=DENSE_RTOL, hermitian=True)
            s_plus = np.linalg.pinv(m_count * sigma + self.gamma * zeta, rtol=DENSE_RTOL, hermitian=True)
            trig = np.trace(pi @ sigma @ s_plus @ sigma @ pi)
            if self.p_on < trig:
                delta[m] = True
                k_hat = pi @ sigma @ s_plus
                k = np.linalg.pinv(f, rtol=DENSE_RTOL) @ k_hat
                u[m] = -k @ e
        return Decision(delta, u)
