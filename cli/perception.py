"""``perception``: segment a scene file through the perception service, or stream one as a camera."""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from pathlib import Path

from shared.service import bus_arguments, bus_settings_from_args


def _frame(path: Path):
    from shared.scene import load_scene, scene_to_frame

    return scene_to_frame(load_scene(path))


def summary(reply) -> dict:
    """The reply without its arrays: what was chosen, why, the regions and the timings."""
    return {
        "segmenter": reply.segmenter, "frame_source": reply.frame_source,
        "points": len(reply.points_world), "points_before_downsampling": reply.n_points_before_downsampling,
        "length_m": round(reply.length_m, 4), "bbox_xyxy": reply.bbox_xyxy,
        "principal_axis_world": [round(float(v), 4) for v in reply.principal_axis_world],
        "candidates": [{"index": c.index, "chosen": c.chosen, "length_m": round(c.length_m, 3),
                        "width_m": round(c.width_m, 3), "height_m": round(c.height_m, 3),
                        "colour": c.colour_name, "pixels": c.n_pixels, "score": round(c.score, 2)}
                       for c in reply.candidates],
        "choice_reason": reply.choice_reason, "choice_ambiguous": reply.choice_ambiguous,
        "regions": [r.description for r in reply.regions],
        "timings_ms": {k: round(v, 1) for k, v in reply.timings_ms.items()},
    }


def cmd_segment(args: argparse.Namespace) -> int:
    from shared.bus import Bus, BusError
    from shared.channels import rpc
    from shared.wire.perception import SegmentRequest

    request = SegmentRequest(frame=None if args.scene is None else _frame(args.scene), object_name=args.object,
                             task_text=args.task, n_regions=args.regions, max_points=args.max_points,
                             segmenter=args.segmenter)

    async def run() -> int:
        async with await Bus.open(bus_settings_from_args(args), "cli") as bus:
            try:
                reply = await bus.call(rpc("perception", "segment"), request, timeout_s=args.timeout)
            except BusError as exc:
                print(json.dumps({"error": exc.code, "message": exc.message, "details": exc.details}))
                return 1
        if args.crops:
            args.crops.mkdir(parents=True, exist_ok=True)
            for r in reply.regions:
                (args.crops / f"region_{r.index}.png").write_bytes(r.crop_png)
        print(json.dumps(summary(reply), indent=2))
        return 0

    return asyncio.run(run())


def cmd_stream(args: argparse.Namespace) -> int:
    from shared.bus import Bus
    from shared.channels import stream

    frame = _frame(args.scene)
    channel = stream("perception", "frames")

    async def run() -> int:
        async with await Bus.open(bus_settings_from_args(args), "camera") as bus:
            sent = 0
            while args.count <= 0 or sent < args.count:
                await bus.publish(channel, frame.model_copy(update={"stamp_ns": time.time_ns()}))
                sent += 1
                await asyncio.sleep(1.0 / args.hz)
        print(json.dumps({"published": sent, "key": channel.key(bus.robot)}))
        return 0

    try:
        return asyncio.run(run())
    except KeyboardInterrupt:
        return 0


def register(sub: argparse._SubParsersAction) -> None:
    perception = sub.add_parser("perception", help="segment a scene file, stream one as a camera")
    psub = perception.add_subparsers(dest="perception_command", required=True, metavar="WHAT")

    p = psub.add_parser("segment", help="ask the perception service to segment an object")
    p.add_argument("scene", type=Path, nargs="?", help="scene .npz (default: the latest streamed frame)")
    p.add_argument("--object", required=True, help="object name, e.g. mug")
    p.add_argument("--task", default="", help="task sentence (may carry cues such as a colour)")
    p.add_argument("--regions", type=int, default=5, help="coarse regions along the principal axis (default 5)")
    p.add_argument("--max-points", type=int, default=3000, help="object points kept at most (default 3000)")
    p.add_argument("--segmenter", default=None, help="depth (default), mask, langsam")
    p.add_argument("--crops", type=Path, default=None, help="folder to write the region crops into")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the reply (default 10)")
    bus_arguments(p)
    p.set_defaults(func=cmd_segment)

    p = psub.add_parser("stream", help="publish a scene file's frame on the frames stream (a stand-in camera)")
    p.add_argument("scene", type=Path)
    p.add_argument("--hz", type=float, default=5.0, help="frames per second (default 5)")
    p.add_argument("--count", type=int, default=0, help="frames to send (0 = until interrupted)")
    bus_arguments(p)
    p.set_defaults(func=cmd_stream)
