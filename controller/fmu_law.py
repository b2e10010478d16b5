"""A co-simulation FMU as a control law: ``--law fmu:PATH.fmu`` (FMI 2.0 or 3.0, through fmpy).

:class:`FmuLaw` implements :class:`controller.api.ControlLaw`: each ``step`` sets the FMU's inputs
from the measurement and the reference (:mod:`controller.fmu_model` maps them), advances the FMU
over one period from t_k and reads the thrust (and the diagnostics it has). The output after the
step is the command of step k: a sampled controller computes it in its step, as a law does.

Like a user's ``module:Class``, an FMU runs in the law host (:mod:`controller.sandbox`), never in
the node's process: a crash in its native code ends the host, a step that never returns spends
the compute budget, a failed ``doStep`` or a thrust that is not a finite number raises
:class:`~protocol.errors.LawError`; each is a latched DUT fault with its reason, and the node
lives. A new run (``initial_state``) resets the FMU (``fmi2Reset``/``fmi3Reset``) and initialises
it again at the run's first step time.
"""

from __future__ import annotations

import collections
import math
import shutil
import sys
import tempfile
from collections.abc import Mapping
from typing import Any

from controller.api import Command, Diagnostics, Measurement, PlantSpec, Reference
from controller.fmu_model import (
    FMU_PREFIX,
    SATURATION_CODES,
    FmuInterface,
    Port,
    check_spec,
)
from protocol.errors import LawError

__all__ = ["FMU_PREFIX", "FmuLaw", "FmuLawFactory"]

#: FMU log messages kept for a fault's reason
_LOG_KEPT = 8
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


def _inputs(m: Measurement, r: Reference) -> dict[str, float]:
    return {
        "position_m": m.position_m,
        "velocity_m_per_s": m.velocity_m_per_s,
        "reference_position_m": r.x_d_m,
        "reference_velocity_m_per_s": r.v_d_m_per_s,
        "reference_acceleration_m_per_s2": r.a_d_m_per_s2,
        "period_s": m.dt_s,
    }


class FmuLaw:
    """The FMU of ``interface`` as a control law (see the module docstring).

    :param interface: the checked interface (:func:`controller.fmu_model.check_spec`).
    :param plant: the controller's datasheet view (its period is the first step's step size).
    """

    def __init__(self, interface: FmuInterface, plant: PlantSpec) -> None:
        import fmpy

        self.interface = interface
        self.plant = plant
        self.name = f"{FMU_PREFIX}{interface.path}"
        self.log: collections.deque[str] = collections.deque(maxlen=_LOG_KEPT)
        self._dir = tempfile.mkdtemp(prefix="shield-fmu-")
        self._fresh = True
        self._time_s = 0.0
        try:
            fmpy.extract(str(interface.path), unzipdir=self._dir)
            self._fmu = self._instantiate()
        except BaseException:
            shutil.rmtree(self._dir, ignore_errors=True)
            raise
        by_type: dict[str, list[Port]] = collections.defaultdict(list)
        for port in interface.inputs:
            by_type[port.fmi_type].append(port)
        self._input_groups = [
            (getattr(self._fmu, f"set{t}"), [p.value_reference for p in ports], ports)
            for t, ports in by_type.items()
        ]
        outputs = (interface.thrust, *interface.diagnostics)
        by_out: dict[str, list[Port]] = collections.defaultdict(list)
        for port in outputs:
            by_out[port.fmi_type].append(port)
        self._output_groups = [
            (getattr(self._fmu, f"get{t}"), [p.value_reference for p in ports], ports)
            for t, ports in by_out.items()
        ]

    # ---- the FMU's life ---------------------------------------------------------------------

    def _instantiate(self) -> Any:
        itf = self.interface
        common = {
            "guid": itf.guid,
            "unzipDirectory": self._dir,
            "modelIdentifier": itf.model_identifier,
            "instanceName": "shield-hil",
        }
        if itf.fmi_version == "2.0":
            from fmpy import calloc, free
            from fmpy.fmi2 import (
                FMU2Slave,
                fmi2CallbackAllocateMemoryTYPE,
                fmi2CallbackFreeMemoryTYPE,
                fmi2CallbackFunctions,
                fmi2CallbackLoggerTYPE,
            )
            from fmpy.logging import addLoggerProxy

            def logger2(_env: Any, _name: Any, status: int, _cat: Any, message: bytes) -> None:
                self._note(status, message)

            callbacks = fmi2CallbackFunctions()
            callbacks.logger = fmi2CallbackLoggerTYPE(logger2)
            callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            addLoggerProxy(_byref(callbacks))
            self._callbacks = callbacks  # kept alive as long as the instance
            fmu = FMU2Slave(**common)
            self._guard("fmi2Instantiate", fmu.instantiate, callbacks=callbacks)
        else:
            from fmpy.fmi3 import FMU3Slave

            def logger3(_env: Any, status: int, _cat: Any, message: bytes) -> None:
                self._note(status, message)

            fmu = FMU3Slave(
                guid=common["guid"],
                unzipDirectory=common["unzipDirectory"],
                modelIdentifier=common["modelIdentifier"],
                instanceName=common["instanceName"],
            )
            self._guard("fmi3InstantiateCoSimulation", fmu.instantiate, logMessage=logger3)
        return fmu

    def _note(self, status: int, message: bytes | None) -> None:
        text = (message or b"").decode("utf-8", "replace").strip()
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        self.log.append(f"[{label}] {text}")
        if status >= 1:
            print(f"fmu {self.interface.path.name}: [{label}] {text}", file=sys.stderr)

    def _guard(self, what: str, call: Any, *args: Any, **kwargs: Any) -> Any:
        """``call(*args, **kwargs)``; an FMI error is a :class:`LawError` with the FMU's log."""
        self.log.clear()
        try:
            return call(*args, **kwargs)
        except LawError:
            raise
        except Exception as err:
            said = " | ".join(line for line in self.log if line)
            tail = f"; the FMU logged: {said[:300]}" if said else ""
            error = str(err).rstrip(".") or type(err).__name__
            raise LawError(f"FMU {self.interface.path.name!r}: {what}: {error}{tail}") from None

    def close(self) -> None:
        """Free the instance and its extracted files (idempotent)."""
        fmu = getattr(self, "_fmu", None)
        self._fmu = None
        if fmu is not None:
            try:
                fmu.freeInstance()
            except Exception:  # an instance that failed may not be freed: the files go anyway
                pass
        shutil.rmtree(self._dir, ignore_errors=True)

    def _initialise(self, t0_s: float, measurement: Measurement, reference: Reference) -> None:
        fmu = self._fmu
        v2 = self.interface.fmi_version == "2.0"
        if not self._fresh:
            self._guard("reset", fmu.reset)
        self._fresh = False
        for start in self.interface.starts:
            setter = getattr(fmu, f"set{start.fmi_type}")
            self._guard(
                f"start value of {start.name!r}", setter, [start.value_reference], [start.value]
            )
        if v2:
            self._guard("setupExperiment", fmu.setupExperiment, startTime=t0_s)
            self._guard("enterInitializationMode", fmu.enterInitializationMode)
        else:
            self._guard("enterInitializationMode", fmu.enterInitializationMode, startTime=t0_s)
        self._set_inputs(measurement, reference)
        self._guard("exitInitializationMode", fmu.exitInitializationMode)
        self._time_s = t0_s

    def _set_inputs(self, m: Measurement, r: Reference) -> None:
        values = _inputs(m, r)
        for setter, refs, ports in self._input_groups:
            scaled = [values[p.role] * p.scale for p in ports]
            self._guard("setting its inputs", setter, refs, scaled)

    # ---- the ControlLaw interface -------------------------------------------------------------

    def initial_state(self, measurement: Measurement, reference: Reference) -> int:
        if self._fmu is None:
            raise LawError(f"FMU {self.interface.path.name!r} was closed")
        self._initialise(measurement.t_s, measurement, reference)
        return 0

    def step(
        self, state: int, measurement: Measurement, reference: Reference
    ) -> tuple[int, Command]:
        fmu = self._fmu
        if fmu is None:
            raise LawError(f"FMU {self.interface.path.name!r} was closed")
        m = measurement
        self._set_inputs(m, reference)
        h = m.dt_s if m.dt_s > 0.0 and math.isfinite(m.dt_s) else self.plant.period_s
        t = m.t_s
        done = self._guard(
            f"doStep at t = {t:.6g} s",
            fmu.doStep,
            currentCommunicationPoint=t,
            communicationStepSize=h,
        )
        if self.interface.fmi_version == "3.0" and isinstance(done, tuple) and done[1]:
            raise LawError(f"FMU {self.interface.path.name!r}: asked to terminate at t = {t:.6g} s")
        self._time_s = t + h
        read: dict[str, Any] = {}
        for getter, refs, ports in self._output_groups:
            values = self._guard("reading its outputs", getter, refs)
            read.update({p.role: (v, p) for v, p in zip(values, ports, strict=True)})
        value, port = read["thrust_N"]
        thrust = float(value) / port.scale
        if not math.isfinite(thrust):
            raise LawError(
                f"FMU {self.interface.path.name!r}: output {port.name!r} is {value!r} after "
                f"doStep at t = {t:.6g} s (a thrust must be a finite number)"
            )
        return state + 1, Command(thrust, self._diagnostics(read, t))

    def _diagnostics(self, read: Mapping[str, Any], t: float) -> Diagnostics:
        values: dict[str, Any] = {}
        for role, (value, port) in read.items():
            if role == "thrust_N":
                continue
            if port.kind == "boolean":
                values[role] = bool(value)
            elif port.kind == "integer":
                code = int(value)
                if role == "saturation":
                    if not 0 <= code < len(SATURATION_CODES):
                        raise LawError(
                            f"FMU {self.interface.path.name!r}: output {port.name!r} is {code} "
                            f"at t = {t:.6g} s; valid: 0 None, 1 Lower, 2 Upper"
                        )
                    values[role] = SATURATION_CODES[code]
                else:
                    values[role] = float(code) / port.scale
            else:
                values[role] = float(value) / port.scale
        return Diagnostics(**values)


def _byref(obj: Any) -> Any:
    from ctypes import byref

    return byref(obj)


class FmuLawFactory:
    """How the registry builds ``fmu:PATH``: ``from_config(plant, table)`` as a law class does."""

    def __init__(self, spec: str) -> None:
        self.spec = spec

    def from_config(self, plant: PlantSpec, gains: Mapping[str, Any]) -> FmuLaw:
        """The FMU law; :class:`~protocol.errors.ConfigError` when its description does not fit
        the table, :class:`LawError` when it cannot be instantiated."""
        return FmuLaw(check_spec(self.spec, gains), plant)
