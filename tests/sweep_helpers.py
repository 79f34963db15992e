"""For the sweep tests: the small sweep they share, and group functions (``execute(..., work=...)``) that are the
real :func:`run_group` with runs that fail as a bug would.  A module of its own so that spawned pool processes and
Dask workers (``PYTHONPATH=tests``) import it by name."""
from __future__ import annotations

import copy

from conftest import SMALL
from groundstation.lab.sweep import run_group, run_point
from swarm_scenario.load import merge

#: 2 values x 2 policies x 2 seeds (3 and 4) of 100 slots: 8 runs of about 0.1 s.
TABLE = merge(copy.deepcopy(SMALL), {"run": {"seed": 3, "slots": 100}, "swarm": {"followers": 2}, "sweep": {
    "name": "small", "parameter": "swarm.followers", "values": [2, 3], "policies": ["semantic", "triggered_lqr"],
    "seeds": 2}})


def write_sweep(d, table: dict | None = None, name: str = "s.toml"):
    from net_helpers import toml_table

    p = d / name
    p.write_text(toml_table(table or TABLE))
    return p


def without_wall_time(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]

#: The seed whose runs raise.
BAD_SEED = 4


def _raise_on_bad_seed(point):
    if point.seed == BAD_SEED:
        raise RuntimeError(f"injected failure at seed {point.seed}")
    return run_point(point)


def fail_bad_seed(group):
    """:func:`run_group` in which every run of :data:`BAD_SEED` raises (the other runs of the group still run)."""
    return run_group(group, run=_raise_on_bad_seed)


def crash_bad_seed_group(group):
    """A group computation that raises as a whole when it holds a run of :data:`BAD_SEED` (as a batched engine
    that fails, or a lost worker, would)."""
    if any(p.seed == BAD_SEED for p in group):
        raise MemoryError("injected crash of a whole group")
    return run_group(group)


def die_once(group):
    """:func:`run_group`, but the first group to start (across processes: the file named by ``SWEEP_DIE_ONCE``)
    kills its own process with SIGKILL first, as the OOM killer would."""
    import os
    import signal

    mark = os.environ["SWEEP_DIE_ONCE"]
    try:
        fd = os.open(mark, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return run_group(group)
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)


def die_on_bad_seed(group):
    """A group computation whose process dies (SIGKILL) whenever the group holds a run of :data:`BAD_SEED`."""
    import os
    import signal

    if any(p.seed == BAD_SEED for p in group):
        os.kill(os.getpid(), signal.SIGKILL)
    return run_group(group)
