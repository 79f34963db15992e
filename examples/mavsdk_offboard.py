"""A MAVSDK script written for PX4 SITL: connect, arm, offboard, fly 5 m north while climbing, land.

    python examples/mavsdk_offboard.py [--url udpin://0.0.0.0:14540]

Nothing in it knows about swarm_sim: it runs as is against PX4 SITL (`make px4_sitl gz_x500`) or
against `swarm sim configs/quadrotor.toml`.  Exit status 0 when the vehicle reached the target
within 0.5 m, landed and disarmed.
"""
from __future__ import annotations

import argparse
import asyncio
import math
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def first(gen):
    async for item in gen:
        return item


async def wait_for(gen, predicate, timeout: float, what: str):
    async def loop():
        async for item in gen:
            if predicate(item):
                return item

    try:
        return await asyncio.wait_for(loop(), timeout)
    except asyncio.TimeoutError:
        raise SystemExit(f"timed out after {timeout} s waiting for {what}") from None


async def fly(url: str, north: float, up: float) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        if system is None:
            raise SystemExit(f"no autopilot on {url}")
        action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
        print("flight mode:", await first(telemetry.subscribe_flight_mode()))
        await wait_for(telemetry.subscribe_health(), lambda h: h.is_local_position_ok and h.is_armable, 20.0,
                       "local position and armable")
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        await action.arm()
        await offboard.start()
        print("flight mode:", await first(telemetry.subscribe_flight_mode()))
        await offboard.set_position_ned(PositionNedYaw(north, 0.0, -up, 0.0))

        def near(pv) -> bool:
            p = pv.position
            return math.dist((p.north_m, p.east_m, p.down_m), (north, 0.0, -up)) < 0.5

        pv = await wait_for(telemetry.subscribe_position_velocity_ned(), near, 30.0, "the target")
        print(f"reached N {pv.position.north_m:.2f} E {pv.position.east_m:.2f} D {pv.position.down_m:.2f}")
        await offboard.stop()
        await action.land()
        await wait_for(telemetry.subscribe_in_air(), lambda air: not air, 60.0, "landing")
        await wait_for(telemetry.subscribe_armed(), lambda armed: not armed, 30.0, "disarm")
        print("landed and disarmed")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="udpin://0.0.0.0:14540")
    ap.add_argument("--north", type=float, default=5.0)
    ap.add_argument("--up", type=float, default=3.0)
    args = ap.parse_args()
    asyncio.run(fly(args.url, args.north, args.up))
    return 0


if __name__ == "__main__":
    sys.exit(main())
