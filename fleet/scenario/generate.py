"""Generated scenario family: c groups of n robots laid on a grid, pairs of groups swapping
places (or every group moving to the opposite corner of the grid) so that their paths cross
(see docs/SCENARIO.md, "Generated scenarios").

`generate_grid_scenario` returns TOML-shaped data (plain dicts/lists, valid for
`fleet.scenario.scenario_from_data`); `write_scenario_toml` writes such data as a TOML file.
All positions are world-frame metres; headings radians.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np

# Formation geometry [m]: columns dx apart, two rows dy apart.
_DX = 0.5
_DY = 0.4
_MARGIN = 0.15  # ellipse margin around every robot [m]
_GAP = 1.5  # clear space between neighbouring groups' ellipses [m]: room to pass
# The scenario default robot.lookahead_m [m]: starts are wheel centres, l behind the point.
_LOOKAHEAD = 0.06
# How goals are assigned: "pairs" = neighbours in a row swap places; "corners" = every group
# goes to the cell mirrored through the grid centre (all paths cross in the middle).
Swap = Literal["pairs", "corners"]


def formation(n: int) -> tuple[list[tuple[float, float]], list[tuple[int, int]]]:
    """Look-ahead offsets from the centroid [m] and rigid edges (index pairs) of an n-robot
    formation. n = 1: a point; n = 2: a segment; n = 3, 4: triangle / rectangle, complete
    graph; n >= 5: a two-row triangulated ladder (Henneberg: 2n - 3 edges, minimally rigid).
    Robot k sits in column k // 2, top row when k is even."""
    if n < 1:
        raise ValueError("n must be >= 1")
    if n == 1:
        return [(0.0, 0.0)], []
    if n == 3:
        pts = [(0.0, 0.4), (-0.3, 0.0), (0.3, 0.0)]
    else:
        pts = [((k // 2) * _DX, _DY if k % 2 == 0 else 0.0) for k in range(n)]
    arr = np.array(pts)
    arr -= arr.mean(axis=0)
    offsets = [(float(x), float(y)) for x, y in arr]
    if n <= 4:
        return offsets, [(i, j) for i in range(n) for j in range(i + 1, n)]
    edges: list[tuple[int, int]] = []
    cols = (n + 1) // 2
    for c in range(cols):
        top, bot = 2 * c, 2 * c + 1
        if bot < n:
            edges.append((top, bot))
        if c + 1 < cols:
            nt, nb = 2 * c + 2, 2 * c + 3
            edges.append((top, nt))
            if nb < n:
                edges.append((bot, nb))
                edges.append((top, nb))
            else:  # last half column: a triangle on the previous column
                edges.append((bot, nt))
    return offsets, edges


def generate_grid_scenario(
    c_groups: int,
    n_per_group: int,
    *,
    seed: int = 0,
    name: str | None = None,
    duration_s: float | None = None,
    group_avoidance: str = "moving",
    jitter_m: float = 0.05,
    swap: Swap = "pairs",
) -> dict[str, Any]:
    """TOML-shaped data for c groups of n robots on a grid of cells (as square as possible).

    swap = "pairs": groups in the same row are paired (columns 0-1, 2-3, ...) and swap places,
    so each pair crosses head on. swap = "corners": the group in cell (r, c) goes to cell
    (rows-1-r, cols-1-c), so on a full grid every path passes the grid centre (on 2 x 2 the
    two diagonals cross). A group without a partner (or mirrored onto itself) turns by 180
    degrees in place. Goal centres get
    a seeded jitter of up to `jitter_m` [m] so that no crossing is exactly symmetric. Every
    robot starts with heading 0, its wheel centre l = 0.06 m behind its look-ahead point.
    """
    if c_groups < 1 or n_per_group < 1:
        raise ValueError("c_groups and n_per_group must be >= 1")
    if swap not in ("pairs", "corners"):
        raise ValueError(f"swap = {swap!r}: must be 'pairs' or 'corners'")
    rng = np.random.default_rng(seed)
    offsets, edges = formation(n_per_group)
    ext = np.abs(np.array(offsets)).max(axis=0) + _MARGIN
    # The margin ellipse is at most sqrt(2) times the margin box; the cell holds it plus a gap.
    pitch = 2.0 * math.sqrt(2.0) * float(ext.max()) + _GAP
    cols = math.ceil(math.sqrt(c_groups))
    if cols % 2 == 1 and c_groups > 1:
        cols += 1  # even columns so that every group in a full row has a partner
    rows = math.ceil(c_groups / cols)
    width, height = cols * pitch, rows * pitch

    def cell_centre(k: int) -> tuple[float, float]:
        r, c = divmod(k, cols)
        return (-width / 2 + (c + 0.5) * pitch, height / 2 - (r + 0.5) * pitch)

    groups: list[dict[str, Any]] = []
    for k in range(c_groups):
        partner = _partner(k, c_groups, rows, cols, swap)
        goal = cell_centre(partner) if partner is not None else cell_centre(k)
        jx, jy = (float(v) for v in rng.uniform(-jitter_m, jitter_m, size=2))
        groups.append(_group(k, cell_centre(k), (goal[0] + jx, goal[1] + jy),
                             0.0 if partner is not None else 180.0, offsets, edges))
    # The longest trip is one pitch at <= 0.1 m/s; allow for detours.
    duration = duration_s if duration_s is not None else max(60.0, 4.0 * pitch / 0.1)
    return {
        "name": name or f"grid_{c_groups}x{n_per_group}",
        "description": f"{c_groups} groups of {n_per_group} robots on a {rows}x{cols} grid, "
        + ("pairs swapping places" if swap == "pairs" else "groups swapping corners"),
        "seed": seed,
        "duration_s": duration,
        "goal_tolerance_m": 0.05,
        "field": {
            "x": [-width / 2, width / 2],
            "y": [-height / 2, height / 2],
            "boundary_cbf": True,
            "margin_m": 0.0,
        },
        "controller": {"group_avoidance": group_avoidance},
        "groups": groups,
    }


def _partner(k: int, c_groups: int, rows: int, cols: int, swap: Swap) -> int | None:
    """The cell index group k drives to, None when it has no partner (it turns in place)."""
    r, c = divmod(k, cols)
    if swap == "corners":
        mirror = (rows - 1 - r) * cols + (cols - 1 - c)
        return mirror if mirror != k and mirror < c_groups else None
    partner = k + 1 if c % 2 == 0 else k - 1
    return partner if partner < c_groups and partner // cols == r else None


def _group(k: int, centre: tuple[float, float], goal: tuple[float, float], rotation: float,
           offsets: list[tuple[float, float]], edges: list[tuple[int, int]]) -> dict[str, Any]:
    """Group `g<k>`'s table: robots `g<k>r<i>` at the look-ahead offsets (n, 2) [m] around
    `centre` [m] (heading 0, wheel centres l = 0.06 m behind), the formation edges, and the
    goal: centre [m], rotation [deg]."""
    cx, cy = centre
    robots = [
        {"id": f"g{k}r{i}", "start": [round(cx + ox - _LOOKAHEAD, 9), round(cy + oy, 9), 0.0]}
        for i, (ox, oy) in enumerate(offsets)
    ]
    return {
        "id": f"g{k}",
        "edges": [[f"g{k}r{i}", f"g{k}r{j}"] for i, j in edges],
        "epsilon": 0.05,
        "ellipse": {"margin": _MARGIN},
        "goal": {"centre": [round(goal[0], 6), round(goal[1], 6)], "rotation_deg": rotation},
        "robots": robots,
    }


# ------------------------------------------------------------------------------ TOML writer


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON string escapes are valid TOML basic strings
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _emit(prefix: str, table: dict[str, Any], out: list[str]) -> None:
    # Scalars (and inline arrays/tables of scalars) first, then sub-tables: TOML requires it.
    nested = []
    for k, v in table.items():
        if _is_table_array(v) or (isinstance(v, dict) and not prefix):
            nested.append((k, v))
        elif v is not None:
            out.append(f"{k} = {_value(v)}")
    for k, v in nested:
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.extend(["", f"[{path}]"])
            _emit(path, v, out)
        else:
            for item in v:
                out.extend(["", f"[[{path}]]"])
                _emit(path, item, out)


def to_toml(data: dict[str, Any]) -> str:
    """TOML text of scenario-shaped data (tables, arrays of tables, inline values)."""
    out: list[str] = []
    _emit("", data, out)
    return "\n".join(out).lstrip("\n") + "\n"


def write_scenario_toml(data: dict[str, Any], path: str | Path) -> Path:
    """Write scenario-shaped data as a TOML file; returns the path."""
    p = Path(path)
    p.write_text(to_toml(data), encoding="utf-8")
    return p
