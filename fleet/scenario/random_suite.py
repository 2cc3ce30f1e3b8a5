"""Seeded random scenarios that are solvable by construction (`orchestrator.py suite --random K`).

Each scenario is built around one free *channel* per group: a polyline from the group's
start centroid through one random waypoint to its goal centroid, swept by a disc of radius
`half_width` = the formation's circumradius (largest look-ahead offset from the centroid)
+ `body_margin_m` per robot. A formation whose centroid follows the polyline fits inside
the channel at every rotation, so it can also turn anywhere on the way (from its start
rotation to its goal rotation). Obstacles (posts and ellipse walls) are drawn around the
channels and kept only when they leave every channel free; every group's start and goal
discs (its centroid with radius half_width) are kept clear of every other group's channel.
Hence the groups can reach their goals one after the other, in any order, each along its
own channel while the others stand at their starts or goals: the scenario is solvable in
principle, whatever the controller makes of it.

Pure and seeded: `random_scenario(rng, name)` uses only the given numpy Generator;
`random_suite(k, seed)` gives scenario i the Generator of SeedSequence([seed, i]), so the
first scenarios of a larger K are the same files. Output is TOML-shaped data (valid for
`fleet.scenario.scenario_from_data`) plus the channels, world frame, metres, radians.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet.errors import ScenarioError
from fleet.scenario.generate import formation, to_toml
from fleet.scenario.load import scenario_from_data

FloatArray = NDArray[np.float64]

_LOOKAHEAD = 0.06  # the default robot.lookahead_m [m]: wheel centres sit l behind
_SPEED = 0.1  # the default controller.speed_limit [m/s]: durations are planned with it
# (position std [m], heading std [rad]) of the camera; 0 included (a perfect camera)
NOISE_LEVELS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0), (0.001, 0.0025), (0.002, 0.005), (0.005, 0.01), (0.01, 0.02))
_TRIES = 2000  # layouts drawn per scenario before giving up (each is cheap)


@dataclass(frozen=True)
class RandomSpec:
    """What the generator may draw. field_x, field_y: ranges of the field's width and
    height [m] (centred on 0) for one group, each further group adding grow_m [m] to
    both; groups: (min, max) groups per scenario; sizes: (min, max)
    robots per group; max_robots: robots per scenario at most (keeps runs short);
    obstacles: (min, max) obstacles tried; body_margin_m: clearance per robot [m] added to
    the formation's circumradius for the channel's half width; margin_m: the field's
    margin_m [m]; min_trip_m: shortest start-to-goal distance [m]."""

    field_x: tuple[float, float] = (6.0, 8.0)
    field_y: tuple[float, float] = (4.5, 6.0)
    grow_m: float = 1.2
    groups: tuple[int, int] = (1, 3)
    sizes: tuple[int, int] = (2, 8)
    max_robots: int = 10
    obstacles: tuple[int, int] = (6, 16)
    body_margin_m: float = 0.17
    margin_m: float = 0.1
    min_trip_m: float = 2.5


@dataclass(frozen=True)
class Channel:
    """A group's guaranteed free channel: the polyline `points` (k, 2) [m] from its start
    centroid to its goal centroid, swept by a disc of radius half_width [m]."""

    group: str
    points: FloatArray
    half_width: float

    def length(self) -> float:
        """Polyline length [m]."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


def point_polyline_distance(p: FloatArray, line: FloatArray) -> FloatArray:
    """Distance [m] of points p (m, 2) to the polyline line (k, 2), k >= 2: (m,)."""
    p = np.atleast_2d(p)
    best = np.full(len(p), np.inf)
    for a, b in itertools.pairwise(line):
        ab = b - a
        s = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + s[:, None] * ab), axis=1))
    return best


def ellipse_boundary(centre: FloatArray, a: float, b: float, theta: float,
                     n: int = 720) -> FloatArray:
    """n points (n, 2) [m] on the ellipse's boundary, evenly spaced in the parameter."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c, s = math.cos(theta), math.sin(theta)
    x, y = a * np.cos(t), b * np.sin(t)
    return np.column_stack([centre[0] + c * x - s * y, centre[1] + s * x + c * y])


def inside_obstacle(p: FloatArray, ob: dict[str, Any]) -> NDArray[np.bool_]:
    """Whether points p (m, 2) [m] lie strictly inside the obstacle (TOML-shaped table)."""
    p = np.atleast_2d(p)
    d = p - np.asarray(ob["centre"], dtype=float)
    if ob["shape"] == "circle":
        return np.asarray(np.hypot(d[:, 0], d[:, 1]) < ob["radius"])
    c, s = math.cos(ob["theta"]), math.sin(ob["theta"])
    u = (c * d[:, 0] + s * d[:, 1]) / ob["a"]
    v = (-s * d[:, 0] + c * d[:, 1]) / ob["b"]
    return np.asarray(u * u + v * v < 1.0)


def obstacle_clearance(ob: dict[str, Any], line: FloatArray) -> float:
    """Distance [m] from the obstacle (TOML-shaped table) to the polyline (k, 2), never an
    overestimate: an ellipse's distance is that of its sampled boundary less the largest
    gap between samples, and -1 when the polyline's first point lies inside it."""
    centre = np.asarray(ob["centre"], dtype=float)
    if ob["shape"] == "circle":
        return float(point_polyline_distance(centre, line)[0]) - float(ob["radius"])
    if inside_obstacle(line[:1], ob)[0]:
        return -1.0
    pts = ellipse_boundary(centre, ob["a"], ob["b"], ob["theta"])
    gap = float(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1).max())
    return float(point_polyline_distance(pts, line).min()) - gap


def _rot(a: float) -> FloatArray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def _draw_sizes(rng: np.random.Generator, spec: RandomSpec) -> list[int]:
    """Robots per group: a number of groups, then sizes within spec.sizes and max_robots."""
    n_groups = int(rng.integers(spec.groups[0], spec.groups[1] + 1))
    n_groups = max(1, min(n_groups, spec.max_robots // spec.sizes[0]))
    sizes: list[int] = []
    for _ in range(n_groups):
        room = spec.max_robots - sum(sizes) - spec.sizes[0] * (n_groups - len(sizes) - 1)
        sizes.append(int(rng.integers(spec.sizes[0], min(spec.sizes[1], room) + 1)))
    return sizes


def _draw_groups(rng: np.random.Generator, spec: RandomSpec, half: FloatArray,
                 sizes: list[int]) -> list[dict[str, Any]] | None:
    """Start/goal centroids and rotations, waypoint: one dict per group, or None when this
    draw cannot keep every start and goal disc off the other channels."""
    groups: list[dict[str, Any]] = []
    hws = [float(np.linalg.norm(np.array(formation(n)[0]), axis=1).max()) + spec.body_margin_m
           for n in sizes]
    ring = half - max(hws) - spec.margin_m - 0.05  # semi-axes [m] of the ring of ends
    if (ring <= 0).any():
        return None
    # starts and goals on a ring round the field's centre (random angles, random pairing):
    # channels then cross inside the ring, and the ends keep off the other channels
    angles = rng.uniform(-math.pi, math.pi, size=2 * len(sizes))
    ends = ring * np.column_stack([np.cos(angles), np.sin(angles)])
    for k, n in enumerate(sizes):
        offsets = np.array(formation(n)[0])
        hw = hws[k]
        start, goal = ends[2 * k], ends[2 * k + 1]
        if np.linalg.norm(goal - start) < spec.min_trip_m:
            return None
        # one waypoint off the straight line, clamped into the field: a bent channel
        mid = 0.5 * (start + goal) + rng.uniform(-0.8, 0.8) * np.array(
            [-(goal - start)[1], (goal - start)[0]]) / np.linalg.norm(goal - start)
        mid = np.clip(mid, -ring, ring)
        groups.append({"k": k, "n": n, "offsets": offsets, "hw": hw,
                       "line": np.vstack([start, mid, goal]),
                       "rot0": float(rng.uniform(-math.pi, math.pi)),
                       "goal_rot_deg": float(rng.uniform(-180.0, 180.0))})
    for g in groups:
        for h in groups:
            if g is h:
                continue
            ends = g["line"][[0, -1]]
            if (point_polyline_distance(ends, h["line"]) < g["hw"] + h["hw"] + 0.05).any():
                return None
    return groups


def _draw_obstacle(rng: np.random.Generator, half: FloatArray,
                   groups: list[dict[str, Any]]) -> dict[str, Any]:
    """A post (70 %) or an ellipse wall, half of them drawn next to a random channel."""
    if rng.random() < 0.7:
        ob: dict[str, Any] = {"shape": "circle", "radius": round(float(rng.uniform(0.15, 0.35)), 3)}
        size = ob["radius"]
    else:
        a = float(rng.uniform(0.4, 1.2))
        ob = {"shape": "ellipse", "a": round(a, 3),
              "b": round(float(rng.uniform(0.08, min(0.25, a))), 3),
              "theta": round(float(rng.uniform(0.0, math.pi)), 4)}
        size = ob["b"]
    if rng.random() < 0.5:
        g = groups[int(rng.integers(len(groups)))]
        line = g["line"]
        s = int(rng.integers(len(line) - 1))
        a_, b_ = line[s], line[s + 1]
        t = float(rng.random())
        normal = np.array([-(b_ - a_)[1], (b_ - a_)[0]]) / max(np.linalg.norm(b_ - a_), 1e-9)
        side = 1.0 if rng.random() < 0.5 else -1.0
        c = a_ + t * (b_ - a_) + side * normal * (g["hw"] + size + float(rng.uniform(0.02, 0.5)))
    else:
        c = rng.uniform(-half, half)
    ob["centre"] = [round(float(c[0]), 4), round(float(c[1]), 4)]
    return ob


def _robot_table(g: dict[str, Any]) -> tuple[list[dict[str, Any]], list[list[str]]]:
    k = g["k"]
    pts = g["offsets"] @ _rot(g["rot0"]).T + g["line"][0]
    d = g["line"][1] - g["line"][0]
    phi = math.atan2(d[1], d[0])  # every robot faces its channel's first leg
    robots = [{"id": f"g{k}r{i}",
               "start": [round(float(x - _LOOKAHEAD * math.cos(phi)), 6),
                         round(float(y - _LOOKAHEAD * math.sin(phi)), 6), round(phi, 6)]}
              for i, (x, y) in enumerate(pts)]
    edges = [[f"g{k}r{i}", f"g{k}r{j}"] for i, j in formation(g["n"])[1]]
    return robots, edges


def _data(name: str, spec: RandomSpec, half: FloatArray, groups: list[dict[str, Any]],
          obstacles: list[dict[str, Any]], noise: tuple[float, float]) -> dict[str, Any]:
    tables = []
    for g in groups:
        robots, edges = _robot_table(g)
        # the start centroid is the first channel point (rounding moves it < 1e-6 m)
        tables.append({"id": f"g{g['k']}", "edges": edges, "epsilon": 0.05,
                       "ellipse": {"margin": 0.15},
                       "goal": {"centre": [round(float(v), 6) for v in g["line"][-1]],
                                "rotation_deg": round(g["goal_rot_deg"], 3)},
                       "robots": robots})
    longest = max(Channel("", g["line"], g["hw"]).length() for g in groups)
    # every trip twice at the speed limit, a minute to turn, and the other groups' trips
    # once each (they may have to go one after the other)
    others = sum(Channel("", g["line"], g["hw"]).length() for g in groups) - longest
    duration = math.ceil((2.0 * longest + others) / _SPEED + 60.0)
    return {
        "name": name,
        "description": f"random: {len(groups)} group(s) of "
        + ", ".join(str(g["n"]) for g in groups) + f" robots, {len(obstacles)} obstacle(s)",
        "seed": 1, "duration_s": float(duration), "goal_tolerance_m": 0.05,
        "field": {"x": [-float(half[0]), float(half[0])], "y": [-float(half[1]), float(half[1])],
                  "boundary_cbf": True, "margin_m": spec.margin_m},
        "noise": {"position_std_m": noise[0], "heading_std_rad": noise[1]},
        "obstacles": obstacles,
        "groups": tables,
    }


def random_scenario(rng: np.random.Generator, name: str, spec: RandomSpec | None = None
                    ) -> tuple[dict[str, Any], list[Channel]]:
    """One random scenario: TOML-shaped data (validated by scenario_from_data) and its
    channels, one per group in group order. Raises ScenarioError when no valid layout is
    found in _TRIES draws (a spec too tight for its field)."""
    spec = spec or RandomSpec()
    sizes = _draw_sizes(rng, spec)  # drawn once: redrawing on failure would favour few groups
    # the field grows with the groups (each more needs room for its ends off the others)
    grow = spec.grow_m * (len(sizes) - 1)
    half = np.round(0.5 * np.array([rng.uniform(*spec.field_x) + grow,
                                    rng.uniform(*spec.field_y) + grow]), 2)
    for _ in range(_TRIES):
        groups = _draw_groups(rng, spec, half, sizes)
        if groups is None:
            continue
        obstacles: list[dict[str, Any]] = []
        for _ in range(int(rng.integers(spec.obstacles[0], spec.obstacles[1] + 1))):
            ob = _draw_obstacle(rng, half, groups)
            if all(obstacle_clearance(ob, g["line"]) >= g["hw"] for g in groups):
                obstacles.append(ob)
        noise = NOISE_LEVELS[int(rng.integers(len(NOISE_LEVELS)))]
        data = _data(name, spec, half, groups, obstacles, noise)
        try:
            scenario_from_data(data)
        except ScenarioError:
            continue  # e.g. an obstacle over a start body or ellipses overlapping: redraw
        return data, [Channel(f"g{g['k']}", g["line"], g["hw"]) for g in groups]
    raise ScenarioError(f"random scenario {name}: no valid layout in {_TRIES} draws")


def random_suite(k: int, seed: int, spec: RandomSpec | None = None
                 ) -> list[tuple[dict[str, Any], list[Channel]]]:
    """K random scenarios named random_<seed>_<i>; scenario i from SeedSequence([seed, i])."""
    if k < 1:
        raise ScenarioError(f"--random = {k}: must be >= 1")
    if seed < 0:
        raise ScenarioError(f"--seed = {seed}: must be >= 0")
    return [random_scenario(np.random.default_rng(np.random.SeedSequence([seed, i])),
                            f"random_{seed}_{i:03d}", spec) for i in range(k)]


def header(data: dict[str, Any], channels: list[Channel], seed: int, index: int) -> str:
    """The file's leading comment: what it tests and how to make it again."""
    lines = [
        f"Random scenario {index} of seed {seed} (fleet.scenario.random_suite): "
        f"{data['description']}, camera noise {data['noise']['position_std_m']} m / "
        f"{data['noise']['heading_std_rad']} rad.",
        "Solvable by construction: each group has a free channel (polyline start -> "
        "waypoint -> goal centroid, half width = circumradius + 0.17 m body margin) that "
        "no obstacle enters and no other group's start or goal touches.",
    ]
    for c in channels:
        pts = " -> ".join(f"({p[0]:.2f}, {p[1]:.2f})" for p in c.points)
        lines.append(f"channel {c.group}: {pts}, half width {c.half_width:.3f} m")
    lines.append(f"Made by: orchestrator.py suite --random K --seed {seed} (K > {index}).")
    return "".join(f"# {line}\n" for line in lines)


def write_random_suite(k: int, seed: int, folder: str | Path,
                       spec: RandomSpec | None = None) -> list[Path]:
    """Write the K scenarios as folder/random_<seed>_<i>.toml; returns the paths."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (data, channels) in enumerate(random_suite(k, seed, spec)):
        p = out / f"{data['name']}.toml"
        p.write_text(header(data, channels, seed, i) + to_toml(data), encoding="utf-8")
        paths.append(p)
    return paths
