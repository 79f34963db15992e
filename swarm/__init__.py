"""The research API: scenarios from Python, runs in process, results as numpy arrays, policies of your own, and a
Gymnasium environment for learning the transmit decision (docs/api.md).

>>> import swarm
>>> res = swarm.run("configs/quickstart.toml", "run.slots=50")          # doctest: +SKIP
>>> res.error_cost.shape, res.x.shape, res.summary["average_error_cost"]  # doctest: +SKIP

- :func:`scenario`: a validated scenario from a TOML file, a dict or a scenario, with ``"key=value"`` overrides
  (as ``swarm run --set``) and keyword sections;
- :func:`run`: run it in this process (a built-in policy, or an object or class of your own); a :class:`Result`
  with per-slot arrays (x, r, error, delta, u, received u, power, error cost, CSI error), the summary,
  ``to_dataframe()``, ``save(folder)``;
- :func:`run_distributed`: the same as processes (followers, channel emulator, leader), its folder read back;
- :func:`sweep`: every point of a sweep or trade-off file, its rows and table (:class:`SweepResult`);
- :class:`Observation`, :class:`Decision`, :class:`PolicyContext`: what a policy of your own gets and returns;
- :mod:`swarm.env`: the Gymnasium environment ``swarm.env:SwarmTransmit-v0`` (needs ``gymnasium``).

This package sits above every other (``docs/architecture.md``): it imports them, none imports it.
"""
from groundstation.policies.base import Decision, Observation, PolicyContext, predicted_error
from swarm_scenario.schema import Scenario
from swarm_scenario.validate import ScenarioError

from .api import Result, run, scenario
from .distributed import RunFailed, run_distributed
from .sweeps import SweepResult, sweep

__all__ = ["Decision", "Observation", "PolicyContext", "Result", "RunFailed", "Scenario", "ScenarioError",
           "SweepResult", "predicted_error", "run", "run_distributed", "scenario", "sweep"]
