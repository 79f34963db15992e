"""The leader with vehicles that fly: keep-alives, the hold-aware semantic policy, formation targets, and
`swarm leader --connect` against `swarm sim` quadrotors (takeoff, moving target, OFFBOARD kept, landing)."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from groundstation.connections import parse_url
from groundstation.lab import engine
from groundstation.leader import split_frames
from groundstation.policies import Decision, Observation, make_policy
from groundstation.policies.context import policy_context
from groundstation.policies.semantic_hold import HoldSemanticPolicy, KeepAlive, horizon_slots
from mavwire.codec import Codec, Msg, mav
from net_helpers import ROOT, Proc, sim_ports, swarm, toml_table
from swarm_scenario.load import load_scenario, read_toml, scenario_from_table
from swarm_scenario.validate import ScenarioError
from swarm_sim.paper_model import initial_state, paper_setup

FORMATION = ROOT / "configs" / "px4" / "formation.toml"


def formation(*overrides: str):
    return load_scenario(FORMATION, list(overrides))


class Silent:
    """A policy that never transmits (to see what the keep-alive adds)."""

    name = "silent"

    def decide(self, obs: Observation) -> Decision:
        m = obs.x.shape[0]
        return Decision(np.zeros(m, dtype=bool), np.zeros((m, obs.hhat.shape[2])))


def _obs(t, m=2, n_t=9, x=None, rng=None):
    x = np.zeros((m, 9)) if x is None else x
    hhat = np.broadcast_to(np.eye(9, n_t), (m, 9, n_t)).copy() if rng is None else rng.normal(size=(m, 9, n_t))
    return Observation(t, x, np.zeros((m, 9)), hhat)


# -- pure core ----------------------------------------------------------------------------------------
def test_keepalive_bounds_silence_and_resends_the_held_setpoint():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 9))
    ka = KeepAlive(Silent(), n=5, hold=True, followers=2)
    sent = []
    for t in range(23):
        obs = _obs(t, x=x, rng=rng)
        d = ka.decide(obs)
        if d.delta.any():
            s = np.einsum("mij,mj->mi", obs.hhat, d.u)
            sent.append((t, d.delta.copy(), s))
    slots = [t for t, _, _ in sent]
    assert slots == [4, 9, 14, 19], slots  # never 5 silent slots in a row
    for _, delta, s in sent:  # the setpoint held since the start (hover where it is), on the wire again
        assert delta.all()
        np.testing.assert_allclose(s[:, :3], x[:, :3], atol=1e-9)
        np.testing.assert_allclose(s[:, 3:], 0.0, atol=1e-9)
    assert ka.keepalives == 8


def test_keepalive_for_followers_without_hold_sends_zero():
    ka = KeepAlive(Silent(), n=3, hold=False, followers=1)
    ds = [ka.decide(_obs(t, m=1)) for t in range(7)]
    assert [bool(d.delta[0]) for d in ds] == [False, False, True, False, False, True, False]
    assert all(not d.u.any() for d in ds)


def test_make_policy_adds_keepalive_for_flying_followers_only():
    sc = formation()
    pol = make_policy(policy_context(sc, paper_setup(sc).model))
    assert isinstance(pol, KeepAlive) and isinstance(pol.inner, HoldSemanticPolicy)
    assert pol.n == 10  # 0.5 s of 50 ms slots
    assert horizon_slots(pol.inner.ctx) == 40  # 2 s
    paper = load_scenario(ROOT / "configs" / "quickstart.toml")
    assert not isinstance(make_policy(policy_context(paper, paper_setup(paper).model)), KeepAlive)


def test_formation_targets_and_constant_velocity_target():
    sc = formation()
    x0, r0 = initial_state(sc.swarm, sc.sim.spacing_m)
    np.testing.assert_allclose(r0[:, :3], [[0, 0, -2.5], [0, 3, -2.5], [0, 6, -2.5]])
    np.testing.assert_allclose(r0[:, 3:6], [[1, 0, 0]] * 3)
    np.testing.assert_allclose(x0[:, :3], r0[:, :3])
    np.testing.assert_allclose(x0[:, 3:], 0.0)
    model = paper_setup(sc).model
    assert model.hold_input and model.target_dt == pytest.approx(0.05)
    r = r0
    for _ in range(20):
        r = model.target_step(r)
    np.testing.assert_allclose(r[:, 0], 1.0)  # 1 s at 1 m/s
    np.testing.assert_allclose(r[:, 3:6], r0[:, 3:6])
    np.testing.assert_allclose(model.g_matrix() @ r0[0], model.target_step(r0)[0])


def test_hold_semantic_stays_silent_when_the_held_setpoint_is_right():
    sc = formation("swarm.formation_velocity_mps=[0.0, 0.0, 0.0]")
    ps = paper_setup(sc)
    pol = HoldSemanticPolicy(policy_context(sc, ps.model))
    x = ps.x0.copy()
    d = pol.decide(Observation(0, x, ps.r0.copy(), np.broadcast_to(np.eye(9), (3, 9, 9)).copy()))
    assert not d.delta.any()  # hovering at a static target: nothing is worth P_on
    far = ps.r0.copy()
    far[:, 0] += 3.0  # the target jumps 3 m north: a new setpoint is worth it
    d = pol.decide(Observation(1, x, far, np.broadcast_to(np.eye(9), (3, 9, 9)).copy()))
    assert d.delta.all()
    np.testing.assert_allclose(d.u[:, 3:], 0.0, atol=1e-12)  # position mode: zero feed-forward (static target)
    assert np.all(d.u[:, 0] > x[:, 0] + 1.0)  # it sends the vehicles north


def test_flying_scenarios_are_checked():
    base = read_toml(FORMATION)
    for key, value, expect in [("channel", {"medium": "mimo", "n_t": 6}, "channel.n_t"),
                               ("leader", {"policy": "paper"}, "leader.policy"),
                               ("swarm", {"target_gain": 0.9}, "target_gain")]:
        table = json.loads(json.dumps(base))
        table[key].update(value)
        with pytest.raises(ScenarioError) as err:
            scenario_from_table(table, "formation.toml")
        assert expect in str(err.value)


def test_in_process_flight_semantic_tracks_and_beats_silence():
    """The nonlinear quadrotors of `swarm sim`, in process: semantic tracks the moving formation."""
    sc = formation("run.slots=300")
    semantic = engine.run(sc).summary
    idle = engine.run(dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, policy="idle"))).summary
    ideal = engine.run(formation("run.slots=300", 'swarm.estimator="ideal"')).summary
    assert semantic["status"] == ideal["status"] == "completed"
    # on an ideal estimator the policy's own tracking: measured 0.26 average error cost at 10 % transmissions
    assert ideal["average_error_cost"] < 1.0
    # with PX4's estimator error (the default) the leader sees it on top: measured 1.25 here; 0.77-1.75 over 20
    # seeds of the 400-slot formation (PX4 SITL: 1.2-2.4, docs/models.md); idle (hover keep-alives only): ~500
    assert semantic["average_error_cost"] < 3.0
    assert idle["average_error_cost"] > 100 * semantic["average_error_cost"]
    assert semantic["transmission_rate_mean"] < 0.3


def test_state_from_local_position_and_attitude_without_odometry():
    from groundstation.leader.core import LeaderCore

    sc = formation()
    ps = paper_setup(sc)
    core = LeaderCore(sc, ps.model, policy_context(sc, ps.model), ps.r0)
    vehicle = Codec(2, 1)
    msgs = Codec(0, 0).decode(vehicle.encode(Msg("LOCAL_POSITION_NED", {
        "time_boot_ms": 10, "x": 1.0, "y": 2.0, "z": -3.0, "vx": 0.5, "vy": -0.5, "vz": 0.1})))
    core.receive(msgs, 0.0)
    assert core.views[1].state is None  # no body rates yet
    msgs = Codec(0, 0).decode(vehicle.encode(Msg("ATTITUDE", {
        "time_boot_ms": 10, "roll": 0.1, "pitch": 0.0, "yaw": 0.0, "rollspeed": 0.01, "pitchspeed": 0.02,
        "yawspeed": 0.03})))
    routed = core.receive(msgs, 0.0)
    assert list(routed) == [1]  # system 2 is follower 2
    np.testing.assert_allclose(core.views[1].state, [1.0, 2.0, -3.0, 0.5, -0.5, 0.1, 0.01, 0.02, 0.03], rtol=1e-6)
    assert core.views[0].state is None


def test_odometry_velocity_is_read_in_its_child_frame():
    """PX4 main sends ODOMETRY's velocity in LOCAL_NED (measured, docs/px4-reference.md section 11); MAVLink's
    default child frame BODY_FRD has it in the body frame.  Yawed 90 degrees east, body forward is east."""
    from groundstation.leader.core import LeaderCore

    sc = formation()
    ps = paper_setup(sc)
    core = LeaderCore(sc, ps.model, policy_context(sc, ps.model), ps.r0)
    vehicle = Codec(2, 1)
    half = math.sqrt(0.5)
    for child, expect in [(mav.MAV_FRAME_LOCAL_NED, [1.0, 0.0, 0.2]), (mav.MAV_FRAME_BODY_FRD, [0.0, 1.0, 0.2])]:
        msgs = Codec(0, 0).decode(vehicle.encode(Msg("ODOMETRY", {
            "time_usec": 1, "frame_id": mav.MAV_FRAME_LOCAL_NED, "child_frame_id": child, "x": 1.0, "y": 2.0,
            "z": -3.0, "q": [half, 0.0, 0.0, half], "vx": 1.0, "vy": 0.0, "vz": 0.2, "rollspeed": 0.0,
            "pitchspeed": 0.0, "yawspeed": 0.0, "pose_covariance": [float("nan")] * 21,
            "velocity_covariance": [float("nan")] * 21, "reset_counter": 0, "estimator_type": 8, "quality": 100})))
        core.receive(msgs, 0.0)
        np.testing.assert_allclose(core.views[1].state[3:6], expect, atol=1e-6)


def test_split_frames_gives_one_frame_per_tlog_record():
    c = Codec(245, 190)
    frames = [c.encode(Msg("HEARTBEAT", {"type": 6, "autopilot": 8, "base_mode": 0, "custom_mode": 0,
                                         "system_status": 4, "mavlink_version": 3})) for _ in range(3)]
    assert split_frames(b"".join(frames)) == frames


def test_connection_urls():
    assert parse_url("udpin://0.0.0.0:14540").kind == "udpin"
    assert parse_url("udp://:14540").kind == "udpin"
    assert parse_url("udp://127.0.0.1:14580").kind == "udpout"
    assert parse_url("tcp://127.0.0.1:5760").stream
    assert parse_url("/dev/ttyUSB0:57600").kind == "serial"
    with pytest.raises(ScenarioError) as err:
        parse_url("udpin:nonsense")
    assert "udpin:nonsense" in str(err.value)


# -- real processes -----------------------------------------------------------------------------------
#: the simulated vehicles disarm 0.5 s after landing (COM_DISARM_LAND, set at boot), not PX4's 2 s: every flight
#: here ends with a landing whose disarm the leader waits for, and no test but the killed leader's (which keeps
#: PX4's 2 s) is about that delay
QUICK_DISARM = {"disarm_after_land_s": 0.5}


def _write(tmp_path, name, ports, **sections):
    table = read_toml(FORMATION)
    table["sim"].update(ports)
    table["sim"].update(QUICK_DISARM)
    for key, value in sections.items():
        table.setdefault(key, {}).update(value)
    path = tmp_path / name
    path.write_text(toml_table(table))
    return path


def _leader(tmp_path, scen, ports, out):
    """`swarm leader` with one --connect per vehicle, on the ports the 3 vehicles' API links send to."""
    urls = [f"--connect=udpin://127.0.0.1:{ports['api_remote_base'] + i}" for i in range(3)]
    return Proc(swarm("leader", str(scen), "--out", str(out), "--no-plots", *urls), tmp_path / "leader.log")


def _check_flight(out, slots):
    summary = json.loads((out / "summary.json").read_text())
    v = summary["vehicles"]
    assert summary["status"] == "completed" and summary["slots_completed"] == slots
    assert v["offboard_lost_slots"] == [0, 0, 0]  # never out of OFFBOARD during the slots
    for sysid, final in v["final"].items():
        assert final["landed_state"] == 1 and not final["armed"], (sysid, final)  # landed, disarmed
        assert 0.5 * slots * 0.05 < final["position"][0] < 1.5 * slots * 0.05 + 1.0  # went north with the target
        # targets are spaced like the homes, so in each vehicle's own frame (about its home) it stays at east 0:
        # a wrong home offset would show here as +-3 m; the vehicle reports its estimate, 0.21 m (std) off the
        # truth east, and wanders 0.3-0.4 m about its setpoint (PX4's estimator error, docs/models.md): 1.5 m
        assert abs(final["position"][1]) < 1.5, (sysid, final)
    # the sum of the three vehicles' squared errors, with PX4's estimator error (closed-loop scale, docs/models.md): in
    # process over seeds 1-30, 120 slots, 1.61 mean and 2.44 at most directly, 1.63 and 2.43 through the emulator's
    # channel (seed 0, the scenario's: 1.47 and 1.49; an ideal estimator: ~0.3). Through the emulator as processes,
    # 1.63-1.65 in 4 runs at load average 3-4; once 3.95 at load 9-10 on 2 cores (a full suite beside two mutation runs
    # and a sweep; 1 stale slot, 1 deadline miss), 2026-12-25. Traced (the same day, load 4-5, the emulator's flight):
    # the first slot's CSI came late, and the leader precoded every vehicle's setpoint on a made-up H = I, which
    # reached them metres off (cost 6.1, 7.1; the envelope clamped some); such a slot is now silent (1.67, 1.68 with
    # that stale first slot); and a setup of 1.7 s between the takeoff and the first slot without setpoints took the
    # vehicles out of OFFBOARD (offboard_lost_slots 10 each): the leader now streams the held setpoints through it
    assert summary["average_error_cost"] < 3.0
    assert summary["transmission_rate_mean"] < 0.6  # measured 0.155
    assert v["keepalives"] > 0
    for m in (1, 2, 3):
        assert (out / "tlogs" / f"follower-{m}.tlog").stat().st_size > 1000
    return summary


def _port_plans(n: int) -> list[dict]:
    """n [sim] port plans of 3 followers, all free now and 400 apart (a plan spans 301 ports): flights at the same
    time, each on its own ports (chosen before any simulator binds its own)."""
    plans: list[dict] = []
    while len(plans) < n:
        plan = sim_ports(3)
        if all(abs(plan["api_remote_base"] - p["api_remote_base"]) > 400 for p in plans):
            plans.append(plan)
    return plans


@pytest.fixture(scope="module")
def formation_flights(tmp_path_factory):
    """The formation flown twice at the same time, each flight on its own ports, its own simulators and leader:
    "one port each" (one `swarm sim` of 3 quadrotors, 160 slots, a --connect per vehicle) and "shared port" (three
    `swarm sim` processes whose API links all send to one port, as PX4 past instance 9 or a radio; 120 slots).
    {name: (leader's exit code, its output, its results folder)}, read once both flights are done; their processes
    are stopped then, before the tests (as silent_flights)."""
    procs, flights = [], {}
    one, shared_plan = _port_plans(2)
    try:
        tmp_path = tmp_path_factory.mktemp("one-port-each")
        scen = _write(tmp_path, "flight.toml", one, run={"slots": 160})
        procs.append(Proc(swarm("sim", str(scen), "--duration", "120"), tmp_path / "sim.log"))
        out = tmp_path / "out"
        procs.append(leader := _leader(tmp_path, scen, one, out))
        flights["one port each"] = (leader, out)

        tmp_path = tmp_path_factory.mktemp("shared-port")
        shared = shared_plan["api_remote_base"]
        scen = _write(tmp_path, "shared.toml", shared_plan, run={"slots": 120}, sim={"gcs_link": False})
        procs += [Proc(swarm("sim", str(scen), "--followers", str(m), "--duration", "120",
                             "--set", f"sim.api_remote_base={shared - (m - 1)}"), tmp_path / f"sim{m}.log")
                  for m in (1, 2, 3)]
        out = tmp_path / "out"
        procs.append(leader := Proc(swarm("leader", str(scen), "--out", str(out), "--no-plots",
                                          f"--connect=udpin://127.0.0.1:{shared}"), tmp_path / "leader.log"))
        flights["shared port"] = (leader, out)
        got = {}
        for name, (leader, out) in flights.items():
            leader.p.wait(timeout=150)
            got[name] = (leader.p.returncode, leader.output(), out)
    finally:
        for p in procs:
            p.stop()
    return got


def test_leader_flies_swarm_sim_quadrotors_one_port_each(formation_flights):
    code, text, out = formation_flights["one port each"]
    assert code == 0, text
    assert "3 vehicles at 2.5 m" in text and "exit action: land" in text
    _check_flight(out, 160)


def test_leader_demultiplexes_one_shared_port_by_system_id(formation_flights):
    """Three simulator processes whose API links all send to one port (as PX4 past instance 9, or a radio).  (Flown
    at the same time as the one-port-each flight: formation_flights.)"""
    code, text, out = formation_flights["shared port"]
    assert code == 0, text
    _check_flight(out, 120)


@pytest.fixture(scope="module")
def silent_flights(tmp_path_factory):
    """The two flights of the keep-alive test, flown at the same time (each its own `swarm sim` on its own ports,
    its own leader): {max_silence: (leader's exit code, its output, the summary's vehicles)}, read once both flights
    are done; their processes are stopped then, before the tests (not at the module's end: two idle simulators
    left running load the machine under the real-time flights after them)."""
    procs, flights = [], {}
    try:
        for max_silence, ports in zip((0.5, 0.0), _port_plans(2)):
            tmp_path = tmp_path_factory.mktemp(f"silent-{max_silence}")
            scen = _write(tmp_path, "static.toml", ports, run={"slots": 100},
                          swarm={"formation_velocity_mps": [0.0, 0.0, 0.0]},
                          leader={"flight": {"max_silence_s": max_silence, "takeoff_altitude_m": 2.5,
                                             "recover": False}})
            sim = Proc(swarm("sim", str(scen), "--duration", "120"), tmp_path / "sim.log")
            out = tmp_path / "out"
            leader = _leader(tmp_path, scen, ports, out)
            procs += [leader, sim]
            flights[max_silence] = (leader, out)
        got = {}
        for max_silence, (leader, out) in flights.items():
            leader.p.wait(timeout=150)
            summary = out / "summary.json"
            got[max_silence] = (leader.p.returncode, leader.output(),
                                json.loads(summary.read_text())["vehicles"] if summary.exists() else None)
    finally:
        for p in procs:
            p.stop()
    return got


@pytest.mark.parametrize("max_silence", [0.5, 0.0])
def test_keepalive_keeps_a_silent_policy_in_offboard(silent_flights, max_silence):
    """A static target: once there, semantic has nothing worth sending.  Without keep-alives (0) PX4's rule
    (COM_OF_LOSS_T = 1 s) takes the vehicles out of OFFBOARD; with them (0.5 s) it never does.  (Both flights
    fly at once: silent_flights.)"""
    code, text, v = silent_flights[max_silence]
    assert code == 0, text
    if max_silence:
        assert v["offboard_lost_slots"] == [0, 0, 0] and v["keepalives"] >= 3 * 9
    else:
        assert min(v["offboard_lost_slots"]) > 40 and v["keepalives"] == 0
        assert "is out of OFFBOARD" in text


def test_leader_through_the_channel_emulator_in_front_of_the_vehicles(tmp_path):
    """The port plan of docs/px4.md: vehicles on their ports, `swarm link` where they send, the leader behind it."""
    from swarm_sim.host import free_tcp_port

    vehicles, leader_side = sim_ports(3), sim_ports(3)
    v, lead = vehicles["api_remote_base"], leader_side["api_remote_base"]
    zport = free_tcp_port()
    mimo = {"medium": "mimo", "n_t": 12, "csi": "pilot", "noise_var": 1e-4, "pilot_power_dbw": 40.0}
    scen = _write(tmp_path, "mimo.toml", vehicles, run={"slots": 120}, channel=mimo)
    sim = Proc(swarm("sim", str(scen), "--duration", "150", "--set", "sim.gcs_link=false"), tmp_path / "sim.log")
    link = Proc(swarm("link", str(scen), "--set", f"link.follower_remote_base={v}",
                      "--set", f"link.follower_local_base={vehicles['api_local_base']}",
                      "--set", f"sim.api_remote_base={lead}", "--set", f"sim.api_local_base={leader_side['api_local_base']}",
                      "--set", f'zenoh.listen=["tcp/127.0.0.1:{zport}"]'), tmp_path / "link.log")
    out = tmp_path / "out"
    leader = Proc(swarm("leader", str(scen), "--out", str(out), "--no-plots", "--set", f"sim.api_remote_base={lead}",
                        "--set", f'zenoh.connect=["tcp/127.0.0.1:{zport}"]'), tmp_path / "leader.log")
    try:
        leader.p.wait(timeout=150)
        assert leader.p.returncode == 0, leader.output() + link.output()
        summary = _check_flight(out, 120)
        assert summary["vehicles"]["stale_slots"] < 10  # the emulator's CSI came in time
        link.p.wait(timeout=30)  # the leader's done ends the emulator
        text = link.output()
        assert link.p.returncode == 0, text
        for m in (1, 2, 3):  # every setpoint of the run crossed the emulator
            assert f"link {m}: " in text
    finally:
        leader.stop()
        link.stop()
        sim.stop()


def test_ctrl_c_mid_flight_lands_everyone_and_keeps_the_partial_result(tmp_path):
    import os
    import signal
    import time

    ports = sim_ports(3)
    # long enough never to end by itself before the Ctrl-C (60 s); interrupted after 60 slots (progress is
    # printed every slots / 20): the vehicles are flying in OFFBOARD by then, which is all this needs; slot t is
    # recorded when slot t + 1 is seen, so at least 59 are (50: less slack than the 150 of 200 before)
    scen = _write(tmp_path, "long.toml", ports, run={"slots": 1200})
    sim = Proc(swarm("sim", str(scen), "--duration", "120"), tmp_path / "sim.log")
    out = tmp_path / "out"
    leader = _leader(tmp_path, scen, ports, out)
    try:
        deadline = time.monotonic() + 60
        while "progress 60/1200" not in leader.output():
            assert time.monotonic() < deadline and leader.alive(), leader.output()
            time.sleep(0.2)
        os.kill(leader.pid, signal.SIGINT)
        leader.p.wait(timeout=90)
        text = leader.output()
        assert leader.p.returncode == 130, text
        assert "exit action: land" in text
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "interrupted" and 50 <= summary["slots_completed"] < 1200
        for final in summary["vehicles"]["final"].values():
            assert final["landed_state"] == 1 and not final["armed"]
    finally:
        leader.stop()
        sim.stop()


# -- faults: kill -9 of a vehicle, of the leader ------------------------------------------------------
class GcsWatch:
    """A pymavlink client on the GCS port (where every vehicle's GCS link sends, as to QGroundControl): the
    last heartbeat and local position of each system id, read by a thread, to see what the vehicles do."""

    def __init__(self, port: int):
        import threading

        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
        self.heartbeat: dict[int, tuple[float, int, bool]] = {}  # sysid -> (monotonic time, custom_mode, armed)
        self.z: dict[int, float] = {}
        #: each vehicle's local z on the ground before it flies (the mean of its first 20 samples): PX4's local
        #: frame is centred on its estimator's origin, not on the ground (swarm sim: 0.35 m below it by default)
        self.ground: dict[int, float] = {}
        self._first: dict[int, list[float]] = {}
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        import time

        from pymavlink import mavutil

        while not self._stop:
            msg = self.conn.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.2)
            if msg is None or msg.get_srcComponent() != 1:
                continue
            sysid = msg.get_srcSystem()
            if msg.get_type() == "HEARTBEAT":
                armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.heartbeat[sysid] = (time.monotonic(), msg.custom_mode, armed)
            else:
                self.z[sysid] = msg.z
                first = self._first.setdefault(sysid, [])
                if len(first) < 20:
                    first.append(msg.z)
                    if len(first) == 20:
                        self.ground[sysid] = sum(first) / 20

    def height(self, sysid: int) -> float:
        """Height above its ground (m, up positive), from the newest LOCAL_POSITION_NED."""
        return self.ground[sysid] - self.z[sysid]

    def mode(self, sysid: int):
        from mavwire import px4

        hb = self.heartbeat.get(sysid)
        return None if hb is None else (px4.decode_custom_mode(hb[1]), hb[2])

    def close(self):
        self._stop = True
        self.thread.join(timeout=2)
        self.conn.close()


def _wait_for(pred, timeout: float, what: str, *procs):
    import time

    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}\n" + "\n".join(p.output()[-3000:]
                                                                                           for p in procs)
        time.sleep(0.05)
    return time.monotonic()


def test_a_vehicle_killed_mid_flight_is_lost_in_3_s_others_fly_on_and_a_restart_is_taken_back(tmp_path):
    """kill -9 of one vehicle's simulator: the leader marks it lost within 3 heartbeat periods, keeps the
    other two in OFFBOARD on their targets, and when the simulator comes back takes it back (OFFBOARD, arm,
    climb) into the policy; at the end all three land."""
    import os
    import signal
    import time

    from mavwire import px4

    ports = sim_ports(3)
    # 600 slots (30 s): measured, vehicle 2 is taken back at slot ~300 and back in the formation (within 1.5 m of its
    # target) by slot ~420, at load 3-4
    scen = _write(tmp_path, "kill.toml", ports, run={"slots": 600})
    watch = GcsWatch(ports["gcs_remote_port"])

    def start_sim(m, tag=""):
        return Proc(swarm("sim", str(scen), "--followers", str(m), "--duration", "150"), tmp_path / f"sim{m}{tag}.log")

    sims = {m: start_sim(m) for m in (1, 2, 3)}
    out = tmp_path / "out"
    leader = _leader(tmp_path, scen, ports, out)
    procs = (leader, *sims.values())
    offboard = (px4.OFFBOARD, 0)
    try:
        _wait_for(lambda: "progress 60/600" in leader.output(), 90, "the run to start", *procs)
        os.kill(sims[2].pid, signal.SIGKILL)
        killed = time.monotonic()
        sims[2].p.wait(timeout=10)
        lost = _wait_for(lambda: "vehicle 2 lost" in leader.output(), 10, "vehicle 2 lost", *procs)
        assert lost - killed < 3.5, lost - killed  # 3 s after its last heartbeat, at most 3 s after the kill
        time.sleep(2.0)  # the others keep flying in OFFBOARD meanwhile (the GCS link shows it)
        for m in (1, 3):
            assert watch.mode(m) == (offboard, True), (m, watch.mode(m))
            assert time.monotonic() - watch.heartbeat[m][0] < 2.0
        sims[2] = start_sim(2, "-restarted")
        procs = (leader, *sims.values())
        _wait_for(lambda: "vehicle 2 taken back" in leader.output(), 60, "vehicle 2 taken back", *procs)
        assert watch.mode(2) == (offboard, True)
        assert watch.height(2) > 2.0  # flying again at the takeoff altitude
        leader.p.wait(timeout=120)
        text = leader.output()
        assert leader.p.returncode == 0, text
        assert "vehicle 2 heard again" in text and "taking vehicle 2 back" in text
        summary = json.loads((out / "summary.json").read_text())
        v = summary["vehicles"]
        assert summary["status"] == "completed" and summary["slots_completed"] == 600
        assert v["taken_back"] == 1
        assert v["offboard_lost_slots"][0] == 0 and v["offboard_lost_slots"][2] == 0  # the others never left it
        assert v["offboard_lost_slots"][1] > 0  # the restarted vehicle, until it was in OFFBOARD again
        for sysid, final in v["final"].items():
            assert final["landed_state"] == 1 and not final["armed"], (sysid, final)
        # vehicle 2 rejoined the formation: after the takeback it went north with the target, like the others
        # (measured: 35.00 m north, vehicle 1 35.03 m)
        assert abs(v["final"]["2"]["position"][0] - v["final"]["1"]["position"][0]) < 2.0, v["final"]
    finally:
        watch.close()
        leader.stop()
        for s in sims.values():
            s.stop()


def _rows(path) -> int:
    """Complete data rows of a CSV file (lines after the header that end with a newline)."""
    return path.read_bytes().count(b"\n") - 1


@pytest.fixture(scope="module")
def killed_leader_flight(tmp_path_factory):
    """One flight for two tests: the formation on `swarm sim` (one port each) under a leader that streams its rows
    in blocks of 20 slots (run.flush_slots; flush_s an hour, so only blocks are written), kill -9 of the leader
    mid-flight once its rows on disk have grown by 40 after the first 40, then the vehicles watched on the GCS link
    until they have failed safe and landed.  Returns what the two tests judge (times are time.monotonic()), its
    processes stopped."""
    import os
    import signal
    import time

    from mavwire import px4

    tmp_path = tmp_path_factory.mktemp("killleader")
    ports = sim_ports(3)
    # long enough never to end by itself before the kill (60 s); killed after ~80-100 slots
    scen = _write(tmp_path, "killleader.toml", ports, run={"slots": 1200, "flush_slots": 20, "flush_s": 3600.0},
                  sim={"disarm_after_land_s": 2.0})  # (PX4's COM_DISARM_LAND: the failsafe as PX4 does it)
    watch = GcsWatch(ports["gcs_remote_port"])
    sim = Proc(swarm("sim", str(scen), "--duration", "120"), tmp_path / "sim.log")
    out = tmp_path / "out"
    leader = _leader(tmp_path, scen, ports, out)
    posctl = px4.FlightMode.POSCTL.value
    rec = {"out": out, "watch": watch}

    def until(pred, timeout):
        """The time pred() first held, or None after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                return None
            time.sleep(0.05)
        return time.monotonic()

    try:
        # (D2 of docs/reliability.md: a flying `swarm leader` streams its rows as the run goes)
        first = _wait_for(lambda: (out / "status.json").exists() and _rows(out / "slots.csv") >= 41
                          and _rows(out / "slots.csv") - 1, 90, "the first rows on disk", leader, sim)
        first = _rows(out / "slots.csv") - 1
        rec["first"], rec["status"] = first, json.loads((out / "status.json").read_text())
        _wait_for(lambda: _rows(out / "slots.csv") - 1 >= first + 40, 30, "the rows to grow", leader, sim)
        rec["modes_before"] = {m: watch.mode(m) for m in (1, 2, 3)}
        os.kill(leader.pid, signal.SIGKILL)
        rec["killed"] = time.monotonic()
        leader.p.wait(timeout=10)
        rec["failsafe"] = until(lambda: all(watch.mode(m) == (posctl, True) for m in (1, 2, 3)), 10)
        rec["down"] = until(lambda: all(watch.mode(m) == ((px4.OFFBOARD, 0), False) for m in (1, 2, 3)), 30)
        rec["heights"] = {m: (watch.height(m) if m in watch.ground and m in watch.z else None, watch.z.get(m),
                              watch.ground.get(m)) for m in (1, 2, 3)}
        rec["sim_alive"] = sim.alive()
        rec["output"] = leader.output()[-3000:] + sim.output()[-3000:]
    finally:  # everything the tests judge is read: stopped now, not at the module's end
        watch.close()
        leader.stop()
        sim.stop()
    return rec


def test_when_the_leader_is_killed_the_vehicles_fail_safe_as_px4_does(killed_leader_flight):
    """kill -9 of the leader mid-flight: the offboard stream stops, and after COM_OF_LOSS_T (1 s) every
    vehicle leaves OFFBOARD for PX4's failsafe without RC (COM_OBL_RC_ACT 0: Position mode without sticks,
    which descends, lands and disarms, then shows OFFBOARD again; measured on PX4 SITL a70a5583,
    docs/px4-reference.md section 11), seen on the GCS link.  (The flight also checks, in the next test, the
    rows a killed leader leaves.)"""
    from mavwire import px4

    f = killed_leader_flight
    assert all(mode == ((px4.OFFBOARD, 0), True) for mode in f["modes_before"].values()), f["modes_before"]
    killed, fs, down = f["killed"], f["failsafe"], f["down"]
    assert fs is not None, "timed out waiting for POSCTL\n" + f["output"]
    assert fs - killed < 2.5, fs - killed  # 1 s without setpoints, plus up to one heartbeat (1 Hz)
    assert down is not None, "timed out waiting for landed and disarmed\n" + f["output"]
    assert down - killed > 4.0, down - killed  # it descended (2.5 m at 0.7 m/s) before it disarmed
    for m, (h, z, ground) in f["heights"].items():
        assert h is not None and h < 0.3, (m, z, ground)  # on the ground
    assert f["sim_alive"]


def test_a_flying_leader_streams_its_rows_and_a_killed_one_keeps_them(killed_leader_flight):
    """(From tests/test_durable_results.py, D2 and D4 of docs/reliability.md, on the flight above.)  A flying `swarm
    leader` streams its rows in blocks as the run goes, and a killed one leaves every complete block on disk:
    `swarm report`'s reader says it died and rebuilds the summary from them."""
    from groundstation.record.report import inspect

    f = killed_leader_flight
    out, first, status = f["out"], f["first"], f["status"]
    assert status["engine"] == "vehicles" and status["status"] == "running"
    n = _rows(out / "slots.csv") - 1
    assert n >= first + 40 and n % 20 == 0 and _rows(out / "delta.csv") == n
    st = inspect(out)
    assert st.state == "died" and st.slots == n and st.summary["slots_completed"] == n


def test_when_the_channel_emulator_is_killed_vehicles_fail_safe_and_a_restarted_one_lets_the_run_go_on(tmp_path):
    """kill -9 of `swarm link` between the leader and the vehicles: no setpoints reach them, so they fall to
    their failsafe (Hold); the leader hears nothing either and reports every vehicle lost and the CSI gone, but
    keeps the run (leader.flight.all_lost_timeout_s).  The same `swarm link` started again joins the running
    run at the current slot (the leader announces its start every second), the leader takes the three vehicles
    back, and the run completes; everyone lands."""
    import os
    import signal
    import time

    from mavwire import px4
    from swarm_sim.host import free_tcp_port

    vehicles, leader_side = sim_ports(3), sim_ports(3)
    v, lead = vehicles["api_remote_base"], leader_side["api_remote_base"]
    zport = free_tcp_port()
    mimo = {"medium": "mimo", "n_t": 12, "csi": "pilot", "noise_var": 1e-4, "pilot_power_dbw": 40.0}
    # PX4 without RC lands after an offboard loss (COM_OBL_RC_ACT 0); to be taken back in the air the vehicles
    # are told to hold instead, as one would configure PX4 for this (COM_OBL_RC_ACT 5: Hold)
    # at half the formation's speed: the setpoints are absolute positions, and through a channel with pilot CSI
    # the received setpoint's error grows with their size (|u|); at 1 m/s, 40 m north, the 2 m off-target fault
    # fired in 2 runs of 3 with the PX4-like estimator error, which is not what this test is about
    # 600 slots (30 s): measured at load 3-4, the three takebacks came at slot ~267 and the CSI again at ~279 (killed
    # at 135), so half the run is left for them
    scen = _write(tmp_path, "mimo.toml", vehicles, run={"slots": 600}, channel=mimo,
                  sim={"px4": {"COM_OBL_RC_ACT": 5}}, swarm={"formation_velocity_mps": [0.5, 0.0, 0.0]})
    watch = GcsWatch(vehicles["gcs_remote_port"])
    sim = Proc(swarm("sim", str(scen), "--duration", "170"), tmp_path / "sim.log")

    def start_link(tag=""):
        return Proc(swarm("link", str(scen), "--set", f"link.follower_remote_base={v}",
                          "--set", f"link.follower_local_base={vehicles['api_local_base']}",
                          "--set", f"sim.api_remote_base={lead}",
                          "--set", f"sim.api_local_base={leader_side['api_local_base']}",
                          "--set", f'zenoh.listen=["tcp/127.0.0.1:{zport}"]'), tmp_path / f"link{tag}.log")

    link = start_link()
    out = tmp_path / "out"
    leader = Proc(swarm("leader", str(scen), "--out", str(out), "--no-plots", "--set", f"sim.api_remote_base={lead}",
                        "--set", f'zenoh.connect=["tcp/127.0.0.1:{zport}"]'), tmp_path / "leader.log")
    hold, offboard = px4.FlightMode.HOLD.value, ((px4.OFFBOARD, 0), True)
    try:
        _wait_for(lambda: "progress 120/600" in leader.output(), 90, "the run to start", leader, link, sim)
        assert all(watch.mode(m) == offboard for m in (1, 2, 3))
        os.kill(link.pid, signal.SIGKILL)
        killed = time.monotonic()
        link.p.wait(timeout=10)
        held = _wait_for(lambda: all(watch.mode(m) == (hold, True) for m in (1, 2, 3)), 10, "Hold", leader, sim)
        assert held - killed < 2.5, held - killed  # COM_OF_LOSS_T 1 s, plus up to one heartbeat
        _wait_for(lambda: all(f"vehicle {m} lost" in leader.output() for m in (1, 2, 3)), 10, "lost", leader)
        assert "no CSI from the channel emulator since slot" in leader.output()
        assert leader.alive()
        link = start_link("-restarted")
        before = len(leader.output())  # (a CSI that came a slot late before the kill says "again" too)
        _wait_for(lambda: leader.output().count("taken back") == 3, 60, "three takebacks", leader, link, sim)
        # the Zenoh session comes back after the UDP path (the leader's peer retries its connect endpoint
        # with back-off); until then the new emulator passes setpoints through as before a run's start
        _wait_for(lambda: "CSI from the channel emulator again" in leader.output()[before:], 30, "CSI",
                  leader, link)
        assert "joining a running run at slot" in link.output()
        assert all(watch.mode(m) == offboard for m in (1, 2, 3))
        leader.p.wait(timeout=120)
        text = leader.output()
        assert leader.p.returncode == 0, text + link.output()
        summary = json.loads((out / "summary.json").read_text())
        vs = summary["vehicles"]
        assert summary["status"] == "completed" and summary["slots_completed"] == 600
        assert vs["taken_back"] == 3 and min(vs["offboard_lost_slots"]) > 0
        for sysid, final in vs["final"].items():
            assert final["landed_state"] == 1 and not final["armed"], (sysid, final)
        link.p.wait(timeout=30)  # the leader's done ends the restarted emulator too
        assert link.p.returncode == 0, link.output()
    finally:
        watch.close()
        leader.stop()
        link.stop()
        sim.stop()


# -- issue 11: what real PX4 showed, checked on swarm sim (fast) ----------------------------------------
def test_the_leader_sends_a_gcs_heartbeat_once_a_second_from_the_start(tmp_path):
    """PX4 flags its GCS link lost without a HEARTBEAT of type GCS (and with NAV_DLL_ACT = 2 will not arm): the
    leader sends one on every link from the moment it opens, before any vehicle is heard."""
    import socket
    import time

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    port = sock.getsockname()[1]
    scen = _write(tmp_path, "hb.toml", sim_ports(3), leader={"connection": {"discovery_timeout_s": 4.0}})
    leader = Proc(swarm("leader", str(scen), "--no-plots", f"--connect=udpout://127.0.0.1:{port}"),
                  tmp_path / "leader.log")
    beats, decoder, start = [], Codec(0, 0), time.monotonic()
    try:
        while leader.alive() and time.monotonic() - start < 30:  # (it gives up after discovery_timeout_s)
            try:
                data = sock.recv(65535)
            except socket.timeout:
                continue
            for m in decoder.decode(data):
                if m.get_type() == "HEARTBEAT":
                    beats.append((time.monotonic() - start, m))
        leader.p.wait(timeout=20)
        text = leader.output()
    finally:
        leader.stop()
        sock.close()
    assert len(beats) >= 4, (beats, text)  # from its start (~2 s of imports) to the 4 s discovery timeout
    for _, m in beats:
        assert (m.type, m.autopilot, m.get_srcSystem()) == (mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 245)
    gaps = np.diff([t for t, _ in beats])
    assert np.all((gaps > 0.8) & (gaps < 1.5)), gaps
    assert leader.p.returncode == 3 and "no heartbeat from follower(s)" in text


def test_a_mimo_scenario_without_an_emulator_is_refused_before_anything_arms(tmp_path):
    ports = sim_ports(3)
    scen = _write(tmp_path, "mimo.toml", ports, channel={"medium": "mimo", "n_t": 12},
                  leader={"connection": {"discovery_timeout_s": 3.0}})
    sim = Proc(swarm("sim", str(scen), "--duration", "60"), tmp_path / "sim.log")
    leader = _leader(tmp_path, scen, ports, tmp_path / "out")
    try:
        leader.p.wait(timeout=60)
        text = leader.output()
        assert leader.p.returncode == 3, text
        assert "no channel emulator (swarm link) is on the Zenoh fabric" in text
        assert "armed in OFFBOARD" not in text
    finally:
        leader.stop()
        sim.stop()


def test_through_the_emulator_with_the_papers_noise_the_envelope_keeps_every_vehicle_above_its_floor(tmp_path):
    """The paper's channel (noise_var = 1, pilot CSI at 10 dBW) delivers setpoints metres off: without the envelope
    PX4 got velocities up to 116 m/s and positions 63 m below ground. The emulator's receiving half clamps each one into the vehicle's envelope, counted; the
    vehicles (seen on their GCS links) never go below the floor."""
    import math
    import time

    from swarm_sim.host import free_tcp_port

    vehicles, leader_side = sim_ports(3), sim_ports(3)
    zport = free_tcp_port()
    noisy = {"medium": "mimo", "n_t": 12}  # as docs/px4.md printed it: the rest the defaults (noise 1, pilot 10 dBW)
    scen = _write(tmp_path, "noisy.toml", vehicles, run={"slots": 200}, channel=noisy)
    watch = GcsWatch(vehicles["gcs_remote_port"])
    sim = Proc(swarm("sim", str(scen), "--duration", "150"), tmp_path / "sim.log")
    link = Proc(swarm("link", str(scen), "--set", f"link.follower_remote_base={vehicles['api_remote_base']}",
                      "--set", f"link.follower_local_base={vehicles['api_local_base']}",
                      "--set", f"sim.api_remote_base={leader_side['api_remote_base']}",
                      "--set", f"sim.api_local_base={leader_side['api_local_base']}",
                      "--set", f'zenoh.listen=["tcp/127.0.0.1:{zport}"]'), tmp_path / "link.log")
    out = tmp_path / "out"
    leader = Proc(swarm("leader", str(scen), "--out", str(out), "--no-plots",
                        "--set", f"sim.api_remote_base={leader_side['api_remote_base']}",
                        "--set", f'zenoh.connect=["tcp/127.0.0.1:{zport}"]'), tmp_path / "leader.log")
    lowest = {m: math.inf for m in (1, 2, 3)}
    try:
        started = False
        while leader.alive():
            started = started or "progress 10/200" in leader.output()
            if started and "exit action" not in leader.output():
                for m in (1, 2, 3):
                    if m in watch.ground:
                        lowest[m] = min(lowest[m], watch.height(m))
            time.sleep(0.02)
        text = leader.output()
        assert leader.p.returncode in (0, 4), text  # (4: off target, the channel is that bad)
        link.p.wait(timeout=30)
        report = link.output()
        for m in (1, 2, 3):
            line = next(line for line in report.splitlines() if line.startswith(f"link {m}: "))
            assert "clamped: min_height" in line or "clamped: speed" in line, line
        print(report)
        for m, h in lowest.items():  # the floor is 1 m above the ground: never below it by more than 0.3 m
            assert 0.7 < h < 10, (m, h, lowest)
    finally:
        watch.close()
        leader.stop()
        link.stop()
        sim.stop()
