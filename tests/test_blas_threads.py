"""Runs use one BLAS thread whatever the calling process has (groundstation/lab/blas.py): the rows of a sweep do not
depend on where they ran.  The LQR baseline's design at M = 12 is the case where OpenBLAS's thread count moves the
last bits (its peak power differs in the 16th digit between one thread and two on this machine's OpenBLAS)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from groundstation.lab import blas
from groundstation.lab.batch import run_batch
from groundstation.lab.engine import run
from groundstation.policies import Decision
from swarm_scenario.load import load_scenario

UNSTABLE = "configs/paper/fig4_unstable.toml"
TIMINGS = ("wall_time_s", "slots_per_second", "policy_design_s")


def lqr(seed=1):
    return load_scenario(UNSTABLE, ["leader.policy=triggered_lqr", f"run.seed={seed}", "run.slots=300"])


def blas_threads() -> set[int]:
    return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}


def summary(res) -> dict:
    return {k: v for k, v in res.summary.items() if k not in TIMINGS and k != "timing"}


class Watching:
    """Records the BLAS thread counts it sees in each slot, and transmits nothing."""

    def __init__(self, m, n_t):
        self.m, self.n_t, self.seen = m, n_t, set()

    def decide(self, obs):
        self.seen |= blas_threads()
        return Decision(np.zeros(self.m, dtype=bool), np.zeros((self.m, self.n_t)))


def test_a_run_has_one_blas_thread_and_the_caller_gets_its_own_back():
    sc = lqr()
    with threadpool_limits(2, user_api="blas"):
        pol = Watching(sc.swarm.followers, sc.channel.n_t)
        run(sc, policy=pol)
        assert pol.seen == {1}
        assert blas_threads() == {2}


def test_the_lqr_design_is_the_same_whatever_the_callers_threads():
    """Without the limit, the runs made with two threads differ in their last bits (peak power, cost) from the
    runs made with one."""
    out = {}
    for n in (1, 2):
        with threadpool_limits(n, user_api="blas"):
            out[n] = (summary(run(lqr())), [summary(r) for r in run_batch([lqr(1), lqr(2)])])
    assert out[1][0] == out[2][0]
    assert out[1][1] == out[2][1]
    assert out[1][1][0] == out[1][0]


def test_the_command_runs_with_one_thread_whatever_openblas_num_threads(tmp_path):
    """``swarm run --in-process`` started with OPENBLAS_NUM_THREADS=2 gives the summary of a run in this process."""
    env = {"OPENBLAS_NUM_THREADS": "2", "PATH": "/usr/bin:/bin"}
    subprocess.run([sys.executable, "-m", "groundstation.cli", "run", UNSTABLE, "--in-process", "--no-plots",
                    "--policy", "triggered_lqr", "--slots", "300", "--out", str(tmp_path / "r")],
                   check=True, env=env, capture_output=True)
    got = json.loads((tmp_path / "r" / "summary.json").read_text())
    want = summary(run(lqr()))
    assert {k: got[k] for k in want} == json.loads(json.dumps(want))


def test_a_bad_thread_count_is_refused_naming_the_variable(monkeypatch, tmp_path):
    for bad in ("0", "two", "-3"):
        env = {"SWARM_BLAS_THREADS": bad, "PATH": "/usr/bin:/bin"}
        p = subprocess.run([sys.executable, "-m", "groundstation.cli", "check", UNSTABLE], env=env,
                           capture_output=True, text=True)
        assert p.returncode == 2
        assert f"SWARM_BLAS_THREADS={bad!r}: expected a positive whole number" in p.stderr
    monkeypatch.setenv("SWARM_BLAS_THREADS", "2")
    assert blas.threads() == 2
    pol = Watching(12, 12)
    with threadpool_limits(1, user_api="blas"):
        run(lqr(), policy=pol)
    assert pol.seen == {2}
