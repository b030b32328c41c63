"""rmw_zenoh's wire conventions, so ROS 2 nodes on ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` see us.

From rmw_zenoh's design document (``docs/design.md`` of ros2/rmw_zenoh, sections "Topic and
Service name mapping to Zenoh key expressions", "Graph Cache" and "Publishers"):

- data key: ``<domain_id>/<fully_qualified_name>/<type_name>/<type_hash>``, e.g.
  ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``; the type name is the DDS one
  (``pkg::msg::dds_::Type_``), the hash REP 2011's RIHS01;
- liveliness token of a node ``@ros2_lv/<domain>/<session_id>/<node_id>/<node_id>/NN/<enclave>/
  <namespace>/<node>``, of a publisher / subscription ``@ros2_lv/<domain>/<session_id>/<node_id>/
  <entity_id>/MP|MS/<enclave>/<namespace>/<node>/<mangled topic>/<type_name>/<type_hash>/<qos>``,
  where a mangled name has each ``/`` replaced by ``%`` and an empty enclave or namespace is ``%``;
- payload: CDR; attachment: int64 sequence number, int64 source timestamp (ns since the epoch),
  both little-endian, then one length byte (16) and the 16-byte publisher GID.

A TRANSIENT_LOCAL topic (``/tf_static``) is served to late joiners from the publisher's cache by
zenoh's advanced publisher; our subscription to it is an advanced subscriber that asks for that
history (design document, "Quality of Service", DURABILITY).

Humble has no type hashes: rmw_zenoh's Humble build writes :data:`HUMBLE_TYPE_HASH` in their place.
Our publishers write the hash of the configured distribution (``jazzy``: computed by rosbags,
tested against the published values; ``humble``: the placeholder), and our subscriptions match any
hash (``*``), so Humble and Jazzy publishers of the same type both reach us.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

HUMBLE_TYPE_HASH = "TypeHashNotSupported"
LIVELINESS_PREFIX = "@ros2_lv"
#: Default QoS (reliable, volatile, keep last 10) in rmw_zenoh's compact form: every field left at
#: its default except the history depth (``<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>``).
DEFAULT_QOS = "::,10:,:,:,,"
#: TRANSIENT_LOCAL (durability 1), keep last 1: what tf2's static broadcaster offers on ``/tf_static``.
LATCHED_QOS = ":1:,1:,:,:,,"


def dds_type_name(msgtype: str) -> str:
    """``geometry_msgs/msg/PoseStamped`` -> ``geometry_msgs::msg::dds_::PoseStamped_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def fully_qualified(topic: str, namespace: str = "") -> str:
    """``/ns/topic`` of a relative or absolute topic name (no trailing slash)."""
    if topic.startswith("/"):
        return topic.rstrip("/")
    return f"/{namespace.strip('/')}/{topic}".replace("//", "/").rstrip("/")


def mangle(name: str) -> str:
    """``/camera/color`` -> ``%camera%color``; empty -> ``%``."""
    return name.replace("/", "%") or "%"


def topic_key(domain_id: int, topic: str, msgtype: str, type_hash: str) -> str:
    """The zenoh key of a ROS 2 topic (``topic`` fully qualified, leading ``/``)."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(msgtype)}/{type_hash}"


@dataclass(frozen=True)
class NodeName:
    """Where a node sits in the ROS graph: domain, zenoh session id, node id, namespace, name."""

    domain_id: int
    session_id: str
    node_id: int
    namespace: str
    name: str
    enclave: str = ""

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (f"{LIVELINESS_PREFIX}/{self.domain_id}/{self.session_id}/{self.node_id}/{entity_id}/{kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace.rstrip('/'))}/{self.name}")

    def node_token(self) -> str:
        return self._prefix(self.node_id, "NN")

    def entity_token(self, entity_id: int, kind: str, topic: str, msgtype: str, type_hash: str,
                     qos: str = DEFAULT_QOS) -> str:
        """``kind``: ``MP`` publisher, ``MS`` subscription, ``SS`` service server, ``SC`` client."""
        return f"{self._prefix(entity_id, kind)}/{mangle(topic)}/{dds_type_name(msgtype)}/{type_hash}/{qos}"


@dataclass
class Attachment:
    """The attachment of every rmw_zenoh sample: sequence number, source time, publisher GID."""

    sequence: int
    source_ns: int = field(default_factory=time.time_ns)
    gid: bytes = b"\0" * 16

    def encode(self) -> bytes:
        if len(self.gid) != 16:
            raise ValueError(f"a GID is 16 bytes, not {len(self.gid)}")
        return struct.pack("<qqB", self.sequence, self.source_ns, 16) + self.gid

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) < 17:
            raise ValueError(f"an rmw_zenoh attachment is 33 bytes, got {len(data)}")
        sequence, source_ns, n = struct.unpack_from("<qqB", data)
        if n != 16 or len(data) != 17 + n:
            raise ValueError(f"attachment GID length {n} with {len(data)} bytes")
        return cls(sequence, source_ns, bytes(data[17:]))
