"""`swarm identify`: quadrotor followers flown through the vehicle core into tlogs, then identified.

Three followers share one host (no sockets; the client codecs log every frame both ways in pymavlink's
tlog format, stamped with simulation time).  They take off in OFFBOARD to 5 m and then, for
``EXCITE_S`` seconds:

- followers 1 and 2 fly the excitation of ``linearize_hover``'s reduced fit
  (:class:`swarm_sim.quadrotor_linear.Excitation`: each slot, with probability 0.5 the previous setpoint
  is held (nothing is sent), else a new one: position = current position + N(0, 0.5^2), velocity and
  acceleration feed-forward N(0, 0.5^2), per axis), yaw held at 0 as in the linearisation; follower 2
  has ODOMETRY switched off, so it is identified from LOCAL_POSITION_NED + ATTITUDE;
- follower 3 flies a leader-like excitation: a waypoint within +-1 m of hover every 0.3-1 s with
  random feed-forward, sent every slot with yaw unset (the leader's mask), a quarter of them
  position-only and a tenth velocity-only (not modelled: those slots must be excluded).

Telemetry runs at the default 30 Hz, so the 20 ms slot grid is interpolated.
"""
from __future__ import annotations

import argparse
import json
import struct

import numpy as np
import pytest

from groundstation import identify
from mavwire import px4
from mavwire.codec import mav
from sim_helpers import Client, host_for, run_for, set_mode_params
from swarm_scenario.load import load_scenario
from swarm_scenario.validate import ScenarioError
from swarm_sim.paper_model import paper_setup
from swarm_sim.physics import rotate_to_body
from swarm_sim.quadrotor_linear import Excitation, linearize_hover
from swarm_sim.quadrotor_params import QuadrotorParams

SLOT_S = 0.02
EXCITE_S = 60.0
HOVER = np.array([0.0, 0.0, -5.0])
POSITION_ONLY = 0x0C00 | 0b111111000
VELOCITY_ONLY = 0x0C00 | 0b111000111
ALL_NINE = 0x0C00  # the leader's mask: yaw and yaw rate unset
ALL_NINE_YAW0 = 0x0800  # yaw set (to 0), as the linearisation holds it


class LoggedClient(Client):
    """A :class:`Client` that appends every frame it sends or receives to a tlog, stamped in sim time."""

    def __init__(self, host, index, fh, scale: float = 1.0):
        super().__init__(host, index)
        self.fh, self.scale = fh, scale

    def _stamp(self) -> bytes:
        return struct.pack(">Q", round(self.host.now * self.scale * 1e6))

    def send(self, *msgs, now=None) -> None:
        data = self.codec.encode_many(msgs)
        self.fh.write(self._stamp() + data)
        self.host.receive(self.index, self.link, data, self.host.now if now is None else now)

    def pump(self) -> list:
        got = super().pump()
        for m in got:
            self.fh.write(self._stamp() + bytes(m.get_msgbuf()))
        return got


def take_off(host, clients, seconds=8.0):
    for c in clients:
        c.setpoint(*HOVER, type_mask=POSITION_ONLY)
        c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
        c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    tick = [0]

    def stream(now):
        for c in clients:
            if tick[0] % 2 == 0:
                c.setpoint(*HOVER, type_mask=POSITION_ONLY)
            c.pump()
        tick[0] += 1

    run_for(host, seconds, every=stream)


@pytest.fixture(scope="module")
def tlogs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tlogs")
    paths = [folder / f"follower-{m}.tlog" for m in (1, 2, 3)]
    # the x500 airframe with an ideal estimator: the flights must be the vehicles the lin fixture linearises
    # (QuadrotorParams(), x500), measured exactly; the numbers held below and in docs/models.md are of that
    # (and its local frame the true one: the excitation below is drawn around the true positions)
    host, _ = host_for({"swarm": {"model": "quadrotor", "airframe": "x500", "estimator": "ideal"},
                        "sim": {"origin_below_ground_m": 0.0}}, followers=(1, 2, 3))
    fhs = [p.open("wb") for p in paths]
    clients = [LoggedClient(host, i, fh) for i, fh in enumerate(fhs)]
    assert clients[1].result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_ODOMETRY), -1.0) \
        == mav.MAV_RESULT_ACCEPTED
    take_off(host, clients)
    rng = np.random.Generator(np.random.PCG64(2024))
    excitation = Excitation()
    st = {"prev": None, "tick": 0, "until": 0.0}

    def excite(now):
        if st["tick"] % 2 == 0:  # a slot boundary
            new = excitation.draw(rng, host.physics.batch.position[:2], st["prev"])
            for k in (0, 1):
                if st["prev"] is None or not np.array_equal(new[k], st["prev"][k]):
                    clients[k].setpoint(*new[k], type_mask=ALL_NINE_YAW0)
            st["prev"] = new
            if now >= st["until"]:
                st.update(wp=HOVER + rng.uniform(-1.0, 1.0, 3), ff=rng.normal(0.0, 0.5, 6),
                          kind=rng.choice(3, p=[0.65, 0.25, 0.10]), until=now + rng.uniform(0.3, 1.0))
            mask = (ALL_NINE, POSITION_ONLY, VELOCITY_ONLY)[st["kind"]]
            clients[2].setpoint(*st["wp"], *st["ff"], type_mask=mask)
        st["tick"] += 1
        for c in clients:
            c.pump()

    run_for(host, EXCITE_S, every=excite)
    for fh in fhs:
        fh.close()
    return paths


@pytest.fixture(scope="module")
def identified(tlogs, tmp_path_factory):
    """``swarm identify`` through its parser, plus the fits of the pure API (for the held-out data)."""
    out = tmp_path_factory.mktemp("identified")
    parser = argparse.ArgumentParser()
    identify.add_parser(parser.add_subparsers())
    args = parser.parse_args(["identify", *map(str, tlogs), "--out", str(out), "--slot-ms", "20"])
    assert args.func(args) == 0
    fits = identify.identify_tlogs(tlogs, SLOT_S, horizon=50, holdout=0.25)
    return out, fits, json.loads((out / "identify.json").read_text())


@pytest.fixture(scope="module")
def lin():
    return linearize_hover(QuadrotorParams(), SLOT_S)


def rel(q: identify.Quality):
    return q.one_step / q.one_step_scale, q.horizon / q.horizon_scale


# -- (a) fit quality on held-out data ----------------------------------------------------------
#: Bounds on the held-out errors relative to predicting "no change" (position, velocity, body rate);
#: measured: one-step 0.06/0.76/0.74, 0.05/0.76/0.74, 0.015/0.45/1.01; 50-step 0.71/0.72/0.65,
#: 0.48/0.56/0.62, 0.27/0.28/0.91 for followers 1, 2, 3 (docs/models.md, "Identification").
ONE_STEP_BOUND = {1: (0.10, 0.85, 0.85), 2: (0.10, 0.85, 0.85), 3: (0.05, 0.60, 1.10)}
HORIZON_BOUND = {1: (0.90, 0.80, 0.85), 2: (0.90, 0.80, 0.85), 3: (0.40, 0.50, 1.00)}


def test_held_out_prediction_errors_are_within_bounds(identified):
    _, fits, report = identified
    assert [f["sysid"] for f in report["followers"]] == [1, 2, 3]
    for f in fits:
        assert f.heldout.sum() > 600 and f.heldout_quality.windows >= 12
        one, horizon = rel(f.heldout_quality)
        assert np.all(one < ONE_STEP_BOUND[f.sysid]), (f.sysid, one)
        assert np.all(horizon < HORIZON_BOUND[f.sysid]), (f.sysid, horizon)
    assert [f.state_source for f in fits] == ["ODOMETRY", "LOCAL_POSITION_NED+ATTITUDE", "ODOMETRY"]
    assert fits[2].data.excluded["setpoint not modelled"] > 100  # the velocity-only setpoints
    assert fits[0].data.excluded["setpoint not modelled"] == 0


# -- (b) the identified model recovers the hover linearisation ---------------------------------
#: Entrywise |identified - linearisation| bounds per block row (position, velocity, body-rate rows);
#: the omega_z row and column are left out (the linearisation's excitation never moves yaw).  Measured
#: at most 1.7e-4 / 0.013 / 0.044 (A) and 6e-5 / 0.008 / 0.028 (B).
A_TOL, B_TOL = (1e-3, 0.03, 0.06), (1e-3, 0.015, 0.05)


def test_matrices_match_the_reduced_linearisation_under_its_excitation(identified, lin):
    _, fits, _ = identified
    for f in fits[:2]:
        da, db = np.abs(f.fit.a - lin.a)[:8, :8], np.abs(f.fit.b - lin.b)[:8]
        for g, rows in enumerate((slice(0, 3), slice(3, 6), slice(6, 8))):
            assert da[rows].max() < A_TOL[g], (f.sysid, g, da[rows].max())
            assert db[rows].max() < B_TOL[g], (f.sysid, g, db[rows].max())


def test_predictions_agree_with_the_linearisation_on_held_out_data(identified, lin):
    _, fits, _ = identified
    for f in fits[:2]:
        d, m = f.data, f.heldout
        mine = d.x[m] @ f.fit.a.T + d.u[m] @ f.fit.b.T
        theirs = d.x[m] @ lin.a.T + d.u[m] @ lin.b.T
        gap = identify.group_rms(mine - theirs) / f.heldout_quality.one_step_scale
        assert np.all(gap < (0.02, 0.25, 0.25)), (f.sysid, gap)  # measured <= 0.010 / 0.19 / 0.16
        lin_one, lin_h = rel(identify.quality(lin.a, lin.b, d, m, 50))
        one, horizon = rel(f.heldout_quality)
        np.testing.assert_allclose(one, lin_one, atol=0.05)
        np.testing.assert_allclose(horizon, lin_h, atol=0.10)
    # under a different excitation the reduced model is a different one: identifying beats the linearisation
    f = fits[2]
    lin_one, _ = rel(identify.quality(lin.a, lin.b, f.data, f.heldout, 50))
    one, _ = rel(f.heldout_quality)
    assert np.all(one[1:] < 0.8 * lin_one[1:]), (one, lin_one)


# -- (c) the written scenario ------------------------------------------------------------------
def test_written_scenario_loads_and_round_trips_the_matrices(identified):
    out, fits, report = identified
    sc = load_scenario(out / "scenario.toml")
    assert (sc.swarm.followers, sc.swarm.model, sc.run.slot_ms) == (3, "quadrotor", 20.0)
    assert sc.swarm.matrices == str((out / "identified.npz").resolve())
    model = paper_setup(sc).model
    np.testing.assert_array_equal(model.a_self, np.stack([f.fit.a for f in fits]))  # also: the CLI = the API
    np.testing.assert_array_equal(model.b, np.stack([f.fit.b for f in fits]))
    assert not model.a_next.any()
    assert "[channel]" in (out / "scenario.toml").read_text()
    assert report["followers"][0]["heldout"]["horizon_slots"] == 50


# -- (d) bad inputs ----------------------------------------------------------------------------
def short_log(path, *, setpoints: bool, scale: float = 1.0, seconds: float = 3.0):
    """A short flight's tlog: hovering in OFFBOARD (or, without setpoints, in HOLD on the ground)."""
    host, _ = host_for({"swarm": {"model": "quadrotor"}})
    with path.open("wb") as fh:
        c = LoggedClient(host, 0, fh, scale)
        if setpoints:
            take_off(host, [c], seconds)
        else:
            run_for(host, seconds, every=lambda now: c.pump())
    return path


def test_bad_inputs_name_the_file(tmp_path, tlogs):
    text = tmp_path / "notes.tlog"
    text.write_text("not a tlog\n" * 50)
    cases = [(text, "not a tlog"), (tmp_path / "missing.tlog", "file not found"),
             (short_log(tmp_path / "telemetry-only.tlog", setpoints=False), "no SET_POSITION_TARGET_LOCAL_NED"),
             (short_log(tmp_path / "wall-clock.tlog", setpoints=True, scale=0.5), "vehicle's clock")]
    for path, reason in cases:
        with pytest.raises(ScenarioError) as info:
            identify.identify_tlogs([path], SLOT_S)
        (file, key, why), = info.value.problems
        assert file == str(path) and reason in why, why
    with pytest.raises(ScenarioError, match="systems 1..M"):
        identify.identify_tlogs([tlogs[1]], SLOT_S)  # system 2 alone: the leader would address system 1
    parser = argparse.ArgumentParser()
    identify.add_parser(parser.add_subparsers())
    with pytest.raises(ScenarioError, match="--slot-ms"):
        identify.main(parser.parse_args(["identify", str(tlogs[0]), "--slot-ms", "0"]))


# -- the pure core on an exactly linear system -------------------------------------------------
def test_an_exactly_linear_follower_is_recovered_exactly():
    rng = np.random.Generator(np.random.PCG64(5))
    a = np.eye(9) + 0.02 * rng.standard_normal((9, 9))
    a *= 0.98 / np.max(np.abs(np.linalg.eigvals(a)))
    b = 0.1 * rng.standard_normal((9, 9))
    k, t0 = 400, 100.0
    bounds = t0 + SLOT_S * np.arange(k + 1)
    fields = rng.standard_normal((k, 9))
    mask = np.where(rng.random(k) < 0.3, 0b111111000, 0)  # velocity and acceleration ignored: input 0
    mask[50] = 0b111000111  # position ignored: not modelled, excluded
    values, accepted, modelled = identify.setpoint_rows(mask, np.ones(k, dtype=int), fields)
    assert accepted.all() and modelled.sum() == k - 1
    u = np.nan_to_num(identify.setpoint_input(values))  # slot 50 (position unset) flies something else
    x = np.zeros((k + 1, 9))
    x[0] = rng.standard_normal(9)
    for i in range(k):
        x[i + 1] = a @ x[i] + b @ u[i]
    on = (np.array([t0 - 1.0, bounds[-1] + 1.0]), np.array([True, True]))
    log = identify.VehicleLog(1, "synthetic", "ODOMETRY", bounds, x[:, :6], bounds, x[:, 6:],
                              bounds[:-1], values, modelled, (on,))
    data = identify.to_slots(log, SLOT_S)
    assert data.excluded == {"not in offboard flight": 0, "no state sample": 0, "no setpoint yet": 0,
                             "setpoint not modelled": 1} and data.off_grid_setpoints == 0
    f = identify.fit(data.x[data.usable], data.u[data.usable], data.x_next[data.usable], translation_invariant=False)
    np.testing.assert_allclose(f.a, a, atol=1e-9)
    np.testing.assert_allclose(f.b, b, atol=1e-9)
    q = identify.quality(f.a, f.b, data, data.usable, 20)
    assert q.one_step.max() < 1e-9 and q.horizon.max() < 1e-8 and q.windows == 19  # slot 50 breaks a run


def test_resampling_rules():
    t = np.array([0.0, 0.1, 0.2, 0.5, 0.6])
    v = np.stack([t, 2 * t], axis=1)
    out, ok = identify.interpolate(t, v, np.array([-0.1, 0.05, 0.15, 0.3, 0.55, 0.7]), max_gap=0.25)
    assert ok.tolist() == [False, True, True, False, True, False]  # outside, inside, gap of 0.3 s, after
    np.testing.assert_allclose(out[ok], [[0.05, 0.1], [0.15, 0.3], [0.55, 1.1]])  # exact on a linear signal
    ht, hok = np.array([0.0, 1.0, 2.0, 3.0]), np.array([True, True, False, True])
    good = identify.status_ok([(ht, hok)], np.array([0.2, 1.2, 2.5, 3.1]), np.array([0.4, 1.4, 2.7, 3.3]))
    assert good.tolist() == [True, False, False, False]  # 1.2-1.4 is followed by a bad sample; 3.3 by none
    q = np.array([[np.cos(0.3), 0.1, -0.2, np.sin(0.3)]])
    q /= np.linalg.norm(q)
    vb = np.array([[1.0, -2.0, 0.5]])
    np.testing.assert_allclose(rotate_to_body(q[0], identify.body_to_ned(q, vb)[0]), vb[0], atol=1e-12)
    assert np.linalg.norm(identify.body_to_ned(q, vb)) == pytest.approx(np.linalg.norm(vb))


def test_written_scenario_is_the_one_flown_with_the_fit(tmp_path, tlogs):
    """tlogs in a leader's results folder (<out>/tlogs): the written scenario is that folder's scenario.toml (its
    channel, targets, policy and flight settings) with the identified matrices; elsewhere, a template that flies
    (direct links, a formation at 2.5 m), never the paper's MIMO defaults that need an emulator."""
    import shutil

    from net_helpers import ROOT
    from swarm_scenario.load import dump_toml, read_toml

    flown = tmp_path / "flight"
    (flown / "tlogs").mkdir(parents=True)
    for t in tlogs:
        shutil.copy(t, flown / "tlogs" / t.name)
    table = read_toml(ROOT / "configs" / "px4" / "formation.toml")
    table["swarm"]["followers"] = 3
    table["leader"]["p_on"] = 7.5
    (flown / "scenario.toml").write_text(dump_toml(table))
    parser = argparse.ArgumentParser()
    identify.add_parser(parser.add_subparsers())
    out = tmp_path / "identified"
    args = parser.parse_args(["identify", *map(str, sorted((flown / "tlogs").glob("*.tlog"))), "--out", str(out)])
    assert args.func(args) == 0
    sc = load_scenario(out / "scenario.toml")
    assert sc.leader.p_on == 7.5 and sc.channel.medium == "direct"
    assert sc.swarm.formation_velocity_mps == (1.0, 0.0, 0.0)
    assert sc.swarm.matrices == str((out / "identified.npz").resolve())
    assert "the scenario flown" in (out / "scenario.toml").read_text()
    other = tmp_path / "template"
    args = parser.parse_args(["identify", *map(str, tlogs), "--out", str(other)])
    assert args.func(args) == 0
    sc = load_scenario(other / "scenario.toml")
    assert sc.channel.medium == "direct" and sc.channel.n_t == 9 and sc.swarm.formation_origin_m[2] == -2.5
