"""python-can interfaces of this project, one sub-package each (as in ``can.interfaces``)."""
