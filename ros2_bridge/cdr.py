"""CDR (XCDR1, the encoding ROS 2 puts on the wire) of the few messages the bridge speaks:
geometry_msgs/Twist and TwistStamped out, geometry_msgs/PoseStamped and nav_msgs/Odometry in.

Written out with `struct` rather than through a general serialiser: these are the bridge's
whole vocabulary, one command per robot and control tick, and every byte is checked in
tests/unit/test_ros2_cdr.py against `rosbags` (an independent encoder).

Layout: a 4-byte encapsulation header (00 01 00 00 little-endian, 00 00 00 00 big-endian),
then the fields, each aligned to its own size counted from the end of the header (padding
bytes are zero); a string is a uint32 length that counts its terminating NUL, its bytes and
the NUL. So Twist is the header and six float64 (52 bytes); TwistStamped is the header,
std_msgs/Header (int32 sec, uint32 nanosec, frame_id), padding to 8, then the Twist.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from fleet.errors import TransportError
from fleet.scenario.ros2 import ODOMETRY, POSE_STAMPED, TWIST, TWIST_STAMPED

CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"
_HDR = 4  # encapsulation header [bytes]; alignment counts from its end


class CdrError(TransportError):
    """A payload that is not the CDR of the expected message (truncated, wrong header)."""


def _pad(n: int, align: int) -> int:
    """Zero bytes that bring body offset n to a multiple of align."""
    return (-n) % align


def _header_bytes(sec: int, nanosec: int, frame_id: str) -> bytes:
    """std_msgs/Header at body offset 0 (little-endian), without trailing padding."""
    fid = frame_id.encode() + b"\x00"
    return struct.pack("<iII", sec, nanosec, len(fid)) + fid


def encode_twist(v: float, omega: float) -> bytes:
    """geometry_msgs/Twist with linear.x = v [m/s] and angular.z = omega [rad/s] (body
    frame; the other four components 0): 52 bytes."""
    return CDR_LE + struct.pack("<6d", v, 0.0, 0.0, 0.0, 0.0, omega)


def encode_twist_stamped(v: float, omega: float, stamp_ns: int, frame_id: str) -> bytes:
    """geometry_msgs/TwistStamped: header (stamp = stamp_ns [ns since the epoch], frame_id)
    and the Twist of `encode_twist`."""
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    head = _header_bytes(sec, nanosec, frame_id)
    return (CDR_LE + head + b"\x00" * _pad(len(head), 8)
            + struct.pack("<6d", v, 0.0, 0.0, 0.0, 0.0, omega))


def encode_command(cmd_type: str, v: float, omega: float, stamp_ns: int,
                   frame_id: str) -> bytes:
    """The command message of type `cmd_type` (TWIST or TWIST_STAMPED)."""
    if cmd_type == TWIST:
        return encode_twist(v, omega)
    if cmd_type == TWIST_STAMPED:
        return encode_twist_stamped(v, omega, stamp_ns, frame_id)
    raise CdrError(f"cmd_type {cmd_type!r}: not one of {TWIST!r}, {TWIST_STAMPED!r}")


@dataclass(frozen=True)
class RosPose:
    """A decoded pose: x, y [m] and heading phi [rad] (yaw of the quaternion, counter-
    clockwise from +x) in the message's frame, its header stamp [ns since the epoch] and
    frame_id."""

    x: float
    y: float
    phi: float
    stamp_ns: int
    frame_id: str


class _Reader:
    """Sequential reads from a CDR body with alignment (offsets from the header's end)."""

    def __init__(self, data: bytes, what: str) -> None:
        if len(data) < _HDR:
            raise CdrError(f"{what}: {len(data)} bytes, shorter than the CDR header")
        head = bytes(data[:_HDR])
        if head[:2] == CDR_LE[:2]:
            self.end = "<"
        elif head[:2] == CDR_BE[:2]:
            self.end = ">"
        else:
            raise CdrError(f"{what}: encapsulation {head.hex()} is not plain CDR "
                           "(00 01 little-endian or 00 00 big-endian)")
        self.body = memoryview(data)[_HDR:]
        self.off = 0
        self.what = what

    def take(self, fmt: str, align: int) -> tuple[Any, ...]:
        self.off += _pad(self.off, align)
        size = struct.calcsize(self.end + fmt)
        if self.off + size > len(self.body):
            raise CdrError(f"{self.what}: truncated at byte {self.off + _HDR} "
                           f"({len(self.body) + _HDR} bytes)")
        out = struct.unpack_from(self.end + fmt, self.body, self.off)
        self.off += size
        return out

    def string(self) -> str:
        n = int(self.take("I", 4)[0])
        if n < 1 or self.off + n > len(self.body):
            raise CdrError(f"{self.what}: string length {n} at byte {self.off + _HDR} does "
                           "not fit the message")
        raw = bytes(self.body[self.off:self.off + n - 1])
        self.off += n
        return raw.decode("utf-8", errors="replace")

    def header(self) -> tuple[int, str]:
        sec, nanosec = self.take("iI", 4)
        return int(sec) * 1_000_000_000 + int(nanosec), self.string()

    def pose(self) -> tuple[float, float, float]:
        """geometry_msgs/Pose -> (x, y, yaw)."""
        vals = self.take("7d", 8)
        x, y, _z, qx, qy, qz, qw = (float(v) for v in vals)
        if not all(math.isfinite(v) for v in (x, y, qx, qy, qz, qw)):
            raise CdrError(f"{self.what}: non-finite pose")
        return x, y, yaw_of(qx, qy, qz, qw)


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading [rad] in [-pi, pi] of the quaternion (x, y, z, w): the rotation about +z of
    its ZYX Euler angles. Written with w^2 + x^2 - y^2 - z^2 rather than 1 - 2 (y^2 + z^2)
    so that a quaternion that is not of unit norm (mocap drivers send some) gives the same
    heading as its normalised self."""
    return math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)


def decode_pose(pose_type: str, data: bytes) -> RosPose:
    """A PoseStamped or an Odometry (its pose.pose; the child frame is skipped) from CDR."""
    if pose_type not in (POSE_STAMPED, ODOMETRY):
        raise CdrError(f"pose_type {pose_type!r}: not one of {POSE_STAMPED!r}, {ODOMETRY!r}")
    r = _Reader(data, pose_type)
    stamp, frame = r.header()
    if pose_type == ODOMETRY:
        r.string()  # child_frame_id
    x, y, phi = r.pose()
    return RosPose(x, y, phi, stamp, frame)
