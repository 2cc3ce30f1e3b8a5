"""`DIR/report.md`: a run's numbers and figures laid out for a person to read.

`markdown(report, figures)` is pure (report.json dictionary in, text out);
`write_outputs` draws the figures (analysis.figures) and writes report.md, and never raises: a
figure that cannot be drawn is reported on stderr and in report.md, report.json is untouched.
"""

from __future__ import annotations

import sys
import traceback
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet.files import write_atomic
from fleet.scenario import Scenario

_CAPTIONS = {
    "trajectories.png": "Snapshots: look-ahead point tracks, formation edges, group ellipses, "
    "obstacles and goals (ground truth).",
    "distances.png": "Inter-robot distances of the formation edges with the desired value "
    "and the ±ε band (ground truth).",
    "h.png": "Safety margins h per robot on ground truth, one panel per kind: the formation "
    "band (the tighter of its upper and lower limit, m²), the nearest static obstacle (m² for "
    "a circle), the nearest other group's ellipse (no unit) and the field boundary (m); below "
    "0 is a violation.",
    "communication.png": "Messages per second of simulated time by category (published and "
    "delivered; a rate under one a second is annotated with its count in the run).",
}


def _v(x: Any, spec: str = ".4g", none: str = "–") -> str:
    if x is None:
        return none
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def _header(report: dict[str, Any]) -> list[str]:
    lines = [
        f"# Run {report.get('run_id', '?')}: {report.get('scenario', '?')}",
        "",
        f"Mode {report.get('mode')}, inter-group scheme `{report.get('inter_group')}`, group "
        f"avoidance `{report.get('group_avoidance')}`, seed {report.get('seed')}. Simulated "
        f"{_v(report.get('sim_time_s'), '.2f')} s in {_v(report.get('wall_time_s'), '.2f')} s "
        "of wall time.",
        "",
    ]
    if report.get("failure"):
        lines += [f"**Failure:** {report['failure']}", ""]
    rec = report.get("recording")
    if isinstance(rec, dict) and not rec.get("complete", True):
        lines += [f"**Recording incomplete:** {'; '.join(rec.get('problems') or [])} "
                  f"(covers {_v(rec.get('covered_from_s'), '.2f')} to "
                  f"{_v(rec.get('covered_to_s'), '.2f')} s).", ""]
    ex = report.get("exit")
    if isinstance(ex, dict):
        lines += [f"Exit code {ex.get('code')}: {ex.get('meaning')}.", ""]
    return lines


def _outcome(g: dict[str, Any], s: dict[str, Any], q: dict[str, Any]) -> list[str]:
    """The outcome table: goal, safety and QP figures (every row with its unit; `–` where a
    figure does not exist, e.g. min h group with one group)."""
    st = q.get("solve_time_us") or {}
    return [
        "## Outcome",
        "",
        "| quantity | value |",
        "|---|---:|",
        f"| goal reached | {_v(g.get('reached'))} |",
        f"| goal time [s] | {_v(g.get('time_s'), '.2f')} |",
        f"| final max goal error [m] | {_v(g.get('final_max_error_m'))} |",
        f"| formation max abs(d - a) [m] | {_v(s.get('formation_max_abs_error_m'))} |",
        f"| min h formation [m²] | {_v(s.get('min_h_formation'))} |",
        f"| min h obstacle [m² for circles; no unit for ellipses] | "
        f"{_v(s.get('min_h_obstacle'), none='– (no obstacle)')} |",
        f"| min h group [no unit] | {_v(s.get('min_h_group'), none='– (no other group)')} |",
        f"| min inter-group distance [m] | "
        f"{_v(s.get('min_intergroup_distance_m'), none='– (no other group)')} |",
        f"| violation episodes | {len(s.get('violations', []))} |",
        f"| QP solves / relaxed / stopped | {q.get('solves')} / {q.get('relaxed')} / "
        f"{q.get('stopped')} |",
        f"| QP solve time median / p99 [µs] | {_v(st.get('median'), '.1f')} / "
        f"{_v(st.get('p99'), '.1f')} |",
        "",
        "The QP solve time is the whole safe_input call of each robot's control tick, "
        "measured inside the running fleet: the robot's own rows of that tick (they depend on "
        "the scenario and the situation), while every process of the fleet shares the same "
        "cores. It is therefore longer than BENCHMARKS.md's \"Safety filter\" figure (median "
        "39.9 µs; `python -m bench.bench_qp`), which times one fixed scene in a process of "
        "its own on an idle machine.",
        "",
    ]


_BODY_LABELS = {"body_obstacle": "obstacle (wheel centre inside)",
                "body_boundary": "boundary (closer than radius_m to the field edge)",
                "body_intergroup": "inter-group (wheel centres closer than 2 radius_m)",
                "body_intragroup": "intra-group (wheel centres closer than 2 radius_m)"}


def _bodies(s: dict[str, Any]) -> list[str]:
    """The body table: worst penetration per family, when and whose (none: no section)."""
    bodies = s.get("bodies")
    if not bodies:
        return []
    lines = ["### Bodies (discs of robot.radius_m at the wheel centres, ground truth)", "",
             "| family | counts | min clearance [m] | worst penetration [m] | at [s] | who |",
             "|---|---|---:|---:|---:|---|"]
    for fam, label in _BODY_LABELS.items():
        b = bodies.get(fam)
        if b is None:
            continue
        lines.append(f"| {label} | {_v(b['counts'])} | {_v(b['min_clearance_m'])} | "
                     f"{_v(b['worst_penetration_m'])} | {_v(b['time_s'], '.2f')} | "
                     f"{b['who'] or '-'} |")
    return [*lines, ""]


def _ground_truth(plant: dict[str, Any]) -> list[str]:
    """Where the safety figures come from when it is not the simulator (plant = "ros2")."""
    src = plant.get("ground_truth")
    return [f"Safety figures are computed on {src}.", ""] if isinstance(src, str) else []


def _violations(viol: list[dict[str, Any]]) -> list[str]:
    """The first 20 violation episodes (none: no section)."""
    if not viol:
        return []
    lines = ["### Violations (ground truth h < 0)", "",
             "| family | who | start [s] | end [s] | worst h [unit of its family] |",
             "|---|---|---:|---:|---:|"]
    for ep in viol[:20]:
        lines.append(f"| {ep['family']} | {ep['who']} | {_v(ep['start_s'], '.2f')} | "
                     f"{_v(ep['end_s'], '.2f')} | {_v(ep['worst'])} |")
    if len(viol) > 20:
        lines.append(f"| ... {len(viol) - 20} more | | | | |")
    return [*lines, ""]


def _fault_windows(report: dict[str, Any]) -> list[str]:
    faults = report.get("faults") or {}
    windows = faults.get("windows") if isinstance(faults, dict) else None
    if not windows:
        return []
    lines = ["### Fault windows (shaded in the time plots)", "",
             "| kind | start [s] | end [s] |", "|---|---:|---:|"]
    for w in windows:
        lines.append(f"| {w.get('kind')} | {_v(w.get('start_s'))} | {_v(w.get('end_s'))} |")
    return [*lines, ""]


def _communication(c: dict[str, Any]) -> list[str]:
    """Totals, the per-category table and the inter-group traffic sentence."""
    lines = [
        "## Communication",
        "",
        f"Total: {c['total']['messages']} publications ({c['total']['bytes']} bytes), "
        f"{c['total'].get('delivered_messages', 0)} deliveries. Rates are per second of "
        "simulated time; dropped and missing are counts of messages in the run.",
        "",
        "| category | published [1/s] | delivered [1/s] | bytes [B/s] | dropped | missing |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for cat, ps in c.get("per_second", {}).items():
        bc = c["by_category"].get(cat, {})
        lines.append(f"| {cat} | {ps['messages_per_s']:.1f} | {ps['delivered_per_s']:.1f} | "
                     f"{ps['bytes_per_s']:.0f} | {bc.get('dropped', 0)} | "
                     f"{bc.get('missing', 0)} |")
    ig = c.get("inter_group")
    if ig:
        lines += [
            "",
            f"Inter-group traffic (`{ig['scheme']}` scheme): "
            f"{_v(ig['per_control_step'], '.2f')} "
            f"deliveries per control step (design predicts "
            f"{_v(ig['expected_per_control_step'], '.2f')}), "
            f"{_v(ig['bytes_per_control_step'], '.0f')} bytes per control step, over "
            f"{ig['control_steps']} control steps"
            + ("; by kind: " + ", ".join(f"{k} {v}" for k, v in ig["deliveries"].items())
               if ig["deliveries"] else "; none (one group: no traffic between groups)")
            + ".",
        ]
    return [*lines, ""]


def markdown(report: dict[str, Any], figures: list[str], notes: list[str] | None = None) -> str:
    """The report.md text for a report.json dictionary and figure file names (in DIR)."""
    s = report["safety"]
    lines = [
        *_header(report),
        *_outcome(report["goal"], s, report.get("qp", {})),
        *_bodies(s),
        *_ground_truth(report.get("plant") or {}),
        *_violations(s.get("violations", [])),
        *_fault_windows(report),
        *_communication(report["communication"]),
    ]
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            lines += [f"![{f}]({f})", "", _CAPTIONS.get(f, ""), ""]
    for n in notes or []:
        lines += [f"> {n}", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_outputs(
    out: Path,
    scenario: Scenario,
    report: dict[str, Any],
    series: dict[str, Any] | None,
    traj: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    *,
    figures: bool = True,
) -> list[Path]:
    """Draw the figures (if `figures`) and write out/report.md. Never raises: errors go to
    stderr and into report.md. Returns the files written."""
    written: list[Path] = []
    names: list[str] = []
    notes: list[str] = []
    if figures and series is not None and traj is not None:
        try:
            # Imported here: matplotlib is only loaded when figures are wanted.
            from analysis.figures import write_figures

            paths = write_figures(out, scenario, series, traj[0], traj[1], report)
            written += paths
            names = [p.name for p in paths]
        except Exception as exc:  # a figure must never cost the run its report
            notes.append(f"figures could not be drawn: {exc!r}")
            print(f"warning: figures not drawn: {exc!r}", file=sys.stderr)
            traceback.print_exc(file=sys.stderr)
    try:
        md = out / "report.md"
        write_atomic(md, markdown(report, names, notes))
        written.append(md)
    except Exception as exc:
        print(f"warning: report.md not written: {exc!r}", file=sys.stderr)
    return written
