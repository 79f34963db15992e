"""The leader with vehicles that fly: preflight, takeoff, the slots on the vehicles' own clock, landing.

Against real MAVLink endpoints (PX4 SITL, hardware, or `swarm sim` quadrotors) there is no emulator and no
Zenoh slot clock: slots are wall-clock time, the state is the newest telemetry (ODOMETRY, else
LOCAL_POSITION_NED + ATTITUDE), and with ``channel.medium = "direct"`` the setpoint fields arrive as sent
(H = I).  Targets and states live in one shared NED frame about ``sim.home_*``; each vehicle's local NED
is centred on its home (HOME_POSITION), so positions are shifted by the home's offset on the way in and
out (``leader.flight.frame``).

Entry (PX4's order): preflight checks (SYS_STATUS GPS and pre-arm health, landed, home known), stream
setpoints for ``stream_before_offboard_s``, OFFBOARD, arm, take off to ``takeoff_altitude_m`` with
position setpoints, then the first slot.  Exit, whatever ends the run (the last slot, Ctrl-C, an error, a
lost link): Land (and wait until every vehicle is down and disarmed) or Hold, and a report of each
vehicle's final state.
"""
from __future__ import annotations

import math
import time

import numpy as np

from mavwire import px4
from mavwire.codec import mav
from swarm_sim.geo import geodetic_to_ned

from .leader_core import KEEPALIVE_STAMP, POSITION_ONLY

GPS_AND_PREARM = mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_PREARM_CHECK


def flies(scenario) -> bool:
    """Whether the followers are physical vehicles (not the paper's abstract model)."""
    return scenario.swarm.model != "paper"


def takeoff_altitude(scenario) -> float:
    alt = scenario.leader.flight.takeoff_altitude_m
    return alt if alt is not None else (2.5 if flies(scenario) else 0.0)


def exit_action(scenario) -> str:
    action = scenario.leader.flight.exit_action
    return action if action is not None else ("land" if flies(scenario) else "none")


def use_shared_frame(scenario) -> bool:
    frame = scenario.leader.flight.frame
    return (frame or ("shared" if flies(scenario) else "local")) == "shared"


def home_offsets(leader) -> np.ndarray:
    """Each vehicle's home in the shared frame (M, 3), from its HOME_POSITION (zeros in the local frame)."""
    sc = leader.sc
    out = np.zeros((leader.m, 3))
    if not use_shared_frame(sc):
        return out
    for k, v in enumerate(leader.core.views):
        if v.home is not None:
            out[k] = geodetic_to_ned(*v.home, sc.sim.home_lat_deg, sc.sim.home_lon_deg, sc.sim.home_alt_m)
    return out


class SetupError(RuntimeError):
    """The leader could not bring the vehicles up (names the vehicle and the step)."""


def preflight(leader, timeout: float) -> None:
    """Every vehicle reports GPS and pre-arm health, is on the ground, and has a home."""
    views = leader.core.views

    def problems() -> dict[int, str]:
        out = {}
        for v in views:
            if v.sensors_health is None or (v.sensors_health & GPS_AND_PREARM) != GPS_AND_PREARM:
                out[v.sysid] = "SYS_STATUS does not report GPS and pre-arm checks healthy"
            elif v.landed_state not in (None, mav.MAV_LANDED_STATE_ON_GROUND):
                out[v.sysid] = f"not on the ground (landed state {v.landed_state})"
            elif v.home is None:
                out[v.sysid] = "no HOME_POSITION yet"
        return out

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with leader.lock:
            bad = problems()
        if not bad:
            print(f"leader: preflight ok for {leader.m} vehicles", file=leader.out, flush=True)
            return
        for k in range(leader.m):  # HOME_POSITION may have to be asked for
            if views[k].home is None:
                leader.send(k, leader.core.command(k, mav.MAV_CMD_REQUEST_MESSAGE,
                                                   float(mav.MAVLINK_MSG_ID_HOME_POSITION)))
        time.sleep(0.25)
    raise SetupError("preflight failed: " + "; ".join(f"vehicle {s}: {r}" for s, r in sorted(bad.items())))


def takeoff(leader, altitude: float, timeout: float) -> None:
    """In OFFBOARD and armed: position setpoints straight up to ``altitude`` until everyone is there."""
    views = leader.core.views
    with leader.lock:
        start = [v.state[:3].copy() if v.state is not None else np.zeros(3) for v in views]
    goal = [np.array([p[0], p[1], -altitude]) for p in start]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with leader.lock:
            frames = [leader.core.setpoint(k, np.concatenate([goal[k], np.zeros(6)]), 0, POSITION_ONLY)
                      for k in range(leader.m)]
            there = all(v.state is not None and abs(v.state[2] - goal[k][2]) < 0.3 for k, v in enumerate(views))
        for k, f in enumerate(frames):
            leader.send(k, f)
        if there:
            leader.held = [np.concatenate([g, np.zeros(6)]) for g in goal]
            print(f"leader: {leader.m} vehicles at {altitude:g} m", file=leader.out, flush=True)
            return
        time.sleep(0.05)
    low = [v.sysid for k, v in enumerate(views) if v.state is None or abs(v.state[2] - goal[k][2]) >= 0.3]
    raise SetupError(f"takeoff to {altitude:g} m timed out for vehicle(s) {low}")


def leave(leader, action: str, timeout: float) -> dict[int, dict]:
    """Land or hold every vehicle that is still there; returns each vehicle's final state."""
    views = leader.core.views
    if action != "none":
        alive = [k for k, v in enumerate(views) if not v.lost and math.isfinite(v.heartbeat_at)]
        command = mav.MAV_CMD_NAV_LAND if action == "land" else mav.MAV_CMD_DO_SET_MODE

        def build(k):
            if action == "land":
                return leader.core.command(k, mav.MAV_CMD_NAV_LAND)
            return leader.core.set_mode(k, px4.FlightMode.HOLD)

        deadline = time.monotonic() + timeout
        sent_at = {k: -1e9 for k in alive}
        while time.monotonic() < deadline:
            with leader.lock:
                done = [k for k in alive if _left(views[k], action)]
                waiting = [k for k in alive if k not in done]
            if not waiting:
                break
            now = time.monotonic()
            for k in waiting:
                if views[k].acks.get(command) != mav.MAV_RESULT_ACCEPTED and now - sent_at[k] > 1.0:
                    with leader.lock:
                        frame = build(k)
                    leader.send(k, frame)
                    sent_at[k] = now
            time.sleep(0.1)
    report = {}
    for v in views:
        report[v.sysid] = {"mode": mode_name(v.custom_mode), "armed": v.armed, "lost": v.lost,
                           "landed_state": v.landed_state,
                           "position": None if v.state is None else [float(x) for x in v.state[:3]]}
    for sysid, r in report.items():
        where = "unknown" if r["position"] is None else ", ".join(f"{x:.2f}" for x in r["position"])
        print(f"leader: vehicle {sysid} final: mode {r['mode']}, {'armed' if r['armed'] else 'disarmed'}, "
              f"landed state {r['landed_state']}, local position [{where}]{' (LOST)' if r['lost'] else ''}",
              file=leader.out, flush=True)
    return report


def mode_name(custom_mode: int | None) -> str | None:
    """PX4's name of a heartbeat's custom_mode (HOLD, OFFBOARD, ...), or main/sub if it has none."""
    if custom_mode is None:
        return None
    main, sub = px4.decode_custom_mode(custom_mode)
    found = px4.mode_from_main_sub(main, sub)
    return found.name if found else f"{main}/{sub}"


def _left(view, action: str) -> bool:
    if action == "land":
        return view.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and not view.armed
    return view.custom_mode == px4.FlightMode.HOLD.custom_mode


class Recovery:
    """Take one vehicle back into a running flight: it came back after being lost, or fell out of OFFBOARD.

    Paced by the slots (no thread of its own), in PX4's order: stream hold-position setpoints for
    ``stream_s``, then DO_SET_MODE OFFBOARD and arm (each again every second until the heartbeat shows
    it), then climb straight up to ``altitude`` (none if it is 0); ``step`` returns the frames to send this slot and
    whether the vehicle is ready to rejoin the policy.
    """

    def __init__(self, k: int, altitude: float, stream_s: float):
        self.k, self.altitude, self.stream_s = k, altitude, stream_s
        self.since: float | None = None
        self.last_command = -math.inf
        self.goal: np.ndarray | None = None
        self.last_sent = -math.inf  # (a lockstep takeback paces its frames by this)

    def step(self, core, now: float) -> tuple[list[bytes], bool]:
        v, k = core.views[self.k], self.k
        if self.since is None:
            self.since = now
        if v.state is None:
            return [], False
        if v.in_offboard and v.armed:
            if self.altitude <= 0.0:  # no takeoff (the paper's model): in OFFBOARD and armed is enough
                self.goal = v.state.copy()
                return [core.keepalive(k)], True
            if self.goal is None:
                self.goal = np.concatenate([[v.state[0], v.state[1], -self.altitude], np.zeros(6)])
            frame = core.setpoint(k, self.goal, KEEPALIVE_STAMP, POSITION_ONLY)
            return [frame], abs(v.state[2] - self.goal[2]) < 0.3
        frames = [core.keepalive(k)]
        if now - self.since >= self.stream_s and now - self.last_command >= 1.0:
            frames.append(core.set_mode(k, px4.FlightMode.OFFBOARD) if not v.in_offboard
                          else core.command(k, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
            self.last_command = now
        return frames, False
