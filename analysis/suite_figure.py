"""The suite's trajectory grid: one panel per scenario, one figure per group-avoidance rule
(matplotlib, Agg, no pyplot), drawn from each scenario's first-seed recording.

A panel shows the field, the obstacles, every look-ahead point's ground-truth track coloured
by group, the start (thin) and final (thick) formation edges, the goals (x) and where a
deadlock episode began (red circle); its title is the run's outcome.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from analysis.suite_report import truth_from_recording
from fleet.errors import FleetError
from fleet.files import save_figure
from fleet.geometry import lookahead_points
from fleet.scenario import Scenario, load_scenario

if TYPE_CHECKING:
    from matplotlib.axes import Axes


def _title(e: dict[str, Any]) -> str:
    if "error" in e:
        return "run error"
    if e["success"]:
        return f"ok, goal at {e['time_to_goal_s']:.1f} s"
    bits = [f for f, n in e["violations"].items() if n]
    if (e["band_error_m"] or 0.0) > 0 and "formation" not in bits:
        bits.append("band")
    if not e["goal_reached"]:
        bits.append("no goal")
    return ", ".join(bits)


def _panel(ax: Axes, sc: Scenario, t: np.ndarray, poses: np.ndarray,
           entry: dict[str, Any]) -> None:
    from matplotlib import colormaps
    from matplotlib.patches import Circle, Ellipse, Rectangle

    (x0, x1), (y0, y1) = sc.field.x, sc.field.y
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=0.8, ec="0.3"))
    for o in sc.obstacles:
        patch = (Circle(o.centre, float(o.radius or 0.0)) if o.shape == "circle"
                 else Ellipse(o.centre, 2 * float(o.a or 0), 2 * float(o.b or 0),
                              angle=math.degrees(o.theta)))
        patch.set(fc="0.8", ec="0.4")
        ax.add_patch(patch)
    cmap = colormaps["tab10"]
    col = {rid: i for i, rid in enumerate(sc.robot_ids())}
    pts = lookahead_points(poses, sc.robot.lookahead_m) if t.size else None
    for gi, g in enumerate(sc.groups):
        c = cmap(gi % 10)
        idx = [col[r.id] for r in g.robots]
        goals = np.array([r.goal for r in g.robots if r.goal is not None])
        if goals.size:
            ax.plot(goals[:, 0], goals[:, 1], "x", color=c, ms=4)
        if pts is None:
            continue
        for i in idx:
            ax.plot(pts[:, i, 0], pts[:, i, 1], "-", color=c, lw=0.6, alpha=0.7)
        for a, b in g.edge_list():
            for j, lw in ((0, 0.6), (-1, 1.6)):
                ax.plot([pts[j, col[a], 0], pts[j, col[b], 0]],
                        [pts[j, col[a], 1], pts[j, col[b], 1]], "-", color=c, lw=lw)
    for d in entry.get("deadlocks", []):
        ax.plot(*d["centre"], "o", mfc="none", mec="red", ms=9, mew=1.5)
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)
    ax.set_title(f"{sc.name}: {_title(entry)}", fontsize=8)


def plot_grid(result: dict[str, Any], rule: str, path: Path) -> Path | None:
    """Draw suite.json's first-seed runs of `rule` into path; None when there are none."""
    from matplotlib.figure import Figure

    first = min(result["seeds"])
    runs = {e["scenario"]: e for e in result["runs"]
            if e["rule"] == rule and e["seed"] == first}
    scen = [s for s in result["scenarios"] if s["name"] in runs]
    if not scen:
        return None
    ncols = min(4, len(scen))
    nrows = math.ceil(len(scen) / ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.4 * nrows))
    for k, s in enumerate(scen):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        entry = runs[s["name"]]
        sc = load_scenario(s["file"], tuple(result["overrides"]))
        try:
            t, poses = truth_from_recording(Path(entry["dir"]) / "run.mcap")
        except FleetError:
            t, poses = np.zeros(0), np.zeros((0, 0, 3))
        _panel(ax, sc, t, poses, entry)
    fig.suptitle(f"Scenario suite, rule '{rule}', seed {first}\nlook-ahead tracks (ground "
                 "truth), start / final formations (thin / thick), goals (x), deadlocks (red)",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.3 / (3.4 * nrows)))
    save_figure(fig, path, dpi=90)
    return path
