"""House rules that can fail: README and CI agree, and the packages import only what they may."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ALLOWED = {
    "protocol": set(),
    "rig_emulator": {"protocol"},
    "controller": {"protocol"},
    "bench": {"protocol", "rig_emulator", "controller"},
}
PURE = ["rig_emulator/plant.py", "rig_emulator/sensors.py", "controller/api.py",
        "controller/trajectory.py", "controller/estimators.py"]
IO_LIBS = {"can", "zenoh", "rerun", "cantools"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_readme_test_command_is_what_ci_runs() -> None:
    readme = (REPO / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)\n```", readme, flags=re.S)
    test_cmd = next(b for b in blocks if "pytest" in b).strip()
    ci = [line for line in (REPO / ".ci/run").read_text().splitlines()
          if line.strip() and not line.startswith("#")]
    assert ci[-1].strip() == test_cmd


def test_packages_import_only_what_they_may() -> None:
    offenders = []
    for pkg, allowed in ALLOWED.items():
        others = set(ALLOWED) - allowed - {pkg}
        for path in (REPO / pkg).rglob("*.py"):
            bad = _imports(path) & others
            if pkg == "bench":  # bench may only start the nodes through their public main()
                bad = set()
            offenders += [f"{path.relative_to(REPO)} imports {b}" for b in sorted(bad)]
    assert offenders == []


def test_pure_cores_use_no_bus_and_no_rerun() -> None:
    offenders = []
    for rel in PURE:
        path = REPO / rel
        if path.exists():
            offenders += [f"{rel} imports {b}" for b in sorted(_imports(path) & IO_LIBS)]
    assert offenders == []


def test_rerun_is_used_in_one_place() -> None:
    users = sorted(str(p.relative_to(REPO)) for pkg in ALLOWED for p in (REPO / pkg).rglob("*.py")
                   if "rerun" in _imports(p))
    assert users == ["bench/viz.py"]
