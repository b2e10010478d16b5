"""Reading runs for people: reports, comparisons and the paper's reproduction.

Holds ``bench report`` (:mod:`.run_report`, its page :mod:`.page` and figures :mod:`.plots`),
``bench compare`` (:mod:`.compare`), and ``bench reproduce`` (:mod:`.reproduce`) with the paper's
claims (:mod:`.paper_claims`, measured by :mod:`.claim_measures`) and figures
(:mod:`.paper_figures`).

May import: ``protocol``, :mod:`bench.scenario`, :mod:`bench.record` (the paper's scenarios are
run by the ``bench`` command, as a user runs them).
"""
