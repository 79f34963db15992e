"""Running a sweep's points: here, in worker processes or on a Dask cluster; resumable, failures kept apart.

:func:`execute` is what ``swarm sweep``, the trade-off sweeps and ``swarm compare``'s stages call.  It

1. reads what the folder holds (:mod:`.resume`): rows of the same sweep (same fingerprint) are kept and
   their points skipped, a folder of another sweep is refused (unless ``fresh``); one process at a time
   writes a folder (a lock on it, released by the kernel however the process ends);
2. cuts the missing points into groups (:func:`.sweep.plan_groups`) and has each computed by
   :func:`.sweep.run_group` in this process (``jobs`` <= 1), a pool of ``jobs`` processes (started again for
   the unfinished groups if it loses a process), or the Dask scheduler at ``cluster`` (:mod:`.cluster`), which
   it reaches before anything is written;
3. lands results as they come: a row goes into ``sweep.csv`` (rewritten whole by rename: a kill at any
   moment leaves the old file or the new one), a run that raised is an error beside its point (on stderr,
   in ``status.json``, in the outcome) and the others go on; ``status.json`` says how far it is;
4. on Ctrl-C / SIGTERM keeps the rows that finished.

The progress bar counts runs (points), whatever a group holds: rows kept from the folder are done from the start.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Iterator

from swarm_scenario.files import atomic_write

from . import resume
from .sweep import (ROW_FIELDS, Point, RunError, cell, parse_row, plan_groups, read_text_rows, rows_csv, run_group,
                    sort_rows)

Result = list[tuple[Point, "dict | RunError"]]


@dataclass(frozen=True)
class Cluster:
    """Where a Dask scheduler listens (``tcp://host:port``), and how long to wait for it and for a worker [s]."""
    address: str
    timeout_s: float = 10.0


@dataclass
class Failure:
    """A run that raised: its point's columns (tags, value, policy, seed) and the error."""
    point: dict
    error: str
    where: str = ""

    def label(self) -> str:
        return ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in self.point.items())


@dataclass
class Outcome:
    rows: list[dict]  # every row of the folder's sweep.csv, parsed, in its order
    failed: list[Failure] = field(default_factory=list)
    interrupted: bool = False
    resumed: int = 0  # rows that were in the folder already

    @property
    def complete(self) -> bool:
        return not self.interrupted and not self.failed


def failed_note(failed: list[Failure]) -> str:
    """The head of a report whose sweep had runs that raised: which, and what they raised (empty if none)."""
    if not failed:
        return ""
    lines = [f"**FAILED: {len(failed)} run(s) raised; they are not in the tables (the same command runs them "
             "again):**", ""]
    lines += [f"- {f.label()}: `{f.error}`" for f in failed]
    return "\n".join(lines) + "\n\n"


def point_columns(p: Point) -> dict:
    return {**dict(p.tags), "value": p.value, "policy": p.policy, "seed": p.seed}


def failed_group(group: list[Point], exc: BaseException) -> Result:
    """Every point of a group whose computation raised as a whole (a worker lost, a broken pool)."""
    err = RunError.of(exc)
    return [(p, err) for p in group]


def _guarded(work: Callable[[list[Point]], Result], group: list[Point]) -> Result:
    try:
        return work(group)
    except Exception as exc:
        return failed_group(group, exc)


#: How many times a pool that lost a process (SIGKILL, out of memory, a crash) is started again for the groups it
#: had not finished; after that, they are failed runs (the same command runs them again).
POOL_RESTARTS = 2


def local_results(groups: list[list[Point]], jobs: int, work: Callable) -> Iterator[Result]:
    """Each group's results as it lands, computed here (``jobs`` <= 1) or in ``jobs`` spawned processes.  A pool
    that loses a process breaks as a whole: the groups it had not finished are run again in a new one."""
    if jobs <= 1:
        for g in groups:
            yield _guarded(work, g)
        return
    todo, restarts = list(groups), 0
    while todo:
        again = []
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(work, g): g for g in todo}
            try:
                for fut in as_completed(futures):
                    try:
                        out = fut.result()
                    except BrokenProcessPool as exc:
                        if restarts < POOL_RESTARTS:
                            again.append(futures[fut])
                            continue
                        out = failed_group(futures[fut], exc)
                    except Exception as exc:  # (KeyboardInterrupt of a run cut short passes)
                        out = failed_group(futures[fut], exc)
                    yield out
            finally:
                for f in futures:
                    f.cancel()
        if again:
            restarts += 1
            print(f"warning: a worker process died; its pool's {len(again)} unfinished group(s) run again in a new "
                  f"pool (restart {restarts} of {POOL_RESTARTS})", file=sys.stderr)
        todo = again


@contextlib.contextmanager
def locked(folder: Path):
    """Hold an exclusive lock on the folder (flock on its directory), or refuse: another process writes it."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise resume.FolderInUse([(str(folder), "--out", "another sweep is writing this folder now")]) from None
        yield
    finally:
        os.close(fd)


def _read_status(folder: Path) -> dict | None:
    try:
        st = json.loads((folder / "status.json").read_text())
    except (OSError, ValueError):
        return None
    return st if isinstance(st, dict) else None


def _stale_temporaries(folder: Path) -> None:
    """Temporary files of rewrites cut short by a kill (``.sweep.csv.*.tmp``, ``.status.json.*.tmp``)."""
    for name in ("sweep.csv", "status.json"):
        for p in folder.glob(f".{name}.*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()


def execute(points: list[Point], folder: Path, jobs: int, progress: bool = True, fields: list[str] = ROW_FIELDS, *,
            cluster: Cluster | None = None, fresh: bool = False, work: Callable | None = None) -> Outcome:
    """Run the points that the folder does not hold yet (module docstring); returns every row and what failed.

    ``work`` computes a group (default :func:`.sweep.run_group`; a function of a module the workers can import).
    """
    work = work or run_group
    folder.mkdir(parents=True, exist_ok=True)
    fp = resume.fingerprint(points)
    with locked(folder):
        text_rows: list[dict] = []
        if not fresh:
            has_rows = (folder / "sweep.csv").exists()
            resume.check_resumable(str(folder), _read_status(folder), has_rows, fp)
            if has_rows:
                text_rows, _ = resume.split(points, read_text_rows(folder / "sweep.csv"))
        kept, missing = resume.split(points, text_rows)
        client = None
        if cluster is not None and missing:
            from . import cluster as cluster_mod

            client = cluster_mod.connect(cluster.address, cluster.timeout_s)  # before anything is written
        try:
            where = (f"on the Dask cluster at {cluster.address}" if client is not None else
                     f"{jobs} jobs" if jobs > 1 else "in this process")
            return _run(points, folder, fields, fp, kept, missing, jobs, progress, client, work, where)
        finally:
            if client is not None:
                with contextlib.suppress(Exception):
                    client.close()


def _run(points, folder, fields, fp, kept, missing, jobs, progress, client, work, where) -> Outcome:
    from tqdm import tqdm

    _stale_temporaries(folder)
    rows = [{k: r.get(k, "") or "" for k in fields} for r in kept]
    out = Outcome(rows=[], resumed=len(rows))
    if kept:
        print(f"resuming {folder}: {len(kept)} of {len(points)} runs done, {len(missing)} to run ({where})")

    def write_status(state: str) -> None:
        atomic_write(folder / "status.json", json.dumps({
            "state": state, "complete": state == "complete", "runs_planned": len(points), "runs_done": len(rows),
            "runs_failed": len(out.failed), "runs_resumed": out.resumed,
            "failed": [{**f.point, "error": f.error, "traceback": f.where} for f in out.failed],
            "fingerprint": fp, "pid": os.getpid(), "host": socket.gethostname(), "where": where,
        }, indent=2, default=str) + "\n", fsync=False)

    atomic_write(folder / "sweep.csv", rows_csv(rows, fields))
    write_status("running")
    bar = tqdm(total=len(points), initial=len(rows), desc="sweep", unit="run", disable=not progress,
               dynamic_ncols=True)

    def land(result: Result) -> None:
        for p, got in result:
            if isinstance(got, RunError):
                f = Failure(point_columns(p), str(got), got.where)
                out.failed.append(f)
                bar.write(f"run failed: {f.label()}: {f.error}", file=sys.stderr)
            else:
                rows.append({k: cell(got.get(k)) for k in fields})
            bar.update(1)
        last = result[-1][0] if result else None
        bar.set_postfix_str((f"{len(out.failed)} failed, " if out.failed else "")
                            + (f"last {dict(last.tags).get('series', last.policy)} @ {last.value:g}" if last else ""))
        atomic_write(folder / "sweep.csv", rows_csv(rows, fields))
        write_status("running")

    groups = plan_groups(missing)
    try:
        if client is not None:
            from . import cluster as cluster_mod

            stream = cluster_mod.results(client, groups, work, failed_group)
        else:
            stream = local_results(groups, jobs, work)
        try:
            for result in stream:
                land(result)
        finally:
            stream.close()
    except KeyboardInterrupt:
        out.interrupted = True
    finally:
        bar.close()
    atomic_write(folder / "sweep.csv", rows_csv(rows, fields))
    write_status("interrupted" if out.interrupted else "failed" if out.failed else "complete")
    out.rows = [parse_row(r) for r in sort_rows(rows, fields)]
    return out
