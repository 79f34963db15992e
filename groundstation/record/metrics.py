"""Per-slot metrics of a run, divergence detection and the run summary.

Error cost of slot t is ``||x(t) - r(t)||^2`` (= ||Sigma(t)|| for the rank-1 Sigma); the run's
average is over t = 1..T as in Definition 1.  A run whose cost exceeds ``divergence_factor *
max(cost(0), 1)`` or turns non-finite is stopped and reported as diverged with its growth rate
(least-squares slope of 10 log10 cost over the last half of its slots, dB/slot), never averaged.
"""
from __future__ import annotations

import math

import numpy as np

from swarm_scenario.schema import w_to_dbw

#: The growth rate of a diverging run is fitted over its last half, at most this many slots.
GROWTH_WINDOW = 200


def db_slope(cost: np.ndarray) -> float | None:
    """Least-squares slope of ``10 log10(cost)`` per slot, or None with fewer than 2 positive points."""
    ok = np.isfinite(cost) & (cost > 0)
    if ok.sum() < 2:
        return None
    t = np.nonzero(ok)[0].astype(float)
    y = 10.0 * np.log10(cost[ok])
    t = t - t.mean()
    denom = float(t @ t)
    return float(t @ (y - y.mean()) / denom) if denom > 0 else None


class SlotLog:
    """Preallocated per-slot arrays of one run."""

    def __init__(self, slots: int, followers: int, initial_cost: float, divergence_factor: float,
                 positions: bool = False):
        self.slots = slots
        self.followers = followers
        self.cost = np.full(slots + 1, np.nan)  # cost[0] = initial, cost[t+1] after slot t
        self.cost[0] = initial_cost
        self.delta = np.zeros((slots, followers), dtype=np.uint8)
        self.lost = np.zeros((slots, followers), dtype=np.uint8)
        self.power = np.zeros((slots, followers))
        self.theorem3 = np.full(slots, np.nan)
        self.lateness = np.full(slots, np.nan)  # real time: how late the leader's decision went out, s
        self.missed = np.zeros(slots, dtype=np.uint8)  # real time: the decision missed its slot
        self.step_lateness = np.full(slots, np.nan)  # real time: how late the followers' physics stepped, s
        self.completed = 0
        self.threshold = divergence_factor * max(initial_cost, 1.0)
        self.diverged_at: int | None = None
        # the followers' north and east (slots + 1, M, 2), row t + 1 after slot t (positions.csv), where kept
        self.position = np.full((slots + 1, followers, 2), np.nan) if positions else None

    def place(self, row: int, x: np.ndarray) -> None:
        """The followers' states (M, 9) after slot ``row - 1`` (row 0: the start): their north and east are kept
        where the log keeps positions."""
        if self.position is not None:
            self.position[row] = x[:, :2]

    def record(self, t: int, cost: float, delta: np.ndarray, lost: np.ndarray, power: np.ndarray,
               theorem3: float) -> bool:
        """Store slot ``t``; returns False when the run has diverged and must stop."""
        self.cost[t + 1] = cost
        self.delta[t] = delta
        self.lost[t] = lost
        self.power[t] = power
        self.theorem3[t] = theorem3
        self.completed = t + 1
        if not math.isfinite(cost) or cost > self.threshold:
            self.diverged_at = t + 1
            return False
        return True

    # -- summary ------------------------------------------------------------------------------
    def summary(self, status: str, budget: dict, inverse_alpha: float, alpha: float) -> dict:
        n = self.completed
        cost = self.cost[1: n + 1]
        delta = self.delta[:n].astype(float)
        power = self.power[:n]
        total_power = power.sum(axis=1)
        diverged = self.diverged_at is not None
        finite_cost = cost[np.isfinite(cost)]
        tx = self.delta[:n].astype(bool)
        lost_tx = (self.lost[:n].astype(bool) & tx).sum()
        avg_total = float(total_power.mean()) if n else 0.0
        per_follower_avg = power.mean(axis=0) if n else np.zeros(self.followers)
        out = {
            "status": "diverged" if diverged else status,
            "slots_completed": n,
            "slots_requested": self.slots,
            "initial_error_cost": float(self.cost[0]),
            "average_error_cost": None if (diverged or n == 0) else float(cost.mean()),
            "average_error_cost_until_stop": float(finite_cost.mean()) if finite_cost.size else None,
            "final_error_cost": float(cost[-1]) if n and np.isfinite(cost[-1]) else None,
            "trend_db_per_slot": db_slope(cost[n // 2:]) if n >= 4 else None,
            "divergence": {
                "diverged": diverged,
                "at_slot": self.diverged_at,
                "threshold": self.threshold,
                "growth_db_per_slot": db_slope(self.cost[n + 1 - min(GROWTH_WINDOW, (n + 1) // 2): n + 1])
                if diverged else None,
            },
            "transmission_rate": [float(v) for v in delta.mean(axis=0)] if n else [0.0] * self.followers,
            "transmission_rate_mean": float(delta.mean()) if n else 0.0,
            "lost_fraction_of_transmissions": float(lost_tx / tx.sum()) if tx.sum() else 0.0,
            "power": {
                "average_w": avg_total,
                "average_dbw": _dbw(avg_total),
                "peak_w": float(total_power.max()) if n else 0.0,
                "per_follower_average_w": [float(v) for v in per_follower_avg],
                "per_follower_peak_w": float(power.max()) if n else 0.0,
                "budget": budget,
                "within_average_budget": _within_average(budget, avg_total, per_follower_avg),
                "within_peak_budget": _within_peak(budget, total_power, power),
            },
            "timing": _timing(self.lateness[:n], self.missed[:n], self.step_lateness[:n]),
            "theorem3": {
                "reading": "identity matrices, minimal masks (docs/paper-notes.md)",
                "value_min": _nanfloat(np.nanmin(self.theorem3[:n])) if n else None,
                "value_max": _nanfloat(np.nanmax(self.theorem3[:n])) if n else None,
                "inverse_alpha": inverse_alpha,
                "alpha": alpha,
                "slots_condition_held": int(np.sum(self.theorem3[:n] < inverse_alpha)),
            },
        }
        return out


def _timing(lateness: np.ndarray, missed: np.ndarray, step: np.ndarray) -> dict:
    known = lateness[np.isfinite(lateness)]
    if not known.size:
        return {"clock": "lockstep or in-process", "deadline_misses": 0}
    out = {"clock": "realtime", "deadline_misses": int(missed.sum())}
    for name, values in (("leader_decision", known), ("slot_step", step[np.isfinite(step)])):
        if values.size:
            ms = values * 1e3
            out.update({f"{name}_lateness_ms_p50": float(np.percentile(ms, 50)),
                        f"{name}_lateness_ms_p99": float(np.percentile(ms, 99)),
                        f"{name}_lateness_ms_max": float(ms.max())})
    return out


def _nanfloat(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _dbw(w: float) -> float | None:
    v = w_to_dbw(w)
    return v if math.isfinite(v) else None


#: Relative tolerance of the budget checks: the float32 wire (run.wire_float32) perturbs the radiated power
#: by about 1e-7 relative to what the policy planned.
_TOL = 1e-6


def _within_average(budget: dict, avg_total: float, per_follower_avg: np.ndarray) -> bool | None:
    if budget.get("average_w") is None:
        return None
    cap = budget["average_w"] * (1 + _TOL)
    if budget["scope"] == "per_follower":
        return bool(np.all(per_follower_avg <= cap))
    return bool(avg_total <= cap)


def _within_peak(budget: dict, total_power: np.ndarray, power: np.ndarray) -> bool | None:
    if budget.get("peak_w") is None:
        return None
    cap = budget["peak_w"] * (1 + _TOL)
    if budget["scope"] == "per_follower":
        return bool(np.all(power <= cap))
    return bool(np.all(total_power <= cap))
