"""``demo``: the README's main job on the embedded default.

A local stack on loopback (router + five services, offline reasoner), the bundled scenes, a few
object-task pairs (one unconventional: a screwdriver wanted for hammering); for each pair the
pipeline's pictures are written and a one-line outcome printed, checked against the scene's ground
truth (does the chosen grasp leave the person's part free?); then one whole handover in sim.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

import numpy as np

from shared.settings import free_port

#: (bundled scene, object, task, the part a person holds for it: the ground truth of the check)
DEMO_PAIRS: list[tuple[str, str, str, str]] = [
    ("mug_table", "mug", "drink some tea", "handle"),
    ("hammer_table", "hammer", "hammer a nail", "handle"),
    ("screwdriver_table", "screwdriver", "tighten a screw", "handle"),
    ("screwdriver_table", "screwdriver", "hammer a nail", "shaft"),
    ("spoon_table", "spoon", "stir the soup", "handle"),
    ("knife_and_mug", "knife", "cut bread", "handle"),
]


def ground_truth_check(scene, result, object_name: str, human_part: str) -> tuple[bool, str]:
    """Does the chosen grasp hold the object and no point of the person's part (scene ground truth)?"""
    seg = result.segment
    if scene.part_ids is None or scene.instance_ids is None:
        return False, "no ground truth in the scene"
    index = next((k for k, o in enumerate(scene.objects) if o.object_class == object_name), None)
    if index is None:
        return False, f"no {object_name} in the scene's ground truth"
    part_names = scene.objects[index].part_names
    pix = np.asarray(seg.pixel_index)
    inst = scene.instance_ids.reshape(-1)[pix]
    part = scene.part_ids.reshape(-1)[pix]
    from shared.robot import FRANKA_HAND

    inside = FRANKA_HAND.closing_region(seg.points_world, result.T_world_grasp, float(result.grasp.width_m[0]))
    on_object = inside & (inst == index + 1)
    on_human = on_object & (part == part_names.index(human_part))
    if not on_object.any():
        return False, "the grasp holds no point of the object"
    if on_human.any():
        return False, f"the grasp closes on the person's {human_part} ({int(on_human.sum())} points)"
    held = sorted({part_names[p] for p in part[on_object] if p >= 0})
    return True, f"grasp on the {', '.join(held)}, {human_part} left free"


def cmd_demo(args: argparse.Namespace) -> int:
    from cli.handover import run_handover
    from cli.plan import write_outputs
    from cli.progress import stage_printer
    from cli.rerun_view import pair_recording, write_views
    from cli.stack import LocalStack, open_client
    from database.scenes import bundled_scene
    from shared.pipeline import Pipeline, PipelineError
    from shared.scene import load_scene, scene_to_frame

    out = Path(args.out)
    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{args.port or free_port()}")
    print(f"demo: local stack on {stack.endpoint} (router + 5 services, peers on loopback, offline reasoner)")
    stack.start()
    outcomes: list[bool] = []

    async def run() -> None:
        await stack.wait_healthy(args.timeout)
        async with await open_client(stack.endpoint) as bus:
            pipeline = Pipeline(bus, progress=stage_printer(args))
            for k, (scene_name, object_name, task, human_part) in enumerate(DEMO_PAIRS[: args.pairs]):
                path, _, _ = bundled_scene(scene_name)
                scene = load_scene(path)
                frame = scene_to_frame(scene)
                try:
                    result = await pipeline.plan(frame, object_name, task)
                except PipelineError as exc:
                    outcomes.append(False)
                    print(f"demo: {object_name} / {task}: FAILED at {exc.stage}: {exc.code}: {exc.message}")
                    continue
                pair_dir = out / f"{k}_{object_name}_{task.replace(' ', '_')}"
                write_outputs(result, frame, pair_dir)
                await write_views(args, pipeline, result, frame, path=pair_recording(args.rerun, k, object_name))
                ok, why = ground_truth_check(scene, result, object_name, human_part)
                outcomes.append(ok)
                s = result.summary()
                print(f"demo: {object_name} / {task}: person holds the {', '.join(s['human_parts'])}; exemplar "
                      f"{s['exemplar']}; {why} -> {'OK' if ok else 'WRONG'} ({s['timings_ms']['total']:.0f} ms; "
                      f"{pair_dir}/result.png)")
            if args.handover:
                scene_name, object_name, task, _ = DEMO_PAIRS[0]
                frame = scene_to_frame(load_scene(bundled_scene(scene_name)[0]))
                print(f"demo: whole handover in sim: {object_name} / {task} ...")
                h = await run_handover(bus, frame, object_name, task, timeout_s=args.timeout)
                phases = [e["node"] for e in h["events"] if e["kind"] == "node" and e["status"] == "SUCCESS"]
                print(f"demo: handover {h['state']} after {h['duration_s']} s through "
                      f"{len(phases)} tree steps" + (f" ({h['reason']})" if h["reason"] else ""))
                outcomes.append(h["state"] == "succeeded")

    try:
        asyncio.run(run())
    except (TimeoutError, RuntimeError) as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 1
    finally:
        stack.stop()
    print(f"demo: {sum(outcomes)} of {len(outcomes)} outcomes right; pictures in {out}/")
    return 0 if all(outcomes) else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job on the embedded default (bundled scenes, sim handover)")
    from cli.progress import add_progress_arguments
    from cli.rerun_view import add_view_arguments

    p.add_argument("--out", default="demo_out", help="where the pictures go (default ./demo_out)")
    p.add_argument("--pairs", type=int, default=len(DEMO_PAIRS), help="how many object-task pairs")
    add_view_arguments(p)
    add_progress_arguments(p, default=False)
    p.add_argument("--no-handover", dest="handover", action="store_false", help="skip the sim handover")
    p.add_argument("--port", type=int, default=None, help="router port (default: a free one)")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for the stack and each handover")
    p.set_defaults(func=cmd_demo)
