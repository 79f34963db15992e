"""The in-process engine: one scenario, all followers vectorised, every slot in one loop.

Per slot t (DESIGN.md section 4, collapsed into one process):

1. draws of slot t (fading H, pilot noise, channel noise, plant noise, loss uniforms);
2. CSI: ``Hhat = H`` or the pilot LS estimate;
3. the leader's policy decides ``delta`` and ``u`` from ``x(t), r(t), Hhat``;
4. the radio radiates the leader's transmit vector u (power ``||u||^2``; the paper's eq. 3: the
   distributed leader sends u beside its setpoint ``s = Hhat u``, in double precision); with
   ``run.wire_float32`` what crosses MAVLink in float32 fields is rounded as it is on the wire: the
   state the leader reads and the received ``uhat``;
5. the loss model may drop a transmission; the receiver outputs ``H u + v`` (or noise / zero);
6. the followers step eq. (2); the target steps ``r <- G r``; metrics are recorded.

Followers that fly (``swarm.model = "quadrotor"``) hold their last received setpoint (zero-order hold)
and are stepped by the nonlinear quadrotor physics of :mod:`swarm_sim.quadrotor_plant` (no plant noise; the
scenario's airframe and estimator error; the leader's policy still plans with its linear model).

The same core functions (``swarm_sim.paper_model``, ``link.*``, ``groundstation.policies``)
serve the distributed processes, which is what makes the two agree.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from link.loss import LossProcess
from link.slot_radio import SlotRadio
from swarm_scenario.draws import RecordingDraws
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import PaperModel, paper_setup

from ..policies import Observation, PolicyContext, make_policy
from ..policies.context import policy_context
from ..policies.semantic_hold import initial_hold
from ..record.metrics import SlotLog
from ..record.stability import generic_ranks, theorem3_value
from ..record.summary import make_summary
from ..record.trajectory import Trajectory
from .blas import one_blas_thread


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


@one_blas_thread
def prepare(scenario: Scenario, *, record: bool = False, source: str = "scenario") -> Setup:
    """Build the model, draw source, policy context and loss process of a scenario."""
    ps = paper_setup(scenario, source)
    draws = RecordingDraws(ps.draws, scenario.run.slots) if record else ps.draws
    if record:
        draws.model()
    loss = LossProcess(scenario.channel.loss, scenario.swarm.followers)
    return Setup(scenario, ps.model, ps.x0, ps.r0, draws, policy_context(scenario, ps.model, loss, ps.r0),
                 loss, ps.trace_path)


@dataclass
class RunResult:
    """The outcome of a run: its per-slot log, summary and (if recorded) the draws; with ``trajectory=True`` the
    states, targets, radiated and received vectors and CSI errors of every slot (:class:`Trajectory`)."""

    setup: Setup
    log: SlotLog
    summary: dict
    wall_time_s: float
    trajectory: Trajectory | None = None


@one_blas_thread
def run(scenario: Scenario, *, record: bool = False, progress: Callable[[int], None] | None = None,
        progress_every: int = 100, setup: Setup | None = None, policy=None, stream=None,
        stop=None, trajectory: bool = False) -> RunResult:
    """Run a scenario in process.  Ctrl-C ends it early with a valid partial result.

    ``stream`` (a :class:`groundstation.record.results.ResultsStream`) gets the slot log when the run starts and
    every slot as it is recorded, so the results folder fills as the run goes; the caller finishes it.
    ``stop`` (a ``threading.Event``): once set, the run ends before its next slot, as interrupted (what
    ``swarm run --in-process`` does on SIGINT and SIGTERM).
    ``trajectory``: also keep x, r, u, the received u and the CSI error of every slot (``RunResult.trajectory``,
    :mod:`groundstation.record.trajectory`); off, the slot loop does nothing more than without it.
    """
    setup = setup or prepare(scenario, record=record)
    cfg = scenario
    ch = cfg.channel
    model, ctx = setup.model, setup.ctx
    t0 = time.perf_counter()
    policy = policy or make_policy(ctx)
    design_s = time.perf_counter() - t0
    slots, m = cfg.run.slots, model.followers
    x, r = setup.x0.copy(), setup.r0.copy()
    log = SlotLog(slots, m, float(np.sum((x - r) ** 2)), cfg.run.divergence_factor, positions=True)
    slot_radio = SlotRadio(ch, m, setup.loss, hold=model.hold_input)
    ranks = generic_ranks(model.b, ch.n_t)
    wire = _f32 if cfg.run.wire_float32 else _same
    held = initial_hold(x) if model.hold_input else None  # what followers that hold a setpoint keep
    plant = None
    if cfg.swarm.model == "quadrotor":  # the nonlinear vehicles, not the leader's linear model
        from swarm_sim.quadrotor_plant import QuadrotorPlant

        plant = QuadrotorPlant.for_scenario(cfg, x)
        x = plant.state()
    status = "completed"
    log.place(0, x)
    if stream is not None:
        stream.begin(log)
    advance = stream.advance if stream is not None else None
    traj = Trajectory(slots, m, ch.n_t, x, r) if trajectory else None
    start = time.perf_counter()
    try:
        for t in range(slots):
            if stop is not None and stop.is_set():
                status = "interrupted"
                break
            d = setup.draws.slot(t)
            hhat = slot_radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
            decision = policy.decide(Observation(t, wire(x), r, hhat))
            csi_error = slot_radio.csi_error() if traj is not None else None
            out = slot_radio.deliver_u(decision.u, decision.delta)
            uhat = wire(out.uhat)
            received = uhat
            if held is not None:  # zero-order hold: a follower that got nothing flies the last setpoint
                held = np.where(out.sent[:, None], uhat, held)
                uhat = held
            x = model.step(x, uhat, d.plant_noise) if plant is None else plant.step(uhat, out.sent)
            r = model.target_step(r)
            err = x - r
            cost = float(np.sum(err * err))
            if traj is not None:
                traj.record(t, x, r, np.where(decision.delta[:, None], decision.u, 0.0), received, csi_error)
            log.place(t + 1, x)
            if not log.record(t, cost, decision.delta, out.lost, out.power,
                              theorem3_value(decision.delta, ranks)):
                break
            if advance is not None:
                advance()
            if progress is not None and (t + 1) % progress_every == 0:
                progress(t + 1)
    except KeyboardInterrupt:
        status = "interrupted"
    wall = time.perf_counter() - start
    summary = make_summary(cfg, model, log, status, wall, design_s, policy, setup.trace_path)
    return RunResult(setup, log, summary, wall, traj)


def _f32(a: np.ndarray) -> np.ndarray:
    """What a float32 MAVLink field does to a float64 value."""
    return a.astype(np.float32).astype(np.float64)


def _same(a: np.ndarray) -> np.ndarray:
    return a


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
