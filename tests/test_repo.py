"""House rules that can fail: the packages import only what they may, pure cores use no bus."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ALLOWED = {
    "protocol": set(),
    "rig_emulator": {"protocol"},
    "controller": {"protocol"},
    "bench": {"protocol", "rig_emulator", "controller"},
}
PURE = [
    "rig_emulator/plant.py",
    "rig_emulator/sensors.py",
    "controller/api.py",
    "controller/trajectory.py",
    "controller/estimators.py",
]
IO_LIBS = {"can", "zenoh", "rerun", "cantools"}


#: What bench may import of the nodes' packages: their public entry points, nothing else.
BENCH_MAY_USE = {"rig_emulator.cli", "controller.cli"}


def _modules(path: Path) -> set[str]:
    """Every absolute module a file imports (``from pkg import mod`` gives ``pkg.mod``)."""
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if "." in node.module:
                names.add(node.module)
            else:  # "from rig_emulator import cli": what is imported is rig_emulator.cli
                names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


def _imports(path: Path) -> set[str]:
    return {name.split(".")[0] for name in _modules(path)}


def _offenders(pkg: str, path: Path) -> list[str]:
    """What ``path`` of package ``pkg`` imports that the import rules forbid."""
    allowed = ALLOWED[pkg]
    others = set(ALLOWED) - {pkg}
    if pkg != "bench":
        bad = _imports(path) & (others - allowed)
    else:  # bench may only start the nodes through their public main()
        modules = _modules(path)
        bad = set()
        for name in modules:
            entry = any(name == m or name.startswith(m + ".") for m in BENCH_MAY_USE)
            if name.split(".")[0] in ("rig_emulator", "controller") and not entry:
                bad.add(name)
    return [f"{path.name} imports {b}" for b in sorted(bad)]


def test_packages_import_only_what_they_may() -> None:
    offenders = []
    for pkg in ALLOWED:
        for path in (REPO / pkg).rglob("*.py"):
            offenders += [f"{pkg}/{o}" for o in _offenders(pkg, path)]
    assert offenders == []


@pytest.mark.parametrize(
    ("pkg", "source", "bad"),
    [
        ("bench", "from rig_emulator.plant import advance\n", ["rig_emulator.plant"]),
        ("bench", "import controller.lugre\n", ["controller.lugre"]),
        ("bench", "from controller import config\n", ["controller.config"]),
        ("bench", "from rig_emulator.cli import main\nfrom controller import cli\n", []),
        ("controller", "from rig_emulator.params import RigParams\n", ["rig_emulator"]),
        ("protocol", "import bench.run.runner\n", ["bench"]),
        ("rig_emulator", "from protocol import codec\n", []),
    ],
)
def test_the_import_rule_catches_what_it_must(
    tmp_path: Path, pkg: str, source: str, bad: list[str]
) -> None:
    path = tmp_path / "x.py"
    path.write_text(source)
    assert _offenders(pkg, path) == [f"x.py imports {b}" for b in bad]


def test_pure_cores_use_no_bus_and_no_rerun() -> None:
    offenders = []
    for rel in PURE:
        path = REPO / rel
        if path.exists():
            offenders += [f"{rel} imports {b}" for b in sorted(_imports(path) & IO_LIBS)]
    assert offenders == []


def test_rerun_is_used_in_one_place() -> None:
    users = sorted(
        str(p.relative_to(REPO))
        for pkg in ALLOWED
        for p in (REPO / pkg).rglob("*.py")
        if "rerun" in _imports(p)
    )
    assert users == ["bench/record/viz.py"]
