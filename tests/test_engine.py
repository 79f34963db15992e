"""The in-process engine: determinism, divergence detection, results folder, interruption."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from conftest import scenario
from groundstation.engine import run
from groundstation.results import write_results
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
