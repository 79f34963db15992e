"""Intruders on one machine, written as the attack: one stray datagram, one spoofed HEARTBEAT, a port stolen.

The channel emulator and the leader each answer one peer per identity, bound to the address it was configured
or discovered at (mavwire.peer); a datagram from anywhere else never re-points them (docs/reliability.md,
"Intruders on one machine").  Real sockets on loopback; the processes of whole runs: tests/test_intruder_runs.py.
"""
from __future__ import annotations

import errno
import socket
import threading
import time

import numpy as np
import pytest

from conftest import scenario
from fuzz import isolated_session
from mavwire.codec import Codec, Msg, mav
from mavwire.peer import ADMIT, CONFLICT, MOVED, PeerBinding
from net_helpers import free_udp_block
from swarm_scenario.load import merge

LEADER = (245, 190)
A, B, C = ("127.0.0.1", 40001), ("127.0.0.1", 40002), ("127.0.0.1", 40003)


# -- the rule ---------------------------------------------------------------------------------------------------
def test_a_discovered_peer_is_kept_against_claims_until_it_has_been_silent():
    b = PeerBinding(rebind_after_s=5.0)
    assert b.claim(A, 0.0, valid=False) == CONFLICT and b.address is None  # garbage discovers nothing
    assert b.claim(A, 0.0, valid=True) == MOVED and b.address == A  # discovered
    assert b.claim(B, 1.0, valid=True) == CONFLICT and b.address == A  # a valid claim while A speaks: ignored
    assert b.claim(A, 2.0, valid=False) == ADMIT  # the peer's own garbage is the receiver's to count
    assert b.claim(B, 6.9, valid=True) == CONFLICT  # A spoke at 2.0: silent 4.9 s
    assert b.claim(B, 7.0, valid=False) == CONFLICT  # silent 5 s, but not a valid claim
    assert b.claim(B, 7.0, valid=True) == MOVED and b.address == B  # a vehicle that came back at another port
    assert b.conflicts == {A: 1, B: 3} and b.moves == 2


def test_the_port_plans_peer_once_heard_is_never_replaced_and_always_takes_its_place_back():
    b = PeerBinding(default=A, opened_at=10.0, rebind_after_s=5.0)
    assert b.claim(B, 12.0, valid=True) == CONFLICT  # the default has had 2 s to speak: a stranger waits
    assert b.claim(B, 15.0, valid=True) == MOVED  # 5 s and not a word: the vehicle is elsewhere (discovered)
    assert b.claim(A, 16.0, valid=True) == MOVED and b.address == A  # the default takes its place back
    b = PeerBinding(default=A, rebind_after_s=5.0)
    assert b.address == A
    assert b.claim(B, 0.0, valid=True) == MOVED  # A never spoke (and no opened_at): a peer elsewhere is discovered
    assert b.claim(A, 0.5, valid=False) == CONFLICT  # the default takes it back only with a valid frame
    assert b.claim(A, 1.0, valid=True) == MOVED and b.address == A
    assert b.claim(B, 100.0, valid=True) == CONFLICT  # the default has spoken: never replaced, however silent
    fixed = PeerBinding(default=A, fixed=True)  # a udpout remote
    assert fixed.claim(B, 0.0, valid=True) == CONFLICT and fixed.address == A


# -- the channel emulator ---------------------------------------------------------------------------------------
def _udp(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.02)
    return s


def _received(s: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(s.recv(65535))
        except (socket.timeout, BlockingIOError):
            return out


class Bench:
    """A real channel emulator (both halves) for one follower, with the leader and the follower as sockets at the
    port plan's addresses, and a stranger at another."""

    def __init__(self, session, key=None, extra=None):
        import random

        from link.emulator import Emulator

        rng = random.Random()
        b = [free_udp_block([0]) for _ in range(4)]
        table = {"swarm": {"followers": 1}, "sim": {"api_local_base": b[0], "api_remote_base": b[1]},
                 "link": {"follower_remote_base": b[2], "follower_local_base": b[3]},
                 "zenoh": {"prefix": f"test/intruder{rng.randrange(1 << 30)}"}}
        if key is not None:
            table["signing"] = {"enabled": True, "key_env": "SWARM_TEST_UNUSED"}
        self.sc = scenario(merge(table, extra or {}))
        self.emu = Emulator(self.sc, session, side="both", key=key)
        try:
            self.emu.open()
            self.leader, self.follower, self.stranger = _udp(b[1]), _udp(b[3]), _udp()
        except OSError:
            self.emu.close()
            raise
        self.leader_side, self.follower_side = ("127.0.0.1", b[0]), ("127.0.0.1", b[2])
        self.gcs, self.vehicle = Codec(*LEADER), Codec(1, 1)

    def pump(self, n: int = 3) -> None:
        for _ in range(n):
            self.emu.pump_udp(timeout=0.02)

    def close(self) -> None:
        self.emu.close()
        for s in (self.leader, self.follower, self.stranger):
            s.close()

    def arm(self) -> bytes:
        return self.gcs.encode(Msg("COMMAND_LONG", {"target_system": 1, "target_component": 1, "confirmation": 0,
                                                    "command": mav.MAV_CMD_COMPONENT_ARM_DISARM,
                                                    **{f"param{i}": 1.0 if i == 1 else 0.0 for i in range(1, 8)}}))

    def heartbeat(self, codec: Codec) -> bytes:
        return codec.encode(Msg("HEARTBEAT", {"type": mav.MAV_TYPE_QUADROTOR, "autopilot": mav.MAV_AUTOPILOT_PX4,
                                              "base_mode": 0, "custom_mode": 0, "system_status": 4,
                                              "mavlink_version": 3}))


def retry_ports(make, tries: int = 5):
    """``make()``, again on new ports if one was taken between probing and binding (other tests, other processes)."""
    for attempt in range(tries):
        try:
            return make()
        except OSError:
            if attempt == tries - 1:
                raise


@pytest.fixture
def bench():
    with isolated_session() as session:
        b = retry_ports(lambda: Bench(session))
        try:
            yield b
        finally:
            b.close()


STRAYS = {"empty": b"", "8 garbage bytes": bytes(range(1, 9)), "half a frame": None}


@pytest.mark.parametrize("stray", sorted(STRAYS))
def test_one_stray_datagram_to_either_side_re_points_nothing(bench, stray):
    """The issue's attack: one datagram (empty, garbage, a cut frame) to a port of the emulator used to re-point
    it at the sender, and the frames of that port went there: the leader lost the follower."""
    data = STRAYS[stray] if STRAYS[stray] is not None else bench.heartbeat(bench.vehicle)[:9]
    bench.follower.sendto(bench.heartbeat(bench.vehicle), bench.follower_side)  # both peers speak first
    bench.leader.sendto(bench.arm(), bench.leader_side)
    bench.pump()
    assert _received(bench.leader) and _received(bench.follower)
    for target in (bench.follower_side, bench.leader_side):
        bench.stranger.sendto(data, target)
    bench.pump()
    bench.follower.sendto(bench.heartbeat(bench.vehicle), bench.follower_side)
    bench.leader.sendto(bench.arm(), bench.leader_side)
    bench.pump()
    assert len(_received(bench.leader)) == 1 and len(_received(bench.follower)) == 1  # still each other's
    assert _received(bench.stranger) == []
    c = bench.emu.counters[1]
    assert c["leader-side datagrams from another address ignored"] == 1
    assert c["follower-side datagrams from another address ignored"] == 1


def test_valid_frames_from_a_stranger_are_ignored_not_forwarded(bench, capsys):
    """A stranger that sends well-formed frames - the follower's heartbeat, the leader's command - neither gets
    the port nor has its frames forwarded."""
    bench.follower.sendto(bench.heartbeat(bench.vehicle), bench.follower_side)
    bench.leader.sendto(bench.arm(), bench.leader_side)
    bench.pump()
    _received(bench.leader), _received(bench.follower)
    for _ in range(3):
        bench.stranger.sendto(bench.heartbeat(Codec(1, 1)), bench.follower_side)  # "I am follower 1"
        bench.stranger.sendto(bench.arm(), bench.leader_side)  # "I am the leader: arm"
    bench.pump()
    assert _received(bench.leader) == [] and _received(bench.follower) == [] and _received(bench.stranger) == []
    bench.follower.sendto(bench.heartbeat(bench.vehicle), bench.follower_side)
    bench.pump()
    assert len(_received(bench.leader)) == 1
    c = bench.emu.counters[1]
    assert c["leader-side datagrams from another address ignored"] == 3
    assert c["follower-side datagrams from another address ignored"] == 3
    out = capsys.readouterr().out
    assert out.count("ignored a datagram") == 2, out  # reported once per port and address


def test_a_leader_elsewhere_is_configured_not_discovered():
    """Only the port plan's leader is heard, even before it has spoken; a leader elsewhere is named in the scenario
    (``link.leader_host``, ``sim.api_remote_base``; a host name is resolved)."""
    with isolated_session() as session:
        elsewhere = _udp()
        try:
            b = retry_ports(lambda: Bench(session))
            elsewhere.sendto(b.arm(), b.leader_side)
            b.pump()
            assert _received(b.follower) == []
            b.close()
            b = retry_ports(lambda: Bench(session, extra={"link": {"leader_host": "localhost"}}))
            b.leader.sendto(b.arm(), b.leader_side)
            b.pump()
            assert len(_received(b.follower)) == 1
            b.close()
        finally:
            elsewhere.close()


def test_with_signing_a_stranger_needs_the_key_and_still_cannot_take_a_confirmed_port():
    from mavwire.signing import Signing

    key = bytes(range(1, 33))
    with isolated_session() as session:
        b = retry_ports(lambda: Bench(session, key=key))
        try:
            signed_gcs = Codec(*LEADER, Signing(key, 1))
            signed_vehicle = Codec(1, 1, Signing(key, 0))
            b.gcs = signed_gcs
            b.follower.sendto(b.heartbeat(signed_vehicle), b.follower_side)
            b.leader.sendto(b.arm(), b.leader_side)
            b.pump()
            assert len(_received(b.leader)) == 1 and len(_received(b.follower)) == 1
            b.stranger.sendto(b.heartbeat(Codec(1, 1)), b.follower_side)  # unsigned
            b.stranger.sendto(b.heartbeat(Codec(1, 1, Signing(key, 0))), b.follower_side)  # even signed
            b.pump()
            b.follower.sendto(b.heartbeat(signed_vehicle), b.follower_side)
            b.pump()
            assert len(_received(b.leader)) == 1 and _received(b.stranger) == []
            assert b.emu.counters[1]["follower-side datagrams from another address ignored"] == 2
        finally:
            b.close()


# -- the leader -------------------------------------------------------------------------------------------------
class LeaderBench:
    def __init__(self, followers: int = 1):
        from groundstation.leader import LeaderProcess

        b = free_udp_block([0, 100])
        self.sc = scenario({"swarm": {"followers": followers}, "sim": {"api_remote_base": b, "api_local_base": b + 100}})
        self.lines: list[str] = []
        out = _Lines(self.lines)
        self.leader = LeaderProcess(self.sc, None, None, out=out)
        try:
            self.leader.open()
            self.port = ("127.0.0.1", b)
            self.vehicle, self.stranger = _udp(b + 100), _udp()  # vehicle 1 where PX4 instance 0 sends from
        except OSError:
            self.leader.close()
            raise

    def pump(self, n: int = 3) -> None:
        for _ in range(n):
            self.leader.pump(0.02)

    def close(self) -> None:
        self.leader.close()
        self.vehicle.close()
        self.stranger.close()


class _Lines:
    def __init__(self, into: list[str]):
        self.into = into

    def write(self, text: str) -> None:
        self.into.append(text)

    def flush(self) -> None:
        pass


def heartbeat(sysid: int, custom_mode: int, armed: bool = False) -> bytes:
    return Codec(sysid, 1).encode(Msg("HEARTBEAT", {
        "type": mav.MAV_TYPE_QUADROTOR, "autopilot": mav.MAV_AUTOPILOT_PX4, "custom_mode": custom_mode,
        "base_mode": mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0),
        "system_status": 4, "mavlink_version": 3}))


@pytest.fixture
def lbench():
    b = retry_ports(LeaderBench)
    try:
        yield b
    finally:
        b.close()


def test_a_spoofed_heartbeat_neither_steers_the_leader_nor_reaches_its_view(lbench):
    """The issue's attack: a HEARTBEAT with follower 1's system id from another address made the leader send follower
    1's setpoints there, and the run stalled.  Now the claim is counted, reported and ignored."""
    from mavwire import px4

    view = lbench.leader.core.views[0]
    lbench.vehicle.sendto(heartbeat(1, px4.encode_custom_mode(*px4.FlightMode.HOLD.value)), lbench.port)
    lbench.pump()
    assert view.heartbeat_at > 0 and not view.armed
    heard = view.heartbeat_at
    for _ in range(5):
        lbench.stranger.sendto(heartbeat(1, px4.encode_custom_mode(*px4.FlightMode.OFFBOARD.value), armed=True), lbench.port)
    lbench.pump()
    assert view.heartbeat_at == heard and not view.armed and not view.in_offboard  # the view is the vehicle's
    lbench.leader.send(0, lbench.leader.core.heartbeat(0))
    assert len(_received(lbench.vehicle)) == 1 and _received(lbench.stranger) == []
    assert lbench.leader.conflicts == [5]
    said = "".join(lbench.lines)
    assert said.count("ignored a datagram claiming vehicle 1") == 1 and "it is heard at 127.0.0.1:" in said
    lbench.leader.report_claims()
    assert "vehicle 1 5" in "".join(lbench.lines)


def test_a_heartbeat_claiming_another_vehicle_on_a_vehicles_port_is_ignored():
    """Found by the run under attack: "I am vehicle 2" on vehicle 1's port was a first claim of that connection and
    reached vehicle 2's view.  A vehicle is bound across all of the leader's connections."""
    b = retry_ports(lambda: LeaderBench(followers=2))
    try:
        b.vehicle.sendto(heartbeat(1, 0), b.port)
        b.stranger.sendto(heartbeat(2, 0), b.port)  # on vehicle 1's port, from a stranger
        b.vehicle.sendto(heartbeat(2, 0), b.port)  # and from vehicle 1's own address
        b.pump()
        assert np.isfinite(b.leader.core.views[0].heartbeat_at)
        assert not np.isfinite(b.leader.core.views[1].heartbeat_at) and b.leader.conflicts == [0, 2]
    finally:
        b.close()


def test_a_valid_heartbeat_from_a_stranger_before_the_vehicle_speaks_takes_nothing(lbench):
    """On the port plan's ports the leader knows where each vehicle speaks from: a stranger that speaks first gets
    no vehicle (the issue's spoofed heartbeat, sent at the leader's start)."""
    lbench.stranger.sendto(heartbeat(1, 0), lbench.port)
    lbench.pump()
    assert not np.isfinite(lbench.leader.core.views[0].heartbeat_at) and lbench.leader.conflicts == [1]
    lbench.vehicle.sendto(heartbeat(1, 0), lbench.port)
    lbench.pump()
    assert np.isfinite(lbench.leader.core.views[0].heartbeat_at)


def test_with_connect_urls_a_vehicle_is_bound_where_it_is_first_heard(tmp_path):
    """``--connect udpin://...``: the vehicles may be anywhere; the first valid claim binds, later claims from
    elsewhere are ignored while it speaks."""
    from groundstation.leader import LeaderProcess

    b = free_udp_block([0])
    sc = scenario({"swarm": {"followers": 1}})
    leader = LeaderProcess(sc, None, None, out=_Lines([]), urls=[f"udpin://127.0.0.1:{b}"])
    leader.open()
    first, second = _udp(), _udp()
    try:
        first.sendto(heartbeat(1, 0), ("127.0.0.1", b))
        for _ in range(3):
            leader.pump(0.02)
        second.sendto(heartbeat(1, 0), ("127.0.0.1", b))
        for _ in range(3):
            leader.pump(0.02)
        leader.send(0, leader.core.heartbeat(0))
        assert len(_received(first)) == 1 and _received(second) == [] and leader.conflicts == [1]
    finally:
        leader.close()
        first.close()
        second.close()


def test_a_stray_datagram_before_discovery_binds_nothing(lbench):
    lbench.stranger.sendto(b"\x00" * 8, lbench.port)
    lbench.stranger.sendto(heartbeat(1, 0)[:-1] + b"\xff\xff", lbench.port)  # the leader's decoder resyncs: garbage
    lbench.pump()
    assert not np.isfinite(lbench.leader.core.views[0].heartbeat_at)
    lbench.vehicle.sendto(heartbeat(1, 0), lbench.port)
    lbench.pump()
    lbench.leader.send(0, lbench.leader.core.heartbeat(0))
    assert len(_received(lbench.vehicle)) == 1 and _received(lbench.stranger) == []


def test_the_leaders_listen_port_cannot_be_bound_a_second_time(lbench):
    """With SO_REUSEADDR on the leader's socket, any local user's socket that set it too could bind the same port and
    receive the datagrams meant for the leader (Linux gives unicast UDP to the last one bound)."""
    thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        with pytest.raises(OSError) as exc:
            thief.bind(lbench.port)
        assert exc.value.errno == errno.EADDRINUSE
    finally:
        thief.close()


# -- orderly shutdown -------------------------------------------------------------------------------------------
def _flood(stop: threading.Event, s: socket.socket, port) -> None:
    data = heartbeat(1, 0)
    while not stop.is_set():
        try:
            s.sendto(data, port)
        except OSError:
            pass


def test_the_leader_closes_its_sockets_and_tlogs_only_after_its_udp_thread_has_stopped(tmp_path):
    """A completed run's log said ``OSError: Bad file descriptor`` (the UDP thread read a socket close() had shut)
    and Ctrl-C showed ``ValueError: write to closed file`` (a tlog).  close() now joins the thread first."""
    from groundstation.leader import LeaderProcess

    errors = []
    old = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    try:
        for i in range(20):
            b = free_udp_block([0, 100])
            sc = scenario({"swarm": {"followers": 1}, "sim": {"api_remote_base": b, "api_local_base": b + 100}})
            (tmp_path / f"t{i}").mkdir()
            leader = LeaderProcess(sc, None, tmp_path / f"t{i}", out=_Lines([]))
            leader.open()
            stop, vehicle = threading.Event(), _udp(b + 100)
            flood = threading.Thread(target=_flood, args=(stop, vehicle, ("127.0.0.1", b)))
            flood.start()
            leader.start_udp()
            time.sleep(0.02)
            thread = leader.udp_thread
            leader.close()
            stop.set()
            flood.join()
            vehicle.close()
            assert not thread.is_alive()
            assert (tmp_path / f"t{i}" / "follower-1.tlog").stat().st_size > 0
    finally:
        threading.excepthook = old
    assert errors == []


def test_the_emulator_stops_its_udp_thread_before_it_closes_the_ports():
    errors = []
    old = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    try:
        with isolated_session() as session:
            for _ in range(10):
                b = retry_ports(lambda: Bench(session))
                stop = threading.Event()
                flood = threading.Thread(target=_flood, args=(stop, b.follower, b.follower_side))
                flood.start()
                b.emu.start_udp()
                time.sleep(0.02)
                thread = b.emu.udp_thread
                b.emu.close()
                stop.set()
                flood.join()
                b.close()
                assert not thread.is_alive()
    finally:
        threading.excepthook = old
    assert errors == []
