"""Print the pins for .ci/constraints.txt: every package the test install pulls, at the version
installed in this environment.

    python3 .ci/constraints.py > .ci/constraints.txt

It reads the requirements of pyproject.toml (the runtime ones and those of the `test` extra,
following the extras it names), then walks their requirements through the installed metadata.
A package that is required but not installed is an error: install first, then pin.
"""

from __future__ import annotations

import sys
import tomllib
from importlib import metadata
from pathlib import Path
from typing import Any

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _top_level(project: dict[str, Any], extras: list[str]) -> list[Requirement]:
    name = canonicalize_name(project["name"])
    optional = project.get("optional-dependencies", {})
    found = [Requirement(line) for line in project.get("dependencies", [])]
    todo, seen = list(extras), set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for line in optional.get(extra, []):
            req = Requirement(line)
            if canonicalize_name(req.name) == name:  # "shield-hil[campaign]"
                todo += sorted(req.extras)
            else:
                found.append(req)
    return found


def pins(extras: list[str]) -> dict[str, str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    todo = _top_level(project, extras)
    result: dict[str, str] = {}
    while todo:
        req = todo.pop()
        key = canonicalize_name(req.name)
        if key in result:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            sys.exit(f"{req.name} is required but not installed: install it, then pin")
        result[key] = f"{dist.metadata['Name']}=={dist.version}"
        for line in dist.requires or []:
            sub = Requirement(line)
            wanted = [{"extra": e} for e in req.extras] or [{"extra": ""}]
            if sub.marker is None or any(sub.marker.evaluate(env) for env in wanted):
                todo.append(sub)
    return result


def main() -> None:
    print('# Pins of every package `pip install -e ".[test]"` pulls, at the versions the suite')
    print("# was last run with. Regenerate: python3 .ci/constraints.py > .ci/constraints.txt")
    for _, line in sorted(pins(["test"]).items()):
        print(line)


if __name__ == "__main__":
    main()
