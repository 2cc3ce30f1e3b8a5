"""The architecture rules of formation-fleet (docs/DESIGN.md, "Layers"), checked on source
text: nothing is imported or run. `check(root)` returns every violation in the tree under
`root`, each naming the file, the line and the rule. tests/unit/test_architecture.py runs it
on the real tree and on temporary copies with one violation planted, so that every rule is
seen to fail.

What counts as an import: `import a.b`, `from a import b` (a, and a.b when it is a module),
relative imports (resolved against the importing module's package), and
`importlib.import_module("...")` / `__import__("...")` with a literal name; at module level,
inside functions and under TYPE_CHECKING alike. Importing `a.b.c` also runs the `__init__`
of `a` and `a.b`, so the maths rule follows those too.

Rules:
- `layers`: a package imports only packages of lower layers, and inside its own layer only
  the sibling edges listed with their reason. Every package of LAYERS is a project package,
  never third-party, whether or not it exists in the tree (a listed package may be absent).
- `maths`: a maths module reaches, through every project module it imports (transitively,
  package `__init__`s included), only maths modules, the standard library without I/O,
  processes or threads, and its policy's third-party modules (numpy, piqp; the planner:
  numpy, shapely, ompl and fleet.geometry only). A computed dynamic import in maths cannot be
  checked and is refused. A maths module listed for a package that exists must exist.
- `cycle`: no import cycle between the units of the project (a `fleet.<sub>` library part,
  or a top-level package).
- `function-size`, `file-size`, `parameters`: at most 80 lines per function, 600 per file,
  8 parameters (self/cls, *args, **kwargs not counted), but for the listed, reasoned
  exceptions; `exceptions` fails when an exception names no existing function.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict, deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

# Bottom first. fleet is the library every process links; planner is pure planning maths
# beside it; leader (the leader role's library), agents (the robot process), the two sims,
# the recorder and the ROS 2 pair are the processes; analysis reads their recordings;
# orchestration runs a fleet; the command line and the benchmarks sit on top.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("fleet", "planner"),
    ("leader", "agents", "plant_sim", "camera_sim", "recorder", "ros2_bridge", "ros2_sim"),
    ("analysis",),
    ("orchestration",),
    ("orchestrator", "bench"),
)
# The only imports allowed between packages of one layer, (importer, imported): reason.
SIBLING_EDGES: dict[tuple[str, str], str] = {
    ("planner", "fleet"): "the planner uses fleet.geometry and nothing else of the project",
    ("agents", "leader"): "the robot process runs the leader role; leader/ is its library",
}
PROJECT = frozenset(p for layer in LAYERS for p in layer)
LAYER_OF = {p: i for i, layer in enumerate(LAYERS) for p in layer}


@dataclass(frozen=True)
class Purity:
    """What a maths module may reach: third-party top-level names, and the project modules
    (dotted prefixes; None: any maths module)."""

    third_party: frozenset[str]
    project: tuple[str, ...] | None = None


NUMERIC = Purity(frozenset({"numpy", "piqp"}))
# Pure mathematics: numpy in, result objects out, no transport, no pydantic scenario, no CLI
# error tree (a maths error is mapped to an exit code only at the command line). A key names
# a module or a package (then every module under it).
MATHS: dict[str, Purity] = {
    "fleet.geometry": NUMERIC,
    "fleet.aoi": NUMERIC,
    "agents.cbf": NUMERIC,
    "agents.control": NUMERIC,
    "agents.consensus": NUMERIC,
    "agents.trust": NUMERIC,
    "leader.ellipse": NUMERIC,
    "plant_sim.dynamics": NUMERIC,
    "camera_sim.noise": NUMERIC,
    "planner": Purity(frozenset({"numpy", "shapely", "ompl"}), ("planner", "fleet.geometry")),
}
# The standard library maths never needs: files, processes, threads, sockets, logging, CLI.
IMPURE_STDLIB = frozenset({
    "argparse", "asyncio", "concurrent", "io", "logging", "mmap", "multiprocessing", "os",
    "pathlib", "select", "selectors", "shutil", "signal", "socket", "subprocess", "tempfile",
    "threading",
})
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
RULES = ("layers", "maths", "cycle", "function-size", "file-size", "parameters", "exceptions")


@dataclass(frozen=True, order=True)
class Violation:
    path: str  # relative to the checked root
    line: int
    rule: str
    detail: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.rule}: {self.detail}"


@dataclass(frozen=True)
class Module:
    name: str
    path: Path
    rel: str
    is_package: bool
    tree: ast.Module
    lines: int
    imports: list[tuple[int, str | None]]  # (line, absolute name; None when computed)


# Parsed source, by (module name, is a package, text): a test that checks many copies of
# one tree passes one Cache, and only the changed files are parsed again.
Cache = dict[tuple[str, bool, str], tuple[ast.Module, list[tuple[int, "str | None"]]]]


def load(root: Path, cache: Cache | None = None) -> dict[str, Module]:
    """Every module of every project package present under `root`, by dotted name."""
    out: dict[str, Module] = {}
    cache = {} if cache is None else cache
    for pkg in sorted(PROJECT):
        if (root / pkg).is_dir():
            paths = sorted((root / pkg).rglob("*.py"))
        else:
            paths = [root / f"{pkg}.py"] if (root / f"{pkg}.py").is_file() else []
        for path in paths:
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            name = ".".join(parts[:-1] if is_package else parts)
            rel = path.relative_to(root).as_posix()
            text = path.read_text()
            key = (name, is_package, text)
            if key not in cache:
                tree = ast.parse(text, filename=rel)
                cache[key] = tree, list(imports(name, is_package, tree))
            tree, found = cache[key]
            out[name] = Module(name, path, rel, is_package, tree, len(text.splitlines()),
                               found)
    return out


# ------------------------------------------------------------------------------ imports


def _relative(mod: str, is_package: bool, level: int, name: str | None) -> str | None:
    """The absolute name of a relative import in module `mod`; None above the top-level
    package."""
    base = mod.split(".") if is_package else mod.split(".")[:-1]
    if level - 1 >= len(base):
        return None
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, name] if name else base)


def _literal(node: ast.expr | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _dynamic(mod: str, is_package: bool, call: ast.Call) -> tuple[bool, str | None]:
    """(is a dynamic import, its absolute name when literal) for one call."""
    f = call.func
    # importlib.import_module, an alias of importlib, builtins.__import__, or the bare names
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
    if name not in ("import_module", "__import__"):
        return False, None
    target = _literal(call.args[0]) if call.args else None
    if target is None or not target.startswith("."):
        return True, target
    dots = len(target) - len(target.lstrip("."))
    package = next((_literal(k.value) for k in call.keywords if k.arg == "package"), None)
    if package is None:  # not importable so; read as relative to the calling module
        return True, _relative(mod, is_package, dots, target[dots:] or None)
    return True, _relative(package, True, dots, target[dots:] or None)


def imports(mod: str, is_package: bool, tree: ast.Module) -> Iterator[tuple[int, str | None]]:
    """(line, absolute dotted name) of everything module `mod` imports; name None for a
    dynamic import whose name is computed (it cannot be checked)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module if node.level == 0 else _relative(mod, is_package, node.level,
                                                               node.module)
            if base is None:
                continue
            yield node.lineno, base
            for alias in node.names:
                if alias.name != "*":
                    yield node.lineno, f"{base}.{alias.name}"
        elif isinstance(node, ast.Call):
            is_import, target = _dynamic(mod, is_package, node)
            if is_import:
                yield node.lineno, target


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def resolve(name: str, modules: dict[str, Module]) -> list[str]:
    """The project modules that importing `name` runs: the longest prefix of `name` that is a
    module, and its packages' `__init__`s. Empty for third-party names and absent ones."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        prefix = ".".join(parts[:i])
        if prefix in modules:
            return [a for a in _ancestors(prefix) if a in modules] + [prefix]
    return []


def top(name: str) -> str:
    return name.split(".")[0]


@dataclass(frozen=True)
class Graph:
    """The project's import edges: module -> [(line, imported name, modules it runs)]."""

    modules: dict[str, Module]
    edges: dict[str, list[tuple[int, str | None, list[str]]]]

    @classmethod
    def of(cls, modules: dict[str, Module]) -> Graph:
        edges = {name: [(line, target, resolve(target, modules) if target else [])
                        for line, target in mod.imports]
                 for name, mod in modules.items()}
        return cls(modules, edges)


# ------------------------------------------------------------------------------- layers


def layer_violations(graph: Graph) -> Iterator[Violation]:
    for name, edges in graph.edges.items():
        src = top(name)
        # `from a import b` names a and a.b: one violation per line and package, the longest
        worst: dict[tuple[int, str], str] = {}
        for line, target, _ in edges:
            if target is None or top(target) not in PROJECT or top(target) == src:
                continue
            dst = top(target)
            if LAYER_OF[dst] < LAYER_OF[src] or (src, dst) in SIBLING_EDGES:
                continue
            worst[(line, dst)] = max(worst.get((line, dst), ""), target, key=len)
        for (line, dst), target in worst.items():
            where = "the same layer" if LAYER_OF[dst] == LAYER_OF[src] else "a higher layer"
            yield Violation(
                graph.modules[name].rel, line, "layers",
                f"{src} (layer {LAYER_OF[src]}) imports {target}: {dst} is in {where} "
                f"(layer {LAYER_OF[dst]}); arrows point down only")


# -------------------------------------------------------------------------------- maths


def purity(name: str) -> Purity | None:
    for key, policy in MATHS.items():
        if name == key or name.startswith(key + "."):
            return policy
    return None


def _allowed_project(name: str, policy: Purity) -> bool:
    keys = policy.project if policy.project is not None else tuple(MATHS)
    return any(name == k or name.startswith(k + ".") or k.startswith(name + ".")
               for k in keys)


def _third_party_fault(target: str, policy: Purity) -> str | None:
    root = top(target)
    if root in PROJECT or root == "__future__":
        return None
    if root in sys.stdlib_module_names:
        return f"the standard library's {root} (I/O, processes or threads)" \
            if root in IMPURE_STDLIB else None
    if root in policy.third_party:
        return None
    return f"{root}, not among {', '.join(sorted(policy.third_party))}"


def _pulls(start: str, graph: Graph, policy: Purity) -> str:
    """What maths may not use among the third-party modules `start` reaches, as a clause."""
    seen, queue, found = {start}, deque([start]), set()
    while queue:
        for _, target, runs in graph.edges[queue.popleft()]:
            if target is not None and _third_party_fault(target, policy) is not None:
                found.add(top(target))
            fresh = [m for m in runs if m not in seen]
            seen.update(fresh)
            queue.extend(fresh)
    return f" and pulls {', '.join(sorted(found))}" if found else ""


def _maths_of(name: str, graph: Graph, policy: Purity) -> Iterator[tuple[list[str], str]]:
    """(chain of imports, fault) for everything `name` reaches that maths may not: a project
    module outside the policy (not followed further) or a forbidden third-party module. A
    fault in another maths module's own imports is left to that module's report."""
    parent: dict[str, str | None] = {a: None for a in _ancestors(name) if a in graph.modules}
    parent[name] = None
    queue = deque(parent)

    def chain(end: str) -> list[str]:
        out = [end]
        while (p := parent.get(out[-1])) is not None:
            out.append(p)
        return out[::-1]

    while queue:
        here = queue.popleft()
        own = purity(here) if here != name else None
        for _, target, runs in graph.edges[here]:
            if target is None:
                if own is None:
                    yield chain(here), "an import whose name is computed (cannot be checked)"
                continue
            fault = _third_party_fault(target, policy)
            if fault is not None and (own is None or _third_party_fault(target, own) is None):
                yield [*chain(here), target], fault
            for mod in runs:
                if mod in parent:
                    continue
                parent[mod] = here
                if _allowed_project(mod, policy):
                    queue.append(mod)
                elif own is None or _allowed_project(mod, own):
                    yield chain(mod), (f"{mod}, which is not pure maths"
                                       f"{_pulls(mod, graph, policy)}")


def _first_line(graph: Graph, name: str, chain: list[str]) -> int:
    """The line in `name` that starts `chain` (its first import out of `name`)."""
    step = chain[chain.index(name) + 1] if name in chain[:-1] else None
    for line, target, runs in graph.edges[name]:
        if target is not None and (target == step or step in runs):
            return line
    return 1


def maths_violations(graph: Graph) -> Iterator[Violation]:
    for key in MATHS:
        present = any(n == key or n.startswith(key + ".") for n in graph.modules)
        if top(key) in graph.modules and not present:
            yield Violation(graph.modules[top(key)].rel, 1, "maths",
                            f"the maths table lists {key}, which does not exist")
    for name, mod in graph.modules.items():
        policy = purity(name)
        if policy is None:
            continue
        seen: set[str] = set()
        for chain, fault in _maths_of(name, graph, policy):
            if fault in seen:
                continue
            seen.add(fault)
            yield Violation(mod.rel, _first_line(graph, name, chain), "maths",
                            f"maths module {name} reaches {fault} "
                            f"(via {' -> '.join(chain)})")


# -------------------------------------------------------------------------------- cycle


def unit(name: str) -> str:
    """The architectural unit of a module: `fleet.<sub>` inside the library, else its
    top-level package."""
    parts = name.split(".")
    return ".".join(parts[:2]) if parts[0] == "fleet" and len(parts) > 1 else parts[0]


def _components(graph: dict[str, set[str]]) -> list[list[str]]:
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
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while (w := stack.pop()) != v:
                on.discard(w)
                comp.append(w)
            on.discard(v)
            comp.append(v)
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def cycle_violations(graph: Graph) -> Iterator[Violation]:
    units: dict[str, set[str]] = defaultdict(set)
    where: dict[tuple[str, str], tuple[str, int]] = {}
    for name, edges in graph.edges.items():
        for line, _, runs in edges:
            for mod in runs:
                a, b = unit(name), unit(mod)
                if a != b:
                    units[a].add(b)
                    where.setdefault((a, b), (graph.modules[name].rel, line))
    for comp in _components(units):
        a = comp[0]
        b = next(b for b in sorted(units[a]) if b in comp)
        rel, line = where[(a, b)]
        yield Violation(rel, line, "cycle",
                        f"import cycle between {', '.join(comp)} ({a} imports {b})")


# -------------------------------------------------------------------------------- sizes


def functions(modules: dict[str, Module]) -> Iterator[tuple[Module, str, ast.FunctionDef |
                                                             ast.AsyncFunctionDef]]:
    """(module, qualified name, node) of every function and method, nested ones too."""
    def walk(mod: Module, node: ast.AST, prefix: str) -> Iterator[
            tuple[Module, str, ast.FunctionDef | ast.AsyncFunctionDef]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield mod, f"{prefix}.{child.name}", child
                yield from walk(mod, child, f"{prefix}.{child.name}")
            elif isinstance(child, ast.ClassDef):
                yield from walk(mod, child, f"{prefix}.{child.name}")

    for mod in modules.values():
        yield from walk(mod, mod.tree, mod.name)


def size_violations(modules: dict[str, Module]) -> Iterator[Violation]:
    known = set()
    for mod, qual, f in functions(modules):
        known.add(qual)
        n = (f.end_lineno or f.lineno) - f.lineno + 1
        if n > MAX_FUNCTION_LINES and qual not in FUNCTION_EXCEPTIONS:
            yield Violation(mod.rel, f.lineno, "function-size",
                            f"{qual} is {n} lines, over {MAX_FUNCTION_LINES}")
        a = f.args
        names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)
                 if x.arg not in ("self", "cls")]
        if len(names) > MAX_PARAMETERS and qual not in PARAMETER_EXCEPTIONS:
            yield Violation(mod.rel, f.lineno, "parameters",
                            f"{qual} takes {len(names)} parameters, over {MAX_PARAMETERS}")
    for mod in modules.values():
        if mod.lines > MAX_FILE_LINES:
            yield Violation(mod.rel, mod.lines, "file-size",
                            f"{mod.lines} lines, over {MAX_FILE_LINES}")
    for qual in sorted({*FUNCTION_EXCEPTIONS, *PARAMETER_EXCEPTIONS} - known):
        yield Violation("tests/unit/archcheck.py", 1, "exceptions",
                        f"the exception {qual} names no function of the tree")


def check(root: Path, cache: Cache | None = None) -> list[Violation]:
    """Every violation of every rule in the tree under `root`, sorted by file and line."""
    cache = {} if cache is None else cache
    modules = load(root, cache)
    graph = Graph.of(modules)
    return sorted({*layer_violations(graph), *maths_violations(graph),
                   *cycle_violations(graph), *size_violations(modules)})
