"""What every subcommand shares: exit statuses, the ``--set`` / shorthand overrides, the progress bar."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ..record.report import EXIT_DIVERGED

__all__ = ["EXIT_BAD_INPUT", "EXIT_DIVERGED", "EXIT_INTERRUPTED", "EXIT_RUNS_FAILED", "_overrides", "_progress_printer"]

EXIT_BAD_INPUT = 2
#: A sweep or comparison in which some run raised (the others finished); as ``swarm run``'s 3, failed.
EXIT_RUNS_FAILED = 3
EXIT_INTERRUPTED = 130


def _overrides(args) -> list[str]:
    out = list(getattr(args, "set", None) or [])
    for flag, key in (("policy", "leader.policy"), ("seed", "run.seed"), ("slots", "run.slots")):
        v = getattr(args, flag, None)
        if v is not None:
            out.append(f"{key}={json.dumps(v)}")
    replay = getattr(args, "replay", None)
    if replay is not None:
        out.append(f"replay.trace={json.dumps(str(Path(replay).resolve()))}")
    return out


def _progress_printer(total: int):
    def show(done: int) -> None:
        width = 30
        k = int(width * done / total)
        sys.stderr.write(f"\r[{'#' * k}{'.' * (width - k)}] {done}/{total} slots")
        sys.stderr.flush()

    return show
