"""Real PX4 SITL for tests: instances from a machine-wide pool, started and stopped by PID, and their ULogs.

PX4 SITL's ports and its unix socket (``/tmp/px4-sock-<k>``) are fixed by the instance number k (see
``../shared/px4-sitl/README.md``), so two test runs on one machine must not use the same k.  Instances are
taken from a pool 0..9 (the numbers whose API link has a remote port of its own, 14540 + k) under one
``fcntl`` lock file each in the system temp folder: a lock is held for as long as the instances run, and
is released by the kernel if the test process dies.  A k whose ports cannot be bound right now (another
program has them) is skipped.

Where PX4 SITL is not built here, every test that asks for it is skipped, naming the folder looked in;
``PX4_SITL_DIR`` points elsewhere (docs/px4.md, "Tests against real PX4 SITL", says how to build one).
"""
from __future__ import annotations

import fcntl
import math
import os
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PX4_SITL_DIR = Path(os.environ.get("PX4_SITL_DIR", ROOT.parent / "shared" / "px4-sitl"))
POOL = range(10)
#: UDP ports instance k binds (API, GCS, payload, gimbal, SIH display) and the API link's remote port
BINDS = (14580, 18570, 14280, 13030, 19450)
API_REMOTE = 14540
#: PX4's SIH default home (start.sh's defaults)
SIH_HOME = (47.397742, 8.545594, 489.4)


def available() -> str | None:
    """None if PX4 SITL can be started here, else why not."""
    if not (PX4_SITL_DIR / "start.sh").is_file() or not (PX4_SITL_DIR / "bin" / "px4").is_file():
        return f"PX4 SITL not found in {PX4_SITL_DIR} (set PX4_SITL_DIR; docs/px4.md says how to build it)"
    return None


def require() -> None:
    why = available()
    if why:
        pytest.skip(why)


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _instance_free(k: int) -> bool:
    return all(_udp_free(base + k) for base in (*BINDS, API_REMOTE))


class _Locks:
    """Locks on instance numbers of the pool, one file each (held open: released when closed or on death)."""

    def __init__(self):
        self.held: dict[int, object] = {}

    def take(self, n: int, timeout: float) -> list[int]:
        """n consecutive instance numbers (start.sh numbers them FIRST..FIRST+n-1), waiting up to ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            for first in range(POOL.start, POOL.stop - n + 1):
                got = []
                for k in range(first, first + n):
                    fh = open(Path(tempfile.gettempdir()) / f"semantic-swarm-px4-{k}.lock", "w")
                    try:
                        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except OSError:
                        fh.close()
                        break
                    if not _instance_free(k) or Path(tempfile.gettempdir(), f"px4-sock-{k}").exists() \
                            and _socket_in_use(k):
                        fh.close()
                        break
                    got.append((k, fh))
                if len(got) == n:
                    self.held.update(got)
                    return [k for k, _ in got]
                for _, fh in got:
                    fh.close()
            if time.monotonic() > deadline:
                raise RuntimeError(f"no {n} consecutive free PX4 SITL instance numbers in {POOL} "
                                   f"after {timeout:g} s (other test runs hold them)")
            time.sleep(1.0)

    def release(self) -> None:
        for fh in self.held.values():
            fh.close()
        self.held.clear()


def _socket_in_use(k: int) -> bool:
    """Whether a process listens on PX4's unix socket of instance k (a stale file of a dead one is harmless)."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.connect(str(Path(tempfile.gettempdir()) / f"px4-sock-{k}"))
        return True
    except OSError:
        return False
    finally:
        s.close()


@dataclass
class Px4Swarm:
    """N running PX4 SITL instances (SIH quadrotors), vehicle m = system id k + 1 of instance k."""

    root: Path
    instances: list[int]
    home: tuple[float, float, float]
    spacing_e: float
    spacing_n: float
    params: dict[str, object] = field(default_factory=dict)
    pids: list[int] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.instances)

    @property
    def sysids(self) -> list[int]:
        return [k + 1 for k in self.instances]

    def api_port(self, j: int) -> int:
        """Where instance j (0-based in this swarm) sends its API link: the leader listens here."""
        return API_REMOTE + self.instances[j]

    def api_local_port(self, j: int) -> int:
        """Where instance j listens on its API link."""
        return 14580 + self.instances[j]

    def connect_urls(self) -> list[str]:
        return [f"udpin://127.0.0.1:{self.api_port(j)}" for j in range(self.n)]

    def dir(self, j: int) -> Path:
        return self.root / f"i{self.instances[j]}"

    def console(self, j: int) -> str:
        try:
            return (self.dir(j) / "console.log").read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def ulogs(self, j: int) -> list[Path]:
        return sorted((self.dir(j) / "log").glob("*/*.ulg"))

    def alive(self) -> list[bool]:
        return [_pid_alive(p) for p in self.pids]

    def stop(self) -> None:
        subprocess.run([str(PX4_SITL_DIR / "stop.sh"), str(self.root)], timeout=60, check=False,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def start(n: int, root: Path, home: tuple[float, float, float] = SIH_HOME, spacing_e: float = 3.0,
          spacing_n: float = 0.0, params: dict | None = None, timeout: float = 600.0) -> tuple[Px4Swarm, _Locks]:
    """Start n instances under ``root`` (their folders, ULogs and console logs stay there)."""
    require()
    locks = _Locks()
    ks = locks.take(n, timeout)
    env = {**os.environ, "HOME_LAT": repr(home[0]), "HOME_LON": repr(home[1]), "HOME_ALT": repr(home[2]),
           "SPACING_E": repr(spacing_e), "SPACING_N": repr(spacing_n)}
    for name, value in (params or {}).items():
        env[f"PX4_PARAM_{name}"] = str(value)
    root.mkdir(parents=True, exist_ok=True)
    swarm = Px4Swarm(root, ks, home, spacing_e, spacing_n, dict(params or {}))
    try:
        proc = subprocess.run([str(PX4_SITL_DIR / "start.sh"), str(n), str(root), str(ks[0])], env=env,
                              capture_output=True, text=True, timeout=120)
        pids = {}
        for line in (root / "pids").read_text().split("\n") if (root / "pids").exists() else []:
            if line.strip():
                k, pid = line.split()
                pids[int(k)] = int(pid)
        swarm.pids = [pids[k] for k in ks if k in pids]
        if proc.returncode != 0:
            raise RuntimeError(f"PX4 SITL start.sh failed ({proc.returncode}): {proc.stdout}{proc.stderr}\n"
                               + "\n".join(swarm.console(j)[-2000:] for j in range(n)))
    except BaseException:
        swarm.stop()
        locks.release()
        raise
    return swarm, locks


@pytest.fixture
def px4_factory(tmp_path):
    """``px4_factory(n, **kw)`` starts n real PX4 SITL instances; all are stopped (by PID) after the test."""
    started: list[tuple[Px4Swarm, _Locks]] = []

    def make(n: int, **kw) -> Px4Swarm:
        swarm, locks = start(n, tmp_path / f"px4-{len(started)}", **kw)
        started.append((swarm, locks))
        return swarm

    yield make
    for swarm, locks in started:
        swarm.stop()
        locks.release()
        assert not any(swarm.alive()), f"PX4 instances left running: {swarm.pids}"


# -- ULog ground truth ---------------------------------------------------------------------------------
@dataclass
class Truth:
    """What one PX4 instance's ULog says happened (SIH ground truth and PX4's own flags), times in seconds
    since the log began."""

    t: np.ndarray  # ground-truth samples
    agl: np.ndarray  # height above the vehicle's ground (ground-truth altitude - its home's altitude)
    north: np.ndarray  # ground-truth position in metres from the log's first ground-truth sample
    east: np.ndarray
    armed_t: np.ndarray  # vehicle_status samples
    armed: np.ndarray
    nav_state: np.ndarray
    gcs_lost_t: np.ndarray  # failsafe_flags samples
    gcs_lost: np.ndarray
    landed_t: np.ndarray
    landed: np.ndarray
    command_t: np.ndarray  # vehicle_command samples (what PX4 was told, by MAVLink or itself)
    command: np.ndarray
    setpoint_t: np.ndarray  # trajectory_setpoint samples: what PX4 was asked to fly (local NED)
    setpoint_z: np.ndarray
    t0_us: int

    def command_times(self, command: int) -> np.ndarray:
        return self.command_t[(self.command == command) & (self.command_t >= 0)]

    def at(self, times, series_t, series):
        idx = np.clip(np.searchsorted(series_t, times, side="right") - 1, 0, len(series) - 1)
        return series[idx]

    def airborne_window(self) -> tuple[float, float] | None:
        """From the first to the last ground-truth sample more than 0.5 m above ground."""
        up = np.nonzero(self.agl > 0.5)[0]
        return None if up.size == 0 else (float(self.t[up[0]]), float(self.t[up[-1]]))


def read_truth(path: Path, ground_alt_m: float) -> Truth:
    from pyulog import ULog

    topics = ["vehicle_global_position_groundtruth", "vehicle_status", "failsafe_flags", "vehicle_land_detected",
              "vehicle_command", "trajectory_setpoint"]
    u = ULog(str(path), topics)
    data = {d.name: d.data for d in u.data_list if d.multi_id == 0}
    t0 = int(u.start_timestamp)

    def secs(ts):
        return (ts.astype(np.float64) - t0) / 1e6

    g = data["vehicle_global_position_groundtruth"]
    t = secs(g["timestamp"])
    lat0, lon0 = math.radians(g["lat"][0]), math.radians(g["lon"][0])
    north = (np.radians(g["lat"]) - lat0) * 6378137.0
    east = (np.radians(g["lon"]) - lon0) * 6378137.0 * math.cos(lat0)
    vs, ff, ld = data["vehicle_status"], data.get("failsafe_flags"), data["vehicle_land_detected"]
    if ff is None:
        ff = {"timestamp": np.array([t0]), "gcs_connection_lost": np.array([0])}
    vc = data.get("vehicle_command", {"timestamp": np.zeros(0, dtype=np.uint64), "command": np.zeros(0)})
    sp = data.get("trajectory_setpoint", {"timestamp": np.zeros(0, dtype=np.uint64), "position[2]": np.zeros(0)})
    return Truth(t=t, agl=g["alt"] - ground_alt_m, north=north, east=east,
                 armed_t=secs(vs["timestamp"]), armed=vs["arming_state"] == 2, nav_state=vs["nav_state"],
                 gcs_lost_t=secs(ff["timestamp"]), gcs_lost=ff["gcs_connection_lost"].astype(bool),
                 landed_t=secs(ld["timestamp"]), landed=ld["landed"].astype(bool),
                 command_t=secs(vc["timestamp"]), command=np.asarray(vc["command"], dtype=int),
                 setpoint_t=secs(sp["timestamp"]), setpoint_z=np.asarray(sp["position[2]"], dtype=float), t0_us=t0)
