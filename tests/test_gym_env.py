"""The Gymnasium environment (``swarm.env``, docs/api.md "Learning the trigger") and the engine a slot at a time
under it (``groundstation.lab.stepper``).

Oracles: the in-process engine (stepping with a scenario's own policy is that run, bit for bit; the environment
driven by ``semantic``'s own rule is ``swarm.run`` of ``semantic``), Gymnasium's ``check_env``, the reward's
definition, the single environments for the vector one.
"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import swarm  # noqa: E402
from conftest import scenario  # noqa: E402
from groundstation.lab.blas import limited  # noqa: E402
from groundstation.lab.engine import run  # noqa: E402
from groundstation.lab.stepper import SlotStepper  # noqa: E402
from groundstation.policies import make_policy  # noqa: E402
from swarm.env import DEFAULT, SwarmTransmitEnv, make_vector  # noqa: E402

SHORT = ("run.slots=40",)


@pytest.mark.parametrize("policy", ["semantic", "paper", "triggered_lqr"])
def test_stepping_slot_by_slot_with_the_scenario_s_policy_is_the_engine_s_run(policy):
    sc = scenario({"leader": {"policy": policy}, "run": {"slots": 120}})
    alone = run(sc)
    with limited():  # (the engine's runs have one BLAS thread: groundstation/lab/blas.py)
        st = SlotStepper(sc)
        pol = make_policy(st.setup.ctx)
        while not st.done:
            st.step(pol.decide(st.observe()))
    for name in ("cost", "delta", "lost", "power", "theorem3"):
        np.testing.assert_array_equal(getattr(st.log, name), getattr(alone.log, name), err_msg=name)
    assert st.summary(pol)["average_error_cost"] == alone.summary["average_error_cost"]


def test_check_env_passes_and_the_environment_is_registered():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("swarm.env:SwarmTransmit-v0", overrides=SHORT)
    with warnings.catch_warnings():
        # (advice only, not failures: unbounded states, a [0, 2] gain scale, no render modes)
        warnings.simplefilter("ignore", UserWarning)
        check_env(env.unwrapped)
        check_env(SwarmTransmitEnv(overrides=SHORT, gain_scale=True))
    assert isinstance(env.unwrapped, SwarmTransmitEnv)


def _episode(env, seed, actions=None):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards, infos = [], []
    for t in range(10_000):
        a = env.action_space.sample() if actions is None else actions(obs, t)
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            return out, np.array(rewards), infos, term
    raise AssertionError("the episode did not end")


def test_driven_by_semantic_s_own_rule_the_environment_is_swarm_run_of_semantic():
    env = SwarmTransmitEnv(overrides=("run.slots=150", "leader.p_on=10"))
    obs, rewards, infos, term = _episode(env, 3, lambda o, t: env.semantic_action(o))
    ref = swarm.run(DEFAULT, "run.slots=150", "leader.p_on=10", seed=3)
    assert not term and len(rewards) == 150
    np.testing.assert_array_equal(env.stepper.log.delta.astype(bool), ref.delta)
    np.testing.assert_array_equal(env.stepper.log.cost, ref.error_cost)
    assert 0.05 < ref.delta.mean() < 0.95  # the rule decides something
    # the reward, as defined: minus the cost after the slot, minus the prices of transmissions and watts
    expect = -ref.error_cost[1:] - 10.0 * ref.delta.sum(axis=1) - 0.0 * ref.power.sum(axis=1)
    np.testing.assert_array_equal(rewards, expect)
    assert infos[-1]["summary"]["average_error_cost"] == ref.summary["average_error_cost"]
    # what serving radiates is semantic's input: its power where served is the run's
    scaled = SwarmTransmitEnv(overrides=("run.slots=150", "leader.p_on=10"), gain_scale=True, price_per_watt=2.0)
    _, r2, _, _ = _episode(scaled, 3, lambda o, t: {"transmit": env.semantic_action(o), "scale": np.ones(4)})
    np.testing.assert_allclose(r2, expect - 2.0 * ref.power.sum(axis=1), rtol=1e-12)


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    env = SwarmTransmitEnv(overrides=SHORT)
    env.action_space.seed(11)
    a = _episode(env, 5)
    env.action_space.seed(11)
    b = _episode(env, 5)
    np.testing.assert_array_equal(a[1], b[1])
    for oa, ob in zip(a[0], b[0]):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
    env.action_space.seed(11)
    c = _episode(env, 6)
    assert not np.array_equal(a[1], c[1])
    # without a seed, reset draws the run seed from the generator seeded first
    env.reset(seed=5)
    s1 = env.reset()[1]["seed"]
    env.reset(seed=5)
    assert env.reset()[1]["seed"] == s1


def test_the_vector_environment_is_the_single_environments_bit_for_bit():
    seeds = [5, 6, 7]
    vec = make_vector(3, overrides=SHORT)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 2, size=(41, 3, 4))
    obs, _ = vec.reset(seed=seeds)
    v_obs, v_rew = [obs], []
    for t in range(40):
        obs, r, term, trunc, _ = vec.step(actions[t])
        v_obs.append(obs)
        v_rew.append(r)
    assert trunc.all() and not term.any()
    for i, s in enumerate(seeds):
        single = SwarmTransmitEnv(overrides=SHORT)
        s_obs, s_rew, _, _ = _episode(single, s, lambda o, t: actions[t, i])
        np.testing.assert_array_equal(np.array(v_rew)[:, i], s_rew)
        for t in range(40):  # (the last observation is the autoreset's, in the vector form)
            for k in s_obs[t]:
                np.testing.assert_array_equal(v_obs[t][k][i], s_obs[t][k], err_msg=f"{k} slot {t} env {i}")
    vec.close()


def test_bad_input_to_the_environment():
    with pytest.raises(swarm.ScenarioError, match=r"--set swarm.followers=0: swarm.followers: must be >= 1"):
        SwarmTransmitEnv(overrides=("swarm.followers=0",))
    with pytest.raises(ValueError, match="paper's linear followers"):
        SwarmTransmitEnv("configs/quadrotor.toml")
    with pytest.raises(ValueError, match=">= 0"):
        SwarmTransmitEnv(price_per_watt=-1.0)
    env = SwarmTransmitEnv(overrides=SHORT)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(4, np.int8))
    env.reset(seed=1)
    with pytest.raises(ValueError, match=r"expected \(4,\)"):
        env.step(np.zeros(3, np.int8))
