"""The radio of one slot for all followers: CSI, zero-forcing, loss, receiver noise (pure).

The in-process engine and the channel emulator both run a slot through this class, in this order:

1. :meth:`SlotRadio.begin` with the slot's draws: the pilot estimate Hhat (what the leader gets);
2. :meth:`SlotRadio.deliver` with the nine setpoint fields the leader put on the wire for each
   follower (zero where delta = 0): radiated ``z = Hhat^+ s``, its power, the loss model's verdict,
   and what each receiver outputs, ``H z + v`` (or ``v`` / nothing).

Because both paths use it, a distributed run and the in-process engine make the same radio decisions.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_scenario.schema import ChannelConfig, SnrOutageLoss

from . import csi as csi_mod
from . import radio
from .loss import LossProcess


@dataclass(frozen=True)
class Delivery:
    """What the radio did in one slot, per follower (M,)."""

    uhat: np.ndarray  # (M, 9) receiver outputs (zero where nothing was received and noise comes only with frames)
    received: np.ndarray  # a frame was sent and not lost
    sent: np.ndarray  # the receiver output something: received, or noise in every slot as printed
    power: np.ndarray  # ||z_m||^2, W (radiated also when the frame is lost)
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

    def deliver_one(self, m: int, s_m: np.ndarray) -> tuple[np.ndarray | None, float, bool]:
        """Real time: radiate one follower's setpoint fields now, in the current slot.

        Returns (receiver output or None if lost, radiated power, lost).
        """
        if self._slot is None:
            raise RuntimeError("deliver_one() before begin_realtime()")
        fading, hhat, channel_noise, uniforms = self._slot
        z = radio.precode(hhat[m:m + 1], s_m[None, :])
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

    def deliver(self, s: np.ndarray, delta: np.ndarray) -> Delivery:
        """Radiate the wire setpoints ``s`` (M, 9) of the followers with ``delta`` (M,) for this slot."""
        if self._slot is None:
            raise RuntimeError("deliver() before begin()")
        fading, hhat, channel_noise, uniforms = self._slot
        self._slot = None
        delta = np.asarray(delta, dtype=bool)
        z = radio.precode(hhat, s)
        z[~delta] = 0.0
        power = radio.transmit_power(z)
        snr = radio.received_snr(fading, z, self.cfg.noise_var) if isinstance(self.cfg.loss, SnrOutageLoss) else None
        lost = (self.loss.step(uniforms, snr) & delta) if not self.direct else np.zeros_like(delta)
        received = delta & ~lost
        uhat = radio.deliver(fading, z, self.noise_std * channel_noise, received, self.noise_always)
        sent = received | self.noise_always
        return Delivery(uhat, received, np.broadcast_to(sent, received.shape).copy(), power, lost)
