"""What the live view draws, as arrays: a run's slots so far and the decimated frame the page shows of them.

Pure (no Bokeh, no Zenoh, no clock): :class:`ViewData` holds what is known of a run, slot by slot, from a live
fabric (:mod:`groundstation.view.live`) or a results folder (:mod:`groundstation.view.folder`), and
:func:`build_frame` turns it into the few hundred numbers per plot a browser can redraw several times a second
whatever the run's pace and size.  Decimation, not a slower run, is how the page keeps up:

- the error cost and the power are at most :data:`SERIES_POINTS` points over the whole run (each the mean of
  its bucket of slots, the peak power the bucket's maximum);
- the delta raster and the per-follower channel panel cover the last :data:`WINDOW` slots;
- the formation shows each follower's position and target at the frame's slot and a trail of its last
  :data:`TRAIL` positions.

Shapes, for M followers and T slots: ``cost`` (T + 1), ``power_total``, ``tx_total``, ``known`` (T); per
follower, in a ring of C rows (C = T + 1 for a results folder): ``delta``, ``lost``, ``power``, ``csi_error``
(C, M) and ``position``, ``target`` (C, M, 2) (north, east; row 0 is the start, row t + 1 after slot t, as
``slots.csv``).  Unknown entries are NaN (a view that joined a run late has no earlier slots).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SERIES_POINTS = 600  # points per time series on the page
WINDOW = 200  # slots of the delta raster and of the per-follower channel panel
TRAIL = 40  # positions per trail


@dataclass
class Status:
    """What the status line says besides the slot."""

    name: str = ""
    policy: str = ""
    state: str = "waiting"  # waiting, running, completed, interrupted, diverged, failed, ...
    lost_followers: dict = field(default_factory=dict)  # follower (1-based) -> slot
    missed: int = 0  # real time: decisions that missed their slot
    malformed: int = 0  # samples the view could not decode
    modes: dict = field(default_factory=dict)  # follower (1-based) -> "MODE, armed" when vehicles fly


class ViewData:
    """A run's per-slot arrays as far as they are known (module docstring for the shapes).

    The run-long series (``cost``, ``power_total``, ``tx_total``, ``known``) are kept whole; the per-follower
    arrays (``delta``, ``lost``, ``power``, ``csi_error``, ``position``, ``target``) in a ring of ``capacity``
    rows (slot t at row t % capacity): a live view of a long run holds its last slots only, a results folder
    (capacity None: the whole run) all of them.  Write slot t with :meth:`set_slot` and the state after it with
    :meth:`set_position`, then :meth:`complete`.
    """

    def __init__(self, slots: int, followers: int, r0: np.ndarray, target_step, budget: dict,
                 capacity: int | None = None):
        self.slots, self.m = slots, followers
        self.cap = slots + 1 if capacity is None else min(slots + 1, max(int(capacity), WINDOW + TRAIL + 2))
        c = self.cap
        self.cost = np.full(slots + 1, np.nan)
        self.power_total = np.full(slots, np.nan)
        self.tx_total = np.zeros(slots, dtype=np.int32)
        self.known = np.zeros(slots, dtype=bool)  # the slot is complete (decision, radio report, states)
        self.delta = np.zeros((c, followers), dtype=np.uint8)
        self.lost = np.zeros((c, followers), dtype=np.uint8)
        self.power = np.full((c, followers), np.nan)
        self.csi_error = np.full((c, followers), np.nan)
        self.position = np.full((c, followers, 2), np.nan)
        self.target = np.full((c, followers, 2), np.nan)
        self._r = np.asarray(r0, dtype=float)
        self._r_row = 0  # the target row ``_r`` is at
        self._step = target_step
        self.target[0] = self._r[:, :2]
        self.budget = budget
        self.latest = -1  # the last complete slot
        self.first: int | None = None  # the first complete slot (a view that joined late has none before)
        self.status = Status()
        self.has_positions = True  # False: a results folder without positions.csv

    def set_slot(self, t: int, delta, lost, power) -> None:
        """Slot t's decision and radio report (each (M,))."""
        i = t % self.cap
        self.delta[i], self.lost[i], self.power[i] = delta, lost, power
        self.power_total[t] = float(np.sum(power))
        self.tx_total[t] = int(np.sum(delta))

    def set_position(self, row: int, north_east: np.ndarray, cost: float) -> None:
        """The followers' north and east (M, 2) and the error cost after slot ``row - 1`` (row 0: the start)."""
        self.position[row % self.cap] = north_east
        self.cost[row] = cost

    def set_csi_error(self, t: int, err: np.ndarray) -> None:
        """``||Hhat_m - H_m||_F^2`` of slot t (M,)."""
        self.csi_error[t % self.cap] = err

    def complete(self, t: int) -> None:
        """Slot t is whole: its decision, radio report and the states after it."""
        self.known[t] = True
        self.latest = max(self.latest, t)
        self.first = t if self.first is None else min(self.first, t)
        self.targets_to(t + 1)

    def targets_to(self, row: int) -> None:
        """Step the targets (``r(t + 1) = G r(t)``) up to ``row``."""
        while self._r_row < row:
            self._r = self._step(self._r)
            self._r_row += 1
            self.target[self._r_row % self.cap] = self._r[:, :2]

    def rows(self, arr: np.ndarray, a: int, b: int) -> np.ndarray:
        """Rows ``a .. b-1`` of a ring array, oldest first (``b - a`` at most its capacity)."""
        if b - a > self.cap:
            raise ValueError(f"rows {a}..{b} exceed the ring of {self.cap}")
        return arr[np.arange(a, b) % self.cap]

    def held(self, a: int, b: int) -> int:
        """The first row at or after ``a`` that the ring still holds when row ``b - 1`` is its newest."""
        return max(a, b - self.cap)


def decimate(values: np.ndarray, points: int = SERIES_POINTS, how: str = "mean") -> tuple[np.ndarray, np.ndarray]:
    """``values`` (n,) as at most ``points`` buckets of consecutive entries: (bucket centre index, its mean or
    max, NaNs ignored; a bucket of NaNs only is NaN)."""
    n = len(values)
    if n <= points:
        return np.arange(n, dtype=float), np.asarray(values, dtype=float)
    size = -(-n // points)
    k = -(-n // size)
    pad = np.full(k * size, np.nan)
    pad[:n] = values
    blocks = pad.reshape(k, size)
    finite = np.isfinite(blocks)
    count = finite.sum(axis=1)
    if how == "max":
        y = np.where(count > 0, np.max(np.where(finite, blocks, -np.inf), axis=1), np.nan)
    else:
        y = np.where(count > 0, np.sum(np.where(finite, blocks, 0.0), axis=1) / np.maximum(count, 1), np.nan)
    x = np.minimum(np.arange(k) * size + (size - 1) / 2, n - 1)
    return x, y


def build_frame(data: ViewData, upto: int | None = None, *, window: int = WINDOW, trail: int = TRAIL,
                points: int = SERIES_POINTS) -> dict:
    """The page's frame at slot ``upto`` (default: the last complete slot), every array small.  Keys: ``slot``
    (last slot shown, -1 before any), ``formation`` (n, e, target n and e per follower), ``trails`` (lists of n
    and e per follower), ``raster`` (M x window image of delta: 1 sent, 0.5 sent and lost, 0 not sent, NaN
    unknown; ``raster_x0`` its first slot), ``followers_panel`` (per follower over the window: transmissions,
    losses, mean CSI error in dB, mean power), ``cost`` and ``power`` series (slot, value), ``budget`` lines,
    ``rate`` (transmissions per follower and slot so far) and ``status``."""
    last = data.latest if upto is None else min(int(upto), data.latest)
    m = data.m
    n = last + 1  # slots shown: 0 .. last; the position row after slot ``last`` is n
    newest = data.latest + 1  # the newest row the ring holds
    row = max(n, 0)
    pos = data.rows(data.position, row, row + 1)[0] if row >= data.held(0, newest + 1) else np.full((m, 2), np.nan)
    data.targets_to(row)
    tgt = data.rows(data.target, row, row + 1)[0] if row >= data.held(0, data._r_row + 1) else np.full((m, 2), np.nan)
    a = data.held(max(0, row - trail + 1), newest + 1)
    track = data.rows(data.position, a, row + 1) if a <= row else np.full((0, m, 2), np.nan)

    w0 = max(0, n - window)
    h0 = data.held(w0, newest)
    image = np.full((m, window), np.nan)
    tx = np.zeros(m)
    lost = np.zeros(m)
    csi_db = np.full(m, np.nan)
    power_f = np.full(m, np.nan)
    counted = 0
    if n > h0:
        known = data.known[h0:n]
        delta = data.rows(data.delta, h0, n)
        lost_w = data.rows(data.lost, h0, n)
        sent = delta.T.astype(float)
        sent[(lost_w.T > 0) & (sent > 0)] = 0.5
        sent[:, ~known] = np.nan
        image[:, h0 - w0: n - w0] = sent
        tx = delta[known].sum(axis=0).astype(float)
        lost = (lost_w[known] & delta[known]).sum(axis=0).astype(float)
        csi = _nanmean(data.rows(data.csi_error, h0, n)[known], axis=0)
        with np.errstate(divide="ignore"):
            csi_db = np.where(csi > 0, 10 * np.log10(np.where(csi > 0, csi, 1.0)), np.nan)
        power_f = _nanmean(data.rows(data.power, h0, n)[known], axis=0)
        counted = int(known.sum())

    cx, cy = decimate(data.cost[: row + 1], points)
    total = np.where(data.known[:max(n, 0)], data.power_total[:max(n, 0)], np.nan)
    px, py = decimate(total, points)
    _, ppk = decimate(total, points, how="max")
    rx, ry = decimate(_running_mean(total), points)
    scale = m if data.budget.get("scope") == "per_follower" else 1
    avg, peak = data.budget.get("average_w"), data.budget.get("peak_w")
    done = data.known[:max(n, 0)]
    rate = float(data.tx_total[:max(n, 0)][done].sum() / (done.sum() * m)) if done.any() else float("nan")
    return {
        "slot": last,
        "slots": data.slots,
        "followers": m,
        "formation": {"n": pos[:, 0], "e": pos[:, 1], "tn": tgt[:, 0], "te": tgt[:, 1],
                      "follower": np.arange(1, m + 1)},
        "trails": {"n": [track[:, k, 0] for k in range(m)], "e": [track[:, k, 1] for k in range(m)]},
        "raster": image,
        "raster_x0": w0,
        "followers_panel": {"follower": np.arange(1, m + 1), "tx": tx, "lost": lost, "csi_db": csi_db,
                            "power": power_f, "window": counted},
        "cost": (cx, cy),
        "power": (px + 0.5, py, ppk),  # slot t's power is spent during slot t: drawn at its middle
        "power_running": (rx + 0.5, ry),
        "budget": {"average_w": None if avg is None else avg * scale, "peak_w": None if peak is None else peak * scale},
        "rate": rate,
        "first": data.first,
        "status": data.status,
    }


def _nanmean(a: np.ndarray, axis: int) -> np.ndarray:
    finite = np.isfinite(a)
    count = finite.sum(axis=axis)
    return np.where(count > 0, np.sum(np.where(finite, a, 0.0), axis=axis) / np.maximum(count, 1), np.nan)


def _running_mean(values: np.ndarray) -> np.ndarray:
    """The mean of the finite entries so far at each entry (NaN before the first)."""
    finite = np.isfinite(values)
    count = np.cumsum(finite)
    total = np.cumsum(np.where(finite, values, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)
