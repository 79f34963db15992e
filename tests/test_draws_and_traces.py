"""Random streams and traces: chunking is invisible, replays are bit for bit, bad traces are rejected."""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import run, save_trace
from swarm_scenario.draws import SLOT_STREAMS, SeededDraws, SlotStream, stream_generator
from swarm_scenario.trace import read_trace
from swarm_scenario.validate import ScenarioError


@pytest.mark.parametrize("name", SLOT_STREAMS)
def test_chunked_stream_equals_slot_by_slot(name):
    shape = (3, 9, 5) if name in ("fading", "pilot_noise") else ((3, 2) if name == "loss_uniform" else (3, 9))
    chunked = SlotStream(11, name, shape, chunk_values=7 * int(np.prod(shape)))
    gen = stream_generator(11, name)
    for t in range(20):
        one = gen.random(shape) if name == "loss_uniform" else gen.standard_normal(shape)
        assert np.array_equal(chunked.take(t), one)


def test_streams_are_independent_and_seeded():
    a, b = SeededDraws(1, 4, 6), SeededDraws(1, 4, 6)
    for t in range(5):
        da, db = a.slot(t), b.slot(t)
        for n in SLOT_STREAMS:
            assert np.array_equal(getattr(da, n), getattr(db, n))
    c = SeededDraws(2, 4, 6).slot(0)
    assert not np.array_equal(c.fading, SeededDraws(1, 4, 6).slot(0).fading)
    d = SeededDraws(1, 4, 6).slot(0)
    assert not np.allclose(d.fading, d.pilot_noise)


def test_model_draws_are_prefix_stable_in_m():
    small, large = SeededDraws(5, 3, 4).model(), SeededDraws(5, 8, 4).model()
    assert np.array_equal(small.a_raw, large.a_raw[:3]) and np.array_equal(small.b_raw, large.b_raw[:3])


def test_stream_refuses_out_of_order():
    s = SlotStream(0, "fading", (1, 9, 2))
    s.take(0)
    with pytest.raises(ValueError, match="expected slot 1"):
        s.take(3)


def _same_run(r1, r2):
    l1, l2 = r1.log, r2.log
    assert l1.completed == l2.completed
    assert np.array_equal(l1.cost, l2.cost, equal_nan=True)
    assert np.array_equal(l1.delta, l2.delta)
    assert np.array_equal(l1.power, l2.power)
    assert np.array_equal(l1.lost, l2.lost)


@pytest.mark.parametrize("policy", ["semantic", "paper", "triggered_pid"])
def test_replay_reproduces_the_run_bit_for_bit(tmp_path, policy):
    live = scenario({"leader": {"policy": policy}, "run": {"slots": 120},
                     "channel": {"loss": {"kind": "gilbert_elliott"}}})
    recorded = run(live, record=True)
    path = tmp_path / "t.npz"
    save_trace(recorded, path)
    trace = read_trace(path)
    assert trace.slots == 120 and trace.followers == 4 and trace.n_t == 12
    replay = scenario({"leader": {"policy": policy}, "run": {"slots": 120, "seed": 999},
                       "channel": {"loss": {"kind": "gilbert_elliott"}}, "replay": {"trace": str(path)}})
    _same_run(recorded, run(replay))
    _same_run(recorded, run(live))  # and a second live run with the same seed


def test_trace_pins_initial_state_and_target(tmp_path):
    rec = run(scenario({"run": {"slots": 10}, "swarm": {"x0": 0.5, "r0": 2.0}}), record=True)
    path = tmp_path / "t.npz"
    save_trace(rec, path)
    t = read_trace(path)
    assert np.all(t.model.x0 == 0.5) and np.all(t.model.r0 == 2.0)
    replay = run(scenario({"run": {"slots": 10}, "replay": {"trace": str(path)}}))  # scenario says x0 0.01
    _same_run(rec, replay)


def test_replay_rejects_mismatched_scenario(tmp_path):
    rec = run(scenario({"run": {"slots": 20}}), record=True)
    path = tmp_path / "t.npz"
    save_trace(rec, path)
    for extra, key in [({"swarm": {"followers": 5}}, "swarm.followers"), ({"channel": {"n_t": 8}}, "channel.n_t"),
                       ({"run": {"slots": 21}}, "run.slots")]:
        with pytest.raises(ScenarioError) as info:
            run(scenario({**extra, "replay": {"trace": str(path)}}))
        assert info.value.problems[0][1] == key


def _rewrite(src, dst, change):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    np.savez(dst, **arrays)


CORRUPTIONS = [
    ("missing array", lambda a: a.pop("plant_noise"), "plant_noise"),
    ("extra array", lambda a: a.update(evil=np.zeros(3)), "evil"),
    ("wrong shape", lambda a: a.update(fading=a["fading"][:, :, :5]), "fading"),
    ("short stream", lambda a: a.update(plant_noise=a["plant_noise"][:-1]), "plant_noise"),
    ("nan value", lambda a: a["channel_noise"].__setitem__((3, 1, 2), np.nan), "channel_noise"),
    ("wrong dtype", lambda a: a.update(b_raw=a["b_raw"].astype(np.float32)), "b_raw"),
    ("uniform out of range", lambda a: a["loss_uniform"].__setitem__((0, 0, 0), 1.5), "loss_uniform"),
    ("bad meta", lambda a: a.update(meta_json=np.array("{not json")), "meta_json"),
    ("wrong format", lambda a: a.update(meta_json=np.array(json.dumps({"format": "x", "version": 1}))), "meta_json"),
    ("future version", lambda a: a.update(meta_json=np.array(json.dumps({"format": "swarm-trace", "version": 9}))),
     "meta_json"),
    ("pickled object", lambda a: a.update(a_raw=np.array([object()], dtype=object)), ""),
]


@pytest.mark.parametrize("what,change,key", CORRUPTIONS, ids=[c[0] for c in CORRUPTIONS])
def test_corrupted_traces_are_rejected(tmp_path, what, change, key):
    rec = run(scenario({"run": {"slots": 8}}), record=True)
    good = tmp_path / "good.npz"
    save_trace(rec, good)
    bad = tmp_path / "bad.npz"
    _rewrite(good, bad, change)
    with pytest.raises(ScenarioError) as info:
        read_trace(bad)
    f, k, reason = info.value.problems[0]
    assert f == str(bad) and (k == key or (key == "" and "a_raw" in k + reason)), info.value.problems


def test_truncated_and_garbage_files_are_rejected(tmp_path):
    rec = run(scenario({"run": {"slots": 8}}), record=True)
    good = tmp_path / "good.npz"
    save_trace(rec, good)
    data = good.read_bytes()
    for name, payload in [("trunc.npz", data[: len(data) // 2]), ("junk.npz", b"hello"), ("empty.npz", b"")]:
        p = tmp_path / name
        p.write_bytes(payload)
        with pytest.raises(ScenarioError) as info:
            read_trace(p)
        assert info.value.problems[0][0] == str(p)
    with pytest.raises(ScenarioError, match="not found"):
        read_trace(tmp_path / "absent.npz")
    assert zipfile.is_zipfile(good)
