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

from .core import KEEPALIVE_STAMP, POSITION_ONLY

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


def anchor(leader) -> tuple[float, float] | None:
    """(lat, lon) of the shared frame's horizontal origin (``leader.flight.anchor``): follower 1's home, or
    sim.home_*; None while follower 1's home is not known."""
    sc = leader.sc
    if sc.leader.flight.anchor == "scenario":
        return sc.sim.home_lat_deg, sc.sim.home_lon_deg
    home = leader.core.views[0].frame.home_geo
    return None if home is None else (home[0], home[1])


def frame_offsets(leader) -> np.ndarray:
    """Where each vehicle's local frame sits in the shared frame (M, 3): shared = local + offset.

    North and east: its local origin (GPS_GLOBAL_ORIGIN, else HOME_POSITION less its local position) from the
    anchor; down: minus the local z of its ground, so that a shared z is minus the height above the ground the
    vehicle stands on (the formation's heights are heights above each vehicle's ground, whatever the altitude of
    its home, of its estimator's origin, or of ``sim.home_alt_m``).  Zeros with ``leader.flight.frame = "local"``."""
    out = np.zeros((leader.m, 3))
    if not use_shared_frame(leader.sc):
        return out
    a = anchor(leader)
    for k, v in enumerate(leader.core.views):
        origin = v.frame.origin_geo()
        if a is not None and origin is not None:
            n, e, _ = geodetic_to_ned(origin[0], origin[1], 0.0, a[0], a[1], 0.0)
            out[k, :2] = n, e
        if v.frame.ground_z is not None:
            out[k, 2] = -v.frame.ground_z
    return out


def texts(view, since: float = -math.inf, severity: int = 4) -> list[str]:
    """What a vehicle said (STATUSTEXT) since ``since``, at ``severity`` or worse (4: warning)."""
    return [text for at, sev, text in view.texts if at >= since and sev <= severity]


def said(views, sysids, since: float = -math.inf) -> str:
    """'; vehicle 2 said: ...' for the vehicles that said something at warning or worse since ``since``."""
    out = ""
    for v in views:
        if v.sysid in sysids:
            got = texts(v, since)
            if got:
                out += f"; vehicle {v.sysid} said: " + " | ".join(dict.fromkeys(got[-3:]))
    return out


class SetupError(RuntimeError):
    """The leader could not bring the vehicles up (names the vehicle and the step)."""


def require_emulator(leader, timeout: float) -> None:
    """``channel.medium = "mimo"`` with vehicles: the channel emulator must be in front of them (its liveliness
    token on the fabric) before anything is armed; without it there is no CSI and every slot would be decided on
    none."""
    deadline = time.monotonic() + timeout
    while not any(role == "link" for role, _ in leader.presence.present()):
        if time.monotonic() > deadline:
            raise SetupError(f"channel.medium = {leader.sc.channel.medium!r}, but no channel emulator (swarm link) is"
                             f" on the Zenoh fabric under {leader.sc.zenoh.prefix!r} within {timeout:g} s: start it in"
                             " front of the vehicles (docs/px4.md), or fly with channel.medium = \"direct\"")
        time.sleep(0.05)


def preflight(leader, timeout: float) -> None:
    """Every vehicle reports GPS and pre-arm health, is on the ground, has a home, has rested on the ground for
    a second (its ground in its local frame), and its first target lies inside its envelope."""
    views = leader.core.views
    started = time.monotonic()

    def problems() -> dict[int, str]:
        out = {}
        for v in views:
            if v.sensors_health is None or (v.sensors_health & GPS_AND_PREARM) != GPS_AND_PREARM:
                out[v.sysid] = "SYS_STATUS does not report GPS and pre-arm checks healthy"
            elif v.landed_state not in (None, mav.MAV_LANDED_STATE_ON_GROUND):
                out[v.sysid] = f"not on the ground (landed state {v.landed_state})"
            elif v.home is None:
                out[v.sysid] = "no HOME_POSITION yet"
            elif v.frame.ground_samples_s() < 1.0:
                out[v.sysid] = "not yet 1 s of local position on the ground, disarmed (its ground is not known)"
        return out

    deadline = started + timeout
    asked = -math.inf
    while time.monotonic() < deadline:
        with leader.lock:
            bad = problems()
        if not bad:
            break
        if time.monotonic() - asked >= 1.0:  # HOME_POSITION and GPS_GLOBAL_ORIGIN may have to be asked for
            asked = time.monotonic()
            for k in range(leader.m):
                with leader.lock:
                    if views[k].home is None:
                        leader.send(k, leader.core.command(k, mav.MAV_CMD_REQUEST_MESSAGE,
                                                           float(mav.MAVLINK_MSG_ID_HOME_POSITION)))
                    if views[k].frame.origin is None:
                        leader.send(k, leader.core.command(k, mav.MAV_CMD_REQUEST_MESSAGE,
                                                           float(mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)))
        time.sleep(0.25)
    else:
        raise SetupError("preflight failed: " + "; ".join(f"vehicle {s}: {r}" for s, r in sorted(bad.items()))
                         + said(views, bad, started))
    if use_shared_frame(leader.sc):
        _wait_for_origins(leader, min(2.0, max(0.0, deadline - time.monotonic())))
    with leader.lock:
        leader.core.offsets = frame_offsets(leader)
        outside = first_targets_outside(leader)
    if outside:
        raise SetupError("preflight failed: " + "; ".join(outside))
    for v in views:
        f = v.frame
        origin = "GPS_GLOBAL_ORIGIN" if f.origin is not None else "HOME_POSITION"
        print(f"leader: vehicle {v.sysid}: ground at local z {f.ground_z:.2f} m, frame origin from {origin}",
              file=leader.out, flush=True)
    print(f"leader: preflight ok for {leader.m} vehicles", file=leader.out, flush=True)


def _wait_for_origins(leader, seconds: float) -> None:
    """Give the GPS_GLOBAL_ORIGIN answers a moment (a vehicle that does not send one is placed by its home)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        with leader.lock:
            if all(v.frame.origin is not None for v in leader.core.views):
                return
        time.sleep(0.05)


def first_targets_outside(leader) -> list[str]:
    """Why a vehicle's first target (in its local frame) is outside its envelope, one line per vehicle."""
    from mavwire import envelope

    lim = leader.core.limits
    out = []
    for k, v in enumerate(leader.core.views):
        goal = leader.core.r[k].copy()
        goal[:3] -= leader.core.offsets[k]
        _, kinds = envelope.clamp(goal, POSITION_ONLY, lim, v.frame.ground_z, v.frame.home_xy())
        if not kinds:
            continue
        hx, hy = v.frame.home_xy()
        dist = math.hypot(goal[0] - hx, goal[1] - hy)
        height = v.frame.height(goal[2])
        out.append(f"vehicle {v.sysid}: its first target is {dist:.1f} m from its home and {height:.1f} m above its"
                   f" ground, outside the envelope ({', '.join(kinds)}: [envelope] max_distance_m ="
                   f" {lim.max_distance_m:g}, heights {lim.min_height_m:g}..{lim.max_height_m:g} m); check where the"
                   f" vehicles are against the formation (leader.flight.anchor = {leader.sc.leader.flight.anchor!r},"
                   " swarm.formation_origin_m, sim.spacing_m)")
    return out


def takeoff(leader, altitude: float, timeout: float) -> None:
    """In OFFBOARD and armed: position setpoints straight up to ``altitude`` above each vehicle's ground until
    everyone is there (within 0.3 m, by its own estimate)."""
    views = leader.core.views
    with leader.lock:
        start = [v.state[:3].copy() if v.state is not None else np.zeros(3) for v in views]
        ground = [v.frame.ground_z if v.frame.ground_z is not None else p[2] for v, p in zip(views, start)]
    goal = [np.array([p[0], p[1], g - altitude]) for p, g in zip(start, ground)]
    deadline = time.monotonic() + timeout
    began = time.monotonic()
    while time.monotonic() < deadline:
        with leader.lock:
            there = all(v.state is not None and abs(v.state[2] - goal[k][2]) < 0.3 for k, v in enumerate(views))
            for k in range(leader.m):
                leader.send(k, leader.core.setpoint(k, np.concatenate([goal[k], np.zeros(6)]), 0, POSITION_ONLY))
        if there:
            leader.held = [np.concatenate([g, np.zeros(6)]) for g in goal]
            print(f"leader: {leader.m} vehicles at {altitude:g} m above their ground", file=leader.out, flush=True)
            return
        time.sleep(0.05)
    low = [v.sysid for k, v in enumerate(views) if v.state is None or abs(v.state[2] - goal[k][2]) >= 0.3]
    raise SetupError(f"takeoff to {altitude:g} m timed out for vehicle(s) {low}" + said(views, low, began))


def leave(leader, action: str, timeout: float) -> dict[int, dict]:
    """Land or hold every vehicle that is still there; returns each vehicle's final state.

    ``landed_in`` is the mode a vehicle was in when it touched down (LAND): after a landing PX4 disarms and its
    heartbeat shows the mode the operator last chose again (OFFBOARD), which alone would read as if it still flew.
    """
    views = leader.core.views
    landed_in: dict[int, str | None] = {}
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
                for k in alive:
                    if k not in landed_in and views[k].landed_state == mav.MAV_LANDED_STATE_ON_GROUND \
                            and views[k].armed:
                        landed_in[k] = mode_name(views[k].custom_mode)
                done = [k for k in alive if _left(views[k], action)]
                waiting = [k for k in alive if k not in done]
            if not waiting:
                break
            now = time.monotonic()
            for k in waiting:
                if views[k].acks.get(command) != mav.MAV_RESULT_ACCEPTED and now - sent_at[k] > 1.0:
                    with leader.lock:
                        leader.send(k, build(k))
                    sent_at[k] = now
            time.sleep(0.1)
    report = {}
    for k, v in enumerate(views):
        on_ground = v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        report[v.sysid] = {"mode": mode_name(v.custom_mode), "armed": v.armed, "lost": v.lost,
                           "landed_state": v.landed_state, "on_ground": on_ground,
                           "landed_in": landed_in.get(k),
                           "height_m": v.frame.height(),
                           "position": None if v.state is None else [float(x) for x in v.state[:3]]}
    for sysid, r in report.items():
        where = "unknown" if r["position"] is None else ", ".join(f"{x:.2f}" for x in r["position"])
        state = "on the ground" if r["on_ground"] else f"landed state {r['landed_state']}"
        if r["on_ground"] and r["landed_in"]:
            state += f" (landed in {r['landed_in']})"
        print(f"leader: vehicle {sysid} final: {state}, {'armed' if r['armed'] else 'disarmed'}, PX4 mode "
              f"{r['mode']}, local position [{where}]{' (LOST)' if r['lost'] else ''}", file=leader.out, flush=True)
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
                ground = v.frame.ground_z if v.frame.ground_z is not None else 0.0
                self.goal = np.concatenate([[v.state[0], v.state[1], ground - self.altitude], np.zeros(6)])
            frame = core.setpoint(k, self.goal, KEEPALIVE_STAMP, POSITION_ONLY)
            return [frame], abs(v.state[2] - self.goal[2]) < 0.3
        frames = [core.keepalive(k)]
        if now - self.since >= self.stream_s and now - self.last_command >= 1.0:
            frames.append(core.set_mode(k, px4.FlightMode.OFFBOARD) if not v.in_offboard
                          else core.command(k, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
            self.last_command = now
        return frames, False
