"""One bench run: the nodes, the clock, the evidence and the judgement.

Holds the runner (:mod:`.runner`, its options and results: :mod:`.options`, :mod:`.results`), the
clocks (:mod:`.loop`, lockstep in one thread :mod:`.sync_loop`, on the wall clock
:mod:`.wall_loop`), the in-process switchboard (:mod:`.inprocess`, :mod:`.sync_nodes`), the nodes'
processes and threads (:mod:`.nodes`, :mod:`.node_setup`, :mod:`.child`), what the frames prove
(:mod:`.evidence`), and the bench's judgement (:mod:`.series`, :mod:`.metrics`, :mod:`.judgement`).

May import: ``protocol``, the nodes' public entry points, :mod:`bench.scenario`,
:mod:`bench.record`.
"""
