"""Formation planning in SE(2) (issue 20): pure maths, numpy in, result objects out.

world: StaticMap (obstacles, field), Footprint (points + clearance), formation_problem,
reference_point(s); collide: exact footprint clearance; se2: plan_formation -> Plan (OMPL
RRTConnect, deterministic); track: carrot (the pose a group tracks along a path).
"""

from planner.collide import DistanceGrid, footprint_points, states_valid
from planner.se2 import Plan, PlannerSettings, densify, path_length, path_valid, plan_formation
from planner.track import Carrot, carrot
from planner.world import (
    Footprint,
    StaticMap,
    fit_rotation,
    formation_pose,
    formation_problem,
    reference_point,
    reference_points,
)

__all__ = ["Carrot", "DistanceGrid", "Footprint", "Plan", "PlannerSettings", "StaticMap",
           "carrot", "densify", "fit_rotation", "footprint_points", "formation_pose",
           "formation_problem", "path_length", "path_valid", "plan_formation",
           "reference_point", "reference_points", "states_valid"]
