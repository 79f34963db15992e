"""The one scenario schema, read by the ground station, the simulator and the channel emulator.

A scenario file (TOML) fully defines a run.  Each section is a frozen dataclass; every field
documents its meaning and unit, and states the values it admits.  Files are turned into these
objects by :func:`swarm_scenario.load.load_scenario`, which rejects unknown keys, wrong types
and impossible values with ``file: key: reason`` before anything runs.

Notation follows the paper (``docs/paper-notes.md``): M followers, N_t leader antennas,
N_r = 9 receive antennas per follower (one per setpoint field), state dimension 9.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

from .validate import spec

#: Receive antennas per follower: the nine fields of SET_POSITION_TARGET_LOCAL_NED.
N_R = 9
#: State dimension per follower: position, velocity, angular rate (3 each).
STATE_DIM = 9

#: Policies the leader can run (see ``groundstation.policies``).
POLICIES = ("paper", "semantic", "periodic_pid", "triggered_pid", "triggered_lqr", "idle")


def dbw_to_w(dbw: float) -> float:
    """Convert decibel-watts to watts."""
    return 10.0 ** (dbw / 10.0)


def w_to_dbw(w: float) -> float:
    """Convert watts to decibel-watts (``-inf`` for 0 W)."""
    return 10.0 * math.log10(w) if w > 0 else -math.inf


@dataclass(frozen=True)
class RunConfig:
    """``[run]``: identity, length and clock of one run."""

    name: str = field(default="run", metadata=spec("Name of the run; results folders start with it."))
    seed: int = field(default=0, metadata=spec("Root seed of every random stream (numpy SeedSequence entropy).", ge=0))
    slots: int = field(default=1000, metadata=spec("Number of control slots to run.", unit="slots", ge=1, le=100_000_000))
    slot_ms: float = field(default=20.0, metadata=spec("Length of a slot in real-time mode.", unit="ms", gt=0.0, le=60_000.0))
    divergence_factor: float = field(default=1e60, metadata=spec(
        "A run is stopped as diverged when its error cost exceeds this factor times max(initial cost, 1),"
        " or becomes non-finite.", gt=1.0))


@dataclass(frozen=True)
class SwarmConfig:
    """``[swarm]``: the followers and the paper's linear model (eq. 2, ring coupling of Sec. IV)."""

    followers: int = field(default=4, metadata=spec("Number of followers M.", ge=1, le=10_000))
    model: str = field(default="paper", metadata=spec("Physics model of the followers.", choices=("paper",)))
    a_scale: float | None = field(default=None, metadata=spec(
        "Multiply every N(0,1) block of A by this factor (default 1: the paper's A).", gt=0.0))
    a_spectral_radius: float | None = field(default=None, metadata=spec(
        "Rescale A so that its spectral radius is exactly this value (exclusive with a_scale).", gt=0.0))
    b_scale: float = field(default=1.0, metadata=spec("Multiply every N(0,1) block B_m by this factor.", gt=0.0))
    plant_noise_var: float = field(default=1e-5, metadata=spec("Variance of each entry of the plant noise w_m(t).", ge=0.0))
    x0: float | tuple[float, ...] = field(default=1.0, metadata=spec(
        "Initial state x_m(0) of every follower: one value for all 9 entries, or 9 values.", length=STATE_DIM))
    r0: float | tuple[float, ...] = field(default=100.0, metadata=spec(
        "Initial target r_m(0) of every follower: one value for all 9 entries, or 9 values.", length=STATE_DIM))
    target_gain: float = field(default=1.0, metadata=spec("Target transition G = target_gain * I (the paper: 1).", gt=0.0))

    def _check(self):
        if self.a_scale is not None and self.a_spectral_radius is not None:
            yield "a_spectral_radius", "set either a_scale or a_spectral_radius, not both"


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
        "Outage threshold on ||H z||^2 / (N_r * noise_var), the mean received SNR per antenna.", unit="dB"))


LossConfig = Union[NoLoss, BernoulliLoss, GilbertElliottLoss, SnrOutageLoss]


@dataclass(frozen=True)
class ChannelConfig:
    """``[channel]``: the MIMO fading link leader -> follower (eq. 3) and how the leader learns it."""

    n_t: int = field(default=12, metadata=spec("Leader transmit antennas N_t.", ge=1, le=1024))
    noise_var: float = field(default=1.0, metadata=spec("Variance of each entry of the receiver noise v_m(t).", ge=0.0))
    noise_only_when_received: bool = field(default=False, metadata=spec(
        "false: v_m(t) is added in every slot, as eq. (3) is printed; true: only when a frame is received."))
    csi: str = field(default="pilot", metadata=spec(
        "How the leader learns H_m(t): 'perfect', or 'pilot' (LS estimate from Y = H T + V, T = sqrt(P) I).",
        choices=("perfect", "pilot")))
    pilot_power_dbw: float = field(default=10.0, metadata=spec("Pilot power P (with csi = 'pilot').", unit="dBW",
                                                               ge=-60.0, le=100.0))
    loss: LossConfig = field(default_factory=NoLoss, metadata=spec("Transmission loss model ([channel.loss])."))


@dataclass(frozen=True)
class PowerConfig:
    """``[leader.power]``: the leader's transmit-power budget.

    Transmit power of follower m in a slot is ||z_m||^2 with z_m = Hhat_m^+ s_m the radiated vector.
    """

    scope: str = field(default="total", metadata=spec(
        "Whether the budget applies to each follower's link or to the leader's sum over followers.",
        choices=("per_follower", "total")))
    average_dbw: float | None = field(default=None, metadata=spec(
        "Long-run average power budget (unset: none).", unit="dBW", ge=-100.0, le=100.0))
    peak_dbw: float | None = field(default=None, metadata=spec(
        "Per-slot peak power cap (unset: none).", unit="dBW", ge=-100.0, le=100.0))
    queue_v: float = field(default=1.0, metadata=spec(
        "Lyapunov trade-off V of the semantic policy's virtual power queue: price = Q / V.", unit="W^2 per cost unit",
        gt=0.0))
    queue_warm_start: bool = field(default=True, metadata=spec(
        "Start the virtual queue at the backlog whose price meets the average budget in the first slot"
        " (a place-holder backlog, as in Neely's drift-plus-penalty); false starts it empty."))
    bucket_slots: float = field(default=10.0, metadata=spec(
        "Burst allowance with an average budget: no slot may spend more than this many slots of it (the"
        " semantic policy's implicit peak cap, and the depth of the token bucket holding other policies).",
        unit="slots", ge=1.0))

    def _check(self):
        if (self.average_dbw is not None and self.peak_dbw is not None and self.peak_dbw < self.average_dbw):
            yield "peak_dbw", f"peak cap {self.peak_dbw:g} dBW is below the average budget {self.average_dbw:g} dBW"


@dataclass(frozen=True)
class PaperPolicyConfig:
    """``[leader.paper]``: Theorem 2 exactly as printed."""

    form: str = field(default="reduced", metadata=spec(
        "'reduced': the exact O(M) evaluation; 'dense': the literal 9M x 9M matrices (oracle, O(M^4)).",
        choices=("reduced", "dense")))


@dataclass(frozen=True)
class SemanticPolicyConfig:
    """``[leader.semantic]``: the exact per-follower drift-plus-penalty minimiser."""

    csi_error: str = field(default="account", metadata=spec(
        "'account': use the posterior of H given the pilot estimate; 'ignore': treat Hhat as exact.",
        choices=("account", "ignore")))
    loss_aware: bool = field(default=True, metadata=spec(
        "Weigh the expected drift reduction by the loss model's mean delivery probability."))


@dataclass(frozen=True)
class BaselineConfig:
    """``[leader.baselines]``: the paper's baselines 1-3 (designed on a static channel)."""

    static_channel: str = field(default="identity", metadata=spec(
        "Channel H_s the baselines are designed for: 'identity' (I_{N_r x N_t}, the reading consistent with"
        " the noise covariance) or 'ones' (the all-ones matrix, the footnote's literal notation).",
        choices=("identity", "ones")))
    poles: tuple[float, ...] = field(default=(0.5, 0.4, 0.3), metadata=spec(
        "Closed-loop poles of the nominal PID loop per error coordinate (|p| < 1).", length=3, gt=-1.0, lt=1.0))
    period: int | None = field(default=None, metadata=spec(
        "Baseline 1 transmission period T in slots (unset: ceil(M/2) as printed).", unit="slots", ge=1))
    sigma: float | tuple[float, ...] | None = field(default=None, metadata=spec(
        "Trigger constants sigma_m of baselines 2-3: one for all, or one per follower (unset: sigma_m = m).",
        ge=0.0))
    trigger_rule: str = field(default="printed", metadata=spec(
        "'printed': transmit iff ||e - e_l||^2 <= sigma ||e||^2 as printed; 'conventional': iff >.",
        choices=("printed", "conventional")))
    lqr_q: float = field(default=1.0, metadata=spec("Baseline 3 state weight Q = lqr_q * I.", gt=0.0))
    lqr_r: float = field(default=1.0, metadata=spec("Baseline 3 input weight R = lqr_r * I.", gt=0.0))
    feedforward: bool = field(default=False, metadata=spec(
        "Baseline 3: add the nominal steady-state feed-forward -(B_s)^+ (A - G) r (not in the paper)."))


@dataclass(frozen=True)
class LeaderConfig:
    """``[leader]``: which policy decides delta_m(t) and u_m(t), and its parameters."""

    policy: str = field(default="semantic", metadata=spec("Policy the leader runs.", choices=POLICIES))
    p_on: float = field(default=1.0, metadata=spec("Activation cost P_on of a transmission (Problem 1).", ge=0.0))
    gamma: float = field(default=0.0, metadata=spec("Communication price gamma per unit transmit power.", ge=0.0))
    power: PowerConfig = field(default_factory=PowerConfig, metadata=spec("Power budget ([leader.power])."))
    paper: PaperPolicyConfig = field(default_factory=PaperPolicyConfig, metadata=spec("[leader.paper]"))
    semantic: SemanticPolicyConfig = field(default_factory=SemanticPolicyConfig, metadata=spec("[leader.semantic]"))
    baselines: BaselineConfig = field(default_factory=BaselineConfig, metadata=spec("[leader.baselines]"))


@dataclass(frozen=True)
class ReplayConfig:
    """``[replay]``: run on the draws pinned by a recorded trace instead of fresh ones."""

    trace: str | None = field(default=None, metadata=spec(
        "Path of a trace (.npz, docs/traces.md), relative to the scenario file."))


@dataclass(frozen=True)
class Scenario:
    """A whole scenario file."""

    run: RunConfig = field(default_factory=RunConfig, metadata=spec("[run]"))
    swarm: SwarmConfig = field(default_factory=SwarmConfig, metadata=spec("[swarm]"))
    channel: ChannelConfig = field(default_factory=ChannelConfig, metadata=spec("[channel]"))
    leader: LeaderConfig = field(default_factory=LeaderConfig, metadata=spec("[leader]"))
    replay: ReplayConfig = field(default_factory=ReplayConfig, metadata=spec("[replay]"))

    def _check(self):
        b = self.leader.baselines
        if isinstance(b.sigma, tuple) and len(b.sigma) != self.swarm.followers:
            yield ("leader.baselines.sigma",
                   f"has {len(b.sigma)} entries but swarm.followers = {self.swarm.followers}")


#: Sweep axes are dotted scenario keys; these are the numeric ones a sweep may vary.
SWEEPABLE = (
    "swarm.followers", "swarm.a_scale", "swarm.a_spectral_radius", "swarm.b_scale", "swarm.plant_noise_var",
    "swarm.target_gain", "channel.n_t", "channel.noise_var", "channel.pilot_power_dbw",
    "leader.p_on", "leader.gamma", "leader.power.average_dbw", "leader.power.peak_dbw", "leader.power.queue_v",
    "leader.baselines.period", "leader.baselines.sigma", "run.slots",
)


@dataclass(frozen=True)
class SweepConfig:
    """``[sweep]``: vary one scenario key over values, for several policies and seeds."""

    name: str = field(default="sweep", metadata=spec("Name of the sweep (figure file names)."))
    parameter: str = field(default="swarm.followers", metadata=spec("Dotted scenario key on the x axis.",
                                                                     choices=SWEEPABLE))
    values: tuple[float, ...] = field(default=(2.0, 4.0), metadata=spec("Values of the parameter."))
    policies: tuple[str, ...] = field(default=("semantic",), metadata=spec("Policies compared.", choices=POLICIES))
    seeds: int = field(default=3, metadata=spec("Number of seeds per point: run.seed, run.seed + 1, ...", ge=1,
                                                le=10_000))
    title: str = field(default="", metadata=spec("Figure title."))
    xlabel: str = field(default="", metadata=spec("x axis label (default: the parameter)."))
    logx: bool = field(default=False, metadata=spec("Logarithmic x axis."))

    def _check(self):
        if len(set(self.values)) != len(self.values):
            yield "values", "contains duplicates"
        if len(set(self.policies)) != len(self.policies):
            yield "policies", "contains duplicates"
        integer_keys = {"swarm.followers", "channel.n_t", "leader.baselines.period", "run.slots"}
        if self.parameter in integer_keys:
            for i, v in enumerate(self.values):
                if v != int(v):
                    yield f"values[{i}]", f"{self.parameter} takes integers, got {v:g}"


@dataclass(frozen=True)
class SweepFile(Scenario):
    """A sweep file: a base scenario plus a ``[sweep]`` section."""

    sweep: SweepConfig = field(default_factory=SweepConfig, metadata=spec("[sweep]"))
