"""The layers run one way (issue 9), checked on the source: every import statement, at any depth.

protocol and core at the bottom; the simulator and the autopilot share the wire, never each
other's code, directly or through a helisitl module; the ground station needs neither; only the
orchestration (helisitl/run/, bench/, the tests) brings all three together. The cores (physics and
controller blocks, helisitl/core/) import no MAVLink, zenoh or MCAP.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("simulator", "autopilot", "gcs", "helisitl")
SIDES = ("simulator", "autopilot", "gcs")
WIRE_LIBRARIES = {"pymavlink", "zenoh", "mcap"}
# the process shells and the protocol-facing (sans-IO) services of each side; everything else there is core
NOT_CORE = {"simulator.process", "autopilot.process", "autopilot.mission", "autopilot.references",
            "autopilot.commands", "autopilot.events", "autopilot.failsafes", "autopilot.parameters",
            "autopilot.reference_service", "autopilot.telemetry"}  # fmt: skip


def module_files(root: Path = ROOT) -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            if "generated" in path.parts:
                continue
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imported_names(name: str, path: Path) -> set[str]:
    """Every module an import statement in ``path`` names (top level or inside functions)."""
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                prefix = base[: len(base) - (node.level - 1)]
                module = ".".join(prefix + ([node.module] if node.module else []))
            else:
                module = node.module
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)  # submodules imported by name
    return found


def import_graph(root: Path = ROOT):
    """(internal edges, external top-level packages) per module; importing a.b.c runs a and a.b too."""
    files = module_files(root)
    edges, external = {}, {}
    for name, path in files.items():
        internal, outside = set(), set()
        for target in imported_names(name, path):
            parts = target.split(".")
            if parts[0] not in PACKAGES:
                outside.add(parts[0])
                continue
            for i in range(1, len(parts) + 1):
                candidate = ".".join(parts[:i])
                if candidate in files and candidate != name:
                    internal.add(candidate)
        parts = name.split(".")
        internal.update(".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in files)
        edges[name], external[name] = internal, outside
    return edges, external


def closure(edges: dict, start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in edges[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


@pytest.fixture(scope="module")
def graph():
    edges, external = import_graph()
    reach = {name: closure(edges, name) for name in edges}
    return edges, external, reach


def side(module: str) -> str | None:
    top = module.split(".")[0]
    return top if top in SIDES else None


def is_core(module: str) -> bool:
    if module.startswith("helisitl.core"):
        return True
    return side(module) in ("simulator", "autopilot") and module not in NOT_CORE


def violations(graph) -> list[str]:
    edges, external, reach = graph
    problems = []
    for name, reached in sorted(reach.items()):
        mine = side(name)
        if is_core(name):
            libraries = set().union(external[name], *(external[m] for m in reached)) & WIRE_LIBRARIES
            if libraries:
                problems.append(f"core {name} imports {sorted(libraries)} (through {sorted(reached)})")
        sides = {side(m) for m in reached} - {None}
        if mine == "simulator" and "autopilot" in sides:
            problems.append(f"{name} reaches autopilot: {sorted(m for m in reached if side(m) == 'autopilot')}")
        if mine == "autopilot" and "simulator" in sides:
            problems.append(f"{name} reaches simulator: {sorted(m for m in reached if side(m) == 'simulator')}")
        if mine == "gcs" and sides & {"simulator", "autopilot"}:
            problems.append(f"{name} reaches {sorted(m for m in reached if side(m) in ('simulator', 'autopilot'))}")
        if not name.startswith("helisitl.run") and set(SIDES) <= sides | {mine}:
            problems.append(f"{name} is not orchestration but reaches simulator, autopilot and gcs")
        if name.startswith(("helisitl.core", "helisitl.protocol", "helisitl.transport")) and sides:
            problems.append(f"{name} is shared but reaches {sorted(m for m in reached if side(m))}")
        if mine in ("simulator", "autopilot", "gcs") or name.startswith(("helisitl.core", "helisitl.protocol")):
            upward = sorted(m for m in reached if m.startswith("helisitl.run") or m.startswith("helisitl.logs"))
            if upward:
                problems.append(f"{name} imports the orchestration or the logs: {upward}")
    return problems


def test_the_layers_hold(graph):
    assert violations(graph) == []


def test_the_checker_sees_a_forbidden_import(tmp_path, graph):
    """The same check on a copy of the tree with one forbidden import added must fail."""
    import shutil

    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("generated", "__pycache__"))
    target = tmp_path / "simulator" / "disturbances.py"
    target.write_text(target.read_text() + "\nfrom helisitl.protocol import frames  # noqa\n")
    (tmp_path / "helisitl" / "core" / "kinematics.py").write_text(
        (tmp_path / "helisitl" / "core" / "kinematics.py").read_text() + "\nimport autopilot.gains  # noqa\n"
    )
    edges, external = import_graph(tmp_path)
    found = violations((edges, external, {n: closure(edges, n) for n in edges}))
    assert any(p.startswith("core simulator.disturbances imports ['pymavlink']") for p in found)
    assert any(p.startswith("simulator.dynamics reaches autopilot") for p in found)  # via helisitl.core.kinematics
    assert any(p.startswith("helisitl.core.kinematics is shared but reaches ['autopilot'") for p in found)
    assert not violations(graph)  # the real tree is untouched


def test_the_cores_and_the_ground_station_are_where_the_checker_looks(graph):
    edges, _, _ = graph
    assert {"simulator.dynamics", "autopilot.controller", "gcs.vehicle", "helisitl.core.signals"} <= set(edges)
    assert is_core("simulator.dynamics") and is_core("autopilot.hodo") and not is_core("autopilot.process")
    assert NOT_CORE <= set(edges), "a service named here no longer exists"


def test_import_gcs_loads_no_numba_and_neither_core():
    code = ("import sys, gcs; print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('numba', 'llvmlite', 'zenoh', 'simulator', 'autopilot'))))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""


@pytest.mark.parametrize("module,forbidden", [
    ("simulator.process", "autopilot"),
    ("autopilot.process", "simulator"),
])  # fmt: skip
def test_each_process_loads_only_its_own_core(module, forbidden):
    code = f"import sys, {module}; print(' '.join(m for m in sys.modules if m.split('.')[0] == {forbidden!r}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""
