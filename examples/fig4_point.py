"""One point of Fig. 4 (open-loop-unstable family, configs/paper/fig4_unstable.toml): `semantic` at an average
budget of 8 dBW, the mean over the sweep's five seeds of the average error cost (docs/results.md, "Fig. 4
(unstable)": 65.21).  `python examples/fig4_point.py [SLOTS [SEEDS]]` (default 10000 slots, 5 seeds, ~1 min)."""
import sys
from pathlib import Path

import numpy as np

import swarm

slots, seeds = (int(a) for a in (sys.argv[1:] + ["10000", "5"])[:2])
fig4 = Path(__file__).resolve().parent.parent / "configs/paper/fig4_unstable.toml"
runs = [swarm.run(fig4, "leader.power.average_dbw=8", policy="semantic", seed=s, slots=slots, trajectory=False)
        for s in range(1, seeds + 1)]  # the sweep's seeds: run.seed = 1, 2, ...
costs = [r.summary["average_error_cost"] for r in runs]
print(f"semantic at 8 dBW, {seeds} seeds x {slots} slots: average error cost {np.mean(costs):.4g}"
      f" (per seed {np.round(costs, 2).tolist()}), power {np.mean([r.power.sum(1).mean() for r in runs]):.3f} W")
