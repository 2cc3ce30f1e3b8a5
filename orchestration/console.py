"""What a person reads of a run on the console: rounded numbers with units, no `None`, one
line per run for the commands that run many (compare, sweep, suite), and the exit code of a
command that ran several fleets (the worst of theirs).

Pure text: a Report (analysis.report_model) and the scenario in, strings out; the callers
print them. The progress line of a running fleet is orchestration.progress.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from analysis.fmt import num, secs, size
from analysis.recording import describe
from analysis.report_model import Report
from fleet.errors import EXIT_OK, EXIT_PROCESS_FAILED
from fleet.scenario import Scenario

# Which of several exit codes a command that ran several fleets returns: the first of these
# that any run has (the same order that decides a single run's code, docs/CLI.md "Exit codes");
# any other non-zero code (2 bad input, 6 the QP solver failed, 7 a recording unreadable, 1
# a crash) ranks just after 5: a failure of its own, worse than a run that completed (of
# two such codes, the lower wins).
EXIT_ORDER = (130, 5, 8, 9, 3, 4)


def worst_exit(codes: Iterable[int | None]) -> int:
    """The exit code of a command that ran several fleets: the worst of theirs by
    EXIT_ORDER; None (a run that left no code: its worker crashed) counts as 5 (a process
    failed); 0 when every code is 0 or there is none."""
    def rank(code: int) -> tuple[float, int]:
        if code == EXIT_OK:
            return (math.inf, 0)
        if code in EXIT_ORDER:
            i = EXIT_ORDER.index(code)
            return (i if i < 2 else i + 1, 0)
        return (2, code)  # any other failure: after 130 and 5, before 8; the lowest first

    known = [EXIT_PROCESS_FAILED if c is None else int(c) for c in codes]
    return min(known, key=rank, default=EXIT_OK)


def start_line(run_id: str, sc: Scenario, mode: str, processes: int, out: Path,
               rate_factor: float = 1.0) -> str:
    """The first line of a run: what is starting, how big it is, where its files go."""
    robots = len(sc.robot_ids())
    how = mode if mode == "lockstep" else f"{mode} x{num(rate_factor)}"
    groups = f"{len(sc.groups)} groups" if len(sc.groups) > 1 else "1 group"
    return (f"run {run_id}: {sc.name}, {how}, {robots} robots in {groups}, {processes} "
            f"fleet processes, at most {secs(sc.duration_s)} simulated; files in {out}")


def _min_h(value: float | None, unit: str, present: bool, absent: str) -> str:
    """A min h figure: its value, or why there is none."""
    if not present:
        return f"- ({absent})"
    return num(value, unit, none="- (no ground truth)")


def _safety(r: Report, sc: Scenario) -> str:
    s = r.safety
    viol = s.violations
    if viol:
        fams: dict[str, int] = {}
        for v in viol:
            fams[v.family] = fams.get(v.family, 0) + 1
        what = (f"{len(viol)} violation episode(s) ("
                + ", ".join(f"{f} {n}" for f, n in sorted(fams.items())) + ")")
    else:
        what = "no violation"
    eps = sorted({float(g.epsilon) for g in sc.groups})
    band = "/".join(num(e) for e in eps)
    obstacle = _min_h(s.min_h_obstacle, "m^2" if _circles(sc) else "(no unit)",
                      bool(sc.obstacles), "no obstacles")
    group = _min_h(s.min_h_group, "(no unit)", len(sc.groups) > 1, "one group")
    return (f"safety on ground truth: {what}; formation max |d - a| "
            f"{num(s.formation_max_abs_error_m, 'm')} (band +/- {band} m); min h: formation "
            f"{_min_h(s.min_h_formation, 'm^2', True, '')}, obstacle {obstacle}, other "
            f"groups {group}")


def _bodies(r: Report) -> list[str]:
    """The body line (analysis.bodies): each checked family's smallest clearance [m]."""
    b = r.safety.bodies
    if b is None:
        return []
    parts = []
    for fam in ("body_obstacle", "body_boundary", "body_intergroup", "body_intragroup"):
        f = getattr(b, fam)
        if f.min_clearance_m is None:
            continue
        name = fam.removeprefix("body_")
        parts.append(f"{name} {num(f.min_clearance_m, 'm')}" + (
            f" (penetration {num(f.worst_penetration_m, 'm')})"
            if f.worst_penetration_m > 0 else ""))
    return [f"  bodies on ground truth, smallest clearance: {', '.join(parts)}"] if parts else []


def _circles(sc: Scenario) -> bool:
    """True when every obstacle is a circle (its h is in m^2; an ellipse's has no unit)."""
    return all(o.shape == "circle" for o in sc.obstacles)


def _goal(r: Report) -> str:
    g = r.goal
    if g.reached:
        return (f"goal: reached at {secs(g.time_s)}, final max error "
                f"{num(g.final_max_error_m, 'm')}")
    return (f"goal: not reached by simulated {secs(r.sim_time_s)}, final max error "
            f"{num(g.final_max_error_m, 'm')}")


def summary(r: Report, sc: Scenario, out: Path, figures: bool = True) -> list[str]:
    """The lines printed at the end of a run (stdout); figures: whether PNGs were drawn."""
    q, c = r.qp, r.communication.total
    speed = (f" ({num(r.sim_time_s / r.wall_time_s, digits=2)}x real time)"
             if r.wall_time_s and r.sim_time_s else "")
    lines = [
        f"run {r.run_id} ({r.scenario}, {r.mode}): {secs(r.sim_time_s)} simulated in "
        f"{secs(r.wall_time_s)} of wall time{speed}",
        f"  {_goal(r)}",
        f"  {_safety(r, sc)}",
        *_bodies(r),
        f"  QP: {q.solves} solves ({q.relaxed} relaxed, {q.stopped} stopped), median solve "
        f"time {num(q.solve_time_us.median, 'us')} (in the fleet, under its load)",
        f"  communication: {c.messages} messages, {size(c.bytes)} published",
    ]
    m = r.memory.by_role.get("robot")
    if m is not None:
        lines.append(f"  memory per robot process (largest, read from outside): peak RSS "
                     f"{num(m.peak_vmhwm_max_mib, 'MiB')}, PSS {num(m.pss_max_mib, 'MiB')}, "
                     f"USS {num(m.uss_max_mib, 'MiB')}")
    if r.recording is not None:
        lines.append(f"  {describe(r.recording)}")
    also = "report.md and figures" if figures else "report.md"
    lines.append(f"  report: {out / 'report.json'} (and {also} in the same folder)")
    if r.exit is not None:
        lines.append(f"exit {r.exit.code}: {r.exit.meaning}")
    return lines


def verdict(r: Report) -> str:
    """What became of a run, in a few words with its numbers (no exit code)."""
    g = r.goal
    goal = (f"goal reached at {secs(g.time_s)}" if g.reached
            else f"goal not reached by {secs(r.sim_time_s)} (final max error "
                 f"{num(g.final_max_error_m, 'm')})")
    viol = r.safety.violations
    safety = (f"{len(viol)} violation episode(s) ("
              + ", ".join(sorted({v.family for v in viol})) + ")") if viol else "no violation"
    code = r.exit.code if r.exit is not None else None
    if code == 130:
        return f"interrupted at simulated {secs(r.sim_time_s)}"
    if r.failure and code in (5, 8, 10):
        return f"{r.failure[:160]}"
    if code == 9 and r.recording is not None:
        return f"{goal}, {safety}; recording incomplete: {'; '.join(r.recording.problems)}"
    return f"{goal}, {safety}"


def run_line(label: str, r: Report | None, code: int | None) -> str:
    """One line per run of compare, sweep and suite: label, exit code, verdict."""
    shown = "-" if code is None else str(code)
    if r is None:
        return f"{label}: exit {shown}, no report.json"
    return f"{label}: exit {shown}, {verdict(r)}"
