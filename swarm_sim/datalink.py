"""Whether a ground station is connected: PX4's GCS HEARTBEAT tracking, as a small pure state machine.

A link hears a GCS while a HEARTBEAT of type MAV_TYPE_GCS came on it within :data:`HEARTBEAT_TIMEOUT_S` (PX4's
``telemetry_status.heartbeat_type_gcs``); that gates STATUSTEXT on the link.  The vehicle's GCS connection is
lost from boot until the first GCS HEARTBEAT on any link, regained with one, and lost again
``COM_DL_LOSS_T`` after the last time a link heard a GCS (``Commander::dataLinkCheck``: "Connection to ground
station lost"; measured on PX4 SITL a70a5583 with COM_DL_LOSS_T = 10 s: the failsafe came 12.5-13 s after the
last HEARTBEAT).
"""
from __future__ import annotations

import math

#: a link counts a GCS HEARTBEAT this long (measured on PX4 SITL: texts still sent 2 s after one, not 3 s)
HEARTBEAT_TIMEOUT_S = 2.5


class DataLink:
    """GCS HEARTBEATs per link, and the vehicle's ``gcs_connection_lost`` flag."""

    def __init__(self, links: tuple[str, ...]):
        self.last = {link: -math.inf for link in links}
        self.ever = False  # a GCS was heard since boot
        self.lost = True

    def heartbeat(self, link: str, now: float) -> str | None:
        """A GCS HEARTBEAT on ``link``; returns "regained" when the connection comes back (not the first time)."""
        self.last[link] = now
        event = "regained" if self.lost and self.ever else None
        self.lost, self.ever = False, True
        return event

    def listening(self, link: str, now: float) -> bool:
        return now - self.last[link] <= HEARTBEAT_TIMEOUT_S

    def update(self, now: float, loss_timeout_s: float) -> str | None:
        """Returns "lost" when the connection is lost now."""
        if self.lost:
            return None
        if now - max(self.last.values()) > loss_timeout_s + HEARTBEAT_TIMEOUT_S:
            self.lost = True
            return "lost"
        return None
