"""The scenario suite's numbers, text and figure (`orchestrator.py suite`, docs in README).

Everything here reads what a finished run left behind: its report.json (as a `Report`) and
its ground truth (wheel-centre poses from the run's recording). From the ground truth come
the figures report.json does not hold: deadlock episodes (a group still while not at its
goal), each group's arrival time and the field-boundary margin. `summarise_run` makes one
run's entry of suite.json, `aggregate` one (scenario, rule) row, `markdown` suite.md and
`plot_grid` the trajectory panels (one per scenario).

Units: seconds of simulated time, metres, m/s; look-ahead points (the paper's p_i) are the
controlled points, as everywhere in the project.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from analysis.report_model import Report
from fleet.geometry import lookahead_points
from fleet.scenario import Scenario

FloatArray = NDArray[np.float64]

FAMILIES = ("formation", "obstacle", "group", "boundary")
BODY_FAMILIES = ("body_obstacle", "body_boundary", "body_intergroup", "body_intragroup")


@dataclass(frozen=True)
class StallRule:
    """A group is *still* at time t when its members' look-ahead points moved on average
    less than speed_m_s * window_s over the last window_s [s] (a window, so camera-noise
    jitter of the commands does not count as motion: over 1 s, the jitter of two triangles
    wedged in corridor_head_on, 2 mm camera noise, was 7 mm, more than 5 mm/s x 1 s, with
    0.3 mm of net motion in 10 s; 2 s is the default since); a deadlock episode is a stretch of
    at least min_duration_s [s] in which the group is still and not at its goal (some member
    farther than the scenario's goal tolerance from its goal).

    An episode counts as *resolved* only when the group then makes progress towards its
    goal: within progress_within_s [s] after the episode ends, its look-ahead centroid
    comes at least progress_m [m] closer to its goal centroid than it was when the episode
    began, or the group reaches its goal. Moving again without that gain is "no progress"
    (e.g. two groups jostling in a corridor); still until the run ends is "stuck at end"."""

    speed_m_s: float = 0.005
    window_s: float = 2.0
    min_duration_s: float = 5.0
    progress_m: float = 0.25
    progress_within_s: float = 60.0

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "window_s", "min_duration_s", "progress_m",
                     "progress_within_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"StallRule.{name} = {v!r}: must be a finite number > 0")


def truth_from_recording(path: str | Path) -> tuple[FloatArray, FloatArray]:
    """Ground truth of a run from its run.mcap: t (T,) [s] (strictly increasing, one row per
    Truth message, i.e. per camera image) and wheel-centre poses (T, N, 3) [m, m, rad] in
    scenario order. Raises fleet.errors.RecordingError when the file cannot be read."""
    from fleet.wire.keys import Category
    from fleet.wire.messages import Truth
    from recorder.mcap_io import read_recording

    rec = read_recording(path)
    ts: list[float] = []
    poses: list[FloatArray] = []
    for _topic, msg in rec.iter_messages(category=Category.TRUTH):
        if isinstance(msg, Truth) and (not ts or msg.stamp > ts[-1]):
            ts.append(float(msg.stamp))
            poses.append(np.asarray(msg.poses, dtype=float))
    if not ts:
        return np.zeros(0), np.zeros((0, 0, 3))
    return np.asarray(ts), np.stack(poses)


def _group_index(sc: Scenario) -> list[tuple[str, list[int], FloatArray]]:
    """(group id, member columns, member goals (n, 2) [m]) per group, scenario order."""
    col = {rid: i for i, rid in enumerate(sc.robot_ids())}
    out = []
    for g in sc.groups:
        goals = np.array([r.goal if r.goal is not None else (math.nan, math.nan)
                          for r in g.robots], dtype=float)
        out.append((g.id, [col[r.id] for r in g.robots], goals))
    return out


def _episodes(t: FloatArray, since: FloatArray, stuck: NDArray[np.bool_],
              rule: StallRule) -> list[tuple[int, int]]:
    """(first, last) sample index of each run of True in stuck (T,) lasting >= the rule's
    minimum from since[first] [s] (the start of the still window that made it True)."""
    out = []
    k, n = 0, len(stuck)
    while k < n:
        if not stuck[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and stuck[j + 1]:
            j += 1
        if t[j] - since[k] >= rule.min_duration_s:
            out.append((k, j))
        k = j + 1
    return out


def _ending(t: FloatArray, dist: FloatArray, at_goal: NDArray[np.bool_], first: int,
            last: int, rule: StallRule) -> tuple[str, float]:
    """How the episode of samples first..last ended, and the progress [m] made: the largest
    decrease of dist (T,) [m] (centroid to goal centroid) from dist[first] within the rule's
    window after t[last] (0 if none)."""
    if last == len(t) - 1:
        return "stuck at end", 0.0
    after = slice(last + 1, int(np.searchsorted(t, t[last] + rule.progress_within_s,
                                                side="right")))
    gain = max(0.0, float(dist[first] - dist[after].min())) if dist[after].size else 0.0
    if gain >= rule.progress_m or bool(at_goal[after].any()):
        return "resolved", gain
    return "no progress", gain


def group_motion(sc: Scenario, t: FloatArray, poses: FloatArray,
                 rule: StallRule | None = None) -> dict[str, dict[str, Any]]:
    """Per group: arrival time [s] (first sample with every member within the goal tolerance;
    None if never) and deadlock episodes, each {start_s, end_s, duration_s, ended,
    progress_m, centre} with ended = "resolved" (afterwards the group made progress towards
    its goal, StallRule), "no progress" (it moved again, but not closer to its goal) or
    "stuck at end", progress_m the centroid's largest approach to its goal [m] within the
    rule's window after the episode, and centre the group's look-ahead centroid [m] when it
    stopped. t (T,), poses (T, N, 3)."""
    rule = rule or StallRule()
    out: dict[str, dict[str, Any]] = {}
    if t.size == 0:
        return {gid: {"arrival_s": None, "deadlocks": []} for gid, _, _ in _group_index(sc)}
    pts = lookahead_points(poses, sc.robot.lookahead_m)  # (T, N, 2)
    # index of the sample window_s earlier (clamped to the first sample)
    back = np.searchsorted(t, t - rule.window_s + 1e-9)
    span = np.maximum(t - t[back], 1e-9)
    for gid, idx, goals in _group_index(sc):
        p = pts[:, idx, :]
        err = np.linalg.norm(p - goals[None, :, :], axis=2).max(axis=1)  # (T,)
        at_goal = err <= sc.goal_tolerance_m
        dist = np.linalg.norm(p.mean(axis=1) - goals.mean(axis=0), axis=1)  # (T,) [m]
        moved = np.linalg.norm(p - p[back], axis=2).mean(axis=1)  # (T,) [m]
        full = (t - t[0]) >= rule.window_s  # a whole window behind: speed is defined
        still = full & (moved / span < rule.speed_m_s)
        episodes = []
        for k, j in _episodes(t, t[back], still & ~at_goal, rule):
            start = float(t[back[k]])  # the group has been still since the window began
            c = p[back[k]].mean(axis=0)
            ended, gain = _ending(t, dist, at_goal, int(back[k]), j, rule)
            episodes.append({
                "start_s": round(start, 3), "end_s": round(float(t[j]), 3),
                "duration_s": round(float(t[j]) - start, 3),
                "ended": ended, "progress_m": round(gain, 3),
                "centre": [round(float(c[0]), 3), round(float(c[1]), 3)],
            })
        hit = np.flatnonzero(at_goal)
        out[gid] = {"arrival_s": round(float(t[hit[0]]), 3) if hit.size else None,
                    "deadlocks": episodes}
    return out


# A triangle counts as folded when its signed area [m^2] has the opposite sign of the start
# shape's and is larger than this (noise around a flat triangle is not a fold).
FOLD_AREA_M2 = 1e-3


def _triangles(g: Any) -> list[tuple[str, str, str]]:
    """Every triangle (a, b, c) of the group's graph, ids in scenario order."""
    ids = [r.id for r in g.robots]
    edges = {frozenset(e) for e in g.edges}
    return [(a, b, c) for i, a in enumerate(ids) for j, b in enumerate(ids[i + 1:], i + 1)
            for c in ids[j + 1:]
            if {frozenset((a, b)), frozenset((b, c)), frozenset((a, c))} <= edges]


def formation_folds(sc: Scenario, t: FloatArray, poses: FloatArray) -> list[dict[str, Any]]:
    """Fold episodes on ground truth: a triangle of a group's graph whose signed area flips
    sign against its start shape (by more than FOLD_AREA_M2), i.e. the formation became its
    own mirror image there, which distance rows alone cannot see. One entry per triangle
    that folded: {group, triangle, start_s, end_s}. t (T,), poses (T, N, 3)."""
    if t.size == 0:
        return []
    col = {rid: i for i, rid in enumerate(sc.robot_ids())}
    pts = lookahead_points(poses, sc.robot.lookahead_m)  # (T, N, 2)
    out: list[dict[str, Any]] = []
    for g in sc.groups:
        for tri in _triangles(g):
            a, b, c = (pts[:, col[r], :] for r in tri)
            area = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                          - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
            flipped = np.flatnonzero(np.sign(area[0]) * area < -FOLD_AREA_M2)
            if flipped.size:
                out.append({"group": g.id, "triangle": list(tri),
                            "start_s": round(float(t[flipped[0]]), 3),
                            "end_s": round(float(t[flipped[-1]]), 3)})
    return out


def boundary_margin(sc: Scenario, poses: FloatArray) -> float | None:
    """Smallest distance [m] of any look-ahead point to the field edge over the run
    (negative = outside); None without samples or without a boundary CBF."""
    if poses.size == 0 or not sc.field.boundary_cbf:
        return None
    p = lookahead_points(poses, sc.robot.lookahead_m)
    (x0, x1), (y0, y1) = sc.field.x, sc.field.y
    m = np.minimum.reduce([p[..., 0] - x0, x1 - p[..., 0], p[..., 1] - y0, y1 - p[..., 1]])
    return round(float(m.min()), 6)


FAILURE_KINDS = ("stall", "band", "obstacle", "boundary", "group", "timeout", "process")


def failure_kinds(entry: dict[str, Any]) -> list[str]:
    """What went wrong in one run (a summarise_run entry), in FAILURE_KINDS order: stall =
    goal not reached and some deadlock episode not resolved (no progress, or stuck at the
    end); band = a formation violation or the band broken on ground truth (band_error_m >
    0); obstacle, boundary, group = a violation of that family on ground truth; timeout =
    goal not reached without a stall (still moving when the time ran out); process = a
    process failure. Empty for a success."""
    kinds = []
    unresolved = any(d["ended"] != "resolved" for d in entry["deadlocks"])
    if not entry["goal_reached"] and unresolved:
        kinds.append("stall")
    if entry["violations"]["formation"] or (entry["band_error_m"] or 0.0) > 0.0:
        kinds.append("band")
    kinds += [f for f in ("obstacle", "boundary", "group") if entry["violations"][f]]
    if not entry["goal_reached"] and not unresolved:
        kinds.append("timeout")
    if entry.get("failure") is not None:
        kinds.append("process")
    return kinds


def summarise_run(sc: Scenario, report: Report, motion: dict[str, dict[str, Any]],
                  boundary_m: float | None,
                  folds: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """One run's entry in suite.json. success = every goal reached, no ground-truth
    violation and no process failure. band_error_m = max |d - a| over edges and time minus
    the smallest epsilon (> 0: the band was broken on ground truth); folds: the
    `formation_folds` of the run (reported next to success, not part of it)."""
    s, q = report.safety, report.qp
    eps = min(g.epsilon for g in sc.groups)
    err = s.formation_max_abs_error_m
    fam_viol = {f: sum(1 for v in s.violations if v.family == f)
                for f in (*FAMILIES, *BODY_FAMILIES)}
    bodies = s.bodies
    body_pen = {f: getattr(bodies, f).worst_penetration_m if bodies is not None else None
                for f in BODY_FAMILIES}
    deadlocks = [dict(e, group=gid) for gid, m in motion.items() for e in m["deadlocks"]]
    entry: dict[str, Any] = {
        "success": bool(report.goal.reached and not s.violations and report.failure is None),
        "goal_reached": report.goal.reached,
        "time_to_goal_s": report.goal.time_s,
        "sim_time_s": report.sim_time_s,
        "arrival_s": {gid: m["arrival_s"] for gid, m in motion.items()},
        "min_h": {"formation": s.min_h_formation, "obstacle": s.min_h_obstacle,
                  "group": s.min_h_group, "boundary": boundary_m},
        "violations": fam_viol,
        "body_penetration_m": body_pen,
        "max_abs_edge_error_m": err,
        "band_error_m": round(err - eps, 6) if err is not None else None,
        "qp": {"solves": q.solves, "relaxed": q.relaxed, "stopped": q.stopped,
               "deadlock_nudges": q.deadlock_nudges, "max_slack": q.max_slack},
        "deadlocks": deadlocks,
        "folds": folds or [],
        "failure": report.failure,
    }
    entry["failure_kinds"] = failure_kinds(entry)
    return entry


def _min(vals: list[Any]) -> float | None:
    xs = [v for v in vals if v is not None]
    return min(xs) if xs else None


def _max(vals: list[Any]) -> float | None:
    xs = [v for v in vals if v is not None]
    return max(xs) if xs else None


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The (scenario, rule) row of suite.json over its seeds' entries (summarise_run plus
    exit_code; a run without report.json is {"error": ...}): success count, median time to
    goal of the seeds that reached it (with or without a violation), worst min h per
    family, worst band error, QP sums and the deadlock episodes by how they ended."""
    ok = [r for r in runs if "error" not in r]
    times = sorted(r["time_to_goal_s"] for r in ok if r["goal_reached"])
    dl = [e for r in ok for e in r["deadlocks"]]
    kinds_of = [failure_kinds(r) for r in ok]
    return {
        "runs": len(runs),
        "successes": sum(1 for r in ok if r["success"]),
        "goal_reached": sum(1 for r in ok if r["goal_reached"]),
        "time_to_goal_s": float(np.median(times)) if times else None,
        "min_h": {f: _min([r["min_h"][f] for r in ok]) for f in FAMILIES},
        "violations": {f: sum(r["violations"].get(f, 0) for r in ok)
                       for f in (*FAMILIES, *BODY_FAMILIES)},
        "body_penetration_m": {f: _max([r.get("body_penetration_m", {}).get(f) for r in ok])
                               for f in BODY_FAMILIES},
        "band_error_m": _max([r["band_error_m"] for r in ok]),
        "band_broken_runs": sum(1 for r in ok if (r["band_error_m"] or 0.0) > 0.0),
        "relaxed": sum(r["qp"]["relaxed"] for r in ok),
        "stopped": sum(r["qp"]["stopped"] for r in ok),
        "deadlocks": len(dl),
        "deadlocks_resolved": sum(1 for e in dl if e["ended"] == "resolved"),
        "deadlocks_no_progress": sum(1 for e in dl if e["ended"] == "no progress"),
        "deadlocks_stuck": sum(1 for e in dl if e["ended"] == "stuck at end"),
        "failure_kinds": {k: sum(1 for kinds in kinds_of if k in kinds)
                          for k in FAILURE_KINDS},
        "folded_runs": sum(1 for r in ok if r.get("folds")),
        "errors": [r["error"] for r in runs if "error" in r],
    }


def _f(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def _verdict(row: dict[str, Any]) -> str:
    """One word or phrase for a (scenario, rule) row: what went wrong first."""
    if row["errors"]:
        return "run error"
    bad = []
    for fam in ("obstacle", "group", "boundary", *BODY_FAMILIES):
        if row["violations"].get(fam):
            bad.append(f"{fam.replace('_', ' ')} violated")
    if row["band_broken_runs"]:
        bad.append("band broken")
    if row.get("folded_runs"):
        bad.append("folded")
    if row["goal_reached"] < row["runs"]:
        unresolved = row["deadlocks_stuck"] + row.get("deadlocks_no_progress", 0)
        bad.append("stall" if unresolved else "no goal")
    return ", ".join(bad) if bad else "ok"


def _kinds(row: dict[str, Any]) -> str:
    """'stall 2, band 1' from a row's failure_kinds counts; '-' when none."""
    counts = row.get("failure_kinds") or {}
    return ", ".join(f"{k} {n}" for k, n in counts.items() if n) or "-"


def table(result: dict[str, Any]) -> list[str]:
    """The markdown table of suite.md, one line per (scenario, rule)."""
    lines = [
        "| scenario | rule | success | time to goal [s] | min h formation | min h obstacle "
        "| min h group | min boundary [m] | body penetration [m] obstacle / boundary / "
        "inter / intra | band error [m] | relaxed | stopped | deadlocks "
        "(resolved / no progress / stuck) | folded | failures (runs) | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        h = r["min_h"]
        pen = " / ".join(_f(r.get("body_penetration_m", {}).get(f), ".3f")
                         for f in BODY_FAMILIES)
        lines.append(
            f"| {r['scenario']} | {r['rule']} | {r['successes']}/{r['runs']} | "
            f"{_f(r['time_to_goal_s'], '.1f')} | {_f(h['formation'])} | {_f(h['obstacle'])} | "
            f"{_f(h['group'])} | {_f(h['boundary'])} | {pen} | "
            f"{_f(r['band_error_m'], '+.3f')} | "
            f"{r['relaxed']} | {r['stopped']} | {r['deadlocks']} ({r['deadlocks_resolved']} / "
            f"{r.get('deadlocks_no_progress', 0)} / {r['deadlocks_stuck']}) | "
            f"{r.get('folded_runs', 0)} | {_kinds(r)} | {_verdict(r)} |")
    return lines


def _deadlock_lines(result: dict[str, Any]) -> list[str]:
    lines = []
    for e in result["runs"]:
        for d in e.get("deadlocks", []):
            lines.append(f"- {e['scenario']} / {e['rule']} / seed {e['seed']}: group "
                         f"{d['group']} still from {d['start_s']:.1f} s to {d['end_s']:.1f} s "
                         f"at ({d['centre'][0]:.2f}, {d['centre'][1]:.2f}) m: {d['ended']}"
                         + (f" ({d['progress_m']:.2f} m closer within the window)"
                            if "progress_m" in d and d["ended"] != "stuck at end" else ""))
    return lines or ["- none"]


def markdown(result: dict[str, Any], figures: list[str]) -> str:
    """suite.md: readable on its own (what each scenario tests, the table, the verdict)."""
    rows = result["rows"]
    total = sum(r["runs"] for r in rows)
    ok = sum(r["successes"] for r in rows)
    lines = [
        "# Scenario suite", "",
        f"{len(result['scenarios'])} scenarios from `{result['directory']}` x rules "
        f"{', '.join(result['rules'])} x seeds {result['seeds']} (camera noise), lockstep; "
        f"overrides: {', '.join(result['overrides']) or 'none'}; wall time "
        f"{result['wall_time_s'] / 60:.1f} min.", "",
        f"**Verdict: {ok} of {total} runs succeed** (success = every group at its goal, no "
        "violation of any safety family on ground truth, no process failure).", "",
    ]
    for rule in result["rules"]:
        mine = [r for r in rows if r["rule"] == rule]
        fails = [f"{r['scenario']} ({_verdict(r)})" for r in mine if _verdict(r) != "ok"]
        lines.append(f"- `{rule}`: {sum(r['successes'] for r in mine)}/"
                     f"{sum(r['runs'] for r in mine)} succeed; not ok: "
                     f"{'; '.join(fails) or 'none'}.")
    lines += ["", "## Results", "", *table(result), "",
              "Columns: success = successful seeds / seeds; time to goal = median over the "
              "seeds that reached every goal, violation or not [s]; min h = the worst "
              "ground-truth value over all seeds "
              "(formation [m²], obstacle [m²] for circles, group [-], boundary = smallest "
              "distance of a look-ahead point to the field edge [m]; < 0 is a violation); body "
              "penetration = the worst depth over all seeds [m] of a wheel centre inside an "
              "obstacle, closer than robot.radius_m to the field edge, or closer than 2 "
              "radius_m to another group's / its own group's (> 0 is a violation; boundary "
              "only with field.boundary_cbf); band "
              "error = worst max |d - a| - epsilon [m] (> 0: the band was broken); relaxed / "
              "stopped = QPs summed over robots and seeds; deadlocks = episodes of a group "
              "still (< 5 mm/s over 2 s) for >= 5 s away from its goal, found on ground "
              "truth: resolved (within 60 s after it the group's centroid came >= 0.25 m "
              "closer to its goal, or the group arrived), no progress (it moved again, but "
              "not that much closer) or stuck at the end of the run; failures = runs per "
              "failure kind (stall: goal missed with an unresolved deadlock; timeout: goal "
              "missed without one; band, obstacle, boundary, group: ground-truth "
              "violations; process: a process failed); folded = "
              "seeds in which a triangle of a group's graph became its mirror image on "
              "ground truth (signed area flipped by more than 1e-3 m²).", "",
              "## Scenarios", ""]
    for s in result["scenarios"]:
        lines.append(f"- **{s['name']}** ({s['groups']} group(s), {s['robots']} robots, "
                     f"{s['obstacles']} obstacle(s), {s['duration_s']:.0f} s): {s['tests']}")
    lines += ["", "## Deadlock episodes", "", *_deadlock_lines(result), ""]
    if figures:
        lines += ["## Trajectories", ""]
        lines += [f"![{f}]({f})" for f in figures]
        lines.append("")
    return "\n".join(lines)
