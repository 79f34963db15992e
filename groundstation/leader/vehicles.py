"""Runs with vehicles that fly on their own clock (PX4 SITL, hardware, ``swarm sim`` quadrotors): the slot loop,
the flight watch, lost and recovered vehicles, and the results the leader measures itself.
"""
from __future__ import annotations

import contextlib
import threading
import time

import numpy as np

from link import fabric
from mavwire.codec import mav

from . import flight as leader_flight
from ..policies import Decision
from .core import KEEPALIVE_STAMP, POSITION_ONLY
from .flight import SetupError


class VehicleRun:
    """The run mode with flying vehicles (a mixin of :class:`~.process.LeaderProcess`)."""

    def run_vehicles(self, slots: int):
        """Vehicles that fly on their own clock (PX4 SITL, hardware, ``swarm sim`` quadrotors): returns (status, log).

        Slots are wall-clock time from the first one; each slot the leader reads the newest telemetry of
        every vehicle (in the shared frame), takes the slot's CSI (``channel.medium = "mimo"``: from the
        emulator in front of the vehicles, which it starts with ``start``; ``"direct"``: H = I), decides,
        clamps each setpoint into the vehicle's envelope (``[envelope]``) and sends.  It measures the run
        itself: the error cost of the states it observes (seen one slot later), its deltas (keep-alives
        included) and the radiated power ``||u||^2`` of each transmission; and it watches each vehicle
        (:class:`~groundstation.flight_watch.FlightWatch`: on the ground, below the floor, off its target).
        A vehicle whose heartbeat stops for ``leader.flight.heartbeat_timeout_s`` is marked lost and gets
        nothing until it is heard again; a vehicle seen out of OFFBOARD is counted (``offboard_lost``).
        """
        with self._holding():  # (the vehicles hear their held setpoints while the run is set up)
            from ..flight_watch import FlightWatch
            from ..record.metrics import SlotLog
            from ..record.stability import generic_ranks, theorem3_value

            sc = self.sc
            slot_s = sc.run.slot_ms / 1000.0
            mimo = sc.channel.medium != "direct"
            margin = min(sc.sim.realtime_tick_ms / 1000.0, slot_s / 2)
            hb_timeout = sc.leader.flight.heartbeat_timeout_s
            views = self.core.views
            zeros = np.zeros((self.m, 9, sc.channel.n_t))
            shared = leader_flight.use_shared_frame(sc)
            with self.lock:
                self.core.offsets = leader_flight.frame_offsets(self)
                self.core.r = self.core.r.copy()
                x0 = self.core.observation(0, zeros).x
                self.core.envelope_on = True  # from the first slot on, no setpoint leaves the envelope
            log = SlotLog(slots, self.m, float(np.sum((x0 - self.core.r) ** 2)), sc.run.divergence_factor,
                          positions=True)
            log.place(0, x0)
            self.vehicle_log = log  # kept when the run ends early (Ctrl-C, a lost link): the slots so far
            flight = sc.leader.flight
            self.watch = watch = FlightWatch([v.sysid for v in views], slot_s, sc.envelope.min_height_m,
                                             flight.off_target_m, flight.off_target_s, slots)
            held = getattr(self, "held", None)  # the takeoff setpoints: what each vehicle holds at the first slot
            self.commanded = np.array([np.nan if held is None or v.frame.height(held[k][2]) is None
                                       else v.frame.height(held[k][2]) for k, v in enumerate(views)])
            self.px4_time = {"first_slot": [None] * self.m, "last_slot": [None] * self.m}
            stream = self.stream
            if stream is not None:
                stream.begin(log)
            ranks = generic_ranks(self.core.model.b, sc.channel.n_t)
            hhat = None if mimo else np.broadcast_to(np.eye(9), (self.m, 9, 9)).copy()
            every = max(1, slots // 20)
            self.offboard_lost = np.zeros(self.m, dtype=int)
            self.recovering: dict[int, leader_flight.Recovery] = {}
            self.catching_up: set[int] = set()  # taken back, not yet near its target
            self.recovered = 0
            self.stale = 0
            t0 = time.time() + (0.5 if mimo else 0.0)
            all_lost = no_csi = None  # since when every vehicle is lost; the first slot without CSI
            announced = time.monotonic()
            if mimo:
                self._pubs["control"].put(fabric.encode_control("start", slots=slots, t0=t0))
        self._hold_until(t0)
        pending = None  # (slot, delta, power, lateness): recorded when the next slot's state is seen
        for t in range(slots + 1):
            start = t0 + t * slot_s
            self._sleep_until(start)
            now = time.monotonic()
            with self.lock:
                self._check_vehicles(now, hb_timeout)
                if shared:  # (the rangefinder moves a vehicle's ground in flight)
                    for k, v in enumerate(views):
                        if v.frame.ground_z is not None:
                            self.core.offsets[k, 2] = -v.frame.ground_z
                obs = self.core.observation(t, zeros)
                if t < slots:
                    self._watch(watch, t, obs)
            cost = float(np.sum((obs.x - self.core.r) ** 2))
            if pending is not None:
                pt, pdelta, ppower, plate = pending
                log.place(pt + 1, obs.x)
                if not log.record(pt, cost, pdelta, np.zeros(self.m, dtype=bool), ppower,
                                  theorem3_value(pdelta, ranks)):
                    return "diverged", log
                log.lateness[pt] = plate
                log.missed[pt] = plate > slot_s
                if stream is not None:
                    stream.advance()
            if t == slots:
                break
            if all(v.lost for v in views):
                all_lost = now if all_lost is None else all_lost
                if now - all_lost > flight.all_lost_timeout_s:
                    raise SetupError(f"every vehicle has been lost for {flight.all_lost_timeout_s:g} s")
            else:
                all_lost = None
            if mimo:
                if now - announced >= 1.0:  # again every second: an emulator restarted mid-run joins in
                    self._pubs["control"].put(fabric.encode_control("start", slots=slots, t0=t0))
                    announced = now
                try:
                    self.board.wait_until(lambda: self.board.get("csi", t) is not None,
                                          max(0.0, start + slot_s - margin - time.time()), "CSI", t)
                    if no_csi is not None:
                        print(f"leader: CSI from the channel emulator again at slot {t} (none for {t - no_csi}"
                              " slots)", file=self.out, flush=True)
                        no_csi = None
                except fabric.Missing:
                    self.stale += 1
                    no_csi = t if no_csi is None else no_csi
                    if t - no_csi == 20:
                        print(f"leader: no CSI from the channel emulator since slot {no_csi}", file=self.out,
                              flush=True)
                hhat = self.board.get("csi", t, hhat)
            with self.tx:
                with self.lock:
                    if hhat is None:  # no CSI of any slot yet: nothing to precode with, a silent slot (as in
                        # realtime.py); a made-up H = I here radiated every vehicle a setpoint metres off (the
                        # first slot's CSI came late on a loaded machine: cost 6-7 against 1.6, 2026-12-25)
                        self.core.skip(t)
                        decision = Decision(np.zeros(self.m, dtype=bool), np.zeros((self.m, sc.channel.n_t)))
                        frames = {}
                    else:
                        decision, frames = self.core.decide(t, hhat)
                    alive = np.array([not v.lost and k not in self.recovering for k, v in enumerate(views)])
                    recovery_frames = self._recover(now, t)
                delta = decision.delta & alive
                for k, f in frames.items():
                    if delta[k]:
                        self.send(k, f)
                        h = views[k].frame.height(self.core.last_wire[k][2])
                        self.commanded[k] = np.nan if h is None else h
                for k, fs in recovery_frames.items():
                    for f in fs:
                        self.send(k, f)
                    self.commanded[k] = np.nan
            if mimo:
                self._pubs["clock/leader"].put(fabric.encode_flags(t, delta))
                self.board.prune(t - 3)
            late = time.time() - start
            power = np.where(delta, np.sum(decision.u * decision.u, axis=1), 0.0)
            pending = (t, delta.copy(), power, late)
            self.decisions.append(delta.copy())
            if (t + 1) % every == 0 or t + 1 == slots:
                print(f"progress {t + 1}/{slots}", file=self.out, flush=True)
        return "completed", log

    def _watch(self, watch, t: int, obs) -> None:
        """Slot t's look at every vehicle in the run (under the lock): on the ground, height, off target; and
        the PX4 clock (ODOMETRY time_usec) of the first and the last slot, to find the run in a vehicle's ULog."""
        views = self.core.views
        active = np.array([not v.lost and k not in self.recovering for k, v in enumerate(views)])
        on_ground = np.array([v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND for v in views])
        height = np.array([np.nan if v.frame.height() is None else v.frame.height() for v in views])
        error = np.linalg.norm(obs.x[:, :3] - self.core.r[:, :3], axis=1)
        for k in list(self.catching_up):  # taken back: it flies to its target first (not off target until there)
            if error[k] < self.sc.leader.flight.off_target_m:
                self.catching_up.discard(k)
            else:
                error[k] = 0.0
        clock = np.array([np.nan if v.odometry_usec is None else float(v.odometry_usec) for v in views])
        ground = np.array([np.nan if v.frame.ground_z is None else v.frame.ground_z for v in views])
        watch.slot(t, active, on_ground, height, -self.core.r[:, 2], error, self.commanded, clock, ground)
        for k, v in enumerate(views):
            if v.odometry_usec is not None:
                if self.px4_time["first_slot"][k] is None:
                    self.px4_time["first_slot"][k] = int(v.odometry_usec)
                self.px4_time["last_slot"][k] = int(v.odometry_usec)

    def _send_hold(self) -> None:
        """One round of the offboard stream before the first slot: each vehicle's takeoff setpoint (or hold where
        it is)."""
        held = getattr(self, "held", None)
        with self.lock:
            for k in range(self.m):
                self.send(k, self.core.setpoint(k, held[k], KEEPALIVE_STAMP, POSITION_ONLY) if held is not None
                          else self.core.keepalive(k))

    @contextlib.contextmanager
    def _holding(self):
        """The offboard stream kept going (:meth:`_send_hold` every 0.1 s, from a thread) while the run is set up
        between the takeoff and :meth:`_hold_until`: the results folder's first files are written with fsync, which
        took 1.7 s on a loaded machine, and the vehicles fell to their offboard-loss failsafe (COM_OF_LOSS_T, 1 s)
        before the first slot (tests/test_px4_leader.py, the channel emulator's flight, 2026-12-25)."""
        stop = threading.Event()

        def run():
            while not stop.is_set():
                self._send_hold()
                stop.wait(0.1)

        thread = threading.Thread(target=run, name="hold-before-run", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def _hold_until(self, t0: float) -> None:
        """Until the first slot, keep the offboard stream going: each vehicle's takeoff setpoint (or hold
        where it is), every 0.1 s, so that the gap before the policy's first decision does not count
        against PX4's offboard-loss timeout."""
        while time.time() < t0 - 0.01:
            self._send_hold()
            time.sleep(max(0.0, min(0.1, t0 - 0.01 - time.time())))

    def _check_vehicles(self, now: float, hb_timeout: float) -> None:
        """Mark vehicles lost / back by their heartbeat, count slots a vehicle is seen out of OFFBOARD, and
        (``leader.flight.recover``) start taking back a vehicle that is heard but not flying in OFFBOARD."""
        flight = self.sc.leader.flight
        for k, v in enumerate(self.core.views):
            if not v.lost and now - v.heartbeat_at > hb_timeout:
                v.lost = True
                self.recovering.pop(k, None)
                print(f"leader: vehicle {v.sysid} lost (no heartbeat for {hb_timeout:g} s)", file=self.out, flush=True)
            elif v.lost and now - v.heartbeat_at < hb_timeout:
                v.lost = False
                print(f"leader: vehicle {v.sysid} heard again", file=self.out, flush=True)
            if not v.lost and not v.in_offboard:
                if self.offboard_lost[k] == 0:
                    print(f"leader: vehicle {v.sysid} is out of OFFBOARD", file=self.out, flush=True)
                self.offboard_lost[k] += 1
            if flight.recover and not v.lost and not (v.in_offboard and v.armed) and k not in self.recovering:
                print(f"leader: taking vehicle {v.sysid} back (mode {leader_flight.mode_name(v.custom_mode)}, "
                      f"{'armed' if v.armed else 'disarmed'})", file=self.out, flush=True)
                self.recovering[k] = leader_flight.Recovery(k, leader_flight.takeoff_altitude(self.sc),
                                                            self.sc.leader.connection.stream_before_offboard_s)

    def _recover(self, now: float, t: int) -> dict[int, list[bytes]]:
        """One slot of every vehicle being taken back; a vehicle that is ready rejoins the policy."""
        out = {}
        for k, rec in list(self.recovering.items()):
            frames, ready = rec.step(self.core, now)
            out[k] = frames
            if ready:
                del self.recovering[k]
                self.recovered += 1
                self.catching_up.add(k)
                held = rec.goal.copy()
                held[:3] += self.core.offsets[k]  # the policy's frame
                restart = getattr(self.core.policy, "restart", None)
                if restart is not None:
                    restart(k, held, t)
                print(f"leader: vehicle {self.core.views[k].sysid} taken back at slot {t}", file=self.out,
                      flush=True)
        return out

    def vehicle_result(self, status: str, log, report: dict | None, wall: float):
        """The results of a run with flying vehicles (what the leader measured itself)."""
        from ..collector import DistributedResult, DistributedSetup
        from ..record.metrics import SlotLog
        from ..record.summary import make_summary

        sc = self.sc
        if log is None:  # the run never started: an empty log
            log = SlotLog(sc.run.slots, self.m, 0.0, sc.run.divergence_factor)
        summary = make_summary(sc, self.core.model, log, status, wall, 0.0, None, None, engine="vehicles")
        policy = self.core.policy
        watch = getattr(self, "watch", None)
        watched = watch.per_vehicle() if watch is not None else [{} for _ in range(self.m)]
        done = int(log.completed) if hasattr(log, "completed") else 0
        per_vehicle = {}
        for k, v in enumerate(self.core.views):
            f = v.frame
            per_vehicle[str(v.sysid)] = {
                **watched[k],
                "transmissions": int(log.delta[:done, k].sum()) if done else 0,
                "clamps": self.core.clamps[k].as_dict(),
                "ground_local_z_m": f.ground_z, "ground_source": f.source,
                "frame_origin": "GPS_GLOBAL_ORIGIN" if f.origin is not None else
                                ("HOME_POSITION" if f.home_geo is not None else None),
                "offset_m": [float(x) for x in self.core.offsets[k]],
            }
        summary["vehicles"] = {
            "sysids": [v.sysid for v in self.core.views],
            "faults": list(getattr(self, "faults", [])),
            "offboard_lost_slots": [int(n) for n in getattr(self, "offboard_lost", np.zeros(self.m, dtype=int))],
            "keepalives": int(getattr(policy, "keepalives", 0)),
            "taken_back": int(getattr(self, "recovered", 0)),
            "stale_slots": int(getattr(self, "stale", 0)),
            "gcs_heartbeats_sent": self.heartbeats,
            "px4_time_usec": getattr(self, "px4_time", None),
            "per_vehicle": per_vehicle,
            "final": {str(k): v for k, v in (report or {}).items()},
        }
        return DistributedResult(DistributedSetup(sc, self.core.model, None), log, summary, wall)

    def flight_faults(self, action: str, report: dict | None) -> list[str]:
        """What went wrong with the vehicles, whatever the last slot says: the watch's stretches (on the ground,
        below the floor, off target) and, after a landing, a vehicle that is not down and disarmed."""
        watch = getattr(self, "watch", None)
        faults = []
        if watch is not None:
            watch.finish()
            faults += watch.faults()
        for sysid, r in (report or {}).items():
            if r.get("lost"):
                faults.append(f"vehicle {sysid} was lost at the end of the run")
            elif action == "land" and not (r.get("on_ground") and not r.get("armed")):
                faults.append(f"vehicle {sysid} did not land: landed state {r.get('landed_state')}, "
                              f"{'armed' if r.get('armed') else 'disarmed'}")
        self.faults = faults
        return faults
