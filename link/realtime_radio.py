"""The channel emulator's radio in real time (``run.clock = "realtime"``, the follower side): slots begin on the
wall clock, and each setpoint is radiated through the slot's channel as it arrives (:class:`RealtimeRadio`)."""
from __future__ import annotations

import math
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from swarm_scenario.draw_source import scenario_draws

from . import fabric
from .slot_radio import FIELDS, SlotRadio

if TYPE_CHECKING:
    from .emulator import Emulator


class RealtimeRadio:
    """The radio in real time: each slot begins on the wall clock; frames are radiated as they arrive.

    A setpoint is radiated in the slot it arrives in (a late one lands in the next slot: counted); with
    noise in every slot, a follower that received nothing by the end of a slot gets the noise alone.
    """

    def __init__(self, emu: Emulator, t0: float):
        self.emu = emu
        self.t0 = t0
        self.slot_s = emu.sc.run.slot_ms / 1000.0
        self.radio = SlotRadio(emu.sc.channel, emu.m, hold=emu.sc.swarm.model != "paper")
        self.lock = threading.Lock()
        self.slot = -1
        self.power = np.zeros(emu.m)
        self.lost = np.zeros(emu.m, dtype=bool)
        self.sent = np.zeros(emu.m, dtype=bool)
        self.late = 0

    def frame(self, m: int, msg, u: np.ndarray | None = None) -> None:
        """Setpoint ``msg`` for follower m, with the transmit vector ``u`` that came beside it (or None)."""
        emu = self.emu
        with self.lock:
            if self.slot < 0:  # before the first slot, as before the run: passed through
                emu.counters[m]["setpoints before the first slot passed through"] += 1
                data = bytes(msg.get_msgbuf())
            else:
                data = self._radiate(m, msg, u)
            # under the lock: signed timestamps leave in order
            sent = data is not None and emu._ports[("follower", m)].send(data)
        if sent:
            emu.counters[m]["follower frames out"] += 1

    def _radiate(self, m: int, msg, u: np.ndarray | None) -> bytes | None:
        """Setpoint ``msg`` for follower m through this slot's channel (its transmit vector ``u`` radiated, or
        without one its fields zero-forced): the frame the follower receives, or None if the channel lost it
        (the caller holds the lock)."""
        emu = self.emu
        stamp_slot = int(round(msg.time_boot_ms / emu.sc.run.slot_ms))
        if stamp_slot < self.slot:
            self.late += 1
            emu.counters[m]["late setpoints (next slot)"] += 1
        s_m = np.array([getattr(msg, f) for f in FIELDS], dtype=float)
        if u is None:
            emu.counters[m]["setpoints zero-forced (no transmit vector)"] += 1
        uhat, power, lost = self.radio.deliver_one(m - 1, s_m, u)
        self.power[m - 1] += power
        if lost:
            self.lost[m - 1] = True
            emu.counters[m]["dropped by channel"] += 1
            return None
        self.sent[m - 1] = True
        return emu._frame(m, self.slot, uhat, msg)

    def _close_slot(self) -> None:
        emu = self.emu
        t = self.slot
        noise_frames = []
        with self.lock:
            if self.radio.noise_always:
                for k in np.nonzero(~self.sent)[0]:
                    noise_frames.append((int(k) + 1, emu._frame(int(k) + 1, t, self.radio.noise_only(int(k)), None)))
                    self.sent[k] = True
            report = (fabric.encode_radio(t, self.power, self.lost), fabric.encode_flags(t, self.sent))
            for m, data in noise_frames:  # under the lock: signed timestamps leave in order
                emu._ports[("follower", m)].send(data)
        emu._pubs["radio"].put(report[0])
        emu._pubs["clock/link"].put(report[1])

    def run(self, slots: int) -> None:
        emu = self.emu
        draws = scenario_draws(emu.sc, streams=("fading", "pilot_noise", "channel_noise", "loss_uniform"))
        # an emulator (re)started into a running run joins at the current slot; the slots it missed are
        # drawn and discarded, so that every slot's channel is the one the first emulator would have drawn
        late = time.time() - self.t0  # more than a second: restarted (a slow start only begins late)
        first = min(slots, math.ceil(late / self.slot_s)) if late > 1.0 else 0
        if first:
            print(f"link: joining a running run at slot {first}", flush=True)
        for t in range(slots):
            if t < first:
                for n in ("fading", "pilot_noise", "channel_noise", "loss_uniform"):
                    draws.take(n, t)
                continue
            boundary = self.t0 + t * self.slot_s
            delay = boundary - time.time()
            if delay > 0:
                time.sleep(delay)
            if emu.board.aborted is not None:
                raise fabric.Aborted(emu.board.aborted)
            d = [draws.take(n, t) for n in ("fading", "pilot_noise", "channel_noise", "loss_uniform")]
            if self.slot >= 0:
                self._close_slot()
            with self.lock:
                hhat = self.radio.begin_realtime(*d)
                err = self.radio.csi_error_norms()
                self.slot = t
                self.power = np.zeros(emu.m)
                self.lost = np.zeros(emu.m, dtype=bool)
                self.sent = np.zeros(emu.m, dtype=bool)
            emu._pubs["csi"].put(fabric.encode_csi(t, hhat))
            emu._pubs["csi_error"].put(fabric.encode_values(t, err))
        time.sleep(max(0.0, self.t0 + slots * self.slot_s - time.time()))
        self._close_slot()
