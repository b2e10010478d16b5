"""What the bench keeps of a run, and reading it back.

Holds the recorder (:mod:`.recorder`: ``can.log``, the rerun recording of :mod:`.viz`), the run
folder (:mod:`.folder`), ``summary.json`` (:mod:`.summary`) and the provenance it carries
(:mod:`.provenance`), the per-step series decoded from a run's ``can.log`` (:mod:`.export`) and
the log itself in the automotive tools' formats (:mod:`.can_logs`: MF4, BLF, ASC), one run folder
read (:mod:`.run_data`) and the list of past runs (:mod:`.runs`).

May import: ``protocol``, :mod:`bench.scenario`.
"""
