"""Loss models of the leader -> follower link, vectorised over followers.

Every model is stepped once per slot with that slot's ``loss_uniform`` draws (M, 2), whatever
was sent, so the channel's own state evolves with time and not with the policy:

- ``none``: nothing is lost.
- ``bernoulli(p)``: lost iff ``U[:, 1] < p``.
- ``gilbert_elliott``: per-link Markov state (starts good); column 0 drives the transition
  (good -> bad iff ``U0 < p_gb``, bad -> good iff ``U0 < p_bg``), then lost iff ``U1 < loss[state]``.
- ``snr_outage(threshold)``: lost iff the mean received SNR per antenna is below the threshold.

``mean_delivery()`` is the long-run probability that a transmission arrives (the stationary
mean for Gilbert-Elliott; 1 for SNR outage, whose loss depends on the slot's channel).
"""
from __future__ import annotations

import numpy as np

from swarm_scenario.schema import BernoulliLoss, GilbertElliottLoss, LossConfig, NoLoss, SnrOutageLoss


class LossProcess:
    """Stateful but pure loss model: ``step(uniforms, snr) -> lost`` (M,) bool, once per slot.

    The distributed emulator calls the two halves of a step separately: :meth:`advance` at the start
    of a slot, :meth:`lost` for each frame as it arrives.
    """

    def __init__(self, cfg: LossConfig, followers: int):
        self.cfg = cfg
        self.followers = followers
        self.bad = np.zeros(followers, dtype=bool)  # Gilbert-Elliott state

    def step(self, uniforms: np.ndarray, snr: np.ndarray | None = None) -> np.ndarray:
        """One slot: :meth:`advance` the channel state, then :meth:`lost` for every follower."""
        self.advance(uniforms)
        return self.lost(uniforms, snr)

    def advance(self, uniforms: np.ndarray) -> None:
        """The per-slot state transition (Gilbert-Elliott only), from column 0 of the slot's draws."""
        cfg = self.cfg
        if isinstance(cfg, GilbertElliottLoss):
            flip = np.where(self.bad, uniforms[:, 0] < cfg.p_bad_to_good, uniforms[:, 0] < cfg.p_good_to_bad)
            self.bad = self.bad ^ flip

    def lost(self, uniforms: np.ndarray, snr: np.ndarray | None = None, idx=slice(None)) -> np.ndarray:
        """Whether a transmission this slot is lost, for followers ``idx`` (after :meth:`advance`)."""
        cfg = self.cfg
        u = uniforms[idx, 1]
        if isinstance(cfg, NoLoss):
            return np.zeros(np.shape(u), dtype=bool)
        if isinstance(cfg, BernoulliLoss):
            return u < cfg.p
        if isinstance(cfg, GilbertElliottLoss):
            return u < np.where(self.bad[idx], cfg.loss_bad, cfg.loss_good)
        if isinstance(cfg, SnrOutageLoss):
            if snr is None:
                raise ValueError("snr_outage loss needs the slot's received SNR")
            return snr < 10.0 ** (cfg.threshold_db / 10.0)
        raise TypeError(f"unknown loss model {cfg!r}")

    def keep(self, rows: np.ndarray) -> "LossProcess":
        """The same process for the followers ``rows`` only (their channel state carried over)."""
        out = LossProcess(self.cfg, len(rows))
        out.bad = self.bad[rows]
        return out

    def mean_delivery(self) -> float:
        cfg = self.cfg
        if isinstance(cfg, BernoulliLoss):
            return 1.0 - cfg.p
        if isinstance(cfg, GilbertElliottLoss):
            pi_bad = cfg.p_good_to_bad / (cfg.p_good_to_bad + cfg.p_bad_to_good)
            return 1.0 - ((1.0 - pi_bad) * cfg.loss_good + pi_bad * cfg.loss_bad)
        return 1.0
