"""The lab: running scenarios in process and judging what they show.

- :mod:`.engine`: one scenario, every follower vectorised, every slot in one loop (the same core functions
  as the distributed processes);
- :mod:`.references`: always-transmit and idle on the same draws, beside a run;
- :mod:`.sweep`: a sweep file's points x seeds x schemes, their groups, run and aggregated;
- :mod:`.runs`: where a sweep's groups run (here, a process pool, a Dask cluster: :mod:`.cluster`) and how its
  rows land, resumable (:mod:`.resume`: what a folder holds already);
- :mod:`.claims`: how each of the paper's claims is judged from a sweep's rows;
- :mod:`.fronts` and :mod:`.tradeoff`: error against power, per scheme, and the trade-off runs;
- :mod:`.matched`: schemes compared at matched power.

The leader never imports the lab; the lab imports the policies and the record (:mod:`groundstation.record`).
"""
