"""The leader -> follower wireless link: MIMO fading, pilot CSI, zero-forcing radio, losses."""
