"""The advancing controller (the device under test): control laws, estimators and the CAN node.

Pure cores (no bus, no clock): :mod:`controller.api` (the law interface), :mod:`controller.lugre`
(eq. 10/11/16), :mod:`controller.baseline` (eq. 20), :mod:`controller.pid`,
:mod:`controller.estimators`, :mod:`controller.trajectory`, :mod:`controller.loop`. Configuration:
:mod:`controller.config` with ``controller/configs/*.toml``; law names: :mod:`controller.registry`.
On the bus: :mod:`controller.node`, :mod:`controller.cli` (``python -m controller``).
See docs/controller.md.
"""
