"""Mutation score per file from mutmut's results in mutants/ (``make mutate`` prints it; docs/testing.md).

Usage: ``python tests/mutation_summary.py [--survivors] [PREFIX ...]`` from the project root.  Killed counts mutants
the tests failed on and those that made them time out; survived and "no tests" (no selected test runs the
function) both count as not killed.  PREFIX restricts the table to files whose path starts with it.
"""
from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

KILLED = {1, 3, 36, 24, -24, 152, 255}
SURVIVED = {0}
NO_TESTS = {5, 33}


def main(argv: list[str]) -> int:
    show = "--survivors" in argv
    prefixes = [a for a in argv if not a.startswith("--")]
    rows, survivors = [], []
    for meta in sorted(Path("mutants").rglob("*.py.meta")):
        path = str(meta.relative_to("mutants"))[: -len(".meta")]
        if prefixes and not any(path.startswith(p) for p in prefixes):
            continue
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        c = Counter("killed" if v in KILLED else "survived" if v in SURVIVED else "no tests" if v in NO_TESTS
                    else "not checked" if v is None else f"other {v}" for v in codes.values())
        rows.append((path, len(codes), c))
        survivors += [k for k, v in codes.items() if v in SURVIVED or v in NO_TESTS]
    total = Counter()
    print(f"{'file':45s} {'mutants':>7s} {'killed':>7s} {'survived':>8s} {'no tests':>8s} {'unchecked':>9s} {'score':>6s}")
    for path, n, c in rows:
        total.update(c)
        total["n"] += n
        done = c["killed"] + c["survived"] + c["no tests"]
        score = f"{100 * c['killed'] / done:.1f}" if done else "-"
        print(f"{path:45s} {n:7d} {c['killed']:7d} {c['survived']:8d} {c['no tests']:8d} {c['not checked']:9d} {score:>6s}")
    done = total["killed"] + total["survived"] + total["no tests"]
    score = f"{100 * total['killed'] / done:.1f}" if done else "-"
    print(f"{'all':45s} {total['n']:7d} {total['killed']:7d} {total['survived']:8d} {total['no tests']:8d} "
          f"{total['not checked']:9d} {score:>6s}")
    if show:
        print("\n".join(["", "not killed:"] + survivors))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
