"""The record of a run: the per-slot log and its metrics (:mod:`.metrics`), Theorem 3's check (:mod:`.stability`),
the summary (:mod:`.summary`), the results folder as it is written (:mod:`.results`) and read back
(:mod:`.report`, with the console summary), and the plots (:mod:`.plots`).

Shared by everything that runs a scenario: the in-process engine and the sweeps (:mod:`groundstation.lab`), the
distributed collector and the leader flying vehicles. It imports the policies (for a summary's budget and
alpha), never the lab or the leader.
"""
