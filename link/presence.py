"""Who is on the fabric: one Zenoh liveliness token per lockstep participant.

    P/alive/leader           the leader
    P/alive/link/<side>      the channel emulator (side: both, leader or follower)
    P/alive/sim/<m>          the simulator process that hosts follower m (one token per follower it hosts)

A token goes when its process ends, is killed (kill -9: at once, the kernel closes its TCP links) or loses
its links for a Zenoh lease (a stalled process: ``transport.link.tx.lease``, 10 s by default).  A lockstep
wait for a participant whose token has gone ends at once, naming it, instead of running out its
``run.lockstep_timeout_s``: the leader drops a dead follower within milliseconds of its death, and a dead
leader or emulator stops the others as soon as they need it.  A participant never seen is no evidence:
only a token seen and then gone counts (a process that has not joined yet is waited for as before).

:class:`Presence` is the pure part (keys in, who has gone out); :func:`declare` and :func:`watch` are the
Zenoh shell.  A key that is not one of the above is counted as malformed and ignored.
"""
from __future__ import annotations

import time

ROLES = ("leader", "link", "sim")
#: How a wait names a participant that left (``Presence.why_gone``).
NAMES = {"leader": "the leader", "link": "the channel emulator", "sim": "a simulator"}
LINK_SIDES = ("both", "leader", "follower")


def key(prefix: str, role: str, ident: int | str | None = None) -> str:
    return f"{prefix}/alive/{role}" + ("" if ident is None else f"/{ident}")


class Presence:
    """The tokens seen under ``prefix/alive``: who is here, who has gone (with the monotonic time)."""

    def __init__(self, prefix: str, followers: int, notify=lambda: None):
        self.base = f"{prefix}/alive/"
        self.m = followers
        self.notify = notify
        self.here: set[tuple[str, object]] = set()
        self.left: dict[tuple[str, object], float] = {}
        self.since: dict[tuple[str, object], float] = {}  # when each one here was (last) seen arriving
        self.malformed = 0

    def parse(self, k: str) -> tuple[str, object] | None:
        if not k.startswith(self.base):
            return None
        parts = k[len(self.base):].split("/")
        if parts == ["leader"]:
            return ("leader", None)
        if len(parts) == 2 and parts[0] == "link" and parts[1] in LINK_SIDES:
            return ("link", parts[1])
        if len(parts) == 2 and parts[0] == "sim" and parts[1].isdigit() and 1 <= int(parts[1]) <= self.m:
            return ("sim", int(parts[1]))
        return None

    def update(self, k: str, alive: bool, now: float | None = None) -> None:
        who = self.parse(k)
        if who is None:
            self.malformed += 1
            return
        now = time.monotonic() if now is None else now
        if alive:
            if who not in self.here:
                self.since[who] = now
            self.here.add(who)
            self.left.pop(who, None)
        elif who in self.here:
            self.here.discard(who)
            self.left[who] = now
        self.notify()

    def present(self) -> frozenset:
        """Who is here now, a snapshot: ``here`` changes on Zenoh's thread, and a Python loop over it while it does
        raises "Set changed size during iteration" (seen: the leader's exit, 1 run of a suite); copying it is one
        C call under the GIL."""
        return frozenset(self.here)

    def gone(self, role: str, ident=None) -> bool:
        """True when ``role`` (``ident``: a follower, a link side; None for any) was here and has left."""
        return any(r == role and (ident is None or i == ident) for r, i in tuple(self.left))

    def why_gone(self, *roles: str) -> str | None:
        """"<who> left the Zenoh fabric" for the first of ``roles`` that has gone, else None (a ``gone=`` of
        :meth:`link.fabric.SlotBoard.wait`)."""
        return next((f"{NAMES[r]} left the Zenoh fabric" for r in roles if self.gone(r)), None)

    def on_sample(self, sample) -> None:
        """A liveliness subscriber's callback (Zenoh's thread): PUT = here, DELETE = gone."""
        import zenoh

        try:
            self.update(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        except Exception:  # a callback must never raise into Zenoh
            self.malformed += 1


def declare(session, prefix: str, role: str, ident=None):
    """This process's token: keep it (a token dropped is undeclared); it goes with :func:`link.fabric.undeclare`
    or with the process."""
    return session.liveliness().declare_token(key(prefix, role, ident))


def watch(session, presence: Presence):
    """Follow every token of the run, the ones already there first (history)."""
    import zenoh

    return session.liveliness().declare_subscriber(f"{presence.base}**",
                                                   zenoh.handlers.Callback(presence.on_sample, indirect=False),
                                                   history=True)
