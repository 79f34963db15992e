"""The open-loop-unstable feasible family (issue 13, item 4; docs/results.md): the main one of Figs. 2-4.

At its base point (configs/paper/fig2_unstable.toml: M = N_t = 12, 8 dBW, A of spectral radius 1.05) nothing
stabilises the swarm by itself: never transmitting diverges at the open-loop rate, 20 log10(1.05) = 0.42
dB/slot, and so do Theorem 2 as printed and the CSI-blind baselines, while the semantic policies keep the
error bounded, ours below the paper's at no more power.  Seeds 1 and 2, 2000 slots (a diverging run stops
early, at 1e60 times its initial cost).
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from groundstation.lab.engine import run
from swarm_scenario.load import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SWEEP = ROOT / "configs" / "paper" / "fig2_unstable.toml"
SEEDS = (1, 2)


def runs(policy: str) -> list[dict]:
    return [run(load_scenario(SWEEP, [f"run.seed={s}", "run.slots=2000", f"leader.policy={policy}"])).summary
            for s in SEEDS]


@pytest.fixture(scope="module")
def semantic():
    return runs("semantic")


@pytest.mark.parametrize("policy", ["idle", "paper", "periodic_pid", "triggered_pid", "triggered_lqr"])
def test_silence_theorem_2_and_the_baselines_diverge(policy):
    for s in runs(policy):
        assert s["status"] == "diverged", s["status"]
        if policy == "idle":  # the open-loop rate of the rescaled A
            assert s["divergence"]["growth_db_per_slot"] == pytest.approx(20 * math.log10(1.05), abs=0.02)


def test_semantic_keeps_the_error_bounded_within_its_budget(semantic):
    for s in semantic:
        assert s["status"] == "completed"
        assert abs(s["trend_db_per_slot"]) < 1e-3  # no growth over the run
        assert s["average_error_cost"] < 10 * s["initial_error_cost"]
        assert s["power"]["average_w"] < 10 ** 0.8 * 1.01  # the 8 dBW total budget


def test_semantic_riccati_has_lower_error_than_semantic_at_no_more_power(semantic):
    for ours, theirs in zip(runs("semantic_riccati"), semantic):
        assert ours["status"] == "completed"
        assert ours["average_error_cost"] < 0.95 * theirs["average_error_cost"]
        assert ours["power"]["average_w"] <= 1.01 * theirs["power"]["average_w"]
