"""``[link]``, ``[zenoh]``, ``[signing]`` and ``[replay]``: the channel emulator's ports, the Zenoh fabric, MAVLink
signing and recorded draws."""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..validate import spec


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")


@dataclass(frozen=True)
class LinkConfig:
    """``[link]``: the channel emulator between leader and followers (``swarm link``, docs/deploy.md).

    Leader side: for follower m (instance i = m - 1) the emulator binds ``sim.api_local_base + i`` and
    sends to ``sim.host : sim.api_remote_base + i``, exactly as that PX4 instance would, so the leader
    cannot tell it from a vehicle.  Follower side: the followers send to ``follower_remote_base + i``
    (where the emulator listens) from ``follower_local_base + i``.
    """

    follower_remote_base: int = field(default=24540, metadata=spec(
        "Follower side: follower i's API link sends here + i (the emulator listens).", ge=1, le=65535))
    follower_local_base: int = field(default=24580, metadata=spec(
        "Follower side: follower i's API link listens here + i.", ge=1, le=65535))
    follower_host: str = field(default="127.0.0.1", metadata=spec("Where the followers are (follower side)."))
    leader_host: str = field(default="127.0.0.1", metadata=spec("Where the leader is (leader side)."))
    command_loss: float = field(default=0.0, metadata=spec(
        "Probability that a leader-to-follower message other than a setpoint is dropped.", ge=0.0, lt=1.0))
    telemetry_loss: float = field(default=0.0, metadata=spec(
        "Probability that a follower-to-leader datagram is dropped (default: telemetry arrives ideal).",
        ge=0.0, lt=1.0))
    telemetry_delay_ms: float = field(default=0.0, metadata=spec(
        "Extra delay of follower-to-leader datagrams (real-time clock only).", unit="ms", ge=0.0, le=10000.0))


_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


@dataclass(frozen=True)
class ZenohConfig:
    """``[zenoh]``: the fabric between processes (docs/deploy.md; security: its "Security" section).

    Default: peer-to-peer, no multicast scouting, listening on an ephemeral loopback port, so two
    runs on one machine never collide and nothing leaves the machine.  Across hosts: TLS (``tls_*``),
    user/password authentication (``user``, ``password_file``, ``credentials_file``), only TLS links
    (``protocols``) and key expressions restricted to the run's prefix (``restrict_keys``).  File paths
    are relative to the scenario file.
    """

    prefix: str = field(default="swarm", metadata=spec("Key-expression prefix of everything this run publishes."))
    mode: str = field(default="peer", metadata=spec("Zenoh session mode.", choices=("peer", "client", "router")))
    listen: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Endpoints to listen on, e.g. [\"tcp/0.0.0.0:7447\"] (unset: tcp/127.0.0.1:0, an ephemeral loopback port;"
        " nothing for a client, or when protocols refuses tcp)."))
    connect: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Endpoints to connect to (peers or a zenohd router), e.g. [\"tcp/10.0.0.1:7447\"]."))
    multicast_scouting: bool = field(default=False, metadata=spec("Discover peers by UDP multicast (off by default)."))
    protocols: tuple[str, ...] | None = field(default=None, metadata=spec(
        "Link protocols this process opens and accepts, e.g. [\"tls\"]: no plain TCP at all (unset: any).",
        choices=_PROTOCOLS))
    tls_root_ca: str | None = field(default=None, metadata=spec(
        "CA certificate (PEM) the certificates of the run's processes are signed with; a tls/ link to a process"
        " whose certificate it did not sign is refused. Needed to connect to tls/ endpoints."))
    tls_cert: str | None = field(default=None, metadata=spec(
        "This process's certificate (PEM, signed by tls_root_ca): shown when it listens on tls/, and when it"
        " connects to a listener that asks for one (tls_mutual). Needed to listen on tls/."))
    tls_key: str | None = field(default=None, metadata=spec("The private key (PEM) of tls_cert."))
    tls_mutual: bool = field(default=False, metadata=spec(
        "Mutual TLS, set on every process of the run: listening on tls/, refuse a peer that does not show a"
        " certificate signed by tls_root_ca; connecting, show tls_cert (Zenoh sends it only then)."))
    tls_verify_name: bool = field(default=True, metadata=spec(
        "Connecting over tls/, check that the listener's certificate names the host connected to (its DNS name or"
        " IP address in subjectAltName)."))
    user: str | None = field(default=None, metadata=spec(
        "User name this process authenticates with (Zenoh user/password authentication); with password_file."))
    password_file: str | None = field(default=None, metadata=spec(
        "File whose first line is the password of user (kept out of the scenario, which results folders copy)."))
    credentials_file: str | None = field(default=None, metadata=spec(
        "File of user:password lines this process accepts from whoever connects to it (Zenoh's dictionary_file);"
        " with it, a connection without one of these credentials is refused."))
    restrict_keys: bool = field(default=False, metadata=spec(
        "Zenoh access control: this session sends, accepts and subscribes only to key expressions under prefix"
        " (prefix/**); on a router (swarm router --scenario), it routes nothing else."))

    def _check(self):
        if not re.fullmatch(r"[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*", self.prefix):
            yield "prefix", f"{self.prefix!r} is not a plain key expression (letters, digits, _ and - between /)"
        for key in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, key) or ()):
                if not _ENDPOINT.match(ep):
                    yield f"{key}[{i}]", f"{ep!r} is not a Zenoh endpoint like tcp/127.0.0.1:7447"
                elif self.protocols is not None and ep.split("/", 1)[0] not in self.protocols:
                    yield f"{key}[{i}]", f"{ep!r} uses a protocol that zenoh.protocols = {list(self.protocols)} refuses"
        yield from self._security_problems()

    def _security_problems(self):
        if (self.tls_cert is None) != (self.tls_key is None):
            yield ("tls_key" if self.tls_key is None else "tls_cert"), "set tls_cert and tls_key together"
        if self.tls_mutual:
            for key in ("tls_root_ca", "tls_cert", "tls_key"):
                if getattr(self, key) is None:
                    yield key, "tls_mutual needs tls_root_ca, tls_cert and tls_key"
        if any(ep.startswith("tls/") for ep in self.listen or ()) and self.tls_cert is None:
            yield "tls_cert", "listening on a tls/ endpoint needs tls_cert and tls_key"
        if any(ep.startswith("tls/") for ep in self.connect or ()) and self.tls_root_ca is None:
            yield "tls_root_ca", "connecting to a tls/ endpoint needs tls_root_ca (the CA the listener's certificate is" \
                                 " signed with)"
        if (self.user is None) != (self.password_file is None):
            yield ("password_file" if self.password_file is None else "user"), "set user and password_file together"
        if self.user is not None and ":" in self.user:
            yield "user", f"{self.user!r} contains ':' (credentials files are user:password lines)"


#: Messages PX4 accepts unsigned when signing is on (``unsigned_messages`` in
#: src/modules/mavlink/mavlink_sign_control.cpp; a HEARTBEAT is not among them).
PX4_UNSIGNED = ("RADIO_STATUS", "ADSB_VEHICLE", "COLLISION")


@dataclass(frozen=True)
class SigningConfig:
    """``[signing]``: MAVLink 2 message signing between leader, channel emulator and followers (docs/protocol.md).

    One 32-byte secret key per scenario, from a file (``key_file``, relative to the scenario) or an environment
    variable (``key_env``); the key itself is never in the scenario, in the results or in a log.  With signing
    on, every process signs what it sends and drops what is unsigned, signed with another key, replayed or stale
    (counted in its stats); the emulator verifies the leader's frames and re-signs the setpoints it perturbs
    with its own link id.
    """

    enabled: bool = field(default=False, metadata=spec(
        "Sign every MAVLink frame sent and verify every frame received (needs key_file or key_env)."))
    key_file: str | None = field(default=None, metadata=spec(
        "File holding the key: 32 raw bytes, or 64 hexadecimal characters (a trailing newline is fine); relative"
        " to the scenario file. Keep it private (chmod 600)."))
    key_env: str | None = field(default=None, metadata=spec(
        "Name of an environment variable holding the key as 64 hexadecimal characters (checked when a process"
        " starts; swarm run passes its environment to the processes it starts)."))
    require_signed: bool = field(default=True, metadata=spec(
        "Drop frames without a valid signature (followers still accept unsigned_messages, the leader RADIO_STATUS,"
        " as QGroundControl; the emulator nothing); false: accept them and only count them (PX4's optional"
        " signing, e.g. for a MAVSDK client, which cannot sign)."))
    unsigned_messages: tuple[str, ...] = field(default=PX4_UNSIGNED, metadata=spec(
        "Messages a follower accepts unsigned (PX4's list). They are delivered but never re-point a link."))
    leader_link_id: int = field(default=1, metadata=spec("Link id in the leader's signatures.", ge=0, le=255))
    emulator_link_id: int = field(default=2, metadata=spec(
        "Link id in the signatures of the setpoints the channel emulator re-signs (must differ from the"
        " leader's: same key and system id, another replay stream).", ge=0, le=255))
    follower_link_id: int | tuple[int, ...] = field(default=0, metadata=spec(
        "Link id in the followers' signatures: one for all, or one per follower (streams are told apart by"
        " system id anyway).", ge=0, le=255))

    def _check(self):
        if self.key_file is not None and self.key_env is not None:
            yield "key_env", "set key_file or key_env, not both"
        elif self.enabled and self.key_file is None and self.key_env is None:
            yield "key_file", "signing is enabled but no key is given: set key_file or key_env"
        if self.key_env is not None and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.key_env):
            yield "key_env", f"{self.key_env!r} is not an environment variable name"
        if self.leader_link_id == self.emulator_link_id:
            yield "emulator_link_id", f"is the leader's link id {self.leader_link_id}: the followers would take the" \
                                      " emulator's re-signed setpoints and the leader's frames for one replay stream"
        if self.unsigned_messages != PX4_UNSIGNED:
            from mavwire.codec import has_message  # the dialect is the codec's (imported only when needed)

            for i, name in enumerate(self.unsigned_messages):
                if has_message(name):
                    continue
                yield f"unsigned_messages[{i}]", f"{name!r} is not a message of the common dialect"


@dataclass(frozen=True)
class ReplayConfig:
    """``[replay]``: run on the draws pinned by a recorded trace instead of fresh ones."""

    trace: str | None = field(default=None, metadata=spec(
        "Path of a trace (.npz, docs/traces.md), relative to the scenario file."))
