"""The channel registry: every key of the system, its message models, QoS and limits, in one place.

Keys follow ``aft/<robot>/<service>/rpc/<method>`` (queryable + get) and
``aft/<robot>/<service>/stream/<topic>`` (pub/sub). Liveliness tokens live under the hermetic
``@aft/<robot>/alive/<service>/<instance>``; a process warms its shared-memory pool through a
helper session of its own on ``@aft/<robot>/shm-warm/<instance>`` (``shared.bus.Bus.warm_shared_memory``).
``aft-handover channels`` prints this table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from shared.messages import DEFAULT_MAX_ITEMS, WireModel
from shared.wire.bridge import (
    BridgeEvent,
    BridgeStatusReply,
    BridgeStatusRequest,
    ExecuteReply,
    ExecuteRequest,
    HandoverReply,
    HandoverRequest,
    HandPoint,
    MotionHeartbeat,
)
from shared.wire.common import Echo, Frame, HealthReply, HealthRequest
from shared.wire.perception import SegmentReply, SegmentRequest
from shared.wire.planner import (
    PlanGraspReply,
    PlanGraspRequest,
    PlanHandoverReply,
    PlanHandoverRequest,
    PlanTrajectoryReply,
    PlanTrajectoryRequest,
)
from shared.wire.reasoner import (
    LocaliseReply,
    LocaliseRequest,
    MatchReply,
    MatchRequest,
    TaskReply,
    TaskRequest,
)
from shared.wire.transfer import RetrieveReply, RetrieveRequest, TransferReply, TransferRequest

#: The five services of the pipeline, in pipeline order (wire names).
SERVICES: tuple[str, ...] = ("perception", "llm-reasoner", "transfer", "grasp-planner", "robot-bridge")

MiB = 1 << 20


#: The request, reply and stream message models a channel is generic over.
Req = TypeVar("Req", bound=WireModel)
Rep = TypeVar("Rep", bound=WireModel)
Msg = TypeVar("Msg", bound=WireModel)


@dataclass(frozen=True)
class RpcChannel(Generic[Req, Rep]):
    """A request/reply method of one service: ``request`` models go out, ``reply`` models come back."""

    service: str
    method: str
    request: type[Req]
    reply: type[Rep]
    doc: str
    timeout_s: float = 10.0
    max_request_bytes: int = 16 * MiB
    max_reply_bytes: int = 64 * MiB
    max_concurrency: int = 8
    max_pending: int = 64
    #: Array elements + map entries a request or reply may hold in all (numpy arrays count as one).
    max_items: int = DEFAULT_MAX_ITEMS
    #: zenoh priority of the query (a ``zenoh.Priority`` name; zenoh sends the reply at the query's):
    #: a higher one overtakes the fragments of a large message of a lower one on the same link.
    priority: str = "DATA"

    def key(self, robot: str) -> str:
        return f"aft/{robot}/{self.service}/rpc/{self.method}"


@dataclass(frozen=True)
class StreamChannel(Generic[Msg]):
    """A pub/sub topic of ``model`` messages. ``latest_only`` streams (camera frames) drop under congestion and keep the
    newest sample on the receiver; the others block so every sample arrives."""

    service: str
    topic: str
    model: type[Msg]
    doc: str
    latest_only: bool = False
    max_bytes: int = 16 * MiB
    queue_size: int = 64
    #: Array elements + map entries a message may hold in all (numpy arrays count as one).
    max_items: int = DEFAULT_MAX_ITEMS

    def key(self, robot: str) -> str:
        return f"aft/{robot}/{self.service}/stream/{self.topic}"


def liveliness_key(robot: str, service: str = "*", instance: str = "*") -> str:
    return f"@aft/{robot}/alive/{service}/{instance}"


def shm_warm_key(robot: str, instance: str) -> str:
    """Where one process sends its shared-memory warm-up to a helper session of its own."""
    return f"@aft/{robot}/shm-warm/{instance}"


def health(service: str) -> RpcChannel[HealthRequest, HealthReply]:
    """The ``health`` method every service answers."""
    return RpcChannel(service, "health", HealthRequest, HealthReply, "liveness, readiness and load",
                      timeout_s=2.0, max_request_bytes=64 * 1024, max_concurrency=4, max_pending=256,
                      priority="INTERACTIVE_HIGH")


#: Echo server of ``aft-handover bench bus`` and of the transport tests.
BENCH_ECHO = RpcChannel("bench", "echo", Echo, Echo, "echo the request back (bus benchmark)",
                        timeout_s=5.0, max_request_bytes=8 * MiB, max_concurrency=64, max_pending=1024)

# ---- perception ------------------------------------------------------------------------------
SEGMENT = RpcChannel("perception", "segment", SegmentRequest, SegmentReply,
                     "RGB-D frame (or the latest streamed one) -> object cloud, normals, axis, coarse regions",
                     timeout_s=10.0, max_request_bytes=32 * MiB, max_concurrency=2, max_pending=16)
FRAMES = StreamChannel("perception", "frames", Frame, "RGB-D camera frames to segment (latest wins)",
                       latest_only=True, max_bytes=32 * MiB)
# ---- llm-reasoner ----------------------------------------------------------------------------
TASK = RpcChannel("llm-reasoner", "task", TaskRequest, TaskReply,
                  "object + task -> how it is done, part(s) the person holds, part(s) kept free",
                  timeout_s=45.0, max_request_bytes=64 * 1024, max_reply_bytes=256 * 1024)
LOCALISE = RpcChannel("llm-reasoner", "localise", LocaliseRequest, LocaliseReply,
                      "coarse regions along the principal axis -> part name per region, part centres",
                      timeout_s=45.0, max_request_bytes=16 * MiB, max_reply_bytes=256 * 1024)
MATCH = RpcChannel("llm-reasoner", "match", MatchRequest, MatchReply,
                   "object + task + parts -> most similar exemplar, part mapping, alignment pairs",
                   timeout_s=45.0, max_request_bytes=1 * MiB, max_reply_bytes=256 * 1024)
# ---- transfer --------------------------------------------------------------------------------
TRANSFER = RpcChannel("transfer", "transfer", TransferRequest, TransferReply,
                      "align the query cloud on the exemplar and transfer its human-grasp affordance",
                      timeout_s=30.0, max_request_bytes=32 * MiB, max_concurrency=4, max_pending=16)
RETRIEVE = RpcChannel("transfer", "retrieve", RetrieveRequest, RetrieveReply,
                      "partial cloud -> library exemplars ranked by shape similarity "
                      "(objects the reasoner does not know)",
                      timeout_s=10.0, max_request_bytes=32 * MiB, max_reply_bytes=256 * 1024, max_concurrency=4,
                      max_pending=16)
# ---- grasp-planner ---------------------------------------------------------------------------
PLAN_GRASP = RpcChannel("grasp-planner", "plan_grasp", PlanGraspRequest, PlanGraspReply,
                        "object cloud + human-grasp affordance -> grasps ranked by Eq. 1, reachable, with IK",
                        timeout_s=10.0, max_request_bytes=16 * MiB, max_concurrency=2, max_pending=16)
PLAN_HANDOVER = RpcChannel("grasp-planner", "plan_handover", PlanHandoverRequest, PlanHandoverReply,
                           "held grasp -> gripper pose presenting the human-grasp area to the person",
                           timeout_s=5.0, max_request_bytes=16 * MiB, max_concurrency=4, max_pending=32)
PLAN_TRAJECTORY = RpcChannel("grasp-planner", "plan_trajectory", PlanTrajectoryRequest, PlanTrajectoryReply,
                             "start configuration + labelled waypoints -> toppra joint trajectory within Panda limits",
                             timeout_s=5.0, max_request_bytes=1 * MiB, max_concurrency=4, max_pending=32)
# ---- robot-bridge ----------------------------------------------------------------------------
HANDOVER = RpcChannel("robot-bridge", "handover", HandoverRequest, HandoverReply,
                      "command a handover (object, task, frame or scene, person) -> accepted + handover id",
                      timeout_s=10.0, max_request_bytes=32 * MiB, max_reply_bytes=64 * 1024, max_concurrency=2,
                      max_pending=8)
BRIDGE_STATUS = RpcChannel("robot-bridge", "status", BridgeStatusRequest, BridgeStatusReply,
                           "the handover's state and phase, joints, gripper, motion, offboard outage",
                           timeout_s=2.0, max_request_bytes=64 * 1024, max_reply_bytes=64 * 1024, max_concurrency=4)
EXECUTE = RpcChannel("robot-bridge", "execute", ExecuteRequest, ExecuteReply,
                     "MOTION: a joint trajectory to execute now; only the grasp planner may send it",
                     timeout_s=2.0, max_request_bytes=4 * MiB, max_reply_bytes=64 * 1024, max_concurrency=1,
                     max_pending=4)
HEARTBEAT = StreamChannel("robot-bridge", "heartbeat", MotionHeartbeat,
                          "MOTION: the planner's heartbeat of the trajectory it commands (stale = stop)",
                          latest_only=True, max_bytes=64 * 1024)
#: The person's hand: from the offboard camera detector (``AFT_PERCEPTION_HAND_DETECTOR``), a ROS 2
#: topic or any process; the bridge follows it.
HAND = StreamChannel("robot-bridge", "hand", HandPoint,
                     "the person's hand (palm centre, normal, base frame) from a detector or ROS 2; steers only a "
                     "presentation the planner permitted, inside its workspace and through the gate",
                     latest_only=True, max_bytes=4 * 1024, queue_size=4)
EVENTS = StreamChannel("robot-bridge", "events", BridgeEvent,
                       "every transition of the bridge: tree nodes, motion, safety refusals, outages",
                       max_bytes=256 * 1024, queue_size=1024)


#: The registry: every channel, in pipeline order (``aft-handover channels`` prints it).
CHANNELS: list[RpcChannel[Any, Any] | StreamChannel[Any]] = [
    *(health(s) for s in SERVICES), BENCH_ECHO,
    SEGMENT, FRAMES, TASK, LOCALISE, MATCH, TRANSFER, RETRIEVE, PLAN_GRASP, PLAN_HANDOVER, PLAN_TRAJECTORY,
    HANDOVER, BRIDGE_STATUS, EXECUTE, HEARTBEAT, HAND, EVENTS,
]


#: What zenoh adds to a payload on the wire (key, encoding, ids), at most, counted generously.
TRANSPORT_OVERHEAD_BYTES = 64 * 1024


def max_message_bytes() -> int:
    """The longest message any process receives: the largest request, reply or stream limit of the
    table, plus zenoh's overhead (zenoh's ``transport/link/rx/max_message_size``: longer ones are
    dropped by the transport before they are assembled)."""
    limits = [limit for ch in CHANNELS for limit in ((ch.max_request_bytes, ch.max_reply_bytes)
                                                     if isinstance(ch, RpcChannel) else (ch.max_bytes,))]
    return max(limits) + TRANSPORT_OVERHEAD_BYTES


def rpc(service: str, method: str) -> RpcChannel[Any, Any]:
    """Look up an RPC channel by service and method; raises ``KeyError``."""
    for ch in CHANNELS:
        if isinstance(ch, RpcChannel) and ch.service == service and ch.method == method:
            return ch
    raise KeyError(f"no rpc channel {service}/{method}")


def stream(service: str, topic: str) -> StreamChannel[Any]:
    """Look up a stream channel by service and topic; raises ``KeyError``."""
    for ch in CHANNELS:
        if isinstance(ch, StreamChannel) and ch.service == service and ch.topic == topic:
            return ch
    raise KeyError(f"no stream channel {service}/{topic}")


def describe(robot: str = "<robot>") -> str:
    """The registry as a Markdown table."""
    rows = ["| key | kind | request / message | reply | limits | what |", "|---|---|---|---|---|---|"]
    for ch in CHANNELS:
        if isinstance(ch, RpcChannel):
            rows.append(f"| `{ch.key(robot)}` | rpc | {ch.request.SCHEMA} v{ch.request.VERSION} | "
                        f"{ch.reply.SCHEMA} v{ch.reply.VERSION} | timeout {ch.timeout_s:g} s, "
                        f"req <= {ch.max_request_bytes // 1024} KiB, <= {ch.max_items} items, "
                        f"priority {ch.priority.lower()} | {ch.doc} |")
        else:
            qos = "latest-only (drop)" if ch.latest_only else "reliable (block)"
            rows.append(f"| `{ch.key(robot)}` | stream | {ch.model.SCHEMA} v{ch.model.VERSION} | - | "
                        f"{qos}, <= {ch.max_bytes // 1024} KiB, <= {ch.max_items} items | {ch.doc} |")
    return "\n".join(rows)
