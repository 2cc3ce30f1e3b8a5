"""The folder tree is the architecture (docs/DESIGN.md, "Layers"). tests/unit/archcheck.py
reads the production code's imports and definitions (source text only; nothing is imported
or run); these tests run it on the real tree, which must keep every rule, and on temporary
copies of the tree with one violation planted, which must fail naming the file and the
rule: a rule that cannot fail is not checked."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.unit import archcheck
from tests.unit.archcheck import LAYERS, PROJECT, RULES, SIBLING_EDGES, Violation

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cache() -> archcheck.Cache:
    """The real tree's parsed files, reused for its copies (only planted files are parsed
    again)."""
    return {}


@pytest.fixture(scope="module")
def real(cache: archcheck.Cache) -> list[Violation]:
    return archcheck.check(ROOT, cache)


@pytest.mark.parametrize("rule", RULES)
def test_the_tree_keeps_the_rule(real: list[Violation], rule: str) -> None:
    assert [str(v) for v in real if v.rule == rule] == []


def test_the_check_reads_the_whole_tree(cache: archcheck.Cache) -> None:
    modules = archcheck.load(ROOT, cache)
    present = {archcheck.top(m) for m in modules}
    assert present == PROJECT - {"planner"} or present == PROJECT
    assert {m for m in modules if archcheck.purity(m)} >= {
        "fleet.geometry", "agents.cbf", "agents.cbf.qp", "agents.cbf.rows",
        "agents.cbf.barriers", "agents.cbf.params", "agents.control", "agents.consensus",
        "agents.trust", "leader.ellipse", "plant_sim.dynamics", "camera_sim.noise"}
    assert len(modules) > 100


# ------------------------------------------------------------------ planted violations


@dataclass(frozen=True)
class Copy:
    """A copy of the tree, and the real tree's violations (none, when the tree is clean)."""

    root: Path
    cache: archcheck.Cache
    real: list[Violation]

    def plant(self, rel: str, text: str) -> None:
        """Append `text` to the file `rel` (created, with its folders, if absent)."""
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        old = path.read_text() if path.exists() else ""
        path.write_text(old + ("\n" if old and not old.endswith("\n") else "") + text)

    def violations(self) -> list[Violation]:
        """The copy's violations that the real tree does not have."""
        before = {(v.path, v.rule, v.detail) for v in self.real}
        return [v for v in archcheck.check(self.root, self.cache)
                if (v.path, v.rule, v.detail) not in before]


@pytest.fixture
def tree(tmp_path: Path, cache: archcheck.Cache, real: list[Violation]) -> Copy:
    """A copy of the project's packages (source only) to plant violations in."""
    for pkg in sorted(PROJECT):
        if (ROOT / pkg).is_dir():
            shutil.copytree(ROOT / pkg, tmp_path / pkg,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        elif (ROOT / f"{pkg}.py").is_file():
            shutil.copy(ROOT / f"{pkg}.py", tmp_path / f"{pkg}.py")
    return Copy(tmp_path, cache, real)


def assert_fails(found: list[Violation], rel: str, rule: str, *words: str) -> None:
    """`found` has a `rule` violation in `rel` whose message names `words`, and its text
    names the file and the rule."""
    hits = [v for v in found if v.path == rel and v.rule == rule
            and all(w in v.detail for w in words)]
    assert hits, f"no {rule} violation in {rel} naming {words}; found: {[str(v) for v in found]}"
    assert all(str(v).startswith(f"{rel}:") and f": {rule}: " in str(v) for v in hits)


# (file to plant in, source appended, rule, words the message must contain)
CASES = {
    "zenoh in a maths module that is not __init__": (
        "agents/cbf/qp.py", "import zenoh\n", "maths", "zenoh"),
    "pydantic in the maths of plant_sim": (
        "plant_sim/dynamics.py", "from pydantic import BaseModel\n", "maths", "pydantic"),
    "a transitive pydantic import through a project module": (
        "agents/control.py", "from agents.params import RobotParams\n", "maths",
        "agents.params", "pydantic", "agents.control -> agents.params"),
    "the CLI error tree in fleet.geometry": (
        "fleet/geometry.py", "from fleet.errors import FleetError\n", "maths", "fleet.errors"),
    "a relative import out of the maths": (
        "agents/cbf/rows.py", "from .. import params as _params\n", "maths", "agents.params"),
    "a relative import of fleet.errors": (
        "fleet/geometry.py", "from .errors import FleetError\n", "maths", "fleet.errors"),
    "an importlib import in maths": (
        "camera_sim/noise.py", "import importlib\n_z = importlib.import_module('zenoh')\n",
        "maths", "zenoh"),
    "import_module imported by name, in maths": (
        "agents/cbf/params.py", "from importlib import import_module\n"
        "_p = import_module('pydantic')\n", "maths", "pydantic"),
    "a relative importlib import with its package": (
        "fleet/runtime.py", "import importlib\n"
        "_r = importlib.import_module('.process', package='agents')\n", "layers",
        "agents.process"),
    "a computed importlib import in maths": (
        "agents/trust.py", "import importlib\n\n\ndef _f(n: str) -> object:\n"
        "    return importlib.import_module(n)\n", "maths", "computed"),
    "I/O of the standard library in maths": (
        "leader/ellipse.py", "import socket\n", "maths", "socket"),
    "fleet importing bench": (
        "fleet/runtime.py", "import bench\n", "layers", "bench", "fleet"),
    "plant_sim importing orchestration": (
        "plant_sim/process.py", "from orchestration import runner\n", "layers",
        "orchestration", "plant_sim"),
    "an __import__ upwards": (
        "recorder/process.py", "_o = __import__('orchestration.runner')\n", "layers",
        "orchestration.runner"),
    "an importlib import upwards in a function": (
        "fleet/wire/keys.py", "def _f() -> object:\n    import importlib\n\n"
        "    return importlib.import_module('analysis.report')\n", "layers",
        "analysis.report"),
    "a sibling process importing another": (
        "plant_sim/process.py", "import camera_sim.noise\n", "layers", "camera_sim",
        "same layer"),
    "the leader importing the robot (the allowed edge reversed)": (
        "leader/role.py", "from agents import robot\n", "layers", "agents"),
    "fleet importing the planner": (
        "fleet/geometry.py", "import planner\n", "layers", "planner"),
    "the command line importing bench": (
        "orchestrator.py", "import bench.bench_qp\n", "layers", "bench"),
    "a cycle inside the library": (
        "fleet/errors.py", "import fleet.runtime\n", "cycle", "fleet.errors",
        "fleet.runtime"),
    "a function over 80 lines": (
        "agents/control.py", "def _long() -> int:\n    x = 0\n" + "    x += 1\n" * 78
        + "    return x\n", "function-size", "agents.control._long", "81 lines"),
    "a method over 80 lines": (
        "fleet/geometry.py", "class _C:\n    def m(self) -> int:\n        x = 0\n"
        + "        x += 1\n" * 78 + "        return x\n", "function-size",
        "fleet.geometry._C.m"),
    "a parameter list over 8": (
        "analysis/safety.py", "def _wide(a, b, c, d, e, f, g, h, i):\n    return a\n",
        "parameters", "analysis.safety._wide", "9 parameters"),
}


@pytest.mark.parametrize("case", CASES)
def test_a_planted_violation_fails_the_check(tree: Copy, case: str) -> None:
    rel, text, rule, *words = CASES[case]
    tree.plant(rel, text)
    assert_fails(tree.violations(), rel, rule, *words)


def test_a_function_of_exactly_80_lines_passes(tree: Copy) -> None:
    tree.plant("agents/control.py", "def _long() -> int:\n    x = 0\n" + "    x += 1\n" * 77
          + "    return x\n")
    assert tree.violations() == []


def test_a_file_over_600_lines_fails(tree: Copy) -> None:
    path = tree.root / "leader" / "election.py"
    n = len(path.read_text().splitlines())
    tree.plant("leader/election.py", "# padding\n" * (601 - n))
    assert_fails(tree.violations(), "leader/election.py", "file-size", "601 lines")
    (tree.root / "leader" / "election.py").write_text(
        "\n".join(path.read_text().splitlines()[:600]) + "\n")
    assert tree.violations() == []


def test_a_transitive_import_through_a_package_init_fails(tree: Copy) -> None:
    # importing fleet.geometry runs fleet/__init__.py first
    tree.plant("fleet/__init__.py", "import pydantic\n")
    assert_fails(tree.violations(), "fleet/geometry.py", "maths", "pydantic", "fleet -> pydantic")


def test_a_stale_maths_table_fails(tree: Copy) -> None:
    (tree.root / "agents" / "consensus.py").rename(tree.root / "agents" / "consensus2.py")
    assert_fails(tree.violations(), "agents/__init__.py", "maths", "agents.consensus")


def _init(root: Path, pkg: str) -> str:
    return f"{pkg}.py" if (root / f"{pkg}.py").exists() else f"{pkg}/__init__.py"


@pytest.mark.parametrize("lower", range(len(LAYERS) - 1))
def test_every_layer_importing_the_one_above_fails(tree: Copy, lower: int) -> None:
    dst = LAYERS[lower + 1][0]
    for src in LAYERS[lower]:
        tree.plant(_init(tree.root, src), f"import {dst}\n")
    found = tree.violations()
    for src in LAYERS[lower]:
        assert_fails(found, _init(tree.root, src), "layers", dst, "higher layer")


def test_every_sibling_import_but_the_listed_fails(tree: Copy) -> None:
    others = {src: [d for d in layer if d != src and (src, d) not in SIBLING_EDGES]
              for layer in LAYERS for src in layer}
    for src, dsts in others.items():
        tree.plant(_init(tree.root, src), "".join(f"import {d}\n" for d in dsts))
    found = tree.violations()
    for src, dsts in others.items():
        for dst in dsts:
            assert_fails(found, _init(tree.root, src), "layers", dst, "same layer")


def test_the_listed_sibling_edges_pass(tree: Copy) -> None:
    for src, dst in SIBLING_EDGES:
        rel = f"{src}/__init__.py"
        tree.plant(rel, f"import {dst}.geometry\n" if dst == "fleet" else f"import {dst}\n")
    assert [v for v in tree.violations() if v.rule == "layers"] == []


def test_the_planner_may_use_numpy_shapely_ompl_and_fleet_geometry_only(tree: Copy) -> None:
    shutil.rmtree(tree.root / "planner", ignore_errors=True)
    tree.plant("planner/__init__.py", "from planner.roadmap import plan\n")
    tree.plant("planner/roadmap.py", "import math\n\nimport numpy as np\nimport shapely\n"
          "from ompl import base\n\nfrom fleet.geometry import wrap_angles\n\n\n"
          "def plan() -> None:\n    return None\n")
    assert tree.violations() == []
    tree.plant("planner/roadmap.py", "from fleet.scenario import Scenario\nimport scipy\n"
          "import agents.control\n")
    found = tree.violations()
    assert_fails(found, "planner/roadmap.py", "maths", "fleet.scenario")
    assert_fails(found, "planner/roadmap.py", "maths", "scipy")
    assert_fails(found, "planner/roadmap.py", "layers", "agents.control", "higher layer")
    # reported where the import is, not again in every maths module that imports it (the
    # robot's agents.params imports the planner: its cycle through the planted
    # agents.control import is the layers rule's, reported where that import is too)
    assert {v.path for v in found if v.rule == "maths"} == {"planner/roadmap.py"}


def test_a_stale_exception_fails(tree: Copy, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(archcheck.PARAMETER_EXCEPTIONS, "agents.cbf.gone", "test")
    assert_fails(tree.violations(), "tests/unit/archcheck.py", "exceptions", "agents.cbf.gone")


def test_an_exception_lets_its_function_pass(tree: Copy, monkeypatch: pytest.MonkeyPatch
                                             ) -> None:
    tree.plant("agents/control.py", "def _wide(a, b, c, d, e, f, g, h, i):\n    return a\n")
    monkeypatch.setitem(archcheck.PARAMETER_EXCEPTIONS, "agents.control._wide", "test")
    assert tree.violations() == []
