"""The research API (``import swarm``, docs/api.md): scenarios from files, dicts and overrides; the in-process run's
arrays; the same numbers and the same errors as the CLI; sweeps.

Oracles: what a real ``swarm run --in-process`` subprocess writes (summary.json, slots.csv, delta.csv, power.csv)
and prints for bad input; the engine's own slot log; the laws of the arrays (error cost = ||x - r||^2, the pilot
estimate's error variance 1/P per entry, nothing received where nothing was sent).
"""
from __future__ import annotations

import csv
import json
import subprocess

import numpy as np
import pytest

import swarm
from conftest import ROOT, SMALL
from net_helpers import swarm as swarm_cmd, toml_table
from swarm_scenario.load import merge

#: Wall-clock fields of a summary: the only ones two runs of one scenario may differ in.
TIMINGS = ("wall_time_s", "policy_design_s", "slots_per_second")


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("api") / "small.toml"
    path.write_text(toml_table(merge(SMALL, {"run": {"slots": 120}})))
    return path


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(swarm_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_a_run_has_the_numbers_swarm_run_in_process_writes(small_file, tmp_path):
    sets = ("--set", "leader.p_on=8", "--seed", "3")
    done = _cli("run", str(small_file), "--in-process", "--out", str(tmp_path / "out"), "--no-plots", "--quiet",
                *sets)
    assert done.returncode == 0, done.stderr
    res = swarm.run(small_file, "leader.p_on=8", seed=3)
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert {k: v for k, v in summary.items() if k not in TIMINGS} == \
        {k: v for k, v in json.loads(json.dumps(res.summary)).items() if k not in TIMINGS}
    rows = list(csv.DictReader((out / "slots.csv").open()))
    np.testing.assert_array_equal([float(r["error_cost"]) for r in rows], res.error_cost)  # %.17g: exact
    delta = np.loadtxt(out / "delta.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:]
    np.testing.assert_array_equal(delta.astype(bool), res.delta)
    power = np.loadtxt(out / "power.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:]
    np.testing.assert_allclose(power, res.power, rtol=1e-8, atol=0)  # (power.csv: 9 significant digits)
    assert 0 < res.delta.mean() < 1  # some slots transmit, some do not: the comparison means something
    res.save(tmp_path / "again")  # the same folder as the CLI's
    for name in ("slots.csv", "delta.csv", "power.csv"):
        assert (tmp_path / "again" / name).read_text() == (out / name).read_text(), name


def test_the_arrays_keep_their_laws_and_the_trajectory_changes_no_number(small_file):
    res = swarm.run(small_file)
    t, m = res.delta.shape
    n_t = res.scenario.channel.n_t
    assert (t, m) == (120, 4) and res.x.shape == res.r.shape == (t + 1, m, 9)
    assert res.u.shape == (t, m, n_t) and res.uhat.shape == (t, m, 9) and res.csi_error.shape == (t, m)
    e = res.error
    np.testing.assert_array_equal(res.error_cost, np.array([np.sum(e[k] * e[k]) for k in range(t + 1)]))
    np.testing.assert_allclose(res.power, np.einsum("tmk,tmk->tm", res.u, res.u), rtol=1e-12)
    assert np.all(res.u[~res.delta] == 0) and np.all(res.uhat[~res.delta] == 0)  # noise only when received
    assert np.all(np.any(res.uhat[res.delta & ~res.lost] != 0, axis=-1))
    # the pilot LS estimate: Hhat - H = V / sqrt(P), unit-variance V, P = 20 dBW: 9 N_t / 100 per follower
    assert res.csi_error.mean() == pytest.approx(9 * n_t / 100.0, rel=0.05)
    lean = swarm.run(small_file, trajectory=False)
    assert lean.x is None and lean.error is None
    for name in ("error_cost", "delta", "power", "lost"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(res, name), err_msg=name)
    perfect = swarm.run(small_file, channel={"csi": "perfect"}, slots=5)
    assert np.all(perfect.csi_error == 0)


def test_scenarios_from_a_dict_keywords_and_overrides_are_the_file_s():
    a = swarm.scenario(SMALL, "swarm.followers=3", leader={"p_on": 2.0}, seed=5)
    b = swarm.scenario(merge(SMALL, {"swarm": {"followers": 3}, "leader": {"p_on": 2.0}, "run": {"seed": 5}}))
    assert a == b and a.swarm.followers == 3 and a.run.seed == 5
    assert swarm.scenario(a) == a
    assert swarm.scenario().swarm.followers == swarm.scenario({}).swarm.followers
    assert swarm.scenario(a, "leader.p_on=unset").leader.p_on == 1.0  # (the schema default)


def test_bad_input_is_the_cli_s_file_key_reason(small_file):
    done = _cli("run", str(small_file), "--in-process", "--no-plots", "--set", "swarm.followers=0")
    assert done.returncode == 2
    with pytest.raises(swarm.ScenarioError) as exc:
        swarm.run(small_file, "swarm.followers=0")
    line = str(exc.value)
    assert line == "--set swarm.followers=0: swarm.followers: must be >= 1, got 0" and line in done.stderr
    with pytest.raises(swarm.ScenarioError, match=r"^keyword channel: channel.kind: unknown key in \[channel\]"):
        swarm.scenario(small_file, channel={"kind": "rayleigh"})
    with pytest.raises(swarm.ScenarioError, match=r"^<dict>: leader.policy: 'semantc' is not one of .*did you "
                                                  r"mean 'semantic'"):
        swarm.scenario({"leader": {"policy": "semantc"}})
    with pytest.raises(swarm.ScenarioError, match=r"^keyword: lead: not a section"):
        swarm.scenario(small_file, lead={"p_on": 1})
    with pytest.raises(swarm.ScenarioError, match=r"nope.toml: not found|nope.toml: .*(exist|found)"):
        swarm.scenario(small_file.parent / "nope.toml")


def test_to_dataframe_is_the_arrays_per_slot_and_follower(small_file):
    pd = pytest.importorskip("pandas")
    res = swarm.run(small_file, slots=10)
    df = res.to_dataframe()
    assert isinstance(df, pd.DataFrame) and len(df) == 10 * 4
    row = df.loc[(3, 2)]  # slot 3, follower 2
    assert row["delta"] == res.delta[3, 1] and row["power"] == res.power[3, 1]
    assert row["x4"] == res.x[3, 1, 4] and row["uhat8"] == res.uhat[3, 1, 8]
    assert row["error_cost_m"] == pytest.approx(np.sum(res.error[4, 1] ** 2), rel=1e-15)
    np.testing.assert_allclose(df.groupby("slot")["error_cost_m"].sum(), res.error_cost[1:], rtol=1e-12)


def test_a_sweep_gives_the_rows_of_swarm_sweep(small_sweep, tmp_path):
    from sweep_helpers import without_wall_time, write_sweep
    from groundstation.lab.sweep import read_rows

    out = swarm.sweep(write_sweep(tmp_path))
    cli = read_rows(small_sweep / "sweep.csv")
    assert len(out.rows) == len(cli) == 8 and not out.failed and out.folder is None
    ours = without_wall_time(read_rows_of(out.rows, tmp_path))
    assert ours == without_wall_time(cli)
    assert set(out.table) == {"semantic", "triggered_lqr"}
    pd = pytest.importorskip("pandas")
    assert list(out.to_dataframe()["policy"]).count("semantic") == 4


def read_rows_of(rows, tmp_path):
    """Rows as sweep.csv holds them, read back (the same parsing as the CLI's rows)."""
    from groundstation.lab.sweep import ROW_FIELDS, read_rows, rows_csv

    p = tmp_path / "rows.csv"
    p.write_text(rows_csv(rows, ROW_FIELDS))
    return read_rows(p)


def test_a_distributed_run_from_python_is_the_in_process_run(tmp_path):
    """swarm.run_distributed: leader, channel emulator and followers as processes (lockstep), the folder read back."""
    from test_distributed import RUN

    table = merge(RUN, {"run": {"slots": 40, "name": "apidist"}, "zenoh": {"prefix": "test/apidist"}})
    d = swarm.run_distributed(table, "leader.p_on=7.5", out=tmp_path / "out")
    alone = swarm.run(table, "leader.p_on=7.5")
    assert d.folder == tmp_path / "out" and d.summary["status"] == "completed" and d.x is None and d.lost is None
    np.testing.assert_array_equal(d.delta, alone.delta)
    np.testing.assert_array_equal(d.error_cost, alone.error_cost)
    np.testing.assert_allclose(d.power, alone.power, rtol=1e-8, atol=0)
    assert 0 < alone.delta.mean() < 1
    assert d.summary["average_error_cost"] == alone.summary["average_error_cost"]
    with pytest.raises(TypeError, match="builds its policy in the leader process"):
        swarm.run_distributed(table, policy=object())
