"""The in-process engine: one scenario, all followers vectorised, every slot in one loop.

Per slot t (DESIGN.md section 4, collapsed into one process):

1. draws of slot t (fading H, pilot noise, channel noise, plant noise, loss uniforms);
2. CSI: ``Hhat = H`` or the pilot LS estimate;
3. the leader's policy decides ``delta`` and ``u`` from ``x(t), r(t), Hhat``;
4. the wire carries ``s = Hhat u``; the radio radiates ``z = Hhat^+ s`` (power ``||z||^2``);
5. the loss model may drop a transmission; the receiver outputs ``H z + v`` (or noise / zero);
6. the followers step eq. (2); the target steps ``r <- G r``; metrics are recorded.

The same core functions (``swarm_sim.paper_model``, ``link.*``, ``groundstation.policies``)
serve the distributed processes, which is what makes the two agree.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from link import csi as csi_mod
from link import radio
from link.loss import LossProcess
from swarm_scenario.draws import RecordingDraws, SeededDraws
from swarm_scenario.schema import Scenario, SnrOutageLoss
from swarm_scenario.trace import check_compatible, read_trace
from swarm_sim.paper_model import PaperModel, build_paper_model, initial_state

from .metrics import SlotLog
from .policies import Observation, PolicyContext, make_policy
from .policies.base import Budget
from .policies.paper import theorem1_alpha
from .stability import generic_ranks, theorem3_value


@dataclass
class Setup:
    """Everything a run needs before its first slot."""

    scenario: Scenario
    model: PaperModel
    x0: np.ndarray
    r0: np.ndarray
    draws: object
    ctx: PolicyContext
    loss: LossProcess
    trace_path: str | None


def prepare(scenario: Scenario, *, record: bool = False, source: str = "scenario") -> Setup:
    """Build the model, draw source, policy context and loss process of a scenario."""
    sw, ch = scenario.swarm, scenario.channel
    trace_path = scenario.replay.trace
    if trace_path is not None:
        trace = read_trace(trace_path)
        check_compatible(trace, sw.followers, ch.n_t, scenario.run.slots, source)
        draws = trace.draws()
        model_draws = draws.model()
        x0, r0 = np.array(model_draws.x0), np.array(model_draws.r0)
    else:
        draws = SeededDraws(scenario.run.seed, sw.followers, ch.n_t)
        x0, r0 = initial_state(sw)
    if record:
        draws = RecordingDraws(draws, scenario.run.slots)
    model_draws = draws.model()
    model = build_paper_model(sw, model_draws.a_raw, model_draws.b_raw)
    loss = LossProcess(ch.loss, sw.followers)
    ctx = PolicyContext(
        model=model,
        n_t=ch.n_t,
        noise_var=ch.noise_var,
        noise_only_when_received=ch.noise_only_when_received,
        csi=csi_mod.csi_stats(ch),
        mean_delivery=loss.mean_delivery(),
        leader=scenario.leader,
        r0=r0,
    )
    return Setup(scenario, model, x0, r0, draws, ctx, loss, trace_path)


@dataclass
class RunResult:
    """The outcome of a run: its per-slot log, summary and (if recorded) the draws."""

    setup: Setup
    log: SlotLog
    summary: dict
    wall_time_s: float


def run(scenario: Scenario, *, record: bool = False, progress: Callable[[int], None] | None = None,
        progress_every: int = 100, setup: Setup | None = None, policy=None) -> RunResult:
    """Run a scenario in process.  Ctrl-C ends it early with a valid partial result."""
    setup = setup or prepare(scenario, record=record)
    cfg = scenario
    ch = cfg.channel
    model, ctx = setup.model, setup.ctx
    t0 = time.perf_counter()
    policy = policy or make_policy(ctx)
    design_s = time.perf_counter() - t0
    slots, m = cfg.run.slots, model.followers
    x, r = setup.x0.copy(), setup.r0.copy()
    log = SlotLog(slots, m, float(np.sum((x - r) ** 2)), cfg.run.divergence_factor)
    noise_std = float(np.sqrt(ch.noise_var))
    noise_always = not ch.noise_only_when_received
    snr_needed = isinstance(ch.loss, SnrOutageLoss)
    ranks = generic_ranks(model.b, ch.n_t)
    status = "completed"
    start = time.perf_counter()
    try:
        for t in range(slots):
            d = setup.draws.slot(t)
            hhat = csi_mod.estimate(ch, d.fading, d.pilot_noise)
            decision = policy.decide(Observation(t, x, r, hhat))
            s = radio.wire_setpoint(hhat, decision.u)
            z = radio.precode(hhat, s)
            z[~decision.delta] = 0.0
            power = radio.transmit_power(z)
            snr = radio.received_snr(d.fading, z, ch.noise_var) if snr_needed else None
            lost = setup.loss.step(d.loss_uniform, snr) & decision.delta
            received = decision.delta & ~lost
            uhat = radio.deliver(d.fading, z, noise_std * d.channel_noise, received, noise_always)
            x = model.step(x, uhat, d.plant_noise)
            r = model.target_step(r)
            err = x - r
            cost = float(np.sum(err * err))
            if not log.record(t, cost, decision.delta, lost, power, theorem3_value(decision.delta, ranks)):
                break
            if progress is not None and (t + 1) % progress_every == 0:
                progress(t + 1)
    except KeyboardInterrupt:
        status = "interrupted"
    wall = time.perf_counter() - start
    alpha = theorem1_alpha(model.dense_a(), model.target_gain)
    summary = log.summary(status, Budget.from_config(cfg.leader.power).as_dict(), 1.0 / alpha, alpha)
    summary.update({
        "scenario": cfg.run.name,
        "policy": cfg.leader.policy,
        "seed": cfg.run.seed,
        "followers": m,
        "n_t": ch.n_t,
        "replayed_trace": setup.trace_path,
        "wall_time_s": wall,
        "policy_design_s": design_s,
        "slots_per_second": log.completed / wall if wall > 0 else None,
    })
    if hasattr(policy, "queue"):
        summary["power"]["virtual_queue_final"] = [float(v) for v in np.atleast_1d(policy.queue)]
    return RunResult(setup, log, summary, wall)


def with_overrides(scenario: Scenario, **sections) -> Scenario:
    """Replace fields of sections, e.g. ``with_overrides(s, leader={'policy': 'paper'})``."""
    out = scenario
    for name, fields in sections.items():
        out = dataclasses.replace(out, **{name: dataclasses.replace(getattr(out, name), **fields)})
    return out


def save_trace(result: RunResult, path) -> None:
    """Write the draws a recorded run consumed (its first ``slots_completed`` slots) as a trace."""
    from swarm_scenario.trace import write_trace

    draws = result.setup.draws
    if not isinstance(draws, RecordingDraws):
        raise ValueError("this run was not recorded (run it with record=True)")
    model_draws, arrays = draws.arrays()
    sc = result.setup.scenario
    meta = {
        "scenario": sc.run.name,
        "seed": sc.run.seed,
        "followers": sc.swarm.followers,
        "n_t": sc.channel.n_t,
        "slots": draws.recorded,
        "status": result.summary["status"],
        "source": "replay of " + result.setup.trace_path if result.setup.trace_path else "seeded draws",
    }
    write_trace(path, model_draws, result.setup.x0, result.setup.r0, arrays, meta)
