"""The ``swarm`` command line: run scenarios, sweep them, record and inspect traces, check files.

A thin layer: :mod:`.parser` builds the parser (one sub-parser per subcommand, each naming the function that
runs it), the subcommands live by group (:mod:`.run`, :mod:`.lab`, :mod:`.processes`, :mod:`.check`) and call
the packages; :func:`main` turns their errors into exit statuses.
"""
from __future__ import annotations

import os
import signal
import sys

from swarm_scenario.validate import ScenarioError
from ..record.report import warn as _warn
from .common import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED
from .parser import build_parser

__all__ = [
    "EXIT_BAD_INPUT", "EXIT_DIVERGED", "EXIT_INTERRUPTED", "_warn", "build_parser", "die_with_parent", "main",
]


def die_with_parent() -> bool:
    """A process ``swarm run`` started (``SWARM_PARENT_PID`` in its environment) gets SIGTERM when the launcher dies,
    however it dies (``PR_SET_PDEATHSIG``, Linux): it then stops as on Ctrl-C instead of running on unobserved.
    Returns False if the launcher is gone already.  The variable is removed, so that this process's own children
    (``swarm sim --one-process-each``) are not tied to the launcher."""
    parent = os.environ.pop("SWARM_PARENT_PID", None)
    if parent is None:
        return True
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: no parent-death signal
        return True
    return str(os.getppid()) == parent  # (it may have died before the prctl: then no signal would come)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not die_with_parent():
        print("error: the swarm run that started this process is gone", file=sys.stderr)
        return EXIT_INTERRUPTED
    if args.command in ("sim", "link", "leader", "run"):
        # Several threads (sockets, Zenoh callbacks, the slot loop) hand work to each other every slot; a
        # thread woken by another waits for the GIL up to the switch interval (5 ms by default).
        sys.setswitchinterval(0.0002)
    if args.command in ("sweep", "compare", "trace"):
        # SIGTERM (a service manager, a batch system, kill) stops these as Ctrl-C does: the rows and the
        # partial marker are kept (the other commands install handlers of their own for both signals)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    from ..policies import BaselineDesignError, RiccatiDesignError

    from ..lab import blas

    try:
        blas.threads()
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with blas.limited():  # (groundstation/lab/blas.py: the same rows whatever the machine's thread settings)
            return args.func(args)
    except ScenarioError as exc:
        print(f"error: invalid input\n{exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (BaselineDesignError, RiccatiDesignError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OverflowError, FloatingPointError) as exc:  # (the schema's bounds should make this unreachable)
        print(f"error: a quantity derived from the scenario overflowed ({type(exc).__name__}: {exc}); a value is "
              "beyond what the math holds", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
