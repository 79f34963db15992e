"""Every network-facing decoder survives random and mutated input, and what it rejects is counted.

A short pass of every fuzz target (``fuzz/``); the long one is ``python -m fuzz`` (docs/reliability.md).
Then one regression test per defect the fuzzer found.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import fuzz
from fuzz.mavlink_targets import EmulatorTarget
from fuzz.runner import run_target
from fuzz.zenoh_targets import Owners, Sample
from link import fabric
from mavwire.codec import Codec, Msg, mav
from sim_helpers import Client, host_for

SHORT = 3000


@pytest.fixture(scope="module")
def session():
    with fuzz.isolated_session() as s:
        yield s


def test_a_short_live_fuzz_of_an_unsigned_run_changes_no_row(tmp_path):
    """``python -m fuzz --live`` in small: 2,000 inputs at each of the 6 UDP ports of an unsigned M = 2 run (the
    emulator's two sides, the leader's); the run completes with the unattacked run's tables byte for byte, and
    ignored what came from the fuzzer."""
    from fuzz.live import run_live

    rep = run_live(inputs=2000, seed=1, followers=2, slots=4000, finish_at=0.5, max_rate=4000.0,
                   workdir=str(tmp_path), progress=lambda *_: None)
    assert rep.ok, "\n".join(rep.lines())
    # (every datagram at the emulator came from an address it does not hear; a loaded kernel may drop a few)
    assert rep.valid_frames > 1000 and rep.ignored.get("link", 0) >= 0.95 * 4 * 2000, rep.ignored
    assert rep.ignored.get("leader", 0) > 1000, rep.ignored


@pytest.mark.parametrize("name", fuzz.TARGETS)
def test_short_fuzz_run(name, session):
    target = fuzz.make_target(name, session)
    try:
        rep = run_target(target, SHORT, seed=1, hang_s=2.0)
    finally:
        getattr(target, "close", lambda: None)()
    assert rep.inputs == SHORT and rep.accepted + rep.malformed == SHORT
    assert rep.ok, f"{rep.line()}\n{rep.examples}"
    assert rep.malformed > SHORT // 10 and rep.accepted > SHORT // 10  # both paths were exercised
    assert rep.max_s < 1.0


def test_fuzz_inputs_are_reproducible_from_the_seed():
    rng1, rng2 = np.random.default_rng([3, 1]), np.random.default_rng([3, 1])
    t = fuzz.make_target("leader", None)
    assert [t.next_input(rng1) for _ in range(200)] == [t.next_input(rng2) for _ in range(200)]


# -- regressions ----------------------------------------------------------------------------------------------

def test_an_empty_datagram_is_counted_malformed():
    c = Codec(1, 1)
    assert c.decode(b"") == [] and c.stats.malformed == 1


NINE = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")


def _setpoint(**fields) -> Msg:
    base = {"time_boot_ms": 0, "target_system": 1, "target_component": 1, "coordinate_frame": 1,
            "type_mask": 0x0C00, **dict.fromkeys(NINE, 0.25), "yaw": 0.0, "yaw_rate": 0.0}
    return Msg("SET_POSITION_TARGET_LOCAL_NED", {**base, **fields})


@pytest.mark.parametrize("model", ["paper", "quadrotor"])
@pytest.mark.parametrize("fields", [{"x": math.nan}, {"vz": math.nan}, {"afy": math.inf},
                                    {"yaw": math.nan, "type_mask": 0x0800}, {"yaw_rate": -math.inf, "type_mask": 0x0400}])
def test_a_non_finite_field_the_mask_uses_is_rejected_not_applied(model, fields):
    """NaN is not a way to say "not set" (PX4 would pass it through as uncontrolled): only type_mask is."""
    host, _ = host_for({"swarm": {"model": model}})
    c = Client(host)
    core = host.cores[0]
    c.send(_setpoint())
    before = core.setpoint
    c.send(_setpoint(**fields))
    assert core.setpoint is before
    assert core.stats["setpoint with a non-finite field rejected"] == 1 and core.stats["setpoints"] == 1


def test_a_non_finite_field_the_mask_ignores_is_fine():
    host, _ = host_for()
    c = Client(host)
    c.setpoint(x=math.nan, y=math.inf, z=1.0, type_mask=0x0C00 | 0b11)  # x and y ignored
    sp = host.cores[0].setpoint
    assert sp is not None and math.isnan(sp.position[0]) and sp.raw[:3] == (0.0, 0.0, 1.0)


def test_quadrotor_rejects_setpoints_beyond_its_bounds_paper_model_applies_any_finite_input():
    quad, _ = host_for({"swarm": {"model": "quadrotor"}})
    c = Client(quad)
    c.setpoint(x=2e5, type_mask=0x0C00 | 0b111111000)
    c.setpoint(vx=150.0, type_mask=0x0C00 | 0b111000111)
    c.setpoint(x=3.0, y=-4.0, z=-5.0, type_mask=0x0C00 | 0b111111000)
    core = quad.cores[0]
    assert core.stats["setpoint with position beyond 100000 rejected"] == 1
    assert core.stats["setpoint with velocity beyond 100 rejected"] == 1
    assert core.stats["setpoints"] == 1 and core.setpoint.position == (3.0, -4.0, -5.0)
    paper, _ = host_for()
    Client(paper).setpoint(x=3e38)
    assert paper.cores[0].setpoint.raw[0] == pytest.approx(3e38, rel=1e-6)


def test_request_protocol_version_is_unsupported_not_a_crash():
    """pymavlink's common dialect has no PROTOCOL_VERSION: the command used to raise KeyError in the vehicle."""
    host, _ = host_for()
    c = Client(host)
    assert c.result(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION) == mav.MAV_RESULT_UNSUPPORTED
    assert c.result(mav.MAV_CMD_REQUEST_MESSAGE, 300.0) == mav.MAV_RESULT_DENIED


@pytest.mark.parametrize("payload", [
    b"[" * 50000 + b"]" * 50000,  # over the size cap
    b"[" * 20000,  # a recursion bomb under the cap: json raised RecursionError, not ValueError
    b'{"kind": "start", "slots": NaN}', b'{"kind": "start", "slots": "10"}', b'{"kind": "start"}',
    b'{"kind": "start", "slots": 10, "t0": 1e999}', b'{"kind": "start", "slots": 10, "t0": ' + b"9" * 400 + b"}",
    b'{"kind": "start", "slots": true}', b'{"kind": "abort", "reason": {"x": 1}}', b"\xff\xfe",
    b'{"kind": "lost"}', b'{"kind": "lost", "follower": 2}', b'{"kind": "lost", "slot": 3}',
    b'{"kind": "lost", "follower": 0, "slot": 3}', b'{"kind": "lost", "follower": "2", "slot": 3}',
    b'{"kind": "lost", "follower": true, "slot": 3}', b'{"kind": "lost", "follower": 2, "slot": -1}',
    b'{"kind": "lost", "follower": 2, "slot": 3.0}', b'{"kind": "lost", "follower": 2, "slot": 1e999}',
    b'{"kind": "lost", "follower": 99999999, "slot": 3}', b'{"kind": "lost", "follower": 2, "slot": 3, "reason": 7}',
    b'{"kind": "rejoin", "follower": 2, "slot": 3}', b'{"kind": "rejoin", "follower": 2, "slot": 3, "slots": 3}',
    b'{"kind": "rejoin", "follower": 2, "slot": 3, "slots": "9"}', b'{"kind": "rejoin", "slot": 3, "slots": 9}',
    b'{"kind": "rejoin", "follower": 2, "slot": -1, "slots": 9}', b'{"kind": "rejoin", "follower": 2, "slot": 3, '
                                                                b'"slots": 1000000000}',
])
def test_bad_control_payloads_raise_value_error(payload):
    with pytest.raises(ValueError):
        fabric.decode_control(payload)


def test_control_messages_the_processes_send_still_decode():
    for kind, fields in (("start", {"slots": 10}), ("start", {"slots": 10, "t0": 1.7e9}), ("done", {}),
                         ("abort", {"who": "leader", "reason": "slot 3: no CSI"}),
                         ("lost", {"follower": 2, "slot": 137, "reason": "no simulator step within 2 s"}),
                         ("rejoin", {"follower": 2, "slot": 960, "slots": 1500})):
        assert fabric.decode_control(fabric.encode_control(kind, **fields)) == {"kind": kind, **fields}


def test_csi_with_non_finite_entries_is_malformed():
    h = np.ones((2, 9, 3))
    h[1, 4, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fabric.decode_csi(fabric.encode_csi(0, h), 2, 3)


def test_collector_counts_slots_outside_the_run_as_malformed(session):
    owners = Owners(session)
    try:
        col = owners.collector
        col._on_delta(Sample(fabric.encode_flags(2 ** 40, np.ones(2))))
        col._on_timing(Sample(fabric.encode_timing(50, 0.1, False)))  # the run has 50 slots: 0..49
        col._on_delta(Sample(fabric.encode_flags(3, np.ones(2))))
        assert col.malformed == 2
    finally:
        owners.close()


def test_emulator_drops_setpoints_stamped_for_other_slots(session):
    t = EmulatorTarget(session)
    try:
        t.mode_every = 0
        t.set_mode("lockstep")  # the radio is on slot 0
        codec = Codec(245, 190)
        for stamp in (0, 20, 40, 20 * 10 ** 6):
            t.feed(codec.encode(Msg("SET_POSITION_TARGET_LOCAL_NED", {
                "time_boot_ms": stamp, "target_system": 1, "target_component": 1, "coordinate_frame": 1,
                "type_mask": 0x0C00, **dict.fromkeys(("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz"), 1.0),
                "yaw": 0.0, "yaw_rate": 0.0})))
        assert sorted(t.emu._pending) == [(0, 1), (1, 1)]  # slots 0 and 1 kept, 2 and 10^6 dropped
        assert t.emu.counters[1]["setpoints for another slot dropped"] == 2
    finally:
        t.close()
