"""rig_emulator package: the emulated thrust rig (lab test rig or full machine) on the CAN bus.

Modules: ``params`` (RigParams, load_rig), ``plant`` (pure plant: initial_state, advance, forces),
``integrator`` (the exprb32 substep), ``sensors`` (encoder, gauges), ``plant_faults`` (rig-side fault
injection), ``node`` (RigNode and the bus loop), ``cli`` (``python -m rig_emulator``),
``reference`` (scipy Radau reference, for tests and benchmarks only). See docs/rig.md.
"""
