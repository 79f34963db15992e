"""Constants of the scenario schema (the paper's dimensions, the bounds the math can hold) and dB conversions."""
from __future__ import annotations

import math
import re


#: Receive antennas per follower: the nine fields of SET_POSITION_TARGET_LOCAL_NED.
N_R = 9
#: State dimension per follower: position, velocity, angular rate (3 each).
STATE_DIM = 9

#: Policies the leader can run (see ``groundstation.policies``).
POLICIES = ("paper", "semantic", "periodic_pid", "triggered_pid", "triggered_lqr", "idle", "semantic_riccati", "csi_lqr",
            "reference")
#: ``leader.policy`` of a policy of one's own, named by ``leader.user.object`` (``module:Class``; docs/api.md).
USER_POLICY = "user"
#: What ``leader.policy`` may be: the built-in policies and a user's.
LEADER_POLICIES = POLICIES + (USER_POLICY,)


#: What a name (run, sweep, trade-off) may be: it becomes a folder name and part of a Zenoh key expression.
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
#: Bounds of the unbounded-looking keys, from what the math holds in float64: squares and products of these stay
#: finite (error costs, Riccati and Lyapunov sums, theorem 1's ||A||^2); beyond them a run only overflows.
BIG = 1e12
BIG_GAIN = 1e6  # scales of A, B and G: ||A||^2 is formed at set-up
SMALL = 1e-12  # least weight or scale that is divided by
#: At most this many follower-slots in one run: its per-slot tables (delta, lost, power) take 10 bytes each.
MAX_FOLLOWER_SLOTS = 100_000_000
#: At most this many numbers in one slot's CSI estimate (M x 9 x N_t float64, published on Zenoh each slot).
MAX_CSI_ENTRIES = 9_000_000


#: No slot's time_boot_ms (t * slot_ms) may reach this: uint32 milliseconds, and the leader's keep-alive setpoints
#: carry it (mavwire.px4.KEEPALIVE_STAMP).
TIME_BOOT_MS_END = 0xFFFFFFFF


def dbw_to_w(dbw: float) -> float:
    """Convert decibel-watts to watts."""
    return 10.0 ** (dbw / 10.0)


def w_to_dbw(w: float) -> float:
    """Convert watts to decibel-watts (``-inf`` for 0 W)."""
    return 10.0 * math.log10(w) if w > 0 else -math.inf
