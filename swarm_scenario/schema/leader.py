"""``[leader]``: the policy and its settings, the power budget, the connection to the vehicles, flight, and the
safety envelope (``[envelope]``)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..validate import spec
from .units import LEADER_POLICIES, USER_POLICY, BIG, SMALL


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
class UserPolicyConfig:
    """``[leader.user]``: a policy of one's own, run when ``leader.policy = "user"`` (docs/api.md, "Policies of
    your own"): a class built with the run's ``PolicyContext`` that has ``decide(Observation) -> Decision``.
    It is imported and checked when the scenario is loaded, before anything runs."""

    object: str | None = field(default=None, metadata=spec(
        "The policy class as 'module:Class' (e.g. 'event_trigger:EventTrigger'; a dotted module and a dotted"
        " attribute path are fine)."))
    path: str | None = field(default=None, metadata=spec(
        "A folder searched first for the module, relative to the scenario file (unset: the module must be"
        " importable as it is)."))

    def _check(self):
        if self.object is not None:
            module, sep, attr = self.object.partition(":")
            if not sep or not module.strip() or not attr.strip() or ":" in attr:
                yield "object", f"{self.object!r} is not 'module:Class'"


@dataclass(frozen=True)
class LeaderConfig:
    """``[leader]``: which policy decides delta_m(t) and u_m(t), and its parameters."""

    policy: str = field(default="semantic", metadata=spec(
        "Policy the leader runs ('user': the class leader.user.object names).", choices=LEADER_POLICIES))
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
    user: UserPolicyConfig = field(default_factory=UserPolicyConfig, metadata=spec("[leader.user]"))

    def _check(self):
        if self.policy == USER_POLICY and self.user.object is None:
            yield "user.object", "required with leader.policy = 'user': the policy class, as 'module:Class'"
