"""PNG figures of a run, in the manner of the paper's Figs. 3-6 (matplotlib, Agg, no pyplot).

Inputs are plain data: the resolved scenario, the ground-truth time series of
`analysis.safety.SafetyMonitor.time_series()`, a `Trajectory` of wheel-centre poses, and the
report dictionary (communication, optional `faults.windows`). Figures:

- `trajectories.png`: snapshots of the field at a few times: look-ahead point tracks so far,
  each robot named (up to 16 robots), formation edges, each group's true ellipse,
  obstacles, goals (Figs. 3-4);
- `distances.png`: inter-robot distances of every formation edge with the desired value and
  the +/- epsilon band (Figs. 5a/6a), or the errors d - a when there are many edges;
- `h.png`: ground-truth h per family over time, one line per robot (Figs. 5b/6b), each
  panel titled in words (formation upper/lower limit, obstacle, other group) with its unit;
- `communication.png`: publications and deliveries per second by category (linear bars,
  each annotated with its value).
Fault windows (report["faults"]["windows"], {kind, start_s, end_s}) are shaded in time plots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from fleet.files import save_figure
from fleet.geometry import ellipse_angle, lookahead_points
from fleet.scenario import Scenario
from fleet.wire.messages import Truth

if TYPE_CHECKING:
    from matplotlib.axes import Axes

# matplotlib is imported inside the drawing functions: the runner imports this module for
# `Trajectory`, and a run without figures should not pay for (or need) matplotlib.

FloatArray = NDArray[np.float64]

_DPI = 100
# family -> (panel title in words, with the paper's symbol; y-axis label with unit)
_FAMILY_LABEL = {
    "formation": ("formation band: the tighter of the upper limit d <= a + ε (h_fmu) and "
                  "the lower limit d >= a - ε (h_fml)", "h = min(h_fmu, h_fml) [m²]"),
    "obstacle": ("static obstacles: clearance of the nearest obstacle (h_obs = |p - c|² - r² "
                 "for a circle)", "h_obs [m²]"),
    "group": ("other groups: margin to the nearest other group's ellipse (h_avf)",
              "h_avf [no unit]"),
    "boundary": ("field boundary: distance to the nearest edge of the field",
                 "margin [m]"),
}
# robots labelled by name in the trajectory panels (more would hide the field)
_LABELLED_ROBOTS = 16


@dataclass
class Trajectory:
    """Wheel-centre poses over time, one row per received Truth (scenario order).

    `add` is the runner's truth hook; `arrays()` returns t (T,) [s] and poses (T, N, 3)
    [x m, y m, phi rad]."""

    t: list[float] = field(default_factory=list)
    poses: list[FloatArray] = field(default_factory=list)

    def add(self, msg: Truth) -> None:
        if self.t and msg.stamp <= self.t[-1]:
            return
        self.t.append(float(msg.stamp))
        self.poses.append(np.asarray(msg.poses, dtype=float))

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        if not self.t:
            return np.zeros(0), np.zeros((0, 0, 3))
        return np.asarray(self.t), np.stack(self.poses)


def _colours(n: int) -> list[tuple[float, float, float, float]]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def group_ellipses(sc: Scenario, points: FloatArray) -> list[tuple[FloatArray, float, float,
                                                                   float]]:
    """Each group's true ellipse (centre (2,) [m], a [m], b [m], theta [rad]) from look-ahead
    points (N, 2) in scenario order: centroid, theta = angle(p_leader - c) - theta_form."""
    index = {rid: i for i, rid in enumerate(sc.robot_ids())}
    out = []
    for g in sc.groups:
        idx = [index[r.id] for r in g.robots]
        c = points[idx].mean(axis=0)
        lead_id = g.leader or g.robots[0].id
        lead = points[index[lead_id]]
        form = float(sc.robot_by_id(lead_id).theta_form or 0.0)
        theta = ellipse_angle(lead, c, form)
        out.append((c, float(g.ellipse.a or 0.0), float(g.ellipse.b or 0.0), theta))
    return out


def _label_robots(ax: Axes, robots: Any, points: FloatArray, index: dict[str, int],
                  colour: Any) -> None:
    """Each robot's id next to its look-ahead point (points: (N, 2) [m]), pushed away from
    its group's centroid so that the labels of a formation do not overlap its edges."""
    idx = [index[r.id] for r in robots]
    centre = points[idx].mean(axis=0)
    for r in robots:
        p = points[index[r.id]]
        away = p - centre
        norm = float(np.hypot(*away))
        dx, dy = (away / norm * 9.0) if norm > 1e-9 else (6.0, 6.0)
        ax.annotate(r.id, (float(p[0]), float(p[1])), textcoords="offset points",
                    xytext=(dx, dy), ha="center", va="center", fontsize=7, color=colour,
                    fontweight="bold")


def _shade_faults(ax: Axes, windows: list[dict[str, Any]]) -> None:
    seen: set[str] = set()
    for w in windows:
        kind = str(w.get("kind", "fault"))
        start = w.get("start_s")
        end = w.get("end_s")
        if start is None:
            continue
        ax.axvspan(float(start), float(end if end is not None else start), color="orange",
                   alpha=0.2, label=None if kind in seen else f"fault: {kind}")
        seen.add(kind)


def _fault_windows(report: dict[str, Any] | None) -> list[dict[str, Any]]:
    faults = (report or {}).get("faults") or {}
    windows = faults.get("windows") if isinstance(faults, dict) else None
    return [w for w in windows or [] if isinstance(w, dict)]


def plot_trajectories(sc: Scenario, t: FloatArray, poses: FloatArray, path: Path,
                      n_snapshots: int = 4) -> Path:
    """Snapshot panels of the run (see the module docstring); t (T,), poses (T, N, 3)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Ellipse, Rectangle

    fig = Figure(figsize=(11, 8.5) if n_snapshots > 2 else (11, 4.5))
    ncols = 2
    nrows = math.ceil(n_snapshots / ncols)
    cols = _colours(len(sc.groups))
    pts = lookahead_points(poses, sc.robot.lookahead_m)  # (T, N, 2)
    index = {rid: i for i, rid in enumerate(sc.robot_ids())}
    times = np.linspace(t[0], t[-1], n_snapshots) if t.size else np.zeros(0)
    handles: list[Any] = []
    labels: list[str] = []
    fx, fy = sc.field.x, sc.field.y
    for k, ts in enumerate(times):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        j = int(np.searchsorted(t, ts - 1e-9))
        j = min(j, len(t) - 1)
        ax.add_patch(Rectangle((fx[0], fy[0]), fx[1] - fx[0], fy[1] - fy[0], fill=False,
                               lw=1.0, ec="0.3", label="field"))
        for o_i, o in enumerate(sc.obstacles):
            patch = (
                Circle(o.centre, float(o.radius or 0.0))
                if o.shape == "circle"
                else Ellipse(o.centre, 2 * float(o.a or 0), 2 * float(o.b or 0),
                             angle=math.degrees(o.theta))
            )
            patch.set(fc="0.75", ec="0.35", label="obstacle" if o_i == 0 else None)
            ax.add_patch(patch)
        ells = group_ellipses(sc, pts[j]) if len(sc.groups) > 1 else []
        for gi, g in enumerate(sc.groups):
            c = cols[gi]
            idx = [index[r.id] for r in g.robots]
            for i in idx:
                ax.plot(pts[: j + 1, i, 0], pts[: j + 1, i, 1], "-", color=c, lw=0.8, alpha=0.6)
            for a_id, b_id in g.edge_list():
                ia, ib = index[a_id], index[b_id]
                ax.plot([pts[j, ia, 0], pts[j, ib, 0]], [pts[j, ia, 1], pts[j, ib, 1]], "-",
                        color=c, lw=1.6)
                ga = sc.robot_by_id(a_id).goal
                gb = sc.robot_by_id(b_id).goal
                if ga is not None and gb is not None:
                    ax.plot([ga[0], gb[0]], [ga[1], gb[1]], ":", color=c, lw=1.0)
            ax.plot(pts[j, idx, 0], pts[j, idx, 1], "o", color=c, ms=4,
                    label=g.id if len(sc.groups) <= 8 else None)
            if len(index) <= _LABELLED_ROBOTS:
                _label_robots(ax, g.robots, pts[j], index, c)
            goals = [r.goal for r in g.robots if r.goal is not None]
            if goals:
                ga_arr = np.asarray(goals)
                ax.plot(ga_arr[:, 0], ga_arr[:, 1], "x", color=c, ms=5,
                        label="goal" if gi == 0 else None)
            if ells:
                ce, ea, eb, th = ells[gi]
                ax.add_patch(Ellipse((float(ce[0]), float(ce[1])), 2 * ea, 2 * eb,
                                     angle=math.degrees(th), fill=False, ls="--", ec=c, lw=1.0,
                                     label="group ellipse" if gi == 0 else None))
        ax.set_xlim(fx[0] - 0.1, fx[1] + 0.1)
        ax.set_ylim(fy[0] - 0.1, fy[1] + 0.1)
        ax.set_aspect("equal")
        ax.set_title(f"t = {t[j]:.1f} s", fontsize=10)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.tick_params(labelsize=8)
        if k == 0:
            handles, labels = ax.get_legend_handles_labels()
    if times.size:
        # groups first, then the shared symbols
        gids = {g.id for g in sc.groups}
        order = sorted(range(len(labels)), key=lambda i: (labels[i] not in gids, i))
        handles, labels = [handles[i] for i in order], [labels[i] for i in order]
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8,
                   frameon=False)
    fig.suptitle(f"{sc.name}: look-ahead point tracks and formations (solid, each robot "
                 "named), goal formations (x, dotted); ground truth", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, path, dpi=_DPI, bbox_inches="tight")
    return path


def plot_distances(sc: Scenario, series: dict[str, Any], path: Path,
                   windows: list[dict[str, Any]] | None = None, max_lines: int = 12) -> Path:
    """Edge distances with desired values and +/- epsilon bands (errors when many edges)."""
    from matplotlib.figure import Figure

    t = series["t"]
    d = series["edge_distance"]  # (T, E)
    names = series["edge_names"]
    desired, eps, group_of = [], [], []
    for g in sc.groups:
        for dist in g.distances or []:
            desired.append(float(dist))
            eps.append(float(g.epsilon))
            group_of.append(g.id)
    a = np.asarray(desired)
    e = np.asarray(eps)
    fig = Figure(figsize=(9, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    _shade_faults(ax, windows or [])
    if len(names) <= max_lines:
        cols = _colours(max(len(names), 1))
        for k, name in enumerate(names):
            ax.plot(t, d[:, k], color=cols[k], lw=1.2, label=f"{group_of[k]}: {name}")
        for val, tol in sorted(set(zip(a.tolist(), e.tolist(), strict=True))):
            ax.axhline(val, color="k", ls="--", lw=0.8)
            ax.axhspan(val - tol, val + tol, color="green", alpha=0.12)
        ax.plot([], [], "k--", lw=0.8, label="desired a_ij")
        ax.fill_between([], [], [], color="green", alpha=0.12, label="a_ij ± ε")
        ax.set_ylabel("distance d_ij [m]")
        title = "Inter-robot distances of the formation edges (ground truth)"
    else:
        err = d - a[None, :]
        cols = _colours(len(sc.groups))
        gidx = {g.id: i for i, g in enumerate(sc.groups)}
        for k in range(len(names)):
            ax.plot(t, err[:, k], color=cols[gidx[group_of[k]]], lw=0.6, alpha=0.7)
        tol = float(e.max()) if e.size else 0.0
        ax.axhspan(-tol, tol, color="green", alpha=0.12, label=f"± ε = {tol:g} m")
        ax.axhline(0.0, color="k", ls="--", lw=0.8, label="desired (error 0)")
        for g in sc.groups[:8]:
            ax.plot([], [], color=cols[gidx[g.id]], label=g.id)
        ax.set_ylabel("d_ij - a_ij [m]")
        title = f"Distance errors of all {len(names)} formation edges (ground truth)"
    ax.set_xlabel("time [s]")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    save_figure(fig, path, dpi=_DPI, bbox_inches="tight")
    return path


def plot_h(sc: Scenario, series: dict[str, Any], path: Path,
           windows: list[dict[str, Any]] | None = None) -> Path:
    """Ground-truth h per family, one line per robot (its smallest h of that family)."""
    from matplotlib.figure import Figure

    t = series["t"]
    fams = [f for f, v in series["robot_h"].items()
            if v.size and np.isfinite(v).any()
            and (f != "boundary" or sc.field.boundary_cbf)]
    fig = Figure(figsize=(9, 2.4 * max(len(fams), 1) + 0.6))
    cols = _colours(len(sc.groups))
    index = {rid: i for i, rid in enumerate(sc.robot_ids())}
    for k, fam in enumerate(fams):
        ax = fig.add_subplot(len(fams), 1, k + 1)
        _shade_faults(ax, windows or [])
        h = series["robot_h"][fam]  # (T, N)
        per_robot = len(index) <= 8  # few robots: one colour and label each
        rcols = _colours(len(index))
        for gi, g in enumerate(sc.groups):
            for r_i, r in enumerate(g.robots):
                i = index[r.id]
                if per_robot:
                    ax.plot(t, h[:, i], color=rcols[i], lw=1.0, label=f"{r.id} ({g.id})",
                            ls=("-", "--", "-.", ":")[r_i % 4])
                else:
                    ax.plot(t, h[:, i], color=cols[gi], lw=0.8, alpha=0.8,
                            label=g.id if r_i == 0 and len(sc.groups) <= 8 else None)
        ax.axhline(0.0, color="black", ls=":", lw=1.5, label="0: unsafe below")
        finite = h[np.isfinite(h)]
        if finite.size:
            lo, hi = float(min(finite.min(), 0.0)), float(finite.max())
            pad = 0.05 * (hi - lo or 1.0)
            ax.set_ylim(lo - pad, hi + pad)
        title, unit = _FAMILY_LABEL[fam]
        ax.set_title(title, fontsize=8.5)
        ax.set_ylabel(unit, fontsize=8)
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        if k == len(fams) - 1:
            ax.set_xlabel("time [s]")
    fig.suptitle(f"{sc.name}: safety margins per robot on ground truth (each line: the "
                 "robot's smallest margin of that kind; below 0 is unsafe)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=_DPI, bbox_inches="tight")
    return path


def plot_communication(report: dict[str, Any], path: Path) -> Path:
    """Publications and deliveries per simulated second by category: linear bars, each
    annotated with its value, so that a category of a few messages per run (control,
    shutdown) is read from its number even where its bar is too short to see."""
    from matplotlib.figure import Figure

    comm = report.get("communication", {})
    per_s = comm.get("per_second", {})
    cats = [c for c in sorted(per_s) if c != "metrics"]
    pub = np.array([per_s[c].get("messages_per_s", 0.0) for c in cats], dtype=float)
    dlv = np.array([per_s[c].get("delivered_per_s", 0.0) for c in cats], dtype=float)
    fig = Figure(figsize=(9, 0.45 * max(len(cats), 1) + 1.8))
    ax = fig.add_subplot(1, 1, 1)
    y = np.arange(len(cats))
    ax.barh(y - 0.2, pub, height=0.38, label="published / s", color="tab:blue")
    ax.barh(y + 0.2, dlv, height=0.38, label="delivered / s", color="tab:orange")
    top = max(pub.max(initial=0.0), dlv.max(initial=0.0)) or 1.0
    counts = comm.get("by_category", {})
    for yi, (p, dv) in enumerate(zip(pub, dlv, strict=True)):
        n = counts.get(cats[yi], {})
        for val, dy, total in ((p, -0.2, n.get("messages")),
                               (dv, 0.2, n.get("delivered_messages"))):
            ax.text(val + 0.01 * top, yi + dy, _rate_text(val, total), va="center",
                    fontsize=7)
    ax.set_yticks(y)
    ax.set_yticklabels(cats, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0.0, top * 1.15)
    ax.set_xlabel("messages per second of simulated time (deliveries to the recorder are "
                  "not counted)", fontsize=8)
    ig = comm.get("inter_group") or {}
    title = f"{report.get('scenario', '')}: communication by category " \
            f"({report.get('inter_group', '?')} scheme)"
    if ig.get("per_control_step") or ig.get("expected_per_control_step"):
        title += (f"\ninter-group deliveries per control step: {ig['per_control_step']:.2f}"
                  f" (design predicts {ig.get('expected_per_control_step', float('nan')):.2f})")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path, dpi=_DPI, bbox_inches="tight")
    return path


def _rate_text(v: float, total: int | None) -> str:
    """A bar's annotation [messages/s]: whole numbers from 10 on, 2 significant digits
    below, with the run's count of messages when under one a second (control: 2 in a run)."""
    if v >= 10:
        return f"{v:.0f}/s"
    text = f"{v:.2g}/s" if v > 0 else "0/s"
    return f"{text} ({total} in the run)" if v < 1 and total is not None else text


def write_figures(out: Path, sc: Scenario, series: dict[str, Any], traj_t: FloatArray,
                  traj_poses: FloatArray, report: dict[str, Any]) -> list[Path]:
    """Every figure of a run into `out`; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    windows = _fault_windows(report)
    paths = []
    if traj_t.size:
        paths.append(plot_trajectories(sc, traj_t, traj_poses, out / "trajectories.png"))
    if series["t"].size and len(series["edge_names"]):
        paths.append(plot_distances(sc, series, out / "distances.png", windows))
    if series["t"].size:
        paths.append(plot_h(sc, series, out / "h.png", windows))
    paths.append(plot_communication(report, out / "communication.png"))
    return paths
