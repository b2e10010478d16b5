"""rig_emulator package: the emulated thrust rig (lab test rig or full machine) on the CAN bus.

Modules: ``params`` (RigParams, load_rig), ``plant`` (pure plant: initial_state, advance, forces),
``integrator`` (the exprb32 substep), ``hydraulics`` (the ``[hydraulics]`` section and its laws),
``compressible`` (the compressible plant), ``sensors`` (encoder, gauges), ``plant_faults``
(rig-side fault injection), ``node`` (RigNode and the bus loop), ``cli``
(``python -m rig_emulator``). The scipy Radau reference lives in tests/rig_emulator/reference.py.
See docs/rig.md.
"""
