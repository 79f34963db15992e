"""examples/learn_trigger.py, small: a few policy-gradient iterations run, and the deployed trigger run by
``swarm.run`` as a policy of one's own is the environment driven by the same rule, bit for bit (the full training
and comparison are docs/results.md's, "A learned trigger", not the suite's)."""
from __future__ import annotations

import functools
import sys

import numpy as np
import pytest

pytest.importorskip("gymnasium")

import swarm  # noqa: E402
from conftest import ROOT  # noqa: E402


@pytest.fixture(scope="module")
def learn():
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import learn_trigger
        yield learn_trigger
    finally:
        sys.path.remove(str(ROOT / "examples"))


def test_a_few_iterations_train_and_the_deployed_trigger_is_the_environment_s_rule(learn):
    from swarm.env import DEFAULT, SwarmTransmitEnv

    lines = []
    theta = learn.train(iterations=3, episodes=2, slots=30, log=lines.append)
    assert theta.shape == (4,) and np.all(np.isfinite(theta)) and np.any(theta != 0) and len(lines) == 3
    theta = np.array([0.2, 1.0, 0.0, 0.0])  # serve iff gain > price / e^0.2: a rule with both outcomes
    res = swarm.run(DEFAULT, "run.slots=80", seed=4, policy=functools.partial(learn.LearnedTrigger, theta=theta))
    env = SwarmTransmitEnv(overrides=("run.slots=80",))
    obs, _ = env.reset(seed=4)
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step((learn._obs_features(obs) @ theta > 0).astype(np.int8))
        done = term or trunc
    np.testing.assert_array_equal(env.stepper.log.delta.astype(bool), res.delta)
    np.testing.assert_array_equal(env.stepper.log.cost, res.error_cost)
    assert 0 < res.delta.mean() < 1


def test_the_comparison_names_every_scheme(learn):
    out = learn.compare(np.array([0.2, 1.0, 0.0, 0.0]), seeds=[1], slots=30)
    assert {"learned", "semantic", "periodic_pid", "triggered_pid", "triggered_lqr", "always_transmit"} <= set(out)
    text = learn.table(out)
    assert text.count("\n| ") == 8 and "learned trigger" in text
    assert learn._at_rate([(0.2, 10.0), (0.4, 1.0)], 0.3)[0] == pytest.approx(10 ** 0.5)
    assert learn._at_rate([(0.2, None), (0.4, None)], 0.3)[0] is None
    assert learn._at_rate([(0.2, 3.0), (0.4, 1.0)], 0.9)[0] is None  # out of range: not extrapolated
