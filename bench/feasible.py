"""The scenario every benchmark times: the feasible family of the paper's figures (docs/results.md), M and the
run's length set by each benchmark."""

FEASIBLE = {
    "swarm": {"a_spectral_radius": 0.95, "x0": 0.01, "r0": 1.0},
    "channel": {"n_t": 12, "noise_var": 0.01, "noise_only_when_received": True, "csi": "pilot",
                "pilot_power_dbw": 20.0},
    "leader": {"policy": "semantic", "p_on": 0.0, "power": {"scope": "total", "average_dbw": 8.0}},
}
