"""The batched engine (groundstation/lab/batch.py): every run of a batch is, bit for bit, the run alone.

Each test runs scenarios one by one with the in-process engine and together with ``run_batch``, and compares
every per-slot array (error cost, delta, losses, power, Theorem 3's value) and the whole summary but its
timings.  The divergence factor is set low where runs should leave the batch at different slots.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from groundstation.lab import batch
from groundstation.lab.batch import batch_key, groups, run_batch
from groundstation.lab.engine import run
from groundstation.policies import stackable
from groundstation.policies.context import policy_context
from swarm_scenario.draws import SeededDraws, StackedDraws
from swarm_scenario.load import load_scenario
from swarm_scenario.schema import POLICIES
from swarm_sim.paper_model import paper_setup, stack_models

UNSTABLE = "configs/paper/fig4_unstable.toml"
FLYING = "configs/px4/formation.toml"
#: The policies whose runs leave the batch at different slots in the first test (checked there).
DIVERGING = ("paper", "periodic_pid", "triggered_pid", "triggered_lqr", "reference")
TIMINGS = ("wall_time_s", "slots_per_second", "policy_design_s")


def scenarios(policies, seeds=(1, 2, 3), path=UNSTABLE, extra=()):
    return [load_scenario(path, [f"leader.policy={p}", f"run.seed={s}", *extra]) for p in policies for s in seeds]


def assert_same(scs):
    alone = [run(sc) for sc in scs]
    together = run_batch(scs)
    for sc, a, b in zip(scs, alone, together):
        where = f"{sc.leader.policy}, seed {sc.run.seed}"
        for field in ("cost", "delta", "lost", "power", "theorem3"):
            np.testing.assert_array_equal(getattr(b.log, field), getattr(a.log, field), err_msg=f"{where}: {field}")
        assert b.log.completed == a.log.completed and b.log.diverged_at == a.log.diverged_at, where
        sa = {k: v for k, v in a.summary.items() if k not in TIMINGS}
        sb = {k: v for k, v in b.summary.items() if k not in TIMINGS}
        assert sb == sa, where
    return alone


@pytest.mark.parametrize("policy", POLICIES)
def test_every_policy_batched_is_the_run_alone_with_runs_leaving_early(policy):
    """Four followers of the unstable family, 150 slots; a low divergence factor makes the runs of the
    diverging policies leave the batch at different slots (checked), the others go on."""
    extra = ("swarm.followers=4", "run.slots=150", "run.divergence_factor=1e4")
    if policy == "semantic_riccati":  # (its design needs a budget it can meet at four followers)
        extra += ("leader.power.average_dbw=12",)
    alone = assert_same(scenarios([policy], seeds=(1, 2, 3, 4), extra=extra))
    stops = sorted(a.log.completed for a in alone)
    if policy in DIVERGING:
        assert len(set(stops)) > 1 and stops[0] < 150, f"{policy}: the runs stopped at {stops}"


def test_policies_of_every_kind_in_one_batch():
    """One batch of eight policies x two seeds (a group of rows per policy), twelve followers."""
    pols = ["semantic", "paper", "idle", "periodic_pid", "triggered_pid", "triggered_lqr", "csi_lqr", "semantic"]
    scs = scenarios(pols[:-1], seeds=(3, 4), extra=("run.slots=60", "run.divergence_factor=1e3"))
    scs.append(dataclasses.replace(scs[0], leader=dataclasses.replace(scs[0].leader, p_on=2.0)))  # a second group
    assert len(groups(scs)) == 1
    alone = assert_same(scs)
    assert any(a.summary["status"] == "diverged" for a in alone) and any(
        a.summary["status"] == "completed" for a in alone)


@pytest.mark.parametrize("extra", [
    ('channel.loss={kind="gilbert_elliott", p_good_to_bad=0.1, p_bad_to_good=0.3, loss_good=0.05, loss_bad=0.8}',),
    ('channel.loss={kind="snr_outage", threshold_db=3}', "run.wire_float32=true"),
    ('channel.loss={kind="bernoulli", p=0.3}', "channel.csi=perfect"),
    ("channel.n_t=6",),  # N_t < 9: paper without the B_m solver, rank-deficient CSI
    ("swarm.followers=1",),  # no ring coupling
], ids=["gilbert_elliott", "snr_outage_float32", "bernoulli_perfect_csi", "n_t_6", "one_follower"])
def test_channels_and_shapes(extra):
    assert_same(scenarios(["semantic", "paper", "triggered_pid"], seeds=(1, 2), extra=("run.slots=80", *extra)))


def test_the_triggers_of_a_large_swarm_go_one_run_at_a_time_and_stay_the_runs_alone():
    """At M = 24 a run's (M, 9M) array of last errors is above LOOP_ABOVE: the stacked trigger loops over runs.
    (Baseline 2's; baseline 3 has the same trigger, and its LQR design at M = 24 takes seconds per run.)"""
    from groundstation.policies.baselines import LOOP_ABOVE

    assert 24 * 9 * 24 > LOOP_ABOVE > 12 * 9 * 12
    alone = assert_same(scenarios(["triggered_pid"], seeds=(1, 2, 3),
                                  extra=("swarm.followers=24", "run.slots=40")))
    assert all(0 < a.summary["transmission_rate_mean"] < 1 for a in alone)  # (the triggers decide both ways)


def test_semantic_caps_bind_in_the_batch():
    """Per-follower peak caps and the total cap (one price per run found by bisection), both binding."""
    per = ("run.slots=100", "leader.power.scope=per_follower", "leader.power.average_dbw=-3",
           "leader.power.peak_dbw=-1", "leader.p_on=1")
    alone = assert_same(scenarios(["semantic", "paper"], seeds=(1, 2, 3), extra=per))
    peak = 10 ** (-0.1)
    assert any(np.isclose(a.log.power, peak, rtol=1e-9).any() for a in alone[:3]), "no per-follower cap bound"
    total = ("run.slots=100", "leader.power.average_dbw=-2", "leader.power.peak_dbw=0", "leader.p_on=2")
    alone = assert_same(scenarios(["semantic"], seeds=(1, 2, 3), extra=total))
    assert any(np.isclose(a.log.power.sum(axis=1), 1.0, rtol=1e-9).any() for a in alone), "the total cap never bound"


def test_stacked_draws_are_each_seeds_draws():
    """Rows r M .. r M + M - 1 of every slot are run r's seeded draws, with repeated seeds and after runs leave."""
    seeds, m, n_t = [5, 7, 5, 9], 3, 10
    stacked = StackedDraws(seeds, m, n_t, chunk_values=700)  # chunks of a few slots: refills are crossed
    alone = [SeededDraws(s, m, n_t) for s in seeds]
    runs = np.arange(4)
    for t in range(12):
        if t == 5:
            runs = np.array([0, 2, 3])
            stacked.keep(np.array([0, 2, 3]))
        if t == 9:
            runs = np.array([2])
            stacked.keep(np.array([1]))
        d = stacked.slot(t)
        singles = [alone[i].slot(t) for i in range(4)]
        for name in ("fading", "pilot_noise", "channel_noise", "plant_noise", "loss_uniform"):
            want = np.concatenate([getattr(singles[i], name) for i in runs])
            np.testing.assert_array_equal(getattr(d, name), want, err_msg=f"slot {t} {name}")


def test_stacked_model_steps_each_run_as_alone():
    scs = scenarios(["semantic"], seeds=(1, 2, 3), extra=("swarm.followers=5",))
    models = [paper_setup(sc).model for sc in scs]
    stack = stack_models(models)
    rng = np.random.default_rng(0)
    x, u, w = (rng.standard_normal((15, 9)) for _ in range(3))
    out = stack.step(x, u, w)
    for i, mdl in enumerate(models):
        rows = slice(5 * i, 5 * i + 5)
        np.testing.assert_array_equal(out[rows], mdl.step(x[rows], u[rows], w[rows]))
    with pytest.raises(ValueError, match="differ in M"):
        stack_models([models[0], paper_setup(scenarios(["semantic"], seeds=(1,))[0]).model])


def test_what_is_batched_together():
    scs = scenarios(["semantic", "paper"], seeds=(1, 2))
    other = scenarios(["semantic"], seeds=(1,), extra=("channel.n_t=10",))
    flying = load_scenario(FLYING)
    assert batch_key(scs[0]) == batch_key(scs[3])  # seed and leader aside, alike
    assert batch_key(other[0]) != batch_key(scs[0])
    assert batch_key(flying) is None
    assert groups(scs + other + [flying] + scs, max_batch=3) == [[0, 1, 6], [7, 2, 3], [8, 9], [4], [5]]
    with pytest.raises(ValueError, match="differ"):
        run_batch(scs[:1] + other)


def test_stackable_names_the_policies_with_a_stacked_form():
    setup = scenarios(["semantic"], seeds=(1,))[0]
    ps = paper_setup(setup)
    for name in POLICIES:
        sc = dataclasses.replace(setup, leader=dataclasses.replace(setup.leader, policy=name))
        ctx = policy_context(sc, ps.model, r0=ps.r0)
        assert stackable(ctx) == (name in ("semantic", "paper", "idle", "periodic_pid", "triggered_pid",
                                           "triggered_lqr")), name
    assert batch.MAX_BATCH >= 8


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_runs_that_differ_in_their_budgets_share_one_stacked_policy(scope):
    """Three budgets x two seeds per policy in one batch: one stacked policy per policy, a budget per run (the
    caps in force differ and bind: the largest per-slot power of each run is its own cap)."""
    scs = [load_scenario(UNSTABLE, [f"leader.policy={p}", f"run.seed={s}", f"leader.power.average_dbw={a}",
                                    f"leader.power.peak_dbw={a + 2}", f"leader.power.scope={scope}", "run.slots=80",
                                    "leader.p_on=0.5"])
           for p in ("semantic", "paper", "triggered_pid") for a in (-4, 0, 8) for s in (1, 2)]
    assert len({batch.leader_group(sc.leader) for sc in scs}) == 3
    alone = assert_same(scs)
    for k, a in enumerate((-4, 0, 8)):  # semantic's two runs at budget a: within their cap, and one reaches it
        cap = 10 ** ((a + 2) / 10)
        peaks = [float(r.log.power.max() if scope == "per_follower" else r.log.power.sum(axis=1).max())
                 for r in alone[2 * k:2 * k + 2]]
        assert max(peaks) <= cap * (1 + 1e-9) and any(np.isclose(p, cap, rtol=1e-9) for p in peaks), (a, peaks)


def test_a_batch_holds_at_most_max_rows():
    scs = scenarios(["semantic"], seeds=range(1, 30), extra=("swarm.followers=200",))
    assert [len(g) for g in groups(scs)] == [10, 10, 9]
    assert [len(g) for g in groups(scenarios(["semantic"], seeds=range(1, 41)))] == [32, 8]


def test_a_large_swarms_model_is_the_same_on_every_build():
    """Above 1,200 states the spectral radius that rescales A comes from ARPACK, whose default start vector is
    random: A then differed in its last bits between builds (two processes of one run disagreed, and a batched run
    differed from the run alone; found by bench/sweep_rate.py at M = 200).  Now a fixed start vector; the radius
    is still the dense eigenvalues' (M = 140: 1,260 states)."""
    from swarm_sim.paper_model import dense_ring, spectral_radius

    sc = scenarios(["idle"], seeds=(1,), extra=("swarm.followers=140",))[0]
    a = [paper_setup(sc).model for _ in range(2)]
    np.testing.assert_array_equal(a[0].a_self, a[1].a_self)
    np.testing.assert_array_equal(a[0].a_next, a[1].a_next)
    dense = float(np.max(np.abs(np.linalg.eigvals(dense_ring(a[0].a_self, a[0].a_next)))))
    assert abs(spectral_radius(a[0].a_self, a[0].a_next) - dense) < 1e-10 * dense
    assert abs(dense - 1.05) < 1e-9  # (the scenario's a_spectral_radius)
