"""The live view's shell on the fabric: it subscribes to a running run's prefix, as the collector does, and fills
a :class:`~groundstation.view.frames.ViewData` (the page reads it under :attr:`LiveSource.lock`).

Per slot t it takes the leader's delta (``P/clock/leader``), the radio's report (``P/radio``: power, losses), the
followers' true states after the slot (``P/states``), the emulator's CSI error (``P/csi_error``, ``||Hhat_m -
H_m||_F^2``), the leader's timing in real time (``P/timing``) and the run's control messages (``P/control``:
start, done, abort, lost, rejoin).  A slot is drawn once its delta, radio report and every (not lost)
follower's state are here; slots complete in any order, and a view that joins a run late starts at the first
slot it sees whole.  Nothing it receives can stop it: a sample it cannot decode is counted
(``status.malformed``) and dropped.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from link import fabric

from .frames import ViewData

#: Slots of per-follower history a live view keeps (the raster and trails need a few hundred).
LIVE_CAPACITY = 4096
#: How many slots behind the newest decision a follower's state may be before the status calls it stale.
STALE_SLOTS = 3


class LiveSource:
    """Fills ``data`` from the run's fabric (module docstring); :meth:`close` undeclares the subscriptions."""

    def __init__(self, session, prefix: str, data: ViewData, r0: np.ndarray, g: np.ndarray,
                 slot_s: float | None = None):
        self.data = data
        self.lock = threading.Lock()
        self.m = data.m
        self._r0, self._g = np.asarray(r0, dtype=float), np.asarray(g, dtype=float)
        self._delta: dict[int, np.ndarray] = {}
        self._radio: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._states: dict[int, dict[int, np.ndarray]] = {}
        self._last = np.full((self.m, 9), np.nan)  # each follower's last state: what a lost one keeps
        self._lost: dict[int, int] = {}  # follower (0-based) -> lost from this slot, until taken back
        self.state_row = np.full(self.m, -1)  # each follower's newest state row
        self.decided = -1  # the newest slot the leader decided
        self.slot_s = slot_s  # real time: the slot length (the lag is measured against the run's clock)
        self.t0: float | None = None  # real time: when slot 0 started (the leader's ``start``), epoch seconds
        self.rate_window: list[tuple[float, int]] = []  # (time, latest) for the slots-per-second estimate
        self._subs = [fabric.subscribe(session, f"{prefix}/{key}", cb) for key, cb in (
            ("clock/leader", self._on_delta), ("radio", self._on_radio), ("states", self._on_state),
            ("csi_error", self._on_csi_error), ("timing", self._on_timing), ("control", self._on_control),
            ("vehicles", self._on_vehicles))]

    def close(self) -> None:
        fabric.undeclare(self._subs)

    # -- samples ------------------------------------------------------------------------------
    def _guard(self, decode):
        """Decode a sample; a malformed one is counted and dropped (None)."""
        try:
            return decode()
        except (ValueError, IndexError, TypeError, KeyError):
            with self.lock:
                self.data.status.malformed += 1
            return None

    def _slotted(self, sample, decode, last: int):
        """``decode(payload)``, whose first field is a slot (or row) that must be in 0..``last``; None when
        malformed (counted)."""
        def checked():
            got = decode(sample.payload.to_bytes())
            if not 0 <= got[0] <= last:
                raise ValueError(f"slot {got[0]} outside the run (0..{last})")
            return got
        return self._guard(checked)

    def _on_delta(self, sample) -> None:
        got = self._slotted(sample, lambda b: fabric.decode_flags(b, self.m), self.data.slots - 1)
        if got is None:
            return
        slot, delta = got
        with self.lock:
            self.decided = max(self.decided, slot)
            if self.data.status.state == "waiting":
                self.data.status.state = "running"
            if not self.data.known[slot]:
                self._delta[slot] = delta.astype(np.uint8)
                self._try(slot)

    def _on_radio(self, sample) -> None:
        got = self._slotted(sample, lambda b: fabric.decode_radio(b, self.m), self.data.slots - 1)
        if got is None:
            return
        slot, power, lost = got
        with self.lock:
            if not self.data.known[slot]:
                self._radio[slot] = (power, lost.astype(np.uint8))
                self._try(slot)

    def _on_state(self, sample) -> None:
        def decode(payload):
            row, followers, x = fabric.decode_states(payload)
            if any(not 1 <= k <= self.m for k in followers):
                raise ValueError("follower out of range")
            return row, followers, x
        got = self._slotted(sample, decode, self.data.slots)
        if got is None:
            return
        row, followers, x = got
        with self.lock:
            for k, xk in zip(followers, x):
                self.state_row[k - 1] = max(self.state_row[k - 1], row)
            if row == 0:
                return
            if not self.data.known[row - 1]:
                got_states = self._states.setdefault(row, {})
                for k, xk in zip(followers, x):
                    got_states[k - 1] = xk
                self._try(row - 1)

    def _on_csi_error(self, sample) -> None:
        got = self._slotted(sample, lambda b: fabric.decode_values(b, self.m), self.data.slots - 1)
        if got is not None:
            with self.lock:
                self.data.set_csi_error(*got)

    def _on_timing(self, sample) -> None:
        got = self._slotted(sample, fabric.decode_timing, self.data.slots - 1)
        if got is not None and got[2]:  # (slot, lateness, missed)
            with self.lock:
                self.data.status.missed += 1

    def _on_vehicles(self, sample) -> None:
        states = self._guard(lambda: fabric.decode_vehicles(sample.payload.to_bytes()))
        if states is not None:
            with self.lock:
                self.data.status.modes = {k: f"{mode or '?'}{', armed' if armed else ', disarmed'}"
                                          for k, (mode, armed) in states.items()}

    def _on_control(self, sample) -> None:
        msg = self._guard(lambda: fabric.decode_control(sample.payload.to_bytes()))
        if msg is None:
            return
        with self.lock:
            st = self.data.status
            kind = msg["kind"]
            if kind == "start":
                if st.state == "waiting":
                    st.state = "running"
                self.t0 = float(msg.get("t0", 0.0)) or None
            elif kind == "done":
                st.state = "done"
            elif kind == "abort":
                st.state = "aborted: " + (msg.get("reason") or msg.get("who") or "")[:120]
            elif kind in ("lost", "rejoin") and 1 <= msg["follower"] <= self.m:
                k = msg["follower"] - 1
                if kind == "lost":
                    self._lost.setdefault(k, msg["slot"])
                    st.lost_followers[msg["follower"]] = msg["slot"]
                else:
                    self._lost.pop(k, None)
                    st.lost_followers.pop(msg["follower"], None)
                for t in sorted(self._delta):
                    self._try(t)

    # -- assembly -----------------------------------------------------------------------------
    def _try(self, t: int) -> None:
        """Draw slot t if its parts are all here (caller holds the lock)."""
        if t not in self._delta or t not in self._radio:
            return
        states = self._states.get(t + 1, {})
        frozen = {k for k, at in self._lost.items() if at <= t + 1}
        if any(k not in states for k in range(self.m) if k not in frozen):
            return
        x = np.array([self._last[k] if k in frozen else states[k] for k in range(self.m)])
        self._last = x
        r = self._target(t + 1)
        err = x - r
        d = self.data
        power, lost = self._radio.pop(t)
        d.set_slot(t, self._delta.pop(t), lost, power)
        d.set_position(t + 1, x[:, :2], float(np.sum(err * err)))
        self._states.pop(t + 1, None)
        d.complete(t)
        for old in [s for s in self._delta if s < t - 64]:  # parts of slots that will never complete
            self._delta.pop(old, None)
        for old in [s for s in self._radio if s < t - 64]:
            self._radio.pop(old, None)
        for old in [s for s in self._states if s < t - 64]:
            self._states.pop(old, None)

    def _target(self, row: int) -> np.ndarray:
        """``r(row) = G^row r(0)`` (M, 9)."""
        return self._r0 @ np.linalg.matrix_power(self._g, row).T

    # -- what the status line adds ------------------------------------------------------------
    def stale(self) -> list[int]:
        """Followers (1-based, not lost) whose newest state is more than :data:`STALE_SLOTS` behind the newest
        decision (caller holds the lock)."""
        if self.decided < 0:
            return []
        return [k + 1 for k in range(self.m) if k not in self._lost and self.state_row[k] < self.decided - STALE_SLOTS]

    def lag_s(self) -> float | None:
        """Real time: how far the newest complete slot the page has is behind the run's clock (seconds from
        that slot's end to now; None in lockstep or before the start).  Caller holds the lock."""
        if self.slot_s is None or self.t0 is None or self.data.latest < 0:
            return None
        return time.time() - (self.t0 + (self.data.latest + 1) * self.slot_s)

    def rate(self) -> float:
        """Slots per second over the last few seconds (caller holds the lock)."""
        now = time.monotonic()
        self.rate_window.append((now, self.data.latest))
        while len(self.rate_window) > 2 and now - self.rate_window[0][0] > 3.0:
            self.rate_window.pop(0)
        (t0, s0), (t1, s1) = self.rate_window[0], self.rate_window[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 else 0.0
