"""Sweeps from Python: every point of a sweep (or trade-off) file run as ``swarm sweep`` runs them, the rows back
as a table (docs/api.md)."""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: ``rows`` (one dict per run, the columns of ``sweep.csv``), ``table`` (per policy and
    value: the mean over seeds of each column, as the report aggregates them), ``folder`` (where
    ``sweep.csv`` is, None if it was a temporary one), ``failed`` (runs that raised: label and error)."""

    rows: list[dict]
    table: dict
    folder: Path | None
    failed: list[tuple[str, str]]

    def to_dataframe(self):
        """``rows`` as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("SweepResult.to_dataframe needs pandas: pip install pandas") from None
        return pd.DataFrame(self.rows)


def sweep(path: str | os.PathLike, *overrides: str, seeds: int | None = None, slots: int | None = None,
          jobs: int = 1, out: str | os.PathLike | None = None) -> SweepResult:
    """Run every point of the sweep or trade-off file ``path`` (``--set``-style ``overrides``, ``seeds`` and
    ``slots`` as ``swarm sweep --seeds/--slots``), in ``jobs`` worker processes (1: here), and return its rows.

    ``out``: write the sweep's folder there (``sweep.csv``, resumable as ``swarm sweep --out`` is); without it the
    rows are computed in a temporary folder that is removed.  Bad input raises
    :class:`~swarm_scenario.validate.ScenarioError` before any run starts.
    """
    from groundstation.lab import tradeoff
    from groundstation.lab.runs import execute
    from groundstation.lab.sweep import ROW_FIELDS, aggregate, build_points
    from swarm_scenario.load import file_kind

    items = [str(o) for o in overrides] + ([f"run.slots={json.dumps(slots)}"] if slots is not None else [])
    kind = file_kind(path)
    if kind == "tradeoff":
        _, points = tradeoff.build_points(path, items, seeds=seeds)
        fields = tradeoff.FIELDS
    elif kind == "sweep":
        _, points = build_points(path, items, seeds=seeds)
        fields = ROW_FIELDS
    else:
        from swarm_scenario.validate import ScenarioError

        raise ScenarioError([(str(path), "sweep", "missing [sweep] section; run a scenario with swarm.run")])

    def go(folder: Path):
        outcome = execute(points, folder, jobs, progress=False, fields=fields, fresh=out is None)
        failed = [(f.label(), str(f.error)) for f in outcome.failed]
        return outcome.rows, failed

    if out is not None:
        rows, failed = go(Path(out))
        folder = Path(out)
    else:
        with tempfile.TemporaryDirectory(prefix="swarm-sweep-") as tmp:
            rows, failed = go(Path(tmp) / "sweep")
        folder = None
    return SweepResult(rows, aggregate(rows), folder, failed)
