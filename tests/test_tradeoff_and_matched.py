"""Trade-off files (series of fronts), their analysis, and comparisons at equal measured power."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from groundstation.lab import fronts, matched, tradeoff
from groundstation.cli import main
from groundstation.lab.sweep import read_rows
from swarm_scenario.load import load_scenario, load_tradeoff
from swarm_scenario.validate import ScenarioError

ROOT = Path(__file__).resolve().parent.parent

TRADEOFF = """
[run]
name = "tiny_tradeoff"
seed = 3
slots = 40
[swarm]
followers = 2
a_spectral_radius = 0.95
r0 = 1.0
x0 = 0.01
[channel]
n_t = 12
noise_var = 0.01
noise_only_when_received = true
[leader]
p_on = 0.0
[leader.power]
average_dbw = 8.0
[tradeoff]
name = "tiny"
seeds = 2
compare = "ours"
[[tradeoff.series]]
label = "always"
policy = "semantic"
overrides = ['leader.semantic.trigger="always"']
[[tradeoff.series]]
label = "semantic"
policy = "semantic"
parameter = "leader.p_on"
values = [0, 5]
reference = "always"
[[tradeoff.series]]
label = "ours"
policy = "semantic_riccati"
parameter = "leader.p_on"
values = [0, 5, 50]
[[tradeoff.series]]
label = "periodic"
policy = "periodic_pid"
parameter = "leader.baselines.period"
values = [1, 2]
"""


def write(tmp_path, text, name="t.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_points_of_a_tradeoff_file(tmp_path):
    cfg, points = tradeoff.build_points(write(tmp_path, TRADEOFF))
    assert len(points) == (1 + 2 + 3 + 2) * 2
    tags = {(dict(p.tags)["series"], p.value, p.seed) for p in points}
    assert ("always", 0.0, 3) in tags and ("ours", 50.0, 4) in tags
    always = [p for p in points if dict(p.tags)["series"] == "always"]
    assert all(p.scenario.leader.semantic.trigger == "always" for p in always)
    periodic = [p for p in points if p.policy == "periodic_pid"]
    assert sorted({p.scenario.leader.baselines.period for p in periodic}) == [1, 2]
    # the file is a scenario too (its base point) and validates as a whole
    assert load_scenario(write(tmp_path, TRADEOFF)).swarm.followers == 2
    assert cfg.series[1].reference == "always"


def test_a_series_parameter_does_not_leak_into_later_series(tmp_path):
    text = TRADEOFF + """
[[tradeoff.series]]
label = "late"
policy = "semantic_riccati"
"""
    text = text.replace('values = [0, 5, 50]', 'values = [0, 5, 50]\noverrides = ["leader.gamma=0.5"]')
    _, points = tradeoff.build_points(write(tmp_path, text))
    late = [p for p in points if dict(p.tags)["series"] == "late"]
    assert late and all(p.scenario.leader.p_on == 0.0 and p.scenario.leader.gamma == 0.0 for p in late)
    periodic = [p for p in points if dict(p.tags)["series"] == "periodic"]
    assert all(p.scenario.leader.p_on == 0.0 for p in periodic)


@pytest.mark.parametrize("change, key, reason", [
    ('reference = "always"', "tradeoff.series[1].reference", "no series labelled 'nobody'"),
    ('label = "ours"', "tradeoff.series[2].label", "duplicate label"),
    ("values = [0, 5, 50]", "tradeoff.series[2].values", "duplicates"),
    ("values = [1, 2]", "tradeoff.series[3].values[1]", "takes integers"),
    ('compare = "ours"', "tradeoff.compare", "no series labelled"),
    ("overrides = ['leader.semantic.trigger=\"always\"']", "tradeoff.series[0].overrides[0]", "series' own key"),
    ('parameter = "leader.p_on"\nvalues = [0, 5]', "tradeoff.series[1].values", "set both"),
    ('label = "always"', "tradeoff.series[0].lable", "unknown key"),
])
def test_bad_tradeoff_input_names_file_key_and_reason(tmp_path, change, key, reason):
    replacement = {
        'reference = "always"': 'reference = "nobody"',
        'label = "ours"': 'label = "semantic"',
        "values = [0, 5, 50]": "values = [0, 5, 5]",
        "values = [1, 2]": "values = [1, 2.5]",
        'compare = "ours"': 'compare = "theirs"',
        "overrides = ['leader.semantic.trigger=\"always\"']": "overrides = ['leader.policy=\"paper\"']",
        'parameter = "leader.p_on"\nvalues = [0, 5]': 'parameter = "leader.p_on"',
        'label = "always"': 'lable = "always"',
    }[change]
    p = write(tmp_path, TRADEOFF.replace(change, replacement, 1))
    with pytest.raises(ScenarioError) as info:
        tradeoff.build_points(p)
    assert any(f == str(p) and k == key and reason in r for f, k, r in info.value.problems), info.value.problems


def test_series_overrides_are_validated_with_the_scenario(tmp_path):
    p = write(tmp_path, TRADEOFF.replace("""overrides = ['leader.semantic.trigger="always"']""",
                                         """overrides = ['leader.semantic.trigger="sometimes"']"""))
    with pytest.raises(ScenarioError) as info:
        tradeoff.build_points(p)
    assert any(k == "leader.semantic.trigger" and "series 'always'" in f for f, k, _ in info.value.problems)


def test_a_file_cannot_be_both_kinds(tmp_path):
    p = write(tmp_path, TRADEOFF + '\n[sweep]\nparameter = "swarm.followers"\nvalues = [2, 3]\n')
    with pytest.raises(ScenarioError):
        load_tradeoff(p)
    with pytest.raises(ScenarioError):
        load_scenario(p)


def test_tradeoff_sweep_end_to_end(tmp_path):
    p = write(tmp_path, TRADEOFF)
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--jobs", "1", "--quiet"]) == 0
    rows = read_rows(out / "sweep.csv")
    assert len(rows) == 16 and {r["series"] for r in rows} == {"always", "semantic", "ours", "periodic"}
    assert all(r["transmission_rate"] == 1.0 for r in rows if r["series"] == "always")
    front = (out / "fronts.csv").read_text().splitlines()
    assert front[0].startswith("series,policy,parameter,value") and len(front) == 1 + 8
    assert (out / "tiny.png").stat().st_size > 1000
    claims = json.loads((out / "claims.json").read_text())
    assert claims["targets"][0]["series"] == "semantic" and claims["targets"][0]["verdict"] in ("met", "not met")
    assert {c["series"] for c in claims["equal_rate"]} == {"always", "semantic", "periodic"}
    (out / "report.md").unlink()
    assert main(["report", str(p), str(out)]) == 0 and (out / "report.md").exists()
    assert main(["check", str(p)]) == 0


def row(series, value, seed, rate, err, power=1.0, policy="x"):
    return {"series": series, "policy": policy, "parameter": "p", "value": value, "seed": seed, "status": "completed",
            "transmission_rate": rate, "average_error_cost": err, "average_power_w": power}


class Cfg:
    """The parts of a TradeoffConfig the analysis reads."""

    def __init__(self, series, compare=None, ratio=1.1, rate=0.3):
        self.series, self.compare, self.target_error_ratio, self.target_rate = series, compare, ratio, rate


class S:
    def __init__(self, label, reference=None):
        self.label, self.reference = label, reference


def test_target_check_on_a_hand_made_front():
    # always: error 10 at rate 1; the front: (1, 10), (0.5, 10.5), (0.2, 12), (0, 20)
    rows = [row("always", 0.0, s, 1.0, 10.0) for s in range(3)]
    rows += [row("sem", v, s, rate, err) for s in range(3)
             for v, rate, err in [(0, 1.0, 10.0), (1, 0.5, 10.5), (2, 0.2, 12.0), (3, 0.0, 20.0)]]
    cfg = Cfg([S("always"), S("sem", "always")])
    t = fronts.target_check(cfg, rows)[0]
    assert t["verdict"] == "not met"  # 12 > 11 at rate 0.2; 10.5 <= 11 only at rate 0.5
    assert t["best_within_rate"]["error"] == 12.0
    # interpolated log-linearly between (0.2, 12) and (0.5, 10.5)
    expected = math.exp(math.log(12.0) + (math.log(10.5) - math.log(12.0)) * (0.1 / 0.3)) / 10.0
    assert t["error_ratio_at_target_rate"] == pytest.approx(expected)
    lo, hi = math.log(12.0), math.log(10.5)
    assert t["rate_for_target_error"] == pytest.approx(0.2 + 0.3 * (lo - math.log(11.0)) / (lo - hi))
    cfg = Cfg([S("always"), S("sem", "always")], ratio=1.25)
    assert fronts.target_check(cfg, rows)[0]["verdict"] == "met"


def test_equal_rate_comparison_interpolates_each_seeds_front():
    # ours: error 10 at rate 1 and 20 at rate 0 on every seed (log-linear in between); theirs at rate 0.5
    rows = []
    for s in range(4):
        rows += [row("ours", 0.0, s, 1.0, 10.0, 2.0), row("ours", 9.0, s, 0.0, 20.0, 0.0)]
        rows.append(row("theirs", 1.0, s, 0.5, 20.0 * (1 + 0.01 * s), 1.0))
        rows.append(row("far", 1.0, s, 1.5, 1.0))  # outside the front's range
    out = {c["series"]: c for c in fronts.compare_at_equal_rate(Cfg([], compare="ours"), rows)}
    mid = math.exp(0.5 * (math.log(10.0) + math.log(20.0)))
    assert out["theirs"]["verdict"] == "better"
    assert out["theirs"]["error_ratio"] == pytest.approx(
        math.exp(sum(math.log(mid / (20.0 * (1 + 0.01 * s))) for s in range(4)) / 4))
    assert out["theirs"]["power_ratio"] == pytest.approx(1.0)
    assert out["far"]["verdict"] == "out of range"


def mrow(policy, seed, power, err, budget=""):
    return {"value": 8.0, "policy": policy, "seed": seed, "status": "completed", "average_power_w": power,
            "average_error_cost": err, "growth_db_per_slot": None, "budget_dbw": budget}


class Pt:
    """A stage-1 point: what :class:`matched.Comparison` needs of it."""

    def __init__(self, policy, seed):
        import dataclasses

        from conftest import scenario

        self.value, self.policy, self.seed = 8.0, policy, seed
        sc = scenario()
        self.scenario = dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, policy=policy))
        self.tags = ()


def test_matched_power_plan_moves_the_one_that_spent_more():
    points = [Pt(p, s) for p in ("ref", "low", "high", "same") for s in (0, 1)]
    comp = matched.Comparison(points, "ref", ["low", "high", "same"], tolerance=0.02)
    comp.add([mrow("ref", s, 6.0, 10.0) for s in (0, 1)] + [mrow("low", s, 4.0, 30.0) for s in (0, 1)]
             + [mrow("high", s, 9.0, 12.0) for s in (0, 1)] + [mrow("same", s, 6.05, 11.0) for s in (0, 1)])
    todo = comp.plan()
    moved = sorted((p.policy, p.seed, round(p.scenario.leader.power.average_dbw, 4)) for p in todo)
    # the reference follows 'low' down to 4 W; 'high' follows the reference down to 6 W; 'same' is matched
    assert moved == sorted([("ref", 0, round(10 * math.log10(4.0), 4)), ("ref", 1, round(10 * math.log10(4.0), 4)),
                            ("high", 0, round(10 * math.log10(6.0), 4)),
                            ("high", 1, round(10 * math.log10(6.0), 4))])
    # the reruns land: the reference at 3.9 W (2.5% off: one more try, budget scaled by 4 / 3.9), 'high' at 6.02 W
    comp.add([mrow("ref", s, 3.9, 14.0, f"{10 * math.log10(4.0):.6f}") for s in (0, 1)]
             + [mrow("high", s, 6.02, 13.0, f"{10 * math.log10(6.0):.6f}") for s in (0, 1)])
    todo = comp.plan()
    assert {(p.policy, round(10 ** (p.scenario.leader.power.average_dbw / 10), 6)) for p in todo} == {
        ("ref", round(4.0 * 4.0 / 3.9, 6))}
    comp.add([mrow("ref", s, 4.01, 14.5, f"{10 * math.log10(4.0 * 4.0 / 3.9):.6f}") for s in (0, 1)])
    assert comp.plan() == []
    got = {(r["rival"], r["seed"]): r for r in comp.matched_rows()}
    assert got[("low", 0)]["reference_error"] == 14.5 and got[("low", 0)]["matched"]
    assert got[("high", 1)]["rival_error"] == 13.0 and got[("same", 0)]["reference_error"] == 10.0
    verdicts = matched.judge(comp.matched_rows(), "ref", ["low", "high", "same"])
    by = {c["rival"]: c["verdict"] for c in verdicts["claims"]}
    assert by["low"] == "held"  # 14.5 < 30 at 4 W on both seeds (identical differences count as significant)


def test_next_budget():
    assert matched._next_budget([], 4.0) == 4.0
    assert matched._next_budget([(4.0, 3.0)], 4.0) == pytest.approx(16.0 / 3.0)  # proportional
    # secant in log-log: power = 0.5 budget^2 -> budget for 8 W is 4
    assert matched._next_budget([(2.0, 2.0), (3.0, 4.5)], 8.0) == pytest.approx(4.0)
    assert matched._next_budget([(1.0, 100.0)], 1.0) == 0.25  # clamped


def test_compare_rejects_bad_names_and_needs_an_average_budget(tmp_path):
    with pytest.raises(ScenarioError) as info:
        matched.check_names("semantic_riccati", ["semantic", "nope", "semantic_riccati"])
    keys = {(k, v) for k, v, _ in info.value.problems}
    assert ("--rivals", "nope") in keys and ("--rivals", "semantic_riccati") in keys
    sweep = (ROOT / "configs" / "paper" / "fig2_feasible.toml").read_text()
    assert main(["compare", str(write(tmp_path, sweep)), "--reference", "semantic", "--rivals", "bogus",
                 "--out", str(tmp_path / "o")]) == 2
    p = write(tmp_path, sweep.replace("average_dbw = 8.0", "peak_dbw = 8.0"), "peak.toml")
    with pytest.raises(ScenarioError) as info:
        matched.run_comparison(p, "semantic_riccati", ["semantic"], tmp_path / "o2")
    assert info.value.problems[0][1] == "leader.power.average_dbw"


def test_compare_end_to_end(tmp_path):
    sweep = (ROOT / "configs" / "paper" / "fig2_feasible.toml").read_text()
    p = write(tmp_path, sweep)
    out = tmp_path / "cmp"
    assert main(["compare", str(p), "--reference", "semantic_riccati", "--rivals", "semantic,periodic_pid",
                 "--slots", "60", "--seeds", "2", "--set", "sweep.values=[2]", "--out", str(out), "--quiet"]) == 0
    rows = read_rows(out / "runs.csv")
    assert {r["policy"] for r in rows} == {"semantic_riccati", "semantic", "periodic_pid"}
    text = (out / "matched.csv").read_text().splitlines()
    assert text[0].startswith("value,seed,rival,power_w") and len(text) == 1 + 2 * 2
    claims = json.loads((out / "claims.json").read_text())
    assert {c["rival"] for c in claims["claims"]} == {"semantic", "periodic_pid"}
    (out / "report.md").unlink()
    assert main(["compare", str(p), "--reference", "semantic_riccati", "--rivals", "semantic,periodic_pid",
                 "--seeds", "2", "--set", "sweep.values=[2]", "--out", str(out), "--report"]) == 0
    assert (out / "report.md").exists()
    # a second run in the same folder resumes: stage 1 is not run again
    stamp = (out / "stage1" / "sweep.csv").stat().st_mtime_ns
    assert main(["compare", str(p), "--reference", "semantic_riccati", "--rivals", "semantic,periodic_pid",
                 "--slots", "60", "--seeds", "2", "--set", "sweep.values=[2]", "--out", str(out), "--quiet"]) == 0
    assert (out / "stage1" / "sweep.csv").stat().st_mtime_ns == stamp
    assert len(read_rows(out / "runs.csv")) >= len(rows)
