"""``scenes``: render synthetic RGB-D scenes of procedural tools, picture scene files, list the
bundled demo scenes."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("scenes", help="render | show | list | build synthetic RGB-D scenes",
                              description=__doc__.replace("``", "'"))
    sub = p.add_subparsers(dest="scenes_command", required=True, metavar="ACTION")
    r = sub.add_parser("render", help="render tools on a table from a random viewpoint")
    r.add_argument("--object", nargs="+", required=True, metavar="CLASS",
                   help="object class(es), the first is the target, e.g. mug or knife mug")
    r.add_argument("--seed", type=int, default=0, help="scene seed (shapes, placement, camera, noise)")
    r.add_argument("--out", type=Path, default=None, help="write the scene file (.npz)")
    r.add_argument("--png", type=Path, default=None, help="write RGB, depth and part labels side by side")
    r.add_argument("--no-noise", action="store_true", help="exact depth, no sensor effects")
    r.set_defaults(func=cmd_render)
    s = sub.add_parser("show", help="summarise a scene file or bundled scene (and picture it with --png)")
    s.add_argument("scene", help="a .npz scene file or a bundled scene name")
    s.add_argument("--png", type=Path, default=None, help="also picture it: RGB, depth and part labels")
    s.set_defaults(func=cmd_show)
    imp = sub.add_parser("import", help="write one frame of a rosbag2 (sqlite3 or MCAP) as a scene file")
    from cli.frames import add_input_arguments

    add_input_arguments(imp)
    imp.add_argument("--out", type=Path, required=True, help="the scene file to write (.npz)")
    imp.add_argument("--png", type=Path, default=None, help="also picture it: RGB and depth side by side")
    imp.set_defaults(func=cmd_import)
    ls = sub.add_parser("list", help="the bundled demo scenes")
    ls.set_defaults(func=cmd_list)
    b = sub.add_parser("build", help="re-render the bundled demo scenes into database/scenes/")
    b.set_defaults(func=cmd_build)
    bench = sub.add_parser("bench", help="time mesh generation per class and scene rendering")
    bench.add_argument("--classes", nargs="+", default=None, help="default: every class")
    bench.add_argument("--repeats", type=int, default=3, help="seeds per class (default 3)")
    bench.add_argument("--json", action="store_true", help="print the figures as JSON")
    bench.set_defaults(func=cmd_bench)


def _describe(scene, label: str) -> None:
    import numpy as np

    h, w = scene.shape
    valid = scene.valid_depth()
    cam = scene.T_world_camera[:3, 3]
    print(f"{label}: {w}x{h}, depth {np.nanmin(scene.depth[valid]):.3f}-{np.nanmax(scene.depth[valid]):.3f} m, "
          f"{100 * (1 - valid.mean()):.1f} % no return, camera at ({cam[0]:.2f}, {cam[1]:.2f}, {cam[2]:.2f}) m")
    for k, obj in enumerate(scene.objects, start=1):
        pixels = int((scene.instance_ids == k).sum()) if scene.instance_ids is not None else 0
        print(f"  {obj.name}: {obj.object_class}, parts {', '.join(obj.part_names)}, {pixels} pixels")


def cmd_render(args: argparse.Namespace) -> int:
    from database.render import SensorNoise, random_scene, save_scene_png
    from database.shapes import CLASSES
    from shared.scene import save_scene

    unknown = [c for c in args.object if c not in CLASSES]
    if unknown:
        print(f"error: unknown object class {', '.join(unknown)}; known: {', '.join(CLASSES)}", file=sys.stderr)
        return 2
    if args.out is None and args.png is None:
        print("error: give --out FILE.npz and/or --png FILE.png", file=sys.stderr)
        return 2
    scene = random_scene(args.object, args.seed, noise=None if args.no_noise else SensorNoise())
    _describe(scene, " + ".join(args.object))
    if args.out is not None:
        print(f"wrote {save_scene(args.out, scene)}")
    if args.png is not None:
        save_scene_png(scene, str(args.png), title=f"{' + '.join(args.object)} (seed {args.seed})")
        print(f"wrote {args.png}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from database.render import save_scene_png
    from database.scenes import bundled_scene
    from shared.scene import SceneError, load_scene

    path = Path(args.scene)
    if not path.suffix:
        try:
            path = bundled_scene(args.scene)[0]
        except KeyError as exc:
            print(f"error: {exc.args[0]}", file=sys.stderr)
            return 2
    try:
        scene = load_scene(path)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _describe(scene, path.name)
    if args.png is not None:
        save_scene_png(scene, str(args.png), title=path.name)
        print(f"wrote {args.png}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from cli.frames import scene_from_args
    from shared.scene import SceneError, save_scene

    try:
        scene = scene_from_args(args)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _describe(scene, args.bag or args.scene)
    print(f"wrote {save_scene(args.out, scene)}")
    if args.png is not None:
        from database.render import save_scene_png

        save_scene_png(scene, str(args.png), title=Path(args.bag or args.scene).name)
        print(f"wrote {args.png}")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from database.scenes import bundled_scenes

    for s in bundled_scenes():
        print(f"{s.name:<20} target {s.target:<12} task {s.task!r:<20} objects {', '.join(s.objects)}")
    return 0


def _timed(fn) -> tuple[float, float]:
    """(wall ms, CPU ms of this process) of one call; CPU says more on a shared machine."""
    import time

    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return 1000 * (time.perf_counter() - wall), 1000 * (time.process_time() - cpu)


def cmd_bench(args: argparse.Namespace) -> int:
    import json

    import numpy as np

    from database.render import place_on_table, render, sample_camera_pose
    from database.shapes import CLASSES, generate

    classes = args.classes or list(CLASSES)
    unknown = [c for c in classes if c not in CLASSES]
    if unknown or args.repeats < 1:
        print(f"error: unknown class {', '.join(unknown)}" if unknown else "error: --repeats >= 1", file=sys.stderr)
        return 2
    report: dict = {"generate_ms": {}, "repeats": args.repeats}
    for c in classes:
        times = np.array([_timed(lambda c=c, i=i: generate(c, i)) for i in range(args.repeats)])
        report["generate_ms"][c] = {"wall_p50": float(np.median(times[:, 0])), "cpu_p50": float(np.median(times[:, 1]))}
    objects = place_on_table([generate(classes[0], 0)], np.random.default_rng(0))
    pose = sample_camera_pose(np.random.default_rng(0), objects[0].T_world_object[:3, 3])
    times = np.array([_timed(lambda i=i: render(objects, pose, seed=i)) for i in range(args.repeats)])
    report["render_640x480_ms"] = {"wall_p50": float(np.median(times[:, 0])), "cpu_p50": float(np.median(times[:, 1]))}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{'generate':<14} {'wall ms':>9} {'cpu ms':>9}   (median of {args.repeats} seeds)")
    for c, t in report["generate_ms"].items():
        print(f"{c:<14} {t['wall_p50']:>9.0f} {t['cpu_p50']:>9.0f}")
    r = report["render_640x480_ms"]
    print(f"{'render 640x480':<14} {r['wall_p50']:>9.0f} {r['cpu_p50']:>9.0f}   (one {classes[0]}, sensor effects on)")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from database.scenes import build_bundled_scenes

    for s in build_bundled_scenes():
        print(f"wrote {s.path} ({s.path.stat().st_size // 1024} KB)")
    return 0
