"""The calibration flight on ``swarm sim``'s quadrotor, as :class:`calibration_series.Series` (one per vehicle).

The vehicles start on the ground at their homes, armed in OFFBOARD, and fly bench/calibration_flight.py's schedule
with a new setpoint every 50 ms (as the PX4 flight).  The physics is advanced from event to event (the setpoint
times and the sample times: every DT_RATE for the body rates, every DT for the rest), and each sample is taken at
its exact time: the estimate is what the vehicle's estimator model gives the controller and the telemetry
(``QuadrotorBatch.estimate``), the truth its physical state.
"""
from __future__ import annotations

import numpy as np

import calibration_flight as cf
from calibration_series import DT, DT_RATE, Series

STEP_S = 0.05


def fly(params, count: int = 3, seed: int = 0, estimator=None) -> list[Series]:
    """Fly the schedule with ``count`` vehicles of ``params``; ``estimator`` as QuadrotorBatch takes it."""
    from swarm_sim.quadrotor import QuadrotorBatch, Target

    batch = QuadrotorBatch(params, count, estimator=estimator, seed=seed)
    on = np.ones(count, dtype=bool)
    hover = np.array([[0.0, 0.0, -cf.HOVER_HEIGHT_M]] * count)
    grid, rgrid = np.arange(0.0, cf.DURATION_S, DT), np.arange(0.0, cf.DURATION_S, DT_RATE)
    setpoint_times = np.arange(0.0, cf.DURATION_S, STEP_S)
    events = np.unique(np.round(np.concatenate([grid, rgrid, setpoint_times]), 9))
    rows = {k: np.zeros((len(grid), count, 3)) for k in ("ep", "ev", "tp", "tv")}
    rows["sp"] = np.zeros((len(grid), count, 9))
    rates = {k: np.zeros((len(rgrid), count, 3)) for k in ("ew", "tw")}
    target, fields, now, i, j, k = None, None, 0.0, 0, 0, 0
    for t in events:
        if t > now:
            batch.advance(t - now, target, on, on)
            now = t
        if k < len(setpoint_times) and abs(setpoint_times[k] - t) < 1e-9:
            est = batch.estimate()
            out = []
            for v in range(count):
                f, mask = cf.setpoint(t, hover[v], est.position[v])
                if mask & cf.X_IGNORE:
                    f = f.copy()
                    f[0:2] = np.nan
                out.append(f)
            fields = np.array(out)
            target = Target.from_fields(fields)
            k += 1
        if i < len(grid) and abs(grid[i] - t) < 1e-9:
            e = batch.estimate()
            rows["ep"][i], rows["ev"][i] = e.position, e.velocity
            rows["tp"][i], rows["tv"][i] = batch.position, batch.velocity
            rows["sp"][i] = np.nan_to_num(fields)
            i += 1
        if j < len(rgrid) and abs(rgrid[j] - t) < 1e-9:
            rates["ew"][j], rates["tw"][j] = batch.estimate().body_rates, batch.body_rates
            j += 1
    return [Series(grid, rows["ep"][:, v], rows["ev"][:, v], rows["tp"][:, v], rows["tv"][:, v], rows["sp"][:, v],
                   rgrid, rates["ew"][:, v], rates["tw"][:, v], hover[v]) for v in range(count)]
