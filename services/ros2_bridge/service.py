"""The ROS 2 role: aft-handover as a ROS 2 node over rmw_zenoh, on the bus's own zenoh session.

Subscribes (realsense2_camera's default names, settable): colour image, colour-aligned depth and
colour camera info, ``/tf_static`` and ``/tf`` for the camera's pose in ``panda_link0``, and
``/joint_states`` for where trajectories start; every assembled frame also goes to perception's
``frames`` stream (at most ``frames_max_hz``), so a RealSense on a ROS 2 robot drives the stack.
The person's hand on ``<prefix>/hand`` (``geometry_msgs/PointStamped``, the palm centre) or
``<prefix>/hand_pose`` (``geometry_msgs/PoseStamped``, z axis = the palm's outward normal), in any
frame tf connects to the base, goes to the robot bridge's ``hand`` stream in ``panda_link0``.

Takes a request on ``<prefix>/request`` (``std_msgs/String``, JSON ``{"object": ..., "task": ...}``),
plans on the latest frame and publishes, in ``panda_link0``: ``<prefix>/grasp_pose`` and
``<prefix>/handover_pose`` (``geometry_msgs/PoseStamped``), ``<prefix>/object_cloud``
(``sensor_msgs/PointCloud2`` with fields ``human_grasp`` and ``human_area``),
``<prefix>/grasp_markers`` (``visualization_msgs/MarkerArray``), ``<prefix>/trajectory``
(``trajectory_msgs/JointTrajectory``: pregrasp, grasp, lift, handover); then the answer on
``<prefix>/result`` (``std_msgs/String``: JSON ``{"ok", "request", "result"}`` with the
``result.json`` object, or ``{"ok": false, "error": {stage, code, message}}``). The robot bridge's
events are republished on ``<prefix>/events`` (``std_msgs/String``, one JSON event each).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from typing import Any, Literal

import numpy as np
from pydantic import Field

from services.ros2_bridge import convert
from services.ros2_bridge.node import RosNode
from shared import ros_msgs
from shared.channels import stream
from shared.geometry import BASE_FRAME, matrix_from_pose
from shared.pipeline import Pipeline, PipelineError
from shared.preview import plan_preview
from shared.robot import PANDA_JOINT_NAMES
from shared.rosbag_input import DEPTH_TOPIC, INFO_TOPIC, RGB_TOPIC
from shared.service import Service
from shared.settings import EnvSettings
from shared.wire.common import Frame

log = logging.getLogger(__name__)

IMAGE, CAMERA_INFO, STRING = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "std_msgs/msg/String"
#: What a request may carry (characters of the JSON string); requests wait their turn, this many at most.
MAX_REQUEST_CHARS = 4096
MAX_WAITING_REQUESTS = 4


class Ros2Settings(EnvSettings):
    """``AFT_ROS2_*``: ``ENABLED`` (``up`` starts this role), ``DOMAIN_ID``, ``NAMESPACE``,
    ``NODE_NAME``, ``DISTRO`` (``jazzy``: RIHS01 type hashes; ``humble``: rmw_zenoh's placeholder),
    ``RGB_TOPIC``/``DEPTH_TOPIC``/``INFO_TOPIC``, ``BASE_FRAME``, ``CAMERA_POSE`` (x, y, z, qx, qy,
    qz, qw in the base frame, used while no tf connects the camera), ``FRAMES_MAX_HZ``, ``PREFIX``."""

    ENV_PREFIX = "AFT_ROS2_"

    enabled: bool = False
    domain_id: int = Field(default=0, ge=0, le=232)
    namespace: str = ""
    node_name: str = Field(default="aft_handover", pattern=r"^[A-Za-z][A-Za-z0-9_]*$")
    distro: Literal["jazzy", "humble"] = "jazzy"
    rgb_topic: str = RGB_TOPIC
    depth_topic: str = DEPTH_TOPIC
    info_topic: str = INFO_TOPIC
    base_frame: str = BASE_FRAME
    camera_pose: list[float] | None = Field(default=None, min_length=7, max_length=7)
    frames_max_hz: float = Field(default=5.0, gt=0)
    prefix: str = "/aft"


#: Output topics under the prefix and their types.
OUTPUTS = {"grasp_pose": "geometry_msgs/msg/PoseStamped", "handover_pose": "geometry_msgs/msg/PoseStamped",
           "object_cloud": "sensor_msgs/msg/PointCloud2", "grasp_markers": "visualization_msgs/msg/MarkerArray",
           "trajectory": "trajectory_msgs/msg/JointTrajectory", "result": STRING, "events": STRING}


class Ros2BridgeService(Service):
    """aft-handover as a ROS 2 node over rmw_zenoh (camera in, plans, markers and events out)."""

    name = "ros2-bridge"
    settings_model = Ros2Settings

    async def setup(self) -> None:
        assert self.bus is not None
        s: Ros2Settings = self.settings  # type: ignore[assignment]
        self.loop = asyncio.get_running_loop()
        self.node = RosNode(self.bus.session, domain_id=s.domain_id, namespace=s.namespace, name=s.node_name,
                            distro=s.distro)
        self.pubs = {name: self.node.publisher(f"{s.prefix.rstrip('/')}/{name}", t) for name, t in OUTPUTS.items()}
        self.tf = ros_msgs.TfTree()
        self.latest: dict[str, Any] = {}
        self.frame: Frame | None = None
        self.q_now: np.ndarray | None = None
        self.counts = {"frames": 0, "frames_forwarded": 0, "requests": 0, "plans": 0, "errors": 0}
        self._last_forward = 0.0
        self._busy = asyncio.Lock()
        self._waiting = 0
        self._tasks: set[asyncio.Task[Any]] = set()
        for topic, msgtype, handler in (
                (s.rgb_topic, IMAGE, self._on_rgb), (s.depth_topic, IMAGE, self._keep("depth")),
                (s.info_topic, CAMERA_INFO, self._keep("info")), ("/tf", "tf2_msgs/msg/TFMessage", self.tf.add),
                ("/tf_static", "tf2_msgs/msg/TFMessage", self.tf.add),
                ("/joint_states", "sensor_msgs/msg/JointState", self._on_joints),
                (f"{s.prefix.rstrip('/')}/request", STRING, self._on_request),
                *((f"{s.prefix.rstrip('/')}/{name}", t, self._on_hand(t)) for name, t in convert.HAND_TOPICS.items())):
            self.node.subscribe(topic, msgtype, self._on_loop(handler), transient_local=topic == "/tf_static")
        self._spawn(self._forward_events())

    async def teardown(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        self.node.close()

    def health_details(self) -> dict[str, str]:
        return {**{k: str(v) for k, v in self.counts.items()}, "node": self.node.name.node_token()}

    # ---- plumbing -----------------------------------------------------------------------------------

    def _on_loop(self, handler: Any) -> Any:
        def post(message: Any) -> None:
            with contextlib.suppress(RuntimeError):  # the loop closed during shutdown
                self.loop.call_soon_threadsafe(handler, message)
        return post

    def _spawn(self, coro: Any) -> None:
        task = self.loop.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _keep(self, kind: str) -> Any:
        def keep(message: Any) -> None:
            self.latest[kind] = message
        return keep

    async def _publish(self, name: str, message: Any) -> None:
        await asyncio.to_thread(self.pubs[name].publish, message)

    # ---- camera in ----------------------------------------------------------------------------------

    def camera_pose(self, camera_frame: str) -> np.ndarray:
        """``T_base_camera`` from tf, else the ``CAMERA_POSE`` setting, else the identity (warned once)."""
        s: Ros2Settings = self.settings  # type: ignore[assignment]
        try:
            return self.tf.lookup(s.base_frame, camera_frame)
        except ros_msgs.RosMessageError as exc:
            if s.camera_pose is not None:
                return matrix_from_pose(s.camera_pose[:3], s.camera_pose[3:])
            if "camera_pose" not in self.latest:
                log.warning("%s; using the identity (set AFT_ROS2_CAMERA_POSE or publish /tf_static)", exc)
                self.latest["camera_pose"] = True
            return np.eye(4)

    def _on_rgb(self, rgb: Any) -> None:
        depth, info = self.latest.get("depth"), self.latest.get("info")
        if depth is None or info is None:
            return
        try:
            self.frame = convert.frame_of(rgb, depth, info, self.camera_pose(rgb.header.frame_id))
        except (ros_msgs.RosMessageError, ValueError) as exc:
            self.counts["errors"] += 1
            log.warning("camera frame refused: %s", exc)
            return
        self.counts["frames"] += 1
        now = time.monotonic()
        s: Ros2Settings = self.settings  # type: ignore[assignment]
        if now - self._last_forward >= 1.0 / s.frames_max_hz:
            self._last_forward = now
            self.counts["frames_forwarded"] += 1
            assert self.bus is not None
            self._spawn(self.bus.publish(stream("perception", "frames"), self.frame))

    def _on_joints(self, state: Any) -> None:
        index = {name: k for k, name in enumerate(state.name)}
        if all(j in index for j in PANDA_JOINT_NAMES) and len(state.position) == len(state.name):
            self.q_now = np.array([state.position[index[j]] for j in PANDA_JOINT_NAMES], dtype=np.float64)

    def _on_hand(self, msgtype: str) -> Any:
        """A hand topic's message onto the bridge's hand stream, in the base frame (via tf)."""
        def forward(message: Any) -> None:
            s: Ros2Settings = self.settings  # type: ignore[assignment]
            frame = message.header.frame_id or s.base_frame
            try:
                T = np.eye(4) if frame == s.base_frame else self.tf.lookup(s.base_frame, frame)
                point = convert.hand_point(message, msgtype, T)
            except (ros_msgs.RosMessageError, ValueError) as exc:
                self.counts["errors"] += 1
                log.warning("hand refused: %s", exc)
                return
            assert self.bus is not None
            self._spawn(self.bus.publish(stream("robot-bridge", "hand"), point))
        return forward

    # ---- requests -----------------------------------------------------------------------------------

    def _on_request(self, message: Any) -> None:
        self.counts["requests"] += 1
        self._spawn(self._answer(message.data))

    async def _answer(self, text: str) -> None:
        try:
            request: Any = parse_request(text)
        except ValueError as exc:
            await self._reply(refusal(text[:200], "request", "BAD_REQUEST", str(exc)))
            return
        if self._waiting >= MAX_WAITING_REQUESTS:
            await self._reply(refusal(request, "request", "BUSY", f"{self._waiting} requests wait already"))
            return
        self._waiting += 1
        async with self._busy:
            self._waiting -= 1
            try:
                reply = await self.plan_and_publish(request["object"], request["task"])
            except PipelineError as exc:
                self.counts["errors"] += 1
                reply = refusal(request, exc.stage, exc.code, exc.message)
            except Exception as exc:  # every request gets an answer, whatever broke
                log.exception("request %s failed", request)
                self.counts["errors"] += 1
                reply = refusal(request, "ros2-bridge", "INTERNAL", f"{type(exc).__name__}: {exc}")
            await self._reply(reply)

    async def _reply(self, reply: dict[str, Any]) -> None:
        await self._publish("result", ros_msgs.string(json.dumps(reply)))

    async def plan_and_publish(self, object_name: str, task: str) -> dict[str, Any]:
        """Plan on the latest frame, publish every output topic; the ``result`` topic's answer."""
        if self.frame is None:
            raise PipelineError("camera", "NO_FRAME", "no camera frame yet: is the camera publishing "
                                f"{self.settings.rgb_topic}, its depth and camera_info?")  # type: ignore[union-attr]
        assert self.bus is not None
        pipeline = Pipeline(self.bus)
        result = await pipeline.plan(self.frame, object_name, task)
        stamp_ns = time.time_ns()
        for name, message in (("grasp_pose", convert.grasp_pose(result, stamp_ns)),
                              ("handover_pose", convert.handover_pose(result, stamp_ns)),
                              ("object_cloud", convert.object_cloud(result, stamp_ns)),
                              ("grasp_markers", convert.grasp_markers(result, stamp_ns))):
            await self._publish(name, message)
        summary = result.summary(self.frame)
        try:
            trajectory = (await plan_preview(pipeline, result, self.q_now)).trajectory
            await self._publish("trajectory", convert.joint_trajectory(trajectory, stamp_ns))
            summary["trajectory"] = {"points": len(trajectory.t_s), "duration_s": round(float(trajectory.t_s[-1]), 3)}
        except PipelineError as exc:
            summary["trajectory"] = {"error": f"{exc.code}: {exc.message}"}
        self.counts["plans"] += 1
        return {"ok": True, "request": {"object": object_name, "task": task}, "result": summary}

    # ---- events -------------------------------------------------------------------------------------

    async def _forward_events(self) -> None:
        assert self.bus is not None
        async for event, _ in self.bus.subscribe(stream("robot-bridge", "events")):
            await self._publish("events", ros_msgs.string(json.dumps(event.model_dump(mode="json"))))


def refusal(request: Any, stage: str, code: str, message: str) -> dict[str, Any]:
    """The ``result`` topic's answer to a request that got no plan."""
    return {"ok": False, "request": request, "error": {"stage": stage, "code": code, "message": message}}


def parse_request(text: str) -> dict[str, str]:
    """``{"object", "task"}`` of a request's JSON; ``ValueError`` says what is wrong."""
    if len(text) > MAX_REQUEST_CHARS:
        raise ValueError(f"a request is at most {MAX_REQUEST_CHARS} characters, got {len(text)}")
    try:
        body = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f'not JSON ({exc}); send {{"object": "mug", "task": "drink some tea"}}') from None
    if not isinstance(body, dict) or not all(isinstance(body.get(k), str) and body[k].strip()
                                             for k in ("object", "task")):
        raise ValueError('a request is {"object": "<name>", "task": "<what the person will do>"}')
    return {"object": body["object"].strip(), "task": body["task"].strip()}
