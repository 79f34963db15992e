"""Property-based tests (hypothesis) where the math has laws (issue 17, docs/testing.md).

Each property is a law stated in docs/ (policies.md, paper-notes.md, protocol.md, traces.md), checked on inputs
hypothesis draws: the ridge and trust-region solutions (KKT conditions, monotone in the price), the total cap's
common price, the pilot estimate's statistics, the loss processes' stationary laws, codec round trips and the
rejection of any altered byte of a signed frame, and bit-for-bit replay of any recorded run.

Every test runs a fixed, modest number of examples with ``derandomize=True``: the same examples in every run (no
flakiness, no example database needed), about 20 s in all on one core.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from conftest import scenario
from groundstation.lab.engine import prepare, run, save_trace
from groundstation.policies import Observation
from groundstation.policies.semantic import EigenRidge, SemanticPolicy, ridge_solve
from link.csi import csi_stats, pilot_estimate
from link.loss import LossProcess
from mavwire.codec import Codec, Msg, mav
from mavwire.signing import Signing
from swarm_scenario.schema import BernoulliLoss, ChannelConfig, GilbertElliottLoss

#: Deterministic and bounded: the same examples every run, no deadline (the machine is shared).
FEW = settings(max_examples=25, derandomize=True, deadline=None, database=None,
               suppress_health_check=[HealthCheck.too_slow])
SOME = settings(FEW, max_examples=60)

seeds = st.integers(0, 2 ** 31 - 1)


def problem(seed: int, k: int, n: int, scale: float = 1.0):
    """A batch of k ridge problems, F (k, 9, n), c (k, 9), from a seed (hypothesis shrinks the seed, not arrays)."""
    rng = np.random.default_rng(seed)
    return scale * rng.standard_normal((k, 9, n)), rng.standard_normal((k, 9))


def gradient(f, c, u, lam):
    """``F^T (c + F u) + lam u``: half the gradient of ``||c + F u||^2 + lam ||u||^2``."""
    return np.einsum("kij,ki->kj", f, c + np.einsum("kij,kj->ki", f, u)) + lam[:, None] * u


# -- ridge and trust region -----------------------------------------------------------------------------------------
@SOME
@given(seed=seeds, k=st.integers(1, 4), n=st.integers(1, 16), lam=st.floats(1e-3, 1e3))
def test_ridge_solution_is_the_stationary_point_and_beats_any_other(seed, k, n, lam):
    f, c = problem(seed, k, n)
    lam_v = np.full(k, lam)
    u = ridge_solve(f, c, lam_v)
    scale = 1.0 + np.abs(f).max() ** 2 * (1.0 + np.abs(u).max())
    assert np.max(np.abs(gradient(f, c, u, lam_v))) < 1e-9 * scale  # KKT: stationarity (no constraint)
    obj = lambda v: np.sum((c + np.einsum("kij,kj->ki", f, v)) ** 2, 1) + lam * np.sum(v * v, 1)  # noqa: E731
    other = u + np.random.default_rng(seed + 1).standard_normal(u.shape) * 1e-3
    assert np.all(obj(other) >= obj(u) - 1e-12 * (1 + obj(u)))
    # the eigenbasis form gives the same solution, power and residual
    er = EigenRidge(f, c)
    np.testing.assert_allclose(er.u(lam_v), u, rtol=1e-7, atol=1e-9 * (1 + np.abs(u).max()))
    np.testing.assert_allclose(er.power(lam_v), np.sum(u * u, 1), rtol=1e-7, atol=1e-14)


@SOME
@given(seed=seeds, n=st.integers(1, 16), lo=st.floats(1e-3, 10.0), ratio=st.floats(1.01, 100.0))
def test_ridge_power_falls_and_residual_rises_with_the_price(seed, n, lo, ratio):
    """d||u||^2/dlam <= 0 and d||c + F u||^2/dlam >= 0: a higher price never buys more power or less error."""
    f, c = problem(seed, 3, n)
    a, b = np.full(3, lo), np.full(3, lo * ratio)
    ua, ub = ridge_solve(f, c, a), ridge_solve(f, c, b)
    pa, pb = np.sum(ua * ua, 1), np.sum(ub * ub, 1)
    ra = np.sum((c + np.einsum("kij,kj->ki", f, ua)) ** 2, 1)
    rb = np.sum((c + np.einsum("kij,kj->ki", f, ub)) ** 2, 1)
    assert np.all(pb <= pa * (1 + 1e-9))
    assert np.all(rb >= ra * (1 - 1e-9))
    er = EigenRidge(f, c)
    assert np.all(er.power(b) <= er.power(a) * (1 + 1e-9)) and np.all(er.residual(b) >= er.residual(a) * (1 - 1e-9))


@SOME
@given(seed=seeds, n=st.integers(1, 16), lam=st.floats(1e-4, 1.0), frac=st.floats(0.01, 0.95))
def test_trust_region_meets_its_kkt_conditions(seed, n, lam, frac):
    """min ||c + F u||^2 + lam ||u||^2 s.t. ||u||^2 <= P: with P below the free power, u = u(lam + mu), mu > 0,
    ||u||^2 = P (complementary slackness), stationarity of the Lagrangian; with P above it, mu = 0."""
    f, c = problem(seed, 3, n)
    lam_v = np.full(3, lam)
    er = EigenRidge(f, c)
    free = er.power(lam_v)
    cap = frac * free
    nu = er.nu_for_cap(lam_v, cap)
    u = er.u(nu)
    assert np.all(nu > lam_v)  # mu > 0
    np.testing.assert_allclose(np.sum(u * u, 1), cap, rtol=1e-8)
    scale = 1.0 + np.abs(f).max() ** 2 * (1.0 + np.abs(u).max())
    assert np.max(np.abs(gradient(f, c, u, nu))) < 1e-8 * scale
    np.testing.assert_array_equal(er.nu_for_cap(lam_v, free / frac), lam_v)  # a cap that does not bind: mu = 0


def total_cap_case(seed: int, m: int, cap_dbw: float, gamma: float):
    sc = scenario({"swarm": {"followers": m}, "run": {"seed": seed % 1000},
                   "channel": {"noise_only_when_received": False},
                   "leader": {"policy": "semantic", "p_on": 0.0, "gamma": gamma,
                              "power": {"scope": "total", "peak_dbw": cap_dbw, "average_dbw": None}}})
    setup = prepare(sc)
    rng = np.random.default_rng(seed)
    obs = Observation(0, rng.standard_normal((m, 9)), rng.standard_normal((m, 9)),
                      setup.draws.slot(0).fading)
    return setup, obs


@FEW
@given(seed=seeds, m=st.integers(2, 5), cap_dbw=st.floats(-15.0, 5.0), gamma=st.floats(0.0, 1.0))
def test_total_cap_is_one_common_price_for_every_follower(seed, m, cap_dbw, gamma):
    """docs/policies.md: a total cap adds one price mu >= 0 for all followers, the smallest with total power <= cap.
    So every served follower's u is the ridge solution at the same lam + mu (stationarity with one multiplier),
    the total is within the cap, and on it when mu > 0 (P_on = 0 and noise in every slot: every follower with a
    positive gain is served, so the binary deltas leave no gap)."""
    setup, obs = total_cap_case(seed, m, cap_dbw, gamma)
    pol = SemanticPolicy(setup.ctx)
    f, c = pol.problem(obs)
    lam = pol.err_var * pol.err_weight + pol.price() / pol.p_d
    d = pol.decide(obs)
    cap = 10 ** (cap_dbw / 10)
    power = np.sum(d.u ** 2, 1)
    assert power.sum() <= cap * (1 + 1e-9)
    assert d.delta.all()
    free = ridge_solve(f, c, lam)
    if np.sum(free * free) <= cap:  # the cap does not bind: the free solution
        np.testing.assert_allclose(d.u, free, rtol=1e-9, atol=1e-12)
        return
    event("the total cap binds")
    np.testing.assert_allclose(power.sum(), cap, rtol=1e-6)
    # the multiplier, from stationarity F^T (c + F u) + nu u = 0 of the first follower, fits them all
    g = np.einsum("kij,ki->kj", f, c + np.einsum("kij,kj->ki", f, d.u))
    nu = -np.sum(g * d.u, 1) / np.sum(d.u * d.u, 1)
    mu = nu - lam
    assert np.all(mu > 0)
    np.testing.assert_allclose(mu, mu[0], rtol=1e-6)
    np.testing.assert_allclose(d.u, ridge_solve(f, c, lam + mu[0]), rtol=1e-5, atol=1e-9)


# -- channel estimation ---------------------------------------------------------------------------------------------
@FEW
@given(seed=seeds, pilot_dbw=st.floats(-10.0, 30.0))
def test_pilot_estimate_is_the_channel_plus_scaled_noise_with_the_stated_statistics(seed, pilot_dbw):
    """Hhat = H + V / sqrt(P) (exactly, to rounding); its error has variance 1/P and the posterior E[H | Hhat] =
    kappa Hhat leaves variance sigma_e^2 = 1/(P + 1) (link/csi.py).  n = 50,000 samples: the sample variance's
    relative standard deviation is sqrt(2/n) = 0.63 %, the slope's about 1/sqrt(n (P+1)/P) <= 0.45 %;
    the tolerances are 5 times sqrt(2/n)."""
    p = 10 ** (pilot_dbw / 10)
    rng = np.random.default_rng(seed)
    n = 50_000
    h, v = rng.standard_normal(n), rng.standard_normal(n)
    hhat = pilot_estimate(h, v, p)
    np.testing.assert_allclose(hhat - h, v / math.sqrt(p), rtol=1e-9, atol=1e-12 * (1 + 1 / math.sqrt(p)))
    err = hhat - h
    assert err.var() * p == pytest.approx(1.0, rel=5 * math.sqrt(2 / n))
    stats = csi_stats(ChannelConfig(csi="pilot", pilot_power_dbw=pilot_dbw))
    assert stats.kappa == pytest.approx(p / (p + 1)) and stats.error_var == pytest.approx(1 / (p + 1))
    assert stats.kappa + stats.error_var == pytest.approx(1.0)  # Var H = 1 = Var(kappa Hhat) / kappa + sigma_e^2
    slope = (h @ hhat) / (hhat @ hhat)
    assert slope == pytest.approx(stats.kappa, rel=5 * math.sqrt(2 / n))
    assert (h - stats.kappa * hhat).var() == pytest.approx(stats.error_var, rel=5 * math.sqrt(2 / n))


# -- loss processes -------------------------------------------------------------------------------------------------
def stationary_loss(ge: GilbertElliottLoss) -> float:
    """An independent oracle: the left eigenvector of the 2-state transition matrix for eigenvalue 1."""
    t = np.array([[1 - ge.p_good_to_bad, ge.p_good_to_bad], [ge.p_bad_to_good, 1 - ge.p_bad_to_good]])
    w, vl = np.linalg.eig(t.T)
    pi = np.real(vl[:, np.argmin(np.abs(w - 1))])
    pi = pi / pi.sum()
    return float(pi @ [ge.loss_good, ge.loss_bad])


probabilities = st.floats(0.02, 0.98)


@FEW
@given(seed=seeds, p_gb=probabilities, p_bg=probabilities, l_good=st.floats(0.0, 0.5), l_bad=st.floats(0.3, 1.0))
def test_gilbert_elliott_loss_rate_is_its_stationary_law(seed, p_gb, p_bg, l_good, l_bad):
    """mean_delivery() = 1 - pi . loss (the stationary law), and the observed loss rate of 64 links x 500 slots,
    each started from the stationary law, matches it within 5 standard deviations of a two-state Markov chain's
    time average: per slot the loss indicator's asymptotic variance is
    E[l (1 - l)] + pi_b pi_g (l_b - l_g)^2 (1 + lam) / (1 - lam),  lam = 1 - p_gb - p_bg  (|lam| <= 0.96 here)."""
    ge = GilbertElliottLoss(p_good_to_bad=p_gb, p_bad_to_good=p_bg, loss_good=l_good, loss_bad=l_bad)
    links, slots = 64, 500
    proc = LossProcess(ge, links)
    law = stationary_loss(ge)
    assert 1 - proc.mean_delivery() == pytest.approx(law, abs=1e-12)
    rng = np.random.default_rng(seed)
    pi_b = p_gb / (p_gb + p_bg)
    proc.bad = rng.random(links) < pi_b  # the stationary law at the start
    lost = np.array([proc.step(rng.random((links, 2))) for _ in range(slots)])
    lam = 1 - p_gb - p_bg
    var = (pi_b * (1 - pi_b) * (l_bad - l_good) ** 2 * (1 + lam) / (1 - lam)
           + (1 - pi_b) * l_good * (1 - l_good) + pi_b * l_bad * (1 - l_bad))
    sd = math.sqrt(var / lost.size)
    assert lost.mean() == pytest.approx(law, abs=5 * sd + 1e-12)


@FEW
@given(seed=seeds, p=st.floats(0.0, 1.0))
def test_bernoulli_loss_rate(seed, p):
    proc = LossProcess(BernoulliLoss(p=p), 200)
    rng = np.random.default_rng(seed)
    lost = np.array([proc.step(rng.random((200, 2))) for _ in range(100)])
    assert proc.mean_delivery() == pytest.approx(1 - p)
    assert lost.mean() == pytest.approx(p, abs=5 * math.sqrt(p * (1 - p) / lost.size) + 1e-12)


# -- the codec and signing ------------------------------------------------------------------------------------------
f32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)
u8 = st.integers(0, 255)


@SOME
@given(values=st.lists(f32, min_size=9, max_size=9), mask=st.integers(0, 0xFFFF), target=st.integers(1, 255),
       sysid=st.integers(1, 255), boot=st.integers(0, 2 ** 32 - 1), seq0=st.integers(0, 255))
def test_a_setpoint_survives_the_round_trip(values, mask, target, sysid, boot, seq0):
    names = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")
    msg = Msg("SET_POSITION_TARGET_LOCAL_NED", {
        "time_boot_ms": boot, "target_system": target, "target_component": 1,
        "coordinate_frame": mav.MAV_FRAME_LOCAL_NED, "type_mask": mask, **dict(zip(names, values)),
        "yaw": 0.5, "yaw_rate": -0.25})
    tx, rx = Codec(sysid, 1), Codec(0, 0)
    tx.seq = seq0
    data = tx.encode(msg)
    (got,) = rx.decode(data)
    assert got.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and got.get_srcSystem() == sysid
    assert got.get_seq() == seq0 and tx.seq == (seq0 + 1) % 256
    assert [getattr(got, n) for n in names] == values  # float32 values come back exactly
    assert (got.type_mask, got.target_system, got.time_boot_ms) == (mask, target, boot)
    assert rx.stats.malformed == 0 and rx.stats.messages_in == 1 and tx.stats.bytes_out == len(data)


@SOME
@given(params=st.lists(f32, min_size=7, max_size=7), command=st.integers(0, 65535), confirmation=u8,
       n=st.integers(1, 5))
def test_commands_round_trip_back_to_back_in_one_datagram(params, command, confirmation, n):
    msgs = [Msg("COMMAND_LONG", {"target_system": 1, "target_component": 1, "command": command,
                                 "confirmation": confirmation, **{f"param{i + 1}": params[i] for i in range(7)}})] * n
    tx, rx = Codec(245, 190), Codec(1, 1)
    got = rx.decode(tx.encode_many(msgs))
    assert len(got) == n and [m.get_seq() for m in got] == list(range(n))
    for m in got:
        assert (m.command, m.confirmation) == (command, confirmation)
        assert [getattr(m, f"param{i + 1}") for i in range(7)] == params


KEY = bytes(range(1, 33))


def signed_frame(link_id: int, x: float) -> bytes:
    clock = lambda: 1.7e9  # noqa: E731
    msg = Msg("SET_POSITION_TARGET_LOCAL_NED", {
        "time_boot_ms": 0, "target_system": 1, "target_component": 1, "coordinate_frame": mav.MAV_FRAME_LOCAL_NED,
        "type_mask": 0x0C00, "x": x, "y": 0.0, "z": 0.0, "vx": 0.0, "vy": 0.0, "vz": 0.0, "afx": 0.0, "afy": 0.0,
        "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0})
    return Codec(245, 190, Signing(KEY, link_id, clock=clock)).encode(msg)


@SOME
@given(link_id=u8, x=f32, flip=st.integers(1, 255))
def test_a_signed_frame_with_any_byte_altered_is_never_delivered(link_id, x, flip):
    """Whichever byte is changed (header, payload, CRC, link id, timestamp or signature: every position in turn),
    nothing reaches the receiver: the parser or the signature check refuses it, and says so in one counter."""
    frame = signed_frame(link_id, x)
    rx = Codec(1, 1, Signing(KEY, 0, clock=lambda: 1.7e9))
    assert len(rx.decode(frame)) == 1  # the genuine frame: delivered
    for where in range(len(frame)):
        rx = Codec(1, 1, Signing(KEY, 0, clock=lambda: 1.7e9))
        bad = bytearray(frame)
        bad[where] ^= flip
        assert rx.decode(bytes(bad)) == [], where
        s = rx.signing.stats
        assert s.good == 0 and s.unsigned_accepted == 0
        assert rx.stats.messages_in == s.rejected  # each well-formed message refused by signing, counted once
        assert rx.stats.malformed + s.rejected >= 1, where  # refused somewhere, and said so


# -- traces: replay of any recorded run is bit for bit ------------------------------------------------------------
@settings(FEW, max_examples=8)
@given(seed=st.integers(0, 10 ** 6), policy=st.sampled_from(["semantic", "semantic_riccati", "paper", "csi_lqr",
                                                             "triggered_lqr", "periodic_pid"]),
       followers=st.integers(1, 4), n_t=st.integers(3, 14), loss=st.sampled_from(["none", "bernoulli",
                                                                                  "gilbert_elliott"]),
       csi=st.sampled_from(["perfect", "pilot"]))
def test_replay_of_any_recorded_run_is_bit_for_bit(tmp_path_factory, seed, policy, followers, n_t, loss, csi):
    extra = {"run": {"seed": seed, "slots": 30}, "swarm": {"followers": followers},
             "channel": {"n_t": n_t, "csi": csi, "loss": {"kind": loss}}, "leader": {"policy": policy}}
    recorded = run(scenario(extra), record=True)
    path = tmp_path_factory.mktemp("trace") / "t.npz"
    save_trace(recorded, path)
    replayed = run(scenario({**extra, "run": {"seed": seed + 1, "slots": 30}, "replay": {"trace": str(path)}}))
    a, b = recorded.log, replayed.log
    assert a.completed == b.completed == 30
    for name in ("cost", "delta", "power", "lost", "theorem3"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert dataclasses.asdict(recorded.setup.ctx.csi) == dataclasses.asdict(replayed.setup.ctx.csi)
