"""Per-robot frame transforms and speeds from ground truth, as Foxglove JSON (pure; used by
the live view, orchestration.live).

- ``/tf`` (``foxglove.FrameTransforms``, JSON): one transform per robot, parent "world"
  (the scenario's world frame, z up) to child ``<robot>/base_footprint`` (the wheel centre,
  x forward): translation (x, y, 0) [m], rotation phi [rad] about +z.
- ``/plot/<robot>/speed`` (``fleet.plot.Speed``): the command applied over the last step,
  v [m/s] and omega [rad/s], and whether the robot was braked, at simulated time t [s].
"""

from __future__ import annotations

import json
import math
from functools import cache
from typing import Any

from fleet.wire.messages import Truth
from recorder.foxglove import FRAME

TF_TOPIC = "/tf"
TF_SCHEMA_NAME = "foxglove.FrameTransforms"
SPEED_SCHEMA_NAME = "fleet.plot.Speed"

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0,
                                                   "maximum": 999_999_999}},
         "required": ["sec", "nsec"]}


def _numbers(*names: str) -> dict[str, Any]:
    return {"type": "object", "properties": {n: {"type": "number"} for n in names},
            "required": list(names)}


# The fields of Foxglove's FrameTransforms message (docs.foxglove.dev, message schemas),
# written out as a JSON schema for the JSON encoding.
TF_SCHEMA: dict[str, Any] = {
    "title": TF_SCHEMA_NAME,
    "type": "object",
    "properties": {"transforms": {"type": "array", "items": {
        "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"},
                       "translation": _numbers("x", "y", "z"),
                       "rotation": _numbers("x", "y", "z", "w")},
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation",
                     "rotation"]}}},
    "required": ["transforms"],
}

SPEED_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": SPEED_SCHEMA_NAME,
    "description": "A robot's applied command from ground truth: t simulated time [s], v "
    "[m/s], omega [rad/s], braked (commands timed out).",
    "type": "object",
    "properties": {"t": {"type": "number"}, "robot": {"type": "string"},
                   "v": {"type": "number"}, "omega": {"type": "number"},
                   "braked": {"type": "boolean"}},
    "required": ["t", "robot", "v", "omega", "braked"],
    "additionalProperties": False,
}


@cache
def tf_schema_bytes() -> bytes:
    return json.dumps(TF_SCHEMA).encode()


@cache
def speed_schema_bytes() -> bytes:
    return json.dumps(SPEED_SCHEMA).encode()


def speed_topic(robot: str) -> str:
    return f"/plot/{robot}/speed"


def robot_frame(robot: str) -> str:
    """The frame id of robot `robot`'s wheel centre."""
    return f"{robot}/base_footprint"


def frame_transforms(truth: Truth, stamp_ns: int) -> dict[str, Any]:
    """foxglove.FrameTransforms: world -> every robot's base_footprint at `stamp_ns`."""
    ns = max(0, int(stamp_ns))
    ts = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
    return {"transforms": [
        {"timestamp": ts, "parent_frame_id": FRAME, "child_frame_id": robot_frame(rid),
         "translation": {"x": x, "y": y, "z": 0.0},
         "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(phi / 2), "w": math.cos(phi / 2)}}
        for rid, (x, y, phi) in zip(truth.robots, truth.poses, strict=False)]}


def speed_plots(truth: Truth) -> list[tuple[str, dict[str, Any]]]:
    """(robot, fleet.plot.Speed) for every robot of `truth`."""
    braked = set(truth.braked)
    return [(rid, {"t": truth.stamp, "robot": rid, "v": v, "omega": w,
                   "braked": rid in braked})
            for rid, (v, w) in zip(truth.robots, truth.commands, strict=False)]
