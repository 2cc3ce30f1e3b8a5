"""A run's recording as a rosbag2 (MCAP storage, `ros2` profile: CDR messages, ros2msg
schemas) that `ros2 bag`, rosbags' rosbag2 Reader and Foxglove open as a ROS bag:
`formation-fleet ros2-bag RUN/run.mcap --out DIR`.

From every ground-truth message (Truth, in simulated time; duplicates skipped):

    /tf                       tf2_msgs/msg/TFMessage: world -> <robot id> at each pose
    /formation_fleet/markers  visualization_msgs/msg/MarkerArray (edges, ellipses,
                              obstacles), at 1 Hz of simulated time
    <each robot's command topic>  its cmd_type (Twist or TwistStamped), the command the
                              plant (or ros2_bridge: what it sent, clipped) applied

Log times are the messages' simulated stamps [ns from the run's start], as in the live
view. run.mcap itself keeps the fleet's JSON profile (recorder/ writes it); this is the
ROS view of the same run, serialised by rosbags (tf and markers by ros2_bridge.viz).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from fleet.errors import OutputError, RecordingError
from fleet.scenario import Scenario
from fleet.scenario.ros2 import MARKERS, MARKERS_TOPIC, TF, TF_TOPIC, TWIST_STAMPED, robot_ros2
from fleet.wire.keys import Category
from fleet.wire.messages import Truth


@dataclass(frozen=True)
class Ros2BagConfig:
    """recording: a run.mcap; out_dir: the rosbag2 folder to create (must not exist)."""

    recording: str
    out_dir: str


def _truths(path: str) -> tuple[Scenario, list[Truth]]:
    from recorder.mcap_io import MODEL_BY_SCHEMA, read_recording

    rec = read_recording(path)
    sc = rec.scenario()
    if sc is None:
        raise RecordingError(f"{path}: no scenario metadata in the recording")
    topics = [t for t, c in rec.channels.items()
              if c.category == Category.TRUTH and c.schema in MODEL_BY_SCHEMA]
    out: list[Truth] = []
    for raw in rec.iter_raw(topics) if topics else ():
        msg = MODEL_BY_SCHEMA[rec.channels[raw.topic].schema].model_validate_json(raw.data)
        if isinstance(msg, Truth) and (not out or msg.stamp > out[-1].stamp):
            out.append(msg)
    return sc, out


def export(cfg: Ros2BagConfig) -> dict[str, int]:
    """Write the bag; messages written per topic."""
    from ros2_bridge.viz import Viz

    sc, truths = _truths(cfg.recording)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    ids = sc.robot_ids()
    viz = Viz(sc, ids, sc.rates.camera_hz)
    cmds = {rid: robot_ros2(sc, rid) for rid in ids}
    T = ts.types
    counts: dict[str, int] = {}
    out = Path(cfg.out_dir)
    if out.exists():
        raise OutputError(f"--out {out}: exists (a rosbag2 folder is written new)")
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c_tf = w.add_connection(TF_TOPIC, TF, typestore=ts)
        c_mk = w.add_connection(MARKERS_TOPIC, MARKERS, typestore=ts)
        c_cmd = {rid: w.add_connection(cmds[rid].ros_topics()[0], cmds[rid].cmd_type,
                                       typestore=ts) for rid in ids}
        next_marker = 0.0
        for tr in truths:
            t_ns = max(0, round(tr.stamp * 1e9))
            poses = [(p[0], p[1], p[2]) for p in tr.poses]
            w.write(c_tf, t_ns, viz.tf_cdr(poses, t_ns))
            counts[TF_TOPIC] = counts.get(TF_TOPIC, 0) + 1
            if tr.stamp >= next_marker:
                w.write(c_mk, t_ns, viz.markers_cdr(poses, t_ns))
                counts[MARKERS_TOPIC] = counts.get(MARKERS_TOPIC, 0) + 1
                next_marker = tr.stamp + 1.0
            for rid, (v, om) in zip(tr.robots, tr.commands, strict=True):
                rr = cmds[rid]
                vec = T["geometry_msgs/msg/Vector3"]
                tw = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0),
                                                  angular=vec(x=0.0, y=0.0, z=om))
                msg = tw
                if rr.cmd_type == TWIST_STAMPED:
                    msg = T[TWIST_STAMPED](header=viz.header(t_ns, rr.cmd_frame_id), twist=tw)
                w.write(c_cmd[rid], t_ns, bytes(ts.serialize_cdr(msg, rr.cmd_type)))
                topic = rr.ros_topics()[0]
                counts[topic] = counts.get(topic, 0) + 1
    return counts


def main(cfg: Ros2BagConfig) -> int:
    """Export and say what was written; 0 (FleetError on a bad recording or folder)."""
    t0 = time.monotonic()
    counts = export(cfg)
    total = sum(counts.values())
    print(f"rosbag2 (mcap, ros2 profile) {cfg.out_dir}: {total} messages on {len(counts)} "
          f"topics in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0
