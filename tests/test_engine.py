"""The in-process engine: determinism, divergence detection, results folder, interruption."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import run
from groundstation.record.results import write_results
from swarm_sim.paper_model import spectral_radius

PRINTED = {
    "run": {"name": "printed", "seed": 1, "slots": 500},
    "swarm": {"followers": 4},
    "channel": {"n_t": 12},
    "leader": {"policy": "idle"},
}


def test_same_seed_same_run_different_seed_different_run():
    a, b = run(scenario()), run(scenario())
    assert np.array_equal(a.log.cost, b.log.cost) and np.array_equal(a.log.delta, b.log.delta)
    c = run(scenario({"run": {"seed": 8}}))
    assert not np.array_equal(a.log.cost, c.log.cost)
    assert a.summary["average_error_cost"] == b.summary["average_error_cost"]


def test_divergence_is_detected_and_its_rate_is_the_open_loop_rate():
    res = run(scenario(base=PRINTED))
    s = res.summary
    assert s["status"] == "diverged" and s["average_error_cost"] is None
    rho = spectral_radius(res.setup.model.a_self, res.setup.model.a_next)
    assert s["divergence"]["growth_db_per_slot"] == pytest.approx(20 * np.log10(rho), abs=0.3)
    assert s["slots_completed"] < 500
    assert np.all(np.isfinite(res.log.cost[: s["slots_completed"] + 1]))


def test_positions_csv_holds_the_followers_north_and_east_after_each_slot(tmp_path):
    res = run(scenario({"run": {"slots": 30}}), trajectory=True)
    folder = write_results(tmp_path / "out", res, plots=False)
    rows = list(csv.reader((folder / "positions.csv").open()))
    assert rows[0] == ["slot"] + [f"{c}{k}" for k in range(1, 5) for c in "ne"]
    table = np.array(rows[1:], dtype=float)
    assert table[:, 0].tolist() == list(range(31))  # row 0 the start, row t + 1 after slot t (as slots.csv)
    np.testing.assert_allclose(table[:, 1:].reshape(31, 4, 2), res.trajectory.x[:, :, :2], rtol=1e-8, atol=1e-300)


def test_results_folder(tmp_path):
    res = run(scenario({"run": {"slots": 60}}))
    folder = write_results(tmp_path / "out", res)
    names = {p.name for p in folder.iterdir()}
    assert {"scenario.toml", "slots.csv", "delta.csv", "power.csv", "summary.json", "error_cost.png", "delta.png",
            "power.png"} <= names
    assert not [n for n in names if n.endswith(".tmp")]
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["slots_completed"] == 60
    assert len(summary["transmission_rate"]) == 4
    rows = list(csv.DictReader((folder / "slots.csv").open()))
    assert len(rows) == 61 and float(rows[0]["error_cost"]) == res.log.cost[0]
    np.testing.assert_allclose([float(r["error_cost"]) for r in rows[1:]], res.log.cost[1:])
    assert np.mean([float(r["error_cost"]) for r in rows[1:]]) == pytest.approx(summary["average_error_cost"])
    delta = list(csv.reader((folder / "delta.csv").open()))
    assert delta[0] == ["slot", "f1", "f2", "f3", "f4"] and len(delta) == 61
    assert sum(int(v) for row in delta[1:] for v in row[1:]) == int(res.log.delta.sum())


def test_diverged_run_writes_valid_results(tmp_path):
    res = run(scenario(base=PRINTED))
    folder = write_results(tmp_path / "div", res, plots=True)
    summary = json.loads((folder / "summary.json").read_text())  # strict JSON: no NaN or Infinity
    assert summary["status"] == "diverged"
    rows = list(csv.DictReader((folder / "slots.csv").open()))
    assert len(rows) == summary["slots_completed"] + 1


def test_ctrl_c_leaves_a_valid_partial_result(tmp_path):
    def interrupt(done):
        if done >= 30:
            raise KeyboardInterrupt

    res = run(scenario({"run": {"slots": 200}}), progress=interrupt, progress_every=10)
    assert res.summary["status"] == "interrupted" and res.summary["slots_completed"] == 30
    assert res.summary["average_error_cost"] == pytest.approx(float(np.mean(res.log.cost[1:31])))
    folder = write_results(tmp_path / "int", res, plots=False)
    assert json.loads((folder / "summary.json").read_text())["status"] == "interrupted"


def test_received_noise_only_when_a_frame_arrives():
    """Idle with noise only when received: the plant sees no channel noise at all."""
    quiet = run(scenario({"leader": {"policy": "idle"}, "swarm": {"plant_noise_var": 0.0}}))
    loud = run(scenario({"leader": {"policy": "idle"}, "swarm": {"plant_noise_var": 0.0},
                         "channel": {"noise_only_when_received": False}}))
    # without noise the idle error is deterministic: x -> 0, so cost -> ||r||^2 = 36
    assert quiet.log.cost[-1] == pytest.approx(36.0, rel=1e-3)
    assert not np.allclose(loud.log.cost, quiet.log.cost)


# -- the slot log's rules, hand-worked (issue 17) ----------------------------------------------------------------
def _log(initial, factor=10.0, slots=10, m=2):
    from groundstation.record.metrics import SlotLog

    return SlotLog(slots, m, initial, factor)


def _rec(log, t, cost, delta=(1, 0)):
    return log.record(t, cost, np.array(delta), np.zeros(2), np.array([0.5, 0.0]), 1.0)


def test_divergence_threshold_is_the_factor_times_the_larger_of_the_initial_cost_and_one():
    """docs/paper-notes.md, Metric: stopped once cost > factor * max(cost(0), 1)."""
    log = _log(100.0)  # threshold 10 * 100 = 1000
    assert log.threshold == 1000.0
    assert _rec(log, 0, 999.0) and log.diverged_at is None
    assert not _rec(log, 1, 1001.0) and log.diverged_at == 2
    small = _log(0.01)  # threshold 10 * max(0.01, 1) = 10, not 0.1
    assert small.threshold == 10.0
    assert _rec(small, 0, 9.9) and not _rec(small, 1, 10.1)
    s = small.summary("completed", {"average_w": None, "peak_w": None, "scope": "total"}, 0.5, 2.0)
    assert s["status"] == "diverged" and s["average_error_cost"] is None
    assert s["divergence"]["at_slot"] == 2 and s["divergence"]["threshold"] == 10.0


def test_the_growth_rate_of_a_diverging_run_is_its_db_slope():
    """cost(k) = 2^k after slot k: 10 log10 2 = 3.0103 dB per slot; stopped at slot 10 (2^10 > 1000 * max(1, 1))."""
    log = _log(1.0, factor=1000.0, slots=40)
    t = 0
    while _rec(log, t, 2.0 ** (t + 1)):
        t += 1
    s = log.summary("completed", {"average_w": None, "peak_w": None, "scope": "total"}, 0.5, 2.0)
    assert s["divergence"]["at_slot"] == 10 and s["slots_completed"] == 10
    assert s["divergence"]["growth_db_per_slot"] == pytest.approx(10 * np.log10(2.0), rel=1e-12)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_cost_is_divergence(bad):
    log = _log(1.0, factor=1e60)
    assert _rec(log, 0, 2.0)
    assert not _rec(log, 1, bad) and log.diverged_at == 2
    s = log.summary("completed", {"average_w": None, "peak_w": None, "scope": "total"}, 0.5, 2.0)
    assert s["status"] == "diverged" and s["average_error_cost"] is None
    assert s["average_error_cost_until_stop"] == 2.0 and s["final_error_cost"] is None


def test_rates_and_averages_of_a_stopped_run_are_over_the_slots_it_completed():
    """4 of 10 requested slots: follower 1 sent in 3 of them, follower 2 in 1; 0.5 W per transmission."""
    log = _log(1.0, slots=10)
    for t, delta in enumerate([(1, 0), (1, 1), (0, 0), (1, 0)]):
        log.record(t, float(t + 1), np.array(delta), np.array([0, delta[1]]), 0.5 * np.array(delta, float), 1.0)
    s = log.summary("interrupted", {"average_w": 0.3, "peak_w": None, "scope": "per_follower"}, 0.5, 2.0)
    assert s["status"] == "interrupted" and s["slots_completed"] == 4 and s["slots_requested"] == 10
    assert s["transmission_rate"] == [0.75, 0.25] and s["transmission_rate_mean"] == 0.5
    assert s["average_error_cost"] == 2.5  # (1 + 2 + 3 + 4) / 4
    assert s["lost_fraction_of_transmissions"] == 0.25  # 1 of 4 transmissions
    p = s["power"]
    assert p["per_follower_average_w"] == [0.375, 0.125] and p["average_w"] == 0.5
    assert p["within_average_budget"] is False  # 0.375 > 0.3 for follower 1
    assert p["peak_w"] == 1.0 and p["per_follower_peak_w"] == 0.5


def test_an_interrupted_run_reports_its_rates_over_the_completed_slots():
    def interrupt(done):
        if done >= 30:
            raise KeyboardInterrupt

    res = run(scenario({"run": {"slots": 200}}), progress=interrupt, progress_every=10)
    s = res.summary
    assert s["slots_completed"] == 30
    np.testing.assert_array_equal(s["transmission_rate"], res.log.delta[:30].sum(axis=0) / 30)
    assert s["power"]["average_w"] == pytest.approx(res.log.power[:30].sum() / 30, rel=1e-12)
