"""The lab: running scenarios in process and judging what they show.

- :mod:`.engine`: one scenario, every follower vectorised, every slot in one loop (the same core functions
  as the distributed processes);
- :mod:`.references`: always-transmit and idle on the same draws, beside a run;
- :mod:`.sweep`: a sweep file's points x seeds x schemes, run and aggregated;
- :mod:`.claims`: how each of the paper's claims is judged from a sweep's rows;
- :mod:`.fronts` and :mod:`.tradeoff`: error against power, per scheme, and the trade-off runs;
- :mod:`.matched`: schemes compared at matched power.

The leader never imports the lab; the lab imports the policies and the record (:mod:`groundstation.record`).
"""
