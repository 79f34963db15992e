"""What a sweep's folder already holds, for a sweep started again with the same command (pure functions).

A row belongs to a point by its key: the point's tags (a trade-off's ``series`` and ``parameter``, a
comparison rerun's ``budget_dbw``), its ``value``, ``policy`` and ``seed``; text columns compare as text,
the others as numbers (so ``3.100000`` in a tag and ``3.1`` read back are one key).  A folder belongs to a
sweep by its fingerprint (:func:`fingerprint`), stored in ``status.json``: a hash of every point's key and
scenario as built (from the file, the ``--set`` overrides and ``--seeds``), so a changed value, override or
seed count is another sweep, and a reworded comment is not.  A file a scenario names (a model, a trace) is
hashed by its path, not its content.
"""
from __future__ import annotations

import hashlib
import json

from swarm_scenario.load import to_table
from swarm_scenario.validate import ScenarioError

from .sweep import TEXT_FIELDS, Point

#: A point's own columns, after its tags.
POINT_COLUMNS = ("value", "policy", "seed")


class FolderInUse(ScenarioError):
    """The output folder holds another sweep's rows (or rows of unknown origin), or another process writes it."""


def _canon(name: str, v):
    if name in TEXT_FIELDS:
        return "" if v is None else str(v)
    return None if v in (None, "") else float(v)


def key_names(points: list[Point]) -> tuple[str, ...]:
    """The columns that name a point of this list: every tag name, then value, policy, seed."""
    tags = dict.fromkeys(name for p in points for name, _ in p.tags)
    return (*tags, *POINT_COLUMNS)


def point_key(point: Point, names: tuple[str, ...]) -> tuple:
    cols = {**dict(point.tags), "value": point.value, "policy": point.policy, "seed": point.seed}
    return tuple(_canon(n, cols.get(n)) for n in names)


def row_key(row: dict, names: tuple[str, ...]) -> tuple:
    """The key of a row, parsed or as the file's text."""
    return tuple(_canon(n, row.get(n)) for n in names)


def fingerprint(points: list[Point]) -> str:
    """A hash of every point's key and scenario, in no particular order: what makes two sweeps the same."""
    names = key_names(points)
    items = sorted(json.dumps([point_key(p, names), to_table(p.scenario)], sort_keys=True, default=str)
                   for p in points)
    h = hashlib.sha256()
    for it in items:
        h.update(it.encode())
        h.update(b"\n")
    return "sha256:" + h.hexdigest()


def split(points: list[Point], rows: list[dict]) -> tuple[list[dict], list[Point]]:
    """The rows that belong to a point (one per point, the first), and the points without a row, in order.

    Rows that name no point of the list are left out (they cannot come from a folder of the same fingerprint).
    """
    names = key_names(points)
    wanted = {point_key(p, names) for p in points}
    kept: dict[tuple, dict] = {}
    for r in rows:
        try:
            k = row_key(r, names)
        except (TypeError, ValueError):  # a cell that is not a number: not a row of this sweep
            continue
        if k in wanted and k not in kept:
            kept[k] = r
    return list(kept.values()), [p for p in points if point_key(p, names) not in kept]


def check_resumable(folder: str, status: dict | None, has_rows: bool, fp: str) -> None:
    """Raise :class:`FolderInUse` unless the folder's rows (if any) were written by the sweep ``fp``."""
    if not has_rows:
        return
    theirs = (status or {}).get("fingerprint")
    if theirs is None:
        why = ("holds a sweep.csv without a fingerprint in status.json (written before sweeps could resume, or "
               "by hand): cannot tell which sweep its rows are from")
    elif theirs != fp:
        why = ("holds the rows of another sweep (another file, --set override, --slots or --seeds; "
               f"fingerprint {theirs[:19]}..., this sweep's {fp[:19]}...)")
    else:
        return
    raise FolderInUse([(folder, "--out", why + "; pass --fresh to start over in it (its rows are replaced), or "
                                            "choose another --out")])
