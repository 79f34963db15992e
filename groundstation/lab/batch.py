"""The batched engine: many runs of one shape advance together, one numpy call per step serving all of them.

A batch is a list of scenarios whose slots are alike (:func:`batch_key`): everything but the seed and the leader
is equal (the linear paper model, no trace), so they share M, N_t, the channel, the loss model and the run's
length.  Their R runs' M followers are stacked run after run into R M rows, row r M + m being follower m of run
r, and every per-follower array of :func:`groundstation.lab.engine.run`'s slot (draws, CSI, the radio and its
loss state, the model's step, the target) has those rows; what a slot sums over the followers (the error cost) is
summed per run over its M rows.  The slot is the engine's, step for step.  Runs on one seed see the same draws
(common random numbers), so each seed's streams are drawn once for all its runs.

The runs are ordered by their leader configuration (:func:`leader_group`: the power budgets' values aside), and
each group has one policy, built per run as the engine builds it: where the policy has a stacked form
(:func:`groundstation.policies.stackable`: ``semantic``, ``paper``'s reduced form, ``idle``, baselines 1-3, with
their power limiters) the runs' policies are merged into one that decides for all of the group's rows in one
call (:class:`Stacked`); any other policy decides per run on its own run's rows (:class:`PerRun`: the same code on
the same numbers), while the rest of the slot stays batched.

A run that diverges leaves the batch at that slot: its rows are dropped from every array, the draws and the
policy, and the others go on.  Every run of a batch gives, bit for bit, what it gives alone
(``tests/test_batch_engine.py`` checks it for every policy); that holds because every step works row by row
(a stacked matmul, solve or ``eigh`` works matrix by matrix; reductions run over a row's own entries) and the
accurate solves never let one row's path depend on another's (:mod:`swarm_scenario.batched`).
"""
from __future__ import annotations

import dataclasses
import time
from types import SimpleNamespace

import numpy as np

from link.loss import LossProcess
from link.slot_radio import SlotRadio
from swarm_scenario.batched import run_rows
from swarm_scenario.draws import StackedDraws
from swarm_scenario.schema import LeaderConfig, Scenario
from swarm_sim.paper_model import stack_models

from ..policies import Observation, make_policy, stackable, stacked_policy
from ..policies.semantic_hold import initial_hold
from ..record.metrics import SlotLog
from ..record.stability import generic_ranks, theorem3_values
from ..record.summary import make_summary
from .blas import one_blas_thread
from .engine import RunResult, Setup, _f32, _same, prepare, run

#: How many runs one batch holds at most.  Its per-slot arrays and its log grow with it (about 1 MB per run of
#: 10^4 slots at M = 12); past some tens of runs the per-call overhead that batching removes is small.
MAX_BATCH = 32
#: ... and at most about this many rows (runs x M): at M = 200 a batch of 10 runs is 2,000 rows, whose per-call
#: overhead is already small against the arithmetic, and whose logs of 10^4 slots take about 200 MB.
MAX_ROWS = 2048


def batch_key(scenario: Scenario):
    """What the runs of one batch share: the scenario without its seed, name and leader; None for a run the
    batched engine does not take (flying followers, a replayed trace), which runs alone."""
    if scenario.swarm.model != "paper" or scenario.replay.trace is not None:
        return None
    return repr(dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, seed=0, name=""),
                                    leader=LeaderConfig()))


def leader_group(leader: LeaderConfig) -> str:
    """Runs of one batch whose leaders agree but for the power budgets' values share one policy (the stacked
    policies keep a budget per run; whether a budget is set at all must agree)."""
    pw = leader.power
    blank = dataclasses.replace(pw, average_dbw=None if pw.average_dbw is None else 0.0,
                                peak_dbw=None if pw.peak_dbw is None else 0.0)
    return repr(dataclasses.replace(leader, power=blank))


def groups(scenarios: list[Scenario], max_batch: int = MAX_BATCH) -> list[list[int]]:
    """Indices of ``scenarios`` in batches of at most ``max_batch`` runs (and :data:`MAX_ROWS` rows): those of one
    :func:`batch_key`, ordered by :func:`leader_group` (so that a batch holds few policies, each deciding for many runs at once, and runs that
    last alike run together), in first-seen order; a scenario without a key is a batch of its own."""
    by_key: dict = {}
    for i, sc in enumerate(scenarios):
        key = batch_key(sc)
        by_key.setdefault(i if key is None else key, []).append(i)
    out: list[list[int]] = []
    for idx in by_key.values():
        order = {}
        for i in idx:
            order.setdefault(leader_group(scenarios[i].leader), []).append(i)
        flat = [i for same in order.values() for i in same]
        size = max(1, min(max_batch, MAX_ROWS // scenarios[idx[0]].swarm.followers))
        out += [flat[k:k + size] for k in range(0, len(flat), size)]
    return out


class PerRun:
    """The policies of a group's runs, each built as the engine builds it and deciding on its own run's rows (for
    a policy without a batched form)."""

    def __init__(self, setups: list[Setup]):
        self.policies, self.design_s = [], []
        for s in setups:
            t0 = time.perf_counter()
            self.policies.append(make_policy(s.ctx))
            self.design_s.append(time.perf_counter() - t0)
        self.m = setups[0].model.followers

    def decide(self, t: int, x: np.ndarray, r: np.ndarray, hhat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.m
        out = [p.decide(Observation(t, x[i * m:(i + 1) * m], r[i * m:(i + 1) * m], hhat[i * m:(i + 1) * m]))
               for i, p in enumerate(self.policies)]
        return np.concatenate([d.delta for d in out]), np.concatenate([d.u for d in out])

    def keep(self, runs: np.ndarray, model) -> None:
        """Go on with the runs at positions ``runs`` only (``model``: their stacked model, unused here)."""
        self.policies = [self.policies[i] for i in runs]

    def summary_view(self, j: int):
        """What :func:`make_summary` reads of the policy of the run at position j (its virtual queue)."""
        return self.policies[j]


class Stacked:
    """The group's runs' policies, built per run as the engine builds them, merged into one that decides for all
    of the group's rows in one call (:func:`groundstation.policies.stacked_policy`)."""

    def __init__(self, setups: list[Setup], model):
        per_run = PerRun(setups)
        self.design_s = per_run.design_s
        self.inner = stacked_policy(per_run.policies, model)

    @staticmethod
    def takes(setups: list[Setup]) -> bool:
        return stackable(setups[0].ctx)

    def decide(self, t: int, x: np.ndarray, r: np.ndarray, hhat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.inner.decide(Observation(t, x, r, hhat))
        return d.delta, d.u

    def keep(self, runs: np.ndarray, model) -> None:
        if len(runs):
            self.inner.keep(runs, model)

    def summary_view(self, j: int):
        run_queue = getattr(self.inner, "run_queue", None)
        return SimpleNamespace() if run_queue is None else SimpleNamespace(queue=run_queue(j).copy())


@one_blas_thread
def run_batch(scenarios: list[Scenario], stop=None) -> list[RunResult]:
    """Run scenarios of one :func:`batch_key` together; the results are in their order, each what
    :func:`groundstation.lab.engine.run` gives that scenario.  ``stop`` (a ``threading.Event``): once set, every
    run ends before its next slot, as interrupted.  A scenario without a key, or a batch of one, runs alone."""
    if len(scenarios) == 1 or batch_key(scenarios[0]) is None:
        return [run(sc, stop=stop) for sc in scenarios]
    keys = {batch_key(sc) for sc in scenarios}
    if len(keys) != 1:
        raise ValueError("run_batch: the scenarios differ in more than their seed and leader")
    by_leader: dict[str, list[int]] = {}
    for i, sc in enumerate(scenarios):
        by_leader.setdefault(leader_group(sc.leader), []).append(i)
    order = [i for idx in by_leader.values() for i in idx]  # each leader's runs on adjacent rows
    setups = [prepare(scenarios[i]) for i in order]
    results = _Batch(setups, [len(idx) for idx in by_leader.values()]).run(stop)
    out: list[RunResult | None] = [None] * len(scenarios)
    for i, res in zip(order, results):
        out[i] = res
    return out


class _Batch:
    """The state of a batch over its slots (module docstring).  ``sizes``: how many runs each leader group has,
    the groups on adjacent runs in order."""

    def __init__(self, setups: list[Setup], sizes: list[int]):
        self.setups = setups
        cfg = setups[0].scenario
        self.cfg = cfg
        self.m = m = setups[0].model.followers
        n = len(setups)
        self.models = [s.model for s in setups]
        self.model = stack_models(self.models)
        ends = np.cumsum(sizes)
        self.policies = []  # (original indices of the group's runs still in the batch, its policy)
        self.design_s: list[float] = []
        for lo, hi in zip(ends - sizes, ends):
            part = setups[lo:hi]
            pol = Stacked(part, stack_models(self.models[lo:hi])) if Stacked.takes(part) else PerRun(part)
            self.policies.append((np.arange(lo, hi), pol))
            self.design_s += pol.design_s
        self.gone: dict[int, object] = {}  # what the summary reads of the policy of a run that left the batch
        self.x = np.concatenate([s.x0 for s in setups])
        self.r = np.concatenate([s.r0 for s in setups])
        self.draws = StackedDraws([s.scenario.run.seed for s in setups], m, cfg.channel.n_t)
        self.radio = SlotRadio(cfg.channel, n * m, LossProcess(cfg.channel.loss, n * m), hold=self.model.hold_input)
        self.ranks = np.stack([generic_ranks(mdl.b, cfg.channel.n_t) for mdl in self.models])
        self.alive = np.arange(n)  # the original index of each run still in the batch
        slots = cfg.run.slots
        self.initial = np.array([float(np.sum((s.x0 - s.r0) ** 2)) for s in setups])
        self.threshold = cfg.run.divergence_factor * np.maximum(self.initial, 1.0)  # as SlotLog's
        self.cost = np.full((n, slots), np.nan)
        self.delta = np.zeros((n, slots, m), dtype=np.uint8)
        self.lost = np.zeros((n, slots, m), dtype=np.uint8)
        self.power = np.zeros((n, slots, m))
        self.theorem3 = np.full((n, slots), np.nan)
        self.completed = np.zeros(n, dtype=int)
        self.diverged_at: list[int | None] = [None] * n
        self.wire = _f32 if cfg.run.wire_float32 else _same
        self.held = initial_hold(self.x) if self.model.hold_input else None

    def run(self, stop) -> list[RunResult]:
        status = "completed"
        start = time.perf_counter()
        try:
            for t in range(self.cfg.run.slots):
                if stop is not None and stop.is_set():
                    status = "interrupted"
                    break
                if not self.step(t):
                    break
        except KeyboardInterrupt:
            status = "interrupted"
        return self.results(status, time.perf_counter() - start)

    def decide(self, t: int, x: np.ndarray, hhat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every group's policy on its own (adjacent) rows."""
        if len(self.policies) == 1:
            return self.policies[0][1].decide(t, x, self.r, hhat)
        m, lo, deltas, us = self.m, 0, [], []
        for runs, pol in self.policies:
            hi = lo + len(runs) * m
            d, u = pol.decide(t, x[lo:hi], self.r[lo:hi], hhat[lo:hi])
            deltas.append(d)
            us.append(u)
            lo = hi
        return np.concatenate(deltas), np.concatenate(us)

    def step(self, t: int) -> bool:
        """Slot t of every run still in the batch; False once none is left."""
        m, wire = self.m, self.wire
        d = self.draws.slot(t)
        hhat = self.radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
        delta, u = self.decide(t, wire(self.x), hhat)
        out = self.radio.deliver_u(u, delta)
        uhat = wire(out.uhat)
        if self.held is not None:
            self.held = np.where(out.sent[:, None], uhat, self.held)
            uhat = self.held
        self.x = self.model.step(self.x, uhat, d.plant_noise)
        self.r = self.model.target_step(self.r)
        err = self.x - self.r
        k = len(self.alive)
        cost = (err * err).reshape(k, m * err.shape[1]).sum(axis=1)
        a = self.alive
        delta_r = delta.reshape(k, m)
        self.cost[a, t] = cost
        self.delta[a, t] = delta_r
        self.lost[a, t] = out.lost.reshape(k, m)
        self.power[a, t] = out.power.reshape(k, m)
        self.theorem3[a, t] = theorem3_values(delta_r, self.ranks[a])
        self.completed[a] = t + 1
        ended = ~np.isfinite(cost) | (cost > self.threshold[a])
        if ended.any():
            for i in a[ended]:
                self.diverged_at[i] = t + 1
            self.keep(np.nonzero(~ended)[0])
        return len(self.alive) > 0

    def keep(self, runs: np.ndarray) -> None:
        """Go on with the runs at positions ``runs`` of the current batch."""
        m = self.m
        rows = run_rows(runs, m)
        kept = set(self.alive[runs].tolist())
        groups_left = []
        for idx, pol in self.policies:
            mine = np.array([j for j, i in enumerate(idx) if i in kept], dtype=int)
            for j, i in enumerate(idx):
                if int(i) not in kept:
                    self.gone[int(i)] = pol.summary_view(j)
            pol.keep(mine, stack_models([self.models[i] for i in idx[mine]]) if len(mine) else None)
            if len(mine):
                groups_left.append((idx[mine], pol))
        self.policies = groups_left
        self.alive = self.alive[runs]
        if not len(runs):
            return
        self.model = stack_models([self.models[i] for i in self.alive])
        self.x, self.r = self.x[rows], self.r[rows]
        if self.held is not None:
            self.held = self.held[rows]
        self.draws.keep(runs)
        self.radio.loss = self.radio.loss.keep(rows)

    def results(self, status: str, wall: float) -> list[RunResult]:
        total = max(int(self.completed.sum()), 1)
        views = {}
        for idx, pol in self.policies:
            for j, i in enumerate(idx):
                views[int(i)] = pol.summary_view(j)
        out = []
        for i, setup in enumerate(self.setups):
            sc = setup.scenario
            log = SlotLog(sc.run.slots, self.m, float(self.initial[i]), sc.run.divergence_factor)
            n = int(self.completed[i])
            log.cost[1:n + 1] = self.cost[i, :n]
            log.delta[:n], log.lost[:n], log.power[:n] = self.delta[i, :n], self.lost[i, :n], self.power[i, :n]
            log.theorem3[:n] = self.theorem3[i, :n]
            log.completed, log.diverged_at = n, self.diverged_at[i]
            share = wall * n / total  # this run's share of the batch's time
            summary = make_summary(sc, setup.model, log, status, share, self.design_s[i],
                                   views.get(i, self.gone.get(i)), setup.trace_path)
            out.append(RunResult(setup, log, summary, share))
        return out
