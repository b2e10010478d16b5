"""What a run is asked to do: the scenario format, its parts and the files it names.

Holds the scenario model (:mod:`.model`), its loading (:mod:`.load`, the built-in scenarios in
``builtin/``) and validation (:mod:`.parse`, :mod:`.toml_checks`), the bench's reference r(t)
(:mod:`.reference`), the perturbation of a rig file (:mod:`.perturb`), what the bench reads of a
rig file (:mod:`.rigfile`), the fault tables (:mod:`.fault_tables`) and the files each node is
given (:mod:`.node_inputs`).

May import: ``protocol`` and the nodes' public entry points (``rig_emulator.cli``,
``controller.cli``); nothing else of ``bench``.
"""
