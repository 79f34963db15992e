"""Quadrotor followers through the vehicle core (no sockets): takeoff, hold, offboard, failsafe, land, RTL."""
from __future__ import annotations

import numpy as np
import pytest

from mavwire import px4
from mavwire.codec import mav
from sim_helpers import NAN, Client, host_for, run_for, set_mode_params


def quad(**sim):
    # an ideal estimator: these tests hold the flight modes to centimetres of the true state (with PX4's estimator
    # error, swarm.estimator = "px4", the vehicle holds its estimate, 0.3-0.4 m from the truth: docs/models.md),
    # and a local frame centred on the ground (PX4's origin 0.35 m below it: tests/test_vehicle_failsafes.py)
    sim = {"origin_below_ground_m": 0.0, **sim}
    host, sc = host_for({"swarm": {"model": "quadrotor", "estimator": "ideal"}, "sim": sim})
    return host, Client(host), host.cores[0]


def altitude(host) -> float:
    return -float(host.physics.batch.position[0, 2])


def test_sits_on_the_ground_until_armed_and_told_to_fly():
    host, c, core = quad()
    run_for(host, 2.0)
    assert altitude(host) == pytest.approx(0.0, abs=1e-6) and core.status.landed
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    run_for(host, 2.0)  # armed in Hold on the ground: idle, stays down
    assert altitude(host) == pytest.approx(0.0, abs=1e-6) and core.status.armed


def test_takeoff_to_mis_takeoff_alt_then_hold_then_land_and_auto_disarm():
    host, c, core = quad()
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert c.result(mav.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7)) == mav.MAV_RESULT_ACCEPTED
    assert core.status.mode is px4.FlightMode.TAKEOFF
    assert "Using default takeoff altitude: 2.5 m\t" in core.log.texts()
    run_for(host, 10.0)
    assert core.status.mode is px4.FlightMode.HOLD  # takeoff done
    assert altitude(host) == pytest.approx(2.5, abs=0.15) and not core.status.landed
    c.pump()
    assert c.of("EXTENDED_SYS_STATE")[-1].landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # in the air
    run_for(host, 5.0)
    assert altitude(host) == pytest.approx(2.5, abs=0.15)  # Hold holds
    assert c.result(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    run_for(host, 8.0)
    assert core.status.landed and altitude(host) == pytest.approx(0.0, abs=0.02)
    run_for(host, 2.5)  # COM_DISARM_LAND = 2 s
    assert not core.status.armed
    assert [e.kind for e in core.events].count("disarmed") == 1


def test_takeoff_chosen_disarmed_starts_at_arming_and_one_below_the_vehicle_does_not_climb():
    """PX4 a70a5583 (measured): NAV_TAKEOFF disarmed is ACCEPTED (mode Takeoff, STANDBY: it can arm there, and
    arming takes off); a takeoff altitude below the vehicle is ACCEPTED with "Already higher than takeoff
    altitude" and it stays on the ground."""
    host, c, core = quad()
    assert c.result(mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    assert core.status.mode is px4.FlightMode.TAKEOFF and core.can_arm
    run_for(host, 1.0)
    assert altitude(host) == pytest.approx(0.0, abs=1e-6)
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    run_for(host, 8.0)
    assert core.status.mode is px4.FlightMode.HOLD and altitude(host) == pytest.approx(2.5, abs=0.15)
    host, c, core = quad()
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert c.result(mav.MAV_CMD_NAV_TAKEOFF, *([NAN] * 6), core.cfg.home[2] - 10.0) == mav.MAV_RESULT_ACCEPTED
    assert "Already higher than takeoff altitude\t" in core.log.texts()
    run_for(host, 3.0)
    assert core.status.mode is px4.FlightMode.TAKEOFF and altitude(host) == pytest.approx(0.0, abs=1e-6)


def test_takeoff_altitude_from_param7_amsl_and_from_param_set():
    host, c, core = quad()
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    home_alt = core.cfg.home[2]
    assert c.result(mav.MAV_CMD_NAV_TAKEOFF, *([NAN] * 6), home_alt + 4.0) == mav.MAV_RESULT_ACCEPTED
    run_for(host, 10.0)
    assert altitude(host) == pytest.approx(4.0, abs=0.15)


def test_offboard_holds_the_last_setpoint_then_fails_safe_to_hold():
    host, c, core = quad(px4={"COM_OBL_RC_ACT": 5})  # Hold (PX4's default 0 lands: test_vehicle_failsafes.py)
    c.setpoint(2.0, 0.0, -3.0, type_mask=0x0C00 | 0b111111000)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    run_for(host, 0.9)  # no new setpoint: the last one is held (zero-order hold)
    assert core.status.mode is px4.FlightMode.OFFBOARD and altitude(host) > 0.2
    run_for(host, 0.3)  # COM_OF_LOSS_T = 1 s passed
    assert core.status.mode is px4.FlightMode.HOLD and core.status.failsafe
    run_for(host, 8.0)
    p = host.physics.batch.position[0]
    assert not core.status.landed and np.all(np.isfinite(p))
    here = p.copy()
    run_for(host, 3.0)
    assert np.linalg.norm(host.physics.batch.position[0] - here) < 0.2  # Hold keeps position


def test_offboard_position_and_velocity_setpoints_are_tracked():
    host, c, core = quad()
    c.setpoint(3.0, -2.0, -4.0, type_mask=0x0C00 | 0b111111000)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    run_for(host, 12.0, every=lambda now: c.setpoint(3.0, -2.0, -4.0, type_mask=0x0C00 | 0b111111000))
    np.testing.assert_allclose(host.physics.batch.position[0], [3.0, -2.0, -4.0], atol=0.2)
    # velocity only (NaN position): 1 m/s north
    run_for(host, 4.0, every=lambda now: c.setpoint(vx=1.0, type_mask=0x0C00 | 0b111000111))
    # SIH's drag (1 N s/m on 1 kg) against PX4's velocity PI: 0.82 m/s after 4 s, 1 m/s only after ~20 s (PX4 SITL
    # flies the same: 0.83 after 5 s, docs/models.md "Airframes"); on the x500 airframe 1.05
    np.testing.assert_allclose(host.physics.batch.velocity[0], [0.82, 0.0, 0.0], atol=0.1)


def test_rtl_flies_home_and_lands():
    host, c, core = quad()
    c.setpoint(6.0, 4.0, -5.0, type_mask=0x0C00 | 0b111111000)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    run_for(host, 10.0, every=lambda now: c.setpoint(6.0, 4.0, -5.0, type_mask=0x0C00 | 0b111111000))
    assert c.result(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    run_for(host, 30.0)
    p = host.physics.batch.position[0]
    assert np.hypot(p[0], p[1]) < 1.0 and core.status.landed


def test_forced_disarm_in_the_air_is_accepted_and_the_vehicle_falls():
    host, c, core = quad()
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    c.result(mav.MAV_CMD_NAV_TAKEOFF)
    run_for(host, 8.0)
    assert altitude(host) > 2.0
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0) == mav.MAV_RESULT_ACCEPTED
    assert not core.status.armed
    run_for(host, 3.0)
    assert altitude(host) == pytest.approx(0.0, abs=0.02)  # motors off: it falls


def test_follower_lists():
    from swarm_sim.host import parse_followers

    assert parse_followers("1,3-5", 6) == [1, 3, 4, 5]
    assert parse_followers(None, 3) == [1, 2, 3]
    for bad in ("0", "2-1", "1,1", "7", "x"):
        with pytest.raises(ValueError):
            parse_followers(bad, 6)
