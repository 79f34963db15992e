"""The leader against real PX4 SITL (PX4-Autopilot main, SIH quadrotor: ../shared/px4-sitl), judged from PX4's
own ULog: its ground truth (vehicle_global_position_groundtruth), its flags (failsafe_flags.gcs_connection_lost)
and its states (vehicle_status, vehicle_land_detected), not from what our software says of itself.

One flight per scenario kind (each costs 40-90 s of real time): the formation direct and through the channel
emulator (60 s each, each set against the same scenario on `swarm sim`), arming with NAV_DLL_ACT = 2 at
homes far from sim.home_* (and the refusal of a formation anchored there), and the leader killed mid-flight.
Every instance comes from tests/px4_sitl.py's machine-wide pool and is stopped by PID.  Where PX4 SITL is not
built, these tests are skipped, naming the folder looked in (docs/px4.md says how to build it).
"""
from __future__ import annotations

import csv
import json
import os
import signal
import time

import numpy as np
import pytest

import px4_sitl
from net_helpers import ROOT, Proc, sim_ports, swarm, toml_table
from px4_sitl import px4_factory  # noqa: F401  (the fixture)
from swarm_scenario.load import read_toml

pytestmark = pytest.mark.skipif(px4_sitl.available() is not None, reason=str(px4_sitl.available()))

FORMATION = ROOT / "configs" / "px4" / "formation.toml"
FORMATION_MIMO = ROOT / "configs" / "px4" / "formation_mimo.toml"
#: the frames are right when every vehicle flies within this of the height above ground the leader commanded,
#: on average over the slots (issue 11); the bug this catches flew them 0.8-2.5 m low, or 388 m up
HEIGHT_TOLERANCE_M = 0.3
ARM = 400  # MAV_CMD_COMPONENT_ARM_DISARM


def _scenario(tmp_path, base, name, **sections):
    table = read_toml(base)
    for key, value in sections.items():
        table.setdefault(key, {}).update(value)
    path = tmp_path / name
    path.write_text(toml_table(table))
    return path


def _leader(scen, out, sw, log, *extra):
    urls = [f"--connect={u}" for u in sw.connect_urls()]
    return Proc(swarm("leader", str(scen), "--out", str(out), "--no-plots", *urls,
                      "--set", f"leader.connection.sysids={sw.sysids}", *extra), log)


def _rows(out) -> dict[int, list[dict]]:
    rows: dict[int, list[dict]] = {}
    with open(out / "vehicles.csv") as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["sysid"]), []).append(r)
    return rows


def judge(out, sw, floor_m: float, tolerance_m: float = HEIGHT_TOLERANCE_M) -> dict:
    """Check one flight of ``sw`` from PX4's ULogs and the leader's per-slot record; returns what was measured.

    Per vehicle, over the run's slots (found in the ULog by the PX4 clock of each slot's state, ODOMETRY
    time_usec): the ground-truth height above the vehicle's ground against the height of the setpoint PX4 held
    then (its ULog's trajectory_setpoint, what it was told: through the emulator, what the channel delivered),
    above the ground the leader estimated for it, on average within ``tolerance_m``; never below ``floor_m`` (the
    envelope's floor); no GCS-link-lost flag from arming on; landed and disarmed at the end."""
    summary = json.loads((out / "summary.json").read_text())
    rows = _rows(out)
    measured = {}
    for j, sysid in enumerate(sw.sysids):
        tr = px4_sitl.read_truth(sw.ulogs(j)[-1], sw.home[2])
        mine = [r for r in rows[sysid] if r["px4_time_usec"] and r["ground_local_z_m"]]
        assert len(mine) > 0.9 * len(rows[sysid]), (sysid, len(mine), len(rows[sysid]))
        ts = np.array([(int(r["px4_time_usec"]) - tr.t0_us) / 1e6 for r in mine])
        ground = np.array([float(r["ground_local_z_m"]) for r in mine])
        held = tr.setpoint_z[np.clip(np.searchsorted(tr.setpoint_t, ts, side="right") - 1, 0, None)]
        told = ground - held  # the height above its ground PX4 was told to fly at
        meant = np.array([float(r["commanded_height_m"]) if r["commanded_height_m"] else np.nan for r in mine])
        agl = np.interp(ts, tr.t, tr.agl)
        during = (tr.t >= ts[0]) & (tr.t <= ts[-1])
        armed_at = tr.command_times(ARM)
        assert armed_at.size, f"vehicle {sysid} was never told to arm"
        gcs_lost = tr.gcs_lost[tr.gcs_lost_t >= armed_at[0]]
        pv = summary["vehicles"]["per_vehicle"][str(sysid)]
        m = measured[sysid] = {
            "height_error_m": float(np.mean(np.abs(agl - told))),
            "error_vs_leader_meant_m": float(np.nanmean(np.abs(agl - meant))),
            "height_mean_m": float(np.mean(agl)), "told_mean_m": float(np.mean(told)),
            "height_min_m": float(tr.agl[during].min()),
            "gcs_link_lost": bool(gcs_lost.any()),
            "landed_at_end": bool(tr.landed[-1]), "armed_at_end": bool(tr.armed[-1]),
            "transmissions": pv["transmissions"], "clamps": pv["clamps"],
        }
        print(f"vehicle {sysid}: {json.dumps(m)}")
        assert m["height_error_m"] <= tolerance_m, (sysid, m)
        assert m["height_min_m"] >= floor_m, (sysid, m)
        assert not m["gcs_link_lost"], (sysid, m)
        assert m["landed_at_end"] and not m["armed_at_end"], (sysid, m)
        final = summary["vehicles"]["final"][str(sysid)]
        assert final["on_ground"] and not final["armed"] and final["landed_in"] == "LAND", final
    assert summary["vehicles"]["faults"] == [], summary["vehicles"]["faults"]
    return measured


def _wait(proc, timeout, *others):
    try:
        proc.p.wait(timeout=timeout)
    except Exception:
        raise AssertionError("timed out\n" + proc.output()[-3000:] + "".join(o.output()[-2000:] for o in others))


#: the judged flights' length: three times the documented 20 s (the run-to-run spread of the cost shrinks with it)
JUDGED_SLOTS = 1200
#: what `swarm sim` predicts those flights cost: 20 in-process seeds of each scenario at JUDGED_SLOTS
#: (bench/formation_reference.py; tests/test_formation_reference.py keeps it equal to the code)
REFERENCE = ROOT / "docs" / "data" / "px4_formation_reference.json"


#: how far one flight's cost may be from the in-process mean: issue 11 asks 1.5x of the average cost, which the
#: means meet (PX4 / swarm sim 0.95, docs/models.md); one 60 s flight spreads too much for 1.5x in every run (seen
#: 0.68-1.50 of the mean over 8 flights of 40-60 s, std of the log about 0.2), so one flight is held to 2x
FLIGHT_FACTOR = 2.0


def _near_swarm_sim(what: str, kind: str, out) -> None:
    """The flight's average error cost against the same scenario on `swarm sim`, the mean of 20 in-process seeds
    (docs/models.md, "Validated on the formation": one flight against one seed would not do, both vary too much):
    within FLIGHT_FACTOR."""
    ref = json.loads(REFERENCE.read_text())
    assert ref["slots"] == JUDGED_SLOTS, (ref["slots"], JUDGED_SLOTS)
    sim = ref["scenarios"][kind]
    px4_cost = json.loads((out / "summary.json").read_text())["average_error_cost"]
    print(f"{what}: average error cost PX4 {px4_cost:.3f}; swarm sim over {len(sim['costs'])} seeds "
          f"{sim['min']:.3f}-{sim['max']:.3f} (mean {sim['mean']:.3f}, PX4 / sim {px4_cost / sim['mean']:.2f})")
    assert sim["mean"] / FLIGHT_FACTOR <= px4_cost <= FLIGHT_FACTOR * sim["mean"], (what, px4_cost, sim["mean"])


def test_formation_direct_on_real_px4_flies_the_commanded_heights_and_costs_near_swarm_sim(tmp_path,
                                                                                                   px4_factory):
    """The documented formation (configs/px4/formation.toml) on 3 PX4 SITL instances: PX4 flies every vehicle at
    the commanded height above its own ground (its local frame's origin and home are not the ground), never below
    the envelope's floor, keeps its GCS link (the leader's heartbeat), lands and disarms.  And its error cost is
    near the same scenario's on `swarm sim`: the mean of 20 seeds in process (REFERENCE; the plant flies and
    measures as `swarm sim` under a leader does: PX4's estimator error scaled to PX4's closed loop, heights from
    the rangefinder).  Issue 11 asks 1.5x of the average cost, and the averages meet it (PX4 1.74 over 7 flights
    of 20 s, `swarm sim` 1.83 over 4: 0.95; docs/models.md, "Validated on the formation").  One flight is a
    sample of a broad distribution: PX4's 40-60 s flights cost 0.68-1.50 of the in-process mean (8 flights, std
    of the log about 0.2; 40 s against 8 seeds failed 1.5x once at 1.502, and 60 s came out at 0.68 once), so a
    1.5x check of one flight would fail about one run in twenty; it is held to FLIGHT_FACTOR (2x).  The bug this
    catches: no estimator error (0.23-0.29 against a mean of 1.80), far outside; the fitted error without its
    closed-loop scale and the rangefinder (1.08) it does not catch (tests/test_estimator_error.py pins the
    scale, tests/test_formation_reference.py the reference)."""
    sw = px4_factory(3)
    sc = read_toml(FORMATION)
    scen = _scenario(tmp_path, FORMATION, "formation.toml", run={"slots": JUDGED_SLOTS})
    leader = _leader(scen, tmp_path / "out", sw, tmp_path / "leader.log")
    try:
        _wait(leader, 200)
        assert leader.p.returncode == 0, leader.output()
        text = leader.output()
        assert "frame origin from GPS_GLOBAL_ORIGIN" in text
        measured = judge(tmp_path / "out", sw, floor_m=sc.get("envelope", {}).get("min_height_m", 1.0))
    finally:
        leader.stop()
    sw.stop()  # (the in-process runs below need no PX4: free the cores)
    print(f"direct: {measured}")
    _near_swarm_sim("direct", "direct", tmp_path / "out")


def test_formation_through_the_channel_emulator_on_real_px4(tmp_path, px4_factory):
    """configs/px4/formation_mimo.toml as docs/px4.md runs it (flown 60 s): `swarm link` where the PX4 instances
    send, the leader behind it; judged as the direct flight (heights, floor, GCS link, landing, and the error cost
    within FLIGHT_FACTOR of the mean of 20 seeds of the same scenario in process, whose radio is the emulator's),
    and the emulator says what it delivered."""
    from swarm_sim.host import free_tcp_port

    sw = px4_factory(3)
    lead = sim_ports(3)
    zport = free_tcp_port()
    k0 = sw.instances[0]
    common = ["--set", f"leader.connection.sysids={sw.sysids}", "--set", f"sim.api_remote_base={lead['api_remote_base']}",
              "--set", f"sim.api_local_base={lead['api_local_base']}", "--set", f"run.slots={JUDGED_SLOTS}"]
    link = Proc(swarm("link", str(FORMATION_MIMO), "--set", f"link.follower_remote_base={14540 + k0}",
                      "--set", f"link.follower_local_base={14580 + k0}",
                      "--set", f'zenoh.listen=["tcp/127.0.0.1:{zport}"]', *common), tmp_path / "link.log")
    out = tmp_path / "out"
    leader = Proc(swarm("leader", str(FORMATION_MIMO), "--out", str(out), "--no-plots",
                        "--set", f'zenoh.connect=["tcp/127.0.0.1:{zport}"]', *common), tmp_path / "leader.log")
    try:
        _wait(leader, 200, link)
        assert leader.p.returncode == 0, leader.output() + link.output()
        print(f"through the emulator: {judge(out, sw, floor_m=1.0)}")
        summary = json.loads((out / "summary.json").read_text())
        assert summary["vehicles"]["stale_slots"] < 20, summary["vehicles"]["stale_slots"]
        link.p.wait(timeout=30)
        assert link.p.returncode == 0, link.output()
        for m in (1, 2, 3):
            assert f"link {m}: " in link.output()
    finally:
        leader.stop()
        link.stop()
    sw.stop()
    _near_swarm_sim("through the emulator", "emulator", out)


def test_nav_dll_act_2_and_homes_far_from_the_scenario(tmp_path, px4_factory):
    """PX4 with NAV_DLL_ACT = 2 (RTL on data-link loss: it refuses to arm without a GCS heartbeat) at homes
    1.1 km north-east of sim.home_* and at 0 m AMSL (PX4's Gazebo world origin) instead of 488 m.

    Anchored at sim.home_* (leader.flight.anchor = "scenario") the formation's first targets are 1.1 km away:
    the leader refuses in preflight, naming the distance, and nothing is armed.  Anchored at the first vehicle
    (the default) it arms (the GCS heartbeat satisfies NAV_DLL_ACT), flies at the commanded heights above the
    ground at 0 m and lands.  SIH's rangefinder reads 0 at that altitude, so the heights rest on the ground
    measured before takeoff and PX4's own height estimate, which wanders by up to ~1 m in flight (measured:
    std 0.45 m against the ground truth): hence the wider tolerance here."""
    sw = px4_factory(3, home=(47.4077, 8.5556, 0.0), params={"NAV_DLL_ACT": 2})
    refused = _leader(FORMATION, tmp_path / "refused", sw, tmp_path / "refused.log",
                      "--set", 'leader.flight.anchor="scenario"')
    _wait(refused, 120)
    text = refused.output()
    assert refused.p.returncode == 3, text
    assert "preflight failed" in text and "from its home" in text and "outside the envelope" in text, text
    assert "armed in OFFBOARD" not in text
    leader = _leader(FORMATION, tmp_path / "out", sw, tmp_path / "leader.log", "--set", "run.slots=160")
    try:
        _wait(leader, 200)
        assert leader.p.returncode == 0, leader.output()
        assert "No connection to the GCS" not in leader.output()[leader.output().find("armed in OFFBOARD"):]
        judge(tmp_path / "out", sw, floor_m=1.0, tolerance_m=0.75)
    finally:
        leader.stop()
    for j in range(sw.n):  # the refused attempt armed nothing: every arming of the run came after it
        tr = px4_sitl.read_truth(sw.ulogs(j)[-1], sw.home[2])
        assert tr.command_times(ARM).size >= 1


def test_leader_killed_mid_flight_px4_fails_safe_and_the_results_say_so(tmp_path, px4_factory):
    """kill -9 of the leader in flight: the offboard stream stops, PX4 leaves OFFBOARD after COM_OF_LOSS_T
    (1 s) for its offboard-loss failsafe, which with no RC (SITL has none) is Position mode without sticks: the
    vehicle descends to the ground and disarms (measured: POSCTL 1.3 s after the kill, on the ground and
    disarmed about 8 s later; it does not hold); the leader's results folder keeps the rows it had written and
    `swarm report` says the leader died and rebuilds the summary."""
    from pymavlink import mavutil

    from mavwire import px4

    sw = px4_factory(3)
    out = tmp_path / "out"
    # killed after 60 slots (3 s in OFFBOARD at the takeoff height; progress is printed every slots / 20) of a run
    # too long to end by itself first
    leader = _leader(FORMATION, out, sw, tmp_path / "leader.log", "--set", "run.slots=1200",
                     "--set", "run.flush_slots=20")
    try:
        deadline = time.monotonic() + 120
        while "progress 60/1200" not in leader.output():
            assert time.monotonic() < deadline and leader.alive(), leader.output()
            time.sleep(0.2)
        os.kill(leader.pid, signal.SIGKILL)
        leader.p.wait(timeout=10)
        killed = time.monotonic()
        # the API links are free again: watch each vehicle's heartbeat where it sends
        watch = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{sw.api_port(j)}", source_system=250)
                 for j in range(sw.n)]
        seen: dict[int, list[tuple[float, tuple[int, int], bool]]] = {j: [] for j in range(sw.n)}
        while time.monotonic() - killed < 60:
            for j, c in enumerate(watch):
                msg = c.recv_match(type="HEARTBEAT", blocking=False)
                if msg is not None and msg.get_srcComponent() == 1:
                    armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    seen[j].append((time.monotonic() - killed, px4.decode_custom_mode(msg.custom_mode), armed))
            if all(s and not s[-1][2] for s in seen.values()):
                break
            time.sleep(0.02)
        for c in watch:
            c.close()
        for j in range(sw.n):
            left = [t for t, mode, armed in seen[j] if mode[0] != px4.OFFBOARD and armed]
            assert left and left[0] < 2.5, (j, seen[j][:5])  # COM_OF_LOSS_T 1 s, plus up to a heartbeat
            assert seen[j][-1][2] is False, (j, seen[j][-5:])  # disarmed in the end (it came down)
            modes = {mode for t, mode, armed in seen[j] if armed and t > 0.0}
            print(f"vehicle {sw.sysids[j]}: out of OFFBOARD {left[0]:.1f} s after the kill (modes {sorted(modes)}),"
                  f" disarmed {seen[j][-1][0]:.1f} s after it")
        time.sleep(1.0)  # (PX4 closes the ULog of the flight at disarm)
        for j in range(sw.n):  # PX4's own record: the failsafe took it down to the ground
            tr = px4_sitl.read_truth(sw.ulogs(j)[-1], sw.home[2])
            # down (SIH's ground contact after a fast descent can leave the truth up to ~0.6 m under the height it
            # started at: measured -0.56 m once; no vehicle is above it)
            assert tr.agl[-1] < 0.3 and not tr.armed[-1] and tr.landed[-1], (j, tr.agl[-1])
            assert (tr.nav_state == 2).any()  # NAVIGATION_STATE_POSCTL: the offboard-loss failsafe without RC
        report = Proc(swarm("report", str(out)), tmp_path / "report.log")
        report.p.wait(timeout=60)
        text = report.output()
        assert "died" in text, text
        summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else None
        assert summary is None  # the leader wrote none: it died; `swarm report` rebuilds one from the rows
    finally:
        leader.stop()
