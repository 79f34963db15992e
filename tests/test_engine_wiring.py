"""groundstation.lab.engine: what run() hands to the log, the radio and the flying plant, what prepare() and
policy_context() tell a policy (survivors of the mutation pass of issue 17; the slot loop itself is checked in
test_engine_run.py).

Oracles: the definitions of the engine's and the metrics' docstrings (the cost of slot t is ||x(t) - r(t)||^2, the
initial one included; Theorem 3's value of one follower, ``||I - M_1||_2``: 0 when a rank-9 follower is served, 1
when it is not, from ``stability.theorem3_value``'s formula), the followers' zero-order hold (a follower that got no
frame flies its last setpoint; ``SlotRadio``: vehicles get no noise-only frames), the quadrotor plant of
``swarm_sim.quadrotor_plant`` driven here by hand, the clock read around the call, and the channel statistics
worked out by hand (Bernoulli delivery 1 - p, link.csi's kappa = P / (P + 1) and error variance 1 / (P + 1) for a
pilot of P W; a direct medium has neither noise, losses nor CSI error).
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare, run, save_trace
from groundstation.policies.context import policy_context
from groundstation.policies import Decision
from groundstation.policies.semantic_hold import initial_hold
from swarm_scenario.validate import ScenarioError
from swarm_sim.quadrotor_plant import QuadrotorPlant

QUIET = {"swarm": {"followers": 2, "plant_noise_var": 0.0}, "run": {"slots": 4},
         "channel": {"csi": "perfect", "noise_var": 0.0, "noise_only_when_received": True, "loss": {"kind": "none"}},
         "leader": {"policy": "idle", "power": {"average_dbw": None}}}


class Scripted:
    """Sends ``u`` to follower 0 in the slots listed, nothing else; records the states it is shown."""

    name = "scripted"

    def __init__(self, m, n_t, slots=(), u=None):
        self.m, self.n_t, self.slots, self.seen = m, n_t, set(slots), []
        self.u = np.ones(n_t) if u is None else u

    def decide(self, obs):
        self.seen.append(obs.x.copy())
        delta = np.zeros(self.m, dtype=bool)
        u = np.zeros((self.m, self.n_t))
        if obs.slot in self.slots:
            delta[0], u[0] = True, self.u
        return Decision(delta, u)


def test_the_initial_cost_is_the_squared_distance_to_the_target():
    """cost(0) = ||x(0) - r(0)||^2 (x0 = 0.01, r0 = 1 per coordinate in conftest.SMALL: x - r, not x + r, squared,
    not doubled or cubed), and the divergence threshold is built on it."""
    sc = scenario({"run": {"slots": 3}})
    res = run(sc)
    x0, r0 = res.setup.x0, res.setup.r0
    expected = float(np.sum((x0 - r0) ** 2))
    assert not np.allclose(x0 - r0, x0 + r0) and expected > 1.0
    assert res.log.cost[0] == expected and res.summary["initial_error_cost"] == expected
    assert res.log.threshold == sc.run.divergence_factor * expected


def test_the_timings_are_durations_of_this_call():
    """policy_design_s and wall_time_s are differences of the clock: both within the time the call took."""
    sc = scenario({"run": {"slots": 5}})
    before = time.perf_counter()
    res = run(sc)
    took = time.perf_counter() - before
    s = res.summary
    assert 0.0 <= s["policy_design_s"] <= took
    assert 0.0 < s["wall_time_s"] == res.wall_time_s <= took


def test_each_slot_logs_the_theorem3_value_of_its_decision():
    """One follower with N_t = 12 >= 9 (rank 9): served, ||I - M_1|| = 0; silent, ||I|| = 1."""
    sc = scenario({**QUIET, "swarm": {**QUIET["swarm"], "followers": 1}, "run": {"slots": 5}})
    pol = Scripted(1, sc.channel.n_t, slots=(1, 3), u=np.full(sc.channel.n_t, 0.01))
    res = run(sc, policy=pol)
    assert res.log.delta[:, 0].tolist() == [0, 1, 0, 1, 0]
    assert res.log.theorem3.tolist() == [1.0, 0.0, 1.0, 0.0, 1.0]


def test_followers_that_hold_get_no_noise_only_frames():
    """Reception noise in every slot (noise_only_when_received = false) reaches only receivers that output
    something without a frame; followers that hold (fly) keep their start setpoint through silent slots:
    x(t+1) = A x(t) + B held(0), exactly as without noise."""
    sc = scenario({**QUIET, "channel": {**QUIET["channel"], "noise_var": 0.5, "noise_only_when_received": False,
                                        "csi": "pilot"}})
    setup = prepare(sc)
    setup = dataclasses.replace(setup, model=dataclasses.replace(setup.model, hold_input=True))
    pol = Scripted(2, sc.channel.n_t)  # never transmits
    run(sc, setup=setup, policy=pol)
    held = initial_hold(setup.x0)
    x = setup.x0.copy()
    for t in range(3):
        x = setup.model.a_times(x) + np.einsum("mij,mj->mi", setup.model.b, held)
        np.testing.assert_allclose(pol.seen[t + 1], x, rtol=1e-6, atol=1e-7)  # float32 wire


def test_flying_followers_are_stepped_by_the_quadrotor_plant():
    """swarm.model = quadrotor: the leader is shown the plant's state (not x0, not the linear model's step), and the
    plant flies the held setpoint in the frame it came in (nothing is sent, so no slot's setpoint is fresh: the
    ground that the rangefinder readings move, in slot 9 here, is not added to it again).  Recomputed with a
    QuadrotorPlant built for the same scenario and start, flown with the start's hover setpoint (initial_hold).  The
    leader's linear model is the paper family's with the hold (the plant does not depend on it; the hover
    linearisation would cost a second per test)."""
    base = {**QUIET, "run": {"slots": 12, "slot_ms": 20}}
    paper = scenario(base)
    flying = scenario({**base, "swarm": {**QUIET["swarm"], "model": "quadrotor", "a_spectral_radius": None}})
    setup = prepare(paper)
    setup = dataclasses.replace(setup, scenario=flying, model=dataclasses.replace(setup.model, hold_input=True))
    pol = Scripted(2, flying.channel.n_t)
    res = run(flying, setup=setup, policy=pol)
    plant = QuadrotorPlant.for_scenario(flying, setup.x0)
    held = initial_hold(setup.x0)
    states = [plant.state()] + [plant.step(held, np.zeros(2, dtype=bool)) for _ in range(12)]
    r = setup.r0.copy()
    for t in range(12):
        np.testing.assert_allclose(pol.seen[t], states[t], rtol=1e-6, atol=1e-6)  # float32 wire
        r = setup.model.target_step(r)
        assert res.log.cost[t + 1] == pytest.approx(float(np.sum((states[t + 1] - r) ** 2)), rel=1e-12)
    assert not np.allclose(states[1], setup.model.a_times(states[0]) + np.einsum("mij,mj->mi", setup.model.b, held))


def test_saving_an_unrecorded_run_says_how_to_record_it(tmp_path):
    """Neither run() nor prepare() records by default (a recording keeps every slot's draws)."""
    sc = scenario({"run": {"slots": 2}})
    for res in (run(sc), run(sc, setup=prepare(sc))):
        with pytest.raises(ValueError, match=r"^this run was not recorded \(run it with record=True\)$"):
            save_trace(res, tmp_path / "no.npz")


def test_what_a_policy_is_told_about_the_channel():
    """A radio channel with Bernoulli losses p = 0.25, noise 0.5 and pilot CSI at 20 dBW (100 W): noise 0.5,
    delivery 1 - p = 0.75 (from the scenario's loss model when no process is given), kappa = 100 / 101 and error
    variance 1 / 101 (link.csi); a direct medium (real MAVLink fields) has neither noise nor losses nor CSI error.
    Slots of 40 ms are 0.04 s."""
    channel = {"loss": {"kind": "bernoulli", "p": 0.25}, "noise_var": 0.5, "csi": "pilot", "pilot_power_dbw": 20.0}
    sc = scenario({"swarm": {"followers": 2}, "channel": channel, "run": {"slot_ms": 40.0}})
    ctx = policy_context(sc, prepare(sc).model)
    assert (ctx.noise_var, ctx.mean_delivery, ctx.slot_s) == (0.5, 0.75, 0.04)
    assert ctx.csi.kappa == pytest.approx(100 / 101, rel=1e-12)
    assert ctx.csi.error_var == pytest.approx(1 / 101, rel=1e-12)
    direct = scenario({"swarm": {"followers": 2}, "channel": {**channel, "medium": "direct", "n_t": 9}})
    ctx = policy_context(direct, prepare(direct).model)
    assert (ctx.noise_var, ctx.mean_delivery, ctx.csi.kappa, ctx.csi.error_var) == (0.0, 1.0, 1.0, 0.0)


def test_a_bad_matrices_file_is_reported_against_the_scenario(tmp_path):
    """prepare() names where the error is: the scenario (its default source), the key, the file and the reason."""
    bad = tmp_path / "m.npz"
    bad.write_text("not an npz")
    sc = scenario({"swarm": {"matrices": str(bad), "a_spectral_radius": None}})
    with pytest.raises(ScenarioError, match=r"^scenario: swarm\.matrices: .*m\.npz: .*not a zip archive"):
        prepare(sc)
