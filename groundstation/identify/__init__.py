r"""``swarm identify``: each follower's closed-loop setpoint response (A_mm, B_m) from recorded tlogs.

Per follower, on a grid of slots of ``slot_s`` seconds, the linear model the leader plans with::

    x(k+1) = A x(k) + B u(k)      x = [p (3), v (3), omega (3)],  u = [p_sp (3), v_sp (3), a_ff (3)]

``x`` at the slot boundaries: position NED [m], velocity NED [m/s], body rates FRD [rad/s] (the leader's
view of ODOMETRY); ``u``: the nine SET_POSITION_TARGET_LOCAL_NED fields in effect during the slot
[m, m/s, m/s^2].  No affine term: hover is an equilibrium at every position, and the leader's model
(:class:`swarm_sim.paper_model.PaperModel`) has none.

How a log becomes slots (pure core, below the readers):

- **State at a boundary** ``t_k``: linear interpolation between the two state samples around ``t_k``,
  never extrapolated; a boundary in a telemetry gap (samples more than 2.5 median intervals apart) has
  no state.  Interpolation rather than "last sample": the last sample is up to one telemetry period
  old (33 ms at PX4's 30 Hz, more than a 20 ms slot), a delay that correlates with the motion and
  biases ``A``; linear interpolation has no delay and an error of order ``T^2 x''`` (T the interval).
- **Input of slot k**: the last accepted setpoint at or before the slot's midpoint (zero-order hold:
  PX4 keeps the last setpoint until another arrives).  The grid's phase is the circular mean of the
  setpoint arrival times modulo the slot, so a leader sending once per slot has its setpoints at
  the boundaries; the report counts setpoints arriving more than a quarter slot off a boundary.
- **Ignored fields** (``type_mask`` bits): an ignored velocity or acceleration is 0 (PX4 adds both as
  feed-forward, so "ignored" and "0" command the same); an ignored position on any axis makes that
  axis velocity-controlled, a different closed loop, so slots under such a setpoint are excluded
  ("setpoint not modelled"), as are setpoints in frames other than MAV_FRAME_LOCAL_NED.  A NaN field
  counts as ignored; setpoints PX4 rejects (nothing set, an infinite field, the force bit with an
  acceleration) are dropped: the previous one stays in effect.  ``yaw`` and ``yaw_rate`` are not inputs.
- **Flight**: only slots in which the vehicle flies in OFFBOARD: its HEARTBEAT at or before the slot's
  start and the one at or after its end both say OFFBOARD and armed, and, where the log has
  EXTENDED_SYS_STATE, in the air by the same rule.

The fit is least squares over the usable slots (numpy ``lstsq``, optionally ridge); by default with
exact translation invariance ``A[:, :3] + B[:, :3] = [I; 0; 0]`` (shifting the positions and the
position setpoints together changes nothing), as ``swarm_sim.quadrotor_linear.fit_reduced``.

Shell: :func:`read_tlog` (pymavlink), :func:`write_outputs` (.npz, ``identify.json``, scenario TOML),
:func:`add_parser` and :func:`main` for the ``swarm identify`` command.

Modules by stage: :mod:`.slots`, :mod:`.fit`, :mod:`.tlog` (the readers), :mod:`.command`.
"""
from .slots import (
    GROUPS, STATE_NAMES, FIELDS, MAV_FRAME_LOCAL_NED, FORCE_BIT, MIN_RMS, GAP_FACTOR, VehicleLog, SlotData,
    setpoint_rows, setpoint_input, interpolate, held, status_ok, to_slots, concat, split, MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_FRD,
)
from .fit import Fit, fit, Quality, group_rms, windows, predict, quality, FollowerFit, identify_follower
from .tlog import body_to_ned, clock_ratio, read_tlog, identify_tlogs
from .command import FLIGHT_TEMPLATE, flown_scenario, write_outputs, add_parser, main

__all__ = [
    'GROUPS', 'STATE_NAMES', 'FIELDS', 'MAV_FRAME_LOCAL_NED', 'FORCE_BIT', 'MIN_RMS', 'GAP_FACTOR',
    'VehicleLog', 'SlotData', 'setpoint_rows', 'setpoint_input', 'interpolate', 'held', 'status_ok', 'to_slots',
    'concat', 'split', 'MAV_FRAME_BODY_NED', 'MAV_FRAME_BODY_FRD', 'Fit', 'fit', 'Quality', 'group_rms',
    'windows', 'predict', 'quality', 'FollowerFit', 'identify_follower', 'body_to_ned', 'clock_ratio',
    'read_tlog', 'identify_tlogs', 'FLIGHT_TEMPLATE', 'flown_scenario', 'write_outputs', 'add_parser', 'main',
]
