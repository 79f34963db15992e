"""Sweeps that resume and keep failures apart (issue 14, items 3 and 4): which rows belong to which point, the
folder's fingerprint, runs that raise, the progress bar, and a driver killed with SIGKILL then started again."""
from __future__ import annotations

import json
import os
import signal
import time

import pytest

from conftest import scenario
from groundstation.cli import main
from groundstation.lab import resume
from groundstation.lab.runs import execute
from groundstation.lab.sweep import (Point, build_points, read_rows, read_text_rows, rows_csv, run_group,
                                      sort_rows)
from net_helpers import Proc, pid_alive, swarm
import sweep_helpers as helpers
from sweep_helpers import without_wall_time, write_sweep

def csv_without_wall_time(path) -> list[str]:
    lines = path.read_text().splitlines()
    i = lines[0].split(",").index("wall_time_s")
    return [",".join(c for j, c in enumerate(line.split(",")) if j != i) for line in lines]


# -- the pure parts ------------------------------------------------------------------------------------------
def test_rows_match_their_points_by_key_as_text_or_parsed(tmp_path):
    _, points = build_points(write_sweep(tmp_path))
    rows = [{"value": "2.0", "policy": "semantic", "seed": "3", "status": "completed"},  # text, as in the file
            {"value": 3.0, "policy": "triggered_lqr", "seed": 4.0},  # parsed
            {"value": 2.0, "policy": "semantic", "seed": 3},  # the same point again: the first is kept
            {"value": 5.0, "policy": "semantic", "seed": 3},  # no such point
            {"value": "x", "policy": "semantic", "seed": 3}]  # not a number
    kept, missing = resume.split(points, rows)
    assert kept == rows[:2]
    assert len(missing) == 6 and {(p.value, p.policy, p.seed) for p in missing}.isdisjoint(
        {(2.0, "semantic", 3), (3.0, "triggered_lqr", 4)})
    assert [p for p in points if p in missing] == missing  # in the sweep's order


def test_a_tag_written_with_trailing_zeros_is_the_same_key_read_back():
    p = Point(2.0, "semantic", 3, scenario(), (("budget_dbw", "3.100000"),))
    names = resume.key_names([p])
    assert names == ("budget_dbw", "value", "policy", "seed")
    assert resume.row_key({"budget_dbw": 3.1, "value": 2.0, "policy": "semantic", "seed": 3.0}, names) == \
        resume.point_key(p, names)
    assert resume.row_key({"budget_dbw": "3.2", "value": 2, "policy": "semantic", "seed": 3}, names) != \
        resume.point_key(p, names)


def test_the_fingerprint_is_the_points_not_the_file_text(tmp_path):
    fp = resume.fingerprint(build_points(write_sweep(tmp_path))[1])
    commented = write_sweep(tmp_path, name="c.toml")
    commented.write_text("# a comment\n" + commented.read_text())
    assert resume.fingerprint(build_points(commented)[1]) == fp
    assert resume.fingerprint(list(reversed(build_points(commented)[1]))) == fp  # no particular order
    p = write_sweep(tmp_path)
    assert resume.fingerprint(build_points(p, ["run.slots=101"])[1]) != fp
    assert resume.fingerprint(build_points(p, seeds=3)[1]) != fp
    assert resume.fingerprint(build_points(p, ["sweep.values=[2]"])[1]) != fp
    assert resume.fingerprint(build_points(p, ["channel.noise_var=0.02"])[1]) != fp


def test_a_folder_of_another_sweep_or_of_unknown_origin_is_refused():
    resume.check_resumable("f", None, False, "sha256:a")  # nothing there: fine
    resume.check_resumable("f", {"fingerprint": "sha256:a"}, True, "sha256:a")
    with pytest.raises(resume.FolderInUse, match="another sweep.*--fresh"):
        resume.check_resumable("f", {"fingerprint": "sha256:b"}, True, "sha256:a")
    with pytest.raises(resume.FolderInUse, match="without a fingerprint.*--fresh"):
        resume.check_resumable("f", {"complete": True}, True, "sha256:a")
    with pytest.raises(resume.FolderInUse, match="without a fingerprint"):
        resume.check_resumable("f", None, True, "sha256:a")


def test_rows_sort_the_same_as_text_and_parsed(small_sweep):
    path = small_sweep / "sweep.csv"
    text, parsed = read_text_rows(path), read_rows(path)
    assert rows_csv(list(reversed(text))).encode() == path.read_bytes()  # the file's own text, cell for cell
    assert sort_rows(list(reversed(parsed))) == parsed


# -- resuming ------------------------------------------------------------------------------------------------
def test_a_sweep_started_again_runs_only_what_is_missing_and_ends_with_the_same_rows(tmp_path, small_sweep, capsys):
    path = write_sweep(tmp_path)
    _, points = build_points(path)
    out_dir = tmp_path / "out"
    done = []

    def ctrl_c_after_one(group):  # Ctrl-C as the second group (batch) starts
        if done:
            raise KeyboardInterrupt
        done.append(group)
        return run_group(group)

    first = execute(points, out_dir, 1, progress=False, work=ctrl_c_after_one)
    assert len(done) == 1 and len(done[0]) == 4  # (a batch: one value's two policies x two seeds)
    assert first.interrupted and len(first.rows) == 4
    assert json.loads((out_dir / "status.json").read_text())["state"] == "interrupted"
    before = {(r["value"], r["policy"], r["seed"]): r["wall_time_s"] for r in read_rows(out_dir / "sweep.csv")}
    assert main(["sweep", str(path), "--out", str(out_dir), "--jobs", "1"]) == 0
    err = capsys.readouterr().err
    assert "4/8" in err and "8/8" in err  # the bar starts at the runs already done
    st = json.loads((out_dir / "status.json").read_text())
    assert st["state"] == "complete" and st["runs_resumed"] == 4 and st["runs_done"] == 8
    after = read_rows(out_dir / "sweep.csv")
    assert without_wall_time(after) == without_wall_time(read_rows(small_sweep / "sweep.csv"))
    assert csv_without_wall_time(out_dir / "sweep.csv") == csv_without_wall_time(small_sweep / "sweep.csv")
    for r in after:  # the four kept rows were not run again
        k = (r["value"], r["policy"], r["seed"])
        if k in before:
            assert r["wall_time_s"] == before[k]
    # once more: nothing to run, the same rows
    stamp = (out_dir / "sweep.csv").read_text()
    again = execute(points, out_dir, 1, progress=False, work=ctrl_c_after_one)
    assert again.complete and again.resumed == 8 and (out_dir / "sweep.csv").read_text() == stamp
    assert "8 of 8 runs done, 0 to run" in capsys.readouterr().out


def test_another_sweep_into_the_same_folder_is_refused_unless_fresh(tmp_path, capsys):
    path = write_sweep(tmp_path)
    out_dir = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out_dir), "--quiet", "--jobs", "1", "--set", "sweep.values=[2]"]) == 0
    rows = (out_dir / "sweep.csv").read_text()
    assert main(["sweep", str(path), "--out", str(out_dir), "--quiet", "--jobs", "1", "--slots", "50",
                 "--set", "sweep.values=[2]"]) == 2
    assert "another sweep" in capsys.readouterr().err and (out_dir / "sweep.csv").read_text() == rows
    assert main(["sweep", str(path), "--out", str(out_dir), "--quiet", "--jobs", "1", "--slots", "50",
                 "--set", "sweep.values=[2]", "--fresh"]) == 0
    assert all(r["slots_completed"] == 50 for r in read_rows(out_dir / "sweep.csv"))


def test_a_folder_another_sweep_is_writing_is_refused(tmp_path):
    from groundstation.lab.runs import locked

    _, points = build_points(write_sweep(tmp_path))
    (tmp_path / "out").mkdir()
    with locked(tmp_path / "out"):
        with pytest.raises(resume.FolderInUse, match="another sweep is writing"):
            execute(points, tmp_path / "out", 1, progress=False)
    assert not (tmp_path / "out" / "sweep.csv").exists()


# -- runs that raise -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("work,jobs", [(helpers.fail_bad_seed, 1), (helpers.crash_bad_seed_group, 2)])
def test_a_run_that_raises_is_reported_with_its_point_and_the_rest_finish(tmp_path, small_sweep, capsys, work, jobs):
    _, points = build_points(write_sweep(tmp_path))
    out_dir = tmp_path / "out"
    out = execute(points, out_dir, jobs, progress=True, work=work)
    assert not out.complete and not out.interrupted
    # a run that raises fails alone; a group that raises as a whole fails its points (here each group, one value's
    # batch, holds a run of seed 4: all eight)
    crash = work is helpers.crash_bad_seed_group
    seeds = (3, 4) if crash else (4,)
    failed = sorted((v, p, s) for v in (2.0, 3.0) for p in ("semantic", "triggered_lqr") for s in seeds)
    assert sorted((f.point["value"], f.point["policy"], f.point["seed"]) for f in out.failed) == failed
    kind = "MemoryError" if crash else "RuntimeError: injected failure at seed 4"
    assert all(f.error.startswith(kind) for f in out.failed)
    err = capsys.readouterr().err
    assert "run failed: value 2, policy semantic, seed 4: " + kind in err and f"{len(failed)} failed" in err
    st = json.loads((out_dir / "status.json").read_text())
    assert st["state"] == "failed" and st["complete"] is False and st["runs_failed"] == len(failed)
    assert st["runs_done"] == 8 - len(failed)
    assert sorted((f["value"], f["policy"], f["seed"]) for f in st["failed"]) == failed
    assert all(kind.split(":")[0] in f["traceback"] for f in st["failed"])
    assert len(read_rows(out_dir / "sweep.csv")) == 8 - len(failed)
    # started again (the bug fixed): only the failed runs are made, and the rows are an uninterrupted run's
    again = execute(points, out_dir, 1, progress=False)
    assert again.complete and again.resumed == 8 - len(failed)
    assert without_wall_time(again.rows) == without_wall_time(read_rows(small_sweep / "sweep.csv"))


def test_a_pool_process_killed_mid_sweep_has_its_groups_run_again_in_a_new_pool(tmp_path, small_sweep, monkeypatch,
                                                                              capsys):
    """SIGKILL of a --jobs worker (the first group to start kills its process): the pool breaks, the groups it had
    not finished run again in a new pool, and the sweep ends complete with an uninterrupted run's rows."""
    monkeypatch.setenv("SWEEP_DIE_ONCE", str(tmp_path / "died"))
    _, points = build_points(write_sweep(tmp_path))
    out = execute(points, tmp_path / "out", 2, progress=False, work=helpers.die_once)
    assert (tmp_path / "died").exists()  # (a process did die)
    assert out.complete and not out.failed
    assert without_wall_time(out.rows) == without_wall_time(read_rows(small_sweep / "sweep.csv"))
    assert "a worker process died" in capsys.readouterr().err


def test_a_group_that_kills_its_process_every_time_fails_after_the_restarts(tmp_path):
    """Every group holds a run of seed 4, whose process dies each time: after POOL_RESTARTS new pools the runs are
    failures naming the lost process, and the sweep ends (exit 3 from the command)."""
    _, points = build_points(write_sweep(tmp_path))
    out = execute(points, tmp_path / "out", 2, progress=False, work=helpers.die_on_bad_seed)
    assert not out.complete and not out.interrupted and len(out.failed) == 8
    assert all(f.error.startswith("BrokenProcessPool") for f in out.failed)
    st = json.loads((tmp_path / "out" / "status.json").read_text())
    assert st["state"] == "failed" and st["runs_failed"] == 8


def test_swarm_sweep_with_a_failed_run_exits_3_and_names_it(tmp_path, monkeypatch, capsys):
    import groundstation.lab.sweep as sweep_mod

    real = sweep_mod.run_point

    def flaky(point):
        if point.seed == 4 and point.policy == "semantic" and point.value == 3.0:
            raise ValueError("a policy bug")
        return real(point)

    def batch_that_fails(points):  # the batched engine raising for a batch that holds the run (as a bug in it would):
        if any(p.seed == 4 and p.policy == "semantic" and p.value == 3.0 for p in points):  # the batch's points are
            raise ValueError("a policy bug")  # then run one by one, and only that run's error is reported
        return real_batched(points)

    real_batched = sweep_mod.run_batched
    monkeypatch.setattr(sweep_mod, "run_point", flaky)
    monkeypatch.setattr(sweep_mod, "run_batched", batch_that_fails)
    path = write_sweep(tmp_path)
    out_dir = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out_dir), "--jobs", "1", "--quiet"]) == 3
    cap = capsys.readouterr()
    assert "error: run failed: value 3, policy semantic, seed 4: ValueError: a policy bug" in cap.err
    assert "1 run(s) failed" in cap.err
    report = (out_dir / "report.md").read_text()
    assert report.startswith("**FAILED: 1 run(s) raised") and "value 3, policy semantic, seed 4" in report
    assert "PARTIAL" not in report
    # swarm report rebuilds the same head from status.json
    (out_dir / "report.md").unlink()
    assert main(["report", str(path), str(out_dir)]) == 0
    assert (out_dir / "report.md").read_text() == report


# -- kill -9 of the driver -----------------------------------------------------------------------------------
def test_a_driver_killed_with_sigkill_mid_sweep_resumes_to_an_uninterrupted_runs_rows(tmp_path, small_sweep):
    path = write_sweep(tmp_path)
    out_dir = tmp_path / "out"
    args = ["sweep", str(path), "--out", str(out_dir), "--jobs", "1", "--quiet"]
    p = Proc(swarm(*args), tmp_path / "driver.log")
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            csv_path = out_dir / "sweep.csv"
            if csv_path.exists() and csv_path.read_bytes().count(b"\n") - 1 >= 2:
                break
            assert p.alive(), p.output()
            time.sleep(0.01)
        os.kill(p.pid, signal.SIGKILL)
        assert p.p.wait(timeout=30) == -signal.SIGKILL
    finally:
        with_group_gone(p)
    on_disk = read_rows(out_dir / "sweep.csv")  # readable, whole rows only
    assert 2 <= len(on_disk) <= 8 and json.loads((out_dir / "status.json").read_text())["state"] in (
        "running", "complete")
    assert main(args) == 0
    assert without_wall_time(read_rows(out_dir / "sweep.csv")) == without_wall_time(read_rows(small_sweep / "sweep.csv"))
    assert not [q.name for q in out_dir.iterdir() if q.name.endswith(".tmp")]


def with_group_gone(p: Proc) -> None:
    """Stop what is left of the driver's process group (a pool's processes, were there any), by the group's PID."""
    def group_alive() -> bool:
        try:
            os.killpg(p.pid, 0)
        except ProcessLookupError:
            return False
        return any(pid_alive(int(d)) for d in os.listdir("/proc") if d.isdigit() and _pgid(int(d)) == p.pid)

    for sig in (signal.SIGTERM, signal.SIGKILL):
        if not group_alive():
            break
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            break
        deadline = time.monotonic() + 5
        while group_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
    p.stop()
    assert not group_alive(), "processes of the killed driver's group left running"


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except (ProcessLookupError, PermissionError):
        return None


def test_swarm_report_marks_a_sweep_killed_after_a_failure_partial_and_failed(tmp_path, small_sweep):
    import shutil

    folder = tmp_path / "out"
    shutil.copytree(small_sweep, folder)
    st = json.loads((folder / "status.json").read_text())
    st.update(state="running", complete=False, failed=[{"value": 2.0, "policy": "semantic", "seed": 4,
                                                        "error": "RuntimeError: x", "traceback": ""}])
    (folder / "status.json").write_text(json.dumps(st))
    assert main(["report", str(write_sweep(tmp_path)), str(folder)]) == 0
    report = (folder / "report.md").read_text()
    assert report.startswith("**FAILED: 1 run(s) raised") and "value 2, policy semantic, seed 4: `RuntimeError: x`" in \
        report and "**PARTIAL" in report
