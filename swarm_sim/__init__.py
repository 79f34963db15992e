"""Follower UAVs: the paper's linear swarm model (pure core) and, later, SITL vehicles."""
