"""Discovery and bring-up: every follower heard, then PX4's order: stream setpoints, OFFBOARD, arm, each verified by
COMMAND_ACK and heartbeat (with retries).
"""
from __future__ import annotations

import math
import time

from link import fabric
from mavwire import px4
from mavwire.codec import mav

from .flight import SetupError


class BringUp:
    """Discovery and bring-up of the followers (a mixin of :class:`~.process.LeaderProcess`)."""

    def _wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate():
                    return True
            if self.board.aborted is not None:
                raise fabric.Aborted(self.board.aborted)
            time.sleep(0.01)
        return False

    def discover(self) -> None:
        c = self.sc.leader.connection
        views = self.core.views
        if not self._wait(lambda: all(math.isfinite(v.heartbeat_at) for v in views), c.discovery_timeout_s):
            missing = [v.sysid for v in views if not math.isfinite(v.heartbeat_at)]
            raise SetupError(f"no heartbeat from follower(s) {missing} within {c.discovery_timeout_s:g} s"
                             + self._signing_hint())
        print(f"leader: {self.m} followers discovered", file=self.out, flush=True)

    def _signing_hint(self) -> str:
        """What signing refused so far, for an error message ("" without signing)."""
        if self.signing is None:
            return ""
        st = self.signing.stats
        hint = f"; signing: {st.good} frames verified, {st.rejected} rejected ({st.bad_signature} bad signature, " \
               f"{st.unsigned_rejected} unsigned, {st.replayed} replayed, {st.stale} stale)"
        if st.bad_signature:
            hint += " - signed with another key: do all processes have the scenario's key?"
        elif st.unsigned_rejected:
            hint += " - the followers do not sign: is [signing] enabled for them?"
        return hint

    def _stream(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with self.lock:
                for k in range(self.m):
                    self.send(k, self.core.keepalive(k))
            time.sleep(0.05)

    def _command_all(self, build, command: int, what: str, done) -> None:
        """Send a command to every follower until each ACKs ACCEPTED, then wait for ``done(view)``.

        A follower without an ACK gets the command again after ``command_timeout_s``; the heartbeat
        that confirms the change may take a heartbeat period (1 s) longer.
        """
        c = self.sc.leader.connection
        acked: set[int] = set()
        for attempt in range(c.command_retries + 1):
            for k in range(self.m):
                if k not in acked:
                    with self.lock:
                        self.send(k, build(k))
            deadline = time.monotonic() + c.command_timeout_s
            while time.monotonic() < deadline and len(acked) < self.m:
                with self.lock:
                    acked |= {k for k in range(self.m) if self.core.views[k].acks.get(command) == mav.MAV_RESULT_ACCEPTED}
                self._keep_streaming()
            if len(acked) == self.m:
                break
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            with self.lock:
                pending = [k for k in range(self.m) if k not in acked or not done(self.core.views[k])]
            if not pending:
                return
            self._keep_streaming()
        results = {k + 1: self.core.views[k].acks.get(command) for k in pending}
        raise SetupError(f"{what} failed for follower(s) {sorted(results)} (last ACK results {results})")

    def _keep_streaming(self) -> None:
        """One round of keep-alive setpoints (the offboard stream must not stop), then a short sleep."""
        for k in range(self.m):
            with self.lock:
                self.send(k, self.core.keepalive(k))
        time.sleep(0.05)

    def bring_up(self) -> None:
        """Stream, OFFBOARD, arm, verified by ACK and heartbeat (PX4's order)."""
        self._stream(self.sc.leader.connection.stream_before_offboard_s)
        self._command_all(lambda k: self.core.set_mode(k, px4.FlightMode.OFFBOARD), mav.MAV_CMD_DO_SET_MODE,
                          "OFFBOARD", lambda v: v.in_offboard)
        self._command_all(lambda k: self.core.command(k, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
                          mav.MAV_CMD_COMPONENT_ARM_DISARM, "arming", lambda v: v.armed and v.in_offboard)
        print(f"leader: {self.m} followers armed in OFFBOARD", file=self.out, flush=True)
