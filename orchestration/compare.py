"""`orchestrator.py compare SCENARIO`: the same scenario under both inter-group schemes.

Runs the scenario with `controller.inter_group = "leaders"` (the paper's scheme: leaders
exchange ellipses and disseminate them) and `"all_pairs"` (the baseline: every robot receives
every robot of every other group), each as a normal `orchestrator.py run` into
`DIR/leaders/` and `DIR/all_pairs/`, then prints a side-by-side table (communication per
second by category, inter-group deliveries per control step, safety outcome, goal time) and
writes the same numbers to `DIR/compare.json`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.report_model import Report
from fleet.errors import ConfigError
from fleet.files import write_atomic
from fleet.scenario import load_scenario
from orchestration.console import run_line, worst_exit
from orchestration.runner import RunConfig
from orchestration.runner import main as run_main

SCHEMES = ("leaders", "all_pairs")


@dataclass(frozen=True)
class CompareConfig:
    """scenario: TOML path; overrides: `PATH=VALUE` applied to both runs (inter_group is set
    by the comparison and must not be overridden); out_dir: default
    runs/compare-<name>-<time>; record: also write run.mcap per run; figures: PNG figures
    and report.md per run."""

    scenario: str
    overrides: tuple[str, ...] = ()
    out_dir: str | None = None
    record: bool = False
    figures: bool = True
    progress: bool = False
    lockstep_timeout_s: float = 10.0


def scheme_summary(report: Report, exit_code: int) -> dict[str, Any]:
    """The numbers `compare` shows for one run (an entry of compare.json)."""
    comm = report.communication
    s = report.safety
    return {
        "exit_code": exit_code,
        "sim_time_s": report.sim_time_s,
        "wall_time_s": report.wall_time_s,
        "per_second": {cat: r.model_dump() for cat, r in comm.per_second.items()},
        "total": comm.total.model_dump(),
        "inter_group": comm.inter_group.model_dump(),
        "safety": {
            "min_h": {"formation": s.min_h_formation, "obstacle": s.min_h_obstacle,
                      "group": s.min_h_group},
            "violations": len(s.violations),
            "min_intergroup_distance_m": s.min_intergroup_distance_m,
            "formation_max_abs_error_m": s.formation_max_abs_error_m,
        },
        "goal": report.goal.model_dump(),
    }


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def format_table(result: dict[str, Any]) -> str:
    """Side-by-side text of a compare.json dictionary."""
    a, b = (result["schemes"][k] for k in SCHEMES)
    w0, w = 44, 14
    lines = [f"{'':<{w0}}{'leaders':>{w}}{'all_pairs':>{w}}"]

    def row(label: str, va: Any, vb: Any, spec: str = ".3g") -> None:
        lines.append(f"{label:<{w0}}{_fmt(va, spec):>{w}}{_fmt(vb, spec):>{w}}")

    cats = sorted(set(a["per_second"]) | set(b["per_second"]))
    lines.append("communication per second of simulated time (publications / deliveries / bytes)")
    for c in cats:
        pa, pb = a["per_second"].get(c, {}), b["per_second"].get(c, {})
        row(f"  {c} msg/s", pa.get("messages_per_s"), pb.get("messages_per_s"), ".1f")
        row(f"  {c} delivered/s", pa.get("delivered_per_s"), pb.get("delivered_per_s"), ".1f")
        row(f"  {c} bytes/s", pa.get("bytes_per_s"), pb.get("bytes_per_s"), ".0f")
    ia, ib = a["inter_group"] or {}, b["inter_group"] or {}
    lines.append("inter-group traffic (deliveries across or about other groups)")
    row("  deliveries per control step (measured)", ia.get("per_control_step"),
        ib.get("per_control_step"), ".2f")
    row("  deliveries per control step (expected)", ia.get("expected_per_control_step"),
        ib.get("expected_per_control_step"), ".2f")
    row("  bytes per control step", ia.get("bytes_per_control_step"),
        ib.get("bytes_per_control_step"), ".0f")
    lines.append("safety (ground truth)")
    for f, unit in (("formation", "m^2"), ("obstacle", "m^2 for circles"),
                    ("group", "no unit")):
        row(f"  min h {f} [{unit}]", a["safety"]["min_h"][f], b["safety"]["min_h"][f], ".3g")
    row("  violations (episodes)", a["safety"]["violations"], b["safety"]["violations"])
    row("  min inter-group distance [m]", a["safety"]["min_intergroup_distance_m"],
        b["safety"]["min_intergroup_distance_m"], ".4f")
    row("  formation max |d - a| [m]", a["safety"]["formation_max_abs_error_m"],
        b["safety"]["formation_max_abs_error_m"], ".4f")
    lines.append("goal")
    row("  reached", a["goal"]["reached"], b["goal"]["reached"])
    row("  time [s]", a["goal"]["time_s"], b["goal"]["time_s"], ".2f")
    row("  final max error [m]", a["goal"]["final_max_error_m"], b["goal"]["final_max_error_m"],
        ".4f")
    row("sim time [s]", a["sim_time_s"], b["sim_time_s"], ".2f")
    row("exit code", a["exit_code"], b["exit_code"])
    r = result.get("inter_group_ratio")
    if r is not None:
        lines.append(f"all_pairs / leaders inter-group deliveries per control step: {r:.2f}x")
    return "\n".join(lines)


def run_both(
    cfg: CompareConfig,
    out: Path,
    runner: Callable[[RunConfig], int] = run_main,
) -> dict[str, Any]:
    """Run both schemes into out/<scheme>/ and return the compare.json dictionary."""
    schemes: dict[str, Any] = {}
    for scheme in SCHEMES:
        run_dir = out / scheme
        print(f"compare: {scheme} run into {run_dir}", flush=True)
        rc = runner(RunConfig(
            scenario=cfg.scenario,
            overrides=(*cfg.overrides, f"controller.inter_group={scheme}"),
            out_dir=str(run_dir), record=cfg.record, progress=cfg.progress,
            lockstep_timeout_s=cfg.lockstep_timeout_s, figures=cfg.figures, console=False,
        ))
        report_path = run_dir / "report.json"
        if not report_path.exists():
            raise ConfigError(f"compare: the {scheme} run wrote no {report_path} (exit {rc})")
        report = Report.model_validate(json.loads(report_path.read_text()))
        print(f"  {run_line(scheme, report, rc)}", flush=True)
        schemes[scheme] = scheme_summary(report, rc)
    la = (schemes["leaders"]["inter_group"] or {}).get("per_control_step")
    lb = (schemes["all_pairs"]["inter_group"] or {}).get("per_control_step")
    ratio = round(lb / la, 3) if la and lb is not None else None
    return {
        "scenario": cfg.scenario,
        "overrides": list(cfg.overrides),
        "schemes": schemes,
        "inter_group_ratio": ratio,
        "runs": {s: str(out / s) for s in SCHEMES},
    }


def main(cfg: CompareConfig) -> int:
    """Run both schemes, print the table, write DIR/compare.json. Returns the worse of the
    two runs' exit codes (orchestration.console.worst_exit: 0 when both reached the goal
    safely), 2 on bad input."""
    for o in cfg.overrides:
        if o.split("=", 1)[0].strip() == "controller.inter_group":
            raise ConfigError(
                f"--set {o}: compare sets controller.inter_group itself (leaders and all_pairs)"
            )
    sc = load_scenario(cfg.scenario, cfg.overrides)  # bad input fails before any run
    if len(sc.groups) < 2:
        raise ConfigError(
            f"scenario {sc.name!r} has {len(sc.groups)} group: the schemes differ only "
            "with 2 or more groups"
        )
    out = Path(cfg.out_dir or f"runs/compare-{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    result = run_both(cfg, out)
    write_atomic(out / "compare.json", json.dumps(result, indent=2))
    print()
    print(f"compare {sc.name}: leaders vs all_pairs")
    print(format_table(result))
    print(f"written: {out / 'compare.json'}")
    code = worst_exit(s["exit_code"] for s in result["schemes"].values())
    print(f"exit {code}: the worse of the two runs' codes")
    return code
