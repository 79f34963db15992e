"""Each bad file kind, as a user would hand it over: a named pipe, /dev/zero, /dev/urandom, a directory, a file too
large, a byte order mark, a name that is a path, a number the math cannot hold (docs/reliability.md, "Bad files").

Every command that reads the file answers ``file: key: reason`` with exit status 2 in a few seconds: no hang (a
pipe), no MemoryError (a device), no traceback.  The corpus (tests/test_corpus.py) holds the cases that are files.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from net_helpers import ROOT

DEVICES = ["/dev/zero", "/dev/urandom"]


def swarm(*args: str, timeout: float = 60.0, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """``swarm ARGS`` as a process; a hang past ``timeout`` fails the test (TimeoutExpired)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # (this tree's code, from any working directory)
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)


def main(*args: str) -> subprocess.CompletedProcess:
    """``swarm ARGS`` in this process (for what cannot hang), as a CompletedProcess."""
    import contextlib
    import io

    from groundstation.cli import main as cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli(list(args))
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def assert_refused(out: subprocess.CompletedProcess, path, reason: str) -> None:
    assert out.returncode == 2, out.stdout + out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    line = next((ln for ln in out.stderr.splitlines() if str(path) in ln), "")
    assert reason in line, out.stderr


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "scenario.toml"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("command", ["check", "run --in-process --no-plots", "run", "sim --duration 1", "leader",
                                     "link", "sweep", "trace record"])
def test_a_named_pipe_is_refused_at_once_by_every_command(fifo, command, tmp_path):
    """A named pipe made ``swarm check`` and ``swarm run`` hang (open() waits for a writer)."""
    words = command.split()
    n = 2 if words[0] == "trace" else 1
    args = [*words[:n], str(fifo), *words[n:]]
    if words[0] == "run":
        args += ["--out", str(tmp_path / "out")]
    if words[0] == "trace":
        args += [str(tmp_path / "t.npz")]
    t0 = time.monotonic()
    out = swarm(*args, timeout=30)
    assert time.monotonic() - t0 < 25
    assert_refused(out, fifo, "is a named pipe, not a regular file")


@pytest.mark.parametrize("device", DEVICES)
def test_a_device_given_as_a_scenario_is_not_read(device, tmp_path):
    """/dev/zero and /dev/urandom were read without limit (15.5 GB) and ended in a MemoryError traceback."""
    for args in (["check", device], ["run", device, "--in-process", "--out", str(tmp_path / "out")]):
        assert_refused(main(*args), device, "is a character device, not a regular file")


def test_a_file_too_large_for_a_scenario_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:  # sparse: 9 MB that take no room
        fh.truncate(9 << 20)
    assert_refused(main("check", str(big)), big, "more than the 8388608 bytes a TOML file may have")


def test_a_directory_is_refused_for_every_file_a_scenario_names(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    path = tmp_path / "s.toml"
    for table, key in (('[replay]\ntrace = "d"\n', "replay.trace"), ('[swarm]\nmatrices = "d"\n', "swarm.matrices"),
                       ('[signing]\nenabled = true\nkey_file = "d"\n', "signing.key_file"),
                       ('[zenoh]\ntls_root_ca = "d"\n', "zenoh.tls_root_ca")):
        path.write_text(table)
        out = main("check", str(path))
        assert_refused(out, path, key)
        assert "is a directory" in out.stderr, out.stderr


@pytest.mark.parametrize("key", ["replay.trace", "swarm.matrices", "signing.key_file", "zenoh.credentials_file"])
def test_a_named_pipe_named_by_a_scenario_is_refused(tmp_path, key):
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    section, name = key.split(".")
    extra = {"signing": "enabled = true\n", "zenoh": ""}.get(section, "")
    path = tmp_path / "s.toml"
    path.write_text(f'[{section}]\n{extra}{name} = "pipe"\n')
    out = swarm("check", str(path), timeout=30)
    assert_refused(out, path, key)
    assert "is a named pipe" in out.stderr, out.stderr


def test_a_byte_order_mark_is_not_an_invalid_statement(tmp_path):
    """Some Windows editors start UTF-8 files with EF BB BF; tomllib calls that an invalid statement."""
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf[run]\nslots = 5\nname = \"bom\"\n")
    out = main("check", str(path))
    assert out.returncode == 0 and "ok (scenario)" in out.stdout, out.stderr
    out = main("run", str(path), "--in-process", "--no-plots", "--quiet", "--out", str(tmp_path / "out"))
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["slots_completed"] == 5


@pytest.mark.parametrize("name", ["/tmp/evil", "../..", "a/b", ".", ".hidden", "x" * 65, "with space"])
def test_run_name_is_a_name_not_a_path(tmp_path, name):
    """``name = "/etc/evil"`` wrote a results folder under /etc and "../.." escaped results/; swarm check said ok."""
    work = tmp_path / "work"
    work.mkdir()
    path = work / "s.toml"
    path.write_text(f"[run]\nslots = 3\nname = {json.dumps(name)}\n")
    assert_refused(main("check", str(path)), path, "run.name: ")
    before = set(tmp_path.rglob("*"))
    for engine in ("--in-process", "--no-plots"):  # (both engines)
        assert_refused(main("run", str(path), engine, "--results-root", str(work / "results")), path,
                       "is not a name")
    assert set(tmp_path.rglob("*")) == before  # nothing written anywhere
    assert not Path("/tmp/evil").exists() or name != "/tmp/evil"


def test_an_overflowing_scale_is_a_config_error_for_check_run_and_report(tmp_path):
    """``swarm.a_scale = 1e200`` passed swarm check, then swarm run --in-process and swarm report crashed with an
    OverflowError traceback (theorem1_alpha squares ||A||)."""
    path = tmp_path / "s.toml"
    path.write_text("[run]\nslots = 5\n[swarm]\na_scale = 1e200\n")
    for args in (["check", str(path)], ["run", str(path), "--in-process", "--out", str(tmp_path / "out")],
                 ["run", str(path), "--out", str(tmp_path / "out2")]):
        assert_refused(swarm(*args), path, "swarm.a_scale: must be <= 1e+06, got 1e+200")
    # a folder written before the bound (its scenario.toml says 1e200): report tells, without a traceback
    folder = tmp_path / "old"
    folder.mkdir()
    (folder / "scenario.toml").write_text(path.read_text())
    (folder / "slots.csv").write_text("slot,error_cost,power_w,transmissions,lost,theorem3,lateness_ms,"
                                      "deadline_missed\n0,1,0,0,0,nan,nan,0\n")
    (folder / "delta.csv").write_text("slot,1,2,3,4\n")
    (folder / "power.csv").write_text("slot,1,2,3,4\n")
    out = swarm("report", str(folder))
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stdout + out.stderr
    assert "a_scale" in out.stdout, out.stdout


@pytest.mark.parametrize("what", ["summary.json", "status.json", "slots.csv"])
def test_report_on_a_folder_whose_files_are_not_files(tmp_path, what):
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "slots.csv").write_text("slot,error_cost\n")
    target = folder / what
    if target.exists():
        target.unlink()
    os.mkfifo(target)
    out = swarm("report", str(folder), timeout=30)
    assert out.returncode in (1, 2) and "Traceback" not in out.stderr, out.stdout + out.stderr
    assert "named pipe" in out.stdout + out.stderr


def test_a_set_value_is_named_as_the_option_and_a_replayed_trace_as_the_trace(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[run]\nslots = 20\n")
    out = main("run", str(path), "--in-process", "--set", "swarm.followers=0", "--out", str(tmp_path / "o"))
    assert_refused(out, "--set swarm.followers=0", "swarm.followers: must be >= 1")
    trace = tmp_path / "t.npz"
    assert main("trace", "record", str(path), str(trace)).returncode == 0
    out = main("run", str(path), "--in-process", "--replay", str(trace), "--slots", "40", "--out", str(tmp_path / "o"))
    assert_refused(out, trace, "run.slots: is 40 but trace")


def test_a_text_file_as_a_trace_or_matrices_gets_no_pickle_advice(tmp_path):
    text = tmp_path / "m.txt"
    text.write_text("a_self = 1\n")
    for key in ("swarm.matrices", "replay.trace"):
        section, name = key.split(".")
        path = tmp_path / "s.toml"
        path.write_text(f'[{section}]\n{name} = "m.txt"\n' + ("followers = 1\n" if section == "swarm" else ""))
        out = main("check", str(path))
        assert_refused(out, path, "not a zip archive")
        assert "pickle" not in out.stderr
