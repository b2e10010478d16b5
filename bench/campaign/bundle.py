"""What a campaign's cells need of the user's own code, packed once on the client.

A controller ``module:Class`` that is not installed on the workers (a law module beside the
campaign file, a package in the working folder) travels with the cells: the top-level module or
package it lives in is zipped here (``.py`` and data files, no caches), scattered to every
worker once, unpacked into the worker's folder and put first on the cell host's ``sys.path`` and
``PYTHONPATH`` for that cell only. A module importable from anywhere but the working folder and
the campaign file's folder (an installed package) is expected on the workers and not shipped.
"""

from __future__ import annotations

import importlib.util
import io
import sys
import zipfile
from collections.abc import Iterable
from pathlib import Path

from protocol.errors import ConfigError

SKIP_DIRS = {"__pycache__", ".git", ".mypy_cache", ".pytest_cache", ".ruff_cache", "node_modules"}
MAX_FILE_BYTES = 4 * 2**20  # a bigger file in a law's package is not shipped
MAX_BUNDLE_BYTES = 64 * 2**20


def _roots(controllers: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(c.split(":", 1)[0].split(".")[0] for c in controllers if ":" in c))


def _origin(top: str, search: list[Path]) -> Path | None:
    """The file or package folder of top-level module ``top`` when it is found in ``search``."""
    old = list(sys.path)
    sys.path[:0] = [str(p) for p in search]
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        spec = None
    finally:
        sys.path[:] = old
    if spec is None or not spec.origin or spec.origin in ("built-in", "frozen"):
        return None
    origin = Path(spec.origin).resolve()
    where = origin.parent if origin.name == "__init__.py" else origin
    if not any(where.is_relative_to(p.resolve()) for p in search):
        return None  # installed: the workers have it too
    return where


def make_bundle(controllers: Iterable[str], search: Iterable[Path]) -> bytes | None:
    """Zip bytes of the user modules the ``controllers`` name (None: nothing to ship)."""
    folders = list(dict.fromkeys(Path(p).resolve() for p in search))
    buffer = io.BytesIO()
    shipped = 0
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for top in _roots(controllers):
            where = _origin(top, folders)
            if where is None:
                continue
            shipped += 1
            files = [where] if where.is_file() else sorted(where.rglob("*"))
            base = where.parent
            for path in files:
                if not path.is_file() or SKIP_DIRS & set(path.relative_to(base).parts):
                    continue
                if path.suffix in (".pyc", ".pyo") or path.stat().st_size > MAX_FILE_BYTES:
                    continue
                zf.write(path, path.relative_to(base).as_posix())
    data = buffer.getvalue()
    if len(data) > MAX_BUNDLE_BYTES:
        raise ConfigError(
            f"the user modules of the controllers ({', '.join(_roots(controllers))}) pack to "
            f"{len(data) / 2**20:.0f} MB, over {MAX_BUNDLE_BYTES // 2**20} MB: install them on "
            "the workers instead"
        )
    return data if shipped else None
