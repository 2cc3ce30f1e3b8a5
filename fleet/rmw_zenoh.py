"""The wire layout of rmw_zenoh (the Zenoh RMW of ROS 2, ros2/rmw_zenoh), for
`ros2.transport = "rmw_zenoh"`: the data key expressions, the attachment every sample
carries, and the liveliness tokens of ROS graph entities. Pure string and byte work.

Layout, as rmw_zenoh's docs/design.md and source define it (rolling, with Zenoh 1.x):

- Data key (rmw_zenoh_cpp/src/detail/liveliness_utils.cpp, TopicInfo):
  `<domain_id>/<topic name without leading/trailing slash>/<DDS type name>/<type hash>`,
  e.g. `0/tb3_1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16...`. The DDS type
  name of `pkg/msg/Name` is `pkg::msg::dds_::Name_`; the hash is the type description's
  RIHS01 (REP 2011), which rosbags computes too (tests/unit/test_rmw_zenoh.py checks).
- Attachment (rmw_zenoh_cpp/src/detail/attachment_helpers.cpp, AttachmentData::
  serialize_to_zbytes): zenoh-ext serialisation of int64 sequence_number, int64
  source_timestamp [ns, system clock], std::array<uint8_t, 16> source_gid: 8 + 8 bytes
  little-endian, then the array as a sequence (LEB128 length 0x10, 16 bytes): 33 bytes.
- Liveliness token (liveliness_utils.cpp, Entity::Entity):
  `@ros2_lv/<domain>/<zid>/<nid>/<id>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/<node name>`
  and for a publisher (MP) or subscription (MS) `/<topic>/<DDS type>/<type hash>/<qos>`;
  every '/' inside a name is mangled to '%' (the root namespace "/" is "%"); qos is
  `qos_to_keyexpr`'s string, each field empty when it is rmw_qos_profile_default's (so a
  default reliable, volatile, keep-last-10 endpoint has `::,:,:,:,,`).
- GID of an entity (the source_gid of what it publishes): XXH3-128 of its liveliness key,
  low 64 bits then high 64 bits, each in the machine's (little-endian) byte order.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
DEFAULT_QOS = "::,:,:,:,,"  # qos_to_keyexpr(rmw_qos_profile_default)
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE

# RIHS01 type hashes of the messages the fleet speaks (ROS 2 Humble..Rolling: the type
# descriptions are the same), as rosbags' Typestore.hash_rihs01 computes them
TYPE_HASH = {
    "geometry_msgs/msg/Twist":
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped":
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "geometry_msgs/msg/PoseStamped":
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "nav_msgs/msg/Odometry":
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "tf2_msgs/msg/TFMessage":
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "visualization_msgs/msg/MarkerArray":
        "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
}


class AttachmentError(ValueError):
    """Bytes that are not an rmw_zenoh attachment."""


def dds_type(ros_type: str) -> str:
    """`geometry_msgs/msg/Twist` -> `geometry_msgs::msg::dds_::Twist_`."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(ros_type: str) -> str:
    """The RIHS01 hash of `ros_type` (one of TYPE_HASH's); KeyError otherwise."""
    return TYPE_HASH[ros_type]


def topic_key(domain: int, topic: str, ros_type: str) -> str:
    """The data key expression of absolute ROS topic `topic` of type `ros_type`."""
    return f"{domain}/{topic.strip('/')}/{dds_type(ros_type)}/{type_hash(ros_type)}"


def mangle(name: str) -> str:
    """A name as one key chunk: every '/' becomes '%'."""
    return name.replace("/", "%")


@dataclass(frozen=True)
class Node:
    """A ROS node of a session: domain id, the session's Zenoh id (hex), the node's entity
    id, its namespace ("/" root, else "/tb3_1"), name and enclave."""

    domain: int
    zid: str
    nid: int
    namespace: str
    name: str
    enclave: str = "/"

    def _head(self, eid: int, kind: str) -> str:
        return "/".join((ADMIN_SPACE, str(self.domain), self.zid, str(self.nid), str(eid),
                         kind, mangle(self.enclave), mangle(self.namespace), mangle(self.name)))

    def token(self) -> str:
        """The node's own liveliness token (NN; its entity id is its node id)."""
        return self._head(self.nid, NODE)

    def endpoint_token(self, eid: int, kind: str, topic: str, ros_type: str,
                       qos: str = DEFAULT_QOS) -> str:
        """The token of publisher (MP) or subscription (MS) `eid` of this node on `topic`."""
        return "/".join((self._head(eid, kind), mangle(topic), dds_type(ros_type),
                         type_hash(ros_type), qos))


def gid_of(token: str) -> bytes:
    """The 16-byte GID of the entity with liveliness key `token`."""
    import xxhash  # only the rmw_zenoh transport needs it

    h = xxhash.xxh3_128_intdigest(token.encode())
    return struct.pack("<QQ", h & 0xFFFF_FFFF_FFFF_FFFF, h >> 64)


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of sample `seq` published at `stamp_ns` by entity `gid`."""
    if len(gid) != GID_SIZE:
        raise AttachmentError(f"gid of {len(gid)} bytes, not {GID_SIZE}")
    return struct.pack("<qqB", seq, stamp_ns, GID_SIZE) + gid


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], source gid) of an attachment."""
    if len(data) != ATTACHMENT_SIZE or data[16] != GID_SIZE:
        raise AttachmentError(f"{len(data)} bytes ({data[:20].hex()}...): not an rmw_zenoh "
                              f"attachment ({ATTACHMENT_SIZE} bytes: int64 seq, int64 "
                              "timestamp, 0x10 and a 16-byte gid)")
    seq, stamp = struct.unpack_from("<qq", data)
    return int(seq), int(stamp), bytes(data[17:])
