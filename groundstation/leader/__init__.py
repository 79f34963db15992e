"""``swarm leader``: the ground station as its own process (UDP to the followers, Zenoh for CSI and the clock).

For follower m (PX4 instance i = m - 1) the leader listens where a MAVSDK client would, on
``sim.api_remote_base + i``, and answers the vehicle where it speaks from (a follower, or the channel emulator's
leader side: it cannot tell them apart), bound to that address: another address claiming the vehicle is counted,
logged and ignored (:mod:`groundstation.connections`).  It

1. discovers every follower by its heartbeat (``leader.connection.discovery_timeout_s``);
2. brings each into OFFBOARD the way PX4 requires: streams setpoints, sends DO_SET_MODE and arm,
   checks both COMMAND_ACKs and that the heartbeat shows OFFBOARD and armed (with retries);
3. publishes ``start`` and then, slot after slot (lockstep): waits for the simulators' slot report and
   every follower's ODOMETRY of the slot, takes the slot's CSI from Zenoh, runs the scenario's policy,
   sends the setpoints of the followers with delta = 1 and publishes its slot report (``P/clock/leader``).
   A follower whose simulator left the fabric (its liveliness token went: :mod:`link.presence`) or that it
   waited ``run.lockstep_timeout_s`` for is lost from that slot on (``run.lockstep_drop_followers``):
   delta = 0 for it, a ``lost`` message on ``P/control``, and the run goes on with the others (off: the run
   stops naming it).  An emulator that left stops the run at once, naming it.  A lost follower whose
   simulator is started again is taken back (:meth:`LeaderProcess._take_back`).

With ``[signing]`` on, the leader signs everything it sends (link id ``signing.leader_link_id``) and verifies
what it reads: telemetry without a valid signature (only RADIO_STATUS may come unsigned, as in QGroundControl)
never reaches the views and is counted; only a signed frame lets a vehicle's address be learnt.  A run where
nothing verifies (another key somewhere) fails at discovery with the counters in the message.

Every datagram to and from follower m goes into ``<tlog-dir>/follower-<m>.tlog`` (pymavlink's tlog
format: 8-byte big-endian microseconds, then the MAVLink frame; ``mavlogdump.py`` reads it).

Modules: :mod:`.base` (the shared core), :mod:`.bringup`, one per run mode (:mod:`.lockstep`, :mod:`.realtime`,
:mod:`.vehicles`), :mod:`.process` (:class:`LeaderProcess` and ``main``), :mod:`.core` (the pure per-slot logic,
:class:`LeaderCore`), :mod:`.flight` (preflight, takeoff, landing, recovery of flying vehicles), :mod:`.tlog`.
"""
from .core import LeaderCore
from .flight import SetupError
from .process import LeaderProcess, main
from .tlog import Tlog, split_frames

__all__ = ["LeaderCore", "LeaderProcess", "SetupError", "Tlog", "main", "split_frames"]
