"""The radio follows the paper's eq. (3) (issue 13, item 2): the leader's transmit vector u itself is radiated,
``uhat = H u + v`` is delivered and ``||u||^2`` charged, for every policy, CSI-aware or not, in process and
through the channel emulator.  The former radio radiated the zero-forcing reconstruction ``Hhat^+ Hhat u``: with
pilot CSI and N_t > 9 that is u projected onto Hhat's row space, and a CSI-blind policy fails these tests there.
"""
from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare, run
from groundstation.policies import make_policy
from link.slot_radio import SlotRadio
from mavwire import txvector
from mavwire.codec import Codec, Msg
from swarm_sim.paper_model import paper_setup

FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")
BLIND = {"channel": {"n_t": 12, "csi": "pilot", "pilot_power_dbw": 8.0},
         "leader": {"policy": "periodic_pid", "baselines": {"period": 1}}}


def test_the_slot_radio_delivers_h_u_plus_v_and_charges_norm_u_squared():
    sc = scenario({"channel": {"n_t": 12, "csi": "pilot", "pilot_power_dbw": 8.0, "noise_only_when_received": False}})
    setup = prepare(sc)
    radio = SlotRadio(sc.channel, 4)
    d = setup.draws.slot(0)
    hhat = radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
    u = np.random.default_rng(1).standard_normal((4, 12))
    delta = np.array([True, True, False, True])
    out = radio.deliver_u(u, delta)
    v = np.sqrt(sc.channel.noise_var) * d.channel_noise
    expect = np.where(delta[:, None], np.einsum("mij,mj->mi", d.fading, u), 0.0) + v
    np.testing.assert_allclose(out.uhat, expect, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(out.power, np.where(delta, np.sum(u * u, axis=1), 0.0))
    # what the former radio radiated instead: the projection onto Hhat's row space, less power
    projected = np.einsum("mij,mj->mi", np.linalg.pinv(hhat), np.einsum("mij,mj->mi", hhat, u))
    assert np.all(np.sum(projected ** 2, axis=1) < 0.95 * np.sum(u * u, axis=1))


class Recording:
    """A policy that keeps every decision it returns."""

    def __init__(self, inner):
        self.inner, self.name, self.decisions = inner, inner.name, []

    def decide(self, obs):
        d = self.inner.decide(obs)
        self.decisions.append(d)
        return d


def test_in_process_a_csi_blind_policy_gets_the_power_it_asked_for_and_h_u_plus_v():
    """Baseline 1 (CSI-blind) at N_t = 12 with pilot CSI: every slot's measured power is ||u||^2 of its decision,
    and the first slot's state is A x + B (H u + v) + w with the true H."""
    sc = scenario({**BLIND, "run": {"slots": 30}, "leader": {**BLIND["leader"], "power": {"average_dbw": None}}})
    setup = prepare(sc)
    policy = Recording(make_policy(setup.ctx))
    result = run(sc, setup=setup, policy=policy)
    asked = np.array([np.where(d.delta, np.sum(d.u * d.u, axis=1), 0.0) for d in policy.decisions])
    assert asked.sum() > 0
    np.testing.assert_array_equal(result.log.power[:len(asked)], asked)
    # the state after slot 0, by hand (the engine rounds the leader's view and uhat to float32: run.wire_float32)
    f32 = lambda a: a.astype(np.float32).astype(float)  # noqa: E731
    ps = paper_setup(sc)
    d = ps.draws.slot(0)
    u = policy.decisions[0].u
    uhat = f32(np.einsum("mij,mj->mi", d.fading, u) + np.sqrt(sc.channel.noise_var) * d.channel_noise)
    x1 = ps.model.step(ps.x0, uhat, d.plant_noise)
    r1 = ps.model.target_step(ps.r0)
    assert result.log.cost[1] == pytest.approx(float(np.sum((x1 - r1) ** 2)), rel=1e-12)


@pytest.fixture
def emulator():
    """A real emulator (both halves, real UDP ports), its radio running in real time at slot 0; a leader's socket
    that sends to follower 1's leader-side port and a socket where follower 1 listens; N_t = 20 (two TUNNELs)."""
    import fuzz
    from link.emulator import Emulator, RealtimeRadio
    from net_helpers import free_udp_block, leader_to_follower_1

    bases = [free_udp_block([0, 1]) for _ in range(4)]
    sc = scenario({"swarm": {"followers": 2}, "run": {"slots": 100},
                   "channel": {"n_t": 20, "csi": "pilot", "pilot_power_dbw": 8.0},
                   "sim": {"api_local_base": bases[0], "api_remote_base": bases[1]},
                   "link": {"follower_remote_base": bases[2], "follower_local_base": bases[3]},
                   "zenoh": {"prefix": f"test/eq3{os.getpid()}"}})
    with fuzz.isolated_session() as session:
        emu = Emulator(sc, session, side="both")
        emu.open()
        leader = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        leader.bind(("127.0.0.1", bases[1]))  # where the port plan puts the leader: the emulator hears no one else
        follower = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        follower.bind(("127.0.0.1", bases[3]))
        follower.settimeout(0.5)
        emu.started = True
        rt = RealtimeRadio(emu, time.time())
        draws = paper_setup(sc, streams=("fading", "pilot_noise", "channel_noise", "loss_uniform")).draws
        slot0 = [draws.take(n, 0) for n in ("fading", "pilot_noise", "channel_noise", "loss_uniform")]
        hhat = rt.radio.begin_realtime(*slot0)
        rt.slot = 0
        emu.realtime = rt

        to_follower = leader_to_follower_1(emu, leader, follower, bases[0])

        def through(data: bytes) -> list:
            """Send a datagram from the leader; the messages that reach follower 1."""
            return [m for d in to_follower(data) for m in Codec(0, 0).decode(d)]

        try:
            yield sc, emu, through, slot0[0], hhat, rt
        finally:
            emu.close()
            leader.close()
            follower.close()


def setpoint(s, stamp=0):
    return Msg("SET_POSITION_TARGET_LOCAL_NED", {
        "time_boot_ms": stamp, "target_system": 1, "target_component": 1, "coordinate_frame": 1, "type_mask": 0x0C00,
        **{f: float(v) for f, v in zip(FIELDS, s)}, "yaw": 0.0, "yaw_rate": 0.0})


def test_the_emulator_radiates_the_transmit_vector_beside_the_setpoint(emulator):
    """What a CSI-blind policy sends: u arbitrary in R^20, s = Hhat u on the wire.  The follower receives H u
    (no noise: only on reception, N(0, 0.01) here, so compared to 0.5), the emulator charges ||u||^2, and the
    TUNNEL messages are consumed."""
    sc, emu, through, fading, hhat, rt = emulator
    u = np.random.default_rng(2).standard_normal(20)
    s = hhat[0] @ u
    leader = Codec(sc.leader.connection.sysid, sc.leader.connection.compid)
    got = through(leader.encode(setpoint(s)) + leader.encode_many(txvector.messages(u, 0, 1)))
    assert [m.get_type() for m in got] == ["SET_POSITION_TARGET_LOCAL_NED"]
    rx = np.array([getattr(got[0], f) for f in FIELDS])
    np.testing.assert_allclose(rx, fading[0] @ u, atol=0.5)
    assert rt.power[0] == pytest.approx(float(u @ u), rel=1e-15)
    zf = np.linalg.pinv(hhat[0]) @ s  # the former radio: less power, another received vector
    assert float(zf @ zf) < 0.9 * float(u @ u)
    assert np.linalg.norm(rx - fading[0] @ zf) > 3.0 * np.linalg.norm(rx - fading[0] @ u)
    assert emu.counters[1]["setpoints zero-forced (no transmit vector)"] == 0


def test_a_setpoint_without_a_valid_transmit_vector_is_zero_forced_and_counted(emulator):
    sc, emu, through, fading, hhat, rt = emulator
    u = np.random.default_rng(3).standard_normal(20)
    s = hhat[0] @ u
    leader = Codec(sc.leader.connection.sysid, sc.leader.connection.compid)
    got = through(leader.encode(setpoint(s)))  # a ground station that is not ours
    assert len(got) == 1 and emu.counters[1]["setpoints zero-forced (no transmit vector)"] == 1
    zf = np.linalg.pinv(hhat[0]) @ s.astype(np.float32).astype(float)  # (the fields are float32 on the wire)
    assert rt.power[0] == pytest.approx(float(zf @ zf), rel=1e-12)
    bad = txvector.messages(u, 0, 1)[:1]  # the first 15 of 20 values only
    got = through(leader.encode(setpoint(s)) + leader.encode_many(bad))
    assert len(got) == 1 and emu.counters[1]["malformed transmit vectors"] == 1
    assert emu.counters[1]["setpoints zero-forced (no transmit vector)"] == 2


def test_tx_vector_messages_round_trip_and_reject_what_is_inconsistent():
    u = np.random.default_rng(4).standard_normal(31)
    enc, dec = Codec(255, 190), Codec(0, 0)
    msgs = dec.decode(enc.encode_many(txvector.messages(u, 480, 3)))
    assert len(msgs) == txvector.per_datagram(31) == 3 and all(txvector.is_tx_vector(m) for m in msgs)
    np.testing.assert_array_equal(txvector.vector(msgs, 31)[480], u)  # float64 on the wire: exact
    with pytest.raises(txvector.TxVectorError, match="N_t = 30"):
        txvector.vector(msgs, 30)
    with pytest.raises(txvector.TxVectorError, match="missing"):
        txvector.vector(msgs[:2], 31)
    with pytest.raises(txvector.TxVectorError, match="twice"):
        txvector.vector(msgs + msgs[:1], 31)
    nan = u.copy()
    nan[3] = np.nan
    with pytest.raises(txvector.TxVectorError, match="non-finite"):
        txvector.vector(dec.decode(enc.encode_many(txvector.messages(nan, 480, 3))), 31)
