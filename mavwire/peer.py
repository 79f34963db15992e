"""Which UDP address speaks for a MAVLink identity: bound once, never re-pointed by a stranger (sans I/O).

A datagram socket hears whoever sends to it.  A ground station (or a channel emulator) that answers "the
peer it last heard" can be diverted by one stray datagram, or steered by one spoofed HEARTBEAT: its replies
go to the sender from then on.  :class:`PeerBinding` is the rule instead, for one identity (a vehicle's
system id on a leader's listen port, the leader or a follower on an emulator port):

- the identity's address is the one it was **discovered** at (the first valid claim), the port plan's
  ``default`` (where PX4 SITL instance i sends from), or the one **configured** (``fixed``: a ``udpout``
  remote, which nothing else ever replaces);
- a datagram from that address is the peer's own: it is always admitted (its garbage is the receiver's to
  count as malformed);
- a datagram from another address is a **claim**.  It is followed - the peer moves there - only when it is
  *valid* (every byte of it decodes into frames from the expected system and component, signed with the key
  when signing is on: the caller says so) and either it comes from the ``default`` address the binding
  started with (the port plan's own peer takes its place back), or the bound address is not that default
  one confirmed and has been silent for ``rebind_after_s`` (a vehicle that rebooted behind a router that
  picked another port).  A default that has not spoken yet counts as heard when the binding was made
  (``opened_at``): a stranger cannot take its place in the moment before it speaks.  The default address,
  once it has spoken, is never replaced.  Any other claim is a *conflict*: counted per address, reported once per
  address, and ignored.

Time is an argument (``now``, seconds on any monotonic clock).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

#: How long the bound address must have been silent before a valid claim from elsewhere is followed [s]
#: (``swarm_sim.udp_shell.RELEARN_S`` is the followers' side of the same rule).
REBIND_AFTER_S = 5.0

ADMIT = "admit"  # from the bound address
MOVED = "moved"  # a valid claim followed: the peer is now at the new address
CONFLICT = "conflict"  # ignored


@dataclass
class PeerBinding:
    """The address one MAVLink identity answers at (see the module docstring)."""

    default: tuple | None = None  # the port plan's peer, or None (discovered)
    fixed: bool = False  # the default is configured: never moved
    rebind_after_s: float = REBIND_AFTER_S
    address: tuple | None = None
    opened_at: float = -math.inf  # when the binding was made (a default not heard yet counts as heard then)
    heard_at: float = -math.inf  # when the bound address last spoke
    conflicts: Counter = field(default_factory=Counter)  # address -> claims ignored
    moves: int = 0
    _confirmed: bool = False

    def __post_init__(self):
        if self.address is None:
            self.address = self.default
        if self.default is not None:
            self.heard_at = max(self.heard_at, self.opened_at)

    def claim(self, addr: tuple, now: float, valid: bool) -> str:
        """A datagram from ``addr`` at ``now`` (``valid``: see the module docstring): ADMIT, MOVED or CONFLICT."""
        if addr == self.address:
            self.heard_at = now
            self._confirmed = self._confirmed or (addr == self.default and valid)
            return ADMIT
        if valid and not self.fixed and (addr == self.default or (
                not self._confirmed and now - self.heard_at >= self.rebind_after_s)):
            self.address, self.heard_at = addr, now
            self._confirmed = addr == self.default
            self.moves += 1
            return MOVED
        self.conflicts[addr] += 1
        return CONFLICT

    @property
    def conflicts_total(self) -> int:
        return sum(self.conflicts.values())

    def first_conflict(self, addr: tuple) -> bool:
        """Whether the last conflict was the first from ``addr`` (what is worth a log line)."""
        return self.conflicts[addr] == 1


def address_text(addr) -> str:
    return f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) and len(addr) >= 2 else str(addr)


__all__ = ["ADMIT", "CONFLICT", "MOVED", "PeerBinding", "REBIND_AFTER_S", "address_text"]
