"""The radio of one slot for all followers: CSI, the radiated vector, loss, receiver noise (pure).

The in-process engine and the channel emulator both run a slot through this class, in this order:

1. :meth:`SlotRadio.begin` with the slot's draws: the pilot estimate Hhat (what the leader gets);
2. :meth:`SlotRadio.deliver_u` with the leader's transmit vector u_m of each follower (zero where
   delta = 0; the emulator gets it beside the setpoint, :mod:`mavwire.txvector`): the paper's eq. (3),
   radiated ``z = u``, its power ``||u||^2``, the loss model's verdict, and what each receiver outputs,
   ``H u + v`` (or ``v`` / nothing).  A setpoint that came without its transmit vector (a ground station
   that is not ours) is radiated as its zero-forcing reconstruction :meth:`SlotRadio.zero_forced`,
   ``Hhat^+ s``, which equals u only with perfect CSI or N_t <= 9 (``docs/protocol.md``).

Because both paths use it, a distributed run and the in-process engine make the same radio decisions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_scenario.schema import ChannelConfig, SnrOutageLoss

from . import csi as csi_mod
from . import radio
from .loss import LossProcess

#: The nine SET_POSITION_TARGET_LOCAL_NED fields, in the order of the radio's vectors (s, u, received u).
FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")


@dataclass(frozen=True)
class Delivery:
    """What the radio did in one slot, per follower (M,)."""

    uhat: np.ndarray  # (M, 9) receiver outputs (zero where nothing was received and noise comes only with frames)
    received: np.ndarray  # a frame was sent and not lost
    sent: np.ndarray  # the receiver output something: received, or noise in every slot as printed
    power: np.ndarray  # ||u_m||^2, W (radiated also when the frame is lost)
    lost: np.ndarray  # sent with delta = 1 but dropped by the loss model


class SlotRadio:
    """Per-slot channel of M followers (see module docstring)."""

    def __init__(self, channel: ChannelConfig, followers: int, loss: LossProcess | None = None, hold: bool = False):
        """``hold``: the followers hold their last setpoint (they fly): a receiver outputs something only
        when a frame arrives, whatever ``noise_only_when_received`` says (a vehicle gets no noise-only frames)."""
        self.cfg = channel
        self.loss = loss if loss is not None else LossProcess(channel.loss, followers)
        self.direct = channel.medium == "direct"  # real MAVLink links: the fields arrive as sent
        self.noise_std = 0.0 if self.direct else float(np.sqrt(channel.noise_var))
        self.noise_always = not channel.noise_only_when_received and not self.direct and not hold
        self._slot: tuple | None = None

    def begin(self, fading: np.ndarray, pilot_noise: np.ndarray, channel_noise: np.ndarray,
              loss_uniform: np.ndarray) -> np.ndarray:
        """Start a slot with its draws; returns the CSI estimate Hhat (M, 9, N_t)."""
        if self.direct:
            fading = np.broadcast_to(np.eye(fading.shape[1]), fading.shape).copy()
            hhat = fading
        else:
            hhat = csi_mod.estimate(self.cfg, fading, pilot_noise)
        self._slot = (fading, hhat, channel_noise, loss_uniform)
        return hhat

    def begin_realtime(self, fading, pilot_noise, channel_noise, loss_uniform) -> np.ndarray:
        """Real time: like :meth:`begin`, and the loss model's state moves on now (frames come one by one)."""
        hhat = self.begin(fading, pilot_noise, channel_noise, loss_uniform)
        self.loss.advance(loss_uniform)
        return hhat

    def deliver_one(self, m: int, s_m: np.ndarray, u_m: np.ndarray | None = None) -> tuple[np.ndarray | None, float, bool]:
        """Real time: radiate one follower's transmit vector ``u_m`` now, in the current slot (without one, the
        zero-forcing reconstruction of its setpoint fields ``s_m``).

        Returns (receiver output or None if lost, radiated power, lost).
        """
        if self._slot is None:
            raise RuntimeError("deliver_one() before begin_realtime()")
        fading, hhat, channel_noise, uniforms = self._slot
        z = radio.precode(hhat[m:m + 1], s_m[None, :]) if u_m is None else np.asarray(u_m, dtype=float)[None, :]
        power = float(radio.transmit_power(z)[0])
        snr = radio.received_snr(fading[m:m + 1], z, self.cfg.noise_var) if isinstance(self.cfg.loss, SnrOutageLoss) \
            else None
        lost = bool(self.loss.lost(uniforms, snr, idx=slice(m, m + 1))[0])
        if lost:
            return None, power, True
        return fading[m] @ z[0] + self.noise_std * channel_noise[m], power, False

    def noise_only(self, m: int) -> np.ndarray:
        """Real time, noise in every slot: what follower m's receiver outputs without a frame."""
        return self.noise_std * self._slot[2][m]

    def end_realtime(self) -> None:
        self._slot = None

    def zero_forced(self, s: np.ndarray) -> np.ndarray:
        """``Hhat^+ s`` (M, N_t) for this slot's CSI: the radiated vector for setpoint fields ``s`` (M, 9) that came
        without their transmit vector."""
        if self._slot is None:
            raise RuntimeError("zero_forced() before begin()")
        return radio.precode(self._slot[1], s)

    def csi_error(self) -> np.ndarray:
        """``Hhat - H`` (M, 9, N_t) of this slot (between :meth:`begin` and :meth:`deliver_u`): the error of the
        leader's CSI (zero with ``channel.csi = 'perfect'`` and on direct links)."""
        if self._slot is None:
            raise RuntimeError("csi_error() before begin()")
        return self._slot[1] - self._slot[0]

    def csi_error_norms(self) -> np.ndarray:
        """``||Hhat_m - H_m||_F^2`` per follower (M,) of this slot."""
        e = self.csi_error()
        return np.einsum("mij,mij->m", e, e)

    def deliver_u(self, u: np.ndarray, delta: np.ndarray) -> Delivery:
        """Radiate the transmit vectors ``u`` (M, N_t) of the followers with ``delta`` (M,) for this slot: eq. (3)."""
        if self._slot is None:
            raise RuntimeError("deliver_u() before begin()")
        fading, hhat, channel_noise, uniforms = self._slot
        self._slot = None
        delta = np.asarray(delta, dtype=bool)
        z = np.where(delta[:, None], u, 0.0)
        power = radio.transmit_power(z)
        snr = radio.received_snr(fading, z, self.cfg.noise_var) if isinstance(self.cfg.loss, SnrOutageLoss) else None
        lost = (self.loss.step(uniforms, snr) & delta) if not self.direct else np.zeros_like(delta)
        received = delta & ~lost
        uhat = radio.deliver(fading, z, self.noise_std * channel_noise, received, self.noise_always)
        sent = received | self.noise_always
        return Delivery(uhat, received, np.broadcast_to(sent, received.shape).copy(), power, lost)
