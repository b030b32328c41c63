"""The robot-bridge service process: decodes commands, runs the handover tree, publishes events.

Onboard and light: numpy, py_trees and ``shared/`` only (never torch or open3d, nor anything that
imports them). The plan source is loaded by import path (``AFT_BRIDGE_PLAN_SOURCE``,
``module:factory``, called with the bus) so the pipeline client stays swappable.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import logging
import uuid
from dataclasses import fields
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

import numpy as np
from pydantic import Field, create_model

from services.robot_bridge.drivers import make_drivers
from services.robot_bridge.drivers.base import Drivers
from services.robot_bridge.events import EventLog
from services.robot_bridge.hand import HandTracker
from services.robot_bridge.motion import MotionConfig, MotionController
from services.robot_bridge.safety import GateConfig, authorize
from services.robot_bridge.tree import HandoverCommand, HandoverContext, HandoverRun, PlanSource, TreeConfig
from services.robot_bridge.watchdog import ServiceWatch
from shared.bus import RequestContext, ServiceError
from shared.channels import stream
from shared.errors import ErrorCode
from shared.robot import DEFAULT_HANDOVER_POSITION_M
from shared.service import Service, handles
from shared.settings import BusSettings, EnvSettings, OnboardBusSettings
from shared.signing import Signer, Verifier
from shared.wire.bridge import (
    BridgeEvent,
    BridgeStatusReply,
    BridgeStatusRequest,
    ExecuteReply,
    ExecuteRequest,
    HandoverReply,
    HandoverRequest,
)

log = logging.getLogger(__name__)

M = TypeVar("M", BridgeEvent, BridgeStatusReply)

#: Finished handovers kept for ``status``.
KEEP_RUNS = 32


#: The tree's retries and timeouts as settings fields, with TreeConfig's defaults (one source).
_TreeSettings = create_model("_TreeSettings", **{  # type: ignore[call-overload]
    f.name: (hint, f.default) for f in fields(TreeConfig) for hint in [get_type_hints(TreeConfig)[f.name]]})


class BridgeSettings(EnvSettings, _TreeSettings):
    """Robot-bridge settings, env ``AFT_BRIDGE_<FIELD>`` (timeouts in s), plus every
    :class:`TreeConfig` field (``AFT_BRIDGE_PLAN_TIMEOUT_S`` ...)."""

    ENV_PREFIX = "AFT_BRIDGE_"

    driver: str = "sim"
    plan_source: str = "services.robot_bridge.plan_source:PipelinePlanSource"
    #: Offboard services whose departure stops motion.
    watch_services: list[str] = ["perception", "llm-reasoner", "transfer", "grasp-planner"]
    command_timeout_s: float = 0.5
    keepalive_s: float = 0.25
    max_start_error_rad: float = 0.05
    #: The grasp planner's public key(s), PEM (comma-separated): motion is taken only when signed by one.
    planner_key: list[Path] = []
    #: The bridge's private key, PEM, mode 0600: its events are signed with it (none: unsigned).
    signing_key: Path | None = None
    #: How far a signer's clock may run ahead of the bridge's, s.
    signature_max_skew_s: float = 2.0
    #: How long the signature of a published event or a status reply stays valid, s.
    event_valid_for_s: float = 30.0
    # sim driver
    sim_scene: str | None = None
    sim_hand_world: list[float] | None = Field(default_factory=lambda: DEFAULT_HANDOVER_POSITION_M.tolist())
    sim_appear_after_s: float = 0.5
    sim_pull_after_s: float = 0.5
    sim_miss_grasps: int = 0
    sim_gripper_speed_m_s: float = 0.1
    #: The sim person's hand moves along a random reach (seeded) instead of appearing still.
    sim_reach_seed: int | None = None

    def tree_config(self) -> TreeConfig:
        return TreeConfig(**{f.name: getattr(self, f.name) for f in fields(TreeConfig)})

    def motion_config(self) -> MotionConfig:
        return MotionConfig(gate=GateConfig(max_start_error_rad=self.max_start_error_rad),
                            command_timeout_s=self.command_timeout_s, keepalive_s=self.keepalive_s)

    def driver_options(self) -> dict[str, Any]:
        if self.driver != "sim":
            return {}
        return {"scene": self.sim_scene, "hand_world": self.sim_hand_world, "appear_after_s": self.sim_appear_after_s,
                "pull_after_s": self.sim_pull_after_s, "miss_grasps": self.sim_miss_grasps,
                "gripper_speed_m_s": self.sim_gripper_speed_m_s, "reach_seed": self.sim_reach_seed}


def load_plan_source(path: str, bus: Any) -> PlanSource:
    """``module:factory`` -> ``factory(bus)``; raises ``ImportError``/``AttributeError`` if absent."""
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)(bus)


class RobotBridgeService(Service):
    """Robot bridge (onboard): behaviour tree of the handover, drivers, safety gate, watchdog."""

    name = "robot-bridge"
    settings_model = BridgeSettings
    bus_settings_model = OnboardBusSettings
    settings: BridgeSettings

    def __init__(self, bus_settings: BusSettings | None = None, settings: EnvSettings | None = None) -> None:
        super().__init__(bus_settings, settings)
        s = self.settings
        self.drivers = self.make_drivers()
        self.events = EventLog()
        self.watch = ServiceWatch(s.watch_services)
        self.verifier = Verifier.from_files(s.planner_key, max_skew_s=s.signature_max_skew_s)
        self.event_signer = Signer.from_file(s.signing_key) if s.signing_key else None
        if not s.planner_key:
            log.warning("no planner key (AFT_BRIDGE_PLANNER_KEY): every motion command will be refused")
        self.hands = HandTracker()
        self.motion = MotionController(self.drivers.arm, self.bus_settings.robot, self.events, self.watch,
                                       s.motion_config(), self.verifier)
        self.plan_source: PlanSource | None = None
        self.plan_source_error = ""
        self.runs: dict[str, tuple[HandoverContext, HandoverRun]] = {}
        self.active: asyncio.Task[str] | None = None
        self.active_id = ""
        self._tasks: list[asyncio.Task[None]] = []

    def make_drivers(self) -> Drivers:
        return make_drivers(self.settings.driver, **self.settings.driver_options())

    def make_plan_source(self) -> PlanSource:
        assert self.bus is not None
        return load_plan_source(self.settings.plan_source, self.bus)

    # ---- lifespan -----------------------------------------------------------------------------------

    async def setup(self) -> None:
        assert self.bus is not None
        try:
            self.plan_source = self.make_plan_source()
        except (ImportError, AttributeError) as exc:
            self.plan_source_error = f"plan source {self.settings.plan_source} unavailable: {exc}"
            log.warning("%s; handover commands will be refused", self.plan_source_error)
        self._tasks = [asyncio.create_task(self.motion.supervise(), name="supervise"),
                       asyncio.create_task(self._publish_events(), name="events"),
                       asyncio.create_task(self._take_heartbeats(), name="heartbeats"),
                       asyncio.create_task(self._take_hands(), name="hands")]
        self.bus.watch_alive(self._on_alive)

    async def teardown(self) -> None:
        if self.active is not None and not self.active.done():
            self.active.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.active
        self.motion.stop("bridge shutting down")
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._flush_events(), 2.0)

    def health_details(self) -> dict[str, str]:
        return {"driver": self.drivers.name, "plan_source": self.plan_source_error or self.settings.plan_source,
                "outage": ",".join(self.watch.gone), "handover": self.active_id if self.busy else "",
                "planner_keys": ",".join(self.verifier.keys) or "none: motion refused",
                "events_key": self.event_signer.key_id if self.event_signer else "none: unsigned"}

    @property
    def busy(self) -> bool:
        return self.active is not None and not self.active.done()

    # ---- background ---------------------------------------------------------------------------------

    def _signed(self, message: M, request_id: str = "") -> M:
        """``message`` (an event, or the status reply to the request ``request_id``) signed by the bridge."""
        if self.event_signer is None:
            return message
        return self.event_signer.signed(message, valid_for_s=self.settings.event_valid_for_s, request_id=request_id)

    async def _publish_events(self) -> None:
        channel = stream("robot-bridge", "events")
        while True:
            event = await self.events.queue.get()
            try:
                assert self.bus is not None
                await self.bus.publish(channel, self._signed(event))
            except Exception:
                log.exception("could not publish event %d", event.seq)

    async def _flush_events(self) -> None:
        assert self.bus is not None
        channel = stream("robot-bridge", "events")
        while not self.events.queue.empty():
            await self.bus.publish(channel, self._signed(self.events.queue.get_nowait()))

    async def _take_heartbeats(self) -> None:
        assert self.bus is not None
        channel = stream("robot-bridge", "heartbeat")
        key = channel.key(self.bus.robot)
        async for beat, meta in self.bus.subscribe(channel):
            verdict = authorize(beat, key, self.bus.robot, self.verifier)
            if not verdict.ok:
                self.events.emit("safety", f"heartbeat ignored: {verdict.reason}", status=verdict.code,
                                 details={**verdict.details, "plan_id": beat.plan_id, "source": meta.src})
                continue
            self.motion.feed(f"planner:{beat.plan_id}")

    async def _take_hands(self) -> None:
        """The hand stream into :attr:`hands` (untrusted: see :mod:`.hand`; refusals are counted)."""
        assert self.bus is not None
        async for point, _ in self.bus.subscribe(stream("robot-bridge", "hand")):
            why = self.hands.take(point, self.drivers.arm.now_s())
            if why:
                log.debug("hand point ignored: %s", why)

    def _on_alive(self, alive: bool, service: str, instance: str) -> None:
        change = self.watch.update(alive, service, instance)
        if change == "gone":
            self.events.emit("outage", f"{service} is gone: motion disabled", node=service, status="gone",
                             details={"gone": ",".join(self.watch.gone)})
            self.motion.supervise_once()
        elif change == "back":
            self.events.emit("outage", f"{service} is back", node=service, status="back",
                             details={"gone": ",".join(self.watch.gone)})

    # ---- handlers -----------------------------------------------------------------------------------

    @handles("handover")
    async def handover(self, request: HandoverRequest, ctx: RequestContext) -> HandoverReply:
        if self.plan_source is None:
            raise ServiceError(ErrorCode.UNAVAILABLE, self.plan_source_error, retryable=False)
        if self.busy:
            raise ServiceError(ErrorCode.FAILED_PRECONDITION, f"handover {self.active_id} is running",
                               details={"handover_id": self.active_id})
        if self.watch.gone:
            raise ServiceError(ErrorCode.UNAVAILABLE, f"offboard services gone: {', '.join(self.watch.gone)}",
                               retryable=True, details={"gone": self.watch.gone})
        if self.drivers.gripper.state().holding:
            raise ServiceError(ErrorCode.FAILED_PRECONDITION,
                               f"the gripper still holds the object of handover {self.active_id}; "
                               "take it from the gripper first", details={"handover_id": self.active_id})
        if request.frame is None and request.scene is not None and not Path(request.scene).is_file():
            raise ServiceError(ErrorCode.NOT_FOUND, f"no scene file {request.scene}", details={"scene": request.scene})
        handover_id = uuid.uuid4().hex[:12]
        command = HandoverCommand(handover_id, request.object_name, request.task, request.scene, request.frame,
                                  None if request.person_position_world is None
                                  else np.asarray(request.person_position_world, dtype=np.float64),
                                  allow_compromise=request.allow_compromise)
        context = HandoverContext(command, self.drivers, self.motion, self.events, self.plan_source,
                                  self.settings.tree_config(), hands=self.hands)
        run = HandoverRun(context)
        self.runs[handover_id] = (context, run)
        while len(self.runs) > KEEP_RUNS:
            self.runs.pop(next(iter(self.runs)))
        self.events.handover_id = handover_id
        self.events.emit("handover", f"{request.object_name}: {request.task}", status="accepted",
                         details={"requested_by": ctx.meta.src})
        self.active, self.active_id = asyncio.create_task(self._run(context, run)), handover_id
        return HandoverReply(accepted=True, handover_id=handover_id)

    async def _run(self, context: HandoverContext, run: HandoverRun) -> str:
        try:
            return await run.run()
        finally:
            self.events.emit("handover", context.reason, status=context.outcome)

    @handles("status")
    async def report_status(self, request: BridgeStatusRequest, ctx: RequestContext) -> BridgeStatusReply:
        handover_id = request.handover_id or self.active_id
        if request.handover_id is not None and request.handover_id not in self.runs:
            raise ServiceError(ErrorCode.NOT_FOUND,
                               f"no handover {request.handover_id} (the last {KEEP_RUNS} are kept)")
        state, phase, reason = "idle", "", ""
        if handover_id in self.runs:
            context, run = self.runs[handover_id]
            state, phase, reason = context.outcome, run.phase, context.reason
        arm, gripper = self.drivers.arm.state(), self.drivers.gripper.state()
        return self._signed(BridgeStatusReply(
            state=state, handover_id=handover_id, phase=phase, reason=reason, driver=self.drivers.name, q=arm.q,
            gripper_width_m=gripper.width_m, holding=gripper.holding, motion=arm.motion,
            stop_reason=arm.stop_reason, outage=self.watch.gone, events=self.events.count), ctx.meta.id[:64])

    @handles("execute")
    async def execute(self, request: ExecuteRequest, ctx: RequestContext) -> ExecuteReply:
        traj = request.trajectory
        if self.busy and authorize(traj, ctx.key, self.bus_settings.robot, self.verifier, use=False).ok:
            raise ServiceError(ErrorCode.FAILED_PRECONDITION, f"handover {self.active_id} commands the arm",
                               details={"handover_id": self.active_id})
        # authority, outage and gate; a refusal is reported as a safety event
        verdict = self.motion.submit(traj, key=ctx.key, source=ctx.meta.src, commander=f"planner:{traj.plan_id}")
        if not verdict.ok:
            code = ErrorCode.PERMISSION_DENIED if verdict.code == ErrorCode.NOT_THE_PLANNER else verdict.code
            raise ServiceError(code, verdict.reason, retryable=False, details={**verdict.details, "gate": verdict.code})
        return ExecuteReply(accepted=True, plan_id=traj.plan_id, duration_s=float(traj.t_s[-1]))
