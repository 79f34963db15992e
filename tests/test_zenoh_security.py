"""Zenoh between hosts: TLS, user/password authentication, and key expressions kept to the run's prefix.

Real Zenoh sessions on loopback, ephemeral ports, configured from scenario files through the product's own
path (``load_scenario`` -> ``link.fabric.session_config``).  Certificates are made for the test with
``openssl`` (a throw-away CA, a node certificate for 127.0.0.1, and an intruder's CA and certificate).
Every refusal is checked next to the same setup accepting, so a test that cannot connect at all fails.
"""
from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest

from conftest import SMALL
from link import fabric
from net_helpers import Proc, make_pki, swarm, toml_table
from swarm_scenario.load import load_scenario, merge
from swarm_sim.host import free_tcp_port

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make certificates")

WAIT = 3.0  # seconds to wait for a connection or a sample that should come
NEGATIVE = 1.5  # seconds to wait for one that should not


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Path:
    d = make_pki(tmp_path_factory.mktemp("pki"), {
        "node": ("ca", "IP:127.0.0.1,DNS:localhost"),
        "elsewhere": ("ca", "DNS:other-host.example"),  # signed by the run's CA, for another name
        "intruder": ("intruder_ca", "IP:127.0.0.1,DNS:localhost"),
    }, cas=("ca", "intruder_ca"))
    (d / "credentials.txt").write_text("leader:l3ader-pw\nfollowers:f0llowers-pw\n")
    (d / "leader.pw").write_text("l3ader-pw\n")
    (d / "followers.pw").write_text("f0llowers-pw\n")
    (d / "wrong.pw").write_text("guess\n")
    return d


def zcfg(tmp_path: Path, name: str, **zenoh):
    """The [zenoh] section of a scenario file holding ``zenoh``, as every process would load it."""
    path = tmp_path / f"{name}.toml"
    path.write_text(toml_table({"run": {"name": name}, "zenoh": {"prefix": "P", **zenoh}}))
    return load_scenario(path).zenoh


def connected(session, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(session.info.peers_zid()) or list(session.info.routers_zid()):
            return True
        time.sleep(0.05)
    return False


def delivered(pub, sub, key: str, timeout: float) -> bool:
    got = threading.Event()
    s = fabric.subscribe(sub, key, lambda sample: got.set())
    try:
        deadline = time.monotonic() + timeout
        while not got.is_set() and time.monotonic() < deadline:
            pub.put(key, b"x")
            got.wait(0.1)
        return got.is_set()
    finally:
        s.undeclare()


def keys_received(pub, sub, puts: list[str], subscribe: list[str], timeout: float) -> set[str]:
    """Subscribe ``sub`` to each expression, put every key from ``pub`` until ``timeout``; keys received."""
    got: set[str] = set()
    lock = threading.Lock()

    def on(sample):
        with lock:
            got.add(str(sample.key_expr))

    subs = [fabric.subscribe(sub, k, on) for k in subscribe]
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and got != set(puts):
            for k in puts:
                pub.put(k, b"x")
            time.sleep(0.1)
        return got
    finally:
        for s in subs:
            s.undeclare()


def tls_listener(tmp_path, pki, port, **extra):
    return fabric.open_session(zcfg(tmp_path, "listener", listen=[f"tls/127.0.0.1:{port}"], protocols=["tls"],
                                    tls_root_ca=str(pki / "ca.pem"), tls_cert=str(pki / "node.pem"),
                                    tls_key=str(pki / "node.key"), **extra))


# -- TLS ---------------------------------------------------------------------------------------------------------

def test_tls_with_the_run_ca_connects_and_delivers(tmp_path, pki):
    port = free_tcp_port()
    with tls_listener(tmp_path, pki, port) as a:
        cfg = zcfg(tmp_path, "peer", connect=[f"tls/127.0.0.1:{port}"], protocols=["tls"],
                   tls_root_ca=str(pki / "ca.pem"))
        with fabric.open_session(cfg) as b:
            assert connected(b, WAIT)
            assert delivered(b, a, "P/clock/sim", WAIT) and delivered(a, b, "P/csi", WAIT)


def test_tls_refuses_another_ca_and_plain_tcp(tmp_path, pki):
    import zenoh

    port = free_tcp_port()
    with tls_listener(tmp_path, pki, port) as a:
        for name, extra in (("intruder-ca", {"tls_root_ca": str(pki / "intruder_ca.pem")}),):
            with pytest.raises(zenoh.ZError):  # a client gives up at once
                fabric.open_session(zcfg(tmp_path, name, mode="client", connect=[f"tls/127.0.0.1:{port}"], **extra))
        with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
            fabric.open_session(zcfg(tmp_path, "plain", mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
        cfg = zcfg(tmp_path, "peer", connect=[f"tls/127.0.0.1:{port}"], tls_root_ca=str(pki / "intruder_ca.pem"))
        with fabric.open_session(cfg) as b:  # a peer keeps retrying in the background: it never gets in
            assert not connected(b, NEGATIVE) and not delivered(b, a, "P/csi", NEGATIVE)
        good = zcfg(tmp_path, "good", mode="client", connect=[f"tls/127.0.0.1:{port}"], tls_root_ca=str(pki / "ca.pem"))
        with fabric.open_session(good) as c:  # and the same listener still takes the right one
            assert delivered(c, a, "P/csi", WAIT)


def test_mutual_tls_refuses_a_peer_without_a_certificate_of_the_run(tmp_path, pki):
    import zenoh

    port = free_tcp_port()
    with tls_listener(tmp_path, pki, port, tls_mutual=True) as a:
        base = {"mode": "client", "connect": [f"tls/127.0.0.1:{port}"], "tls_root_ca": str(pki / "ca.pem")}
        with pytest.raises(zenoh.ZError):  # the right CA, but no certificate of its own
            fabric.open_session(zcfg(tmp_path, "anonymous", **base))
        with pytest.raises(zenoh.ZError):  # a certificate the run's CA did not sign
            fabric.open_session(zcfg(tmp_path, "intruder", **base, tls_cert=str(pki / "intruder.pem"),
                                     tls_key=str(pki / "intruder.key"), tls_mutual=True))
        with fabric.open_session(zcfg(tmp_path, "member", **base, tls_cert=str(pki / "node.pem"),
                                      tls_key=str(pki / "node.key"), tls_mutual=True)) as c:
            assert delivered(c, a, "P/states", WAIT)


def test_tls_checks_the_listeners_name_unless_told_not_to(tmp_path, pki):
    import zenoh

    port = free_tcp_port()
    listener = zcfg(tmp_path, "listener", listen=[f"tls/127.0.0.1:{port}"], tls_root_ca=str(pki / "ca.pem"),
                    tls_cert=str(pki / "elsewhere.pem"), tls_key=str(pki / "elsewhere.key"))
    with fabric.open_session(listener) as a:
        base = {"mode": "client", "connect": [f"tls/127.0.0.1:{port}"], "tls_root_ca": str(pki / "ca.pem")}
        with pytest.raises(zenoh.ZError):  # signed by the run's CA, but for other-host.example, not 127.0.0.1
            fabric.open_session(zcfg(tmp_path, "strict", **base))
        with fabric.open_session(zcfg(tmp_path, "lax", **base, tls_verify_name=False)) as c:
            assert delivered(c, a, "P/csi", WAIT)


# -- user / password ---------------------------------------------------------------------------------------------

def test_user_password_right_credentials_deliver_wrong_ones_are_refused(tmp_path, pki):
    import zenoh

    port = free_tcp_port()
    listener = zcfg(tmp_path, "leader", listen=[f"tcp/127.0.0.1:{port}"], user="leader",
                    password_file=str(pki / "leader.pw"), credentials_file=str(pki / "credentials.txt"))
    with fabric.open_session(listener) as a:
        base = {"mode": "client", "connect": [f"tcp/127.0.0.1:{port}"]}
        with pytest.raises(zenoh.ZError):
            fabric.open_session(zcfg(tmp_path, "wrong", **base, user="followers", password_file=str(pki / "wrong.pw")))
        with pytest.raises(zenoh.ZError):
            fabric.open_session(zcfg(tmp_path, "stranger", **base, user="mallory",
                                     password_file=str(pki / "followers.pw")))
        with pytest.raises(zenoh.ZError):
            fabric.open_session(zcfg(tmp_path, "none", **base))
        right = zcfg(tmp_path, "right", **base, user="followers", password_file=str(pki / "followers.pw"))
        with fabric.open_session(right) as c:
            assert delivered(c, a, "P/clock/sim", WAIT) and delivered(a, c, "P/clock/link", WAIT)


def test_the_password_stays_out_of_the_scenario(tmp_path, pki):
    cfg = zcfg(tmp_path, "p", user="followers", password_file=str(pki / "followers.pw"))
    assert "f0llowers-pw" not in json.dumps(cfg.__dict__)
    assert fabric.config_dict(cfg)["transport"]["auth"]["usrpwd"]["password"] == "f0llowers-pw"


# -- key expressions restricted to the run's prefix --------------------------------------------------------------

@pytest.mark.parametrize("restrict", [True, False])
def test_a_router_restricted_to_the_prefix_routes_nothing_else(tmp_path, restrict):
    port = free_tcp_port()
    router = zcfg(tmp_path, "router", mode="router", listen=[f"tcp/127.0.0.1:{port}"], restrict_keys=restrict)
    client = zcfg(tmp_path, "client", mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    with fabric.open_session(router), fabric.open_session(client) as a, fabric.open_session(client) as b:
        got = keys_received(a, b, ["P/csi", "Q/csi", "PX/csi"], ["P/**", "Q/**", "PX/**"], WAIT if not restrict
                            else NEGATIVE + 1.0)
    if restrict:
        assert got == {"P/csi"}  # Q and PX (a prefix of the string, not of the key) are not routed
    else:
        assert got == {"P/csi", "Q/csi", "PX/csi"}  # the same setup routes everything without it


def test_a_peer_restricted_to_the_prefix_neither_sends_nor_accepts_other_keys(tmp_path):
    port = free_tcp_port()
    strict = zcfg(tmp_path, "strict", listen=[f"tcp/127.0.0.1:{port}"], restrict_keys=True)
    open_peer = zcfg(tmp_path, "open", connect=[f"tcp/127.0.0.1:{port}"])
    with fabric.open_session(strict) as a, fabric.open_session(open_peer) as b:
        assert connected(b, WAIT)
        assert keys_received(a, b, ["P/a", "Q/a"], ["P/**", "Q/**"], NEGATIVE + 1.0) == {"P/a"}  # egress
        assert keys_received(b, a, ["P/b", "Q/b"], ["P/**", "Q/**"], NEGATIVE + 1.0) == {"P/b"}  # ingress


def test_restrict_keys_follows_the_prefix(tmp_path):
    acl = fabric.config_dict(zcfg(tmp_path, "x", restrict_keys=True, prefix="lab/run-7"))["access_control"]
    assert acl["default_permission"] == "deny" and acl["rules"][0]["key_exprs"] == ["lab/run-7/**"]
    assert "access_control" not in fabric.config_dict(zcfg(tmp_path, "y"))


# -- a whole run -------------------------------------------------------------------------------------------------

def test_a_distributed_run_with_passwords_and_restricted_keys_completes(tmp_path, pki):
    """Every process of ``swarm run`` presents credentials, checks them and keeps to the run's prefix."""
    table = merge(SMALL, {"run": {"name": "secure", "slots": 30, "lockstep_timeout_s": 5.0},
                          "zenoh": {"prefix": "test/secure", "restrict_keys": True, "user": "followers",
                                    "password_file": str(pki / "followers.pw"),
                                    "credentials_file": str(pki / "credentials.txt")}})
    path = tmp_path / "secure.toml"
    path.write_text(toml_table(table))
    p = Proc(swarm("run", str(path), "--out", str(tmp_path / "out"), "--no-plots", "--quiet"), tmp_path / "run.log")
    try:
        assert p.p.wait(timeout=180) == 0, p.output()
    finally:
        p.stop()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["slots_completed"] == 30
    assert "f0llowers-pw" not in (tmp_path / "out" / "scenario.toml").read_text()
