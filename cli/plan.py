"""``plan``: run the pipeline on a scene file up to the chosen grasp and handover pose."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sys
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import TypeVar

import numpy as np

from shared.channels import SERVICES
from shared.settings import free_port

log = logging.getLogger(__name__)

#: ``plan`` exit codes (README): 0 a task-compliant grasp, 2 a stage failed, 3 the grasp is the best
#: compromise and holds the person's part (``task_compliant: false`` in ``result.json``).
EXIT_PIPELINE_FAILED = 2
EXIT_NOT_TASK_COMPLIANT = 3

T = TypeVar("T")


async def healthy_stack_bus(endpoint: str, robot: str):
    """A client bus on the stack at ``endpoint`` if all five services answer ``ok`` there, else ``None``
    (a failing probe means no usable stack; nothing else is caught here)."""
    from cli.stack import health_of, open_client

    try:
        bus = await open_client(endpoint, robot)
    except Exception:  # zenoh raises its own types for an endpoint nobody listens on
        return None
    try:
        if all(s == "ok" for s in (await health_of(bus, SERVICES)).values()):
            return bus
    except Exception:
        log.debug("health probe of %s failed", endpoint, exc_info=True)
    await bus.close()
    return None


@contextlib.asynccontextmanager
async def stack_bus(endpoint: str, robot: str, *, start: bool = True) -> AsyncIterator[object]:
    """A client bus on a healthy stack: the one at ``endpoint`` if all five services answer there,
    else (``start``) a local stack of our own on a free port, stopped on exit. Only the probe is
    guarded: a failure inside the block propagates as it is, and never starts a second stack."""
    from cli.stack import LocalStack, StackError, open_client

    found = await healthy_stack_bus(endpoint, robot)
    if found is not None:
        async with found:
            yield found
        return
    if not start:
        raise StackError(f"no healthy stack at {endpoint}")
    stack = LocalStack(endpoint=f"tcp/127.0.0.1:{free_port()}", robot=robot)
    print(f"starting a local stack on {stack.endpoint} ...", file=sys.stderr)
    stack.start()
    try:
        await stack.wait_healthy()
        async with await open_client(stack.endpoint, robot) as bus:
            yield bus
    finally:
        stack.stop()


def run_reported(command: str, body: Callable[[], T]) -> T | None:
    """``body()``; a failure of the pipeline or of its input is printed as its one line (see
    :func:`failure_line`) and gives ``None``, for the command to exit with rc 2."""
    try:
        return body()
    except Exception as exc:
        line = failure_line(command, exc)
        if line is None:
            raise
        print(line, file=sys.stderr)
        return None


def failure_line(command: str, exc: BaseException) -> str | None:
    """The one line (rc 2) a user sees for a failure of the pipeline or of its input, whether the
    stack was found or started; ``None`` for anything else (a bug: the traceback is kept)."""
    from pydantic import ValidationError

    from cli.stack import StackError
    from shared.bus import BusError
    from shared.pipeline import PipelineError
    from shared.scene import SceneError

    if isinstance(exc, PipelineError):
        line = f"{command} failed at {exc.stage}: {exc.code}: {exc.message}"
    elif isinstance(exc, BusError):
        line = f"{command} failed: {exc.code}: {exc.message}"
    elif isinstance(exc, SceneError):
        line = f"{command}: bad scene file: {exc}"
    elif isinstance(exc, StackError):
        line = f"{command}: {exc}"
    elif isinstance(exc, ValidationError):  # a request built from the arguments (an empty task ...)
        first = exc.errors()[0]
        line = f"{command}: INVALID_ARGUMENT: {'.'.join(map(str, first['loc']))}: {first['msg']}"
    else:
        return None
    return " ".join(line.split())


def frame_of(scene_path: Path):
    """The scene file as a wire :class:`Frame`; a file too large for a ``segment`` request is refused
    from its header, before it is loaded (:class:`shared.scene.SceneError`)."""
    from shared.channels import rpc
    from shared.scene import load_scene, scene_to_frame

    return scene_to_frame(load_scene(scene_path, max_frame_bytes=rpc("perception", "segment").max_request_bytes))


def write_outputs(result, frame, out: Path) -> None:
    """``result.json``, ``cloud.npz`` (camera-frame points; the heat and area the planner avoided, and
    the transferred area alone) and ``result.png``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result.summary(frame), indent=2))
    seg = result.segment
    np.savez_compressed(out / "cloud.npz", points=np.asarray(seg.points_camera),
                        human_grasp=np.asarray(result.human_heat), human_area=np.asarray(result.human_area),
                        transferred_area=np.asarray(result.transfer.human_area),
                        points_world=np.asarray(seg.points_world))
    draw_result(result, frame, out / "result.png")


def draw_result(result, frame, path: Path, top: int = 5) -> None:
    """Two panels: the image with the object's points coloured by human-grasp heat and the grasps
    projected; a 3-D view of the cloud with the chosen grasp (solid) and the next ones (faded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cli.rerun_view import gripper_lines

    seg, g = result.segment, result.grasp
    heat = np.asarray(result.human_heat)
    cmap = plt.get_cmap("coolwarm")
    fig = plt.figure(figsize=(13, 5.5))
    ax_img = fig.add_subplot(1, 2, 1)
    ax_img.imshow(np.asarray(frame.rgb))
    K = np.asarray(frame.K)
    T_cw = np.linalg.inv(np.asarray(frame.T_world_camera))

    def project(p_world: np.ndarray) -> np.ndarray:
        pc = (T_cw[:3, :3] @ p_world.T).T + T_cw[:3, 3]
        uv = (K @ pc.T).T
        return uv[:, :2] / uv[:, 2:3]

    uv = project(np.asarray(seg.points_world, dtype=np.float64))
    ax_img.scatter(uv[:, 0], uv[:, 1], c=heat, cmap=cmap, vmin=0, vmax=1, s=3)
    ax_3d = fig.add_subplot(1, 2, 2, projection="3d")
    pts = np.asarray(seg.points_world)
    ax_3d.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=heat, cmap=cmap, vmin=0, vmax=1, s=2)
    for k in reversed(range(min(top, len(g.width_m)))):
        style = {"color": "k", "lw": 2.5, "alpha": 1.0} if k == 0 else {"color": "g", "lw": 1, "alpha": 0.35}
        for line in gripper_lines(np.asarray(g.T_world_grasp[k]), float(g.width_m[k])):
            ax_3d.plot(line[:, 0], line[:, 1], line[:, 2], **style)
            luv = project(line)
            ax_img.plot(luv[:, 0], luv[:, 1], **style)
    span = (pts.max(0) - pts.min(0)).max() / 2 + 0.03
    mid = (pts.max(0) + pts.min(0)) / 2
    ax_3d.set(xlim=(mid[0] - span, mid[0] + span), ylim=(mid[1] - span, mid[1] + span),
              zlim=(mid[2] - span, mid[2] + span), xlabel="x", ylabel="y", zlabel="z")
    s = result.summary()
    ax_img.set_title(f"{result.object_name}: {result.task_text}\nred = where the person holds it "
                     f"({', '.join(s['human_parts'])}); black = chosen grasp", fontsize=10)
    ax_img.axis("off")
    t = s["grasp"]["terms"]
    ax_3d.set_title(f"exemplar {s['exemplar']}; s_heat {t['s_heat']:.2f}, d_human {t['d_human']:.2f}, "
                    f"q {t['q']:.2f}, J {t['J']:.2f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_plan(args: argparse.Namespace) -> int:
    from cli.frames import frame_from_args
    from cli.progress import stage_printer
    from cli.rerun_view import write_views
    from shared.pipeline import Pipeline

    async def run():
        frame = frame_from_args(args)
        async with stack_bus(args.endpoint, args.robot) as bus:
            pipeline = Pipeline(bus, progress=stage_printer(args))
            result = await pipeline.plan(frame, args.object, args.task)
            await write_views(args, pipeline, result, frame)
            return result, frame

    planned = run_reported("plan", lambda: asyncio.run(run()))
    if planned is None:
        return EXIT_PIPELINE_FAILED
    result, frame = planned
    if args.out:
        write_outputs(result, frame, Path(args.out))
    summary = result.summary(frame)
    if args.json:
        print(json.dumps(summary))
    else:
        t = summary["grasp"]["terms"]
        held = summary["human_parts"] or summary["exemplar_choice"].get("held_on_exemplar", [])
        print(f"{args.object} / {args.task}: person holds {', '.join(held)}; exemplar "
              f"{summary['exemplar']}; grasp width {summary['grasp']['width_m'] * 100:.1f} cm, "
              f"s_heat {t['s_heat']:.2f}, J {t['J']:.3f}; total {summary['timings_ms']['total']:.0f} ms")
        choice = summary["exemplar_choice"]
        if choice.get("how") == "by_shape":
            print(f"exemplar chosen by shape: similarity {choice['similarity']:.2f}, confidence "
                  f"{choice['confidence']:.2f}: {choice['reason']}")
            if choice.get("no_free_grasp_with"):
                print(f"given up first (their human area left no free grasp): "
                      f"{', '.join(choice['no_free_grasp_with'])}")
        h = summary["handover"]
        if h["constraints"]:
            kept = ", ".join(f"{' '.join(filter(None, (c['kind'], c['part'])))} ({c['bound_deg']:g} deg)"
                             for c in h["constraints"])
            print(f"handover keeps {kept}: margin {h['constraint_margin_deg']:.1f} deg, "
                  f"facing error {h['facing_error_deg']:.1f} deg")
        for why in h["constraints_not_kept"]:
            print(f"plan: constraint not kept: {why}", file=sys.stderr)
        if args.out:
            print(f"wrote {args.out}/result.json, cloud.npz, result.png")
    if not result.task_compliant:
        g = summary["grasp"]
        print(f"plan: not task compliant: no reachable grasp leaves the {result.robot_holds} free; the best "
              f"compromise holds {g['human_overlap']} of its points (s_heat {g['terms']['s_heat']:.2f})",
              file=sys.stderr)
        return EXIT_NOT_TASK_COMPLIANT
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from cli.frames import add_input_arguments
    from cli.progress import add_progress_arguments
    from cli.rerun_view import add_view_arguments
    from cli.stack import LOCAL_ENDPOINT

    p = sub.add_parser("plan", help="run the pipeline on a scene up to the chosen grasp and handover pose")
    add_input_arguments(p)
    p.add_argument("--object", required=True, help='the object to hand over, e.g. "mug"')
    p.add_argument("--task", required=True, help='what the person will do with it, e.g. "drink some tea"')
    p.add_argument("--json", action="store_true", help="print the result object on stdout")
    p.add_argument("--out", help="write result.json, cloud.npz and result.png here")
    add_view_arguments(p)
    add_progress_arguments(p)
    p.add_argument("--endpoint", default=LOCAL_ENDPOINT,
                   help=f"router of a running stack (default {LOCAL_ENDPOINT}; a local one is started when none "
                        "is healthy there)")
    p.add_argument("--robot", default="r1", help="robot name in the bus keys (default r1)")
    p.set_defaults(func=cmd_plan)
