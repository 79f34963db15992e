"""The hold-aware semantic policy's settings on the nonlinear quadrotors, in process (docs/policies.md).

    python bench/hold_semantic_grid.py [configs/px4/formation.toml]

Prints average error cost and transmission rate for each horizon, setpoint form and reference weight,
and the `reference` policy at several periods, all on the same scenario.
"""
from __future__ import annotations

import sys

from groundstation.lab import engine
from swarm_scenario.load import load_scenario


def main(path: str = "configs/px4/formation.toml") -> None:
    print(f"{'policy':<10} {'H':>4} {'setpoint':<9} {'rho':>6} {'period':>6} {'tx rate':>8} {'avg cost':>10}")
    for h in (1, 10, 20, 40, 80):
        for form in ("free", "position"):
            for rho in (0.01, 1.0, 10.0):
                sc = load_scenario(path, [f"leader.semantic.hold_horizon={h}", f"leader.semantic.hold_setpoint={form}",
                                          f"leader.semantic.reference_weight={rho}"])
                s = engine.run(sc).summary
                print(f"{'semantic':<10} {h:>4} {form:<9} {rho:>6g} {'':>6} {s['transmission_rate_mean']:>8.3f} "
                      f"{s['average_error_cost']:>10.4g}", flush=True)
    for period in (1, 5, 10, 20):
        sc = load_scenario(path, ["leader.policy=reference", f"leader.baselines.period={period}"])
        s = engine.run(sc).summary
        print(f"{'reference':<10} {'':>4} {'':<9} {'':>6} {period:>6} {s['transmission_rate_mean']:>8.3f} "
              f"{s['average_error_cost']:>10.4g}", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
