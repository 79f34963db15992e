"""The leader: policies deciding delta_m(t) and u_m(t), the in-process engine, results and CLI."""
