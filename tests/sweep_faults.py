"""Group functions for the sweep tests (``execute(..., work=...)``): the real :func:`run_group`, with runs that
fail as a bug would.  A module of its own so that spawned pool processes and Dask workers (``PYTHONPATH=tests``)
import it by name."""
from __future__ import annotations

from groundstation.lab.sweep import run_group, run_point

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
