"""Scenario files: valid ones load, every kind of bad one is rejected with file, key and reason."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from swarm_scenario.load import dump_toml, load_scenario, load_sweep, parse_overrides, to_table
from swarm_scenario.schema import Scenario
from swarm_scenario.validate import ScenarioError

ROOT = Path(__file__).resolve().parent.parent

GOOD = """
[run]
name = "ok"
seed = 3
slots = 10
[swarm]
followers = 3
a_spectral_radius = 0.9
[channel]
n_t = 6
[channel.loss]
kind = "gilbert_elliott"
p_good_to_bad = 0.1
[leader]
policy = "paper"
[leader.power]
average_dbw = 8.0
"""

# (file text, expected key, fragment of the reason)
BAD = [
    ("[run]\nslots = 0\n", "run.slots", "must be >= 1"),
    ("[run]\nslots = 1.5\n", "run.slots", "expected an integer"),
    ("[run]\nseed = true\n", "run.seed", "expected an integer"),
    ("[run]\nslotz = 10\n", "run.slotz", "did you mean 'slots'"),
    ("[swarm]\nfollowers = -2\n", "swarm.followers", "must be >= 1"),
    ("[swarm]\nmodel = \"quadcopter\"\n", "swarm.model", "is not one of"),
    ("[swarm]\na_scale = 2.0\na_spectral_radius = 0.9\n", "swarm.a_spectral_radius", "not both"),
    ("[swarm]\nx0 = [1.0, 2.0]\n", "swarm.x0", "expected 9 entries"),
    ("[swarm]\nplant_noise_var = -1e-5\n", "swarm.plant_noise_var", "must be >= 0"),
    ("[swarm]\nr0 = \"high\"\n", "swarm.r0", "expected"),
    ("[channel]\nn_t = 0\n", "channel.n_t", "must be >= 1"),
    ("[channel]\ncsi = \"estimated\"\n", "channel.csi", "is not one of"),
    ("[channel]\nnoise_only_when_received = \"yes\"\n", "channel.noise_only_when_received", "true or false"),
    ("[channel.loss]\nkind = \"bernouli\"\n", "channel.loss.kind", "did you mean 'bernoulli'"),
    ("[channel.loss]\nkind = \"bernoulli\"\np = 1.0\n", "channel.loss.p", "must be < 1"),
    ("[channel.loss]\nkind = \"none\"\np = 0.1\n", "channel.loss.p", "unknown key"),
    ("[channel.loss]\np = 0.1\n", "channel.loss.kind", "missing"),
    ("[leader]\npolicy = \"lqr\"\n", "leader.policy", "is not one of"),
    ("[leader]\np_on = -1\n", "leader.p_on", "must be >= 0"),
    ("[leader.power]\naverage_dbw = 10.0\npeak_dbw = 5.0\n", "leader.power.peak_dbw", "below the average"),
    ("[leader.power]\nscope = \"each\"\n", "leader.power.scope", "is not one of"),
    ("[leader.baselines]\npoles = [0.5, 1.5, 0.2]\n", "leader.baselines.poles[1]", "must be < 1"),
    ("[leader.baselines]\nsigma = [1.0, 2.0]\n", "leader.baselines.sigma", "swarm.followers"),
    ("[run]\ndivergence_factor = nan\n", "run.divergence_factor", "finite"),
    ("leader = 3\n", "leader", "expected a table"),
    ("[bogus]\nx = 1\n", "bogus", "unknown key"),
    ("[run]\nname = \"\"\n", "run.name", "non-empty"),
]


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_good_file_loads(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    assert isinstance(s, Scenario)
    assert s.swarm.followers == 3 and s.channel.loss.kind == "gilbert_elliott"
    assert s.channel.loss.p_good_to_bad == 0.1 and s.channel.loss.p_bad_to_good == 0.3  # default kept
    assert s.leader.power.average_dbw == 8.0


@pytest.mark.parametrize("text,key,reason", BAD, ids=[b[1] + ":" + b[2][:12] for b in BAD])
def test_bad_file_names_file_key_reason(tmp_path, text, key, reason):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    problems = info.value.problems
    assert any(f == str(p) and k == key and reason in r for f, k, r in problems), problems
    assert str(p) in str(info.value) and key in str(info.value)


def test_all_problems_reported_at_once(tmp_path):
    p = write(tmp_path, "[run]\nslots = 0\nseed = -1\n[channel]\nn_t = 0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    keys = {k for _, k, _ in info.value.problems}
    assert {"run.slots", "run.seed", "channel.n_t"} <= keys


def test_syntax_error_and_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, "[run\nslots = 3"))
    with pytest.raises(ScenarioError, match="file not found"):
        load_scenario(tmp_path / "nope.toml")
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe[run]")
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(p)


def test_overrides_are_validated_too(tmp_path):
    p = write(tmp_path, GOOD)
    assert load_scenario(p, ["swarm.followers=5"]).swarm.followers == 5
    with pytest.raises(ScenarioError) as info:
        load_scenario(p, ["swarm.followers=0"])
    assert info.value.problems[0][1] == "swarm.followers"
    assert parse_overrides(["leader.policy=paper"]) == {"leader": {"policy": "paper"}}
    assert load_scenario(p).leader.power.average_dbw == 8.0
    assert load_scenario(p, ["leader.power.average_dbw=unset"]).leader.power.average_dbw is None
    with pytest.raises(ScenarioError, match="key=value"):
        parse_overrides(["noequals"])


def test_round_trip_through_toml(tmp_path):
    s = load_scenario(write(tmp_path, GOOD))
    again = load_scenario(write(tmp_path, dump_toml(to_table(s)), "again.toml"))
    assert again == s


def test_trace_path_is_relative_to_the_scenario(tmp_path):
    (tmp_path / "sub").mkdir()
    p = write(tmp_path / "sub", "[replay]\ntrace = \"t.npz\"\n")
    assert load_scenario(p).replay.trace == str((tmp_path / "sub" / "t.npz").resolve())


def test_sweep_files_and_scenarios_are_not_confused(tmp_path):
    sweep = write(tmp_path, "[sweep]\nparameter = \"channel.n_t\"\nvalues = [4, 8]\n", "sw.toml")
    assert load_scenario(sweep).channel.n_t == 12  # a sweep file's base point is a scenario
    sw, base = load_sweep(sweep)
    assert sw.sweep.values == (4.0, 8.0) and "sweep" not in base
    with pytest.raises(ScenarioError, match="swarm run"):
        load_sweep(write(tmp_path, GOOD))
    with pytest.raises(ScenarioError) as info:
        load_sweep(write(tmp_path, "[sweep]\nparameter = \"channel.n_t\"\nvalues = [4.5]\n", "bad.toml"))
    assert info.value.problems[0][1] == "sweep.values[0]"


def test_every_shipped_config_is_valid():
    files = sorted(str(p) for p in (ROOT / "configs").rglob("*.toml"))
    assert files, "configs/ holds no scenario"
    # (`swarm check` designs each scenario's policy: CPU-bound; two processes of half the files each, at once)
    procs = [subprocess.Popen([sys.executable, "-m", "groundstation.cli", "check", *half], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for half in (files[0::2], files[1::2])]
    for p in procs:
        _, err = p.communicate()
        assert p.returncode == 0, err


def test_cli_rejects_bad_file_without_traceback(tmp_path):
    p = write(tmp_path, "[run]\nslots = -3\n")
    out = subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(p)], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert "run.slots" in out.stderr and str(p) in out.stderr
    assert "Traceback" not in out.stderr
