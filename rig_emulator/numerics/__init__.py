"""The numerics of the plant: how one interval of its equations is integrated. Pure, no I/O.

Holds one substep of the ideal plant (:mod:`.ideal_substep`: exponential Rosenbrock exprb32 in
closed form), the compressible plant's substeps as a scalar kernel (:mod:`.compressible_substep`)
with the eigenvalues of its arrowhead Jacobian (:mod:`.eigenvalues`: roots of the secular
equation), and that kernel compiled by numba (:mod:`.compiled_kernel`, the only importer of
numba, on first use: the ideal rigs never import it).

May import: the rig's parameter sets (:mod:`rig_emulator.params`, :mod:`rig_emulator.hydraulics`)
and the compressible plant whose kernel this is (:mod:`rig_emulator.compressible`: the interval's
constants, the kernel's self-check); never the node, its frames, the safety latch or the
schedule.
"""
