"""The engine's slot loop and summary, checked from the outside: what the policy is shown, what the followers get,
what the summary and a recorded trace say (groundstation/lab/engine.py)."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare, run, save_trace, with_overrides
from groundstation.record.summary import make_summary
from groundstation.policies import Decision
from swarm_scenario.trace import read_trace

QUIET = {"swarm": {"followers": 2, "plant_noise_var": 0.0}, "run": {"slots": 6},
         "channel": {"csi": "perfect", "noise_var": 0.0, "noise_only_when_received": True, "loss": {"kind": "none"}},
         "leader": {"policy": "idle", "power": {"average_dbw": None}}}


class Scripted:
    """A policy that sends ``u`` to follower 0 in the slots listed and records every observation it is shown."""

    def __init__(self, u, slots, m=2):
        self.u, self.slots, self.m, self.seen = u, set(slots), m, []

    def decide(self, obs):
        self.seen.append(obs)
        delta = np.zeros(self.m, dtype=bool)
        u = np.zeros((self.m, self.u.shape[0]))
        if obs.slot in self.slots:
            delta[0], u[0] = True, self.u
        return Decision(delta, u)


def test_followers_get_eq3_and_step_eq2_and_the_target_steps():
    """No noise, perfect CSI: follower 0 receives H u in slot 2 and nothing else; x(t+1) = A x + B uhat,
    r(t+1) = g r: recomputed here from the model and the draws.  u is taken in the row space of that slot's H
    (u = H^T w), where zero-forcing radiates u itself: its power is ||u||^2 whichever way the radio is built."""
    sc = scenario({**QUIET, "swarm": {**QUIET["swarm"], "target_gain": 0.9}})
    setup = prepare(sc)
    fresh = prepare(sc).draws  # the same seed: the same draws, from the start
    fading = [fresh.slot(t).fading for t in range(6)]
    u = fading[2][0].T @ np.linspace(-1, 1, 9)
    pol = Scripted(u, [2])
    res = run(sc, setup=setup, policy=pol)
    x, r = setup.x0.copy(), setup.r0.copy()
    for t in range(6):
        obs = pol.seen[t]
        np.testing.assert_allclose(obs.x, x, rtol=1e-6, atol=1e-7)  # float32 wire: 1e-7 relative
        np.testing.assert_array_equal(obs.r, r)
        np.testing.assert_array_equal(obs.hhat, fading[t])  # perfect CSI: the slot's fading itself
        uhat = np.zeros((2, 9))
        if t == 2:
            uhat[0] = fading[2][0] @ u
        x = setup.model.a_times(x) + np.einsum("mij,mj->mi", setup.model.b, uhat)
        r = 0.9 * r
        assert res.log.cost[t + 1] == pytest.approx(float(np.sum((x - r) ** 2)), rel=1e-5)
    assert res.log.delta.tolist() == [[0, 0], [0, 0], [1, 0], [0, 0], [0, 0], [0, 0]]
    assert res.log.power[2, 0] == pytest.approx(u @ u, rel=1e-6) and res.log.power[[0, 1, 3, 4, 5]].sum() == 0


def test_followers_that_hold_keep_the_last_setpoint_they_received():
    """The zero-order hold of flying followers: after the one reception in slot 1 every later slot applies it
    again; before it they hold their start (a hover where they are: position, zero elsewhere)."""
    sc = scenario(QUIET)
    setup = prepare(sc)
    setup = dataclasses.replace(setup, model=dataclasses.replace(setup.model, hold_input=True))
    fresh = prepare(sc).draws
    fading = [fresh.slot(t).fading for t in range(2)]
    u = fading[1][0].T @ np.linspace(0.5, -0.5, 9)  # in H's row space (see the test above)
    pol = Scripted(u, [1])
    run(sc, setup=setup, policy=pol)
    x = setup.x0.copy()
    held = np.zeros((2, 9))
    held[:, :3] = setup.x0[:, :3]
    for t in range(5):
        if t == 1:
            held[0] = fading[1][0] @ u
        x = setup.model.a_times(x) + np.einsum("mij,mj->mi", setup.model.b, held)
        np.testing.assert_allclose(pol.seen[t + 1].x, x, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("f32", [True, False])
def test_the_wire_rounds_to_float32_only_when_asked(f32):
    sc = scenario({**QUIET, "run": {"slots": 4, "wire_float32": f32}, "swarm": {**QUIET["swarm"], "x0": 0.1}})
    pol = Scripted(np.ones(12) / 3, [0, 1, 2])
    run(sc, policy=pol)
    rounded = [np.array_equal(o.x, o.x.astype(np.float32).astype(float)) for o in pol.seen[1:]]
    assert all(rounded) if f32 else not any(rounded)


def test_stop_progress_and_stream_hooks():
    sc = scenario({"run": {"slots": 50}})
    calls = []

    class Stream:
        def begin(self, log):
            calls.append(("begin", log.slots))

        def advance(self):
            calls.append("advance")

    stop = threading.Event()

    def progress(done):
        calls.append(("progress", done))
        if done == 20:
            stop.set()

    res = run(sc, progress=progress, progress_every=10, stream=Stream(), stop=stop)
    assert res.summary["status"] == "interrupted" and res.log.completed == 20
    assert calls[0] == ("begin", 50) and calls.count("advance") == 20
    assert [c for c in calls if isinstance(c, tuple) and c[0] == "progress"] == [("progress", 10), ("progress", 20)]
    stop = threading.Event()
    stop.set()
    assert run(sc, stop=stop).log.completed == 0


def test_the_summary_names_the_run():
    sc = scenario({"run": {"name": "named", "seed": 13, "slots": 30},
                   "leader": {"power": {"scope": "per_follower", "average_dbw": 0.0}}})
    res = run(sc)
    s = res.summary
    assert (s["scenario"], s["policy"], s["seed"], s["followers"], s["n_t"]) == ("named", "semantic", 13, 4, 12)
    assert s["engine"] == "in-process" and s["replayed_trace"] is None and s["status"] == "completed"
    assert s["wall_time_s"] == res.wall_time_s > 0 and s["policy_design_s"] >= 0
    assert s["slots_per_second"] == pytest.approx(30 / res.wall_time_s)
    queues = s["power"]["virtual_queue_final"]
    assert len(queues) == 4 and all(q >= 0 for q in queues)  # one queue per follower
    assert s["power"]["budget"] == {"scope": "per_follower", "average_w": 1.0, "peak_w": None}
    assert s["theorem3"]["alpha"] > 0 and s["theorem3"]["inverse_alpha"] == pytest.approx(1 / s["theorem3"]["alpha"])
    paper = run(with_overrides(sc, leader={"policy": "paper"}, run={"slots": 5})).summary
    assert paper["policy"] == "paper" and "virtual_queue_final" not in paper["power"]
    assert paper["slots_completed"] == 5
    again = make_summary(sc, res.setup.model, res.log, "completed", 2.0, 0.5, None, "t.npz", engine="distributed")
    assert (again["engine"], again["replayed_trace"], again["wall_time_s"], again["policy_design_s"]) == \
        ("distributed", "t.npz", 2.0, 0.5)
    assert again["slots_per_second"] == 15.0
    assert make_summary(sc, res.setup.model, res.log, "completed", 0.0, 0.0)["slots_per_second"] is None


def test_a_recorded_trace_says_what_run_it_holds(tmp_path):
    sc = scenario({"run": {"name": "rec", "seed": 21, "slots": 12}, "swarm": {"followers": 3}, "channel": {"n_t": 7}})
    rec = run(sc, record=True)
    path = tmp_path / "t.npz"
    save_trace(rec, path)
    meta = read_trace(path).meta
    assert {k: meta[k] for k in ("scenario", "seed", "followers", "n_t", "slots", "status", "source")} == {
        "scenario": "rec", "seed": 21, "followers": 3, "n_t": 7, "slots": 12, "status": "completed",
        "source": "seeded draws"}
    replay = run(scenario({"run": {"name": "rec", "seed": 0, "slots": 12}, "swarm": {"followers": 3},
                           "channel": {"n_t": 7}, "replay": {"trace": str(path)}}), record=True)
    assert replay.summary["replayed_trace"] == str(path)
    save_trace(replay, tmp_path / "again.npz")
    assert read_trace(tmp_path / "again.npz").meta["source"] == f"replay of {path}"
    with pytest.raises(ValueError, match="this run was not recorded"):
        save_trace(run(sc), tmp_path / "no.npz")


def test_with_overrides_replaces_only_the_named_fields():
    sc = scenario()
    out = with_overrides(sc, leader={"policy": "paper", "p_on": 2.0}, run={"slots": 9})
    assert (out.leader.policy, out.leader.p_on, out.run.slots) == ("paper", 2.0, 9)
    assert out.leader.gamma == sc.leader.gamma and out.run.seed == sc.run.seed and out.channel == sc.channel
    assert sc.leader.policy == "semantic"  # the original is untouched
