"""Accuracy of the batched solves against exact rational results, at condition numbers 1e2 to 1e7.

    python bench/solve_accuracy.py [--trials 6]

For each shape of F (9 x N_t: wide 12 and 20, square 9, tall 6), condition number and price
(lam = 0: the pseudo-inverse; lam = 1e-10 ||F||^2: a ridge that barely regularises), the largest
relative error over ``--trials`` random problems (singular vectors and right-hand sides random, scales
from 1e-3 to 1e3) of: the normal equations solved directly (the former ``pinv_apply`` / ridge solve),
the SVD (``numpy.linalg.pinv`` / the SVD formula), and ``swarm_scenario.batched.ridge_solve``.  The exact
result is computed in ``fractions.Fraction`` for the very float64 inputs (tests/exact.py).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import exact  # noqa: E402
from swarm_scenario.batched import ridge_solve  # noqa: E402


def normal_equations(f, c, lam):
    ft = f.T
    if f.shape[1] > f.shape[0]:
        return -(ft @ np.linalg.solve(f @ ft + lam * np.eye(f.shape[0]), c))
    return -np.linalg.solve(ft @ f + lam * np.eye(f.shape[1]), ft @ c)


def svd(f, c, lam):
    u, s, vt = np.linalg.svd(f, full_matrices=False)
    return -(vt.T @ ((s / (s * s + lam)) * (u.T @ c)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=6)
    a = ap.parse_args()
    print(f"# solve_accuracy: long double eps {np.finfo(np.longdouble).eps:.2g}; worst of {a.trials} problems")
    print("| F | cond(F) | price | normal equations | SVD | ridge_solve |")
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for shape in ((9, 12), (9, 20), (9, 9), (9, 6)):
        for cond in (1e2, 1e4, 1e6, 1e7):
            for rel in (0.0, 1e-10):
                worst = np.zeros(3)
                for _ in range(a.trials):
                    f = exact.conditioned(shape, cond, rng, 10.0 ** rng.uniform(-3, 3))
                    c = rng.standard_normal(9) * 10.0 ** rng.uniform(-5, 5)
                    lam = rel * np.linalg.norm(f, 2) ** 2
                    ref = exact.to_float(exact.ridge(f, c, lam))
                    got = (normal_equations(f, c, lam), svd(f, c, lam), ridge_solve(f[None], c[None], np.array([lam]))[0])
                    worst = np.maximum(worst, [np.linalg.norm(g - ref) / np.linalg.norm(ref) for g in got])
                print(f"| {shape[0]} x {shape[1]} | {cond:.0e} | {'0' if rel == 0 else '1e-10 ||F||^2'} | "
                      + " | ".join(f"{w:.1e}" for w in worst) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
