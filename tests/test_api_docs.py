"""docs/api.md's examples run as they are written: its ``>>>`` lines as doctests, from the repository's root.

Oracle: the outputs printed in docs/api.md (and the scripts it names: examples/fig4_point.py on a short run)."""
from __future__ import annotations

import doctest
import subprocess
import sys

import pytest

from conftest import ROOT


def test_the_examples_of_docs_api_md_run_as_written(monkeypatch):
    pytest.importorskip("gymnasium")
    pytest.importorskip("pandas")
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "path", list(sys.path))  # (an example puts examples/ on sys.path)
    failed, tried = doctest.testfile(str(ROOT / "docs" / "api.md"), module_relative=False, report=True,
                                     optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert tried > 20 and failed == 0, f"{failed} of {tried} examples of docs/api.md failed (printed above)"


def test_the_fig4_point_script_runs():
    done = subprocess.run([sys.executable, "examples/fig4_point.py", "200", "2"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("semantic at 8 dBW, 2 seeds x 200 slots: average error cost ")
