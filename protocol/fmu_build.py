"""Build a co-simulation FMU (FMI 2.0) from a generated slave module, with pythonfmu.

The controller's and the rig's exports (:mod:`controller.fmu_export`,
:mod:`rig_emulator.fmu_export`) each write a small module whose one class derives from their
slave and carries what it needs (a datasheet or rig file as text); this builds it into an FMU and
embeds the project's packages it imports (their ``.py``, ``.toml`` and ``.dbc`` files, under
``resources/``), so that the FMU needs only a Python with the project's third-party dependencies
where it runs (pythonfmu's native slave embeds that Python).
"""

from __future__ import annotations

import hashlib
import re
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from protocol.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
#: Instantiations of one FMU that one process may make. pythonfmu 0.7's native slave drops a
#: reference to the slave module's globals it never took (``findClass`` releases the borrowed
#: ``PyModule_GetDict``) at every ``fmi2Instantiate``: with no spare references the module's
#: namespace is freed under it after the first one, and the next instantiation in the same process
#: finds another module's namespace there. Each generated module keeps this many spare references.
SPARE_INSTANTIATIONS = 4096
_EPILOGUE = f"""

# pythonfmu 0.7 drops one reference to this namespace per fmi2Instantiate (protocol/fmu_build.py)
_SPARE_REFERENCES = [globals()] * {SPARE_INSTANTIATIONS}
"""
_KEPT = ("*.py", "*.toml", "*.dbc", "py.typed")
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def model_identifier(prefix: str, name: str, content: str) -> str:
    """A C identifier for the FMU: ``prefix``, ``name`` and a digest of ``content`` (two exports
    that differ never share a module name in one process)."""
    digest = hashlib.sha256(content.encode()).hexdigest()[:8]
    return f"{prefix}_{re.sub(r'[^A-Za-z0-9]+', '_', name).strip('_')}_{digest}"


def check_out_path(out_path: str | Path, option: str = "-o") -> Path:
    """``out_path`` as a Path, if it ends in ``.fmu`` in an existing folder (else ConfigError)."""
    path = Path(out_path)
    if path.suffix != ".fmu":
        raise ConfigError(f"{option} {str(path)!r}: an FMU's file name ends in .fmu")
    if not path.parent.is_dir():
        raise ConfigError(f"{option} {str(path)!r}: no such folder {str(path.parent)!r}")
    return path


def _stage(packages: Sequence[str], into: Path) -> list[Path]:
    staged = []
    for name in packages:
        source = ROOT / name
        target = into / name
        for pattern in _KEPT:
            for file in source.rglob(pattern):
                if "__pycache__" in file.parts:
                    continue
                dest = target / file.relative_to(source)
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(file, dest)
        staged.append(target)
    return staged


def build_fmu(identifier: str, module_text: str, out_path: Path, packages: Sequence[str]) -> Path:
    """Build ``out_path`` from the slave module ``module_text`` whose class is ``identifier``,
    with the project's ``packages`` (e.g. ``("controller", "protocol")``) embedded.

    :raises ConfigError: pythonfmu is not installed, or ``identifier`` is not one.
    """
    if not _IDENTIFIER.fullmatch(identifier):
        raise ConfigError(f"FMU model identifier {identifier!r} is not a C identifier")
    try:
        from pythonfmu import FmuBuilder
    except ImportError:
        raise ConfigError(
            "exporting an FMU needs pythonfmu: pip install 'shield-hil[fmi]'"
        ) from None
    with tempfile.TemporaryDirectory(prefix="shield-fmu-build-") as tmp:
        script_dir = Path(tmp) / "script"
        script_dir.mkdir()
        script = script_dir / f"{identifier}.py"
        script.write_text(module_text + _EPILOGUE)
        staged = _stage(packages, Path(tmp) / "packages")
        path_before = list(sys.path)
        try:
            built = FmuBuilder.build_FMU(script, dest=out_path, project_files=staged)
        finally:
            sys.path[:] = path_before  # the builder puts the script's folder on sys.path
            sys.modules.pop(identifier, None)  # and imports it: the FMU imports its own copy
    return Path(built)
