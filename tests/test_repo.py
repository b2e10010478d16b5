"""House rules that can fail: the packages and their sub-packages import only what they may, in no
circle; pure cores use no bus. The rules are drawn in docs/architecture.md."""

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

#: Which sub-package ("room") may import which, within a package. A module at the top of the
#: package (its entry points: the CLI, the pytest plugin) may import every room; a room imports
#: nothing of the top, and a room not listed here is refused until its rules are written.
ROOMS = {
    "bench": {
        "scenario": set(),
        "record": {"scenario"},
        "run": {"scenario", "record"},
        "report": {"scenario", "record"},
        "campaign": {"scenario", "record", "run", "report"},
    },
    "rig_emulator": {"numerics": set()},
}
#: What a room may import of its package's top-level modules (beside its allowed rooms).
ROOM_MAY_USE_TOP = {
    # the parameter sets, and the compressible plant whose kernel the numerics compile (its
    # interval's constants, the probe of the kernel's self-check); never the node or its parts
    ("rig_emulator", "numerics"): {
        "rig_emulator.params",
        "rig_emulator.hydraulics",
        "rig_emulator.compressible",
    },
}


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


def _module_of(path: Path, root: Path) -> str:
    """``bench/run/loop.py`` -> ``bench.run.loop``; a package's ``__init__`` is the package."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def graph(root: Path, pkg: str) -> dict[str, set[str]]:
    """The modules of ``pkg`` under ``root`` and the modules of ``pkg`` each imports: at the top,
    in a function or under ``TYPE_CHECKING`` alike (``from a import b`` gives ``a.b`` when that is
    a module, else ``a``)."""
    files = {_module_of(p, root): p for p in (root / pkg).rglob("*.py")}
    edges: dict[str, set[str]] = {}
    for name, path in files.items():
        out: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    out.add(sub if sub in files else node.module)
        edges[name] = {m for m in out if m == pkg or m.startswith(pkg + ".")} - {name}
    return edges


def _room(module: str) -> str:
    """The room of a module: ``bench.run.loop`` -> ``run``; a top-level module -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 else ""


def room_offenders(pkg: str, edges: dict[str, set[str]]) -> list[str]:
    """Every import of ``edges`` that the rooms of ``pkg`` forbid."""
    rooms = ROOMS[pkg]
    bad = []
    for src, targets in sorted(edges.items()):
        room = _room(src)
        if not room:  # the top of the package may use every room; a room is a module's folder
            continue
        if room not in rooms:
            bad.append(f"{src}: the room {pkg}/{room}/ has no import rules")
            continue
        for dst in sorted(targets):
            to = _room(dst)
            if to == room:
                continue
            if not to:
                if dst not in ROOM_MAY_USE_TOP.get((pkg, room), set()):
                    bad.append(f"{src} imports {dst}: back up to the top of {pkg}")
            elif to not in rooms[room]:
                bad.append(f"{src} imports {dst}: {room}/ may not import {to}/")
    return bad


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``edges``: each set of modules that reach each other (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = []
            while True:
                w = stack.pop()
                scc.append(w)
                if w == v:
                    break
            if len(scc) > 1:
                found.append(sorted(scc))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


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


@pytest.mark.parametrize("pkg", sorted(ROOMS))
def test_the_rooms_of_a_package_import_only_what_they_may(pkg: str) -> None:
    assert room_offenders(pkg, graph(REPO, pkg)) == []


def test_bench_has_no_import_circle() -> None:
    assert circles(graph(REPO, "bench")) == []


def test_every_room_says_what_it_holds_and_may_import() -> None:
    for pkg, rooms in ROOMS.items():
        for room in rooms:
            doc = ast.get_docstring(ast.parse((REPO / pkg / room / "__init__.py").read_text()))
            assert doc and "May import:" in doc, f"{pkg}/{room}/__init__.py"


@pytest.mark.parametrize(
    ("edges", "bad"),
    [
        ({"bench.scenario.parse": {"bench.scenario.model"}}, []),
        ({"bench.cli": {"bench.run.runner", "bench.campaign.command"}}, []),
        ({"bench.run.runner": {"bench.record.folder", "bench.scenario.load"}}, []),
        (
            {"bench.scenario.parse": {"bench.run.runner"}},
            ["bench.scenario.parse imports bench.run.runner: scenario/ may not import run/"],
        ),
        (
            {"bench.record.export": {"bench.report.page"}},
            ["bench.record.export imports bench.report.page: record/ may not import report/"],
        ),
        (
            {"bench.run.loop": {"bench.cli"}},
            ["bench.run.loop imports bench.cli: back up to the top of bench"],
        ),
        (
            {"bench.viewer.app": {"bench.run.loop"}},
            ["bench.viewer.app: the room bench/viewer/ has no import rules"],
        ),
    ],
)
def test_the_room_rule_catches_what_it_must(edges: dict[str, set[str]], bad: list[str]) -> None:
    assert room_offenders("bench", edges) == bad


def test_the_numerics_may_not_reach_the_node() -> None:
    edges = {"rig_emulator.numerics.eigenvalues": {"rig_emulator.params", "rig_emulator.node"}}
    assert room_offenders("rig_emulator", edges) == [
        "rig_emulator.numerics.eigenvalues imports rig_emulator.node: back up to the top of "
        "rig_emulator"
    ]


@pytest.mark.parametrize(
    ("edges", "found"),
    [
        ({"a": {"b"}, "b": {"c"}, "c": set()}, []),
        ({"a": {"b"}, "b": {"a"}}, [["a", "b"]]),
        ({"s": {"p"}, "p": {"n"}, "n": {"s"}, "x": {"s"}}, [["n", "p", "s"]]),
        ({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}, [["a", "b"], ["c", "d"]]),
    ],
)
def test_the_circle_finder_finds_every_circle(
    edges: dict[str, set[str]], found: list[list[str]]
) -> None:
    assert circles(edges) == found


def test_the_graph_is_read_from_the_files(tmp_path: Path) -> None:
    """A tree that breaks a rule with a lazy import and one under ``TYPE_CHECKING``, and that
    holds a circle: the graph read from its files shows both."""
    files = {
        "bench/__init__.py": "",
        "bench/scenario/__init__.py": "",
        "bench/scenario/model.py": "def f():\n    from bench.run import runner\n",
        "bench/run/__init__.py": "",
        "bench/run/runner.py": "from bench.run import results\n",
        "bench/run/results.py": (
            "from typing import TYPE_CHECKING\n"
            "if TYPE_CHECKING:\n    from bench.run.runner import BenchRun\n"
        ),
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    edges = graph(tmp_path, "bench")
    assert edges["bench.run.runner"] == {"bench.run.results"}
    assert room_offenders("bench", edges) == [
        "bench.scenario.model imports bench.run.runner: scenario/ may not import run/"
    ]
    assert circles(edges) == [["bench.run.results", "bench.run.runner"]]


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
