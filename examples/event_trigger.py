"""A policy of one's own: an event trigger (docs/api.md, "Policies of your own").

Follower m is served when its predicted error ``c_m = [A x - G r]_m`` (what the next slot's error would be in
silence) has ``||c_m||^2`` above a threshold, ``leader.p_on`` by default; the input is the least-squares one
through the CSI estimate, regularised by what the CSI's error costs: ``u_m = -(F^T F + lam I)^-1 F^T c_m`` with
``F = kappa B_m Hhat_m`` and ``lam = var(H | Hhat) ||B_m||_F^2`` (link/csi.py's posterior).  Run it with
``swarm run examples/event_trigger.toml`` (distributed), ``--in-process``, or ``swarm.run(sc, policy=EventTrigger)``.
"""
import numpy as np

from swarm import Decision, predicted_error


class EventTrigger:
    name = "event_trigger"

    def __init__(self, ctx, threshold=None):
        """The design step: built once per run with the PolicyContext (the model, N_t, the leader's settings)."""
        self.model, self.kappa = ctx.model, ctx.csi.kappa
        self.lam = ctx.csi.error_var * np.einsum("mij,mij->m", ctx.model.b, ctx.model.b) + 1e-12
        self.threshold = ctx.leader.p_on if threshold is None else float(threshold)

    def decide(self, obs):
        """Per slot: Observation(slot, x (M, 9), r (M, 9), hhat (M, 9, N_t)) -> Decision(delta (M,), u (M, N_t))."""
        c = predicted_error(self.model, obs)
        fire = np.einsum("mi,mi->m", c, c) > self.threshold
        f = self.kappa * (self.model.b @ obs.hhat)  # what u does to the next error, per follower (M, 9, N_t)
        ft = np.swapaxes(f, 1, 2)
        gram = ft @ f + self.lam[:, None, None] * np.eye(f.shape[2])
        u = -np.linalg.solve(gram, np.einsum("mki,mi->mk", ft, c)[..., None])[..., 0]
        return Decision(fire, np.where(fire[:, None], u, 0.0))
