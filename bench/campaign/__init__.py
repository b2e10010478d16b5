"""``bench campaign``: a run matrix fanned out on Dask, collected into tables and a report.

Holds the command (:mod:`.command`), the campaign file (:mod:`.file`), its cells
(:mod:`.cells`) and one cell on a worker (:mod:`.cell`), the fan-out on Dask
(:mod:`.dask_fanout`), the results (:mod:`.results`) and the report (:mod:`.report`).

May import: ``protocol``, :mod:`bench.scenario`, :mod:`bench.record`, :mod:`bench.run`,
:mod:`bench.report`.
"""
