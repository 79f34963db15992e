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
import re
from dataclasses import dataclass, field
from typing import Union

from .validate import spec

#: Receive antennas per follower: the nine fields of SET_POSITION_TARGET_LOCAL_NED.
N_R = 9
#: State dimension per follower: position, velocity, angular rate (3 each).
STATE_DIM = 9

#: Policies the leader can run (see ``groundstation.policies``).
POLICIES = ("paper", "semantic", "periodic_pid", "triggered_pid", "triggered_lqr", "idle", "semantic_riccati", "csi_lqr",
            "reference")


#: What a name (run, sweep, trade-off) may be: it becomes a folder name and part of a Zenoh key expression.
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
#: Bounds of the unbounded-looking keys, from what the math holds in float64: squares and products of these stay
#: finite (error costs, Riccati and Lyapunov sums, theorem 1's ||A||^2); beyond them a run only overflows.
BIG = 1e12
BIG_GAIN = 1e6  # scales of A, B and G: ||A||^2 is formed at set-up
SMALL = 1e-12  # least weight or scale that is divided by
#: At most this many follower-slots in one run: its per-slot tables (delta, lost, power) take 10 bytes each.
MAX_FOLLOWER_SLOTS = 100_000_000
#: At most this many numbers in one slot's CSI estimate (M x 9 x N_t float64, published on Zenoh each slot).
MAX_CSI_ENTRIES = 9_000_000


#: No slot's time_boot_ms (t * slot_ms) may reach this: uint32 milliseconds, and the leader's keep-alive setpoints
#: carry it (mavwire.px4.KEEPALIVE_STAMP).
TIME_BOOT_MS_END = 0xFFFFFFFF


def dbw_to_w(dbw: float) -> float:
    """Convert decibel-watts to watts."""
    return 10.0 ** (dbw / 10.0)


def w_to_dbw(w: float) -> float:
    """Convert watts to decibel-watts (``-inf`` for 0 W)."""
    return 10.0 * math.log10(w) if w > 0 else -math.inf


@dataclass(frozen=True)
class RunConfig:
    """``[run]``: identity, length and clock of one run."""

    name: str = field(default="run", metadata=spec(
        "Name of the run: results folders start with it, and swarm run's Zenoh prefix holds it. A name, not a path:"
        " letters, digits, '_' and '-', at most 64, starting with a letter or digit."))
    seed: int = field(default=0, metadata=spec("Root seed of every random stream (numpy SeedSequence entropy).", ge=0))
    slots: int = field(default=1000, metadata=spec("Number of control slots to run.", unit="slots", ge=1, le=100_000_000))
    slot_ms: float = field(default=20.0, metadata=spec(
        "Length of a slot in real-time mode; in every distributed run, slot t's setpoints carry t * slot_ms as"
        " MAVLink's time_boot_ms (whole milliseconds, so at least 1 ms).", unit="ms", ge=1.0, le=60_000.0))
    divergence_factor: float = field(default=1e60, metadata=spec(
        "A run is stopped as diverged when its error cost exceeds this factor times max(initial cost, 1),"
        " or becomes non-finite.", gt=1.0, le=1e100))
    wire_float32: bool = field(default=True, metadata=spec(
        "Round what crosses MAVLink to float32, as the wire does: the leader's view of the state, the setpoint"
        " fields and the received control vector (so the in-process engine and the distributed run agree)."))
    references: tuple[str, ...] | None = field(default=None, metadata=spec(
        "`swarm run`: after the run, run these in process on the same draws and print them beside its summary:"
        " 'always' (the run's policy with leader.semantic.trigger = 'always': the same input sent to every"
        " follower in every slot; for the semantic policies, skipped for the others) and 'idle' (never transmit).",
        choices=("always", "idle")))
    clock: str = field(default="lockstep", metadata=spec(
        "Distributed runs: 'lockstep' (a slot advances when every process is done with it) or 'realtime'"
        " (slot_ms of wall clock).", choices=("lockstep", "realtime")))
    lockstep_timeout_s: float = field(default=10.0, metadata=spec(
        "Lockstep: how long a process waits for another before it names it missing and the run stops (a"
        " follower the leader waits for: see lockstep_drop_followers). A process that has died is not waited"
        " for: its Zenoh liveliness token goes with it and the wait ends at once, naming it.",
        unit="s", gt=0.0, le=3600.0))
    lockstep_drop_followers: bool = field(default=True, metadata=spec(
        "Lockstep: when a follower's simulator has left the Zenoh fabric (its process died), or the leader has"
        " waited lockstep_timeout_s for its simulator step or ODOMETRY, the leader marks that follower lost"
        " from that slot on (delta = 0, its state frozen at the last one recorded, named"
        " in the leader's log and in summary.json lost_followers) and the run goes on with the others; a lost"
        " follower whose simulator is started again is taken back (summary.json taken_back). Off: the run stops"
        " with an error naming it, as for any other participant."
        " Every follower lost stops the run either way."))
    @property
    def lockstep_report_timeout_s(self) -> float:
        """How long the emulator and the followers wait for the slot report of the process before them in the
        slot (the leader's, the emulator's) [s]: twice ``lockstep_timeout_s`` when the leader drops followers,
        so that its own wait for a dead follower (at most 1.25 times it) ends first."""
        return self.lockstep_timeout_s * (2.0 if self.lockstep_drop_followers else 1.0)

    flush_slots: int = field(default=100, metadata=spec(
        "Results folder: the per-slot CSVs are appended to as the run goes, a block at a time: after this many"
        " new slots, or flush_s after the last block, whichever comes first (docs/reliability.md, 'Durable"
        " results').", unit="slots", ge=1, le=1_000_000))
    flush_s: float = field(default=1.0, metadata=spec(
        "Results folder: longest time completed slots wait before they are written (see flush_slots); also how"
        " often, at most, status.json (the progress marker of a run still going) is rewritten.",
        unit="s", gt=0.0, le=3600.0))
    flush_fsync: bool = field(default=False, metadata=spec(
        "Results folder: also fsync every block (survives a power loss or a kernel crash, not only the death of"
        " the process; slower on real disks)."))
    def _check(self):
        if not NAME.fullmatch(self.name):
            yield "name", f"{self.name!r} is not a name (letters, digits, '_' and '-', at most 64, starting with a" \
                          " letter or digit): results folders and the Zenoh prefix are made from it"
        if self.slots * self.slot_ms >= TIME_BOOT_MS_END:
            yield "slot_ms", f"slots x slot_ms = {self.slots * self.slot_ms:g} ms does not fit MAVLink's time_boot_ms" \
                             " (uint32 milliseconds, 49.7 days): make the run shorter or its slots shorter"

    secure: bool = field(default=True, metadata=spec(
        "swarm run: sign every MAVLink frame with a key made for this run and admit only Zenoh sessions that"
        " present credentials made for this run, both handed to its processes alone (a [signing] key or [zenoh]"
        " credentials of the scenario are used instead when set). false: unsigned MAVLink and an open loopback"
        " fabric, an explicit choice (e.g. a process that cannot sign); the leader and the emulator still bind"
        " each peer to the address it was first heard at (docs/reliability.md, 'Intruders on one machine')."))


@dataclass(frozen=True)
class SwarmConfig:
    """``[swarm]``: the followers and the paper's linear model (eq. 2, ring coupling of Sec. IV)."""

    followers: int = field(default=4, metadata=spec("Number of followers M.", ge=1, le=10_000))
    model: str = field(default="paper", metadata=spec(
        "Physics of the followers: 'paper' (the linear model of eq. 2) or 'quadrotor' (a multicopter under"
        " PX4-style cascaded control, docs/models.md).", choices=("paper", "quadrotor")))
    airframe: str = field(default="sih_quadx", metadata=spec(
        "Quadrotor followers: the physical parameters, 'sih_quadx' (PX4 SITL's SIH quadrotor, the vehicle swarm sim"
        " is calibrated against) or 'x500' (x500-like); the leader's hover linearisation uses the same"
        " (docs/models.md, 'Airframes').", choices=("sih_quadx", "x500")))
    estimator: str = field(default="px4", metadata=spec(
        "Quadrotor followers: what their controllers and telemetry see, 'px4' (the state plus PX4 EKF2's error as"
        " measured on PX4 SITL, drawn from run.seed per follower, scaled per axis so that the closed loop wanders in"
        " hover as PX4's does), 'px4_fit' (that error as fitted, unscaled: its own statistics are PX4's, the"
        " closed loop's wander is short of PX4's) or 'ideal' (the true state); docs/models.md, 'Estimator error'.",
        choices=("px4", "px4_fit", "ideal")))
    a_scale: float | None = field(default=None, metadata=spec(
        "Multiply every N(0,1) block of A by this factor (default 1: the paper's A).", gt=0.0, le=BIG_GAIN))
    a_spectral_radius: float | None = field(default=None, metadata=spec(
        "Rescale A so that its spectral radius is exactly this value (exclusive with a_scale).", gt=0.0, le=BIG_GAIN))
    b_scale: float = field(default=1.0, metadata=spec("Multiply every N(0,1) block B_m by this factor.", ge=SMALL,
                                                      le=BIG_GAIN))
    plant_noise_var: float = field(default=1e-5, metadata=spec("Variance of each entry of the plant noise w_m(t).",
                                                               ge=0.0, le=BIG))
    x0: float | tuple[float, ...] = field(default=1.0, metadata=spec(
        "Paper model: initial state x_m(0) of every follower, one value for all 9 entries or 9 values (flying"
        " followers start hovering at their targets' height over their homes).", length=STATE_DIM, ge=-BIG, le=BIG))
    r0: float | tuple[float, ...] = field(default=100.0, metadata=spec(
        "Paper model: initial target r_m(0) of every follower, one value for all 9 entries or 9 values (flying"
        " followers: formation_origin_m and formation_velocity_mps).", length=STATE_DIM, ge=-BIG, le=BIG))
    target_gain: float = field(default=1.0, metadata=spec("Target transition G = target_gain * I (the paper: 1).",
                                                          gt=0.0, le=BIG_GAIN))
    matrices: str | None = field(default=None, metadata=spec(
        "Path of an .npz with the model's blocks a_self, a_next, b (each (M, 9, 9)) instead of random draws,"
        " e.g. written by `swarm identify`; relative to the scenario file."))
    formation_origin_m: tuple[float, ...] = field(default=(0.0, 0.0, -2.5), metadata=spec(
        "Flying followers: where the formation's reference point is at slot 0, NED in the shared frame about"
        " sim.home_* (follower m's target is this plus its home's offset, sim.spacing_m * (m - 1) east).",
        unit="m", length=3, ge=-1e5, le=1e5))
    formation_velocity_mps: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata=spec(
        "Flying followers: constant NED velocity of the formation target (r(t+1) moves the target positions by"
        " slot_ms times this; the target's velocity entries carry it).", unit="m/s", length=3, ge=-100.0, le=100.0))

    def _check(self):
        if self.a_scale is not None and self.a_spectral_radius is not None:
            yield "a_spectral_radius", "set either a_scale or a_spectral_radius, not both"
        if self.model != "paper" and self.target_gain != 1.0:
            yield "target_gain", f"is {self.target_gain:g}, but a formation target of flying followers moves at" \
                                 " formation_velocity_mps (target_gain must be 1)"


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


@dataclass(frozen=True)
class PowerConfig:
    """``[leader.power]``: the leader's transmit-power budget.

    Transmit power of follower m in a slot is ||z_m||^2 with z_m = Hhat_m^+ s_m the radiated vector.
    """

    scope: str = field(default="total", metadata=spec(
        "Whether the budget applies to each follower's link or to the leader's sum over followers.",
        choices=("per_follower", "total")))
    average_dbw: float | None = field(default=None, metadata=spec(
        "Long-run average power budget (unset: none).", unit="dBW", ge=-100.0, le=200.0))
    peak_dbw: float | None = field(default=None, metadata=spec(
        "Per-slot peak power cap (unset: none).", unit="dBW", ge=-100.0, le=200.0))
    queue_v: float = field(default=1.0, metadata=spec(
        "Lyapunov trade-off V of the semantic policy's virtual power queue: price = Q / V.", unit="W^2 per cost unit",
        ge=SMALL, le=BIG))
    queue_warm_start: bool = field(default=True, metadata=spec(
        "Start the virtual queue at the backlog whose price meets the average budget in the first slot"
        " (a place-holder backlog, as in Neely's drift-plus-penalty); false starts it empty."))
    bucket_slots: float = field(default=10.0, metadata=spec(
        "Burst allowance with an average budget: no slot may spend more than this many slots of it (the"
        " semantic policy's implicit peak cap, and the depth of the token bucket holding other policies).",
        unit="slots", ge=1.0, le=1e9))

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
    """``[leader.semantic]``: the exact per-follower drift-plus-penalty minimiser (also read by semantic_riccati)."""

    csi_error: str = field(default="account", metadata=spec(
        "'account': use the posterior of H given the pilot estimate; 'ignore': treat Hhat as exact.",
        choices=("account", "ignore")))
    loss_aware: bool = field(default=True, metadata=spec(
        "Weigh the expected drift reduction by the loss model's mean delivery probability."))
    hold_horizon: int | None = field(default=None, metadata=spec(
        "Followers that hold their last setpoint (quadrotors, PX4): slots over which a new setpoint's value is"
        " counted, about how long it will be held (unset: 2 s of slots; much shorter can diverge).",
        unit="slots", ge=1, le=1000))
    hold_setpoint: str = field(default="position", metadata=spec(
        "Followers that hold their setpoint: what a new setpoint may choose. 'position': the three positions,"
        " with the target's velocity as feed-forward and zero acceleration (what a position-tracking ground"
        " station sends; robust to the model's error); 'free': all nine fields.", choices=("position", "free")))
    reference_weight: float = field(default=10.0, metadata=spec(
        "Followers that hold their setpoint: weight of ||s - s_ref||^2, the new setpoint's distance from the"
        " target's next state, which keeps setpoints where the linear model holds (0: none).", ge=0.0, le=BIG))
    trigger: str = field(default="gain", metadata=spec(
        "'gain': serve follower m iff the expected reduction beats P_on (plus the noise a reception brings);"
        " 'always': serve every follower in every slot with the same input (the always-transmit reference).",
        choices=("gain", "always")))


@dataclass(frozen=True)
class RiccatiPolicyConfig:
    """``[leader.riccati]``: the semantic_riccati policy (ours): the weight of the next error is the value function
    of the channel-averaged Riccati equation instead of ||e||^2 (docs/policies.md)."""

    weight: str = field(default="riccati", metadata=spec(
        "'riccati': V(e) = e^T P e + 2 e^T S r from the channel-averaged Riccati equation; 'identity': P = I and S = 0,"
        " which is exactly the one-step semantic policy (a check and an ablation).", choices=("riccati", "identity")))
    affine: bool = field(default=True, metadata=spec(
        "Keep the value function's cross term 2 e^T S r (what the constant disturbance (A - G) r will cost in later"
        " slots); false: V(e) = e^T P e only."))
    coupling: str = field(default="block", metadata=spec(
        "Linear term of the per-follower decision: 'block' h_m = P_mm c_m + g [S r]_m (the block-diagonal value);"
        " 'full' h_m = [P c]_m + g [S r]_m (the full P's cross blocks, a Jacobi step from silence; an ablation).",
        choices=("block", "full")))
    design_price: float | None = field(default=None, metadata=spec(
        "Price per watt the Riccati equation is solved for (unset: the price at which the channel-averaged closed"
        " loop spends the average budget, or gamma without one). The virtual queue still prices every slot.",
        unit="per W", ge=0.0, le=BIG))


@dataclass(frozen=True)
class CsiLqrConfig:
    """``[leader.csi_lqr]``: the CSI-aware LQR baseline (ours): LQR gain designed on B_m for the received 9-vector
    s_m, radiated through the estimated channel's pseudo-inverse z_m = Hhat_m^+ s_m, every follower every slot."""

    input_weight: float = field(default=1.0, metadata=spec(
        "LQR input weight R = input_weight * I on the received vector s (state weight Q = I, the tracking metric).",
        ge=SMALL, le=BIG))
    feedforward: bool = field(default=True, metadata=spec(
        "Use the exact affine LQR law s = -(R + B^T P B)^{-1} B^T (P c + g S r) (c = A x - G r), which holds the"
        " target; false: the plain gain s = -K e."))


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
        "Baseline 1 transmission period T in slots (unset: ceil(M/2) as printed).", unit="slots", ge=1,
        le=100_000_000))
    sigma: float | tuple[float, ...] | None = field(default=None, metadata=spec(
        "Trigger constants sigma_m of baselines 2-3: one for all, or one per follower (unset: sigma_m = m).",
        ge=0.0, le=BIG))
    trigger_rule: str = field(default="printed", metadata=spec(
        "'printed': transmit iff ||e - e_l||^2 <= sigma ||e||^2 as printed; 'conventional': iff >.",
        choices=("printed", "conventional")))
    lqr_q: float = field(default=1.0, metadata=spec("Baseline 3 state weight Q = lqr_q * I.", ge=SMALL, le=BIG))
    lqr_r: float = field(default=1.0, metadata=spec("Baseline 3 input weight R = lqr_r * I.", ge=SMALL, le=BIG))
    feedforward: bool = field(default=False, metadata=spec(
        "Baseline 3: add the nominal steady-state feed-forward -(B_s)^+ (A - G) r (not in the paper)."))


@dataclass(frozen=True)
class ConnectionConfig:
    """``[leader.connection]``: how the leader meets its followers."""

    sysid: int = field(default=245, metadata=spec("The leader's MAVLink system id (MAVSDK's default).", ge=1,
                                                  le=255))
    compid: int = field(default=190, metadata=spec("The leader's MAVLink component id (MAV_COMP_ID_MISSIONPLANNER).",
                                                   ge=1, le=255))
    bind: str = field(default="127.0.0.1", metadata=spec("Address the leader listens on."))
    discovery_timeout_s: float = field(default=30.0, metadata=spec(
        "How long to wait for every follower's first heartbeat.", unit="s", gt=0.0, le=3600.0))
    stream_before_offboard_s: float = field(default=1.0, metadata=spec(
        "How long setpoints stream before OFFBOARD is requested (PX4 needs a live stream).", unit="s", ge=0.0,
        le=60.0))
    command_timeout_s: float = field(default=1.0, metadata=spec("Wait for a COMMAND_ACK before retrying.",
                                                                unit="s", gt=0.0, le=60.0))
    command_retries: int = field(default=5, metadata=spec("Retries of a command without an ACK.", ge=0, le=100))
    sysids: tuple[int, ...] | None = field(default=None, metadata=spec(
        "MAVLink system id of follower 1, 2, ... (unset: follower m is system m).", ge=1, le=255))


@dataclass(frozen=True)
class FlightConfig:
    """``[leader.flight]``: how the leader enters and leaves a run with vehicles that fly."""

    preflight: bool = field(default=True, metadata=spec(
        "Check SYS_STATUS health (GPS, pre-arm), EXTENDED_SYS_STATE and HOME_POSITION before arming."))
    takeoff_altitude_m: float | None = field(default=None, metadata=spec(
        "After OFFBOARD and arming, climb to this height above home before the first slot (0: no takeoff;"
        " unset: 2.5 m for quadrotors, none for the paper model).", unit="m", ge=0.0, le=1000.0))
    takeoff_timeout_s: float = field(default=30.0, metadata=spec("Give up the takeoff after this long.", unit="s",
                                                                 gt=0.0, le=3600.0))
    exit_action: str | None = field(default=None, metadata=spec(
        "At the end, on Ctrl-C, on an error or a lost link: 'land' every vehicle (then they disarm), 'hold', or"
        " 'none' (unset: land for quadrotors, none for the paper model). Real-time runs only: in lockstep the"
        " vehicles' time stops with the slots.", choices=("land", "hold", "none")))
    exit_timeout_s: float = field(default=60.0, metadata=spec("How long to wait for the vehicles to land.",
                                                              unit="s", gt=0.0, le=3600.0))
    max_silence_s: float | None = field(default=None, metadata=spec(
        "Send a keep-alive (the held setpoint) when a vehicle got nothing for this long; PX4 leaves OFFBOARD"
        " after COM_OF_LOSS_T = 1 s (unset: 0.5 s for quadrotors, no keep-alive for the paper model; 0: never).",
        unit="s", ge=0.0, le=60.0))
    frame: str | None = field(default=None, metadata=spec(
        "'shared': targets and states in one NED frame about sim.home_*, converted with each vehicle's home;"
        " 'local': each vehicle's own local NED (unset: shared for quadrotors, local for the paper model).",
        choices=("local", "shared")))
    heartbeat_timeout_s: float = field(default=3.0, metadata=spec(
        "A vehicle silent this long is marked lost (3 heartbeat periods).", unit="s", gt=0.0, le=600.0))
    all_lost_timeout_s: float = field(default=20.0, metadata=spec(
        "The run gives up when every vehicle has been lost this long; until then it goes on (the link may come"
        " back: a restarted channel emulator, a radio back in range).", unit="s", gt=0.0, le=3600.0))
    recover: bool = field(default=True, metadata=spec(
        "Take a vehicle back during the run when it is heard but not flying in OFFBOARD (it restarted, or"
        " failed safe after a lost link): stream, OFFBOARD, arm, climb, then it rejoins the policy."))
    anchor: str = field(default="first_vehicle", metadata=spec(
        "Where the shared frame's horizontal origin is: 'first_vehicle' (follower 1's home, wherever the"
        " vehicles are) or 'scenario' (sim.home_lat_deg / sim.home_lon_deg: a fixed place). Its vertical is each"
        " vehicle's own ground either way: z = -(height above the ground the vehicle stood on).",
        choices=("first_vehicle", "scenario")))
    height_reference: str = field(default="rangefinder", metadata=spec(
        "What heights are above: 'ground' (the local z the vehicle rested at before arming, the median of 3 s of"
        " samples) or 'rangefinder' (that ground, moved in flight towards what a downward DISTANCE_SENSOR"
        " measures, time constant 0.3 s: the ground under the vehicle, which also takes out the estimator's"
        " height drift, measured +-1 m on PX4 SITL; a vehicle without one keeps its ground). Over uneven"
        " terrain 'rangefinder' follows the terrain.", choices=("ground", "rangefinder")))
    off_target_m: float = field(default=2.0, metadata=spec(
        "During the slots, a vehicle farther than this from its target (3-D) for off_target_s is a fault of the"
        " run (reported in summary.json vehicles.faults; the leader exits with status 4).", unit="m", gt=0.0))
    off_target_s: float = field(default=2.0, metadata=spec(
        "How long a vehicle may stay off its target, below the envelope's floor, or on the ground during the"
        " slots before it is a fault of the run.", unit="s", ge=0.0, le=3600.0))


@dataclass(frozen=True)
class EnvelopeConfig:
    """``[envelope]``: the safety envelope of each flying vehicle (mavwire.envelope, docs/px4.md).

    No position setpoint of the run's slots leaves it: the leader clamps what it sends, and the channel
    emulator's receiving half (the companion computer that turns a received radio vector into a PX4 setpoint)
    clamps what it hands to a vehicle, each from what the vehicle itself reports (its ground and home).  Every
    clamp is counted per vehicle and limit (summary.json vehicles.clamps; the emulator's report).  Heights are
    above each vehicle's ground, distances from its home, in its own local frame.
    """

    min_height_m: float = field(default=1.0, metadata=spec(
        "Floor: no setpoint below this height above the vehicle's ground.", unit="m", ge=0.0, le=10_000.0))
    max_height_m: float = field(default=30.0, metadata=spec(
        "Ceiling: no setpoint above this height above the vehicle's ground.", unit="m", gt=0.0, le=10_000.0))
    max_distance_m: float = field(default=100.0, metadata=spec(
        "No setpoint farther than this from the vehicle's home, horizontally.", unit="m", gt=0.0, le=1e6))
    box_m: tuple[float, ...] | None = field(default=None, metadata=spec(
        "A geofence box about the vehicle's home: [north min, north max, east min, east max] (unset: none).",
        unit="m", length=4))
    max_speed_mps: float = field(default=5.0, metadata=spec(
        "Horizontal speed of a velocity setpoint, at most (PX4's MPC_XY_VEL_MAX is 12).", unit="m/s", gt=0.0,
        le=100.0))
    max_vertical_speed_mps: float = field(default=1.5, metadata=spec(
        "Vertical speed of a velocity setpoint, at most (PX4: MPC_Z_VEL_MAX_DN 1.5, MPC_Z_VEL_MAX_UP 3).",
        unit="m/s", gt=0.0, le=100.0))
    max_accel_mps2: float = field(default=5.0, metadata=spec(
        "Norm of the acceleration feed-forward of a setpoint, at most.", unit="m/s^2", gt=0.0, le=100.0))

    def _check(self):
        if self.min_height_m >= self.max_height_m:
            yield "max_height_m", f"is {self.max_height_m:g}, not above min_height_m = {self.min_height_m:g}"
        if self.box_m is not None:
            n0, n1, e0, e1 = self.box_m
            if not n0 < n1:
                yield "box_m", f"north min {n0:g} is not below north max {n1:g}"
            if not e0 < e1:
                yield "box_m", f"east min {e0:g} is not below east max {e1:g}"
            if not (n0 <= 0.0 <= n1 and e0 <= 0.0 <= e1):
                yield "box_m", "does not contain the vehicle's home (0, 0)"


@dataclass(frozen=True)
class LeaderConfig:
    """``[leader]``: which policy decides delta_m(t) and u_m(t), and its parameters."""

    policy: str = field(default="semantic", metadata=spec("Policy the leader runs.", choices=POLICIES))
    p_on: float = field(default=1.0, metadata=spec("Activation cost P_on of a transmission (Problem 1).", ge=0.0,
                                                   le=BIG))
    gamma: float = field(default=0.0, metadata=spec("Communication price gamma per unit transmit power.", ge=0.0,
                                                    le=BIG))
    power: PowerConfig = field(default_factory=PowerConfig, metadata=spec("Power budget ([leader.power])."))
    paper: PaperPolicyConfig = field(default_factory=PaperPolicyConfig, metadata=spec("[leader.paper]"))
    semantic: SemanticPolicyConfig = field(default_factory=SemanticPolicyConfig, metadata=spec("[leader.semantic]"))
    baselines: BaselineConfig = field(default_factory=BaselineConfig, metadata=spec("[leader.baselines]"))
    connection: ConnectionConfig = field(default_factory=ConnectionConfig, metadata=spec("[leader.connection]"))
    flight: FlightConfig = field(default_factory=FlightConfig, metadata=spec("[leader.flight]"))
    riccati: RiccatiPolicyConfig = field(default_factory=RiccatiPolicyConfig, metadata=spec("[leader.riccati]"))
    csi_lqr: CsiLqrConfig = field(default_factory=CsiLqrConfig, metadata=spec("[leader.csi_lqr]"))


#: Telemetry streams a follower sends, with their default rates on the API link (Hz).
DEFAULT_RATES_HZ = {
    "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 30.0, "ODOMETRY": 30.0, "GLOBAL_POSITION_INT": 10.0,
    "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "GPS_RAW_INT": 8.0, "BATTERY_STATUS": 0.5, "HOME_POSITION": 0.5,
    "VFR_HUD": 10.0, "ALTITUDE": 10.0, "MISSION_CURRENT": 1.0, "SYSTEM_TIME": 1.0, "GPS_GLOBAL_ORIGIN": 0.0,
    "DISTANCE_SENSOR": 10.0,
}


@dataclass(frozen=True)
class StreamRates:
    """``[sim.rates]``: telemetry rates per message (Hz; 0 switches a stream off).  HEARTBEAT is always 1 Hz.

    Defaults are PX4's on its API (onboard) link, measured on PX4 SITL a70a5583, except ATTITUDE (PX4: 100 Hz)
    and GLOBAL_POSITION_INT (PX4: 50 Hz), kept lower for the simulator's CPU per follower; PX4's other onboard
    streams (ATTITUDE_QUATERNION, HIGHRES_IMU, ...) are not simulated (docs/px4-reference.md, "Differences")."""

    LOCAL_POSITION_NED: float = field(default=30.0, metadata=spec("LOCAL_POSITION_NED rate.", unit="Hz", ge=0.0, le=1000.0))
    ATTITUDE: float = field(default=30.0, metadata=spec("ATTITUDE rate.", unit="Hz", ge=0.0, le=1000.0))
    ODOMETRY: float = field(default=30.0, metadata=spec("ODOMETRY rate (the full 9-dim state).", unit="Hz", ge=0.0,
                                                        le=1000.0))
    GLOBAL_POSITION_INT: float = field(default=10.0, metadata=spec("GLOBAL_POSITION_INT rate.", unit="Hz", ge=0.0,
                                                                   le=1000.0))
    SYS_STATUS: float = field(default=5.0, metadata=spec("SYS_STATUS rate.", unit="Hz", ge=0.0, le=1000.0))
    EXTENDED_SYS_STATE: float = field(default=5.0, metadata=spec("EXTENDED_SYS_STATE rate.", unit="Hz", ge=0.0,
                                                                 le=1000.0))
    GPS_RAW_INT: float = field(default=8.0, metadata=spec("GPS_RAW_INT rate.", unit="Hz", ge=0.0, le=1000.0))
    BATTERY_STATUS: float = field(default=0.5, metadata=spec("BATTERY_STATUS rate.", unit="Hz", ge=0.0, le=1000.0))
    HOME_POSITION: float = field(default=0.5, metadata=spec("HOME_POSITION rate.", unit="Hz", ge=0.0, le=1000.0))
    VFR_HUD: float = field(default=10.0, metadata=spec("VFR_HUD rate.", unit="Hz", ge=0.0, le=1000.0))
    ALTITUDE: float = field(default=10.0, metadata=spec("ALTITUDE rate.", unit="Hz", ge=0.0, le=1000.0))
    MISSION_CURRENT: float = field(default=1.0, metadata=spec("MISSION_CURRENT rate.", unit="Hz", ge=0.0, le=1000.0))
    SYSTEM_TIME: float = field(default=1.0, metadata=spec("SYSTEM_TIME rate.", unit="Hz", ge=0.0, le=1000.0))
    GPS_GLOBAL_ORIGIN: float = field(default=0.0, metadata=spec(
        "GPS_GLOBAL_ORIGIN rate (PX4: on request only).", unit="Hz", ge=0.0, le=1000.0))
    DISTANCE_SENSOR: float = field(default=10.0, metadata=spec(
        "DISTANCE_SENSOR rate: SIH's downward rangefinder (the true height over the tilt's cosine, in cm).",
        unit="Hz", ge=0.0, le=1000.0))

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in DEFAULT_RATES_HZ}


@dataclass(frozen=True)
class Px4Params:
    """``[sim.px4]``: PX4 parameters the followers boot with, by PX4's names (as ``PX4_PARAM_<NAME>`` does for PX4
    SITL); a client changes them at run time with PARAM_SET.  Defaults are PX4's (the SIH airframe's
    ``COM_RC_IN_MODE = 1``); where each takes effect: docs/protocol.md, "Failsafes"."""

    NAV_DLL_ACT: int = field(default=0, metadata=spec(
        "GCS connection loss action: 0 off, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm. Not 0: arming is"
        " refused while no GCS HEARTBEAT (MAV_TYPE_GCS) has been heard for COM_DL_LOSS_T.", ge=0, le=6))
    COM_DL_LOSS_T: int = field(default=10, metadata=spec(
        "GCS connection loss timeout: the link counts as lost this long after the last GCS HEARTBEAT (plus PX4's"
        " 2.5 s heartbeat timeout).", unit="s", ge=5, le=300))
    COM_OBL_RC_ACT: int = field(default=0, metadata=spec(
        "Offboard loss action (no RC is ever simulated): 0 Position, 1 Altitude, 2 Stabilized (that mode without"
        " sticks, as PX4 SITL flies it: 0 and 1 descend at MPC_LAND_SPEED and land, 2 holds), 3 Return, 4 Land,"
        " 5 Hold, 6 Terminate, 7 Disarm.", ge=0, le=7))
    COM_RC_IN_MODE: int = field(default=1, metadata=spec(
        "Manual control input (PX4 SIH's 1: MAVLink joystick); kept for clients that read it, no manual input"
        " is simulated.", ge=0, le=8))
    COM_FAIL_ACT_T: float = field(default=5.0, metadata=spec(
        "Hold this long before the GCS-loss failsafe action.", unit="s", ge=0.0, le=25.0))


@dataclass(frozen=True)
class SimConfig:
    """``[sim]``: the SITL followers (swarm sim): ports, home, PX4 parameters, telemetry.

    Follower m is MAVLink system m, component 1, PX4 SITL instance i = m - 1.  Its API (offboard)
    link sends to ``host:api_remote_base + i`` and listens on ``api_local_base + i``; its GCS link
    sends to ``host:gcs_remote_port`` and listens on ``gcs_local_base + i`` (PX4's defaults).
    Unlike PX4, instances past 9 keep their own ports; colliding ports are rejected when the
    followers are loaded (``swarm sim``; see :meth:`port_problems`), not by in-process runs, which
    open no ports.
    """

    host: str = field(default="127.0.0.1", metadata=spec("Address the followers send their links to."))
    bind: str = field(default="127.0.0.1", metadata=spec("Address the followers listen on."))
    api_remote_base: int = field(default=14540, metadata=spec("API/offboard link: instance i sends to this + i.",
                                                              ge=1, le=65535))
    api_local_base: int = field(default=14580, metadata=spec("API/offboard link: instance i listens on this + i.",
                                                             ge=1, le=65535))
    gcs_remote_port: int = field(default=14550, metadata=spec("GCS link: every instance sends here (QGroundControl).",
                                                              ge=1, le=65535))
    gcs_local_base: int = field(default=18570, metadata=spec("GCS link: instance i listens on this + i.", ge=1,
                                                             le=65535))
    gcs_link: bool = field(default=True, metadata=spec("Open the GCS link at all."))
    home_lat_deg: float = field(default=47.397742, metadata=spec("Latitude of the shared origin (PX4 SITL's default).",
                                                                 unit="deg", ge=-90.0, le=90.0))
    home_lon_deg: float = field(default=8.545594, metadata=spec("Longitude of the shared origin.", unit="deg",
                                                                ge=-180.0, le=180.0))
    home_alt_m: float = field(default=488.0, metadata=spec("Altitude (AMSL) of the shared origin.", unit="m",
                                                           ge=-500.0, le=9000.0))
    spacing_m: float = field(default=2.0, metadata=spec(
        "Follower m's home is spacing_m * (m - 1) east of the origin; its local NED frame is centred on its home.",
        unit="m", ge=0.0, le=10000.0))
    offboard_loss_timeout_s: float = field(default=1.0, metadata=spec(
        "COM_OF_LOSS_T: setpoints older than this count as lost.", unit="s", gt=0.0, le=60.0))
    offboard_loss_action: str | None = field(default=None, metadata=spec(
        "Failsafe when offboard setpoints are lost: 'px4' (what PX4 does: sim.px4.COM_OBL_RC_ACT), or, not as"
        " PX4, always 'hold', always 'land', or 'none' (no failsafe). Unset: 'px4' for the quadrotor; 'none' for"
        " the paper model, whose silence (delta = 0) is an input, not a lost link.",
        choices=("px4", "hold", "land", "none")))
    disarm_after_land_s: float = field(default=2.0, metadata=spec("COM_DISARM_LAND: auto-disarm delay after landing.",
                                                                  unit="s", ge=0.0, le=600.0))
    disarm_preflight_s: float = field(default=10.0, metadata=spec(
        "COM_DISARM_PRFLT: auto-disarm if armed this long without taking off (0: never).", unit="s", ge=0.0,
        le=3600.0))
    takeoff_altitude_m: float = field(default=2.5, metadata=spec("MIS_TAKEOFF_ALT: takeoff altitude above home.",
                                                                 unit="m", gt=0.0, le=1000.0))
    realtime_tick_ms: float = field(default=4.0, metadata=spec(
        "Real-time mode: how often the simulator wakes to integrate physics and send due telemetry.", unit="ms",
        gt=0.0, le=1000.0))
    origin_below_ground_m: float = field(default=0.35, metadata=spec(
        "The estimator's origin (GPS_GLOBAL_ORIGIN, the centre of the local NED frame) lies this far below the"
        " follower's ground, so a vehicle on the ground reports local z = -this (PX4 SIH: 0.35 m, measured);"
        " 0: the local frame is centred on home at the ground. Flying followers only (the paper model's frame"
        " is exact).", unit="m", ge=-100.0, le=100.0))
    height_error_m: float = field(default=0.0, metadata=spec(
        "Standard deviation of the estimator's height error (a first-order Gauss-Markov process with time"
        " constant height_error_tau_s): local z and the altitudes the follower reports carry it, and the"
        " follower flies its estimate, so its true height is off by it (PX4 SIH: about 0.1 m, measured);"
        " 0: exact.", unit="m", ge=0.0, le=10.0))
    height_error_tau_s: float = field(default=10.0, metadata=spec(
        "Time constant of the height error.", unit="s", gt=0.0, le=3600.0))
    home_alt_noise_m: float = field(default=0.6, metadata=spec(
        "HOME_POSITION's altitude is re-set from a GNSS altitude with this standard deviation, every"
        " home_reset_s while landed and disarmed and once at arming (its z moves with it; the ground does"
        " not). PX4 SIH: about 0.6 m, measured; 0: home fixed.", unit="m", ge=0.0, le=100.0))
    home_reset_s: float = field(default=1.0, metadata=spec(
        "Mean interval between those home re-sets (exponentially distributed).", unit="s", gt=0.0, le=3600.0))
    odometry_child_frame: str = field(default="local_ned", metadata=spec(
        "ODOMETRY's child frame, in which its velocity is expressed: 'local_ned' (what PX4 a70a5583 sends,"
        " measured) or 'body_frd' (velocity in the body frame).", choices=("local_ned", "body_frd")))
    mode_ack_twice: bool = field(default=True, metadata=spec(
        "Answer DO_SET_MODE with two COMMAND_ACKs, ACCEPTED and then the result, as PX4 a70a5583 does (measured:"
        " also when the mode is then refused); false: the result only."))
    paper_divergence_m: float = field(default=1e6, metadata=spec(
        "Paper model: a follower whose state leaves this bound (or stops being finite) is diverged: it says so"
        " (STATUSTEXT, SYS_STATUS health, HEARTBEAT system_status EMERGENCY), refuses to arm and stops"
        " reporting itself landed.", gt=0.0))
    px4: Px4Params = field(default_factory=Px4Params, metadata=spec("[sim.px4]"))
    rates: StreamRates = field(default_factory=StreamRates, metadata=spec("[sim.rates]"))

    def ports(self, followers: int) -> dict[str, list[int]]:
        """Every port the followers use, by role."""
        out = {
            "api_local": [self.api_local_base + i for i in range(followers)],
            "api_remote": [self.api_remote_base + i for i in range(followers)],
        }
        if self.gcs_link:
            out["gcs_local"] = [self.gcs_local_base + i for i in range(followers)]
            out["gcs_remote"] = [self.gcs_remote_port]
        return out

    def port_problems(self, followers: int) -> list[tuple[str, str]]:
        """Collisions between ports, as (key, reason) pairs."""
        ports = self.ports(followers)
        problems = []
        for role, values in ports.items():
            if max(values) > 65535:
                key = {"api_local": "api_local_base", "api_remote": "api_remote_base",
                       "gcs_local": "gcs_local_base"}.get(role, "gcs_remote_port")
                problems.append((key, f"{followers} followers need ports up to {max(values)}, above 65535"))
        owner: dict[int, str] = {}
        for role, values in ports.items():
            for i, port in enumerate(values):
                label = f"{role} of instance {i}" if role != "gcs_remote" else "the GCS port"
                if port in owner and not (role == "gcs_remote"):
                    key = {"api_local": "api_local_base", "api_remote": "api_remote_base",
                           "gcs_local": "gcs_local_base"}[role]
                    problems.append((key, f"port {port} is both the {owner[port]} and the {label}; with {followers}"
                                          f" followers keep the bases at least {followers} apart (for example"
                                          f" api_remote_base = 20000, api_local_base = 21000, gcs_local_base ="
                                          f" 22000)"))
                    return problems
                if role == "gcs_remote" and port in owner:
                    problems.append(("gcs_remote_port", f"port {port} is also the {owner[port]}"))
                    return problems
                owner[port] = label
        return problems


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")


@dataclass(frozen=True)
class LinkConfig:
    """``[link]``: the channel emulator between leader and followers (``swarm link``, docs/deploy.md).

    Leader side: for follower m (instance i = m - 1) the emulator binds ``sim.api_local_base + i`` and
    sends to ``sim.host : sim.api_remote_base + i``, exactly as that PX4 instance would, so the leader
    cannot tell it from a vehicle.  Follower side: the followers send to ``follower_remote_base + i``
    (where the emulator listens) from ``follower_local_base + i``.
    """

    follower_remote_base: int = field(default=24540, metadata=spec(
        "Follower side: follower i's API link sends here + i (the emulator listens).", ge=1, le=65535))
    follower_local_base: int = field(default=24580, metadata=spec(
        "Follower side: follower i's API link listens here + i.", ge=1, le=65535))
    follower_host: str = field(default="127.0.0.1", metadata=spec("Where the followers are (follower side)."))
    leader_host: str = field(default="127.0.0.1", metadata=spec("Where the leader is (leader side)."))
    command_loss: float = field(default=0.0, metadata=spec(
        "Probability that a leader-to-follower message other than a setpoint is dropped.", ge=0.0, lt=1.0))
    telemetry_loss: float = field(default=0.0, metadata=spec(
        "Probability that a follower-to-leader datagram is dropped (default: telemetry arrives ideal).",
        ge=0.0, lt=1.0))
    telemetry_delay_ms: float = field(default=0.0, metadata=spec(
        "Extra delay of follower-to-leader datagrams (real-time clock only).", unit="ms", ge=0.0, le=10000.0))


_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


@dataclass(frozen=True)
class ZenohConfig:
    """``[zenoh]``: the fabric between processes (docs/deploy.md; security: its "Security" section).

    Default: peer-to-peer, no multicast scouting, listening on an ephemeral loopback port, so two
    runs on one machine never collide and nothing leaves the machine.  Across hosts: TLS (``tls_*``),
    user/password authentication (``user``, ``password_file``, ``credentials_file``), only TLS links
    (``protocols``) and key expressions restricted to the run's prefix (``restrict_keys``).  File paths
    are relative to the scenario file.
    """

    prefix: str = field(default="swarm", metadata=spec("Key-expression prefix of everything this run publishes."))
    mode: str = field(default="peer", metadata=spec("Zenoh session mode.", choices=("peer", "client", "router")))
    listen: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Endpoints to listen on, e.g. [\"tcp/0.0.0.0:7447\"] (unset: tcp/127.0.0.1:0, an ephemeral loopback port;"
        " nothing for a client, or when protocols refuses tcp)."))
    connect: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Endpoints to connect to (peers or a zenohd router), e.g. [\"tcp/10.0.0.1:7447\"]."))
    multicast_scouting: bool = field(default=False, metadata=spec("Discover peers by UDP multicast (off by default)."))
    protocols: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Link protocols this process opens and accepts, e.g. [\"tls\"]: no plain TCP at all (unset: any).",
        choices=_PROTOCOLS))
    tls_root_ca: str | None = field(default=None, metadata=spec(
        "CA certificate (PEM) the certificates of the run's processes are signed with; a tls/ link to a process"
        " whose certificate it did not sign is refused. Needed to connect to tls/ endpoints."))
    tls_cert: str | None = field(default=None, metadata=spec(
        "This process's certificate (PEM, signed by tls_root_ca): shown when it listens on tls/, and when it"
        " connects to a listener that asks for one (tls_mutual). Needed to listen on tls/."))
    tls_key: str | None = field(default=None, metadata=spec("The private key (PEM) of tls_cert."))
    tls_mutual: bool = field(default=False, metadata=spec(
        "Mutual TLS, set on every process of the run: listening on tls/, refuse a peer that does not show a"
        " certificate signed by tls_root_ca; connecting, show tls_cert (Zenoh sends it only then)."))
    tls_verify_name: bool = field(default=True, metadata=spec(
        "Connecting over tls/, check that the listener's certificate names the host connected to (its DNS name or"
        " IP address in subjectAltName)."))
    user: str | None = field(default=None, metadata=spec(
        "User name this process authenticates with (Zenoh user/password authentication); with password_file."))
    password_file: str | None = field(default=None, metadata=spec(
        "File whose first line is the password of user (kept out of the scenario, which results folders copy)."))
    credentials_file: str | None = field(default=None, metadata=spec(
        "File of user:password lines this process accepts from whoever connects to it (Zenoh's dictionary_file);"
        " with it, a connection without one of these credentials is refused."))
    restrict_keys: bool = field(default=False, metadata=spec(
        "Zenoh access control: this session sends, accepts and subscribes only to key expressions under prefix"
        " (prefix/**); on a router (swarm router --scenario), it routes nothing else."))

    def _check(self):
        if not re.fullmatch(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*", self.prefix):
            yield "prefix", f"{self.prefix!r} is not a plain key expression (letters, digits, _ and - between /)"
        for key in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, key) or ()):
                if not _ENDPOINT.match(ep):
                    yield f"{key}[{i}]", f"{ep!r} is not a Zenoh endpoint like tcp/127.0.0.1:7447"
                elif self.protocols is not None and ep.split("/", 1)[0] not in self.protocols:
                    yield f"{key}[{i}]", f"{ep!r} uses a protocol that zenoh.protocols = {list(self.protocols)} refuses"
        yield from self._security_problems()

    def _security_problems(self):
        if (self.tls_cert is None) != (self.tls_key is None):
            yield ("tls_key" if self.tls_key is None else "tls_cert"), "set tls_cert and tls_key together"
        if self.tls_mutual:
            for key in ("tls_root_ca", "tls_cert", "tls_key"):
                if getattr(self, key) is None:
                    yield key, "tls_mutual needs tls_root_ca, tls_cert and tls_key"
        if any(ep.startswith("tls/") for ep in self.listen or ()) and self.tls_cert is None:
            yield "tls_cert", "listening on a tls/ endpoint needs tls_cert and tls_key"
        if any(ep.startswith("tls/") for ep in self.connect or ()) and self.tls_root_ca is None:
            yield "tls_root_ca", "connecting to a tls/ endpoint needs tls_root_ca (the CA the listener's certificate is" \
                                 " signed with)"
        if (self.user is None) != (self.password_file is None):
            yield ("password_file" if self.password_file is None else "user"), "set user and password_file together"
        if self.user is not None and ":" in self.user:
            yield "user", f"{self.user!r} contains ':' (credentials files are user:password lines)"


#: Messages PX4 accepts unsigned when signing is on (``unsigned_messages`` in
#: src/modules/mavlink/mavlink_sign_control.cpp; a HEARTBEAT is not among them).
PX4_UNSIGNED = ("RADIO_STATUS", "ADSB_VEHICLE", "COLLISION")


@dataclass(frozen=True)
class SigningConfig:
    """``[signing]``: MAVLink 2 message signing between leader, channel emulator and followers (docs/protocol.md).

    One 32-byte secret key per scenario, from a file (``key_file``, relative to the scenario) or an environment
    variable (``key_env``); the key itself is never in the scenario, in the results or in a log.  With signing
    on, every process signs what it sends and drops what is unsigned, signed with another key, replayed or stale
    (counted in its stats); the emulator verifies the leader's frames and re-signs the setpoints it perturbs
    with its own link id.
    """

    enabled: bool = field(default=False, metadata=spec(
        "Sign every MAVLink frame sent and verify every frame received (needs key_file or key_env)."))
    key_file: str | None = field(default=None, metadata=spec(
        "File holding the key: 32 raw bytes, or 64 hexadecimal characters (a trailing newline is fine); relative"
        " to the scenario file. Keep it private (chmod 600)."))
    key_env: str | None = field(default=None, metadata=spec(
        "Name of an environment variable holding the key as 64 hexadecimal characters (checked when a process"
        " starts; swarm run passes its environment to the processes it starts)."))
    require_signed: bool = field(default=True, metadata=spec(
        "Drop frames without a valid signature (followers still accept unsigned_messages, the leader RADIO_STATUS,"
        " as QGroundControl; the emulator nothing); false: accept them and only count them (PX4's optional"
        " signing, e.g. for a MAVSDK client, which cannot sign)."))
    unsigned_messages: tuple[str, ...] = field(default=PX4_UNSIGNED, metadata=spec(
        "Messages a follower accepts unsigned (PX4's list). They are delivered but never re-point a link."))
    leader_link_id: int = field(default=1, metadata=spec("Link id in the leader's signatures.", ge=0, le=255))
    emulator_link_id: int = field(default=2, metadata=spec(
        "Link id in the signatures of the setpoints the channel emulator re-signs (must differ from the"
        " leader's: same key and system id, another replay stream).", ge=0, le=255))
    follower_link_id: int | tuple[int, ...] = field(default=0, metadata=spec(
        "Link id in the followers' signatures: one for all, or one per follower (streams are told apart by"
        " system id anyway).", ge=0, le=255))

    def _check(self):
        if self.key_file is not None and self.key_env is not None:
            yield "key_env", "set key_file or key_env, not both"
        elif self.enabled and self.key_file is None and self.key_env is None:
            yield "key_file", "signing is enabled but no key is given: set key_file or key_env"
        if self.key_env is not None and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.key_env):
            yield "key_env", f"{self.key_env!r} is not an environment variable name"
        if self.leader_link_id == self.emulator_link_id:
            yield "emulator_link_id", f"is the leader's link id {self.leader_link_id}: the followers would take the" \
                                      " emulator's re-signed setpoints and the leader's frames for one replay stream"
        if self.unsigned_messages != PX4_UNSIGNED:
            from mavwire.codec import has_message  # the dialect is the codec's (imported only when needed)

            for i, name in enumerate(self.unsigned_messages):
                if has_message(name):
                    continue
                yield f"unsigned_messages[{i}]", f"{name!r} is not a message of the common dialect"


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
    sim: SimConfig = field(default_factory=SimConfig, metadata=spec("[sim]"))
    link: LinkConfig = field(default_factory=LinkConfig, metadata=spec("[link]"))
    zenoh: ZenohConfig = field(default_factory=ZenohConfig, metadata=spec("[zenoh]"))
    replay: ReplayConfig = field(default_factory=ReplayConfig, metadata=spec("[replay]"))
    signing: SigningConfig = field(default_factory=SigningConfig, metadata=spec("[signing]"))
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig, metadata=spec("[envelope]"))

    def _check(self):
        ids = self.leader.connection.sysids
        if ids is not None:
            if len(ids) != self.swarm.followers:
                yield "leader.connection.sysids", f"has {len(ids)} entries but swarm.followers = {self.swarm.followers}"
            elif len(set(ids)) != len(ids):
                yield "leader.connection.sysids", "lists a system id twice"
            elif self.leader.connection.sysid in ids:
                yield "leader.connection.sysids", f"contains the leader's own system id {self.leader.connection.sysid}"
        if self.swarm.model != "paper":
            if self.channel.n_t < 9:
                yield "channel.n_t", f"is {self.channel.n_t}, but flying followers need all nine setpoint fields" \
                                     " (position, velocity, acceleration) delivered: n_t >= 9"
            if self.leader.policy in ("paper", "semantic_riccati", "csi_lqr"):
                yield "leader.policy", f"{self.leader.policy!r} assumes G = target_gain * I and zero input in silence;" \
                                       " flying followers hold their setpoint and track a moving target"
            alt, env = self.leader.flight.takeoff_altitude_m, self.envelope
            alt = 2.5 if alt is None else alt  # (leader_flight.takeoff_altitude's default for flying followers)
            if alt > 0 and not env.min_height_m <= alt <= env.max_height_m:
                yield "leader.flight.takeoff_altitude_m", f"is {alt:g} m, outside the envelope's heights" \
                                                          f" [{env.min_height_m:g}, {env.max_height_m:g}] m"
            if self.leader.policy == "semantic" and self.leader.power.peak_dbw is not None:
                yield "leader.power.peak_dbw", "per-slot caps are not supported by the hold-aware semantic policy" \
                                               " of flying followers (use average_dbw)"
        links = self.signing.follower_link_id
        if isinstance(links, tuple) and len(links) != self.swarm.followers:
            yield "signing.follower_link_id", f"has {len(links)} entries but swarm.followers = {self.swarm.followers}"
        b = self.leader.baselines
        if isinstance(b.sigma, tuple) and len(b.sigma) != self.swarm.followers:
            yield ("leader.baselines.sigma",
                   f"has {len(b.sigma)} entries but swarm.followers = {self.swarm.followers}")
        cells = self.run.slots * self.swarm.followers
        if cells > MAX_FOLLOWER_SLOTS:
            yield "run.slots", f"x swarm.followers = {cells} follower-slots, more than the {MAX_FOLLOWER_SLOTS} a run's" \
                               " per-slot tables hold (10 bytes each): split the run"
        if self.swarm.followers * self.channel.n_t > MAX_CSI_ENTRIES // 9:
            yield "channel.n_t", f"x swarm.followers = {self.swarm.followers * self.channel.n_t}: one slot's CSI (M x 9 x" \
                                 f" N_t numbers) would hold more than {MAX_CSI_ENTRIES} (72 MB a slot, on Zenoh too)"
        if self.leader.policy == "paper" and self.leader.paper.form == "dense" and self.swarm.followers > 200:
            yield "leader.paper.form", f"'dense' builds 9M x 9M matrices (O(M^4)); with M = {self.swarm.followers} use" \
                                       " 'reduced' (the same values, O(M)), or at most 200 followers"
        if self.run.clock == "realtime" and self.run.slot_ms < self.sim.realtime_tick_ms:
            yield "run.slot_ms", f"is {self.run.slot_ms:g} ms, shorter than the simulators' tick sim.realtime_tick_ms =" \
                                 f" {self.sim.realtime_tick_ms:g} ms: in real time no slot could be stepped on time"


#: Sweep axes are dotted scenario keys; these are the numeric ones a sweep may vary.
SWEEPABLE = (
    "swarm.followers", "swarm.a_scale", "swarm.a_spectral_radius", "swarm.b_scale", "swarm.plant_noise_var",
    "swarm.target_gain", "channel.n_t", "channel.noise_var", "channel.pilot_power_dbw",
    "leader.p_on", "leader.gamma", "leader.power.average_dbw", "leader.power.peak_dbw", "leader.power.queue_v",
    "leader.baselines.period", "leader.baselines.sigma", "run.slots", "leader.riccati.design_price",
    "leader.csi_lqr.input_weight",
)
#: Sweepable keys that take integers.
INTEGER_KEYS = frozenset({"swarm.followers", "channel.n_t", "leader.baselines.period", "run.slots"})


@dataclass(frozen=True)
class SweepConfig:
    """``[sweep]``: vary one scenario key over values, for several policies and seeds."""

    name: str = field(default="sweep", metadata=spec(
        "Name of the sweep (output folder and figure file names): letters, digits, '_' and '-', at most 64."))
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
        if not NAME.fullmatch(self.name):
            yield "name", f"{self.name!r} is not a name (letters, digits, '_' and '-', at most 64): folders and" \
                          " figures are named after it"
        if len(set(self.values)) != len(self.values):
            yield "values", "contains duplicates"
        if len(set(self.policies)) != len(self.policies):
            yield "policies", "contains duplicates"
        if self.parameter in INTEGER_KEYS:
            for i, v in enumerate(self.values):
                if v != int(v):
                    yield f"values[{i}]", f"{self.parameter} takes integers, got {v:g}"


@dataclass(frozen=True)
class SweepFile(Scenario):
    """A sweep file: a base scenario plus a ``[sweep]`` section."""

    sweep: SweepConfig = field(default_factory=SweepConfig, metadata=spec("[sweep]"))


@dataclass(frozen=True)
class SeriesConfig:
    """``[[tradeoff.series]]``: one front of a trade-off file: a policy over its own parameter, with fixed overrides."""

    label: str = field(metadata=spec("Name of the series (legend, CSV, claims); unique in the file."))
    policy: str = field(metadata=spec("Policy of every point of the series.", choices=POLICIES))
    parameter: str | None = field(default=None, metadata=spec(
        "Dotted scenario key varied along the front (unset: a single point).", choices=SWEEPABLE))
    values: tuple[float, ...] | None = field(default=None, metadata=spec("Values of the parameter."))
    overrides: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Fixed KEY=VALUE overrides of every point of the series, as with --set (e.g."
        " 'leader.semantic.trigger=\"always\"')."))
    reference: str | None = field(default=None, metadata=spec(
        "Label of the always-transmit series this front is checked against (the trade-off target)."))

    def _check(self):
        if (self.parameter is None) != (self.values is None):
            yield "values" if self.values is None else "parameter", "set both parameter and values, or neither"
        if self.values is not None:
            if len(set(self.values)) != len(self.values):
                yield "values", "contains duplicates"
            if self.parameter in INTEGER_KEYS:
                for i, v in enumerate(self.values):
                    if v != int(v):
                        yield f"values[{i}]", f"{self.parameter} takes integers, got {v:g}"
        for i, item in enumerate(self.overrides or ()):
            key = item.split("=", 1)[0].strip()
            if "=" not in item:
                yield f"overrides[{i}]", f"expected KEY=VALUE, got {item!r}"
            elif key == "leader.policy":
                yield f"overrides[{i}]", "the policy is the series' own key 'policy'"
            elif key == self.parameter:
                yield f"overrides[{i}]", f"{key} is the series' parameter"


@dataclass(frozen=True)
class TradeoffConfig:
    """``[tradeoff]``: transmission rate against average error, one front per series, seed-paired."""

    series: tuple[SeriesConfig, ...] = field(metadata=spec("The fronts ([[tradeoff.series]])."))
    name: str = field(default="tradeoff", metadata=spec(
        "Name of the trade-off sweep (output folder and figure file names): letters, digits, '_' and '-', at most"
        " 64."))
    seeds: int = field(default=5, metadata=spec("Number of seeds per point: run.seed, run.seed + 1, ...", ge=1,
                                                le=10_000))
    title: str = field(default="", metadata=spec("Figure title."))
    target_error_ratio: float = field(default=1.1, metadata=spec(
        "Target: a front within this factor of its reference's (always-transmit) error ...", gt=1.0, le=1e6))
    target_rate: float = field(default=0.3, metadata=spec(
        "... using at most this transmission rate (fraction of follower-slots).", gt=0.0, le=1.0))
    compare: str | None = field(default=None, metadata=spec(
        "Label of the series compared with every other point at equal transmission rate (seed-paired; a"
        " single-point series: with every other point as run)."))

    def _check(self):
        if not NAME.fullmatch(self.name):
            yield "name", f"{self.name!r} is not a name (letters, digits, '_' and '-', at most 64): folders and" \
                          " figures are named after it"
        labels = [s.label for s in self.series]
        seen = set()
        for i, label in enumerate(labels):
            if label in seen:
                yield f"series[{i}].label", f"duplicate label {label!r}"
            seen.add(label)
        for i, s in enumerate(self.series):
            if s.reference is not None and s.reference not in seen:
                yield f"series[{i}].reference", f"no series labelled {s.reference!r}"
            if s.reference == s.label:
                yield f"series[{i}].reference", "a series cannot be its own reference"
        if self.compare is not None and self.compare not in seen:
            yield "compare", f"no series labelled {self.compare!r}"


@dataclass(frozen=True)
class TradeoffFile(Scenario):
    """A trade-off file: a base scenario plus a ``[tradeoff]`` section."""

    tradeoff: TradeoffConfig = field(default=None, metadata=spec("[tradeoff]"))  # type: ignore[assignment]
