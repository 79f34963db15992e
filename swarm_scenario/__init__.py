"""Scenario schema, loader, random streams and trace format shared by every part of the stack."""
from .load import load_scenario, load_sweep
from .schema import N_R, STATE_DIM, Scenario
from .validate import ScenarioError

__all__ = ["N_R", "STATE_DIM", "Scenario", "ScenarioError", "load_scenario", "load_sweep"]
