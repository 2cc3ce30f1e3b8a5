"""Odometry to world: the per-robot offset that puts a robot's odometry frame on the
scenario's world frame (pure maths, poses are (x m, y m, phi rad) tuples).

A TurtleBot3's odometry starts at (0, 0, 0) wherever the robot stands when its base comes
up. With `odom_align = "start"` the bridge takes the first odometry pose it receives as
the robot standing on its scenario start pose (the robots are placed there and stand still
until the run starts: the bridge sends them zero), so

    T_world_odom = T_world_start * inverse(T_odom_first)

and every later odometry pose p becomes T_world_odom * p. Odometry drifts: the safety
figures then inherit that drift (docs/ROS2.md).
"""

from __future__ import annotations

import math

Pose2 = tuple[float, float, float]


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def compose(a: Pose2, b: Pose2) -> Pose2:
    """a * b: pose b (given in frame a) expressed in a's parent frame."""
    ax, ay, ap = a
    bx, by, bp = b
    c, s = math.cos(ap), math.sin(ap)
    return ax + c * bx - s * by, ay + s * bx + c * by, _wrap(ap + bp)


def inverse(a: Pose2) -> Pose2:
    """The pose whose composition with a is the identity."""
    ax, ay, ap = a
    c, s = math.cos(ap), math.sin(ap)
    return -c * ax - s * ay, s * ax - c * ay, _wrap(-ap)


def odom_offset(start: Pose2, first_odom: Pose2) -> Pose2:
    """T_world_odom from the robot's world start pose and its first odometry pose."""
    return compose(start, inverse(first_odom))
