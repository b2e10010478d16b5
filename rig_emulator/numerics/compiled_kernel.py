"""The compressible plant's kernel compiled by numba, which is imported on first use only.

:func:`kernel` returns :func:`rig_emulator.numerics.compressible_substep.run` compiled with
``numba.njit`` (IEEE arithmetic: no fastmath) for the one signature ``compressible.advance`` calls
it with; its ``py_func`` is ``arrowhead.run`` itself, the interpreter's version of the same source.
The functions it calls (``arrowhead``'s and ``secular``'s) are registered with numba's
``register_jitable``: they stay plain Python functions for the interpreter and are compiled into
the kernel. ``math.cbrt``, which numba does not provide, is numba's ``np.cbrt``. Nothing but the
compressible plant imports this module, so the ideal rigs, the bench and the controller never
import numba (~0.5 s).

The compiled code is cached on disk (``cache=True``): in the package's ``__pycache__``, or where
that is not writable in the user's cache directory (``NUMBA_CACHE_DIR`` overrides both); with no
usable directory it is compiled in memory in every process. numba stamps the cache with the
content of ``compressible_substep.py`` only; the stamp here also covers ``eigenvalues.py`` and
this file, so an edit of either recompiles. numba writes a cache file to a temporary name and
renames it: processes compiling at once each compile, and one of their identical files stays; a
kernel loaded from the cache is used only if it reproduces the interpreter's result on a probe
(:func:`trusted`). ``NUMBA_DISABLE_JIT=1`` gives the interpreter's kernel.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, cast

from rig_emulator.numerics import compressible_substep as arrowhead
from rig_emulator.numerics import eigenvalues as secular


class RunKernel(Protocol):
    """The type of :func:`rig_emulator.numerics.compressible_substep.run`, compiled or not."""

    def __call__(
        self,
        c: tuple[float, ...],
        y: tuple[float, ...],
        s: float,
        dt_s: float,
        hs: float,
        tolerance_m: float,
        lower_m: float,
        upper_m: float,
        min_substep_s: float,
    ) -> tuple[tuple[float, ...], float, float, int]: ...


#: arrowhead.run's arguments: 27 constants, 7 states, 7 scalars
_N_CONSTS = 27
_N_STATES = 7
_CALLEES = (
    secular.polish3,
    secular.residual_ok,
    secular.anchored,
    secular.roots_quadratic,
    secular.roots_cubic,
    secular.roots,
    arrowhead.phis_real,
    arrowhead.phis_complex,
    arrowhead.rates,
    arrowhead.no_decomposition,
    arrowhead.decompose,
    arrowhead.stage,
)
_lock = threading.Lock()
_compiled: list[Any] = []  # the dispatcher, once built


@dataclass(frozen=True)
class KernelInfo:
    """How this process got its compiled kernel."""

    cache_dir: str | None  #: where numba caches it (None: no usable directory, in memory)
    loaded: bool  #: loaded from the cache (False: compiled here)
    seconds: float  #: the time it took (import of numba included)


_info: list[KernelInfo] = []
_registered: list[bool] = []  # the callees and math.cbrt are known to numba


def kernel() -> RunKernel:
    """``arrowhead.run`` compiled (built on the first call: compiled or loaded from the cache)."""
    if not _compiled:
        with _lock:
            if not _compiled:
                t0 = time.perf_counter()
                dispatcher, cache_dir = _build()
                stats = getattr(dispatcher, "stats", None)  # NUMBA_DISABLE_JIT: none
                loaded = stats is not None and sum(stats.cache_hits.values()) > 0
                if loaded and not trusted(dispatcher):  # a stale or foreign cache entry
                    dispatcher, cache_dir, loaded = _build(cache=False)[0], None, False
                _info.append(KernelInfo(cache_dir, loaded, time.perf_counter() - t0))
                _compiled.append(dispatcher)
    return cast(RunKernel, _compiled[0])


def info() -> KernelInfo | None:
    """How the kernel was obtained; None: not built in this process."""
    return _info[0] if _info else None


def trusted(run: RunKernel) -> bool:
    """``run`` gives the interpreter's result bit for bit on a probe: 20 ms of the lab-hydraulic
    rig pushing off (a dozen substeps). A kernel loaded from the cache is checked so: numba
    writes a cache's index before its data, so a process starting while another one replaces an
    outdated entry could otherwise load the old code under the new index."""
    from rig_emulator.compressible import Interval
    from rig_emulator.params import load_rig

    p = load_rig("lab-hydraulic")
    c = Interval(p, 1, 12e6, 10e6, 10e6).consts
    y = (0.2, 1e-3, 1e-5, 11e6, 10e6, 12e6, 10e6)
    args = (c, y, 0.0, 0.02, 1e-3, 1e-8, p.stroke_min_m, p.stroke_max_m, 1e-7)
    return run(*args) == arrowhead.run(*args)


def warm_up() -> float:
    """Build the kernel and run it once (nothing to integrate); returns the seconds it took."""
    t0 = time.perf_counter()
    run = kernel()
    c = (1.0,) * _N_CONSTS
    run(c, (0.0,) * _N_STATES, 0.0, 0.0, 1e-3, 1e-8, -1.0, 1.0, 1e-7)
    return time.perf_counter() - t0


def _sources_stamp() -> str:
    """A hash of the kernel's other sources (numba's stamp covers ``compressible_substep.py``)."""
    digest = hashlib.sha256()
    for path in (Path(secular.__file__), Path(__file__)):
        try:
            digest.update(path.read_bytes())
        except OSError:  # no source beside the code (a frozen or zipped install)
            digest.update(path.name.encode())
    return digest.hexdigest()


def _build(cache: bool = True) -> tuple[Any, str | None]:
    """The dispatcher of ``arrowhead.run`` for its one signature, compiled or loaded from the
    cache (``cache`` False: compiled in memory), and its cache directory (None: no cache)."""
    import numba
    from numba import types

    if getattr(numba.config, "DISABLE_JIT", False):  # NUMBA_DISABLE_JIT=1: the interpreter's kernel
        return arrowhead.run, None
    if not _registered:
        _register()
        _registered.append(True)
    f8 = types.float64
    tuple_of: Any = types.UniTuple  # numba's type constructors carry no annotations
    signature = (tuple_of(f8, _N_CONSTS), tuple_of(f8, _N_STATES), *(f8,) * 7)
    cache_dir: str | None = None
    dispatcher = None
    if cache:
        try:
            dispatcher = numba.njit(cache=True)(arrowhead.run)
        except RuntimeError:  # no writable cache directory: compile in memory
            dispatcher = None
        else:
            cached = getattr(dispatcher, "_cache", None)  # numba's FunctionCache
            files = getattr(cached, "_cache_file", None)
            if files is not None and hasattr(files, "_source_stamp"):
                files._source_stamp = (files._source_stamp, _sources_stamp())
            cache_dir = str(getattr(cached, "cache_path", "")) or None
    if dispatcher is not None:
        try:
            dispatcher.compile(signature)
        except OSError:  # the cache directory failed while writing: compile in memory
            dispatcher = None
    if dispatcher is None:
        dispatcher, cache_dir = numba.njit(arrowhead.run), None
        dispatcher.compile(signature)
    dispatcher.disable_compile()
    return dispatcher, cache_dir


def _register() -> None:
    """Make the kernel's callees and ``math.cbrt`` known to numba (once per process)."""
    import numpy as np
    from numba import types
    from numba.extending import overload, register_jitable

    @overload(math.cbrt)
    def _cbrt(x: Any) -> Any:
        def impl(x: Any) -> Any:  # the same parameters as the typing function's
            return np.cbrt(x)

        return impl if isinstance(x, types.Float) else None

    for fn in _CALLEES:
        register_jitable(fn)
