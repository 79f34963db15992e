"""The MAVLink signing of each endpoint of a scenario (leader, follower, channel emulator), from its ``[signing]``
section: which link id it signs with and which messages it may take unsigned.

Above both :mod:`.signing` (the pure signing rules) and :mod:`.codec` (the message ids), so that neither imports
the other."""
from __future__ import annotations

import time

from .codec import message_id
from .signing import Signing


def for_role(cfg, key: bytes, role: str, follower: int | None = None, clock=time.time) -> Signing:
    """The :class:`Signing` of one endpoint of a scenario (``cfg``: its ``[signing]`` section).

    ``role``: ``"follower"`` (follower ``follower``, 1-based: PX4's unsigned messages allowed),
    ``"leader"`` (RADIO_STATUS allowed unsigned, as QGroundControl), ``"emulator"`` (nothing unsigned).
    """
    if role == "follower":
        ids = cfg.follower_link_id
        link_id = ids[follower - 1] if isinstance(ids, tuple) else ids
        allowed = {message_id(n) for n in cfg.unsigned_messages}
    elif role == "leader":
        link_id, allowed = cfg.leader_link_id, {message_id("RADIO_STATUS")}
    elif role == "emulator":
        link_id, allowed = cfg.emulator_link_id, set()
    else:
        raise ValueError(f"unknown signing role {role!r}")
    return Signing(key, link_id, require=cfg.require_signed, unsigned_ok=allowed, clock=clock)
