"""bench package.

python-can imports asammdf (and with it pandas and sympy: about 1.8 s) at ``import can`` when it
is installed (the ``fmi`` extra), for its MF4 reader and writer, which the bench does not use: it
writes MF4 with asammdf itself (:mod:`bench.record.can_logs`, imported only by that export).
Inside the bench's processes python-can's own import of asammdf is refused, so python-can treats
MF4 as unavailable there; ``asammdf`` itself and every other tool (``python -m can.logconvert``)
are unaffected.
"""

import sys as _sys
from importlib.abc import MetaPathFinder as _MetaPathFinder


class _NoMf4ForCan(_MetaPathFinder):
    def find_spec(self, name: str, path: object = None, target: object = None) -> None:
        if name == "asammdf" or name.startswith("asammdf."):
            frame = _sys._getframe(1)
            while frame is not None:
                if frame.f_globals.get("__name__") == "can.io.mf4":
                    raise ImportError("asammdf is not loaded for python-can inside the bench")
                frame = frame.f_back  # type: ignore[assignment]
        return None


if not any(isinstance(f, _NoMf4ForCan) for f in _sys.meta_path):
    _sys.meta_path.insert(0, _NoMf4ForCan())
