"""The radio's pure pieces (DESIGN.md section 3, "The MIMO symbol").

The leader radiates its transmit vector ``u_m`` (N_t) and follower m receives (the paper's eq. 3)::

    uhat_m = H_m u_m + v_m                       (delivered)
    uhat_m = v_m  or  0                          (not delivered; noise as printed, or only when received)

with transmit power ``||u_m||^2``.  On the wire the leader puts ``s_m = Hhat_m u_m`` (9 values: the
setpoint fields, what it predicts the follower receives) and ``u_m`` beside it (:mod:`mavwire.txvector`).
A setpoint without its transmit vector can only be radiated as the zero-forcing reconstruction
``z_m = Hhat_m^+ s_m`` (:func:`precode`): with perfect CSI or N_t <= 9 that is u_m again, but with pilot
CSI and N_t > 9 it is u_m projected onto the row space of Hhat_m.
"""
from __future__ import annotations

import numpy as np

from swarm_scenario.batched import bmv, pinv_apply, rowdot

__all__ = ["deliver", "pinv_apply", "precode", "received_snr", "transmit_power", "wire_setpoint"]


def wire_setpoint(hhat: np.ndarray, u: np.ndarray) -> np.ndarray:
    """What the leader puts in the nine setpoint fields: ``s = Hhat u`` -> (M, 9)."""
    return bmv(hhat, u)


def precode(hhat: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The zero-forcing vector ``z = Hhat^+ s`` -> (M, N_t): what delivers s (as far as the CSI is right)."""
    return pinv_apply(hhat, s)


def deliver(fading: np.ndarray, z: np.ndarray, noise: np.ndarray, received: np.ndarray,
            noise_always: bool) -> np.ndarray:
    """What each follower's receiver outputs, (M, 9).

    ``received`` (M,) bool: a frame was sent and not lost.  ``noise`` is v_m (already scaled).
    """
    signal = bmv(fading, z)
    out = np.where(received[:, None], signal, 0.0)
    if noise_always:
        return out + noise
    return out + np.where(received[:, None], noise, 0.0)


def transmit_power(z: np.ndarray) -> np.ndarray:
    """``||z_m||^2`` per follower, (M,)."""
    return rowdot(z, z)


def received_snr(fading: np.ndarray, z: np.ndarray, noise_var: float) -> np.ndarray:
    """Mean received SNR per antenna, ``||H z||^2 / (N_r noise_var)`` (inf without noise), (M,)."""
    sig = bmv(fading, z)
    energy = rowdot(sig, sig)
    if noise_var == 0.0:
        return np.full(energy.shape, np.inf)
    return energy / (fading.shape[1] * noise_var)
