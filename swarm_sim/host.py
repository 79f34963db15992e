"""The followers hosted in one process: their cores and one physics batch, stepped in real time or in lockstep.

Pure: ``now`` comes in as an argument and datagrams go out through :meth:`SwarmHost.outbox`.

- **Real time** (:meth:`advance`): continuous physics (the quadrotor) integrates the elapsed time;
  slot-discrete physics (the paper model) takes one step per slot boundary crossed.  Telemetry goes
  out as its streams fall due.
- **Lockstep** (:meth:`step_slot`): one slot of ``slot_s`` seconds, then every core queues that
  slot's state (ODOMETRY, LOCAL_POSITION_NED, ATTITUDE) plus whatever streams fell due in the slot.
  A step produces exactly the telemetry of that slot, whatever the wall clock does.
"""
from __future__ import annotations

import numpy as np

from swarm_scenario.schema import Scenario

from .paper_model import paper_setup
from .physics import Control, Snapshot
from .vehicle import VehicleConfig, VehicleCore


class SwarmHost:
    """Cores of the hosted followers plus their physics."""

    def __init__(self, cores: list[VehicleCore], physics, slot_s: float, now: float = 0.0):
        if len(cores) != physics.count:
            raise ValueError(f"{len(cores)} cores but physics for {physics.count}")
        self.cores = cores
        self.physics = physics
        self.slot_s = slot_s
        self.now = now
        self.slot = 0
        self.base = 0.0  # lockstep: simulation time of slot 0's start
        for core, snap in zip(cores, physics.snapshots()):
            core.observe(snap, now, 0.0)

    @property
    def discrete(self) -> bool:
        return getattr(self.physics, "discrete", False)

    def receive(self, index: int, link: str, data: bytes, now: float) -> int:
        return self.cores[index].receive(link, data, now)

    def _controls(self, now: float) -> list[Control]:
        return [c.control(now) for c in self.cores]

    def _physics_step(self, dt: float, now_after: float) -> None:
        snaps: list[Snapshot] = self.physics.step(self._controls(self.now), dt)
        self.now = now_after
        for core, snap in zip(self.cores, snaps):
            core.observe(snap, now_after, dt)

    def start_lockstep(self, now: float, slot: int = 0) -> None:
        """Make ``now`` the start of ``slot`` (0, or where a restarted process rejoins a run) and queue the
        state there (the initial state: physics has not run)."""
        self.base = now - slot * self.slot_s
        self.now = now
        self.slot = slot
        if slot and hasattr(self.physics, "start_at"):  # (the paper model's per-slot draws and neighbours)
            self.physics.start_at(slot)
        for core in self.cores:
            core.emit_state(now)

    def idle(self, now: float) -> None:
        """Before a lockstep run: time passes for the cores (heartbeats, streams), physics does not."""
        self.now = max(self.now, now)
        for core in self.cores:
            core.emit_due(self.now)

    def slot_time(self, slot: int) -> float:
        return self.base + slot * self.slot_s

    def step_slot(self) -> None:
        """Lockstep: advance exactly one slot and queue that slot's telemetry."""
        end = self.base + (self.slot + 1) * self.slot_s
        if self.discrete:
            self._physics_step(self.slot_s, end)
        else:
            self._physics_step(end - self.now, end)
        self.slot += 1
        for core in self.cores:
            core.emit_state(end)
            core.emit_due(end, lockstep=True)

    def advance(self, now: float) -> None:
        """Real time: bring physics and telemetry up to ``now``."""
        if now > self.now:
            if self.discrete:
                while self.base + (self.slot + 1) * self.slot_s <= now:
                    self._physics_step(self.slot_s, self.base + (self.slot + 1) * self.slot_s)
                    self.slot += 1
                self.now = now
            else:
                self._physics_step(now - self.now, now)
        for core in self.cores:
            core.emit_due(now)

    def outbox(self) -> list[tuple[int, str, bytes]]:
        out = []
        for i, core in enumerate(self.cores):
            out.extend((i, link, data) for link, data in core.drain())
        return out


def parse_followers(spec: str | None, count: int) -> list[int]:
    """``"1,3-5"`` -> [1, 3, 4, 5] (1-based follower numbers); None -> all of them."""
    if spec is None or spec.strip() in ("", "all"):
        return list(range(1, count + 1))
    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if "-" in part:
            lo_s, hi_s = part.split("-", 1)
            lo, hi = int(lo_s), int(hi_s)
            if lo > hi:
                raise ValueError(f"range {part!r} is empty")
            out.extend(range(lo, hi + 1))
        else:
            out.append(int(part))
    bad = [m for m in out if not 1 <= m <= count]
    if bad:
        raise ValueError(f"followers {bad} are outside 1..{count}")
    if len(set(out)) != len(out):
        raise ValueError(f"followers listed twice in {spec!r}")
    return sorted(out)


def build_host(scenario: Scenario, followers: list[int], now: float = 0.0, neighbours=None,
               key: bytes | None = None) -> SwarmHost:
    """The host of the given followers (1-based) of a scenario, with the scenario's physics; with ``key``
    (``[signing]`` enabled) each follower signs and verifies with its own :class:`~mavwire.signing.Signing`."""
    from mavwire.signing_roles import for_role

    sw = scenario.swarm
    cores = [VehicleCore(VehicleConfig.for_follower(m, sw, scenario.sim, scenario.run.seed), now,
                         None if key is None else for_role(scenario.signing, key, "follower", m)) for m in followers]
    slot_s = scenario.run.slot_ms / 1000.0
    if sw.model == "paper":
        from .paper_physics import PaperPhysics

        ps = paper_setup(scenario, streams=("plant_noise",))
        physics = PaperPhysics(ps.model, ps.x0, [m - 1 for m in followers], ps.draws, neighbours)
    else:
        from .quadrotor_plant import scenario_batch

        physics = QuadrotorPhysics(scenario_batch(scenario, [m - 1 for m in followers]))
    return SwarmHost(cores, physics, slot_s, now)


class QuadrotorPhysics:
    """Adapter from cores' :class:`Control` to the vectorised quadrotor batch."""

    discrete = False

    def __init__(self, batch):
        self.batch = batch
        self.count = batch.count if hasattr(batch, "count") else len(batch.position)

    def step(self, controls: list[Control], dt: float) -> list[Snapshot]:
        from .quadrotor import Target

        target = Target(
            position=np.array([c.position for c in controls], dtype=float),
            velocity=np.array([c.velocity for c in controls], dtype=float),
            acceleration=np.array([c.acceleration for c in controls], dtype=float),
            yaw=np.array([c.yaw for c in controls], dtype=float),
            yaw_rate=np.array([c.yaw_rate for c in controls], dtype=float),
        )
        armed = np.array([c.armed for c in controls], dtype=bool)
        controlling = np.array([c.controlling for c in controls], dtype=bool)
        if dt > 0:
            self.batch.advance(dt, target, armed, controlling)
        return self.snapshots()

    def snapshots(self) -> list[Snapshot]:
        """What each vehicle knows of itself: position, velocity and body rates as its estimator reports them (the
        state itself with an ideal estimator), attitude, acceleration, land detector and thrust as they are, and
        the true position (for what measures it: the rangefinder)."""
        b = self.batch
        est, q, eul = b.estimate(), b.quaternion, b.euler()
        pos, vel, rates = est.position, est.velocity, est.body_rates
        acc, landed, thrust = b.acceleration, b.landed, b.thrust_fraction
        truth = b.position
        return [Snapshot(pos[k].copy(), vel[k].copy(), q[k].copy(), eul[k].copy(), rates[k].copy(), acc[k].copy(),
                         bool(landed[k]), float(thrust[k]), truth[k].copy()) for k in range(len(pos))]


def free_udp_block(offsets, rng, tries: int = 500, low: int = 20000, high: int = 60000) -> int:
    """A base B in [low, high) such that every loopback UDP port B + offset can be bound right now (``rng``: a
    ``random.Random`` picking the candidates)."""
    import socket

    offsets = list(offsets)
    for _ in range(tries):
        base = rng.randrange(low, high - max(offsets))
        socks = []
        try:
            for off in offsets:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + off))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports on loopback")


def free_tcp_ports(n: int, rng, low: int = 20000, high: int = 32000, tries: int = 500) -> list[int]:
    """``n`` distinct loopback TCP ports that can be bound right now, below Linux's ephemeral range (32768 up), so
    that no outgoing connection takes one before its process listens on it (``rng``: a ``random.Random``)."""
    import socket

    ports: list[int] = []
    for _ in range(tries):
        if len(ports) == n:
            break
        p = rng.randrange(low, high)
        if p in ports:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                continue
        ports.append(p)
    if len(ports) < n:
        raise OSError(f"no {n} free loopback TCP ports in {low}..{high - 1} after {tries} tries")
    return ports


def free_tcp_port() -> int:
    """A TCP port on loopback that is free right now (for a Zenoh rendezvous)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
