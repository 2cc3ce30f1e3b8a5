"""The paper's experiments (and the project's findings around them), run for real.

Each row is one `orchestrator.py run` in lockstep with the scenario's seed; safety figures
are on the plant's ground truth. Writes the section "Paper experiments" of BENCHMARKS.md.

    .venv/bin/python -m bench.paper_results --write BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from analysis.report_model import Report
from bench._md import machine, replace_section

ROOT = Path(__file__).resolve().parent.parent
HEADING = "Paper experiments"

# (label, scenario, extra orchestrator arguments)
EXPERIMENTS: list[tuple[str, str, list[str]]] = [
    ("S1, 4 robots, 2 obstacles", "paper_s1", []),
    ("S2, moving rule (default)", "paper_s2", []),
    ("S2, paper rule", "paper_s2", ["--set", "controller.group_avoidance=paper"]),
    ("S2, paper rule, gamma_group 1", "paper_s2",
     ["--set", "controller.group_avoidance=paper", "--set", "gains.group.gamma=1.0"]),
    ("S2, moving rule, gamma_group 1", "paper_s2", ["--set", "gains.group.gamma=1.0"]),
    ("S2, paper rule, gamma_group 10", "paper_s2",
     ["--set", "controller.group_avoidance=paper", "--set", "gains.group.gamma=10.0"]),
    ("S2, moving rule, gamma_group 10", "paper_s2", ["--set", "gains.group.gamma=10.0"]),
    ("six_robot, paper rule (default)", "six_robot", []),
    ("six_robot, moving rule", "six_robot", ["--set", "controller.group_avoidance=moving"]),
]


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def run_one(scenario: str, extra: list[str], out: Path) -> tuple[Report, int]:
    """One run's report and exit code."""
    cmd = [sys.executable, str(ROOT / "orchestrator.py"), "run",
           str(ROOT / "scenarios" / f"{scenario}.toml"), "--out", str(out), "--no-progress",
           "--no-record", *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=1200)
    return Report.model_validate(json.loads((out / "report.json").read_text())), p.returncode


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", type=Path, default=None)
    ap.add_argument("--only", default=None, help="run only rows whose label contains this")
    a = ap.parse_args(argv)
    info = machine()
    lines = [
        "| experiment | exit | goal at [s] | max \\|d - a\\| [m] (eps 0.05) | min h formation "
        "| min h obstacle | min h group | min inter-group dist [m] | violations | relaxed QPs |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    with tempfile.TemporaryDirectory() as d:
        for i, (label, scen, extra) in enumerate(EXPERIMENTS):
            if a.only and a.only not in label:
                continue
            r, code = run_one(scen, extra, Path(d) / f"e{i}")
            s, g = r.safety, r.goal
            goal = _fmt(g.time_s, 2) if g.reached else "not reached"
            lines.append(
                f"| {label} | {code} | {goal} "
                f"| {_fmt(s.formation_max_abs_error_m, 4)} | {_fmt(s.min_h_formation, 4)} "
                f"| {_fmt(s.min_h_obstacle, 4)} | {_fmt(s.min_h_group, 3)} "
                f"| {_fmt(s.min_intergroup_distance_m, 3)} | {len(s.violations)} "
                f"| {r.qp.relaxed} |"
            )
            print(lines[-1], file=sys.stderr)
    cmds = "\n".join(
        f"- {label}: `python orchestrator.py run scenarios/{scen}.toml"
        + ("" if not extra else " " + " ".join(extra)) + "`"
        for label, scen, extra in EXPERIMENTS
    )
    body = f"""Command: `.venv/bin/python -m bench.paper_results --write BENCHMARKS.md` (each row is
one lockstep run with the scenario's seed; the same numbers come from the single commands
below, in `report.json`).

Machine: {info}.

{chr(10).join(lines)}

Exit codes: 0 goal reached and no violation, 3 safety violation, 4 goal not reached.
h values: formation h = min(h_fmu, h_fml) [m^2], obstacle and group h dimensionless
(eqs. 6-7); all on ground truth (true look-ahead points; the true ellipse of each group).

{cmds}
"""
    print(body)
    if a.write is not None:
        replace_section(a.write, HEADING, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
