"""The keep-alive period of followers that hold (``semantic_hold.max_silence``, ``keepalive_slots``), by hand.

Oracles: the docstrings: ``leader.flight.max_silence_s`` when set, else 0.5 s for followers that hold and 0
(never) for the others; the period is floor(silence / slot) slots, at least 1, and 0 (never) without a silence
limit or without a slot length.  0.3 s of 0.1 s slots is 3 slots (0.3 / 0.1 is 2.9999999999999996 in floats).
Found untested by the mutation pass of issue 17.
"""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from groundstation.policies.semantic_hold import keepalive_slots, max_silence


def leader(max_silence_s):
    return SimpleNamespace(flight=SimpleNamespace(max_silence_s=max_silence_s))


def ctx(max_silence_s, slot_s, hold=True):
    return SimpleNamespace(leader=leader(max_silence_s), model=SimpleNamespace(hold_input=hold), slot_s=slot_s)


def test_max_silence_is_the_configured_one_else_the_hold_default():
    assert max_silence(leader(0.3), True) == 0.3
    assert max_silence(leader(0.3), False) == 0.3
    assert max_silence(leader(None), True) == 0.5
    assert max_silence(leader(None), False) == 0.0


@pytest.mark.parametrize("silence,slot,hold,slots", [
    (None, 0.1, True, 5),  # the default 0.5 s of followers that hold
    (None, 0.1, False, 0),  # followers that do not hold need no keep-alive
    (0.3, 0.1, True, 3),  # an exact multiple, below it in floats
    (0.25, 0.1, True, 2),  # floor
    (0.05, 0.1, True, 1),  # at least one slot
    (0.1, 0.1, True, 1),
    (2.0, 0.02, True, 100),
    (0.0, 0.1, True, 0),  # no silence limit: never
    (0.5, 0.0, True, 0),  # no slot length: never
])
def test_keepalive_period_in_slots(silence, slot, hold, slots):
    assert keepalive_slots(ctx(silence, slot, hold)) == slots
