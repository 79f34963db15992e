"""groundstation.record.metrics at its boundaries (survivors of the mutation pass of issue 17; the fields themselves are in
test_metrics.py).

Oracles: the module docstring (a run is stopped when its cost *exceeds* the threshold; the growth rate is the
least-squares slope of 10 log10 cost over the last half of the slots, worked out by hand below), the budget checks'
stated relative tolerance ``_TOL`` (a power is within a cap of ``c`` when it is at most ``c (1 + _TOL)``), and what a
run without slots or with a non-finite last cost has to report (nothing: None, 0 W).
"""
from __future__ import annotations

import numpy as np
import pytest

from groundstation.record.metrics import _TOL, SlotLog

Z1 = np.zeros(1)


def one_slot(power, budget):
    log = SlotLog(1, len(power), 1.0, 1e6)
    assert log.record(0, 1.0, np.ones(len(power)), np.zeros(len(power)), np.array(power), 1.0)
    return log.summary("completed", budget, 0.5, 2.0)["power"]


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_the_budget_tolerance_is_inclusive(scope):
    """Exactly budget (1 + _TOL) is within (<=), the next float above it is not; for the average and the peak."""
    budget = 2.0
    edge = budget * (1 + _TOL)
    above = float(np.nextafter(edge, np.inf))
    for kind, flag in (("average_w", "within_average_budget"), ("peak_w", "within_peak_budget")):
        b = {"scope": scope, "average_w": None, "peak_w": None, kind: budget}
        # one slot: the per-follower and total averages are the slot's powers themselves, summed exactly with 0.0
        assert one_slot([edge, 0.0], b)[flag] is True
        assert one_slot([above, 0.0], b)[flag] is False


def test_a_cost_at_the_threshold_does_not_stop_the_run():
    """threshold = factor * max(cost(0), 1) = 100 * 10; the run stops only above it."""
    log = SlotLog(3, 1, 10.0, 100.0)
    assert log.threshold == 1000.0
    assert log.record(0, 1000.0, Z1, Z1, Z1, 1.0) and log.diverged_at is None
    assert not log.record(1, float(np.nextafter(1000.0, np.inf)), Z1, Z1, Z1, 1.0) and log.diverged_at == 2


def test_the_growth_rate_is_fitted_over_exactly_the_last_half():
    """6 slots at 0, 0, 0, 10, 20, 40 dB, diverged at the 6th (threshold 30 dB).  The last half is slots 4..6:
    10, 20, 40 dB at centred times -1, 0, 1, slope (-10 + 40) / 2 = 15 dB/slot.  One slot more in front (5 slots:
    10 dB/slot), one fewer (20), the last four (13), or a window ending early would each give another number."""
    log = SlotLog(10, 1, 1.0, 1000.0)
    for t, db in enumerate([0.0, 0.0, 0.0, 10.0, 20.0, 40.0]):
        log.record(t, 10 ** (db / 10), Z1, Z1, Z1, 1.0)
    assert log.completed == 6 and log.diverged_at == 6
    s = log.summary("completed", {"scope": "total", "average_w": None, "peak_w": None}, 0.5, 2.0)
    assert s["divergence"]["growth_db_per_slot"] == pytest.approx(15.0, rel=1e-12)


def test_no_slots_and_a_non_finite_last_cost_report_nothing():
    none = {"scope": "total", "average_w": None, "peak_w": None}
    empty = SlotLog(4, 2, 1.0, 10.0).summary("interrupted", none, 0.5, 2.0)
    assert empty["average_error_cost_until_stop"] is None  # no finite cost to average
    assert empty["power"]["per_follower_peak_w"] == 0.0  # nothing radiated
    log = SlotLog(4, 1, 1.0, 10.0)
    for t, cost in enumerate([1.0, 2.0, np.inf]):
        log.record(t, cost, Z1, Z1, Z1, 1.0)
    s = log.summary("completed", none, 0.5, 2.0)
    assert s["status"] == "diverged" and s["final_error_cost"] is None  # the last cost, not the second, is inf
    assert s["average_error_cost_until_stop"] == 1.5
