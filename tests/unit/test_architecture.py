"""The folder tree is the architecture (docs/DESIGN.md, "Layers"): these tests read the
production code's imports and definitions and fail when a layer rule or a size limit is
broken. They parse source text only; nothing is imported or run."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("fleet", "agents", "leader", "camera_sim", "plant_sim", "recorder", "analysis",
            "orchestration", "ros2_bridge", "ros2_sim", "planner")
# Pure mathematics: numpy in, results out. No transport, no pydantic scenario, no CLI error
# tree (a maths error is mapped to an exit code only at the command line).
MATHS = ("fleet.geometry", "agents.cbf", "agents.control", "agents.consensus",
         "agents.trust", "leader.ellipse", "plant_sim.dynamics",
         "camera_sim.noise", "planner", "planner.world", "planner.collide", "planner.se2",
         "planner.track")
MATHS_FORBIDDEN = ("zenoh", "pydantic", "fleet.errors", "fleet.runtime", "fleet.net",
                   "fleet.wire")
MAX_FUNCTION_LINES = 80
MAX_FILE_LINES = 600
MAX_PARAMETERS = 8
# Kept on purpose, with the reason (docs/DESIGN.md repeats them).
FUNCTION_EXCEPTIONS: dict[str, str] = {}
PARAMETER_EXCEPTIONS: dict[str, str] = {
    # the public, documented signature of the filter (README, docs/CBF_API.md): keyword
    # arguments that mirror the paper's symbols; everything inside takes a CbfParams object
    "agents.cbf.safe_input": "public API kept as it is (issue 10)",
    # the rows of safe_input's QP for the same keyword arguments (bench, tests, docs); a thin
    # wrapper over CbfParams + CbfScene -> build_rows, which take objects
    "agents.cbf.build_constraints": "safe_input's keyword signature, for its rows",
    # transitional keyword form: agents/robot.py still calls it per tick; the rule itself is
    # agents.control.DeadlockRule (validated once) with nudge(u, p, goal, speed=, still_s=)
    "agents.control.deadlock_nudge": "public keyword form of DeadlockRule.nudge (tests, docs)",
}


def _modules() -> dict[str, Path]:
    out = {"orchestrator": ROOT / "orchestrator.py"}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()
TREES = {name: ast.parse(path.read_text(), filename=str(path)) for name, path in MODULES.items()}


def _imports(name: str) -> set[str]:
    """Every module `name` imports, at module level, inside functions or under
    TYPE_CHECKING alike (all of them are dependencies of the design)."""
    found: set[str] = set()
    for node in ast.walk(TREES[name]):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def _unit(module: str) -> str | None:
    """The architectural unit of a module: `fleet.<sub>` inside the library, else its
    top-level package; None for third-party modules."""
    parts = module.split(".")
    if parts[0] == "fleet":
        return ".".join(parts[:2]) if len(parts) > 1 else "fleet"
    if parts[0] in (*PACKAGES, "orchestrator"):
        return parts[0]
    return None


def _unit_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = defaultdict(set)
    for name in MODULES:
        src = _unit(name)
        assert src is not None
        for imp in _imports(name):
            dst = _unit(imp)
            if dst is not None and dst != src and (dst in MODULES or imp in MODULES):
                graph[src].add(dst)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_between_packages() -> None:
    assert _cycles(_unit_graph()) == []


def test_fleet_imports_no_other_package_of_the_project() -> None:
    bad = {name: sorted(i for i in _imports(name) if (_unit(i) or "fleet").split(".")[0]
                        not in ("fleet",))
           for name in MODULES if name.split(".")[0] == "fleet"}
    assert {k: v for k, v in bad.items() if v} == {}


def test_planner_sits_beside_fleet_geometry() -> None:
    """planner/ (pure maths, issue 20) may use numpy, shapely, ompl and fleet.geometry;
    no other package of the project, no process, transport or scenario model."""
    bad = {name: sorted(i for i in _imports(name) if _unit(i) not in (None, "planner")
                        and not (i == "fleet.geometry" or i.startswith("fleet.geometry.")))
           for name in MODULES if name.split(".")[0] == "planner"}
    assert {k: v for k, v in bad.items() if v} == {}
    assert "planner.se2" in MODULES


def test_analysis_never_imports_orchestration() -> None:
    bad = {name: sorted(i for i in _imports(name) if i.split(".")[0] in ("orchestration",
                                                                          "orchestrator"))
           for name in MODULES if name.startswith("analysis")}
    assert {k: v for k, v in bad.items() if v} == {}


@pytest.mark.parametrize("module", MATHS)
def test_maths_modules_import_no_transport_scenario_or_cli_errors(module: str) -> None:
    imported = _imports(module)
    bad = sorted(i for i in imported
                 if any(i == f or i.startswith(f + ".") for f in MATHS_FORBIDDEN)
                 or i == "fleet.scenario" or i.startswith("fleet.scenario."))
    assert bad == []


def _functions() -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    out = []
    for name, tree in TREES.items():
        def walk(node: ast.AST, prefix: str) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    out.append((f"{prefix}.{child.name}", child))
                    walk(child, f"{prefix}.{child.name}")
                elif isinstance(child, ast.ClassDef):
                    walk(child, f"{prefix}.{child.name}")
        walk(tree, name)
    return out


def test_no_function_over_80_lines() -> None:
    long = {q: f.end_lineno - f.lineno + 1 for q, f in _functions()
            if f.end_lineno is not None and f.end_lineno - f.lineno + 1 > MAX_FUNCTION_LINES
            and q not in FUNCTION_EXCEPTIONS}
    assert long == {}


def test_no_file_over_600_lines() -> None:
    big = {name: n for name, path in MODULES.items()
           if (n := len(path.read_text().splitlines())) > MAX_FILE_LINES}
    assert big == {}


def test_no_parameter_list_over_8() -> None:
    wide = {}
    for q, f in _functions():
        a = f.args
        names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)
                 if x.arg not in ("self", "cls")]
        if len(names) > MAX_PARAMETERS and q not in PARAMETER_EXCEPTIONS:
            wide[q] = len(names)
    assert wide == {}


def test_exceptions_name_existing_functions() -> None:
    known = {q for q, _ in _functions()}
    assert set(FUNCTION_EXCEPTIONS) <= known
    assert set(PARAMETER_EXCEPTIONS) <= known
