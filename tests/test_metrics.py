"""groundstation.record.metrics: the slot log and the run summary, every field against values worked out by hand.

A 4-slot log of 2 followers (costs, deltas, losses, powers, Theorem 3 values and real-time timings chosen so that
every average, rate, percentile and budget flag is a round number), and the summary's edge cases.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.record.metrics import GROWTH_WINDOW, SlotLog, db_slope

NO_BUDGET = {"scope": "total", "average_w": None, "peak_w": None}


def four_slots(slots=4):
    log = SlotLog(slots, 2, 10.0, 1e6)
    rows = [  # cost, delta, lost, power, theorem3
        (1.0, (1, 1), (0, 1), (0.5, 1.5), 1.0),
        (2.0, (1, 0), (0, 0), (1.0, 0.0), 0.5),
        (3.0, (0, 1), (0, 0), (0.0, 2.0), 1.0),
        (6.0, (1, 1), (1, 0), (0.5, 0.5), 0.25),
    ]
    for t, (cost, delta, lost, power, th3) in enumerate(rows):
        assert log.record(t, cost, np.array(delta), np.array(lost), np.array(power), th3)
    return log


def test_the_log_holds_what_was_recorded():
    log = four_slots()
    assert log.completed == 4 and log.diverged_at is None and log.threshold == 1e7  # 1e6 * max(10, 1)
    np.testing.assert_array_equal(log.cost, [10.0, 1.0, 2.0, 3.0, 6.0])
    np.testing.assert_array_equal(log.delta, [[1, 1], [1, 0], [0, 1], [1, 1]])
    np.testing.assert_array_equal(log.lost, [[0, 1], [0, 0], [0, 0], [1, 0]])
    np.testing.assert_array_equal(log.power, [[0.5, 1.5], [1.0, 0.0], [0.0, 2.0], [0.5, 0.5]])
    np.testing.assert_array_equal(log.theorem3, [1.0, 0.5, 1.0, 0.25])


def test_summary_of_a_completed_run_field_by_field():
    s = four_slots().summary("completed", {"scope": "total", "average_w": 1.5, "peak_w": 2.0}, 0.5, 2.0)
    assert s["status"] == "completed" and s["slots_completed"] == 4 and s["slots_requested"] == 4
    assert s["initial_error_cost"] == 10.0 and s["average_error_cost"] == 3.0  # (1 + 2 + 3 + 6) / 4
    assert s["average_error_cost_until_stop"] == 3.0 and s["final_error_cost"] == 6.0
    assert s["trend_db_per_slot"] == pytest.approx(10 * math.log10(2.0))  # last half: 3 -> 6 in one slot
    assert s["divergence"] == {"diverged": False, "at_slot": None, "threshold": 1e7, "growth_db_per_slot": None}
    assert s["transmission_rate"] == [0.75, 0.75] and s["transmission_rate_mean"] == 0.75
    assert s["lost_fraction_of_transmissions"] == pytest.approx(2 / 6)  # 2 of the 6 transmissions
    p = s["power"]
    # per slot totals 2.0, 1.0, 2.0, 1.0: average 1.5 W = 1.7609 dBW, peak 2.0 (slot), 2.0 (one follower)
    assert p["average_w"] == 1.5 and p["average_dbw"] == pytest.approx(10 * math.log10(1.5))
    assert p["peak_w"] == 2.0 and p["per_follower_peak_w"] == 2.0
    assert p["per_follower_average_w"] == [0.5, 1.0]
    assert p["budget"] == {"scope": "total", "average_w": 1.5, "peak_w": 2.0}
    assert p["within_average_budget"] is True and p["within_peak_budget"] is True  # both exactly at the budget
    assert s["timing"] == {"clock": "lockstep or in-process", "deadline_misses": 0}
    th = s["theorem3"]
    assert (th["value_min"], th["value_max"], th["inverse_alpha"], th["alpha"]) == (0.25, 1.0, 0.5, 2.0)
    assert th["slots_condition_held"] == 1  # only 0.25 is below 1/alpha = 0.5
    assert "identity matrices" in th["reading"]


def test_theorem3_counts_the_slots_strictly_below_one_over_alpha():
    s = four_slots().summary("completed", NO_BUDGET, 0.6, 1 / 0.6)  # 0.25 and 0.5 are below 0.6
    assert s["theorem3"]["slots_condition_held"] == 2
    s = four_slots().summary("completed", NO_BUDGET, 0.5, 2.0)  # 0.5 is not strictly below 0.5
    assert s["theorem3"]["slots_condition_held"] == 1


@pytest.mark.parametrize("scope, average, peak, within_avg, within_peak", [
    ("total", 1.5 / (1 + 2e-6), None, False, None),  # the average 1.5 is just above the budget (tolerance 1e-6)
    ("total", 1.5 / (1 + 0.5e-6), None, True, None),  # within the tolerance
    ("total", None, 1.99, None, False),  # a slot spent 2.0 in total
    ("per_follower", 0.99, None, False, None),  # follower 2 averaged 1.0
    ("per_follower", 1.0, 2.0, True, True),  # follower 2 peaked at 2.0
    ("per_follower", None, 1.9, None, False),
])
def test_budget_flags(scope, average, peak, within_avg, within_peak):
    p = four_slots().summary("completed", {"scope": scope, "average_w": average, "peak_w": peak}, 0.5, 2.0)["power"]
    assert p["within_average_budget"] is within_avg and p["within_peak_budget"] is within_peak


def test_realtime_timing_percentiles_and_misses():
    log = four_slots()
    log.lateness[:] = [0.001, 0.002, 0.003, 0.030]  # s
    log.missed[:] = [0, 0, 0, 1]
    log.step_lateness[:] = [0.004, 0.004, 0.004, 0.004]
    t = log.summary("completed", NO_BUDGET, 0.5, 2.0)["timing"]
    assert t["clock"] == "realtime" and t["deadline_misses"] == 1
    assert t["leader_decision_lateness_ms_p50"] == pytest.approx(2.5)  # median of 1, 2, 3, 30 ms
    assert t["leader_decision_lateness_ms_p99"] == pytest.approx(3 + 0.97 * 27)  # numpy's linear interpolation
    assert t["leader_decision_lateness_ms_max"] == pytest.approx(30.0)
    assert t["slot_step_lateness_ms_p50"] == pytest.approx(4.0) and t["slot_step_lateness_ms_max"] == pytest.approx(4.0)


def test_an_empty_run_and_a_silent_one():
    empty = SlotLog(5, 3, 2.0, 10.0).summary("interrupted", NO_BUDGET, 0.5, 2.0)
    assert empty["slots_completed"] == 0 and empty["average_error_cost"] is None
    assert empty["transmission_rate"] == [0.0] * 3 and empty["transmission_rate_mean"] == 0.0
    assert empty["power"]["average_w"] == 0.0 and empty["power"]["average_dbw"] is None  # -inf dBW: not a number
    assert empty["power"]["per_follower_average_w"] == [0.0] * 3 and empty["power"]["peak_w"] == 0.0
    assert empty["final_error_cost"] is None and empty["trend_db_per_slot"] is None
    assert empty["theorem3"]["value_min"] is None and empty["lost_fraction_of_transmissions"] == 0.0
    log = SlotLog(3, 1, 1.0, 10.0)
    for t in range(3):
        log.record(t, 1.0, np.zeros(1), np.zeros(1), np.zeros(1), float("nan"))
    s = log.summary("completed", NO_BUDGET, 0.5, 2.0)
    assert s["lost_fraction_of_transmissions"] == 0.0 and s["power"]["average_dbw"] is None
    assert s["theorem3"]["value_max"] is None and s["trend_db_per_slot"] is None  # 3 slots: fewer than 4


def test_db_slope():
    assert db_slope(np.array([5.0])) is None and db_slope(np.array([np.nan, 0.0, 3.0])) is None
    assert db_slope(np.array([1.0, 10.0, 100.0])) == pytest.approx(10.0)
    assert db_slope(np.array([1.0, np.inf, 100.0, -1.0])) == pytest.approx(10.0)  # non-finite and <= 0 skipped
    assert db_slope(np.array([4.0, 4.0, 4.0])) == 0.0


def test_the_growth_window_is_the_last_half_at_most_200_slots():
    """Slope 1 dB/slot for 500 slots, then 3 dB/slot for 300 until divergence: the fit sees the last 200 only."""
    db = np.concatenate([np.arange(500) * 1.0, 500 + 3.0 * np.arange(1, 301)])
    log = SlotLog(1000, 1, 1.0, 10 ** 139)
    for t, v in enumerate(db):
        if not log.record(t, 10 ** (v / 10), np.zeros(1), np.zeros(1), np.zeros(1), 1.0):
            break
    assert GROWTH_WINDOW == 200
    s = log.summary("completed", NO_BUDGET, 0.5, 2.0)
    assert s["status"] == "diverged" and s["divergence"]["diverged"]
    assert s["divergence"]["growth_db_per_slot"] == pytest.approx(3.0, rel=1e-9)
    assert s["average_error_cost"] is None and s["average_error_cost_until_stop"] is not None
