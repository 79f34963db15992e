"""Policies of one's own (docs/api.md, "Policies of your own"): ``leader.policy = "user"`` with
``[leader.user] object = "module:Class"``, found and checked when the scenario loads; the example event trigger
(examples/event_trigger.py) in the engine, given as an object, and in the distributed leader.

Oracles: the trigger's law recomputed from the run's own states and targets; the same run given as a scenario
key and as a Python class; the distributed lockstep run against the engine, bit for bit (as
tests/test_distributed.py does for the built-in policies).
"""
from __future__ import annotations

import sys

import numpy as np
import pytest

import swarm
from conftest import ROOT
from groundstation.policies.user import PolicyOutputError
from net_helpers import toml_table
from swarm_scenario.load import merge

EXAMPLES = ROOT / "examples"
EXAMPLE = EXAMPLES / "event_trigger.toml"


@pytest.fixture(scope="module")
def trigger_class():
    sys.path.insert(0, str(EXAMPLES))
    try:
        from event_trigger import EventTrigger
        yield EventTrigger
    finally:
        sys.path.remove(str(EXAMPLES))


def test_the_example_trigger_keeps_its_law_and_is_the_same_as_a_class_or_a_file(trigger_class):
    res = swarm.run(EXAMPLE, slots=300)
    s = res.summary
    assert s["status"] == "completed" and s["policy"] == "user" and s["user_policy"] == "event_trigger:EventTrigger"
    model = res.engine_result.setup.model
    seen = res.x[:-1].astype(np.float32).astype(np.float64)  # (run.wire_float32: the leader reads float32 states)
    c = np.stack([model.a_times(seen[t]) - model.target_step(res.r[t]) for t in range(res.slots)])
    np.testing.assert_array_equal(res.delta, np.einsum("tmi,tmi->tm", c, c) > 10.0)
    assert 0.2 < res.delta.mean() < 0.95  # a trigger that skips slots, and serves in others
    as_object = swarm.run(EXAMPLE, "leader.policy=semantic", slots=300, policy=trigger_class)
    for name in ("error_cost", "delta", "power", "u"):
        np.testing.assert_array_equal(getattr(as_object, name), getattr(res, name), err_msg=name)
    built = swarm.run(EXAMPLE, "leader.policy=semantic", slots=300,
                      policy=trigger_class(res.engine_result.setup.ctx, threshold=1e30))
    assert not built.delta.any() and built.summary["user_policy"] == "event_trigger"


def test_a_user_policy_is_held_to_the_power_budget(trigger_class):
    free = swarm.run(EXAMPLE, slots=200, trajectory=False).summary["power"]["average_w"]
    held = swarm.run(EXAMPLE, "leader.power.average_dbw=-6", slots=200, trajectory=False).summary["power"]
    assert free > 2 * 10 ** -0.6 and held["within_average_budget"] and held["average_w"] <= 10 ** -0.6 * (1 + 1e-6)


BAD_MODULE = '''
import numpy as np
from swarm import Decision

class NoDecide:
    def __init__(self, ctx):
        pass

class TwoArgs:
    def __init__(self, ctx, other):
        pass
    def decide(self, obs):
        pass

class NoObs:
    def __init__(self, ctx):
        pass
    def decide(self):
        pass

class WrongShape:
    def __init__(self, ctx):
        self.m = ctx.followers
    def decide(self, obs):
        return Decision(np.ones(self.m + 1, bool), np.zeros((self.m, 3)))

def not_a_class(ctx):
    pass
'''


@pytest.mark.parametrize("obj, reason", [
    ("no_such_module_xyz:P", "no module named 'no_such_module_xyz' (searched {path} first)"),
    ("badpolicies:Missing", "module 'badpolicies' has no attribute 'Missing'"),
    ("badpolicies:NoDecide", "badpolicies:NoDecide is not a policy: it has no method decide(obs)"),
    ("badpolicies:TwoArgs", "badpolicies:TwoArgs is not a policy: it is not built as cls(ctx)"),
    ("badpolicies:NoObs", "badpolicies:NoObs is not a policy: its decide does not take one argument"),
    ("badpolicies:not_a_class", "is not a class"),
    ("badpolicies", "'badpolicies' is not 'module:Class'"),
])
def test_a_missing_or_wrong_policy_class_is_refused_before_the_run(tmp_path, obj, reason):
    (tmp_path / "badpolicies.py").write_text(BAD_MODULE)
    path = tmp_path / "s.toml"
    path.write_text(toml_table({"run": {"slots": 5}, "leader": {"policy": "user", "user": {"object": obj,
                                                                                           "path": "."}}}))
    with pytest.raises(swarm.ScenarioError) as exc:
        swarm.scenario(path)
    line = str(exc.value)
    assert line.startswith(f"{path}: leader.user.object: ") and reason.format(path=tmp_path) in line, line
    sys.modules.pop("badpolicies", None)


def test_policy_user_needs_an_object_and_a_wrong_decision_is_named(tmp_path):
    with pytest.raises(swarm.ScenarioError, match=r"<dict>: leader.user.object: required with leader.policy"):
        swarm.scenario({"leader": {"policy": "user"}})
    (tmp_path / "badpolicies2.py").write_text(BAD_MODULE)
    sys.path.insert(0, str(tmp_path))
    try:
        from badpolicies2 import WrongShape
        with pytest.raises(PolicyOutputError, match=r"user policy .*WrongShape, slot 0: delta has shape \(5,\), "
                                                    r"expected \(4,\)"):
            swarm.run(EXAMPLE, slots=3, policy=WrongShape)
        with pytest.raises(TypeError, match="is not a policy: it has no method decide"):
            swarm.run(EXAMPLE, slots=3, policy=object())
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("badpolicies2", None)


def test_the_example_trigger_runs_distributed_as_in_the_engine(tmp_path):
    """``swarm run`` without --in-process: followers, channel emulator and leader as processes (lockstep), the
    leader running the user policy it loads from the scenario."""
    from test_distributed import RUN, launch, read_out

    from groundstation.lab.engine import run
    from swarm_scenario.load import scenario_from

    extra = {"run": {"slots": 60, "name": "user"}, "swarm": {"a_spectral_radius": 1.05},
             "leader": {"policy": "user", "p_on": 10.0, "power": {"average_dbw": None},
                        "user": {"object": "event_trigger:EventTrigger", "path": str(EXAMPLES)}},
             "zenoh": {"prefix": "test/user"}}
    table = merge(RUN, extra)
    table["leader"]["power"].pop("average_dbw")
    path = tmp_path / "user.toml"
    path.write_text(toml_table(table))
    p = launch(tmp_path, path)
    try:
        assert p.p.wait(timeout=180) == 0, p.output()
    finally:
        p.stop()
    summary, cost, delta = read_out(tmp_path)
    engine = run(scenario_from(table, str(path)))
    assert summary["status"] == "completed" and summary["user_policy"] == "event_trigger:EventTrigger"
    assert 0 < engine.log.delta.mean() < 1
    np.testing.assert_array_equal(delta, engine.log.delta)
    np.testing.assert_array_equal(cost, engine.log.cost)
