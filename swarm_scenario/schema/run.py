"""``[run]``: identity, length and clock of one run."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..validate import spec
from .units import NAME, TIME_BOOT_MS_END


@dataclass(frozen=True)
class RunConfig:
    """``[run]``: identity, length and clock of one run."""

    name: str = field(default="run", metadata=spec(
        "Name of the run: results folders start with it, and swarm run's Zenoh prefix holds it. A name, not a path:"
        " letters, digits, '_' and '-', at most 64, starting with a letter or digit."))
    seed: int = field(default=0, metadata=spec("Root seed of every random stream (numpy SeedSequence entropy).", ge=0))
    slots: int = field(default=1000, metadata=spec("Number of control slots to run.", unit="slots", ge=1, le=100_000_000))
    slot_ms: float = field(default=20.0, metadata=spec(
        "Length of a slot in real-time mode; in every distributed run, slot t's setpoints carry t * slot_ms as"
        " MAVLink's time_boot_ms (whole milliseconds, so at least 1 ms).", unit="ms", ge=1.0, le=60_000.0))
    divergence_factor: float = field(default=1e60, metadata=spec(
        "A run is stopped as diverged when its error cost exceeds this factor times max(initial cost, 1),"
        " or becomes non-finite.", gt=1.0, le=1e100))
    wire_float32: bool = field(default=True, metadata=spec(
        "Round what crosses MAVLink to float32, as the wire does: the leader's view of the state, the setpoint"
        " fields and the received control vector (so the in-process engine and the distributed run agree)."))
    references: tuple[str, ...] | None = field(default=None, metadata=spec(
        "`swarm run`: after the run, run these in process on the same draws and print them beside its summary:"
        " 'always' (the run's policy with leader.semantic.trigger = 'always': the same input sent to every"
        " follower in every slot; for the semantic policies, skipped for the others) and 'idle' (never transmit).",
        choices=("always", "idle")))
    clock: str = field(default="lockstep", metadata=spec(
        "Distributed runs: 'lockstep' (a slot advances when every process is done with it) or 'realtime'"
        " (slot_ms of wall clock).", choices=("lockstep", "realtime")))
    lockstep_timeout_s: float = field(default=10.0, metadata=spec(
        "Lockstep: how long a process waits for another before it names it missing and the run stops (a"
        " follower the leader waits for: see lockstep_drop_followers). A process that has died is not waited"
        " for: its Zenoh liveliness token goes with it and the wait ends at once, naming it.",
        unit="s", gt=0.0, le=3600.0))
    lockstep_drop_followers: bool = field(default=True, metadata=spec(
        "Lockstep: when a follower's simulator has left the Zenoh fabric (its process died), or the leader has"
        " waited lockstep_timeout_s for its simulator step or ODOMETRY, the leader marks that follower lost"
        " from that slot on (delta = 0, its state frozen at the last one recorded, named"
        " in the leader's log and in summary.json lost_followers) and the run goes on with the others; a lost"
        " follower whose simulator is started again is taken back (summary.json taken_back). Off: the run stops"
        " with an error naming it, as for any other participant."
        " Every follower lost stops the run either way."))
    @property
    def lockstep_report_timeout_s(self) -> float:
        """How long the emulator and the followers wait for the slot report of the process before them in the
        slot (the leader's, the emulator's) [s]: twice ``lockstep_timeout_s`` when the leader drops followers,
        so that its own wait for a dead follower (at most 1.25 times it) ends first."""
        return self.lockstep_timeout_s * (2.0 if self.lockstep_drop_followers else 1.0)

    flush_slots: int = field(default=100, metadata=spec(
        "Results folder: the per-slot CSVs are appended to as the run goes, a block at a time: after this many"
        " new slots, or flush_s after the last block, whichever comes first (docs/reliability.md, 'Durable"
        " results').", unit="slots", ge=1, le=1_000_000))
    flush_s: float = field(default=1.0, metadata=spec(
        "Results folder: longest time completed slots wait before they are written (see flush_slots); also how"
        " often, at most, status.json (the progress marker of a run still going) is rewritten.",
        unit="s", gt=0.0, le=3600.0))
    flush_fsync: bool = field(default=False, metadata=spec(
        "Results folder: also fsync every block (survives a power loss or a kernel crash, not only the death of"
        " the process; slower on real disks)."))
    def _check(self):
        if not NAME.fullmatch(self.name):
            yield "name", f"{self.name!r} is not a name (letters, digits, '_' and '-', at most 64, starting with a" \
                          " letter or digit): results folders and the Zenoh prefix are made from it"
        if self.slots * self.slot_ms >= TIME_BOOT_MS_END:
            yield "slot_ms", f"slots x slot_ms = {self.slots * self.slot_ms:g} ms does not fit MAVLink's time_boot_ms" \
                             " (uint32 milliseconds, 49.7 days): make the run shorter or its slots shorter"

    secure: bool = field(default=True, metadata=spec(
        "swarm run: sign every MAVLink frame with a key made for this run and admit only Zenoh sessions that"
        " present credentials made for this run, both handed to its processes alone (a [signing] key or [zenoh]"
        " credentials of the scenario are used instead when set). false: unsigned MAVLink and an open loopback"
        " fabric, an explicit choice (e.g. a process that cannot sign); the leader and the emulator still bind"
        " each peer to the address it was first heard at (docs/reliability.md, 'Intruders on one machine')."))
