"""The layers run one way, checked on the source: every import statement, at any depth.

Ranks, lowest first; a module imports its own layer or a layer of a lower rank, never one above it
and never another layer of its own rank:

    0 core (helisitl/core/, and the bare ``helisitl`` package)   pure math, no I/O
    1 protocol (helisitl/protocol/)                             the dialect, its constants, one codec
    2 transport (helisitl/transport/)                           the bus and the UDP bridge
    3 analysis (helisitl/analysis/)                             scoring runs (the metrics contract): numpy
    3 simulator/, autopilot/, gcs/                              the three sides: they share the wire
                                                                (protocol, transport), never each other's code
    4 logs (helisitl/logs/)                                     recording and reading runs; heli-log scores
                                                                them, so the analysis lies below the logs
    5 run (helisitl/run/)                                       orchestration: the only layer that brings
                                                                the three sides together (and the testing
                                                                layer above it, which flies runs the same way)
    6 testing (helisitl/testing/, and the deprecated aliases helisitl/run/testing.py, hostile.py and
      pytest_plugin.py that keep the old import paths working: they import the testing layer, so they are of it)

The sides sit beside the analysis, above the transport: the analysis and the logs serve every side and
the run, so they import no side (nor does any side import them), and a side reaches no other side through a
shared module either. The cores (physics and controller blocks, helisitl/core/) import no MAVLink, zenoh or
MCAP. No import cycle, between modules, at any depth (an ``import`` inside a function included): a cycle
is a layering nobody can state. A package importing its own submodules (``gcs/__init__`` re-exporting
``gcs.vehicle``) is not a cycle with them: importing ``gcs.vehicle`` runs ``gcs/__init__`` first, an edge
that counts for the ranks but not for the cycles.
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
NOT_CORE = {"simulator.process", "simulator.vehicle", "simulator.world", "simulator.frame_loop",
            "autopilot.process", "autopilot.mission", "autopilot.references",
            "autopilot.commands", "autopilot.arming", "autopilot.services.mission",
            "autopilot.services.reference_table", "autopilot.services.commands", "autopilot.services.events",
            "autopilot.services.failsafes", "autopilot.services.parameter_protocol",
            "autopilot.services.reference_updates", "autopilot.services.telemetry", "autopilot.services.arming",
            "autopilot.services.timesync", "autopilot.services.modes", "autopilot.services.mission_execution",
            "autopilot.services.helm", "autopilot.options", "autopilot.user_parameters",
            "autopilot.control_step", "autopilot.link_watch"}  # fmt: skip
# (module prefix, layer, rank): the longest matching prefix gives a module its layer (module doc)
LAYERS = (("helisitl", "core", 0), ("helisitl.core", "core", 0), ("helisitl.protocol", "protocol", 1),
          ("helisitl.transport", "transport", 2), ("simulator", "simulator", 3), ("autopilot", "autopilot", 3),
          ("gcs", "gcs", 3), ("helisitl.analysis", "analysis", 3), ("helisitl.logs", "logs", 4),
          ("helisitl.run", "run", 5), ("helisitl.testing", "testing", 6),
          # deprecated aliases of helisitl.testing (the old paths): testing, so nothing in the run may import them
          ("helisitl.run.testing", "testing", 6), ("helisitl.run.hostile", "testing", 6),
          ("helisitl.run.pytest_plugin", "testing", 6))  # fmt: skip
ORCHESTRATION_RANK = 5  # the run, and the testing layer above it (which flies runs as the run does)
SHARED = ("core", "protocol", "transport", "logs", "analysis")  # serve every side: reach none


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


def named_imports(name: str, path: Path, files: dict) -> set[str]:
    """The modules of this tree that the import statements in ``path`` name: for ``from P import a``,
    ``P.a`` if that is a module, else ``P``; no parent package that only runs first (module doc)."""
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]

    def deepest(target: str) -> str | None:
        parts = target.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in files:
                return ".".join(parts[:i])
        return None

    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(deepest(alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                module = ".".join(base[: len(base) - (node.level - 1)] + ([node.module] if node.module else []))
            else:
                module = node.module
            for alias in node.names:
                found.add(f"{module}.{alias.name}" if f"{module}.{alias.name}" in files else deepest(module))
    return found - {None, name}


def named_graph(root: Path = ROOT) -> dict[str, set[str]]:
    files = module_files(root)
    return {name: named_imports(name, path, files) for name, path in files.items()}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a -> ... -> a) per strongly connected group of modules, found by Tarjan's algorithm."""
    index, low, on_stack, stack, groups = {}, {}, set(), [], []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return [_a_cycle_in(edges, group) for group in groups]


def _a_cycle_in(edges: dict, group: set[str]) -> list[str]:
    """The shortest path from the group's first module back to itself, inside the group."""
    start = min(group)
    paths, todo = {start: [start]}, [start]
    while todo:
        v = todo.pop(0)
        for w in sorted(edges[v] & group):
            if w == start:
                return paths[v] + [start]
            if w not in paths:
                paths[w] = paths[v] + [w]
                todo.append(w)
    raise AssertionError(group)


def layer_of(module: str) -> tuple[str, int]:
    matches = [(prefix, layer, rank) for prefix, layer, rank in LAYERS
               if module == prefix or module.startswith(prefix + ".")]  # fmt: skip
    assert matches, f"{module} has no layer: give it one in LAYERS"
    _, layer, rank = max(matches, key=lambda m: len(m[0]))
    return layer, rank


def rank_violations(edges: dict[str, set[str]], reach: dict[str, set[str]]) -> list[str]:
    problems = []
    for name, targets in sorted(edges.items()):
        layer, rank = layer_of(name)
        for target in sorted(targets):
            other, other_rank = layer_of(target)
            if other != layer and other_rank >= rank:
                problems.append(f"{name} ({layer}, rank {rank}) imports {target} ({other}, rank {other_rank})")
        if layer in SHARED:
            reached = sorted(m for m in reach[name] if side(m))
            if reached:
                problems.append(f"{name} is shared ({layer}) but reaches {reached}")
    return problems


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
        if layer_of(name)[1] < ORCHESTRATION_RANK and set(SIDES) <= sides | {mine}:
            problems.append(f"{name} is not orchestration but reaches simulator, autopilot and gcs")
    return problems + rank_violations(edges, reach)


def test_the_layers_hold(graph):
    problems = violations(graph)
    assert not problems, "imports against the layers:\n" + "\n".join(problems)


def test_no_import_cycle():
    found = cycles(named_graph())
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(cycle) for cycle in found)


def alias_modules(root: Path = ROOT) -> set[str]:
    """The modules kept only so that an old import path keeps working (their docstring begins "Alias")."""
    return {name for name, path in module_files(root).items() if ast.get_docstring(ast.parse(path.read_text()))
            and ast.get_docstring(ast.parse(path.read_text())).startswith("Alias")}  # fmt: skip


def test_the_product_imports_no_alias():
    """The aliases are for users' code: the product imports a module where it lives, so an alias can be dropped
    one day without touching the product."""
    aliases = alias_modules()
    assert "autopilot.registry" in aliases and "helisitl.run.metrics" in aliases  # the checker sees them
    found = {name: sorted(targets & aliases) for name, targets in named_graph().items()
             if name not in aliases and targets & aliases}  # fmt: skip
    assert not found, f"product modules importing an alias: {found}"


def test_every_module_has_a_layer(graph):
    edges, _, _ = graph
    for name in edges:
        layer_of(name)


def test_the_checker_sees_a_forbidden_import(tmp_path, graph):
    """The same check on a copy of the tree with one forbidden import added must fail."""
    _tree_copy(tmp_path)
    target = tmp_path / "simulator" / "disturbances.py"
    target.write_text(target.read_text() + "\nfrom helisitl.protocol import frames  # noqa\n")
    (tmp_path / "helisitl" / "core" / "kinematics.py").write_text(
        (tmp_path / "helisitl" / "core" / "kinematics.py").read_text() + "\nimport autopilot.gains  # noqa\n"
    )
    edges, external = import_graph(tmp_path)
    found = violations((edges, external, {n: closure(edges, n) for n in edges}))
    assert any(p.startswith("core simulator.disturbances imports ['pymavlink']") for p in found)
    assert any(p.startswith("simulator.dynamics reaches autopilot") for p in found)  # via helisitl.core.kinematics
    assert any(p.startswith("helisitl.core.kinematics is shared (core) but reaches ['autopilot'") for p in found)
    assert "helisitl.core.kinematics (core, rank 0) imports autopilot.gains (autopilot, rank 3)" in found
    assert not violations(graph)  # the real tree is untouched


def _tree_copy(tmp_path: Path) -> Path:
    import shutil

    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("generated", "__pycache__"))
    return tmp_path


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


def test_the_checker_sees_an_upward_import_and_a_cycle_at_any_depth(tmp_path):
    """A copy of the tree with the logs importing the run, a side importing the logs, and a cycle of three
    modules closed by an import inside a function: each is named."""
    root = _tree_copy(tmp_path)
    _append(root / "helisitl" / "logs" / "loginfo.py", "\nfrom helisitl.run import compare  # noqa\n")
    _append(root / "gcs" / "items.py", "\nimport helisitl.logs.logread  # noqa\n")
    _append(root / "helisitl" / "logs" / "logread.py", "\n\ndef _late():\n    from . import logexport  # noqa\n")
    edges, external = import_graph(root)
    found = violations((edges, external, {n: closure(edges, n) for n in edges}))
    assert "helisitl.logs.loginfo (logs, rank 4) imports helisitl.run.compare (run, rank 5)" in found
    assert "gcs.items (gcs, rank 3) imports helisitl.logs.logread (logs, rank 4)" in found
    assert any(p.startswith("helisitl.logs.loginfo is shared (logs) but reaches ['autopilot") for p in found)
    # logexport -> logread (its own import) -> logexport (the one in the function)
    assert ["helisitl.logs.logexport", "helisitl.logs.logread", "helisitl.logs.logexport"] in cycles(named_graph(root))


def test_a_package_importing_its_own_submodules_is_no_cycle():
    edges = named_graph()
    assert "gcs.vehicle" in edges["gcs"] and "gcs" not in edges["gcs.vehicle"]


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
    ("simulator.world", "autopilot"),
    ("autopilot.process", "simulator"),
])  # fmt: skip
def test_each_process_loads_only_its_own_core(module, forbidden):
    code = f"import sys, {module}; print(' '.join(m for m in sys.modules if m.split('.')[0] == {forbidden!r}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""
