"""Shared helpers: scenarios built from small tables, so each test states what it changes."""
from __future__ import annotations

import copy
import sys
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from swarm_scenario.load import merge, scenario_from_table  # noqa: E402

#: A small, stable scenario: the feasible family at M = 4.
SMALL = {
    "run": {"name": "small", "seed": 7, "slots": 200},
    "swarm": {"followers": 4, "a_spectral_radius": 0.95, "x0": 0.01, "r0": 1.0},
    "channel": {"n_t": 12, "noise_var": 0.01, "noise_only_when_received": True, "csi": "pilot",
                "pilot_power_dbw": 20.0},
    "leader": {"policy": "semantic", "p_on": 0.0, "power": {"scope": "total", "average_dbw": 8.0}},
}


def _drop_none(table: dict) -> dict:
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in table.items() if v is not None}


def scenario(extra: dict | None = None, base: dict | None = None):
    """A validated scenario: ``base`` (default :data:`SMALL`) deep-merged with ``extra``.

    A ``None`` in ``extra`` removes that key (back to the schema default).
    """
    table = _drop_none(merge(copy.deepcopy(base if base is not None else SMALL), extra or {}))
    return scenario_from_table(table, "<test>")


@lru_cache(maxsize=None)
def free_power(policy: str, slots: int) -> tuple:
    """Per-follower average power of :data:`SMALL` run by ``policy`` without a budget: a budget below every entry
    binds for every follower."""
    from groundstation.lab.engine import run

    res = run(scenario({"leader": {"policy": policy, "power": {"average_dbw": None}}, "run": {"slots": slots}}))
    return tuple(res.summary["power"]["per_follower_average_w"])


@pytest.fixture
def small():
    return scenario()


@pytest.fixture(scope="session")
def small_sweep(tmp_path_factory):
    """:data:`sweep_helpers.TABLE` swept whole in this process (``swarm sweep --jobs 1``): its output folder."""
    from groundstation.cli import main
    from sweep_helpers import write_sweep

    d = tmp_path_factory.mktemp("small_sweep")
    assert main(["sweep", str(write_sweep(d)), "--out", str(d / "out"), "--jobs", "1", "--quiet"]) == 0
    return d / "out"
