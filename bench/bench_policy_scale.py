"""The access policy's size and the orchestrator's pre-launch work at fleet sizes (issue 24,
part 2): the per-pair grants of a base commit against this tree's per-group wildcard
grants, paired (alternating fresh processes, same load).

    .venv/bin/python -m bench.bench_policy_scale --base main --sizes 32x4,64x4 --reps 3 \
        --write BENCHMARKS.md

Per variant (`--base` checked out in a temporary git worktree, and this tree) and size, the
median over `reps` passes, each in a fresh interpreter, alternating ABBA: resolving the
scenario, writing the access files, building the router's Zenoh config with the policy
(the orchestrator's work before it launches anything), the policy's JSON size and rule
count, and the liveliness subscribers one robot declares; with the ratio of the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench._md import emit, machine

ROOT = Path(__file__).resolve().parents[1]
HEADING = "Access policy and liveliness at fleet size (issue 24, part 2)"


# One pass, run in a fresh interpreter whose working directory is the tree measured (its
# fleet/ and agents/ come first on sys.path): the orchestrator's work before it launches
# anything, in its order: load and resolve the scenario, write the run's access files
# (grants, policy, identities), make the router's Zenoh config with the policy; then
# what one robot declares.
_PASS = r"""
import json, sys, tempfile, time
from pathlib import Path
c, n = int(sys.argv[1]), int(sys.argv[2])
from fleet.scenario.generate import generate_grid_scenario
from fleet.scenario.load import scenario_from_data
from fleet.net import ZenohEndpoints, zenoh_config
from fleet.wire.keys import Keys
from orchestration.security import write_access
data = generate_grid_scenario(c, n)
t0 = time.perf_counter()
sc = scenario_from_data(data, "grid")
tr = time.perf_counter()
from orchestration.routes import with_routes
sc = with_routes(sc)
t1 = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp:
    access = write_access(sc, Keys("bench"), Path(tmp), ("tcp/127.0.0.1:7447",))
    t2 = time.perf_counter()
    zenoh_config(ZenohEndpoints(mode="router", listen=("tcp/127.0.0.1:7447",)),
                 access=access.router)
    t3 = time.perf_counter()
    policy = json.dumps(access.router.access_control)
from agents.params import RobotParams
from agents.robot import Robot
from fleet.testing import FakeRuntime
rid = sc.robot_ids()[0]
t4 = time.perf_counter()
RobotParams.from_scenario(sc, rid)
t5 = time.perf_counter()
rt = FakeRuntime(ident=rid)
Robot(rt, sc, rid).declare()
print(json.dumps({"resolve_s": tr - t0, "routes_s": t1 - tr, "access_s": t2 - t1,
                  "config_s": t3 - t2, "total_s": t3 - t0, "params_s": t5 - t4,
                  "bytes": len(policy),
                  "rules": len(access.router.access_control["rules"]),
                  "watches": len(rt.node.watches)}))
"""
FIELDS = ("resolve_s", "routes_s", "access_s", "config_s", "total_s", "params_s", "bytes",
          "rules", "watches")


def _one(tree: Path, c: int, n: int) -> dict[str, float]:
    p = subprocess.run([sys.executable, "-c", _PASS, str(c), str(n)], cwd=tree,
                       capture_output=True, text=True, timeout=1800,
                       env={**os.environ, "PYTHONPATH": str(tree)})
    if p.returncode != 0:
        raise SystemExit(f"pass in {tree} failed: {p.stderr[-2000:]}")
    return {k: float(v) for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items()}


def run(base: str, sizes: list[tuple[int, int]], reps: int) -> list[dict[str, Any]]:
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(wt), base], cwd=ROOT,
                       capture_output=True, check=True)
        try:
            trees = {"base": wt, "this": ROOT}
            for c, n in sizes:
                passes: dict[str, list[dict[str, float]]] = {"base": [], "this": []}
                for k in range(reps):  # ABBA: each variant first as often
                    order = ("base", "this") if k % 2 == 0 else ("this", "base")
                    for v in order:
                        passes[v].append(_one(trees[v], c, n))
                med = {v: {f: statistics.median(p[f] for p in ps) for f in FIELDS}
                       for v, ps in passes.items()}
                out.append({"size": f"{c}x{n}", "robots": c * n, "med": med})
                print(f"{c}x{n}: {med}", file=sys.stderr)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(wt)], cwd=ROOT,
                           capture_output=True)
    return out


def _table(rows: list[dict[str, Any]]) -> str:
    cols = (("resolve_s", "resolve [s]", ".2f"), ("routes_s", "routes [s]", ".2f"),
            ("access_s", "access files [s]", ".2f"), ("config_s", "router config [s]", ".2f"),
            ("total_s", "before launch [s]", ".2f"), ("params_s", "one robot's params [s]",
                                                      ".3f"),
            ("rules", "rules", ".0f"))
    lines = ["| fleet | variant | " + " | ".join(c[1] for c in cols)
             + " | policy JSON | liveliness subscribers per robot (fleet) |",
             "|---|---|" + "---:|" * (len(cols) + 2)]
    for r in rows:
        for v, label in (("base", "base"), ("this", "this tree")):
            m = r["med"][v]
            live = int(m["watches"])
            cells = " | ".join(format(m[f], fmt) for f, _, fmt in cols)
            lines.append(f"| {r['size']} | {label} | {cells} | {m['bytes'] / 1e6:.3f} MB | "
                         f"{live} ({live * r['robots']}) |")
        b, t = r["med"]["base"], r["med"]["this"]
        ratios = " | ".join(f"{t[f] / b[f]:.3f}x" for f, _, _ in cols)
        lines.append(f"| {r['size']} | this / base | {ratios} | {t['bytes'] / b['bytes']:.3f}x "
                     f"| {t['watches'] / b['watches']:.3f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_policy_scale")
    ap.add_argument("--base", default="main", help="commit whose fleet/net/acl.py to compare")
    ap.add_argument("--sizes", default="32x4,64x4", help="CxN fleets, comma-separated")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--write", type=Path, default=None, help="BENCHMARKS.md to update")
    a = ap.parse_args(argv)
    try:
        sizes = [(int(s.split("x")[0]), int(s.split("x")[1])) for s in a.sizes.split(",")]
    except (ValueError, IndexError):
        print(f"bench_policy_scale: --sizes {a.sizes!r}: not CxN,CxN", file=sys.stderr)
        return 2
    if a.reps < 1:
        print("bench_policy_scale: --reps must be >= 1", file=sys.stderr)
        return 2
    header = machine()
    rows = run(a.base, sizes, a.reps)
    base = subprocess.run(["git", "rev-parse", "--short", a.base], cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()
    body = (
        f"`.venv/bin/python -m bench.bench_policy_scale --base {a.base} --sizes {a.sizes} "
        f"--reps {a.reps}` ({header}; base {a.base} = {base}, checked out in a temporary "
        f"git worktree; medians of {a.reps} passes per variant, alternating ABBA, each a "
        "fresh interpreter). One pass is the orchestrator's work before it launches "
        "anything, in its order: resolve the generated scenario "
        "(`scenario_from_data`), plan the groups' routes (`orchestration.routes."
        "with_routes`), write the run's access files (`write_access`: grants, "
        "policy, identities), build the router's Zenoh config with the policy "
        "(`zenoh_config`, which parses it: `insert_json5`); then what one robot does "
        "at its start: `RobotParams.from_scenario` of the first robot, and the liveliness "
        "subscribers it declares (`Robot.declare` on "
        "`fleet.testing.FakeRuntime`).\n\n"
        f"{_table(rows)}")
    emit(HEADING, body, a.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
