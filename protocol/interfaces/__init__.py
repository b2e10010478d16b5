"""python-can interfaces of this project (one sub-package per interface, as in ``can.interfaces``)."""
