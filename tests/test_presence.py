"""link.presence: who is on the fabric, from Zenoh liveliness tokens (pure core, SlotBoard waits, real sessions)."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from link.fabric import Missing, SlotBoard
from link.presence import Presence, key

P = "run/x"


def test_a_participant_is_gone_only_after_it_was_seen_and_comes_back_when_seen_again():
    pr = Presence(P, 4)
    pr.update(key(P, "sim", 2), alive=False, now=1.0)  # never seen: no evidence
    assert not pr.gone("sim", 2) and pr.malformed == 0
    pr.update(key(P, "sim", 2), alive=True)
    pr.update(key(P, "link", "follower"), alive=True)
    pr.update(key(P, "leader"), alive=True)
    assert not pr.gone("sim") and not pr.gone("link") and not pr.gone("leader")
    pr.update(key(P, "sim", 2), alive=False, now=5.0)
    assert pr.gone("sim", 2) and pr.gone("sim") and not pr.gone("sim", 3) and pr.left[("sim", 2)] == 5.0
    pr.update(key(P, "link", "follower"), alive=False)
    assert pr.gone("link") and pr.gone("link", "follower") and not pr.gone("link", "leader")
    pr.update(key(P, "sim", 2), alive=True)  # a restarted process
    assert not pr.gone("sim", 2)


@pytest.mark.parametrize("bad", ["other/alive/sim/1", f"{P}/alive/sim/0", f"{P}/alive/sim/5", f"{P}/alive/sim/x",
                                 f"{P}/alive/sim", f"{P}/alive/sim/1/2", f"{P}/alive/link/middle",
                                 f"{P}/alive/leader/1", f"{P}/alive/pilot", f"{P}/alive/", f"{P}/alive/sim/-1",
                                 f"{P}/alive/sim/ 1"])
def test_a_key_that_names_no_participant_is_counted_and_changes_nothing(bad):
    pr = Presence(P, 4)
    pr.update(bad, alive=True)
    pr.update(bad, alive=False)
    assert pr.malformed == 2 and not pr.here and not pr.left


def test_random_and_mutated_keys_never_raise():
    rng = np.random.default_rng(0)
    pr = Presence(P, 12)
    seeds = [key(P, "sim", 3), key(P, "link", "both"), key(P, "leader")]
    alphabet = list("abz019/*$#_-. ") + ["\u00e9", "\x00"]
    for i in range(20000):
        k = list(seeds[i % 3])
        for _ in range(int(rng.integers(1, 4))):
            j = int(rng.integers(0, len(k) + 1))
            op = int(rng.integers(0, 3))
            if op == 0 and k:
                del k[min(j, len(k) - 1)]
            elif op == 1:
                k.insert(j, alphabet[int(rng.integers(0, len(alphabet)))])
            elif k:
                k[min(j, len(k) - 1)] = alphabet[int(rng.integers(0, len(alphabet)))]
        pr.update("".join(k), alive=bool(i % 2))
    assert pr.malformed > 10000
    assert all(r in ("leader", "link", "sim") for r, _ in pr.here | set(pr.left))
    assert all(1 <= i <= 12 for r, i in pr.here | set(pr.left) if r == "sim")


def test_a_wait_for_a_participant_that_left_ends_at_once_naming_why():
    board = SlotBoard()
    pr = Presence(P, 4, board.notify)
    pr.update(key(P, "leader"), alive=True)

    def gone():
        return "the leader left the Zenoh fabric" if pr.gone("leader") else None

    threading.Timer(0.2, lambda: pr.update(key(P, "leader"), alive=False)).start()
    t0 = time.monotonic()
    with pytest.raises(Missing) as exc:
        board.wait(["leader"], 3, 30.0, lambda k: "slot report from the leader", gone=gone)
    assert time.monotonic() - t0 < 5.0  # not the 30 s timeout
    assert str(exc.value) == "slot 3: no slot report from the leader (the leader left the Zenoh fabric)"
    assert exc.value.why == "the leader left the Zenoh fabric"
    board.put("leader", 4, "report")  # what is there is taken, gone or not
    assert board.wait(["leader"], 4, 1.0, gone=gone) == {"leader": "report"}
    with pytest.raises(Missing, match="slot 5: no x within 0.3 s"):  # no gone(): the timeout as before
        board.wait_until(lambda: False, 0.3, "x", 5)


def test_a_token_seen_over_zenoh_goes_when_its_session_closes():
    """Two real peer sessions on loopback: the watcher sees the other's token, then sees it go."""
    from link import fabric, presence
    from swarm_scenario.schema import ZenohConfig
    from swarm_sim.host import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = fabric.open_session(ZenohConfig(prefix=P), listen=[ep], connect=[])
    try:
        pr = Presence(P, 4)
        sub = presence.watch(a, pr)
        b = fabric.open_session(ZenohConfig(prefix=P), listen=[], connect=[ep])
        token = presence.declare(b, P, "sim", 3)  # (kept: a dropped token is undeclared)
        deadline = time.monotonic() + 10
        while ("sim", 3) not in pr.here:
            assert time.monotonic() < deadline, "the token never arrived"
            time.sleep(0.02)
        closed = time.monotonic()
        b.close()
        while not pr.gone("sim", 3):
            assert time.monotonic() < deadline + 10, "the token never went"
            time.sleep(0.02)
        print(f"measured: token gone {time.monotonic() - closed:.3f} s after the session closed")
        sub.undeclare()
        del token
    finally:
        a.close()


def test_a_stream_that_seeks_to_a_slot_gives_the_draws_of_the_sequential_one():
    """A restarted process joins at slot T: it takes the plant noise the others' sequence has for T."""
    from swarm_scenario.draws import SeededDraws, SlotStream

    a = SlotStream(7, "plant_noise", (4, 9), chunk_values=100)  # 2 slots a chunk: the seek crosses many
    b = SlotStream(7, "plant_noise", (4, 9), chunk_values=100)
    seq = [a.take(t) for t in range(700)]
    b.seek(651)
    for t in range(651, 700):
        np.testing.assert_array_equal(b.take(t), seq[t])
    c, d = SeededDraws(7, 4, 12), SeededDraws(7, 4, 12)
    first = [c.take("plant_noise", t) for t in range(30)]
    d.seek("plant_noise", 29)
    np.testing.assert_array_equal(d.take("plant_noise", 29), first[29])


def test_neighbour_states_freeze_while_a_follower_is_lost_and_count_again_from_its_rejoin():
    from link import fabric
    from link.fabric import ZenohNeighbours
    from swarm_scenario.schema import ZenohConfig
    from swarm_sim.host import free_tcp_port

    session = fabric.open_session(ZenohConfig(prefix=P), listen=[f"tcp/127.0.0.1:{free_tcp_port()}"], connect=[])
    try:
        x0 = np.zeros((3, 9))
        nb = ZenohNeighbours(session, P, x0, hosted=[0], wait_s=2.0)
        state = lambda v: np.full((1, 9), v)  # noqa: E731
        for slot in range(1, 4):  # follower 2 (index 1) publishes slots 1..3
            nb._publisher.put(fabric.encode_states(slot, [2], state(slot)))
        deadline = time.monotonic() + 5
        while nb.received < 3:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        nb.lose(1, 4)  # lost from slot 4
        assert nb.get(1, 5)[0] == 3.0  # frozen at its newest state before the loss, without waiting
        nb._publisher.put(fabric.encode_states(6, [2], state(66)))  # a state while lost: ignored
        nb.rejoin(1, 8)
        nb._publisher.put(fabric.encode_states(8, [2], state(88)))  # back from slot 8: counts
        assert nb.get(1, 8)[0] == 88.0
        assert nb.get(1, 6)[0] == 3.0  # still frozen in between
        with pytest.raises(TimeoutError):  # back: a missing state is waited for again
            nb.get(1, 9)
        nb.lose(1, 10)  # lost again after the takeback: frozen at its newest state before 10
        assert nb.get(1, 11)[0] == 88.0
        nb.close()
    finally:
        session.close()


def test_the_collector_freezes_a_lost_follower_only_until_it_is_taken_back():
    from groundstation.collector import Collector

    c = Collector.__new__(Collector)  # (only the loss bookkeeping: no session)
    c.lost, c.taken_back, c._out, c._stopping = {}, {}, {}, False
    c._lock, c.malformed, c.m = threading.RLock(), 0, 4
    c._advance = lambda: None
    c.log = type("L", (), {"slots": 100})()

    class S:
        def __init__(self, **msg):
            from link import fabric

            self.payload = type("B", (), {"to_bytes": lambda _s, b=fabric.encode_control(**msg): b})()

    c._on_control(S(kind="lost", follower=2, slot=10))
    c._on_control(S(kind="rejoin", follower=2, slot=30, slots=100))
    c._on_control(S(kind="lost", follower=2, slot=50))
    frozen = [t for t in range(100) if c._frozen(1, t)]
    assert frozen == list(range(10, 30)) + list(range(50, 100))
    assert c.lost == {1: 10} and c.taken_back == {1: 30} and not c._frozen(0, 20)
    c._on_control(S(kind="rejoin", follower=3, slot=30, slots=100))  # never lost: nothing changes
    assert not any(c._frozen(2, t) for t in range(100)) and 2 not in c.taken_back
    c.stopping()  # the launcher stops the run: a follower "lost" now only obeyed the abort first
    c._on_control(S(kind="lost", follower=4, slot=60))
    c._on_control(S(kind="rejoin", follower=2, slot=70, slots=100))
    assert c.lost == {1: 10} and c.taken_back == {1: 30} and not any(c._frozen(3, t) for t in range(100))
    assert c._frozen(1, 80)
