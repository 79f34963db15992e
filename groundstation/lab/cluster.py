"""A sweep's groups on a Dask distributed cluster (``swarm sweep --cluster ADDRESS``; docs/cluster.md).

The shell around ``distributed.Client``: connect within :data:`CONNECT_TIMEOUT_S` and wait as long for a
worker (an address that cannot be reached, or a scheduler without workers, is a clear error before any
work), submit each group as one task, hand results back as they land.  The scheduler redoes a task whose
worker died on another worker (up to ``distributed.scheduler.allowed-failures`` times, 3 by default; then the
group is reported failed, ``KilledWorker``).  The workers import the project to unpickle a group: each
needs the same project installed (the same version of this code and of dask).
"""
from __future__ import annotations

from typing import Callable, Iterator

from swarm_scenario.validate import ScenarioError

#: Seconds to reach the scheduler, and again to see a worker there.
CONNECT_TIMEOUT_S = 10.0


class ClusterUnreachable(ScenarioError):
    """``--cluster``: no scheduler answered at the address, or it has no worker."""


def connect(address: str, timeout: float = CONNECT_TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``address`` with at least one worker, or
    :class:`ClusterUnreachable` within about twice ``timeout`` seconds."""
    try:
        from distributed import Client
    except ImportError as exc:  # (a dependency of the project: a broken install)
        raise ClusterUnreachable([("--cluster", address, f"dask.distributed is not installed ({exc})")]) from None
    try:
        client = Client(address, timeout=f"{timeout}s", set_as_default=False)
    except ValueError as exc:
        raise ClusterUnreachable([("--cluster", address, f"not a scheduler address ({exc}); e.g. "
                                                         "tcp://10.0.0.5:8786")]) from None
    except (OSError, TimeoutError) as exc:
        raise ClusterUnreachable([("--cluster", address, f"no Dask scheduler answered within {timeout:g} s "
                                                         f"({exc}); is `dask scheduler` running there?")]) from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError):
        client.close()
        raise ClusterUnreachable([("--cluster", address, f"the scheduler has no worker after {timeout:g} s; start "
                                                         "`dask worker " + address + "` on the hosts")]) from None
    return client


def workers(client) -> int:
    return len(client.scheduler_info(n_workers=-1).get("workers", {}))


def results(client, groups: list[list], work: Callable, failed: Callable) -> Iterator[list]:
    """Each group's ``work(group)`` as it lands; a group whose task raised (``KilledWorker``, a worker
    without the project) gives ``failed(group, exc)``.  Closing the iterator cancels what has not run."""
    from distributed import as_completed

    futures = {}
    try:
        for g in groups:
            futures[client.submit(work, g, pure=False)] = g
        for fut in as_completed(list(futures), loop=client.loop):
            try:
                out = fut.result()
            except Exception as exc:  # (the run's own errors come back inside ``out``)
                out = failed(futures[fut], exc)
            yield out
    finally:
        if futures:
            client.cancel(list(futures))
