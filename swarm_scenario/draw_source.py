"""Where a scenario's random draws come from: replayed from its trace, or fresh from its seed."""
from __future__ import annotations

from .draws import SLOT_STREAMS, SeededDraws
from .trace import check_compatible, read_trace


def scenario_draws(scenario, streams: tuple[str, ...] | None = None):
    """The draw source of a scenario: replayed from ``replay.trace`` (checked against the scenario's shape), or
    fresh from ``run.seed``, limited to the slot ``streams`` a process needs (all by default).

    What every process draws from (the emulator takes only these; :func:`swarm_sim.paper_model.paper_setup`
    adds the model and the initial state)."""
    sw, ch = scenario.swarm, scenario.channel
    if scenario.replay.trace is not None:
        trace = read_trace(scenario.replay.trace)
        check_compatible(trace, sw.followers, ch.n_t, scenario.run.slots, trace.path)  # (--replay: name the trace)
        return trace.draws()
    return SeededDraws(scenario.run.seed, sw.followers, ch.n_t, streams=SLOT_STREAMS if streams is None
                       else tuple(streams))
