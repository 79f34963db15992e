"""Sweeps (points, pool, CSV, figure, claims) and the `swarm` command line."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.lab import claims
from groundstation.cli import main
from groundstation.lab.sweep import build_points, read_rows
from swarm_scenario.validate import ScenarioError

ROOT = Path(__file__).resolve().parent.parent

SWEEP = """
[run]
name = "tiny"
seed = 3
slots = 60
[swarm]
followers = 2
a_spectral_radius = 0.95
r0 = 1.0
[channel]
n_t = 12
noise_var = 0.01
noise_only_when_received = true
[leader.power]
average_dbw = 8.0
[sweep]
name = "tiny"
parameter = "swarm.followers"
values = [2, 3]
policies = ["semantic", "triggered_lqr"]
seeds = 2
"""


def test_points_are_built_and_validated_up_front(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    sw, points = build_points(p)
    assert len(points) == 2 * 2 * 2
    assert {(pt.value, pt.policy, pt.seed) for pt in points} == {
        (v, pol, s) for v in (2.0, 3.0) for pol in ("semantic", "triggered_lqr") for s in (3, 4)}
    assert all(pt.scenario.swarm.followers == int(pt.value) for pt in points)
    bad = tmp_path / "bad.toml"
    bad.write_text(SWEEP.replace("values = [2, 3]", "values = [2, 0]"))
    with pytest.raises(ScenarioError) as info:
        build_points(bad)
    assert any(k == "swarm.followers" and "swarm.followers = 0" in f for f, k, _ in info.value.problems)


@pytest.mark.parametrize("jobs", [1, 2])
def test_sweep_writes_csv_figure_report(tmp_path, jobs, capsys):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--jobs", str(jobs), "--quiet"]) == 0
    rows = read_rows(out / "sweep.csv")
    assert len(rows) == 8 and all(r["slots_completed"] == 60 for r in rows)
    assert (out / "tiny.png").stat().st_size > 1000
    verdicts = json.loads((out / "claims.json").read_text())
    assert any(v["claim"].startswith("the average error cost grows") for v in verdicts)
    assert json.loads((out / "status.json").read_text())["complete"] is True
    assert "semantic" in (out / "report.md").read_text()
    # the report can be rebuilt from the CSV alone
    (out / "report.md").unlink()
    assert main(["report", str(p), str(out)]) == 0 and (out / "report.md").exists()


def _row(policy, value, seed, cost=None, growth=None):
    return {"policy": policy, "value": value, "seed": seed, "status": "diverged" if growth is not None else "completed",
            "average_error_cost": cost, "growth_db_per_slot": growth}


def test_compare_uses_paired_seeds_and_confidence():
    # b is consistently 10% worse than a on every seed, with seed-to-seed spread far larger than 10%
    a = {s: _row("x", 1, s, cost=c) for s, c in enumerate([1.0, 10.0, 100.0, 5.0])}
    b = {s: _row("x", 1, s, cost=c * 1.1) for s, c in enumerate([1.0, 10.0, 100.0, 5.0])}
    assert claims.compare(a, b)[0] == -1 and claims.compare(b, a)[0] == 1
    noisy = {s: _row("x", 1, s, cost=c) for s, c in enumerate([1.2, 9.0, 110.0, 4.5])}
    assert claims.compare(a, noisy)[0] == 0
    stable = {0: _row("x", 1, 0, cost=1e9)}
    div = {0: _row("x", 1, 0, growth=0.01)}
    assert claims.compare(stable, div)[0] == -1  # any stable run beats a diverged one
    fast = {s: _row("x", 1, s, growth=g) for s, g in enumerate([3.0, 3.1, 2.9])}
    slow = {s: _row("x", 1, s, growth=g) for s, g in enumerate([1.0, 1.1, 0.9])}
    assert claims.compare(fast, slow)[0] == 1


def test_trend_verdicts():
    rows = [_row(p, m, s, cost=m * (1 + 0.01 * s) * (1 if p == "semantic" else 3))
            for p in ("semantic", "periodic_pid") for m in (2, 4, 8) for s in range(3)]
    out = {(v["policy"], v["claim"][:20]): v["verdict"] for v in claims.check("swarm.followers", rows)}
    assert out[("semantic", "the average error co")] == "held"
    assert out[("semantic", "semantic has lower e")] == "held"
    rows = [_row("semantic", m, s, cost=10 - m + 0.01 * s) for m in (2, 4, 8) for s in range(3)]
    assert claims.check("swarm.followers", rows)[0]["verdict"] == "not held"


def test_help_for_every_command():
    for args in (["--help"], ["run", "--help"], ["sweep", "--help"], ["trace", "--help"], ["trace", "record", "--help"],
                 ["trace", "info", "--help"], ["check", "--help"], ["schema", "--help"], ["report", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(args)
        assert info.value.code == 0


def test_run_from_the_shell_prints_where_results_are(tmp_path):
    out = tmp_path / "res"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(ROOT / "configs" / "quickstart.toml"),
                           "--slots", "50", "--out", str(out), "--quiet"], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert f"results: {out}" in proc.stdout and "error_cost.png" in proc.stdout
    assert json.loads((out / "summary.json").read_text())["slots_completed"] == 50
    # run.references: always-transmit and idle on the same draws, beside the run
    lines = proc.stdout.splitlines()
    at = lines.index("  on the same draws (references in process):")
    assert lines[at + 2].strip().startswith("this run (semantic)")
    assert lines[at + 3].strip().startswith("always transmit (semantic)") and " 1.000 " in lines[at + 3]
    assert lines[at + 4].strip().startswith("idle (never transmit)")


def test_references_run_on_the_same_draws_and_always_is_for_semantic_policies():
    from groundstation.lab.engine import run
    from groundstation.lab.references import reference_scenario, run_references
    from swarm_scenario.load import load_scenario
    sc = load_scenario(ROOT / "configs" / "quickstart.toml", ["run.slots=300"])
    refs = dict(run_references(sc))
    always = run(reference_scenario(sc, "always")).summary
    assert refs["always transmit (semantic)"]["average_error_cost"] == always["average_error_cost"]
    assert always["transmission_rate_mean"] == 1.0
    assert refs["idle (never transmit)"]["power"]["average_w"] == 0.0
    paper = load_scenario(ROOT / "configs" / "quickstart.toml", ["leader.policy=paper", "run.slots=300"])
    assert [label for label, _ in run_references(paper)] == ["idle (never transmit)"]  # no always-transmit form


def test_trace_commands(tmp_path, capsys):
    t = tmp_path / "t.npz"
    assert main(["trace", "record", str(ROOT / "configs" / "quickstart.toml"), str(t), "--slots", "20"]) == 0
    assert main(["trace", "info", str(t)]) == 0
    info = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert info["slots"] == 20 and info["followers"] == 4
    assert main(["trace", "info", str(tmp_path / "none.npz")]) == 2


def test_schema_command_lists_every_key(capsys):
    assert main(["schema"]) == 0
    text = capsys.readouterr().out
    for key in ("run.slots", "channel.loss<gilbert_elliott>.p_bad_to_good", "leader.power.average_dbw",
                "sweep.parameter"):
        assert f"`{key}`" in text


def test_scenario_docs_list_every_key():
    from swarm_scenario.schema import Scenario, SweepConfig, TradeoffConfig
    from swarm_scenario.validate import field_docs

    text = (ROOT / "docs" / "scenarios.md").read_text()
    rows = field_docs(Scenario) + field_docs(SweepConfig, "sweep") + field_docs(TradeoffConfig, "tradeoff")
    missing = [k for k, *_ in rows if f"`{k}`" not in text]
    assert not missing, f"docs/scenarios.md is stale (regenerate with `swarm schema`): {missing}"
