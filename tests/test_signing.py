"""MAVLink 2 signing: the pure verification and timestamp rules, a follower with the key, the channel emulator in
the trust domain, and whole runs (real processes, loopback, ephemeral ports)."""
from __future__ import annotations

import json
import os
import socket
import time

import pytest

from conftest import scenario
from mavwire.codec import Codec, Msg, mav, message_id
from mavwire.signing import (EPOCH_2015, NEW_STREAM_WINDOW, TICKS_PER_S, Signing, parse_trailer,
                             timestamp_of)
from mavwire.signing_roles import for_role
from swarm_scenario.signing_key import load_key
from swarm_scenario.validate import ScenarioError
from swarm_sim.host import build_host

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))
NAN = float("nan")
SIGNED = {"signing": {"enabled": True, "key_env": "SWARM_TEST_UNUSED"}}  # the tests hand the key over directly


class Clock:
    """A wall clock the test sets."""

    def __init__(self, t: float = 1.7e9):
        self.t = t

    def __call__(self) -> float:
        return self.t


def heartbeat() -> Msg:
    return Msg("HEARTBEAT", {"type": mav.MAV_TYPE_GCS, "autopilot": mav.MAV_AUTOPILOT_INVALID, "base_mode": 0,
                             "custom_mode": 0, "system_status": mav.MAV_STATE_ACTIVE, "mavlink_version": 3})


def arm(target: int = 1, value: float = 1.0) -> Msg:
    return Msg("COMMAND_LONG", {"target_system": target, "target_component": 1,
                                "command": mav.MAV_CMD_COMPONENT_ARM_DISARM, "confirmation": 0,
                                "param1": value, **{f"param{i}": NAN for i in range(2, 8)}})


def setpoint(target: int = 1, x: float = 0.25) -> Msg:
    return Msg("SET_POSITION_TARGET_LOCAL_NED", {
        "time_boot_ms": 0, "target_system": target, "target_component": 1,
        "coordinate_frame": mav.MAV_FRAME_LOCAL_NED, "type_mask": 0x0C00, "x": x, "y": 0.0, "z": 0.0, "vx": 0.0,
        "vy": 0.0, "vz": 0.0, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0})


def gcs(key=KEY, link_id=7, clock=None) -> Codec:
    """A ground station's codec (system 245, component 190) that signs with ``key`` (None: unsigned)."""
    return Codec(245, 190, None if key is None else Signing(key, link_id, clock=clock or time.time))


# -- the pure rules -----------------------------------------------------------------------------------------------
def test_a_good_signature_is_accepted_and_pymavlink_verifies_it_too():
    from pymavlink.dialects.v20 import common

    data = gcs().encode(heartbeat())
    assert data[2] & 0x01 and len(data) == 12 + 9 + 13  # incompat flag "signed", a 13-byte signature
    rx = Codec(0, 0, Signing(KEY, 0))
    msgs = rx.decode(data)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert msgs[0].get_signed() and msgs[0].get_link_id() == 7
    assert rx.signing.stats.good == 1 and rx.signing.stats.rejected == 0
    # an independent check of the signature: pymavlink's own verifier, with the key
    ref = common.MAVLink(None)
    ref.signing.secret_key = KEY
    m = ref.parse_char(bytearray(data))
    assert m is not None and ref.signing.goodsig_count == 1 and ref.signing.badsig_count == 0


def test_a_wrong_key_or_an_altered_frame_is_rejected():
    rx = Codec(0, 0, Signing(KEY, 0))
    assert rx.decode(gcs(OTHER).encode(heartbeat())) == []
    data = bytearray(gcs().encode(heartbeat()))
    data[-1] ^= 0x01  # the signature lies outside the CRC: the frame still parses, the signature fails
    assert rx.decode(bytes(data)) == []
    assert rx.signing.stats.bad_signature == 2 and rx.signing.stats.good == 0
    assert rx.stats.malformed == 0  # well-formed MAVLink, refused by signing, not by the parser


def test_a_replayed_or_reordered_frame_is_rejected():
    tx, rx = gcs(), Codec(0, 0, Signing(KEY, 0))
    first, second = tx.encode(heartbeat()), tx.encode(heartbeat())
    assert len(rx.decode(first)) == 1
    assert rx.decode(first) == []  # the same frame again
    assert len(rx.decode(second)) == 1
    assert rx.decode(first) == []  # an older frame of the stream after a newer one
    assert rx.signing.stats.replayed == 2 and rx.signing.stats.good == 2


def test_a_new_stream_far_behind_our_clock_is_stale():
    clock = Clock()
    rx = Codec(0, 0, Signing(KEY, 0, clock=clock))
    old = gcs(link_id=3, clock=Clock(clock.t - 120.0)).encode(heartbeat())  # an old capture: 2 min behind
    recent = gcs(link_id=4, clock=Clock(clock.t - 30.0)).encode(heartbeat())  # within the 60 s window
    assert rx.decode(old) == []
    assert len(rx.decode(recent)) == 1
    assert rx.signing.stats.stale == 1 and rx.signing.stats.good == 1


def test_streams_are_told_apart_by_link_id_and_sender():
    """The emulator re-signs setpoints with its own link id: the same sender's ids, another replay stream."""
    clock = Clock()
    rx = Codec(0, 0, Signing(KEY, 0, clock=clock))
    leader, radio = Signing(KEY, 1, clock=clock), Signing(KEY, 2, clock=Clock(clock.t - 10.0))  # radio behind
    a = Codec(255, 190, leader).encode(heartbeat())
    b = Codec(255, 190, radio).encode(heartbeat())  # older timestamp, but its own stream (link 2)
    assert len(rx.decode(a)) == 1 and len(rx.decode(b)) == 1
    assert set(rx.signing.streams) == {(1, 255, 190), (2, 255, 190)}


def test_a_forged_frame_does_not_poison_the_stream():
    """A frame with a wrong signature and a far-future timestamp moves nothing: the genuine stream goes on.
    (pymavlink's own check_signature records the timestamp before it checks the signature.)"""
    from pymavlink.dialects.v20 import common

    clock = Clock()
    forged = gcs(OTHER, link_id=7, clock=Clock(clock.t + 10 * 365 * 86400)).encode(heartbeat())
    genuine = gcs(KEY, link_id=7, clock=clock).encode(heartbeat())
    rx = Codec(0, 0, Signing(KEY, 0, clock=clock))
    assert rx.decode(forged) == [] and len(rx.decode(genuine)) == 1
    ref = common.MAVLink(None)
    ref.signing.secret_key = KEY
    ref.robust_parsing = True  # bad frames come back as BAD_DATA instead of raising
    assert ref.parse_char(bytearray(genuine)).get_type() == "HEARTBEAT"  # a fresh pymavlink takes it
    ref = common.MAVLink(None)
    ref.signing.secret_key = KEY
    ref.robust_parsing = True
    assert ref.parse_char(bytearray(forged)).get_type() == "BAD_DATA"
    assert ref.parse_char(bytearray(genuine)).get_type() == "BAD_DATA"  # pymavlink: now it looks replayed


def test_timestamps_are_monotonic_when_the_clock_stalls_or_steps_back_and_current_after_idling():
    clock = Clock()
    s = Signing(KEY, 1, clock=clock)
    t1, t2, t3 = s.next_timestamp(), s.next_timestamp(), s.next_timestamp()
    assert t1 == timestamp_of(clock.t) and (t2, t3) == (t1 + 1, t1 + 2)  # stalled clock: +1 each
    clock.t -= 3600.0  # stepped back an hour (NTP)
    t4 = s.next_timestamp()
    assert t4 == t3 + 1
    clock.t += 2 * 3600.0  # idle for an hour past where we were
    t5 = s.next_timestamp()
    assert t5 == timestamp_of(clock.t) and t5 - t4 > 3500 * TICKS_PER_S  # current, not last + 1
    # so a receiver that has never heard us takes it (pymavlink would still send t4 + 1: an hour stale)
    rx = Codec(0, 0, Signing(KEY, 0, clock=clock))
    assert len(rx.decode(Codec(245, 190, s).encode(heartbeat()))) == 1
    stale_rx = Signing(KEY, 0, clock=clock)
    assert t4 + 1 + NEW_STREAM_WINDOW < stale_rx.now()


def test_an_accepted_timestamp_raises_ours():
    clock = Clock()
    me = Signing(KEY, 0, clock=clock)
    ahead = Codec(245, 190, Signing(KEY, 5, clock=Clock(clock.t + 5.0))).encode(heartbeat())
    Codec(0, 0, me).decode(ahead)
    assert me.next_timestamp() > parse_trailer(ahead)[1]  # the C library's rule: never behind a peer we trust


def test_timestamp_epoch_is_2015():
    assert timestamp_of(EPOCH_2015) == 0 and timestamp_of(EPOCH_2015 + 1.5) == 150_000


def test_allowed_unsigned_messages_are_delivered_but_not_trusted():
    sc = scenario(SIGNED)
    follower = for_role(sc.signing, KEY, "follower", 1)
    rx = Codec(1, 1, follower)
    radio = Msg("RADIO_STATUS", {"rssi": 200, "remrssi": 190, "txbuf": 90, "noise": 20, "remnoise": 21,
                                 "rxerrors": 0, "fixed": 0})
    got = rx.decode(gcs(None).encode(radio))
    assert [m.get_type() for m in got] == ["RADIO_STATUS"] and not rx.trusted(got[0])
    assert rx.decode(gcs(None).encode(heartbeat())) == []  # PX4 does not take an unsigned HEARTBEAT
    assert follower.stats.unsigned_accepted == 1 and follower.stats.unsigned_rejected == 1
    assert message_id("RADIO_STATUS") in follower.unsigned_ok and message_id("HEARTBEAT") not in follower.unsigned_ok


def test_optional_signing_accepts_and_counts_unsigned_frames():
    sc = scenario(merge_signing(require_signed=False))
    rx = Codec(1, 1, for_role(sc.signing, KEY, "follower", 1))
    got = rx.decode(gcs(None).encode(heartbeat()))
    assert len(got) == 1 and rx.trusted(got[0])
    assert rx.signing.stats.unsigned_accepted == 1


def test_every_verdict_lands_in_its_own_counter_and_counts_every_time():
    """Two frames of each kind, in a hand-made order: the counters and as_dict() say exactly that."""
    clock = Clock()
    rx = Codec(1, 1, Signing(KEY, 0, clock=clock, unsigned_ok={message_id("RADIO_STATUS")}))
    radio = Msg("RADIO_STATUS", {"rssi": 1, "remrssi": 1, "txbuf": 1, "noise": 1, "remnoise": 1, "rxerrors": 0,
                                 "fixed": 0})
    tx = gcs(clock=clock)
    first, second = tx.encode(heartbeat()), tx.encode(heartbeat())
    frames = [first, second, first, second,  # good, good, replayed, replayed
              gcs(None).encode(radio), gcs(None).encode(radio),  # unsigned but allowed
              gcs(None).encode(heartbeat()), gcs(None).encode(heartbeat()),  # unsigned: refused
              gcs(OTHER).encode(heartbeat()), gcs(OTHER).encode(heartbeat()),  # another key
              gcs(link_id=3, clock=Clock(clock.t - 120)).encode(heartbeat()),  # two old captures, two new streams
              gcs(link_id=4, clock=Clock(clock.t - 120)).encode(heartbeat())]
    delivered = sum(len(rx.decode(f)) for f in frames)
    assert delivered == 4
    assert rx.signing.stats.as_dict() == {"signed_out": 0, "good": 2, "unsigned_accepted": 2, "unsigned_rejected": 2,
                                          "bad_signature": 2, "replayed": 2, "stale": 2}
    assert rx.signing.stats.rejected == 8
    assert tx.signing.stats.signed_out == 2 and tx.signing.stats.as_dict()["signed_out"] == 2


def test_a_new_stream_exactly_60_s_behind_is_still_taken():
    """The C library refuses a new stream only when timestamp + 60 s < ours: exactly 60 s behind is accepted."""
    clock = Clock(EPOCH_2015 + 1000.0)  # a whole number of ticks
    rx = Codec(0, 0, Signing(KEY, 0, clock=clock))
    edge = gcs(link_id=3, clock=Clock(clock.t - 60.0)).encode(heartbeat())
    assert parse_trailer(edge)[1] + NEW_STREAM_WINDOW == rx.signing.now()
    assert len(rx.decode(edge)) == 1
    past = gcs(link_id=4, clock=Clock(clock.t - 60.00001)).encode(heartbeat())
    assert rx.decode(past) == [] and rx.signing.stats.stale == 1


def test_the_first_timestamp_is_now_or_1_before_the_epoch():
    """max(last + 1, now) from last = 0: a clock before 2015 (timestamp 0) still signs with 1, 2, ..."""
    s = Signing(KEY, 1, clock=lambda: EPOCH_2015 - 100.0)
    assert [s.next_timestamp() for _ in range(3)] == [1, 2, 3]
    assert s.stats.signed_out == 3


def test_bad_keys_and_link_ids_are_refused_naming_the_value():
    with pytest.raises(ValueError, match="a signing key has 32 bytes, got 31"):
        Signing(KEY[:31], 1)
    for bad in (-1, 256):
        with pytest.raises(ValueError, match=f"link id {bad} is outside 0..255"):
            Signing(KEY, bad)
    assert Signing(KEY, 255).link_id == 255 and Signing(KEY, 0).link_id == 0


def test_for_role_gives_each_endpoint_its_link_id_allowed_messages_and_clock():
    sc = scenario({**merge_signing(follower_link_id=[5, 6, 7], leader_link_id=11, emulator_link_id=12),
                   "swarm": {"followers": 3}})
    clock = Clock()
    followers = [for_role(sc.signing, KEY, "follower", m, clock=clock) for m in (1, 2, 3)]
    assert [f.link_id for f in followers] == [5, 6, 7]
    assert followers[0].unsigned_ok == {message_id(n) for n in ("RADIO_STATUS", "ADSB_VEHICLE", "COLLISION")}
    assert followers[1].clock is clock and followers[1].now() == timestamp_of(clock.t)
    one = for_role(scenario(merge_signing(follower_link_id=9)).signing, KEY, "follower", 2)
    assert one.link_id == 9
    leader = for_role(sc.signing, KEY, "leader", clock=clock)
    assert (leader.link_id, leader.unsigned_ok, leader.clock) == (11, {message_id("RADIO_STATUS")}, clock)
    emulator = for_role(sc.signing, KEY, "emulator")
    assert (emulator.link_id, emulator.unsigned_ok) == (12, frozenset())
    assert leader.require and emulator.require
    with pytest.raises(ValueError, match="unknown signing role 'pilot'"):
        for_role(sc.signing, KEY, "pilot")


def merge_signing(**kw) -> dict:
    return {"signing": {**SIGNED["signing"], **kw}}


def test_keys_come_from_an_env_var_or_a_file_and_problems_never_show_them(tmp_path):
    hexkey = KEY.hex()
    sc = scenario(merge_signing(key_env="SWARM_K"))
    assert load_key(sc.signing, "s.toml", {"SWARM_K": hexkey + "\n"}) == KEY
    assert load_key(scenario().signing, "s.toml", {}) is None  # signing off: no key wanted
    for value, reason in ((hexkey[:40], "holds 40 characters"), ("zz" * 32, "not all hexadecimal"),
                          ("00" * 32, "all zeros")):
        with pytest.raises(ScenarioError) as exc:
            load_key(sc.signing, "s.toml", {"SWARM_K": value})
        text = str(exc.value)
        assert "s.toml" in text and "signing.key_env" in text and reason in text and value not in text
    with pytest.raises(ScenarioError, match="environment variable SWARM_K is not set"):
        load_key(sc.signing, "s.toml", {})
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_key(scenario(merge_signing(key_env=None, key_file=str(raw))).signing, "s.toml") == KEY
    assert hexkey not in repr(Signing(KEY, 1)) and "secret" not in repr(Signing(KEY, 1))


# -- a follower with the key --------------------------------------------------------------------------------------
def follower_host():
    sc = scenario({"swarm": {"followers": 1}, **SIGNED})
    return build_host(sc, [1], key=KEY), sc


def outbox(host) -> list[bytes]:
    return [data for _, _, data in host.outbox()]


def acks(host, codec: Codec) -> list:
    return [m for d in outbox(host) for m in codec.decode(d) if m.get_type() == "COMMAND_ACK"]


def test_a_follower_obeys_signed_commands_and_signs_everything_it_sends():
    host, _ = follower_host()
    core = host.cores[0]
    client = gcs()
    assert host.receive(0, "api", client.encode(arm()), host.now) == 1  # trusted: may re-point the link
    got = acks(host, client)
    assert [a.result for a in got] == [mav.MAV_RESULT_ACCEPTED] and core.status.armed
    assert all(a.get_signed() for a in got)
    host.advance(host.now + 1.5)  # a second of telemetry
    frames = outbox(host)
    assert frames
    check = Codec(0, 0, Signing(KEY, 9))
    msgs = [m for d in frames for m in check.decode(d)]
    assert msgs and check.signing.stats.good == len(msgs) and check.signing.stats.rejected == 0
    assert {m.get_type() for m in msgs} >= {"HEARTBEAT", "ODOMETRY", "ATTITUDE"}


@pytest.mark.parametrize("sender, counter", [("unsigned", "unsigned_rejected"), ("wrong key", "bad_signature")])
def test_a_follower_rejects_unsigned_and_wrongly_signed_commands_and_setpoints(sender, counter):
    host, _ = follower_host()
    core = host.cores[0]
    client = gcs(None) if sender == "unsigned" else gcs(OTHER)
    before = dict(core.stats)
    assert host.receive(0, "api", client.encode(arm()), host.now) == 0  # nothing trusted: the link stays put
    assert acks(host, gcs()) == [] and not core.status.armed
    for k in range(5):
        assert host.receive(0, "api", client.encode(setpoint(x=float(k))), host.now) == 0
    st = core.codec.signing.stats
    assert getattr(st, counter) == 6 and st.good == 0
    assert core.stats.get("setpoints", 0) == before.get("setpoints", 0)
    assert core.stats.get("commands", 0) == before.get("commands", 0)


def test_a_follower_rejects_replayed_commands_and_setpoints():
    host, _ = follower_host()
    core = host.cores[0]
    client = gcs()
    arm_frame = client.encode(arm())
    host.receive(0, "api", arm_frame, host.now)
    host.receive(0, "api", client.encode(arm(value=0.0)), host.now)  # disarm (on the ground)
    acks(host, client)
    assert not core.status.armed
    host.receive(0, "api", arm_frame, host.now)  # a recorded arm command, played again
    assert not core.status.armed and acks(host, client) == []
    sp = client.encode(setpoint(x=3.0))
    host.receive(0, "api", sp, host.now)
    n = core.stats["setpoints"]
    for _ in range(3):
        host.receive(0, "api", sp, host.now)
    assert core.stats["setpoints"] == n
    assert core.codec.signing.stats.replayed == 4 and core.stats["commands"] == 2


def test_the_exit_report_shows_the_counters():
    import io

    from swarm_sim.runner import report

    host, _ = follower_host()
    host.receive(0, "api", gcs(None).encode(arm()), host.now)
    host.receive(0, "api", gcs(OTHER).encode(arm()), host.now)
    out = io.StringIO()
    report(host, [1], out)
    lines = out.getvalue().splitlines()
    assert "rejected: unsigned 1, bad signature 1, replayed 0, stale 0" in lines[0]
    stats = json.loads(lines[1].split(" ", 1)[1])
    assert stats["role"] == "follower 1" and stats["unsigned_rejected"] == 1 and stats["bad_signature"] == 1


# -- the channel emulator in the trust domain ---------------------------------------------------------------------
@pytest.fixture
def signed_emulator():
    """A real emulator (both halves, real UDP ports) with the key, its radio running in real time at slot 0; a
    leader's socket that sends to follower 1's leader-side port, and a socket where follower 1 listens."""
    import fuzz
    from link.emulator import Emulator, RealtimeRadio
    from net_helpers import free_udp_block, leader_to_follower_1
    from swarm_sim.paper_model import paper_setup

    bases = [free_udp_block([0, 1]) for _ in range(4)]
    sc = scenario({"swarm": {"followers": 2}, "run": {"slots": 100},
                   "sim": {"api_local_base": bases[0], "api_remote_base": bases[1]},
                   "link": {"follower_remote_base": bases[2], "follower_local_base": bases[3]},
                   "zenoh": {"prefix": f"test/sig{os.getpid()}"}, **SIGNED})
    with fuzz.isolated_session() as session:
        emu = Emulator(sc, session, side="both", key=KEY)
        emu.open()
        leader = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        leader.bind(("127.0.0.1", bases[1]))  # where the port plan's leader is (the emulator hears no one else)
        follower = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        follower.bind(("127.0.0.1", bases[3]))
        follower.settimeout(0.3)
        emu.started = True
        rt = RealtimeRadio(emu, time.time())
        draws = paper_setup(sc, streams=("fading", "pilot_noise", "channel_noise", "loss_uniform")).draws
        rt.radio.begin_realtime(*[draws.take(n, 0) for n in ("fading", "pilot_noise", "channel_noise",
                                                              "loss_uniform")])
        rt.slot = 0
        emu.realtime = rt

        through = leader_to_follower_1(emu, leader, follower, bases[0])  # what reaches follower 1

        try:
            yield sc, emu, through
        finally:
            emu.close()
            leader.close()
            follower.close()


def test_the_emulator_drops_forged_unsigned_and_replayed_leader_frames(signed_emulator):
    sc, emu, through = signed_emulator
    c = sc.leader.connection
    leader = Codec(c.sysid, c.compid, for_role(sc.signing, KEY, "leader"))
    genuine = leader.encode(setpoint(target=1, x=0.5))
    assert len(through(genuine)) == 1
    assert through(Codec(c.sysid, c.compid, Signing(OTHER, 1)).encode(setpoint(target=1, x=9.0))) == []
    assert through(Codec(c.sysid, c.compid).encode(setpoint(target=1, x=9.0))) == []
    assert through(genuine) == []  # a replay
    st = emu.signing_stats(1)["from leader"]
    assert (st.good, st.bad_signature, st.unsigned_rejected, st.replayed) == (1, 1, 1, 1)
    # a command is not perturbed: it reaches the follower as the leader signed it, byte for byte
    cmd = leader.encode(arm(target=1))
    assert through(cmd) == [cmd]


def test_the_emulator_re_signs_perturbed_setpoints_with_its_link_id_and_the_follower_takes_them(signed_emulator):
    sc, emu, through = signed_emulator
    c = sc.leader.connection
    leader = Codec(c.sysid, c.compid, for_role(sc.signing, KEY, "leader"))
    out = through(leader.encode(setpoint(target=1, x=0.5)))
    assert len(out) == 1
    link_id, _ = parse_trailer(out[0])
    assert link_id == sc.signing.emulator_link_id == 2
    check = Codec(0, 0, Signing(KEY, 9))
    (msg,) = check.decode(out[0])
    assert msg.get_signed() and msg.get_srcSystem() == c.sysid and msg.x != 0.5  # H Hhat^+ s + v, not s
    host = build_host(sc, [1, 2], key=KEY)  # follower 1 with the key takes the re-signed setpoint
    core = host.cores[0]
    host.receive(0, "api", out[0], host.now)
    assert core.stats["setpoints"] == 1 and core.codec.signing.stats.good == 1
    assert (2, c.sysid, c.compid) in core.codec.signing.streams
    host.receive(0, "api", out[0], host.now)  # the re-signed frame replayed: refused too
    assert core.stats["setpoints"] == 1 and core.codec.signing.stats.replayed == 1


# -- whole runs: real processes -----------------------------------------------------------------------------------
def _secret_free(folder, key: bytes) -> list[str]:
    """Files under ``folder`` that hold the key (hex in either case, or its raw bytes)."""
    bad = []
    for f in folder.rglob("*"):
        if f.is_file():
            data = f.read_bytes()
            if key.hex().encode() in data.lower() or key in data:
                bad.append(str(f))
    return bad


def test_a_signed_distributed_run_completes_equal_to_the_engine_and_the_key_stays_secret(tmp_path):
    import numpy as np

    from groundstation.lab.engine import run
    from net_helpers import Proc, swarm
    from test_distributed import RUN, read_out, write_scenario

    key = os.urandom(32)
    path = write_scenario(tmp_path, {"run": {"slots": 40}, "signing": {"enabled": True, "key_env": "SWARM_RUN_KEY"}})
    p = Proc(swarm("run", str(path), "--out", str(tmp_path / "out"), "--no-plots"), tmp_path / "run.log",
             env={"SWARM_RUN_KEY": key.hex()})
    try:
        p.p.wait(timeout=180)
    finally:
        p.stop()
    assert p.p.returncode == 0, p.log.read_text()
    summary, cost, delta = read_out(tmp_path)
    engine = run(scenario({"run": {"slots": 40}}, base=RUN))
    assert summary["status"] == "completed" and summary["slots_completed"] == 40
    np.testing.assert_array_equal(cost, engine.log.cost)  # signing changes nothing in the run
    np.testing.assert_array_equal(delta, engine.log.delta)
    sg = summary["signing"]
    assert sg["key_source"] == "environment SWARM_RUN_KEY" and not any(sg["rejected"].values()), sg
    counters = sg["counters"]
    assert set(counters) >= {"leader", "link re-signed", *(f"follower {m}" for m in (1, 2, 3, 4))}
    assert counters["link re-signed"]["signed_out"] == int(delta.sum())  # every delivered setpoint re-signed
    for m in (1, 2, 3, 4):
        f = counters[f"follower {m}"]
        assert f["good"] > 40 and f["signed_out"] > 40 and f["unsigned_accepted"] == 0
        assert counters[f"link {m} from leader"]["good"] > 40 and counters[f"link {m} from follower"]["good"] > 40
    assert counters["leader"]["good"] > 4 * 40
    assert _secret_free(tmp_path, key) == [], "the key leaked into the results or a log"
    assert "SWARM_RUN_KEY" in (tmp_path / "out" / "scenario.toml").read_text()  # the name, never the value


def test_a_run_without_its_key_stops_before_any_process_starts(tmp_path):
    from net_helpers import Proc, swarm
    from test_distributed import write_scenario

    path = write_scenario(tmp_path, {"signing": {"enabled": True, "key_env": "SWARM_NO_SUCH_KEY"}})
    assert "SWARM_NO_SUCH_KEY" not in os.environ
    p = Proc(swarm("run", str(path), "--out", str(tmp_path / "out"), "--no-plots"), tmp_path / "run.log")
    try:
        p.p.wait(timeout=60)
    finally:
        p.stop()
    text = p.log.read_text()
    assert p.p.returncode == 2, text
    assert "signing.key_env" in text and "environment variable SWARM_NO_SUCH_KEY is not set" in text
    assert "Traceback" not in text and " processes (" not in text  # nothing was started


FORMATION_KEYS = ("a.key", "b.key")


@pytest.mark.parametrize("case", ["wrong key", "followers without signing"])
def test_a_leader_with_another_key_than_the_followers_fails_clearly_and_fast(tmp_path, case):
    """Real `swarm sim` quadrotors and `swarm leader` (no emulator, no Zenoh): the leader hears nothing it can
    verify, stops at discovery with the counters and the likely cause, and does not hang."""
    from net_helpers import Proc, ROOT, sim_ports, swarm, toml_table
    from swarm_scenario.load import read_toml

    for name in FORMATION_KEYS:
        (tmp_path / name).write_text(os.urandom(32).hex() + "\n")
    ports = sim_ports(3)
    table = read_toml(ROOT / "configs" / "px4" / "formation.toml")
    table["sim"].update(ports)
    table.setdefault("leader", {}).setdefault("connection", {})["discovery_timeout_s"] = 3.0
    table["signing"] = {"enabled": True, "key_file": "a.key"}
    scen = tmp_path / "signed.toml"
    scen.write_text(toml_table(table))
    sim_set = ["--set", "signing.enabled=false"] if case == "followers without signing" else []
    sim = Proc(swarm("sim", str(scen), "--duration", "60", *sim_set), tmp_path / "sim.log")
    urls = [f"--connect=udpin://127.0.0.1:{ports['api_remote_base'] + i}" for i in range(3)]
    started = time.monotonic()
    leader_set = ["--set", f'signing.key_file="{tmp_path / "b.key"}"'] if case == "wrong key" else []
    leader = Proc(swarm("leader", str(scen), "--out", str(tmp_path / "out"), "--no-plots", *urls, *leader_set),
                  tmp_path / "leader.log")
    try:
        leader.p.wait(timeout=60)
        took = time.monotonic() - started
        text = leader.output()
        assert leader.p.returncode == 3, text
        assert took < 30, took
        assert "no heartbeat from follower(s) [1, 2, 3] within 3 s; signing: 0 frames verified" in text, text
        if case == "wrong key":
            assert "bad signature" in text and "signed with another key" in text
        else:
            assert "the followers do not sign" in text
        assert "Traceback" not in text
        stats = json.loads(next(ln for ln in text.splitlines() if ln.startswith("signing-stats "))[14:])
        assert stats["good"] == 0 and (stats["bad_signature"] if case == "wrong key" else
                                        stats["unsigned_rejected"]) > 3  # at least a heartbeat from each
    finally:
        leader.stop()
        sim.stop()
    for name in FORMATION_KEYS:
        key = bytes.fromhex((tmp_path / name).read_text())
        assert _secret_free(tmp_path / "out", key) == [] and key.hex() not in text


def test_pymavlink_with_setup_signing_talks_to_a_signed_follower_and_an_unsigned_one_is_refused(tmp_path):
    """A third-party client: pymavlink's own mavutil connection, signing with setup_signing."""
    from pymavlink import mavutil

    from net_helpers import Proc, sim_ports, swarm, toml_table

    key = os.urandom(32)
    (tmp_path / "k.key").write_bytes(key)
    ports = sim_ports(1)
    table = {"run": {"name": "sitl"}, "swarm": {"followers": 1, "model": "quadrotor"}, "sim": ports,
             "signing": {"enabled": True, "key_file": "k.key"}}
    path = tmp_path / "sitl.toml"
    path.write_text(toml_table(table))
    sim = Proc(swarm("sim", str(path)), tmp_path / "sim.log")
    plain = signed = None
    try:
        # first a client without the key: it hears the (signed) heartbeat, but its arm command is refused
        plain = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports['api_remote_base']}", source_system=250)
        assert plain.wait_heartbeat(timeout=15) is not None
        plain.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert plain.recv_match(type="COMMAND_ACK", blocking=True, timeout=2) is None
        plain.close()
        plain = None
        signed = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports['api_remote_base']}", source_system=251)
        signed.setup_signing(key, sign_outgoing=True, link_id=3)
        hb = signed.wait_heartbeat(timeout=15)
        assert hb is not None and hb.get_signed()
        signed.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == 0 and ack.target_system == 251 and ack.get_signed()
        assert signed.mav.signing.goodsig_count > 0 and signed.mav.signing.badsig_count == 0
    finally:
        for c in (plain, signed):
            if c is not None:
                c.close()
        sim.stop()
    text = sim.log.read_text()
    stats = json.loads(next(ln for ln in text.splitlines() if ln.startswith("signing-stats "))[14:])
    assert stats["unsigned_rejected"] >= 1 and stats["good"] >= 1, text
    assert key.hex() not in text
