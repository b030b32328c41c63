"""Rerun views of a plan (``plan``/``handover``/``demo --rerun FILE.rrd`` or ``--rerun-connect ADDR``).

Entities, all in ``world`` = ``panda_link0`` (z up, REP 103):

=============================  ==========================================================
``world/camera``               the camera's pose (Transform3D) and pinhole (RDF: OpenCV axes)
``world/camera/image/rgb``     the colour image
``world/camera/image/depth``   the depth image (metres)
``world/object/cloud``         the segmented object cloud coloured by human-grasp heat
                               (blue 0 -> red 1: where the person will hold it)
``world/grasps/candidates``    the next candidates as gripper outlines (faded)
``world/grasps/chosen``        the chosen grasp as the Franka hand's outline
``world/handover``             the gripper at the handover pose, with its axes
``world/trajectory/tcp``       the tool's path; ``world/trajectory/gripper`` the hand along it
                               on the ``trajectory`` timeline (seconds), joints under
                               ``trajectory/q/<joint>``
``events``                     the bridge's events as text (``handover``)
=============================  ==========================================================

rerun-sdk is the ``viz`` extra (offboard); it is imported only when a view is asked for.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shared.geometry import BASE_FRAME
from shared.robot import FRANKA_HAND

APP_ID = "aft-handover"


def gripper_lines(T: np.ndarray, width_m: float) -> list[np.ndarray]:
    """Polylines of the Franka hand in world coordinates: two finger pads, the palm bar, the stem.

    Convention: origin at the TCP between the finger pads, y closing, z approach.
    """
    h, tip, base = width_m / 2, FRANKA_HAND.tip_z_m, FRANKA_HAND.finger_base_z_m
    local = [np.array([[0, -h, tip], [0, -h, base], [0, h, base], [0, h, tip]]),  # fingers + palm bar
             np.array([[0, 0, base], [0, 0, base - 0.06]])]  # stem toward the wrist
    return [(T[:3, :3] @ p.T).T + T[:3, 3] for p in local]


def open_recording(path: str | None = None, connect: str | None = None) -> Any:
    """A recording stream saving to ``path`` (.rrd) and/or streaming to a viewer at ``connect``
    (a ``rerun+http://host:port/proxy`` URL, or ``host:port``)."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise SystemExit("Rerun views need the viz extra: pip install 'aft-handover[viz]'") from exc
    rec = rr.RecordingStream(APP_ID)
    sinks = []
    if path:
        sinks.append(rr.FileSink(str(path)))
    if connect:
        url = connect if "://" in connect else f"rerun+http://{connect}/proxy"
        sinks.append(rr.GrpcSink(url))
    rec.set_sinks(*sinks)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def heat_colours(heat: np.ndarray) -> np.ndarray:
    """(N, 3) uint8: blue (0) to red (1) through white, like the PNG's coolwarm."""
    h = np.clip(np.asarray(heat, dtype=np.float64), 0, 1)[:, None]
    blue, white, red = np.array([59, 76, 192]), np.array([221, 221, 221]), np.array([180, 4, 38])
    c = np.where(h < 0.5, blue + (white - blue) * (2 * h), white + (red - white) * (2 * h - 1))
    return c.astype(np.uint8)


def log_frame(rec: Any, frame: Any) -> None:
    """The camera (pose in ``panda_link0``, pinhole), RGB and depth."""
    import rerun as rr

    T = np.asarray(frame.T_world_camera)
    rgb, depth = np.asarray(frame.rgb), np.asarray(frame.depth)
    rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
    rec.log("world/camera/image", rr.Pinhole(image_from_camera=np.asarray(frame.K), width=rgb.shape[1],
                                             height=rgb.shape[0], camera_xyz=rr.ViewCoordinates.RDF), static=True)
    rec.log("world/camera/image/rgb", rr.Image(rgb), static=True)
    rec.log("world/camera/image/depth", rr.DepthImage(np.nan_to_num(depth, nan=0.0), meter=1.0), static=True)


def log_plan(rec: Any, result: Any, frame: Any, top: int = 5) -> None:
    """The frame, the heat-coloured cloud, candidates, chosen grasp and handover pose."""
    import rerun as rr


    log_frame(rec, frame)
    g = result.grasp
    rec.log("world/object/cloud", rr.Points3D(np.asarray(result.segment.points_world),
                                              colors=heat_colours(result.human_heat), radii=0.002), static=True)
    candidates = [line for k in range(1, min(top, len(g.width_m)))
                  for line in gripper_lines(np.asarray(g.T_world_grasp[k]), float(g.width_m[k]))]
    rec.log("world/grasps/candidates", rr.LineStrips3D(candidates, colors=[150, 150, 150, 110], radii=0.001),
            static=True)
    width = float(g.width_m[0])
    rec.log("world/grasps/chosen", rr.LineStrips3D(gripper_lines(result.T_world_grasp, width), colors=[20, 200, 60],
                                                   radii=0.002), static=True)
    T_h = np.asarray(result.handover.T_world_grasp_at_handover)
    rec.log("world/handover", rr.LineStrips3D(gripper_lines(T_h, width), colors=[240, 160, 20], radii=0.002),
            static=True)
    rec.log("world/handover/axes", rr.Arrows3D(origins=np.repeat(T_h[None, :3, 3], 3, axis=0),
                                               vectors=0.05 * T_h[:3, :3].T, colors=[[255, 0, 0], [0, 255, 0],
                                                                                     [0, 0, 255]]), static=True)
    s = result.summary()
    rec.log("plan", rr.TextDocument(f"{result.object_name} / {result.task_text}: the person holds "
                                    f"{', '.join(s['human_parts'])}; exemplar {s['exemplar']}; grasp in "
                                    f"{BASE_FRAME}: {s['grasp']['pose']}"), static=True)


def log_trajectory(rec: Any, reply: Any, tcp_poses: np.ndarray | None = None) -> None:
    """The trajectory on the ``trajectory`` timeline: joint angles and, with ``tcp_poses`` (N, 4, 4)
    of each sample, the tool's path and the gripper moving along it."""
    import rerun as rr


    traj = reply.trajectory
    t, q = np.asarray(traj.t_s), np.asarray(traj.q)
    if tcp_poses is not None:
        rec.log("world/trajectory/tcp", rr.LineStrips3D([tcp_poses[:, :3, 3]], colors=[90, 90, 255], radii=0.0015),
                static=True)
    for k in range(len(t)):
        rec.set_time("trajectory", duration=float(t[k]))
        for j, name in enumerate(traj.joint_names):
            rec.log(f"trajectory/q/{name}", rr.Scalars(float(q[k, j])))
        if tcp_poses is not None:
            lines = gripper_lines(tcp_poses[k], FRANKA_HAND.max_width_m)
            rec.log("world/trajectory/gripper", rr.LineStrips3D(lines, colors=[90, 90, 255], radii=0.0015))
    for label, t_w in zip(reply.waypoint_labels, np.asarray(reply.waypoint_t_s), strict=True):
        rec.set_time("trajectory", duration=float(t_w))
        rec.log("trajectory/waypoint", rr.TextLog(label))


def tcp_poses_of(q: np.ndarray) -> np.ndarray | None:
    """(N, 4, 4) tool poses of joint samples (N, 7) by the planner's Panda model, when installed."""
    try:
        from services.grasp_planner.kinematics import panda
    except ImportError:
        return None
    kin = panda()
    return np.stack([kin.fk(qk) for qk in np.asarray(q)])


def log_event(rec: Any, event: Any) -> None:
    """One bridge event on the ``events`` text log, on the wall-clock timeline."""
    import rerun as rr

    rec.set_time("time", timestamp=event.t_ns * 1e-9)
    rec.log("events", rr.TextLog(f"[{event.kind}] {event.node} {event.status} {event.message}".strip()))


def add_view_arguments(p: Any) -> None:
    """``--rerun FILE.rrd`` and ``--rerun-connect ADDR``."""
    p.add_argument("--rerun", metavar="FILE.rrd", help="write a Rerun recording (open with `rerun FILE.rrd`; "
                   "needs the viz extra)")
    p.add_argument("--rerun-connect", metavar="ADDR", help="stream to a running Rerun viewer, e.g. 127.0.0.1:9876 "
                   "or rerun+http://127.0.0.1:9876/proxy")


def pair_recording(path: str | None, index: int, object_name: str) -> str | None:
    """``demo --rerun out.rrd``: one recording per pair, ``out_<index>_<object>.rrd``."""
    if not path:
        return None
    from pathlib import Path

    p = Path(path)
    return str(p.with_name(f"{p.stem}_{index}_{object_name}{p.suffix or '.rrd'}"))


def wants_view(args: Any) -> bool:
    return bool(getattr(args, "rerun", None) or getattr(args, "rerun_connect", None))


def open_frame_view(args: Any, frame: Any) -> Any:
    """With ``--rerun``/``--rerun-connect``: a recording with the camera logged (``handover`` adds
    the bridge's events to it as they come); else ``None``."""
    if not wants_view(args):
        return None
    rec = open_recording(args.rerun, args.rerun_connect)
    log_frame(rec, frame)
    return rec


async def write_views(args: Any, pipeline: Any, result: Any, frame: Any, path: str | None = None) -> None:
    """With ``--rerun``/``--rerun-connect``: the plan and the trajectory it implies (planned over the
    bus, from the pre-grasp configuration) in one recording; ``path`` overrides ``--rerun``."""
    if not wants_view(args):
        return
    rec = open_recording(path or args.rerun, args.rerun_connect)
    import rerun as rr

    from shared.pipeline import PipelineError
    from shared.preview import plan_preview

    try:
        log_plan(rec, result, frame)
        try:
            reply = await plan_preview(pipeline, result)
            log_trajectory(rec, reply, tcp_poses_of(np.asarray(reply.trajectory.q)))
        except PipelineError as exc:
            rec.log("trajectory/waypoint", rr.TextLog(f"no trajectory: {exc.code}: {exc.message}"))
    finally:
        close_recording(rec)


def close_recording(rec: Any) -> None:
    """Flush the recording; an unreachable viewer (``--rerun-connect``) is one line on stderr."""
    import sys

    try:
        rec.flush()
    except RuntimeError as exc:
        print(f"rerun: {exc}", file=sys.stderr)
    rec.disconnect()
