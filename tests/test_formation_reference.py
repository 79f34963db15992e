"""docs/data/px4_formation_reference.json (what `swarm sim` predicts the real-PX4 formation flights cost, which
tests/test_px4_real.py judges PX4 against) is what the code computes: two of its seeds per scenario recomputed
here.  A change to the plant, the estimator error, the radio or the policies fails this until
`python bench/formation_reference.py --seeds 20 --slots 1200 --jobs 2` is run again."""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from net_helpers import ROOT

sys.path.insert(0, str(ROOT / "bench"))
import formation_reference as fr  # noqa: E402

REFERENCE = json.loads((ROOT / "docs" / "data" / "px4_formation_reference.json").read_text())


CASES = [("direct", 0), ("direct", 7), ("emulator", 0), ("emulator", 13)]


@pytest.fixture(scope="module")
def costs():
    """The four recomputed costs, {(kind, seed): cost}, two at a time in worker processes (each is a 1200-slot
    in-process flight, one core each; bench/formation_reference.py --jobs 2 runs them the same way)."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=2) as pool:
        futures = {(kind, seed): pool.submit(fr.cost, REFERENCE["scenarios"][kind]["scenario"], REFERENCE["slots"], seed)
                   for kind, seed in CASES}
        return {case: f.result() for case, f in futures.items()}


@pytest.mark.parametrize("kind,seed", CASES)
def test_the_reference_costs_are_the_codes(costs, kind, seed):
    entry = REFERENCE["scenarios"][kind]
    assert entry["scenario"] == fr.SCENARIOS[kind]
    # the same arithmetic on another machine may differ in the last bits (LAPACK in the designs)
    assert costs[(kind, seed)] == pytest.approx(entry["costs"][seed], rel=1e-9)


def test_the_reference_summary_is_its_costs():
    for entry in REFERENCE["scenarios"].values():
        c = np.array(entry["costs"])
        assert len(c) == 20 and entry["mean"] == pytest.approx(c.mean(), rel=1e-12)
        assert (entry["min"], entry["max"]) == (c.min(), c.max())
