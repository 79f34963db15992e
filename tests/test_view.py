"""``swarm view`` in a real browser (headless Chromium, Selenium): the page of a live distributed run (``swarm run
--view``) updates as the run goes, and the page of a results folder moves with its slider.  Screenshots land in
each test's folder.  Also the command's refusals of bad input, and its processes stopped by PID."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import browser

ROOT = Path(__file__).resolve().parent.parent
SWARM = [sys.executable, "-m", "groundstation.cli"]
QUICKSTART = str(ROOT / "configs" / "quickstart.toml")


@pytest.fixture(scope="module")
def chromium():
    why = browser.install()
    if why is not None:
        pytest.skip(f"no headless Chromium: {why}")
    drv = browser.driver()
    yield drv
    drv.quit()


def wait_for_url(proc: subprocess.Popen, what: str, timeout: float = 60.0) -> str:
    """The URL a ``view: URL`` line of ``proc``'s stdout names."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        seen.append(line)
        if line.startswith("view: "):
            return line.split()[1]
    raise AssertionError(f"{what} printed no view URL in {timeout:.0f} s: {''.join(seen)[-2000:]}")


def until(fn, timeout: float, what: str, every: float = 0.2):
    deadline = time.monotonic() + timeout
    while True:
        got = fn()
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} (after {timeout:.0f} s; last: {got!r})")
        time.sleep(every)


def status(drv) -> str:
    return browser.model_field(drv, "status", "return m.text") or ""


def slot_shown(drv) -> int:
    text = status(drv)
    if "class='slot'>" not in text:
        return -1
    return int(text.split("class='slot'>")[1].split("<")[0])


def followers_drawn(drv) -> int:
    """Followers on the formation plot with a finite position (as the browser holds the data)."""
    return browser.model_field(drv, "formation", "return Array.from(m.data.x).filter(Number.isFinite).length") or 0


def only_local_resources(drv, url: str) -> list[str]:
    names = drv.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
    return [n for n in names if not n.startswith(url.rstrip("/"))]


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def test_the_live_page_follows_a_distributed_run(chromium, tmp_path):
    m = 6
    out = tmp_path / "run"
    proc = subprocess.Popen([*SWARM, "run", QUICKSTART, "--view", "--out", str(out), "--quiet", "--no-plots",
                             "--slots", "100000", "--set", f"swarm.followers={m}"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = wait_for_url(proc, "swarm run --view")
        drv = chromium
        drv.get(url)
        first = until(lambda: max(slot_shown(drv), 0), 60, "the page shows no slot")
        assert followers_drawn(drv) == m
        assert "quickstart" in status(drv) and "semantic" in status(drv)
        until(lambda: f"vehicles: {m} OFFBOARD, armed" in status(drv), 10, "the vehicles' modes are not shown")
        canvases = browser.canvas_digest(drv)
        time.sleep(1.5)
        later = until(lambda: slot_shown(drv) > first and slot_shown(drv), 30, "the slot counter did not advance")
        assert later > first
        until(lambda: browser.canvas_digest(drv) != canvases, 10, "the plots were not redrawn")
        assert followers_drawn(drv) == m
        raster = browser.model_field(drv, "raster", "return m.data.image[0].length") or 0
        assert raster == m * 200  # the follower x slot raster: M rows of the window
        # the emulator's CSI error reaches the page, for every follower (the bars are redrawn every 4th frame)
        until(lambda: browser.model_field(
            drv, "followers", "return Array.from(m.data.csi_db).filter(v => v != 0).length") == m, 30,
            "the CSI error of every follower is not on the page")
        assert only_local_resources(drv, url) == []
        drv.save_screenshot(str(tmp_path / "live.png"))
        assert (tmp_path / "live.png").stat().st_size > 10_000
        os.kill(proc.pid, signal.SIGINT)  # Ctrl-C: the run stops cleanly, and its view with it
        proc.wait(timeout=120)
        assert proc.returncode == 130, proc.stdout.read()[-3000:]
    finally:
        stop(proc)
    import json

    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    assert (out / "positions.csv").exists()
    assert "view: http://127.0.0.1:" in (out / "logs" / "view.log").read_text()
    until(lambda: not _running(url), 10, "the view still answers after its run stopped")


def _running(url: str) -> bool:
    import urllib.request

    try:
        urllib.request.urlopen(url, timeout=2).close()
        return True
    except OSError:
        return False


def test_the_folder_page_moves_with_its_slider(chromium, tmp_path):
    m = 5
    folder = tmp_path / "quickstart"
    run = subprocess.run([*SWARM, "run", QUICKSTART, "--in-process", "--out", str(folder), "--quiet", "--no-plots",
                          "--slots", "400", "--set", f"swarm.followers={m}"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    proc = subprocess.Popen([*SWARM, "view", str(folder), "--port", "0"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        url = wait_for_url(proc, "swarm view FOLDER")
        drv = chromium
        drv.get(url)
        until(lambda: slot_shown(drv) == 400, 60, "the page does not show the run's 400 slots")
        assert "completed" in status(drv) and followers_drawn(drv) == m
        end = browser.model_field(drv, "formation", "return Array.from(m.data.y)")
        rows = (folder / "positions.csv").read_text().splitlines()
        last = [float(v) for v in rows[-1].split(",")[1:]]
        assert end == pytest.approx(last[0::2], rel=1e-6)  # north, as the folder has it
        canvases = browser.canvas_digest(drv)
        browser.model_field(drv, "slider", "m.value = 99; return true")
        until(lambda: slot_shown(drv) == 100, 20, "the slider did not move the page to slot 99")
        moved = browser.model_field(drv, "formation", "return Array.from(m.data.y)")
        row = [float(v) for v in rows[101].split(",")[1:]]  # (line 0: the header; row 100: after slot 99)
        assert moved == pytest.approx(row[0::2], rel=1e-6)
        until(lambda: browser.canvas_digest(drv) != canvases, 10, "the plots were not redrawn")
        assert only_local_resources(drv, url) == []
        drv.save_screenshot(str(tmp_path / "folder.png"))
        assert (tmp_path / "folder.png").stat().st_size > 10_000
    finally:
        stop(proc)
    assert proc.returncode == 0


@pytest.mark.parametrize("args, says", [
    (["view", "/nonexistent/run"], "/nonexistent/run: no such file or folder"),
    (["view", "{empty}"], "scenario.toml: missing: not a run's results folder"),
    (["view", QUICKSTART, "--port", "70000"], "--port: 70000 is not a port number"),
    (["run", QUICKSTART, "--in-process", "--view"], "--view: the live view follows a distributed run's fabric"),
])
def test_bad_input_is_refused_before_anything_starts(tmp_path, args, says):
    args = [a.replace("{empty}", str(tmp_path)) for a in args]
    got = subprocess.run([*SWARM, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert got.returncode == 2, got.stderr
    assert says.replace("{empty}", str(tmp_path)) in got.stderr


def test_a_port_in_use_is_named(tmp_path):
    import socket

    folder = tmp_path / "run"
    subprocess.run([*SWARM, "run", QUICKSTART, "--in-process", "--out", str(folder), "--quiet", "--no-plots",
                    "--slots", "20"], cwd=ROOT, check=True, capture_output=True, timeout=300)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        got = subprocess.run([*SWARM, "view", str(folder), "--port", str(port)], cwd=ROOT, capture_output=True,
                             text=True, timeout=120)
    assert got.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in got.stderr
