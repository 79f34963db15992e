"""The live view's pure core (groundstation.view.frames): what it keeps of a run and the frame it draws, fed
arrays; and the live source's assembly of slots from fabric payloads (groundstation.view.live), fed bytes."""
from __future__ import annotations

import numpy as np
import pytest

from groundstation.view.frames import TRAIL, WINDOW, ViewData, build_frame, decimate
from link import fabric


def step(r):
    return 0.5 * r


def data(slots=10, m=3, capacity=None, budget=None):
    return ViewData(slots, m, np.ones((m, 9)), step, budget or {"scope": "total", "average_w": 2.0, "peak_w": None},
                    capacity=capacity)


def fill(d, t, delta, lost, power, pos, cost):
    d.set_slot(t, np.array(delta), np.array(lost), np.array(power, dtype=float))
    d.set_position(t + 1, np.array(pos, dtype=float), cost)
    d.complete(t)


def test_decimate_keeps_short_series_and_buckets_long_ones():
    x, y = decimate(np.arange(5.0), 10)
    assert x.tolist() == [0, 1, 2, 3, 4] and y.tolist() == [0, 1, 2, 3, 4]
    x, y = decimate(np.arange(10.0), 5)  # buckets of 2: means 0.5, 2.5, ...
    assert y.tolist() == [0.5, 2.5, 4.5, 6.5, 8.5] and x.tolist() == [0.5, 2.5, 4.5, 6.5, 8.5]
    _, top = decimate(np.arange(10.0), 5, how="max")
    assert top.tolist() == [1, 3, 5, 7, 9]
    v = np.arange(7.0)
    v[2:4] = np.nan  # a bucket of NaNs only is NaN; NaNs elsewhere are ignored
    _, y = decimate(v, 4)
    assert np.isnan(y[1]) and y[0] == 0.5 and y[3] == 6.0
    assert len(decimate(np.ones(100_001), 1000)[0]) <= 1000


def test_a_frame_of_three_slots():
    d = data()
    fill(d, 0, [1, 0, 1], [0, 0, 1], [1.0, 0.0, 3.0], [[1, 2], [3, 4], [5, 6]], 7.0)
    fill(d, 1, [0, 1, 0], [0, 0, 0], [0.0, 2.0, 0.0], [[2, 2], [3, 5], [5, 7]], 5.0)
    f = build_frame(d)
    assert f["slot"] == 1 and f["followers"] == 3
    assert f["formation"]["n"].tolist() == [2, 3, 5] and f["formation"]["e"].tolist() == [2, 5, 7]
    assert np.allclose(f["formation"]["tn"], 0.25)  # r(2) = 0.5^2 r(0)
    assert f["trails"]["n"][1].tolist()[-2:] == [3, 3]  # rows 1 and 2 (row 0 was never set: NaN)
    img = f["raster"]
    assert img.shape == (3, WINDOW)
    assert img[:, 0].tolist() == [1, 0, 0.5] and img[:, 1].tolist() == [0, 1, 0]  # sent and lost: 0.5
    assert np.isnan(img[:, 2:]).all()
    fp = f["followers_panel"]
    assert fp["tx"].tolist() == [1, 1, 1] and fp["lost"].tolist() == [0, 0, 1] and fp["window"] == 2
    assert f["rate"] == pytest.approx(3 / 6)
    cx, cy = f["cost"]
    assert cy.tolist()[1:] == [7.0, 5.0]
    px, py, peak = f["power"]
    assert py.tolist() == [4.0, 2.0] and px.tolist() == [0.5, 1.5]
    assert f["power_running"][1].tolist() == [4.0, 3.0]
    assert f["budget"] == {"average_w": 2.0, "peak_w": None}
    early = build_frame(d, upto=0)  # the slider at slot 0
    assert early["slot"] == 0 and early["formation"]["n"].tolist() == [1, 3, 5] and early["cost"][1].tolist()[1:] == [7.0]


def test_per_follower_budget_is_drawn_for_the_swarm():
    d = data(budget={"scope": "per_follower", "average_w": 0.5, "peak_w": 1.0})
    assert build_frame(d)["budget"] == {"average_w": 1.5, "peak_w": 3.0}


def test_a_ring_keeps_the_last_slots_of_a_long_run():
    slots, m = 5000, 2
    d = data(slots, m, capacity=WINDOW + TRAIL + 2)
    for t in range(slots):
        fill(d, t, [t % 2, 1], [0, 0], [1.0, 1.0], [[t, -t], [0, 0]], float(t))
    f = build_frame(d)
    assert f["slot"] == slots - 1 and f["formation"]["n"][0] == slots - 1
    assert f["trails"]["n"][0].tolist() == list(range(slots - TRAIL, slots))
    assert f["raster_x0"] == slots - WINDOW and f["raster"][1].tolist() == [1.0] * WINDOW
    assert f["followers_panel"]["tx"].tolist() == [WINDOW / 2, WINDOW]
    assert len(f["cost"][0]) <= 1000 and f["rate"] == pytest.approx(0.75)
    with pytest.raises(ValueError, match="exceed the ring"):
        d.rows(d.delta, 0, slots)


def test_a_view_that_joined_late_and_slots_out_of_order():
    d = data(slots=20)
    fill(d, 9, [1, 1, 1], [0, 0, 0], [1, 1, 1], [[0, 0]] * 3, 1.0)
    fill(d, 7, [0, 0, 0], [0, 0, 0], [0, 0, 0], [[1, 1]] * 3, 2.0)
    f = build_frame(d)
    assert f["slot"] == 9 and f["first"] == 7
    img = f["raster"]
    assert np.isnan(img[:, 8]).all() and img[:, 9].tolist() == [1, 1, 1] and img[:, 7].tolist() == [0, 0, 0]
    assert f["rate"] == pytest.approx(0.5)  # over the slots it saw


class Sample:
    def __init__(self, payload: bytes):
        self.payload = self
        self._b = payload

    def to_bytes(self):
        return self._b


class FakeSession:
    def declare_subscriber(self, key, handler):
        return self


def test_the_live_source_assembles_slots_from_payloads_and_counts_malformed_ones(monkeypatch):
    from groundstation.view.live import LiveSource

    subs = {}
    monkeypatch.setattr(fabric, "subscribe", lambda session, key, cb: subs.setdefault(key, cb) and None or key)
    m = 2
    d = data(slots=5, m=m)
    src = LiveSource(FakeSession(), "P", d, np.ones((m, 9)), 0.5 * np.eye(9))
    x = np.arange(18.0).reshape(2, 9)
    subs["P/states"](Sample(fabric.encode_states(1, [1, 2], x)))
    subs["P/clock/leader"](Sample(fabric.encode_flags(0, np.array([1, 0]))))
    assert d.latest == -1  # the radio report is missing
    subs["P/radio"](Sample(fabric.encode_radio(0, np.array([2.0, 0.0]), np.array([0, 0]))))
    assert d.latest == 0 and d.known[0]
    assert d.position[1].tolist() == [[0, 1], [9, 10]]
    assert d.cost[1] == pytest.approx(float(np.sum((x - 0.5) ** 2)))  # r(1) = G r(0) = 0.5
    subs["P/csi_error"](Sample(fabric.encode_values(0, np.array([0.1, 0.2]))))
    assert d.csi_error[0].tolist() == [0.1, 0.2]
    for key, junk in (("P/states", b"\x00" * 5), ("P/radio", b"xx"), ("P/clock/leader", b""),
                      ("P/csi_error", b"\x01" * 9), ("P/control", b"{not json"), ("P/timing", b"?"),
                      ("P/vehicles", b'{"1": ["OFFBOARD", 1]}'), ("P/vehicles", b'{"300": [null, true]}'),
                      ("P/radio", fabric.encode_radio(99, np.zeros(m), np.zeros(m)))):  # slot 99: outside the run
        subs[key](Sample(junk))
    assert d.status.malformed == 9
    subs["P/vehicles"](Sample(fabric.encode_vehicles({1: ("OFFBOARD", True), 2: (None, False)})))
    assert d.status.modes == {1: "OFFBOARD, armed", 2: "?, disarmed"}
    subs["P/control"](Sample(fabric.encode_control("lost", follower=2, slot=2)))
    subs["P/clock/leader"](Sample(fabric.encode_flags(1, np.array([1, 0]))))
    subs["P/radio"](Sample(fabric.encode_radio(1, np.array([1.0, 0.0]), np.array([1, 0]))))
    subs["P/states"](Sample(fabric.encode_states(2, [1], x[:1] + 1)))
    assert d.latest == 1 and d.status.lost_followers == {2: 2}
    assert d.position[2].tolist() == [[1, 2], [9, 10]]  # the lost follower is frozen where it was last
    assert src.stale() == []
    subs["P/control"](Sample(fabric.encode_control("done")))
    assert d.status.state == "done"
