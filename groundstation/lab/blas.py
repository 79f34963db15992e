"""One BLAS thread for the numerics of a run, whatever the machine's thread settings.

OpenBLAS splits its LAPACK work (LU, QR, the Schur forms behind a Riccati solve) differently for different thread
counts, so the last bits of a dense design (the LQR baseline's gain, the spectral radius of a large swarm) depend on
how many threads the process has: a sweep's rows would then depend on where they ran (a pool worker, a Dask worker
started with another environment, a notebook).  So the engine's entries (:func:`groundstation.lab.engine.prepare`,
:func:`~groundstation.lab.engine.run`, :func:`groundstation.lab.batch.run_batch`) and the ``swarm`` command run
with one BLAS thread, which is also the faster setting here: parallelism comes from processes (``--jobs``, Dask
workers), and several processes each with a BLAS thread pool oversubscribe the cores (docs/performance.md, "BLAS
threads").

``SWARM_BLAS_THREADS=N`` sets another count (for one large run on an otherwise idle machine); results may then
differ in their last bits from runs made with another count.
"""
from __future__ import annotations

import functools
import os
import threading

import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS, so that the limit covers it too)
from threadpoolctl import ThreadpoolController

ENV = "SWARM_BLAS_THREADS"
_lock = threading.Lock()
_controller: ThreadpoolController | None = None


def threads() -> int:
    """The BLAS thread count for runs: ``SWARM_BLAS_THREADS`` or 1."""
    raw = os.environ.get(ENV, "").strip()
    if not raw:
        return 1
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"{ENV}={raw!r}: expected a positive whole number of threads")
    return n


def _ctl() -> ThreadpoolController:
    global _controller
    with _lock:
        if _controller is None:  # (once: listing the loaded libraries takes about a millisecond)
            _controller = ThreadpoolController()
        return _controller


def limited():
    """A context in which the BLAS libraries numpy and scipy loaded use :func:`threads` threads; the previous
    counts come back on exit."""
    return _ctl().limit(limits=threads(), user_api="blas")


def one_blas_thread(fn):
    """``fn`` run inside :func:`limited`."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with limited():
            return fn(*args, **kwargs)
    return wrapper
