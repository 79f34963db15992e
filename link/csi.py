"""Channel state information: the pilot least-squares estimate and what the leader knows of its error.

Pilot (Algorithm 1, step 2): the leader sends ``T = sqrt(P) I_{N_t}``; follower m receives
``Y = H_m T + V`` with ``V`` i.i.d. N(0, 1) and forms the LS estimate ``Hhat = Y T^{-1}``, i.e.
``Hhat = H + V / sqrt(P)``.

With the prior ``H`` i.i.d. N(0, 1) (Sec. II-B), ``H`` given ``Hhat`` is Gaussian with
``E[H | Hhat] = kappa Hhat`` and i.i.d. entry variance ``sigma_e^2``::

    kappa = P / (P + 1),   sigma_e^2 = 1 / (P + 1)

(perfect CSI: kappa = 1, sigma_e^2 = 0).  Policies that account for CSI error use these.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_scenario.schema import ChannelConfig, dbw_to_w


@dataclass(frozen=True)
class CsiStats:
    """What the leader knows about its CSI error (see module docstring)."""

    kappa: float
    error_var: float


def pilot_estimate(fading: np.ndarray, pilot_noise: np.ndarray, pilot_power_w: float) -> np.ndarray:
    """``Hhat = (H T + V) T^{-1}`` with ``T = sqrt(P) I``; any leading batch shape."""
    root = np.sqrt(pilot_power_w)
    return (fading * root + pilot_noise) / root


def estimate(cfg: ChannelConfig, fading: np.ndarray, pilot_noise: np.ndarray) -> np.ndarray:
    """The leader's CSI for one slot under the scenario's CSI mode."""
    if cfg.csi == "perfect":
        return fading
    return pilot_estimate(fading, pilot_noise, dbw_to_w(cfg.pilot_power_dbw))


def csi_stats(cfg: ChannelConfig) -> CsiStats:
    """Posterior mean factor and error variance of H given the estimate (module docstring)."""
    if cfg.csi == "perfect" or cfg.medium == "direct":
        return CsiStats(1.0, 0.0)
    p = dbw_to_w(cfg.pilot_power_dbw)
    return CsiStats(p / (p + 1.0), 1.0 / (p + 1.0))
