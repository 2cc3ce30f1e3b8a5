"""The fleet as ROS tools see it: `/tf` (tf2_msgs/TFMessage: world -> <robot id>, one
transform per robot from its measured pose) and `/formation_fleet/markers`
(visualization_msgs/MarkerArray: every group's formation edges, its ellipse as the
leader's eq. (7) places it, and the obstacles), in frame `world`, published through the
robots' transport (zenoh-bridge-ros2dds keys or rmw_zenoh keys with attachments and
tokens), so RViz2 or Foxglove on the ROS side show them. Low rate (tf 10 Hz, markers
1 Hz) and serialised with rosbags: off the command path."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from fleet.geometry import ellipse_angle, lookahead_points
from fleet.rmw_zenoh import PUBLISHER, Node, encode_attachment, gid_of
from fleet.scenario import Scenario
from fleet.scenario.ros2 import MARKERS, MARKERS_TOPIC, TF, TF_TOPIC, viz_keys
from ros2_bridge.rmw import NODE_NAME

TF_HZ = 10.0
MARKERS_HZ = 1.0
ELLIPSE_POINTS = 48


class Viz:
    """tf and markers of one bridge (used by ros2_bridge.process.Bridge)."""

    def __init__(self, scenario: Scenario, ids: list[str], camera_hz: float) -> None:
        self.sc = scenario
        self.ids = ids
        self.ts = get_typestore(Stores.ROS2_HUMBLE)  # both types equal in Jazzy
        self.tf_key, self.markers_key = viz_keys(scenario)
        self.tf_every = max(1, round(camera_hz / TF_HZ))
        self.markers_every = max(1, round(camera_hz / MARKERS_HZ))
        self.pubs: dict[str, Any] = {}
        self.gids: dict[str, bytes] = {}
        self.seq = {TF: 1, MARKERS: 1}
        self.sent = {TF: 0, MARKERS: 0}
        self.tokens: list[Any] = []

    def open(self, session: Any, first_eid: int) -> None:
        """Declare the two publishers (rmw_zenoh: and their tokens, entity ids from
        `first_eid`, on the bridge's node)."""
        self.pubs = {TF: session.declare_publisher(self.tf_key),
                     MARKERS: session.declare_publisher(self.markers_key)}
        r = self.sc.ros2
        if r.transport != "rmw_zenoh":
            return
        node = Node(r.domain_id, str(session.info.zid()), 0, "/", NODE_NAME)
        for k, (what, topic) in enumerate(((TF, TF_TOPIC), (MARKERS, MARKERS_TOPIC))):
            tok = node.endpoint_token(first_eid + k, PUBLISHER, topic, what)
            self.gids[what] = gid_of(tok)
            self.tokens.append(session.liveliness().declare_token(tok))

    def _put(self, what: str, payload: bytes) -> None:
        pub = self.pubs.get(what)
        if pub is None:
            return
        gid = self.gids.get(what)
        if gid is None:
            pub.put(payload)
        else:
            pub.put(payload, attachment=encode_attachment(self.seq[what], time.time_ns(), gid))
            self.seq[what] += 1
        self.sent[what] += 1

    def frame(self, frame: int, poses: list[tuple[float, float, float]]) -> None:
        """At camera frame `frame` with the measured poses (scenario order, world)."""
        now = time.time_ns()
        if frame % self.tf_every == 0:
            self._put(TF, self.tf_cdr(poses, now))
        if frame % self.markers_every == 0:
            self._put(MARKERS, self.markers_cdr(poses, now))

    def header(self, stamp_ns: int, frame_id: str = "world") -> Any:
        T = self.ts.types
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                   nanosec=stamp_ns % 10**9),
            frame_id=frame_id)

    def tf_cdr(self, poses: list[tuple[float, float, float]], stamp_ns: int) -> bytes:
        """TFMessage: world -> <robot id> for every robot (x, y [m], yaw [rad])."""
        T = self.ts.types
        tfs = [T["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns), child_frame_id=rid,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(p / 2),
                                                           w=math.cos(p / 2))))
               for rid, (x, y, p) in zip(self.ids, poses, strict=True)]
        return bytes(self.ts.serialize_cdr(T[TF](transforms=tfs), TF))

    def _marker(self, stamp_ns: int, ns: str, mid: int, kind: int,
                points: list[tuple[float, float]], rgba: tuple[float, float, float, float],
                scale: tuple[float, float, float],
                centre: tuple[float, float] = (0.0, 0.0)) -> Any:
        T = self.ts.types
        pt = T["geometry_msgs/msg/Point"]
        return T["visualization_msgs/msg/Marker"](
            header=self.header(stamp_ns), ns=ns, id=mid, type=kind, action=0,
            pose=T["geometry_msgs/msg/Pose"](
                position=pt(x=centre[0], y=centre[1], z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            scale=T["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
            color=T["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=2, nanosec=0),
            frame_locked=False, points=[pt(x=a, y=b, z=0.0) for a, b in points], colors=[],
            texture_resource="", texture=T["sensor_msgs/msg/CompressedImage"](
                header=self.header(0, ""), format="", data=np.zeros(0, dtype=np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](
                filename="", data=np.zeros(0, dtype=np.uint8)),
            mesh_use_embedded_materials=False)

    def markers_cdr(self, poses: list[tuple[float, float, float]], stamp_ns: int) -> bytes:
        """MarkerArray: per group its edges (LINE_LIST) and ellipse (LINE_STRIP), then the
        obstacles (CYLINDER, flattened)."""
        pts = lookahead_points(np.array(poses), self.sc.robot.lookahead_m)
        at = {rid: (float(pts[i][0]), float(pts[i][1])) for i, rid in enumerate(self.ids)}
        out = []
        for k, g in enumerate(self.sc.groups):
            edges = [p for a, b in g.edge_list() for p in (at[a], at[b])]
            out.append(self._marker(stamp_ns, "formation", k, 5, edges, (0.1, 0.5, 1.0, 1.0),
                                    (0.01, 0.0, 0.0)))
            out.append(self._marker(stamp_ns, "ellipse", k, 4, self._ellipse(g, at),
                                    (1.0, 0.5, 0.0, 1.0), (0.01, 0.0, 0.0)))
        for j, o in enumerate(self.sc.obstacles):
            a = o.radius if o.radius is not None else (o.a or 0.0)
            b = o.radius if o.radius is not None else (o.b or 0.0)
            out.append(self._marker(stamp_ns, "obstacles", j, 3, [], (0.6, 0.6, 0.6, 0.8),
                                    (2 * a, 2 * b, 0.05), (o.centre[0], o.centre[1])))
        return bytes(self.ts.serialize_cdr(self.ts.types[MARKERS](markers=out), MARKERS))

    def _ellipse(self, g: Any, at: dict[str, tuple[float, float]]) -> list[tuple[float, float]]:
        """The group's ellipse (a, b of the scenario, centre the look-ahead centroid, angle
        of eq. (7) from its leader) as a closed polyline [m]; [] without a leader."""
        el = g.ellipse
        lead = next((r for r in g.robots if r.id == g.leader), None)
        if lead is None or el.a is None or el.b is None or lead.theta_form is None:
            return []
        c = np.mean([at[r.id] for r in g.robots], axis=0)
        # theta_form is the leader's angle in the ellipse's frame: eq. (7)'s angle is the
        # ellipse's orientation itself (theta0 at the start)
        th = ellipse_angle(np.array(at[lead.id]), c, lead.theta_form)
        ct, st = math.cos(th), math.sin(th)
        out = []
        for i in range(ELLIPSE_POINTS + 1):
            t = 2 * math.pi * i / ELLIPSE_POINTS
            ex, ey = el.a * math.cos(t), el.b * math.sin(t)
            out.append((float(c[0]) + ct * ex - st * ey, float(c[1]) + st * ex + ct * ey))
        return out
