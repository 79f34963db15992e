"""Lockstep slots per second of one process hosting M quadrotor followers, beside the bare physics.

    python bench/sim_rate.py [--ms 12,50] [--slots 500]

For each M, in the same run: (a) the bare vectorised physics (QuadrotorBatch.advance of one slot),
(b) a full lockstep host step (decoding one setpoint per follower, control from every vehicle core, physics, land detector, timers, and
all telemetry encoded: each slot's ODOMETRY, LOCAL_POSITION_NED and ATTITUDE on the API link plus the
periodic streams of both links), with every follower armed in Offboard and a setpoint every slot.
Prints slots/s of each and their ratio.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mavwire import px4  # noqa: E402
from mavwire.codec import Codec, Msg, mav  # noqa: E402
from swarm_scenario.load import scenario_from_table  # noqa: E402
from swarm_sim.host import build_host  # noqa: E402
from swarm_sim.quadrotor import Target  # noqa: E402
from swarm_sim.quadrotor_plant import scenario_batch  # noqa: E402


def flying_host(m: int):
    sc = scenario_from_table({"swarm": {"followers": m, "model": "quadrotor"}, "run": {"slot_ms": 20.0}}, "bench")
    host = build_host(sc, list(range(1, m + 1)))
    gcs = Codec(245, 190)

    def send(i, msg):
        host.receive(i, "api", gcs.encode(msg), host.now)

    frames = [gcs.encode(Msg("SET_POSITION_TARGET_LOCAL_NED", {
        "time_boot_ms": 0, "target_system": i + 1, "target_component": 1,
        "coordinate_frame": mav.MAV_FRAME_LOCAL_NED, "type_mask": 0x0C00 | 0b111111000, "x": 1.0, "y": 0.0,
        "z": -2.0, "vx": 0.0, "vy": 0.0, "vz": 0.0, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0,
        "yaw_rate": 0.0})) for i in range(m)]

    def setpoint(i):  # pre-encoded: the leader's encoding is not the follower's cost
        host.receive(i, "api", frames[i], host.now)

    for i in range(m):
        setpoint(i)
        main, sub = px4.FlightMode.OFFBOARD.value
        for cmd, p in ((mav.MAV_CMD_DO_SET_MODE, (1.0, float(main), float(sub))),
                       (mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))):
            pp = list(p) + [float("nan")] * (7 - len(p))
            send(i, Msg("COMMAND_LONG", {"target_system": i + 1, "target_component": 1, "command": cmd,
                                         "confirmation": 0, **{f"param{k + 1}": pp[k] for k in range(7)}}))
    host.outbox()
    return host, setpoint


def bench(m: int, slots: int) -> tuple[float, float, int]:
    # the vehicles the host flies: the scenario's airframe (sih_quadx) with PX4's estimator error (swarm.estimator)
    sc = scenario_from_table({"swarm": {"followers": m, "model": "quadrotor"}, "run": {"slot_ms": 20.0}}, "bench")
    batch = scenario_batch(sc, range(m))
    target = Target(position=np.tile([1.0, 0.0, -2.0], (m, 1)), velocity=np.full((m, 3), np.nan),
                    acceleration=np.full((m, 3), np.nan), yaw=np.zeros(m), yaw_rate=np.full(m, np.nan))
    armed = np.ones(m, dtype=bool)
    t0 = time.perf_counter()
    for _ in range(slots):
        batch.advance(0.02, target, armed, armed)
    bare = slots / (time.perf_counter() - t0)

    host, setpoint = flying_host(m)
    nbytes = 0
    t0 = time.perf_counter()
    for _ in range(slots):
        for i in range(m):
            setpoint(i)
        host.step_slot()
        nbytes += sum(len(d) for _, _, d in host.outbox())
    full = slots / (time.perf_counter() - t0)
    return bare, full, nbytes // slots


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ms", default="12,50")
    ap.add_argument("--slots", type=int, default=500)
    args = ap.parse_args()
    print(f"# sim_rate: {platform.machine()}, {os.cpu_count()} CPUs, 20 ms slots, {args.slots} slots per case")
    print("| M | bare physics [slots/s] | full lockstep host [slots/s] | ratio full / bare | telemetry bytes per slot |")
    print("|---|---|---|---|---|")
    for m in (int(v) for v in args.ms.split(",")):
        bare, full, nbytes = bench(m, args.slots)
        print(f"| {m} | {bare:.0f} | {full:.0f} | {full / bare:.3f} | {nbytes} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
