"""``[channel]``: the MIMO channel, its noise, CSI and the loss models (``[channel.loss]``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

from ..validate import spec
from .units import BIG


@dataclass(frozen=True)
class NoLoss:
    """No channel loss beyond the policy's own decision."""

    kind: str = field(default="none", metadata=spec("Loss model.", choices=("none",)))


@dataclass(frozen=True)
class BernoulliLoss:
    """Each transmission is lost independently with probability ``p``."""

    kind: str = field(default="bernoulli", metadata=spec("Loss model.", choices=("bernoulli",)))
    p: float = field(default=0.1, metadata=spec("Loss probability per transmission.", ge=0.0, lt=1.0))


@dataclass(frozen=True)
class GilbertElliottLoss:
    """Two-state Markov (good/bad) loss per follower link, stepped every slot."""

    kind: str = field(default="gilbert_elliott", metadata=spec("Loss model.", choices=("gilbert_elliott",)))
    p_good_to_bad: float = field(default=0.05, metadata=spec("Per-slot probability of moving good -> bad.", gt=0.0, le=1.0))
    p_bad_to_good: float = field(default=0.3, metadata=spec("Per-slot probability of moving bad -> good.", gt=0.0, le=1.0))
    loss_good: float = field(default=0.0, metadata=spec("Loss probability in the good state.", ge=0.0, le=1.0))
    loss_bad: float = field(default=0.8, metadata=spec("Loss probability in the bad state.", ge=0.0, le=1.0))

    def _check(self):
        if self.loss_bad >= 1.0 and self.loss_good >= 1.0:
            yield "loss_bad", "loss_good and loss_bad are both 1: nothing could ever arrive"


@dataclass(frozen=True)
class SnrOutageLoss:
    """A transmission is lost when its received SNR falls below a threshold (outage)."""

    kind: str = field(default="snr_outage", metadata=spec("Loss model.", choices=("snr_outage",)))
    threshold_db: float = field(default=0.0, metadata=spec(
        "Outage threshold on ||H z||^2 / (N_r * noise_var), the mean received SNR per antenna.", unit="dB",
        ge=-300.0, le=300.0))


LossConfig = Union[NoLoss, BernoulliLoss, GilbertElliottLoss, SnrOutageLoss]


@dataclass(frozen=True)
class ChannelConfig:
    """``[channel]``: the MIMO fading link leader -> follower (eq. 3) and how the leader learns it."""

    n_t: int = field(default=12, metadata=spec("Leader transmit antennas N_t.", ge=1, le=1024))
    noise_var: float = field(default=1.0, metadata=spec("Variance of each entry of the receiver noise v_m(t).", ge=0.0,
                                                        le=BIG))
    noise_only_when_received: bool = field(default=False, metadata=spec(
        "false: v_m(t) is added in every slot, as eq. (3) is printed; true: only when a frame is received"
        " (followers that fly hold their setpoint and get noise only with a frame, whatever this says)."))
    csi: str = field(default="pilot", metadata=spec(
        "How the leader learns H_m(t): 'perfect', or 'pilot' (LS estimate from Y = H T + V, T = sqrt(P) I).",
        choices=("perfect", "pilot")))
    pilot_power_dbw: float = field(default=10.0, metadata=spec("Pilot power P (with csi = 'pilot').", unit="dBW",
                                                               ge=-60.0, le=100.0))
    loss: LossConfig = field(default_factory=NoLoss, metadata=spec("Transmission loss model ([channel.loss])."))
    medium: str = field(default="mimo", metadata=spec(
        "'mimo': the fading channel of eq. (3) (an emulator between leader and followers); 'direct': setpoints"
        " reach the vehicles as sent (real MAVLink links: H = I_9, no noise, no loss, no CSI; needs n_t = 9).",
        choices=("mimo", "direct")))

    def _check(self):
        if self.medium == "direct" and self.n_t != 9:
            yield "n_t", f"is {self.n_t}, but a direct medium carries the 9 setpoint fields as they are: set n_t = 9"
